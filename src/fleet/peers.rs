//! Heartbeats: every member says once a second who it is, where it is reachable and how far it has got, on
//! a core NATS subject (nothing is stored). That is how a replica knows the writer's URL and how the writer's
//! statistics list its replicas and their lag.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::StreamExt;
use parking_lot::Mutex;
use serde::{Deserialize, Serialize};

use super::status::{role_name, PeerReport, WriterRef};
use super::Member;

const EVERY: Duration = Duration::from_secs(1);
/// Members not heard from for this long are no longer listed.
const FORGET_AFTER: Duration = Duration::from_secs(300);

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Heartbeat {
    node: String,
    role: String,
    url: String,
    position: u64,
    pending: u64,
    lag_ms_p50: Option<f64>,
    lag_ms_p99: Option<f64>,
    diverged: bool,
    ready: bool,
}

#[derive(Default)]
pub struct Peers {
    seen: Mutex<BTreeMap<String, (Heartbeat, Instant)>>,
}

impl Peers {
    /// The writer, as last heard from.
    pub fn writer(&self) -> Option<WriterRef> {
        self.seen
            .lock()
            .values()
            .filter(|(h, _)| h.role == "writer")
            .max_by_key(|(_, at)| *at)
            .map(|(h, _)| WriterRef {
                node: h.node.clone(),
                url: h.url.clone(),
            })
    }

    pub fn report(&self) -> Vec<PeerReport> {
        let mut seen = self.seen.lock();
        seen.retain(|_, (_, at)| at.elapsed() < FORGET_AFTER);
        seen.values()
            .map(|(h, at)| PeerReport {
                node: h.node.clone(),
                role: h.role.clone(),
                url: h.url.clone(),
                position: h.position,
                pending: h.pending,
                lag_ms_p50: h.lag_ms_p50,
                lag_ms_p99: h.lag_ms_p99,
                diverged: h.diverged,
                ready: h.ready,
                seen_ms_ago: at.elapsed().as_millis() as u64,
            })
            .collect()
    }

    fn heard(&self, heartbeat: Heartbeat) {
        let mut seen = self.seen.lock();
        seen.insert(heartbeat.node.clone(), (heartbeat, Instant::now()));
        crate::telemetry::metrics().set_fleet_peers(seen.len());
    }
}

/// Sends this member's heartbeat every second and records everyone else's, until the process ends.
pub async fn run(member: Arc<Member>) {
    let listener = {
        let member = member.clone();
        async move {
            loop {
                match member
                    .nats
                    .client
                    .subscribe(member.nats.heartbeat_subject.clone())
                    .await
                {
                    Ok(mut subscription) => {
                        while let Some(message) = subscription.next().await {
                            match serde_json::from_slice::<Heartbeat>(&message.payload) {
                                Ok(h) if h.node != member.node() => member.peers.heard(h),
                                Ok(_) => {}
                                Err(e) => {
                                    tracing::debug!(error = %e, "ignored a malformed heartbeat")
                                }
                            }
                        }
                    }
                    Err(e) => tracing::warn!(error = %e, "cannot subscribe to fleet heartbeats"),
                }
                tokio::time::sleep(EVERY).await;
            }
        }
    };
    tokio::spawn(listener);
    let mut tick = tokio::time::interval(EVERY);
    loop {
        tick.tick().await;
        let report = member.state.report();
        let heartbeat = Heartbeat {
            node: member.node(),
            role: role_name(member.role).into(),
            url: member.advertise(),
            position: report.position,
            pending: report.pending,
            lag_ms_p50: report.lag_ms.map(|l| l.p50),
            lag_ms_p99: report.lag_ms.map(|l| l.p99),
            diverged: report.diverged,
            ready: member.readiness().is_ok(),
        };
        if let Ok(bytes) = serde_json::to_vec(&heartbeat) {
            // Best effort: a heartbeat lost while NATS is away is replaced a second later.
            let _ = member
                .nats
                .client
                .publish(member.nats.heartbeat_subject.clone(), bytes.into())
                .await;
        }
    }
}
