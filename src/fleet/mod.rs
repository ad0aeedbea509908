//! A fleet: one writer and any number of replicas sharing one knowledge base through NATS JetStream.
//!
//! The learner is a deterministic single writer that journals every change before applying it, so replicas
//! that apply the same batches in the same order hold the same network. The writer commits each batch with
//! an outbox record ([`crate::store::fleet`]) and [`publisher`] moves the outbox to the fleet's stream in
//! order, each message carrying a message id (the stream drops a republished duplicate) and the sequence the
//! writer expects the stream to be at (the stream refuses a second writer that is behind). Crops go to the
//! fleet's object store, never into stream messages. Replicas start from the writer's latest checkpoint in
//! the object store ([`bootstrap`]), follow the stream from there ([`follower`]) and compare network hashes
//! the writer publishes every so many entries ([`hash`]). Every member announces itself on a heartbeat
//! subject ([`peers`]), which is how replicas know where the writer is.
//!
//! Nothing here runs, and NATS is not needed, unless `--fleet` is given.

pub mod bootstrap;
pub mod follower;
pub mod hash;
pub mod nats;
pub mod peers;
pub mod publisher;
pub mod status;
pub mod unknowns;

use std::sync::Arc;
use std::time::Duration;

use parking_lot::Mutex;
use tokio::sync::{mpsc, watch, Notify};

use crate::config::{Config, FleetAck, FleetRole};
use crate::error::{Error, Result};
use crate::store::fleet::Bundle;
pub use status::FleetStatus;

/// What a writer's learner hands its publisher beside the outbox, once the batch with outbox key `covers` is
/// applied: a network hash to publish, or a checkpoint to put in the object store.
pub enum SideItem {
    Hash { covers: u64, hash: String },
    Bundle { covers: u64, bundle: Box<Bundle> },
}

/// What a writer's learner thread and its publisher share.
pub struct Outbound {
    /// Outbox key of the newest record the stream acknowledged.
    published: watch::Sender<u64>,
    /// Set once the stream refused this writer; the reason.
    fenced: Mutex<Option<String>>,
    side: mpsc::UnboundedSender<SideItem>,
    /// Woken after every commit.
    committed: Notify,
    ack: FleetAck,
    ack_timeout: Duration,
    pub hash_every: usize,
    pub checkpoint_every: usize,
}

impl Outbound {
    fn new(config: &crate::config::FleetConfig) -> (Arc<Self>, mpsc::UnboundedReceiver<SideItem>) {
        let (side, side_rx) = mpsc::unbounded_channel();
        let outbound = Arc::new(Self {
            published: watch::channel(0).0,
            fenced: Mutex::new(None),
            side,
            committed: Notify::new(),
            ack: config.ack,
            ack_timeout: Duration::from_millis(config.ack_timeout_ms.max(1)),
            hash_every: config.hash_every.max(1),
            checkpoint_every: config.checkpoint_every.max(1),
        });
        (outbound, side_rx)
    }

    /// Refuses writes once another writer took the stream over.
    pub fn check_writable(&self) -> Result<()> {
        match self.fenced.lock().as_ref() {
            Some(reason) => Err(Error::FencedWriter(reason.clone())),
            None => Ok(()),
        }
    }

    pub fn fenced(&self) -> Option<String> {
        self.fenced.lock().clone()
    }

    fn fence(&self, reason: String) {
        tracing::error!(%reason, "this writer is fenced: it takes no more writes");
        crate::telemetry::metrics().set_fleet_diverged(true);
        *self.fenced.lock() = Some(reason);
        // Wake every write waiting for the stream, so it answers now.
        self.published.send_modify(|_| {});
    }

    /// Called by the learner thread after each commit.
    pub fn notify_committed(&self) {
        self.committed.notify_one();
    }

    pub fn send_side(&self, item: SideItem) {
        let _ = self.side.send(item);
    }

    fn set_published(&self, key: u64) {
        self.published.send_if_modified(|k| {
            let moved = key > *k;
            *k = (*k).max(key);
            moved
        });
    }

    /// Waits until the record with outbox key `key` (or a later one) is acknowledged by the stream, when
    /// writes are acknowledged fleet-wide; returns at once with `--fleet-ack local`.
    pub async fn confirmed(&self, key: u64) -> Result<()> {
        if self.ack == FleetAck::Local {
            return Ok(());
        }
        let mut published = self.published.subscribe();
        let wait = async {
            loop {
                self.check_writable()?;
                if *published.borrow_and_update() >= key {
                    return Ok(());
                }
                if published.changed().await.is_err() {
                    return Err(Error::ShuttingDown);
                }
            }
        };
        match tokio::time::timeout(self.ack_timeout, wait).await {
            Ok(result) => result,
            Err(_) => Err(Error::FleetUnconfirmed(format!(
                "the change is durable on this writer but the fleet's stream has not acknowledged it within \
                 {} ms; it is published once the stream is reachable, so do not send it again",
                self.ack_timeout.as_millis()
            ))),
        }
    }
}

/// One member of a fleet: its configuration, connection and replication state. Shared by the engine, the
/// learner and the background tasks.
pub struct Member {
    pub role: FleetRole,
    /// Name and URL; the defaults (from the HTTP address) are settled once the port is bound.
    names: parking_lot::RwLock<Names>,
    pub fleet: String,
    pub ack: FleetAck,
    pub nats: nats::Connection,
    pub store_id: String,
    /// The writer's half; `None` on a replica.
    outbound: Option<Arc<Outbound>>,
    side_rx: Mutex<Option<mpsc::UnboundedReceiver<SideItem>>>,
    pub state: status::State,
    pub peers: peers::Peers,
    /// `--unknown-capacity`, for the unknowns a writer takes in from replicas.
    unknown_capacity: usize,
    runtime: tokio::runtime::Handle,
}

