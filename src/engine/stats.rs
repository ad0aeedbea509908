//! Storage and learner statistics for operators.

use serde::Serialize;

use super::Engine;
use crate::error::Result;

#[derive(Debug, Clone, Serialize, Default)]
pub struct StatsReport {
    pub classes: u64,
    pub nodes: u64,
    pub edges: u64,
    pub stored_views: u64,
    pub bytes_on_disk: u64,
    pub schema_version: u32,
    pub uptime_seconds: f64,
    pub model_id: String,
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

pub(super) fn collect(engine: &Engine) -> Result<StatsReport> {
    let store = engine.store();
    Ok(StatsReport {
        classes: 0,
        nodes: 0,
        edges: 0,
        stored_views: store.tree("views")?.len() as u64,
        bytes_on_disk: store.bytes_on_disk(),
        schema_version: store.schema_version(),
        uptime_seconds: engine.uptime_seconds(),
        model_id: store.model_id()?.unwrap_or_default(),
    })
}

pub(super) fn classes(_engine: &Engine) -> Result<Vec<ClassInfo>> {
    Ok(Vec::new())
}
