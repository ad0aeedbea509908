//! Storage and learner statistics for operators.

use std::collections::BTreeMap;

use serde::Serialize;

use super::Engine;
use crate::error::Result;
use crate::store::counters::CounterReport;
use crate::store::StorageUsage;
use crate::telemetry::Gauges;

#[derive(Debug, Clone, Serialize)]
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
    pub calibration: super::calibration::CalibrationReport,
    pub sessions: SessionStats,
    /// Recent mutations and who made them.
    pub mutations: super::audit::AuditSummary,
    /// This server's place in its fleet (`GET /v1/fleet` without the network hash); `null` when it stands
    /// alone.
    pub fleet: Option<crate::fleet::FleetStatus>,
}

/// Open sessions and the memory they hold.
#[derive(Debug, Clone, Serialize, Default)]
pub struct SessionStats {
    pub teaching: u64,
    pub observation: u64,
    /// Bytes they hold: crops, features, private networks.
    pub memory_bytes: u64,
    /// `--session-memory-bytes`.
    pub memory_budget_bytes: u64,
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct UnknownQueueStats {
    pub queued: u64,
    pub capacity: u64,
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct LearnerCounters {
    pub inserted: u64,
    pub updated: u64,
    pub conflicts: u64,
    pub splits: u64,
    pub noise_removed: u64,
    pub metric_refreshes: u64,
    pub index_active: bool,
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct ClassStorage {
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    pub nodes: u64,
    pub inputs: u64,
    pub views: u64,
    pub view_bytes: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ClassInfo {
    pub category: String,
    pub nodes: u64,
    pub instances: Vec<InstanceInfo>,
}

#[derive(Debug, Clone, Serialize)]
pub struct InstanceInfo {
    pub instance: String,
    pub nodes: u64,
}

pub(super) type LabelKey = (String, Option<String>);

pub(super) fn gauges(engine: &Engine) -> Gauges {
    let storage = engine.store().usage().unwrap_or_else(|e| {
        tracing::warn!(error = %e, "cannot measure the store's live bytes");
        StorageUsage::default()
    });
    Gauges {
        bytes_on_disk: engine.store().bytes_on_disk(),
        store_live_bytes: storage.live_bytes,
        store_reclaimable_bytes: storage.reclaimable_bytes,
        nodes: engine.learner().read().node_count() as u64,
        stored_views: engine.learner().store().stored_views(),
        unknowns_queued: engine.unknowns().len() as u64,
        calibration_evidence: engine.learner().store().evidence().len() as u64,
        session_memory_bytes: engine.session_memory().held(),
        session_memory_budget_bytes: engine.session_memory().budget(),
        teaching_sessions: engine.teaching().len() as u64,
        observation_sessions: engine.observations().len() as u64,
        inference_queue_requests: engine.perceiver().features.queue_len() as u64,
        inference_queue_images: engine.perceiver().features.queued_images() as u64,
        inference_queue_capacity: engine.perceiver().features.config().queue_capacity as u64,
    }
}

/// Nodes, inputs and stored views of every label the learner or the view store knows.
pub(super) fn per_label(
    engine: &Engine,
    learner_stats: &lore_learner::SoinnStats,
) -> BTreeMap<LabelKey, ClassStorage> {
    let mut per_class: BTreeMap<LabelKey, ClassStorage> = learner_stats
        .classes
        .iter()
        .map(|c| {
            (
                (c.label.category.clone(), c.label.instance.clone()),
                ClassStorage {
                    category: c.label.category.clone(),
                    instance: c.label.instance.clone(),
                    nodes: c.nodes as u64,
                    inputs: c.inputs,
                    ..ClassStorage::default()
                },
            )
        })
        .collect();
    // Running totals kept by the view store: a statistics call (and every metrics scrape) reads no view.
    let totals = engine.learner().store().view_totals();
    for ((category, instance), (views, bytes)) in totals.per_label {
        let entry = per_class
            .entry((category.clone(), instance.clone()))
            .or_insert_with(|| ClassStorage {
                category,
                instance,
                ..ClassStorage::default()
            });
        entry.views = views;
        entry.view_bytes = bytes;
    }
    per_class
}

pub(super) fn collect(engine: &Engine) -> Result<StatsReport> {
    let store = engine.store();
    let learner_stats = engine.learner().read().stats();
    let per_class = per_label(engine, &learner_stats);
    let totals = engine.learner().store().view_totals();
    let categories: std::collections::BTreeSet<&str> = learner_stats
        .classes
        .iter()
        .map(|c| c.label.category.as_str())
        .collect();
    let c = &learner_stats.counters;
    Ok(StatsReport {
        fleet: engine.fleet().map(|_| engine.fleet_status(false)),
        classes: categories.len() as u64,
        labels: learner_stats.classes.len() as u64,
        nodes: learner_stats.nodes as u64,
        edges: learner_stats.edges as u64,
        stored_views: totals.views,
        view_bytes: totals.bytes,
        bytes_on_disk: store.bytes_on_disk(),
        storage: store.usage()?,
        schema_version: store.schema_version(),
        uptime_seconds: engine.uptime_seconds(),
        model_id: engine.model_id().to_string(),
        inputs_learned: learner_stats.inputs,
        learner: LearnerCounters {
            inserted: c.inserted,
            updated: c.updated,
            conflicts: c.conflicts,
            splits: c.splits,
            noise_removed: c.noise_removed,
            metric_refreshes: learner_stats.metric_refreshes,
            index_active: learner_stats.index_active,
        },
        per_class: per_class.into_values().collect(),
        accuracy: engine.counters().report()?,
        unknowns: UnknownQueueStats {
            queued: engine.unknowns().len() as u64,
            capacity: engine.config().unknown_capacity as u64,
        },
        calibration: engine.calibration(),
        sessions: SessionStats {
            teaching: engine.teaching().len() as u64,
            observation: engine.observations().len() as u64,
            memory_bytes: engine.session_memory().held(),
            memory_budget_bytes: engine.session_memory().budget(),
        },
        mutations: engine.audit_summary()?,
    })
}

pub(super) fn classes(engine: &Engine) -> Result<Vec<ClassInfo>> {
    let stats = engine.learner().read().stats();
    let mut by_category: BTreeMap<String, ClassInfo> = BTreeMap::new();
    for class in stats.classes {
        let info = by_category
            .entry(class.label.category.clone())
            .or_insert_with(|| ClassInfo {
                category: class.label.category.clone(),
                nodes: 0,
                instances: Vec::new(),
            });
        info.nodes += class.nodes as u64;
        if let Some(instance) = class.label.instance {
            info.instances.push(InstanceInfo {
                instance,
                nodes: class.nodes as u64,
            });
        }
    }
    Ok(by_category.into_values().collect())
}
