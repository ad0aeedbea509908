//! Where a member stands in its fleet, for `/v1/fleet`, `/v1/stats`, `/readyz`, metrics and heartbeats.

use std::collections::VecDeque;

use parking_lot::Mutex;
use serde::{Deserialize, Serialize};

use crate::config::FleetRole;

/// Lags kept for the percentiles.
const LAG_WINDOW: usize = 1024;

#[derive(Debug, Default)]
struct Inner {
    stream_last_seq: u64,
    position: u64,
    pending: u64,
    lags_ms: VecDeque<f64>,
    matched: u64,
    mismatched: u64,
    last_hash_seq: Option<u64>,
    diverged: Option<String>,
    bootstraps: u64,
    checkpoint_seq: Option<u64>,
    /// A replica has applied everything the stream held at least once since start.
    caught_up: bool,
    /// Why the stream cannot be reached now, if it cannot.
    unreachable: Option<String>,
}

/// The moving parts, updated by the publisher or the follower.
#[derive(Default)]
pub struct State {
    inner: Mutex<Inner>,
}

impl State {
    pub fn set_position(&self, position: u64, stream_last_seq: u64, pending: u64) {
        let mut s = self.inner.lock();
        s.position = position;
        s.stream_last_seq = stream_last_seq.max(position);
        s.pending = pending;
        if pending == 0 {
            s.caught_up = true;
        }
        let metrics = crate::telemetry::metrics();
        metrics.set_fleet_position(position, s.stream_last_seq, pending);
    }

    pub fn position(&self) -> u64 {
        self.inner.lock().position
    }

    pub fn observe_lag(&self, lag_ms: f64) {
        let mut s = self.inner.lock();
        if s.lags_ms.len() == LAG_WINDOW {
            s.lags_ms.pop_front();
        }
        s.lags_ms.push_back(lag_ms);
        crate::telemetry::metrics().observe_fleet_lag(lag_ms / 1000.0);
    }

    pub fn hash_checked(&self, seq: u64, matched: bool, detail: impl FnOnce() -> String) {
        let mut s = self.inner.lock();
        s.last_hash_seq = Some(seq);
        if matched {
            s.matched += 1;
        } else {
            s.mismatched += 1;
            s.diverged.get_or_insert_with(detail);
        }
        crate::telemetry::metrics().count_fleet_hash_check(matched);
        if !matched {
            crate::telemetry::metrics().set_fleet_diverged(true);
        }
    }

    /// A replica that cannot go on following (a gap in the stream, a batch it cannot apply).
    pub fn diverge(&self, reason: String) {
        let mut s = self.inner.lock();
        s.diverged.get_or_insert(reason);
        crate::telemetry::metrics().set_fleet_diverged(true);
    }

    pub fn diverged(&self) -> Option<String> {
        self.inner.lock().diverged.clone()
    }

    pub fn bootstrapped(&self, checkpoint_seq: u64) {
        let mut s = self.inner.lock();
        s.bootstraps += 1;
        s.checkpoint_seq = Some(checkpoint_seq);
    }

    pub fn checkpoint_uploaded(&self, stream_seq: u64) {
        self.inner.lock().checkpoint_seq = Some(stream_seq);
    }

    pub fn set_unreachable(&self, reason: Option<String>) {
        self.inner.lock().unreachable = reason;
    }

    pub fn readiness(&self, role: FleetRole) -> std::result::Result<(), String> {
        let s = self.inner.lock();
        if let Some(reason) = &s.diverged {
            return Err(format!("diverged from the writer: {reason}"));
        }
        if role == FleetRole::Replica && !s.caught_up {
            return Err(format!(
                "catching up with the fleet: at {} of {}",
                s.position, s.stream_last_seq
            ));
        }
        Ok(())
    }

