//! The service's figures: statistics (`/v1/stats`), their history, the audit trail, and the change marks
//! the event stream sends.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::calibration::CalibrationReport;
use super::fleet::FleetStatus;
use crate::engine::{audit, changes, stats};
use crate::store::{self, counters, history};

#[derive(Serialize, ToSchema)]
pub struct StatsReport {
    /// Categories known to the learner.
    pub classes: u64,
    /// Finest labels (instances where given, otherwise categories).
    pub labels: u64,
    pub nodes: u64,
    pub edges: u64,
    pub stored_views: u64,
    /// Bytes of the stored crops and their features.
    pub view_bytes: u64,
    pub bytes_on_disk: u64,
    /// How much of the store is live and how much `lore compact` would free.
    pub storage: StorageUsage,
    pub schema_version: u32,
    pub uptime_seconds: f64,
    pub model_id: String,
    pub inputs_learned: u64,
    pub learner: LearnerCounters,
    pub per_class: Vec<ClassStorage>,
    pub accuracy: CounterReport,
    pub unknowns: UnknownQueueStats,
    pub calibration: CalibrationReport,
    pub sessions: SessionStats,
    /// Recent mutations and who made them.
    pub mutations: AuditSummary,
    /// This server's place in its fleet (`GET /v1/fleet` without the network hash); `null` when it stands
    /// alone.
    pub fleet: Option<FleetStatus>,
}

impl From<stats::StatsReport> for StatsReport {
    fn from(value: stats::StatsReport) -> Self {
        let stats::StatsReport {
            classes,
            labels,
            nodes,
            edges,
            stored_views,
            view_bytes,
            bytes_on_disk,
            storage,
            schema_version,
            uptime_seconds,
            model_id,
            inputs_learned,
            learner,
            per_class,
            accuracy,
            unknowns,
            calibration,
            sessions,
            mutations,
            fleet,
        } = value;
        Self {
            classes,
            labels,
            nodes,
            edges,
            stored_views,
            view_bytes,
            bytes_on_disk,
            storage: storage.into(),
            schema_version,
            uptime_seconds,
            model_id,
            inputs_learned,
            learner: learner.into(),
            per_class: per_class.into_iter().map(Into::into).collect(),
            accuracy: accuracy.into(),
            unknowns: unknowns.into(),
            calibration: calibration.into(),
            sessions: sessions.into(),
            mutations: mutations.into(),
            fleet: fleet.map(Into::into),
        }
    }
}

/// How the bytes on disk divide into live records and garbage sled has not reclaimed.
#[derive(Serialize, ToSchema)]
pub struct StorageUsage {
    /// sled's files (the log, its snapshots and blobs) plus the views' crop files.
    pub on_disk_bytes: u64,
    /// Key plus value bytes of every record in every tree, plus the crop files of stored views (measured at
    /// most every 30 seconds).
    pub live_bytes: u64,
    /// On-disk bytes beyond the live ones: an upper bound of what `lore compact` frees, since sled's fresh copy
    /// of a store takes more than its live bytes too.
    pub reclaimable_bytes: u64,
}

