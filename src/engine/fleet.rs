//! The engine's side of a fleet: what a replica does with the writer's batches, the refusal of writes on a
//! replica, and the fleet's place in statistics.

use crate::error::Result;
use crate::fleet::status::{role_name, FleetStatus, WriterRef};
use crate::store::fleet::FleetRecord;
use crate::store::views::ViewCrops;

use super::Engine;

/// Applies replicated batches through the engine's learner, and a replicated temperature to its answers.
pub struct Replay(pub Engine);

impl crate::fleet::follower::Replay for Replay {
    async fn apply(
        &self,
        record: FleetRecord,
        crops: Vec<Option<ViewCrops>>,
        stream_seq: u64,
    ) -> Result<Option<String>> {
        let temperature = record.temperature;
        let hash = self
            .0
            .learner()
            .replicate(record, crops, stream_seq)
            .await?;
        if let Some(t) = temperature {
            self.0.set_temperature(t, true);
        }
        Ok(hash)
    }
}

impl Engine {
    pub fn fleet(&self) -> Option<&std::sync::Arc<crate::fleet::Member>> {
        self.inner.fleet.as_ref()
    }

    /// Refuses a change on a replica (naming the writer) or on a fenced writer; every mutating engine call
    /// asks first, so nothing is half done.
    pub fn check_writable(&self) -> Result<()> {
        self.learner().check_writable()
    }

    /// Where this server stands in its fleet; `with_hash` adds the network's hash (a pass over the whole
    /// network after each change, so pollers may leave it out).
    pub fn fleet_status(&self, with_hash: bool) -> FleetStatus {
        let Some(member) = &self.inner.fleet else {
            return FleetStatus::standalone();
        };
        let report = member.state.report();
        let fenced = member.outbound().and_then(|o| o.fenced());
        let writer = match member.outbound() {
            Some(_) => Some(WriterRef {
                node: member.node(),
                url: member.advertise(),
            }),
            None => member.peers.writer(),
        };
        FleetStatus {
            enabled: true,
            role: Some(role_name(member.role).into()),
            node: Some(member.node()),
            fleet: Some(member.fleet.clone()),
            ack: Some(
                match member.ack {
                    crate::config::FleetAck::Local => "local",
                    crate::config::FleetAck::Fleet => "fleet",
                }
                .into(),
            ),
            writer,
            stream_last_seq: Some(report.stream_last_seq),
            position: Some(report.position),
            pending: Some(report.pending),
            lag_ms: report.lag_ms,
            state_hash: with_hash.then(|| self.learner().state_hash()),
            hash_checks: Some(report.hash_checks),
            diverged: Some(report.diverged || fenced.is_some()),
            divergence: report.divergence.or(fenced.clone()),
            fenced: Some(fenced.is_some()),
            bootstraps: Some(report.bootstraps),
            checkpoint_seq: report.checkpoint_seq,
            unreachable: report.unreachable,
            ready: Some(member.readiness().is_ok()),
            peers: Some(member.peers.report()),
        }
    }
}
