//! The writer's side: the outbox, in commit order, onto the fleet's stream.
//!
//! Each record goes out with its message id (`<store id>-<outbox key>`: the stream drops a copy republished
//! after a crash within its de-duplication window) and the sequence the stream must be at
//! (`Nats-Expected-Last-Sequence`: a stream another writer has moved on refuses it, and this writer stops).
//! A record's crops are put in the object store before the record is published, so a replica never sees a
//! view whose crops it cannot fetch. Records go one at a time: order matters more than throughput here, and
//! one acknowledgement on loopback takes well under a millisecond.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use async_nats::jetstream::context::PublishErrorKind;
use async_nats::jetstream::message::PublishMessage;
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;

use super::nats::{self, Connection};
use super::{Member, Outbound, SideItem};
use crate::error::{Error, Result};
use crate::store::fleet::{encode_record, BundleFile, FleetRecord, FleetStore};
use crate::store::learner::LearnerStore;
use crate::store::views::encode;

/// Records read from the outbox at a time.
const BATCH: usize = 64;
/// How long one attempt to publish a record may take before NATS counts as unreachable (a disconnected
/// client buffers requests rather than failing them).
const ATTEMPT: Duration = Duration::from_secs(3);
/// Outbox keys remembered with the stream sequence they were published at, for hashes and checkpoints that
/// arrive after their record went out.
const RECENT: usize = 4096;

/// What a hash message carries.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HashMessage {
    /// Stream sequence of the record after which the network has this hash.
    pub covers_seq: u64,
    pub hash: String,
}

/// Settles a writer's store with the stream before it serves: batches past what this store recorded as
/// published (or, for a replica promoted to writer, applied) must be its own, published just before a crash;
/// a batch of another store means another writer owns the stream, and this one refuses to start.
pub async fn reconcile(nats: &Connection, fleet: &FleetStore, store_id: &str) -> Result<()> {
    let (_, last) = nats.stream_bounds().await?;
    let (mut published_seq, mut published_key) = fleet.published()?.unwrap_or((0, 0));
    // A promoted replica has seen, and stands on, everything up to what it applied.
    if let Some(applied) = fleet.applied()? {
        if applied > published_seq {
            published_seq = applied;
            fleet.mark_published(published_seq, published_key)?;
            tracing::info!(
                stream_seq = applied,
                "a former replica takes the fleet over as its writer"
            );
        }
    }
    if last < published_seq {
        return Err(Error::Config(format!(
            "the fleet's stream {} holds {last} entries but this writer had {published_seq} of its own \
             acknowledged: the stream was reset or belongs to another fleet; refusing to publish into it \
             (give this fleet a new --fleet-name, or start with an empty stream and let replicas bootstrap)",
            nats.stream_name
        )));
    }
    let stream = nats.stream().await?;
    for seq in published_seq + 1..=last {
        let message = stream
            .get_raw_message(seq)
            .await
            .map_err(|e| nats::nats_error("cannot read the journal stream", e))?;
        let header = |name: &str| {
            message
                .headers
                .get(name)
                .map(|v| v.as_str().to_string())
                .unwrap_or_default()
        };
        let writer = header(nats::WRITER);
        // A hash changes nothing; the promoted replica may not have read the one after its last batch.
        if writer != store_id && header(nats::KIND) == nats::KIND_HASH {
            published_seq = seq;
            fleet.mark_published(published_seq, published_key)?;
            continue;
        }
        if writer != store_id {
            return Err(Error::Config(format!(
                "another writer (store {writer}, node {}) published entry {seq} of fleet stream {} that this \
                 store has not seen; refusing to start as a second writer. Start this node with --role \
                 replica, or promote it only after the other writer is stopped (see docs/fleet.md)",
                header(nats::NODE),
                nats.stream_name
            )));
        }
        let key: u64 = header(nats::KEY).parse().unwrap_or(0);
        published_seq = seq;
        published_key = published_key.max(key);
        fleet.mark_published(published_seq, published_key)?;
    }
    if last > 0 {
        tracing::info!(
            stream_seq = published_seq,
            pending = fleet.pending_count(),
            "writer settled with the fleet's stream"
        );
    }
    Ok(())
}

struct Publisher {
    member: Arc<Member>,
    learner: LearnerStore,
    outbound: Arc<Outbound>,
    fleet: FleetStore,
    stream_seq: u64,
    key: u64,
    recent: BTreeMap<u64, u64>,
    waiting: Vec<SideItem>,
    /// Crops of forgotten views, deleted from the object store once a checkpoint without them is out.
    forgotten: Vec<u64>,
}