impl From<store::StorageUsage> for StorageUsage {
    fn from(value: store::StorageUsage) -> Self {
        let store::StorageUsage {
            on_disk_bytes,
            live_bytes,
            reclaimable_bytes,
        } = value;
        Self {
            on_disk_bytes,
            live_bytes,
            reclaimable_bytes,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct LearnerCounters {
    pub inserted: u64,
    pub updated: u64,
    pub conflicts: u64,
    pub splits: u64,
    pub noise_removed: u64,
    pub metric_refreshes: u64,
    pub index_active: bool,
}

impl From<stats::LearnerCounters> for LearnerCounters {
    fn from(value: stats::LearnerCounters) -> Self {
        let stats::LearnerCounters {
            inserted,
            updated,
            conflicts,
            splits,
            noise_removed,
            metric_refreshes,
            index_active,
        } = value;
        Self {
            inserted,
            updated,
            conflicts,
            splits,
            noise_removed,
            metric_refreshes,
            index_active,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ClassStorage {
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub instance: Option<String>,
    pub nodes: u64,
    pub inputs: u64,
    pub views: u64,
    pub view_bytes: u64,
}

impl From<stats::ClassStorage> for ClassStorage {
    fn from(value: stats::ClassStorage) -> Self {
        let stats::ClassStorage {
            category,
            instance,
            nodes,
            inputs,
            views,
            view_bytes,
        } = value;
        Self {
            category,
            instance,
            nodes,
            inputs,
            views,
            view_bytes,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct CounterReport {
    pub classifications: u64,
    pub corrections: u64,
    /// Corrections whose right answer was this category (it was missed).
    pub corrected_to: BTreeMap<String, u64>,
    /// Corrections where the robot had answered this category (a false positive).
    pub mistaken_for: BTreeMap<String, u64>,
    /// Queued unknowns a tutor labelled (each also counts as a correction of an unknown answer).
    pub unknowns_labelled: u64,
    pub unknowns_dismissed: u64,
    /// Queued unknowns dropped, oldest first, because the queue was full.
    pub unknowns_evicted: u64,
}

impl From<counters::CounterReport> for CounterReport {
    fn from(value: counters::CounterReport) -> Self {
        let counters::CounterReport {
            classifications,
            corrections,
            corrected_to,
            mistaken_for,
            unknowns_labelled,
            unknowns_dismissed,
            unknowns_evicted,
        } = value;
        Self {
            classifications,
            corrections,
            corrected_to,
            mistaken_for,
            unknowns_labelled,
            unknowns_dismissed,
            unknowns_evicted,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct UnknownQueueStats {
    pub queued: u64,
    pub capacity: u64,
}

impl From<stats::UnknownQueueStats> for UnknownQueueStats {
    fn from(value: stats::UnknownQueueStats) -> Self {
        let stats::UnknownQueueStats { queued, capacity } = value;
        Self { queued, capacity }
    }
}

/// Open sessions and the memory they hold.
#[derive(Serialize, ToSchema)]
pub struct SessionStats {
    pub teaching: u64,
    pub observation: u64,
    /// Bytes they hold: crops, features, private networks.
    pub memory_bytes: u64,
    /// `--session-memory-bytes`.
    pub memory_budget_bytes: u64,
}

impl From<stats::SessionStats> for SessionStats {
    fn from(value: stats::SessionStats) -> Self {
        let stats::SessionStats {
            teaching,
            observation,
            memory_bytes,
            memory_budget_bytes,
        } = value;
        Self {
            teaching,
            observation,
            memory_bytes,
            memory_budget_bytes,
        }
    }
}

/// Who changed what lately, for `/v1/stats`.
#[derive(Serialize, ToSchema)]
pub struct AuditSummary {
    /// The newest mutations, newest first.
    pub recent: Vec<AuditEntry>,
    /// Mutations per actor among the records kept (the newest 10,000).
    pub per_actor: BTreeMap<String, u64>,
}

impl From<audit::AuditSummary> for AuditSummary {
    fn from(value: audit::AuditSummary) -> Self {
        let audit::AuditSummary { recent, per_actor } = value;
        Self {
            recent: recent.into_iter().map(Into::into).collect(),
            per_actor,
        }
    }
}

/// One mutation.
#[derive(Serialize, ToSchema)]
pub struct AuditEntry {
    /// Increasing with time; pass as `before` for the next page.
    pub id: u64,
    /// Unix seconds.
    pub at: u64,
    /// The key's name (or certificate subject, or `anonymous`), never the key.
    pub actor: String,
    /// `learn_examples`, `correct`, `forget`, `label_unknown`, `dismiss_unknown`, `open_teach`, `commit_teach`,
    /// `abort_teach`, `fit_calibration`, `open_observation`, `close_observation`.
    pub operation: String,
    /// What it acted on.
    pub target: String,
    /// The learner journal sequence number of the mutation's (first) entry, when it wrote one.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub journal_seq: Option<u64>,
}

impl From<audit::AuditEntry> for AuditEntry {
    fn from(value: audit::AuditEntry) -> Self {
        let audit::AuditEntry {
            id,
            at,
            actor,
            operation,
            target,
            journal_seq,
        } = value;
        Self {
            id,
            at,
            actor,
            operation,
            target,
            journal_seq,
        }
    }
}

/// The service's size at one moment.
#[derive(Serialize, ToSchema)]
pub struct HistoryPoint {
    /// Unix seconds.
    pub at: u64,
    pub classes: u64,
    pub labels: u64,
    pub nodes: u64,
    pub stored_views: u64,
    pub view_bytes: u64,
    pub bytes_on_disk: u64,
    pub unknowns_queued: u64,
    pub inputs_learned: u64,
    pub corrections: u64,
}

impl From<history::HistoryPoint> for HistoryPoint {
    fn from(value: history::HistoryPoint) -> Self {
        let history::HistoryPoint {
            at,
            classes,
            labels,
            nodes,
            stored_views,
            view_bytes,
            bytes_on_disk,
            unknowns_queued,
            inputs_learned,
            corrections,
        } = value;
        Self {
            at,
            classes,
            labels,
            nodes,
            stored_views,
            view_bytes,
            bytes_on_disk,
            unknowns_queued,
            inputs_learned,
            corrections,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ChangeMarks {
    /// Changes applied to the network since the service started (learning, forgetting, refreshes).
    pub generation: u64,
    pub nodes: u64,
    pub stored_views: u64,
    /// Crops waiting in the unknown queue.
    pub unknowns: u64,
    /// Changes to the queue since start (queued, seen again, labelled, dismissed, evicted): moves even when
    /// one crop leaves as another arrives and the length stays.
    pub unknown_changes: u64,
    /// Open teaching sessions.
    pub teaching: u64,
    /// Open observation sessions.
    pub observation: u64,
    /// Sessions of either kind opened, closed or expired, and views they took, since start: moves whenever an
    /// open session moves.
    pub session_changes: u64,
}

impl From<changes::ChangeMarks> for ChangeMarks {
    fn from(value: changes::ChangeMarks) -> Self {
        let changes::ChangeMarks {
            generation,
            nodes,
            stored_views,
            unknowns,
            unknown_changes,
            teaching,
            observation,
            session_changes,
        } = value;
        Self {
            generation,
            nodes,
            stored_views,
            unknowns,
            unknown_changes,
            teaching,
            observation,
            session_changes,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct AuditList {
    /// Newest first.
    pub mutations: Vec<AuditEntry>,
}

impl From<Vec<audit::AuditEntry>> for AuditList {
    fn from(mutations: Vec<audit::AuditEntry>) -> Self {
        Self {
            mutations: mutations.into_iter().map(Into::into).collect(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct History {
    /// Oldest first; the last point is the service now.
    pub points: Vec<HistoryPoint>,
}

impl From<Vec<history::HistoryPoint>> for History {
    fn from(points: Vec<history::HistoryPoint>) -> Self {
        Self {
            points: points.into_iter().map(Into::into).collect(),
        }
    }
}

/// The largest `since` taken: the largest integer a JavaScript client reads exactly.
pub const MAX_SINCE: u64 = (1 << 53) - 1;

#[derive(Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct HistoryQuery {
    /// Only points taken at or after this time (unix seconds)
    // [`MAX_SINCE`]: the attribute takes only a literal.
    #[param(maximum = 9007199254740991_u64)]
    pub since: Option<u64>,
}

#[derive(Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct AuditQuery {
    /// Only this actor's mutations (a key name, certificate subject or `anonymous`)
    pub actor: Option<String>,
    /// Most entries (default 100)
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<u64>,
    /// Only entries older than this id (the last id of the previous page)
    pub before: Option<u64>,
}
