//! Supervised load-balancing SOINN: an online, incremental prototype network
//! over feature vectors, taught one labelled example at a time.
//!
//! The learning rule is the hybrid variant of the design notes: winner and
//! thresholds come from the nodes of the input's own (finest) label, and a
//! global check compares against the nearest node of another category. By
//! default a node is created when the input is both novel (outside the own
//! winners' similarity thresholds) and misclassified (another category's node
//! is closer); otherwise the own winner and its neighbours move towards it.
//! Edges join only nodes of one label; every `lambda` inputs of a label that
//! label is load-balanced, its density period closed and its noise nodes
//! removed, with protections so that no label ever vanishes.
//!
//! Distances are measured in the space chosen by [`Metric`]; with
//! [`Metric::Whitened`] a label with one node is exactly streaming LDA's class
//! mean, and further nodes appear only where the means fail. Call
//! [`Soinn::refresh_metric`] when the caller has idle time (or before an
//! evaluation): learning refreshes the whitening only each time the input count grows by a quarter.
//!
//! The parts, one job each: `types` and `config` hold the values the network
//! exchanges; `query` turns inputs into rows and finds nearest nodes; `learn`
//! is the learning step and `maintain` the per-label period; `nodes` keeps the
//! graph, the row matrix and the index in step; `classify` answers queries;
//! `state` saves and restores. Below them `metric` keeps the whitening statistics
//! (on the f64 triangle kernels of `packed`), `distance` holds the metric's
//! kernels, `space` the exact search over the rows (with the int8 `codes` that
//! narrow it) and `search` the approximate index, each building only on those
//! named before it.

mod background;
mod classify;
mod codes;
mod config;
mod distance;
pub mod graph;
mod heldout;
mod lanes;
mod learn;
mod maintain;
pub mod metric;
mod nodes;
mod packed;
mod query;
mod refresh;
pub mod search;
mod space;
mod state;
mod triangle;
mod types;

pub use refresh::PreparedRefresh;

/// The arithmetic the network's distances and whitening run on, for learners compared with it (streaming LDA,
/// nearest class mean, ...): summed in the same lanes and order, their scores differ from the network's only
/// where the methods do, never by rounding.
pub mod kernels {
    pub use super::lanes::{lane_sum, LANES};
    pub use super::packed::{cholesky_solve, tri};
}

pub use config::{InsertionRule, MismatchLevel, SoinnConfig};
pub use graph::{Node, NodeId};
pub use heldout::{HeldOut, HeldOutSet};
pub use metric::{CovarianceLevel, Metric, WhitenConfig, WhitenState};
pub use search::IndexConfig;
pub use state::{Changes, GlobalState, NodeRecord, Snapshot, STATE_FORMAT};
pub use types::{
    CategoryScore, ClassEntry, ClassProbabilities, ClassStats, Counters, Label, LabelHit,
    LabelScore, LearnAction, LearnOutcome, Prediction, SoinnError, SoinnStats,
};

use search::AnnIndex;
use space::Space;
use state::ChangeLog;
use std::collections::{BTreeMap, BTreeSet};

/// The learner.
#[derive(Debug)]
pub struct Soinn {
    dim: usize,
    config: SoinnConfig,
    graph: graph::Graph,
    classes: Vec<ClassEntry>,
    class_ids: BTreeMap<Label, u32>,
    members: Vec<BTreeSet<NodeId>>,
    inputs: u64,
    counters: Counters,
    /// Shared with clones until one of them changes it: at 1280 dimensions the statistics are two packed
    /// d×d triangles, 13 MB, which a teaching session's private copy must not duplicate.
    whiten: Option<std::sync::Arc<WhitenState>>,
    /// In a [`Soinn::fork`], the inputs whose covariance update is not yet folded into `whiten` (each with
    /// its class key), so the fork keeps sharing the statistics until a refresh needs them.
    deferred: Option<Vec<(Vec<f32>, String)>>,
    space: Space,
    index: Option<AnnIndex>,
    changes: ChangeLog,
}

impl Clone for Soinn {
    /// The index is a cache; a clone rebuilds it on its next learning step.
    fn clone(&self) -> Self {
        Self {
            dim: self.dim,
            config: self.config.clone(),
            graph: self.graph.clone(),
            classes: self.classes.clone(),
            class_ids: self.class_ids.clone(),
            members: self.members.clone(),
            inputs: self.inputs,
            counters: self.counters.clone(),
            whiten: self.whiten.clone(),
            deferred: self.deferred.clone(),
            space: self.space.clone(),
            index: None,
            changes: self.changes.clone(),
        }
    }
}

impl Soinn {
    pub fn new(dim: usize, config: SoinnConfig) -> Result<Self, SoinnError> {
        if dim == 0 {
            return Err(SoinnError::InvalidConfig("dim must be positive".into()));
        }
        config.validate()?;
        let whiten = match config.metric {
            Metric::Whitened => Some(std::sync::Arc::new(WhitenState::new(dim, &config.whiten))),
            Metric::Cosine => None,
        };
        Ok(Self {
            dim,
            space: Space::new(dim, config.metric),
            config,
            graph: graph::Graph::default(),
            classes: Vec::new(),
            class_ids: BTreeMap::new(),
            members: Vec::new(),
            inputs: 0,
            counters: Counters::default(),
            whiten,
            deferred: None,
            index: None,
            changes: ChangeLog::default(),
        })
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn config(&self) -> &SoinnConfig {
        &self.config
    }

    pub fn node_count(&self) -> usize {
        self.graph.nodes.len()
    }

    pub fn node(&self, id: NodeId) -> Option<&Node> {
        self.graph.nodes.get(&id)
    }

    /// Label of a node.
    pub fn node_label(&self, id: NodeId) -> Option<&Label> {
        self.graph
            .nodes
            .get(&id)
            .map(|n| &self.classes[n.class as usize].label)
    }

    pub fn classes(&self) -> Vec<Label> {
        self.class_ids.keys().cloned().collect()
    }

    /// Ids of all nodes, ascending.
    pub fn node_ids(&self) -> Vec<NodeId> {
        self.graph.nodes.keys().copied().collect()
    }
}

#[cfg(test)]
mod tests;