    pub fn report(&self) -> StateReport {
        let s = self.inner.lock();
        StateReport {
            stream_last_seq: s.stream_last_seq,
            position: s.position,
            pending: s.pending,
            lag_ms: lag_report(&s.lags_ms),
            hash_checks: HashChecks {
                matched: s.matched,
                mismatched: s.mismatched,
                last_seq: s.last_hash_seq,
            },
            diverged: s.diverged.is_some(),
            divergence: s.diverged.clone(),
            bootstraps: s.bootstraps,
            checkpoint_seq: s.checkpoint_seq,
            unreachable: s.unreachable.clone(),
        }
    }
}

fn lag_report(lags: &VecDeque<f64>) -> Option<LagReport> {
    let last = *lags.back()?;
    let mut sorted: Vec<f64> = lags.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
    Some(LagReport {
        last,
        p50: at(0.5),
        p99: at(0.99),
        samples: sorted.len() as u64,
    })
}

pub struct StateReport {
    pub stream_last_seq: u64,
    pub position: u64,
    pub pending: u64,
    pub lag_ms: Option<LagReport>,
    pub hash_checks: HashChecks,
    pub diverged: bool,
    pub divergence: Option<String>,
    pub bootstraps: u64,
    pub checkpoint_seq: Option<u64>,
    pub unreachable: Option<String>,
}

/// Replica lag: from the writer's local commit to the batch applied here, in milliseconds, over the last
/// 1,024 batches. Members on different machines add their clock offset to it.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct LagReport {
    pub last: f64,
    pub p50: f64,
    pub p99: f64,
    pub samples: u64,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct HashChecks {
    pub matched: u64,
    pub mismatched: u64,
    /// Stream sequence of the last batch whose hash was compared.
    pub last_seq: Option<u64>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct WriterRef {
    pub node: String,
    pub url: String,
}

/// Another member as its heartbeats describe it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PeerReport {
    pub node: String,
    pub role: String,
    pub url: String,
    pub position: u64,
    pub pending: u64,
    pub lag_ms_p50: Option<f64>,
    pub lag_ms_p99: Option<f64>,
    pub diverged: bool,
    pub ready: bool,
    pub seen_ms_ago: u64,
}

/// This member's place in its fleet.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct FleetStatus {
    /// False when the server stands alone (no `--fleet`); every other field is then absent.
    pub enabled: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub role: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub node: Option<String>,
    /// `--fleet-name`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fleet: Option<String>,
    /// `fleet` or `local`: when this member's writes are answered (a writer's setting).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ack: Option<String>,
    /// The member taking writes; this one on a writer, from heartbeats on a replica (`null` until seen).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub writer: Option<WriterRef>,
    /// The newest stream sequence this member knows of.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stream_last_seq: Option<u64>,
    /// Writer: the last sequence the stream acknowledged; replica: the last one applied.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position: Option<u64>,
    /// Writer: committed batches the stream has not acknowledged yet; replica: stream messages not yet
    /// applied.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pending: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lag_ms: Option<LagReport>,
    /// SHA-256 of this member's network now (left out when asked with `hash=false`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub state_hash: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hash_checks: Option<HashChecks>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diverged: Option<bool>,
    /// Why this member stopped trusting its state, when it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub divergence: Option<String>,
    /// Whether another writer took the stream over from this one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fenced: Option<bool>,
    /// Checkpoints a replica started from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bootstraps: Option<u64>,
    /// Stream sequence of the last checkpoint put in the object store (writer) or started from (replica).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint_seq: Option<u64>,
    /// Why NATS cannot be reached now, when it cannot.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unreachable: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ready: Option<bool>,
    /// The other members heard from in the last five minutes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peers: Option<Vec<PeerReport>>,
}

impl FleetStatus {
    pub fn standalone() -> Self {
        Self::default()
    }
}

pub fn role_name(role: FleetRole) -> &'static str {
    match role {
        FleetRole::Writer => "writer",
        FleetRole::Replica => "replica",
    }
}