/// Publishes the outbox until the process ends or the stream refuses this writer.
pub async fn run(
    member: Arc<Member>,
    learner: LearnerStore,
    outbound: Arc<Outbound>,
    mut side: mpsc::UnboundedReceiver<SideItem>,
) {
    let fleet = learner.fleet().clone();
    let (stream_seq, key) = match fleet.published() {
        Ok(p) => p.unwrap_or((0, 0)),
        Err(e) => {
            tracing::error!(error = %e, "cannot read the fleet position; not publishing");
            return;
        }
    };
    outbound.set_published(key);
    let mut publisher = Publisher {
        member,
        learner,
        outbound,
        fleet,
        stream_seq,
        key,
        recent: BTreeMap::new(),
        waiting: Vec::new(),
        forgotten: Vec::new(),
    };
    publisher.report();
    loop {
        let pending = match publisher.fleet.pending(BATCH) {
            Ok(p) => p,
            Err(e) => {
                tracing::error!(error = %e, "cannot read the outbox");
                tokio::time::sleep(Duration::from_secs(1)).await;
                continue;
            }
        };
        let idle = pending.is_empty();
        for (key, record) in pending {
            if !publisher.publish_record(key, record).await {
                return;
            }
        }
        while let Ok(item) = side.try_recv() {
            publisher.waiting.push(item);
        }
        publisher.side_items().await;
        publisher.report();
        if idle {
            let committed = publisher.outbound.committed.notified();
            tokio::select! {
                _ = committed => {}
                item = side.recv() => match item {
                    Some(item) => publisher.waiting.push(item),
                    None => return,
                },
                _ = tokio::time::sleep(Duration::from_secs(1)) => {}
            }
        }
    }
}

impl Publisher {
    fn report(&self) {
        let pending = self.fleet.pending_count() as u64;
        self.member
            .state
            .set_position(self.stream_seq, self.stream_seq, pending);
    }

    /// Publishes one record, retrying while NATS is away; `false` once this writer is fenced.
    async fn publish_record(&mut self, key: u64, record: FleetRecord) -> bool {
        let started = std::time::Instant::now();
        let payload = match encode_record(&record) {
            Ok(p) => p,
            Err(e) => {
                tracing::error!(error = %e, key, "cannot encode an outbox record");
                return false;
            }
        };
        // Shown as pending while it is not acknowledged, however long NATS stays away.
        self.report();
        let mut backoff = Duration::from_millis(50);
        loop {
            let attempt = tokio::time::timeout(ATTEMPT, self.try_publish(key, &record, &payload))
                .await
                .unwrap_or_else(|_| {
                    Err(Refused::Unavailable(format!(
                        "no acknowledgement from the fleet's stream within {} s",
                        ATTEMPT.as_secs()
                    )))
                });
            match attempt {
                Ok(seq) => {
                    self.member.state.set_unreachable(None);
                    self.published(key, seq);
                    self.forgotten.extend(&record.removed_views);
                    crate::telemetry::metrics().observe_fleet_publish(started.elapsed());
                    return true;
                }
                Err(Refused::Fenced(reason)) => {
                    self.outbound.fence(reason.clone());
                    self.member.state.diverge(reason);
                    return false;
                }
                Err(Refused::Unavailable(reason)) => {
                    tracing::warn!(%reason, key, "cannot publish to the fleet's stream yet; retrying");
                    self.member.state.set_unreachable(Some(reason));
                    self.report();
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(Duration::from_secs(2));
                }
            }
        }
    }

    fn published(&mut self, key: u64, seq: u64) {
        self.stream_seq = seq;
        self.key = self.key.max(key);
        if let Err(e) = self.fleet.mark_published(seq, self.key) {
            tracing::warn!(error = %e, "cannot record the fleet position (it is found again at start-up)");
        }
        self.recent.insert(key, seq);
        while self.recent.len() > RECENT {
            self.recent.pop_first();
        }
        self.outbound.set_published(self.key);
    }

    async fn try_publish(
        &self,
        key: u64,
        record: &FleetRecord,
        payload: &[u8],
    ) -> std::result::Result<u64, Refused> {
        let nats = &self.member.nats;
        for (id, _) in &record.views {
            // A view forgotten since has no crops left; its record still goes out and the forget after it.
            let crops = match self.learner.view_crops(*id) {
                Ok(Some(crops)) => crops,
                Ok(None) => continue,
                Err(e) => return Err(Refused::Unavailable(e.to_string())),
            };
            let bytes = encode(&crops).map_err(|e| Refused::Unavailable(e.to_string()))?;
            nats.put_object(&nats::view_object(*id), &bytes)
                .await
                .map_err(|e| Refused::Unavailable(e.to_string()))?;
        }
        self.send(key, nats::KIND_RECORD, payload.to_vec()).await
    }