impl Member {
    /// Connects to the fleet's NATS and, before the engine opens the store, settles this store's place in
    /// the fleet: a writer checks that the stream holds nothing it has not seen (else another writer owns it)
    /// and a replica loads the writer's checkpoint when its store is empty or behind the stream. Call from
    /// outside the runtime.
    pub fn join(config: &Config, runtime: &tokio::runtime::Runtime) -> Result<Option<Arc<Member>>> {
        let Some(role) = config.fleet.role()? else {
            return Ok(None);
        };
        let url = config.fleet.url.clone().unwrap_or_default();
        let names = Names {
            node: config.fleet.node.clone(),
            advertise: config.fleet.advertise.clone(),
            http: config.http_addr,
        };
        let node = names.node();
        let nats = runtime.block_on(nats::Connection::open(&url, &config.fleet.name, &node))?;
        let store = crate::store::Store::open(&config.data_dir)?;
        let fleet_store = crate::store::fleet::FleetStore::open(&store)?;
        let store_id = fleet_store.store_id()?;
        let state = status::State::default();
        match role {
            FleetRole::Writer => {
                runtime.block_on(publisher::reconcile(&nats, &fleet_store, &store_id))?;
                let position = fleet_store.published()?.map_or(0, |(seq, _)| seq);
                state.set_position(position, position, fleet_store.pending_count() as u64);
            }
            FleetRole::Replica => {
                let start = runtime.block_on(bootstrap::prepare(&nats, &store))?;
                if let Some(seq) = start.checkpoint {
                    state.bootstrapped(seq);
                }
                let (_, last) = runtime.block_on(nats.stream_bounds())?;
                state.set_position(start.position, last, last.saturating_sub(start.position));
            }
        }
        drop(fleet_store);
        drop(store);
        let (outbound, side_rx) = match role {
            FleetRole::Writer => {
                let (outbound, rx) = Outbound::new(&config.fleet);
                (Some(outbound), Some(rx))
            }
            FleetRole::Replica => (None, None),
        };
        tracing::info!(
            role = ?role,
            node = %node,
            fleet = %config.fleet.name,
            nats = %url,
            "joined the fleet"
        );
        Ok(Some(Arc::new(Member {
            role,
            names: parking_lot::RwLock::new(names),
            fleet: config.fleet.name.clone(),
            ack: config.fleet.ack,
            nats,
            store_id,
            outbound,
            side_rx: Mutex::new(side_rx),
            state,
            peers: peers::Peers::default(),
            unknown_capacity: config.unknown_capacity,
            runtime: runtime.handle().clone(),
        })))
    }

    /// This member's name in the fleet.
    pub fn node(&self) -> String {
        self.names.read().node()
    }

    /// The HTTP base URL others reach this member at.
    pub fn advertise(&self) -> String {
        self.names.read().advertise()
    }

    /// The HTTP address actually bound (port 0 picks one), for the default name and URL.
    pub fn bound(&self, http: std::net::SocketAddr) {
        self.names.write().http = http;
    }

    pub fn outbound(&self) -> Option<&Arc<Outbound>> {
        self.outbound.as_ref()
    }

    pub fn is_replica(&self) -> bool {
        self.role == FleetRole::Replica
    }

    /// The refusal a replica gives every write.
    pub fn read_only(&self) -> Error {
        Error::ReadOnlyReplica {
            writer: self.peers.writer().map(|w| w.url),
        }
    }

    /// Why this member should not serve now, if it should not.
    pub fn readiness(&self) -> std::result::Result<(), String> {
        if let Some(reason) = self.outbound.as_ref().and_then(|o| o.fenced()) {
            return Err(format!("fenced writer: {reason}"));
        }
        self.state.readiness(self.role)
    }

    /// Starts the background tasks: the publisher on a writer, the follower on a replica, heartbeats on both.
    /// `replay` applies what a replica receives.
    pub fn start<R: follower::Replay>(
        self: &Arc<Self>,
        learner: crate::store::learner::LearnerStore,
        replay: R,
    ) {
        let _guard = self.runtime.enter();
        match self.role {
            FleetRole::Writer => {
                tokio::spawn(unknowns::intake(
                    self.clone(),
                    learner.unknowns().clone(),
                    self.unknown_capacity,
                ));
                if let (Some(outbound), Some(side_rx)) =
                    (self.outbound.clone(), self.side_rx.lock().take())
                {
                    let member = self.clone();
                    tokio::spawn(publisher::run(member, learner, outbound, side_rx));
                }
            }
            FleetRole::Replica => {
                tokio::spawn(follower::run(self.clone(), replay));
            }
        }
        tokio::spawn(peers::run(self.clone()));
    }
}

/// What a member is called and where it is reached, as configured or derived from its HTTP address.
struct Names {
    node: Option<String>,
    advertise: Option<String>,
    http: std::net::SocketAddr,
}

impl Names {
    fn node(&self) -> String {
        self.node.clone().unwrap_or_else(|| {
            format!(
                "{}:{}",
                hostname().unwrap_or_else(|| "lore".into()),
                self.http.port()
            )
        })
    }

    fn advertise(&self) -> String {
        self.advertise
            .clone()
            .unwrap_or_else(|| format!("http://{}", self.http))
    }
}

fn hostname() -> Option<String> {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
}
