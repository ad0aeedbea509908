//! Replication across a fleet (`GET /v1/fleet`, and the `fleet` of `/v1/stats`).

use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use crate::fleet::status;

/// This member's place in its fleet.
#[derive(Serialize, ToSchema)]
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

impl From<status::FleetStatus> for FleetStatus {
    fn from(value: status::FleetStatus) -> Self {
        let status::FleetStatus {
            enabled,
            role,
            node,
            fleet,
            ack,
            writer,
            stream_last_seq,
            position,
            pending,
            lag_ms,
            state_hash,
            hash_checks,
            diverged,
            divergence,
            fenced,
            bootstraps,
            checkpoint_seq,
            unreachable,
            ready,
            peers,
        } = value;
        Self {
            enabled,
            role,
            node,
            fleet,
            ack,
            writer: writer.map(Into::into),
            stream_last_seq,
            position,
            pending,
            lag_ms: lag_ms.map(Into::into),
            state_hash,
            hash_checks: hash_checks.map(Into::into),
            diverged,
            divergence,
            fenced,
            bootstraps,
            checkpoint_seq,
            unreachable,
            ready,
            peers: peers.map(|v| v.into_iter().map(Into::into).collect()),
        }
    }
}

/// Replica lag: from the writer's local commit to the batch applied here, in milliseconds, over the last
/// 1,024 batches. Members on different machines add their clock offset to it.
#[derive(Serialize, ToSchema)]
pub struct LagReport {
    pub last: f64,
    pub p50: f64,
    pub p99: f64,
    pub samples: u64,
}

impl From<status::LagReport> for LagReport {
    fn from(value: status::LagReport) -> Self {
        let status::LagReport {
            last,
            p50,
            p99,
            samples,
        } = value;
        Self {
            last,
            p50,
            p99,
            samples,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct HashChecks {
    pub matched: u64,
    pub mismatched: u64,
    /// Stream sequence of the last batch whose hash was compared.
    pub last_seq: Option<u64>,
}

impl From<status::HashChecks> for HashChecks {
    fn from(value: status::HashChecks) -> Self {
        let status::HashChecks {
            matched,
            mismatched,
            last_seq,
        } = value;
        Self {
            matched,
            mismatched,
            last_seq,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct WriterRef {
    pub node: String,
    pub url: String,
}

impl From<status::WriterRef> for WriterRef {
    fn from(value: status::WriterRef) -> Self {
        let status::WriterRef { node, url } = value;
        Self { node, url }
    }
}

/// Another member as its heartbeats describe it.
#[derive(Serialize, ToSchema)]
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

impl From<status::PeerReport> for PeerReport {
    fn from(value: status::PeerReport) -> Self {
        let status::PeerReport {
            node,
            role,
            url,
            position,
            pending,
            lag_ms_p50,
            lag_ms_p99,
            diverged,
            ready,
            seen_ms_ago,
        } = value;
        Self {
            node,
            role,
            url,
            position,
            pending,
            lag_ms_p50,
            lag_ms_p99,
            diverged,
            ready,
            seen_ms_ago,
        }
    }
}

#[derive(Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct FleetQuery {
    /// Include the network's SHA-256 (default true; a pass over the whole network after each change)
    pub hash: Option<bool>,
}