    async fn send(
        &self,
        key: u64,
        kind: &str,
        payload: Vec<u8>,
    ) -> std::result::Result<u64, Refused> {
        let nats = &self.member.nats;
        let message = PublishMessage::build()
            .payload(payload.into())
            .message_id(format!("{}-{key}-{kind}", self.member.store_id))
            .expected_last_sequence(self.stream_seq)
            .header(nats::KIND, kind)
            .header(nats::WRITER, self.member.store_id.as_str())
            .header(nats::KEY, key.to_string().as_str())
            .header(nats::NODE, self.member.node().as_str());
        let refused = |e: async_nats::jetstream::context::PublishError| {
            match e.kind() {
            PublishErrorKind::WrongLastSequence => Refused::Fenced(format!(
                "the fleet's stream {} is past sequence {}, where this writer left it: another writer \
                 published to it",
                nats.stream_name, self.stream_seq
            )),
            _ => Refused::Unavailable(e.to_string()),
        }
        };
        let sent = async {
            nats.jetstream
                .send_publish(nats.journal_subject.clone(), message)
                .await?
                .await
        };
        match sent.await {
            Ok(ack) => Ok(ack.sequence),
            Err(e) if e.kind() == PublishErrorKind::WrongLastSequence => {
                // An attempt that timed out may have landed after all (past the de-duplication window, a retry
                // is not recognised as a copy): then the stream's last message is this very one.
                match self.own_tail(key, kind).await {
                    Some(seq) => Ok(seq),
                    None => Err(refused(e)),
                }
            }
            Err(e) => Err(refused(e)),
        }
    }

    /// The stream sequence of the stream's last message when this writer published it as `key`, `kind`.
    async fn own_tail(&self, key: u64, kind: &str) -> Option<u64> {
        let nats = &self.member.nats;
        let stream = nats.stream().await.ok()?;
        let last = stream
            .get_last_raw_message_by_subject(&nats.journal_subject)
            .await
            .ok()?;
        let header = |name: &str| last.headers.get(name).map(|v| v.as_str().to_string());
        let ours = header(nats::WRITER).as_deref() == Some(self.member.store_id.as_str())
            && header(nats::KEY) == Some(key.to_string())
            && header(nats::KIND).as_deref() == Some(kind);
        ours.then_some(last.sequence)
    }

    /// Hashes and checkpoints whose record is out.
    async fn side_items(&mut self) {
        let waiting = std::mem::take(&mut self.waiting);
        for item in waiting {
            let covers = match &item {
                SideItem::Hash { covers, .. } | SideItem::Bundle { covers, .. } => *covers,
            };
            if covers > self.key {
                self.waiting.push(item);
                continue;
            }
            // The stream sequence of the record the item stands after: the newest published when that is
            // the record (or no record has been published since), else looked up.
            let seq = if covers == self.key {
                Some(self.stream_seq)
            } else {
                self.recent.get(&covers).copied()
            };
            let Some(seq) = seq else {
                tracing::debug!(
                    covers,
                    "dropped a fleet hash or checkpoint older than the recent window"
                );
                continue;
            };
            match item {
                SideItem::Hash { hash, .. } => self.publish_hash(covers, seq, hash).await,
                SideItem::Bundle { bundle, .. } => self.upload_checkpoint(seq, *bundle).await,
            }
        }
    }

    async fn publish_hash(&mut self, covers: u64, covers_seq: u64, hash: String) {
        let Ok(payload) = serde_json::to_vec(&HashMessage { covers_seq, hash }) else {
            return;
        };
        let mut backoff = Duration::from_millis(50);
        for _ in 0..8 {
            match self.send(covers, nats::KIND_HASH, payload.clone()).await {
                Ok(seq) => {
                    self.stream_seq = seq;
                    if let Err(e) = self.fleet.mark_published(seq, self.key) {
                        tracing::warn!(error = %e, "cannot record the fleet position");
                    }
                    return;
                }
                Err(Refused::Fenced(reason)) => {
                    self.outbound.fence(reason.clone());
                    self.member.state.diverge(reason);
                    return;
                }
                Err(Refused::Unavailable(_)) => {
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(Duration::from_secs(2));
                }
            }
        }
        tracing::warn!(
            covers_seq,
            "gave up publishing a network hash (NATS unreachable)"
        );
    }

    async fn upload_checkpoint(&mut self, stream_seq: u64, bundle: crate::store::fleet::Bundle) {
        let file = BundleFile {
            writer: self.member.store_id.clone(),
            stream_seq,
            bundle,
        };
        let bytes = match encode(&file) {
            Ok(b) => b,
            Err(e) => {
                tracing::error!(error = %e, "cannot encode a fleet checkpoint");
                return;
            }
        };
        match self
            .member
            .nats
            .put_object(nats::CHECKPOINT_OBJECT, &bytes)
            .await
        {
            Ok(()) => {
                tracing::info!(
                    stream_seq,
                    bytes = bytes.len(),
                    views = file.bundle.views.len(),
                    "fleet checkpoint uploaded"
                );
                self.member.state.checkpoint_uploaded(stream_seq);
                // New replicas start from this checkpoint, which no longer names forgotten views.
                for id in std::mem::take(&mut self.forgotten) {
                    if let Err(e) = self.member.nats.delete_object(&nats::view_object(id)).await {
                        tracing::warn!(error = %e, id, "cannot delete a forgotten view's crops");
                    }
                }
            }
            Err(e) => tracing::warn!(error = %e, "cannot upload a fleet checkpoint"),
        }
    }
}

enum Refused {
    Fenced(String),
    Unavailable(String),
}
