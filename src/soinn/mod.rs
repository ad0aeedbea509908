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
//! evaluation): learning refreshes the whitening only at doubling input counts.

mod codes;
pub mod graph;
mod heldout;
pub mod metric;
pub mod search;

pub use graph::{Node, NodeId};
pub use heldout::{HeldOut, HeldOutSet};
pub use metric::{CovarianceLevel, Metric, WhitenConfig, WhitenState};
pub use search::IndexConfig;

use codes::Probe;
use search::{raw_distance, true_distance, AnnIndex, Space};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// Version of the serialised layout.
pub const STATE_FORMAT: u32 = 1;

#[derive(utoipa::ToSchema)]
/// Hierarchical label: a category, optionally refined by an instance.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Label {
    pub category: String,
    pub instance: Option<String>,
}

impl Label {
    pub fn category(category: impl Into<String>) -> Self {
        Self {
            category: category.into(),
            instance: None,
        }
    }

    pub fn instance(category: impl Into<String>, instance: impl Into<String>) -> Self {
        Self {
            category: category.into(),
            instance: Some(instance.into()),
        }
    }

    fn validate(&self) -> Result<(), SoinnError> {
        if self.category.trim().is_empty() {
            return Err(SoinnError::EmptyLabel);
        }
        if self
            .instance
            .as_deref()
            .is_some_and(|i| i.trim().is_empty())
        {
            return Err(SoinnError::EmptyLabel);
        }
        Ok(())
    }

    fn key(&self) -> String {
        match &self.instance {
            None => self.category.clone(),
            Some(i) => format!("{}\u{1f}{}", self.category, i),
        }
    }
}

/// Errors of the learner. Every error leaves the network unchanged.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SoinnError {
    #[error("vector has {got} dimensions, expected {expected}")]
    DimensionMismatch { expected: usize, got: usize },
    #[error("vector component {index} is not finite")]
    NonFinite { index: usize },
    #[error("vector has zero norm, cosine distance is undefined")]
    ZeroVector,
    #[error("label category and instance must be non-empty")]
    EmptyLabel,
    #[error("unknown class {category}/{instance:?}")]
    UnknownClass {
        category: String,
        instance: Option<String>,
    },
    #[error("the network has no nodes yet")]
    EmptyNetwork,
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    #[error("inconsistent saved state: {0}")]
    CorruptState(String),
}

impl SoinnError {
    /// Stable machine-readable code.
    pub fn code(&self) -> &'static str {
        match self {
            Self::DimensionMismatch { .. } | Self::NonFinite { .. } | Self::ZeroVector => {
                "invalid_vector"
            }
            Self::EmptyLabel => "invalid_label",
            Self::UnknownClass { .. } => "not_found",
            Self::EmptyNetwork => "empty_network",
            Self::InvalidConfig(_) => "invalid_config",
            Self::CorruptState(_) => "corrupt_state",
        }
    }
}

/// Learner parameters. Edge age, noise factors and load balancing follow the
/// design notes (section 3) with the supervised protections of section 2.6;
/// the insertion rule, bootstrap count and the per-label period were tuned on
/// ETH-80 features (a per-label `lambda` of 20 over ~8 labels is close to a
/// network-wide period of 200).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SoinnConfig {
    pub metric: Metric,
    /// The first inputs of a label become nodes unconditionally, as SOINN's
    /// first two inputs do, so that every label has its own distance scale
    /// before thresholds decide (at least 1).
    pub bootstrap_nodes: usize,
    /// Novelty test scale: insert when `d > threshold_scale · T`. In high
    /// dimensions an input's distance to a prototype (an average of inputs)
    /// exceeds prototype-to-prototype spacing almost always, so a scale of 1
    /// inserts nearly every input.
    pub threshold_scale: f32,
    /// Which conditions create a node from an input.
    pub insertion: InsertionRule,
    /// Level at which a closer node of another label counts as a mismatch.
    pub mismatch_level: MismatchLevel,
    /// Period, in inputs of one label, of the per-label maintenance step.
    pub lambda: u64,
    /// Edges older than this are deleted.
    pub age_max: u32,
    /// Noise factor for nodes with two neighbours.
    pub c1: f64,
    /// Noise factor for nodes with one neighbour.
    pub c2: f64,
    /// Periodic noise-node deletion.
    pub noise_removal: bool,
    /// Whether isolated nodes count as noise.
    pub delete_isolated: bool,
    /// Never delete a label's last nodes below this count (at least 1).
    pub protect_min_nodes: usize,
    /// Nodes younger than this many inputs of their label are never noise.
    pub protect_young: u64,
    /// Isolated nodes whose nearest other node has another label are border
    /// prototypes created by the mismatch rule; keep them.
    pub protect_border: bool,
    /// Periodic load balancing.
    pub load_balancing: bool,
    /// Split when the most-won node exceeds this multiple of its label's mean.
    pub load_factor: f64,
    /// Load kept by the split pair; `None` uses LB-SOINN's `1 − 1/(2d)`.
    pub load_shrink: Option<f64>,
    /// Splits allowed per label and period.
    pub max_splits: usize,
    /// E-SOINN subclass separation within each label.
    pub subclass_separation: bool,
    /// Neighbour learning rate numerator: `η = neighbour_rate / M_winner`.
    pub neighbour_rate: f64,
    /// Cap on the win count so learning rates never fall below `1/max_wins`.
    pub max_wins: Option<f64>,
    /// An input closer to another label's node than this fraction of that
    /// node's threshold is a label conflict and is not learned.
    pub conflict_fraction: f32,
    /// Votes of the k nearest nodes are `exp(−(r_i − r_1)/temperature)` with
    /// `r` the raw scan distance (squared Mahalanobis or `1 − cos`). Plain `1/d`
    /// weights are nearly uniform in high dimensions, where all distances are
    /// alike, and let the label with most nodes win. `None` picks 2 for the
    /// whitened metric (the posterior of Gaussians with the shared covariance)
    /// and 0.02 for cosine.
    pub vote_temperature: Option<f32>,
    /// Weight of the win-count prior in classification (0 = pure distance).
    pub win_prior: f32,
    /// `unknown` when the winner distance exceeds its threshold × (1 + slack).
    pub unknown_slack: f32,
    pub whiten: WhitenConfig,
    pub index: IndexConfig,
}

impl Default for SoinnConfig {
    fn default() -> Self {
        Self {
            metric: Metric::Whitened,
            bootstrap_nodes: 1,
            threshold_scale: 1.0,
            mismatch_level: MismatchLevel::Category,
            insertion: InsertionRule::NoveltyAndMismatch,
            lambda: 20,
            age_max: 50,
            c1: 0.001,
            c2: 1.0,
            noise_removal: true,
            delete_isolated: true,
            protect_min_nodes: 1,
            protect_young: 20,
            protect_border: true,
            load_balancing: true,
            load_factor: 3.0,
            load_shrink: None,
            max_splits: 1,
            subclass_separation: false,
            neighbour_rate: 0.01,
            max_wins: None,
            conflict_fraction: 0.0,
            unknown_slack: 0.0,
            vote_temperature: None,
            win_prior: 0.0,
            whiten: WhitenConfig::default(),
            index: IndexConfig::default(),
        }
    }
}

impl SoinnConfig {
    fn validate(&self) -> Result<(), SoinnError> {
        let bad = |m: &str| Err(SoinnError::InvalidConfig(m.to_string()));
        if self.lambda == 0 {
            return bad("lambda must be positive");
        }
        if self.bootstrap_nodes == 0 {
            return bad("bootstrap_nodes must be at least 1");
        }
        if self.protect_min_nodes == 0 {
            return bad("protect_min_nodes must be at least 1");
        }
        if !(self.whiten.shrinkage > 0.0 && self.whiten.shrinkage.is_finite()) {
            return bad("whiten.shrinkage must be positive");
        }
        if !(self.neighbour_rate >= 0.0 && self.neighbour_rate <= 1.0) {
            return bad("neighbour_rate must lie in [0, 1]");
        }
        if self.load_shrink.is_some_and(|s| !(s > 0.0 && s <= 1.0)) {
            return bad("load_shrink must lie in (0, 1]");
        }
        if self.max_wins.is_some_and(|m| m.is_nan() || m < 1.0) {
            return bad("max_wins must be at least 1");
        }
        if !(self.unknown_slack >= 0.0 && self.conflict_fraction >= 0.0) {
            return bad("unknown_slack and conflict_fraction must be non-negative");
        }
        if !(self.threshold_scale > 0.0 && self.threshold_scale.is_finite()) {
            return bad("threshold_scale must be positive");
        }
        if self
            .vote_temperature
            .is_some_and(|t| !(t > 0.0 && t.is_finite()))
        {
            return bad("vote_temperature must be positive");
        }
        if self.index.candidates == 0 {
            return bad("index.candidates must be positive");
        }
        Ok(())
    }
}

/// When an input becomes a new node (besides bootstrapping a label).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum InsertionRule {
    /// LB-SOINN's supervised rule: outside a winner's threshold, or closer to
    /// another label's node than to the own-label winner.
    NoveltyOrMismatch,
    /// Only when both hold (the "creation constraint" of A-SOINN+). Own-label
    /// nodes then stay running means of what they win, as streaming LDA's
    /// class means are, and extra nodes appear only where those means
    /// misclassify a novel input.
    #[default]
    NoveltyAndMismatch,
    /// Only on mismatch: the own-label nodes stay running means of what they
    /// win, and a node is added exactly where they misclassify the input.
    MismatchOnly,
}

/// Which label difference the global mismatch check looks at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MismatchLevel {
    /// Only a closer node of another category forces an insertion.
    #[default]
    Category,
    /// Any closer node of another finest label forces an insertion.
    Finest,
}

/// One entry of the label table; indices are stable and never reused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassEntry {
    pub label: Label,
    /// Inputs of this label learned so far.
    pub inputs: u64,
    /// False once forgotten.
    pub active: bool,
}

/// Running totals.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    pub inserted: u64,
    pub updated: u64,
    pub conflicts: u64,
    pub splits: u64,
    pub noise_removed: u64,
}

/// What a learning step did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LearnAction {
    /// A new node was created from the input.
    Inserted,
    /// An existing node (the winner) moved towards the input.
    Updated,
    /// Nearly identical to another label's node: recorded, not learned.
    Conflict,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnOutcome {
    pub action: LearnAction,
    /// The created node, the updated winner, or the conflicting node.
    pub node: NodeId,
    /// Whether the label was new to the network.
    pub new_class: bool,
}

/// Score of one finest label in a prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelScore {
    pub label: Label,
    /// Share of the distance-weighted votes, in [0, 1].
    pub score: f32,
    /// Distance to the label's nearest node among the neighbours.
    pub distance: f32,
}

/// Score of one category (sum of its labels' votes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CategoryScore {
    pub category: String,
    pub score: f32,
    pub distance: f32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    pub category: String,
    /// Best finest label.
    pub label: Label,
    /// Margin between the predicted category's nearest node and the nearest
    /// node of any other category, `(d_o − d_s)/(d_o + d_s)`, clamped to [0, 1].
    pub confidence: f32,
    /// The input lies outside the winner's similarity threshold.
    pub unknown: bool,
    pub nearest_node: NodeId,
    pub distance: f32,
    pub threshold: f32,
    /// Categories among the k nearest nodes, best first.
    pub categories: Vec<CategoryScore>,
    /// Finest labels among the k nearest nodes, best first.
    pub labels: Vec<LabelScore>,
}

/// The nearest node of one label for a query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelHit {
    pub label: Label,
    pub distance: f32,
    pub node: NodeId,
}

/// Softmax over negative nearest-node distances, for calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassProbabilities {
    pub labels: Vec<(Label, f32)>,
    pub categories: Vec<(String, f32)>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassStats {
    pub label: Label,
    pub nodes: usize,
    pub inputs: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SoinnStats {
    pub nodes: usize,
    pub edges: usize,
    pub inputs: u64,
    pub counters: Counters,
    pub metric_refreshes: u64,
    pub index_active: bool,
    pub classes: Vec<ClassStats>,
}

/// Everything except nodes and the covariance: small, changes on every call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GlobalState {
    pub format: u32,
    pub dim: usize,
    pub config: SoinnConfig,
    pub inputs: u64,
    pub next_id: NodeId,
    pub classes: Vec<ClassEntry>,
    pub counters: Counters,
}

/// One node with its edges and metric-space row: the unit of delta storage.
/// The row is stored rather than recomputed because it is updated
/// incrementally, and recomputing it would not reproduce it bit for bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeRecord {
    pub node: Node,
    pub row: Vec<f32>,
    pub edges: Vec<(NodeId, u32)>,
}

/// The whole state in one value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub global: GlobalState,
    pub metric: Option<WhitenState>,
    pub nodes: Vec<NodeRecord>,
}

/// What changed since the last [`Soinn::take_changes`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Changes {
    /// Created or modified nodes (including edge changes); write their records.
    pub upserted_nodes: Vec<NodeId>,
    /// Deleted nodes; delete their records.
    pub removed_nodes: Vec<NodeId>,
    /// Write [`Soinn::global_state`].
    pub global_changed: bool,
    /// Write [`Soinn::metric_state`] (covariance statistics or factor changed).
    pub metric_changed: bool,
}

#[derive(Debug, Clone, Default)]
struct ChangeLog {
    upserted: BTreeSet<NodeId>,
    removed: BTreeSet<NodeId>,
    global: bool,
    metric: bool,
}

/// Nearest nodes found for one query.
struct Hits {
    /// Two nearest nodes of the query's label, (raw distance, id).
    own: Vec<(f32, NodeId)>,
    /// Nearest node of any other label.
    other: Option<(f32, NodeId)>,
}

/// Classes at most this large are scanned exactly even when the index is on:
/// a label-filtered HNSW query degrades when few points pass the filter.
const EXACT_CLASS_LIMIT: usize = 4096;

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
    whiten: Option<WhitenState>,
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
            space: self.space.clone(),
            index: None,
            changes: self.changes.clone(),
        }
    }
}

impl Serialize for Soinn {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.snapshot().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Soinn {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let snap = Snapshot::deserialize(d)?;
        Soinn::from_snapshot(snap).map_err(serde::de::Error::custom)
    }
}

impl Soinn {
    pub fn new(dim: usize, config: SoinnConfig) -> Result<Self, SoinnError> {
        if dim == 0 {
            return Err(SoinnError::InvalidConfig("dim must be positive".into()));
        }
        config.validate()?;
        let whiten = match config.metric {
            Metric::Whitened => Some(WhitenState::new(dim, &config.whiten)),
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

    fn check_vector(&self, x: &[f32]) -> Result<(), SoinnError> {
        if x.len() != self.dim {
            return Err(SoinnError::DimensionMismatch {
                expected: self.dim,
                got: x.len(),
            });
        }
        if let Some(index) = x.iter().position(|v| !v.is_finite()) {
            return Err(SoinnError::NonFinite { index });
        }
        if self.config.metric == Metric::Cosine && x.iter().all(|&v| v == 0.0) {
            return Err(SoinnError::ZeroVector);
        }
        Ok(())
    }

    /// Maps a raw vector into the space the search scans.
    fn to_row(&self, x: &[f32]) -> Vec<f32> {
        match self.config.metric {
            Metric::Cosine => {
                let n = x.iter().map(|v| v * v).sum::<f32>().sqrt();
                let inv = if n > 0.0 { 1.0 / n } else { 0.0 };
                x.iter().map(|v| v * inv).collect()
            }
            Metric::Whitened => {
                let mut out = vec![0.0; self.dim];
                if let Some(w) = &self.whiten {
                    w.whiten(x, self.config.whiten.shrinkage, &mut out);
                }
                out
            }
        }
    }

    fn dist_ids(&self, a: NodeId, b: NodeId) -> f32 {
        match (self.space.row_of(a), self.space.row_of(b)) {
            (Some(ra), Some(rb)) => {
                true_distance(self.config.metric, raw_distance(self.config.metric, ra, rb))
            }
            _ => f32::INFINITY,
        }
    }

    fn use_index(&self) -> bool {
        self.index.is_some()
    }

    /// Exact raw distances from `q` to the given ids, sorted (distance, id).
    fn rescore(
        &self,
        q: &[f32],
        ids: impl IntoIterator<Item = NodeId>,
        k: usize,
    ) -> Vec<(f32, NodeId)> {
        let mut v: Vec<(f32, NodeId)> = ids
            .into_iter()
            .filter_map(|id| self.space.distance_to(q, id).map(|d| (d, id)))
            .collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        v.dedup_by_key(|e| e.1);
        v.truncate(k);
        v
    }

    /// The `k` nearest nodes accepted by `keep` (by id), exact or via the index.
    fn nearest(
        &self,
        q: &[f32],
        k: usize,
        class_only: Option<u32>,
        exclude_class: Option<u32>,
        exclude_id: Option<NodeId>,
    ) -> Vec<(f32, NodeId)> {
        let keep_class =
            |c: u32| class_only.is_none_or(|o| o == c) && exclude_class.is_none_or(|e| e != c);
        if let Some(c) = class_only {
            let m = &self.members[c as usize];
            if m.len() <= EXACT_CLASS_LIMIT || !self.use_index() {
                return self.rescore(q, m.iter().copied().filter(|&id| Some(id) != exclude_id), k);
            }
        }
        match &self.index {
            Some(index) => {
                let keep = |id: NodeId| {
                    Some(id) != exclude_id
                        && self
                            .graph
                            .nodes
                            .get(&id)
                            .is_some_and(|n| keep_class(n.class))
                };
                let kk = self.config.index.candidates.max(k);
                let cands = index.candidates(q, kk, self.config.index.ef_search, &keep);
                self.rescore(q, cands, k)
            }
            None => self.space.probe(q).nearest(
                k,
                |s| keep_class(self.space.classes[s]) && Some(self.space.ids[s]) != exclude_id,
                None,
            ),
        }
    }

    /// Whether a node of class `other` counts as a mismatch for class `c`.
    fn conflicting(&self, c: u32, other: u32) -> bool {
        match self.config.mismatch_level {
            MismatchLevel::Finest => c != other,
            MismatchLevel::Category => {
                self.classes[c as usize].label.category
                    != self.classes[other as usize].label.category
            }
        }
    }

    fn hits(&self, q: &[f32], c: u32) -> Hits {
        if let Some(index) = &self.index {
            let keep = |id: NodeId| {
                self.graph
                    .nodes
                    .get(&id)
                    .is_some_and(|n| self.conflicting(c, n.class))
            };
            let cands = index.candidates(
                q,
                self.config.index.candidates,
                self.config.index.ef_search,
                &keep,
            );
            Hits {
                own: self.nearest(q, 2, Some(c), None, None),
                other: self.rescore(q, cands, 1).first().copied(),
            }
        } else {
            // One scan serves both questions.
            let probe = self.space.probe(q);
            let own = probe.nearest(2, |s| self.space.classes[s] == c, None);
            let other = probe
                .nearest(1, |s| self.conflicting(c, self.space.classes[s]), None)
                .first()
                .copied();
            Hits { own, other }
        }
    }

    /// Similarity threshold: the longest edge, or for an isolated node the
    /// distance to the nearest other node of its label (of any label if it is
    /// its label's only node).
    fn threshold(&self, id: NodeId) -> f32 {
        if self.graph.degree(id) > 0 {
            return self
                .graph
                .neighbours(id)
                .map(|n| self.dist_ids(id, n))
                .fold(0.0, f32::max);
        }
        let Some(node) = self.graph.nodes.get(&id) else {
            return f32::INFINITY;
        };
        let Some(row) = self.space.row_of(id) else {
            return f32::INFINITY;
        };
        let row = row.to_vec();
        let own = self.nearest(&row, 1, Some(node.class), None, Some(id));
        let best = match own.first() {
            Some(&hit) => Some(hit),
            None => self.nearest(&row, 1, None, None, Some(id)).first().copied(),
        };
        best.map_or(f32::INFINITY, |(d, _)| true_distance(self.config.metric, d))
    }

    fn class_for(&mut self, label: &Label) -> (u32, bool) {
        if let Some(&c) = self.class_ids.get(label) {
            return (c, false);
        }
        let c = self.classes.len() as u32;
        self.classes.push(ClassEntry {
            label: label.clone(),
            inputs: 0,
            active: true,
        });
        self.members.push(BTreeSet::new());
        self.class_ids.insert(label.clone(), c);
        (c, true)
    }

    fn add_node(
        &mut self,
        class: u32,
        weight: Vec<f32>,
        row: Vec<f32>,
        wins: f64,
        density_sum: f64,
        periods: u32,
    ) -> NodeId {
        let id = self.graph.alloc_id();
        self.graph.insert(Node {
            id,
            class,
            weight,
            wins,
            density_sum,
            periods,
            got_points: false,
            subclass: -1,
            born_at: self.classes[class as usize].inputs,
            last_win: self.inputs,
        });
        self.space.push(id, class, &row);
        self.members[class as usize].insert(id);
        if let Some(ix) = &mut self.index {
            ix.mark_new(id);
        }
        self.changes.upserted.insert(id);
        id
    }

    fn remove_node(&mut self, id: NodeId) {
        let Some(class) = self.graph.nodes.get(&id).map(|n| n.class) else {
            return;
        };
        let nbrs = self.graph.remove(id);
        self.space.remove(id);
        self.members[class as usize].remove(&id);
        if let Some(ix) = &mut self.index {
            ix.mark_removed(id);
        }
        self.changes.upserted.remove(&id);
        self.changes.removed.insert(id);
        self.changes.upserted.extend(nbrs);
    }

    /// Moves a node by `rate` towards raw `x` / metric row `q`.
    fn move_node(&mut self, id: NodeId, rate: f32, x: &[f32], q: &[f32]) {
        let Some(node) = self.graph.nodes.get_mut(&id) else {
            return;
        };
        for (w, &xi) in node.weight.iter_mut().zip(x) {
            *w += rate * (xi - *w);
        }
        let new_row = match self.config.metric {
            // Cosine rows are the unit direction of the raw weight.
            Metric::Cosine => {
                let n = node.weight.iter().map(|v| v * v).sum::<f32>().sqrt();
                (n > 0.0).then(|| node.weight.iter().map(|v| v / n).collect::<Vec<f32>>())
            }
            Metric::Whitened => None,
        };
        if let (Some(ix), Some(old)) = (&mut self.index, self.space.row_of(id)) {
            ix.mark_moved(id, old);
        }
        let metric = self.config.metric;
        self.space.update_row(id, |row| match new_row {
            Some(nr) => row.copy_from_slice(&nr),
            None if metric == Metric::Whitened => {
                // The whitening map is linear, so the same step applies.
                for (r, &qi) in row.iter_mut().zip(q) {
                    *r += rate * (qi - *r);
                }
            }
            None => {}
        });
        self.changes.upserted.insert(id);
    }

    /// Learns one labelled example.
    pub fn learn(&mut self, x: &[f32], label: &Label) -> Result<LearnOutcome, SoinnError> {
        self.check_vector(x)?;
        label.validate()?;
        Ok(self.learn_checked(x, label))
    }

    /// Learns a batch in order; every item is validated first, so a bad item
    /// leaves the network unchanged.
    pub fn learn_batch(
        &mut self,
        items: &[(&[f32], &Label)],
    ) -> Result<Vec<LearnOutcome>, SoinnError> {
        for (x, l) in items {
            self.check_vector(x)?;
            l.validate()?;
        }
        Ok(items
            .iter()
            .map(|(x, l)| self.learn_checked(x, l))
            .collect())
    }

    fn learn_checked(&mut self, x: &[f32], label: &Label) -> LearnOutcome {
        self.inputs += 1;
        self.changes.global = true;
        let (c, new_class) = self.class_for(label);
        self.classes[c as usize].inputs += 1;
        if let Some(w) = &mut self.whiten {
            let key = match self.config.whiten.level {
                CovarianceLevel::Category => label.category.clone(),
                CovarianceLevel::Finest => label.key(),
            };
            w.observe(x, &key);
            self.changes.metric = true;
            if w.refresh_due(&self.config.whiten) {
                self.refresh_metric_now();
            }
        }
        let q = self.to_row(x);
        let outcome = self.step(x, &q, c, new_class);
        let period_end = self.classes[c as usize].inputs % self.config.lambda == 0;
        if period_end {
            self.period(c);
        }
        self.maintain_index(period_end);
        outcome
    }

    fn step(&mut self, x: &[f32], q: &[f32], c: u32, new_class: bool) -> LearnOutcome {
        let metric = self.config.metric;
        if self.members[c as usize].len() < self.config.bootstrap_nodes {
            let id = self.insert_input(c, x, q);
            return LearnOutcome {
                action: LearnAction::Inserted,
                node: id,
                new_class,
            };
        }
        let hits = self.hits(q, c);
        let Some(&(d1raw, a1)) = hits.own.first() else {
            let id = self.insert_input(c, x, q);
            return LearnOutcome {
                action: LearnAction::Inserted,
                node: id,
                new_class,
            };
        };
        let d1 = true_distance(metric, d1raw);
        let mut mismatch = false;
        if let Some((doraw, g)) = hits.other {
            let d_o = true_distance(metric, doraw);
            if d_o < d1 {
                mismatch = true;
                if d_o <= self.config.conflict_fraction * self.threshold(g) {
                    self.counters.conflicts += 1;
                    return LearnOutcome {
                        action: LearnAction::Conflict,
                        node: g,
                        new_class,
                    };
                }
            }
        }
        let a2 = hits
            .own
            .get(1)
            .map(|&(d, id)| (true_distance(metric, d), id));
        let scale = self.config.threshold_scale;
        let outside = |s: &Self| {
            d1 > scale * s.threshold(a1)
                || a2.is_some_and(|(d2, id2)| d2 > scale * s.threshold(id2))
        };
        let insert = match self.config.insertion {
            InsertionRule::NoveltyOrMismatch => mismatch || outside(self),
            InsertionRule::NoveltyAndMismatch => mismatch && outside(self),
            InsertionRule::MismatchOnly => mismatch,
        };
        if insert {
            let id = self.insert_input(c, x, q);
            return LearnOutcome {
                action: LearnAction::Inserted,
                node: id,
                new_class,
            };
        }
        self.update(a1, a2.map(|a| a.1), x, q);
        self.counters.updated += 1;
        LearnOutcome {
            action: LearnAction::Updated,
            node: a1,
            new_class,
        }
    }

    fn insert_input(&mut self, c: u32, x: &[f32], q: &[f32]) -> NodeId {
        self.counters.inserted += 1;
        self.add_node(c, x.to_vec(), q.to_vec(), 1.0, 0.0, 0)
    }

    /// Steps 5–10 of the reference algorithm, inside one label.
    fn update(&mut self, a1: NodeId, a2: Option<NodeId>, x: &[f32], q: &[f32]) {
        self.graph.age_edges(a1);
        let nbrs: Vec<NodeId> = self.graph.neighbours(a1).collect();
        self.changes.upserted.extend(nbrs.iter().copied());
        if let Some(a2) = a2 {
            if self.may_connect(a1, a2) {
                self.graph.connect(a1, a2);
            } else {
                self.graph.disconnect(a1, a2);
            }
            self.changes.upserted.insert(a2);
        }
        let nbrs: Vec<NodeId> = self.graph.neighbours(a1).collect();
        if !nbrs.is_empty() {
            let dbar = nbrs
                .iter()
                .map(|&n| f64::from(self.dist_ids(a1, n)))
                .sum::<f64>()
                / nbrs.len() as f64;
            if let Some(node) = self.graph.nodes.get_mut(&a1) {
                node.density_sum += 1.0 / ((1.0 + dbar) * (1.0 + dbar));
                node.got_points = true;
            }
        }
        let wins = {
            let Some(node) = self.graph.nodes.get_mut(&a1) else {
                return;
            };
            node.wins += 1.0;
            if let Some(cap) = self.config.max_wins {
                node.wins = node.wins.min(cap);
            }
            node.last_win = self.inputs;
            node.wins
        };
        self.move_node(a1, (1.0 / wins) as f32, x, q);
        let rate = (self.config.neighbour_rate / wins) as f32;
        if rate > 0.0 {
            for &n in &nbrs {
                self.move_node(n, rate, x, q);
            }
        }
        let pruned = self.graph.prune_edges(a1, self.config.age_max);
        self.changes.upserted.extend(pruned);
    }

    /// Same label always; with subclasses on, also E-SOINN's connection rule.
    fn may_connect(&self, a: NodeId, b: NodeId) -> bool {
        let (Some(na), Some(nb)) = (self.graph.nodes.get(&a), self.graph.nodes.get(&b)) else {
            return false;
        };
        if na.class != nb.class {
            return false;
        }
        if !self.config.subclass_separation
            || na.subclass < 0
            || nb.subclass < 0
            || na.subclass == nb.subclass
        {
            return true;
        }
        let hmin = na.density().min(nb.density());
        let alpha_ok = |sub: i64| {
            let (mean, max) = self.subclass_density(na.class, sub);
            hmin > alpha(mean, max) * max
        };
        alpha_ok(na.subclass) && alpha_ok(nb.subclass)
    }

    fn subclass_density(&self, class: u32, sub: i64) -> (f64, f64) {
        let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0usize);
        for id in &self.members[class as usize] {
            if let Some(node) = self.graph.nodes.get(id) {
                if node.subclass == sub {
                    let h = node.density();
                    sum += h;
                    max = max.max(h);
                    n += 1;
                }
            }
        }
        (if n > 0 { sum / n as f64 } else { 0.0 }, max)
    }

    /// Per-label maintenance every `lambda` inputs of the label.
    fn period(&mut self, c: u32) {
        if self.config.load_balancing {
            self.balance_load(c);
        }
        let ids: Vec<NodeId> = self.members[c as usize].iter().copied().collect();
        for id in &ids {
            if let Some(n) = self.graph.nodes.get_mut(id) {
                if n.got_points {
                    n.periods += 1;
                    n.got_points = false;
                    self.changes.upserted.insert(*id);
                }
            }
        }
        if self.config.subclass_separation {
            self.separate_subclasses(c);
        }
        if self.config.noise_removal {
            self.remove_noise(c);
        }
    }

    fn balance_load(&mut self, c: u32) {
        let shrink = self
            .config
            .load_shrink
            .unwrap_or(1.0 - 1.0 / (2.0 * self.dim as f64));
        for _ in 0..self.config.max_splits {
            let members = &self.members[c as usize];
            if members.len() < 2 {
                return;
            }
            let mut q: Option<(f64, NodeId)> = None;
            let mut total = 0.0;
            for &id in members {
                let m = self.graph.nodes[&id].wins;
                total += m;
                if q.is_none_or(|(bm, _)| m > bm) {
                    q = Some((m, id));
                }
            }
            let Some((mq, q)) = q else { return };
            let mean = total / members.len() as f64;
            if mq <= self.config.load_factor * mean {
                return;
            }
            let mut f: Option<(f64, NodeId)> = None;
            for n in self.graph.neighbours(q) {
                let m = self.graph.nodes[&n].wins;
                if f.is_none_or(|(bm, _)| m > bm) {
                    f = Some((m, n));
                }
            }
            let Some((_, f)) = f else { return };
            let (nq, nf) = (&self.graph.nodes[&q], &self.graph.nodes[&f]);
            let weight: Vec<f32> = nq
                .weight
                .iter()
                .zip(&nf.weight)
                .map(|(a, b)| 0.5 * (a + b))
                .collect();
            let h = 0.5 * (nq.density() + nf.density());
            let (wq, wf) = (nq.wins * shrink, nf.wins * shrink);
            let row: Vec<f32> = match self.config.metric {
                Metric::Cosine => self.to_row(&weight),
                Metric::Whitened => {
                    let (rq, rf) = (self.space.row_of(q), self.space.row_of(f));
                    match (rq, rf) {
                        (Some(rq), Some(rf)) => {
                            rq.iter().zip(rf).map(|(a, b)| 0.5 * (a + b)).collect()
                        }
                        _ => return,
                    }
                }
            };
            if let Some(n) = self.graph.nodes.get_mut(&q) {
                n.wins = wq;
            }
            if let Some(n) = self.graph.nodes.get_mut(&f) {
                n.wins = wf;
            }
            // One closed period holding the mean density makes h_r = (h_q + h_f)/2.
            let r = self.add_node(c, weight, row, 0.5 * (wq + wf), h, 1);
            self.graph.disconnect(q, f);
            self.graph.connect(r, q);
            self.graph.connect(r, f);
            self.changes.upserted.extend([q, f, r]);
            self.counters.splits += 1;
        }
    }

    /// E-SOINN subclass separation inside one label: assign nodes to density
    /// apexes, then cut edges between subclasses whose bridge is not dense
    /// enough relative to their peaks.
    fn separate_subclasses(&mut self, c: u32) {
        let ids: Vec<NodeId> = self.members[c as usize].iter().copied().collect();
        let dens: BTreeMap<NodeId, f64> = ids
            .iter()
            .map(|&i| (i, self.graph.nodes[&i].density()))
            .collect();
        let mut order = ids.clone();
        order.sort_by(|a, b| dens[b].total_cmp(&dens[a]).then(a.cmp(b)));
        let mut sub: BTreeMap<NodeId, i64> = BTreeMap::new();
        let mut next = 0i64;
        for &start in &order {
            if sub.contains_key(&start) {
                continue;
            }
            sub.insert(start, next);
            let mut stack = vec![start];
            while let Some(cur) = stack.pop() {
                for n in self.graph.neighbours(cur) {
                    if !sub.contains_key(&n) && dens[&n] <= dens[&cur] {
                        sub.insert(n, next);
                        stack.push(n);
                    }
                }
            }
            next += 1;
        }
        for (&id, &s) in &sub {
            if let Some(n) = self.graph.nodes.get_mut(&id) {
                if n.subclass != s {
                    n.subclass = s;
                    self.changes.upserted.insert(id);
                }
            }
        }
        let mut cut = Vec::new();
        for &a in &ids {
            for b in self.graph.neighbours(a) {
                if a < b && sub[&a] != sub[&b] && !self.may_connect(a, b) {
                    cut.push((a, b));
                }
            }
        }
        for (a, b) in cut {
            self.graph.disconnect(a, b);
            self.changes.upserted.extend([a, b]);
        }
    }

    fn remove_noise(&mut self, c: u32) {
        let ids: Vec<NodeId> = self.members[c as usize].iter().copied().collect();
        if ids.len() <= self.config.protect_min_nodes {
            return;
        }
        let hbar = ids
            .iter()
            .map(|i| self.graph.nodes[i].density())
            .sum::<f64>()
            / ids.len() as f64;
        let class_inputs = self.classes[c as usize].inputs;
        // Degrees are snapshotted so the outcome does not depend on visiting order.
        let victims: Vec<NodeId> = ids
            .iter()
            .copied()
            .filter(|id| {
                let n = &self.graph.nodes[id];
                if class_inputs.saturating_sub(n.born_at) < self.config.protect_young {
                    return false;
                }
                let h = n.density();
                match self.graph.degree(*id) {
                    0 => {
                        self.config.delete_isolated
                            && !(self.config.protect_border && self.is_border(*id))
                    }
                    1 => h < self.config.c2 * hbar,
                    2 => h < self.config.c1 * hbar,
                    _ => false,
                }
            })
            .collect();
        // Least useful first, so the protection floor keeps the best nodes.
        let mut victims = victims;
        victims.sort_by(|a, b| {
            let (na, nb) = (&self.graph.nodes[a], &self.graph.nodes[b]);
            na.density()
                .total_cmp(&nb.density())
                .then(na.wins.total_cmp(&nb.wins))
                .then(a.cmp(b))
        });
        for id in victims {
            if self.members[c as usize].len() <= self.config.protect_min_nodes {
                break;
            }
            self.remove_node(id);
            self.counters.noise_removed += 1;
        }
    }

    fn is_border(&self, id: NodeId) -> bool {
        let Some(row) = self.space.row_of(id) else {
            return false;
        };
        let row = row.to_vec();
        let class = self.graph.nodes[&id].class;
        self.nearest(&row, 1, None, None, Some(id))
            .first()
            .is_some_and(|&(_, g)| self.graph.nodes.get(&g).is_some_and(|n| n.class != class))
    }

    fn maintain_index(&mut self, period_end: bool) {
        let n = self.space.len();
        let cfg = &self.config.index;
        if n < cfg.min_nodes / 2 || n < 2 {
            self.index = None;
            return;
        }
        let rebuild = match &self.index {
            None => n >= cfg.min_nodes,
            Some(ix) => ix.needs_rebuild(n, cfg),
        };
        if rebuild {
            self.index = Some(AnnIndex::build(&self.space, cfg));
            return;
        }
        let scale = match self.config.metric {
            Metric::Cosine => 1.0,
            Metric::Whitened => 2.0 * self.dim as f32,
        };
        let tol = cfg.drift_tolerance;
        if let Some(ix) = &mut self.index {
            ix.flush(&self.space, scale, tol, period_end);
        }
    }

    /// Recomputes the whitening factor now (on demand; learning also does it on
    /// its doubling schedule). Returns whether a new factor was installed.
    pub fn refresh_metric(&mut self) -> bool {
        if self.whiten.is_none() {
            return false;
        }
        self.refresh_metric_now()
    }

    fn refresh_metric_now(&mut self) -> bool {
        let cfg = self.config.whiten.clone();
        let ok = self.whiten.as_mut().is_some_and(|w| w.refresh(&cfg));
        self.changes.metric = true;
        if !ok {
            return false;
        }
        // Every cached row must be recomputed in the new space, and the index
        // rebuilt over the new rows.
        let ids: Vec<NodeId> = self.graph.nodes.keys().copied().collect();
        for id in ids {
            let row = self.to_row(&self.graph.nodes[&id].weight);
            self.space.update_row(id, |r| r.copy_from_slice(&row));
            self.changes.upserted.insert(id);
        }
        if self.index.is_some() {
            self.index = Some(AnnIndex::build(&self.space, &self.config.index));
        }
        true
    }

    /// The `k` nearest nodes of the whole network, exact.
    pub fn nearest_exact(&self, x: &[f32], k: usize) -> Result<Vec<(NodeId, f32)>, SoinnError> {
        self.check_vector(x)?;
        let q = self.to_row(x);
        let dists = self.space.scan(&q);
        Ok(self
            .space
            .nearest_filtered(&dists, k, |_| true)
            .into_iter()
            .map(|(d, id)| (id, true_distance(self.config.metric, d)))
            .collect())
    }

    /// The `k` nearest nodes as the learner finds them (index-backed when active).
    pub fn nearest_nodes(&self, x: &[f32], k: usize) -> Result<Vec<(NodeId, f32)>, SoinnError> {
        self.check_vector(x)?;
        let q = self.to_row(x);
        Ok(self
            .nearest(&q, k, None, None, None)
            .into_iter()
            .map(|(d, id)| (id, true_distance(self.config.metric, d)))
            .collect())
    }

    /// Distance-weighted k-NN over nodes; categories sum their labels' votes.
    pub fn classify(&self, x: &[f32], k: usize) -> Result<Prediction, SoinnError> {
        self.check_vector(x)?;
        if self.graph.nodes.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        let q = self.to_row(x);
        // Exact mode probes once and answers both the k-NN and the margin query.
        let probe = self.index.is_none().then(|| self.space.probe(&q));
        self.classify_row(&q, probe.as_ref(), k)
    }

    /// [`Self::classify`] and [`Self::class_probabilities`] from one pass over
    /// the nodes.
    pub fn classify_with_probabilities(
        &self,
        x: &[f32],
        k: usize,
        temperature: f32,
    ) -> Result<(Prediction, ClassProbabilities), SoinnError> {
        check_temperature(temperature)?;
        self.check_vector(x)?;
        if self.graph.nodes.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        let q = self.to_row(x);
        // The class distances are exact minima, so the probe is needed even
        // when the index answers the k-NN query.
        let probe = self.space.probe(&q);
        let prediction = self.classify_row(&q, self.index.is_none().then_some(&probe), k)?;
        let distances = self.distances_from(&probe);
        Ok((prediction, probabilities_from(distances, temperature)?))
    }

    fn classify_row(
        &self,
        q: &[f32],
        probe: Option<&Probe<'_>>,
        k: usize,
    ) -> Result<Prediction, SoinnError> {
        let metric = self.config.metric;
        let temp = self.config.vote_temperature.unwrap_or(match metric {
            Metric::Whitened => 2.0,
            Metric::Cosine => 0.02,
        });
        let kk = k.max(1);
        // With the index, one wide search serves the votes and, usually, the
        // nearest node of another category too.
        let pool = match probe {
            Some(_) => Vec::new(),
            None => self.nearest(q, self.config.index.candidates.max(kk), None, None, None),
        };
        let mut raw_hits = match probe {
            Some(p) if self.config.win_prior > 0.0 => {
                let bias = self.win_prior_bias(temp);
                let by_slot = |s: usize| bias.get(&self.space.ids[s]).copied().unwrap_or(0.0);
                p.nearest(kk, |_| true, Some(&by_slot))
            }
            Some(p) => p.nearest(kk, |_| true, None),
            None if self.config.win_prior > 0.0 => {
                let bias = self.win_prior_bias(temp);
                let mut v: Vec<(f32, NodeId)> = pool
                    .iter()
                    .map(|&(r, id)| (r + bias.get(&id).copied().unwrap_or(0.0), id))
                    .collect();
                v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                v.truncate(kk);
                v
            }
            None => pool.iter().take(kk).copied().collect(),
        };
        if raw_hits.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        // Votes use the (possibly biased) ranking values; distances reported
        // and used for thresholds are the unbiased ones.
        let ranking: Vec<f32> = raw_hits.iter().map(|h| h.0).collect();
        for h in raw_hits.iter_mut() {
            h.0 = self.space.distance_to(q, h.1).unwrap_or(f32::INFINITY);
        }
        let (r1, winner) = raw_hits[0];
        let rank1 = ranking[0];
        let d1 = true_distance(metric, r1);
        let mut by_class: BTreeMap<u32, (f32, f32)> = BTreeMap::new();
        for (&(r, id), &rank) in raw_hits.iter().zip(&ranking) {
            let c = self.graph.nodes[&id].class;
            let e = by_class.entry(c).or_insert((0.0, f32::INFINITY));
            e.0 += (-(rank - rank1) / temp).exp();
            e.1 = e.1.min(true_distance(metric, r));
        }
        let total: f32 = by_class.values().map(|v| v.0).sum();
        let mut labels: Vec<LabelScore> = by_class
            .iter()
            .map(|(&c, &(v, d))| LabelScore {
                label: self.classes[c as usize].label.clone(),
                score: v / total,
                distance: d,
            })
            .collect();
        labels.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then(a.distance.total_cmp(&b.distance))
        });
        let mut cats: BTreeMap<&str, (f32, f32)> = BTreeMap::new();
        for l in &labels {
            let e = cats
                .entry(l.label.category.as_str())
                .or_insert((0.0, f32::INFINITY));
            e.0 += l.score;
            e.1 = e.1.min(l.distance);
        }
        let mut categories: Vec<CategoryScore> = cats
            .into_iter()
            .map(|(c, (s, d))| CategoryScore {
                category: c.to_string(),
                score: s,
                distance: d,
            })
            .collect();
        categories.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then(a.distance.total_cmp(&b.distance))
        });
        let best = categories[0].clone();
        let in_pool = pool
            .iter()
            .find(|&&(_, id)| {
                let c = self.graph.nodes[&id].class;
                self.classes[c as usize].label.category != best.category
            })
            .map(|&(r, _)| true_distance(metric, r));
        let d_other = match in_pool {
            Some(d) => Some(d),
            None => self.nearest_other_category(q, probe, &best.category),
        };
        let confidence = match d_other {
            None => 1.0,
            Some(d_o) if d_o + best.distance > 0.0 => {
                ((d_o - best.distance) / (d_o + best.distance)).clamp(0.0, 1.0)
            }
            Some(_) => 0.0,
        };
        let threshold = self.threshold(winner);
        let label = labels
            .iter()
            .find(|l| l.label.category == best.category)
            .map(|l| l.label.clone())
            .unwrap_or_else(|| Label::category(best.category.clone()));
        Ok(Prediction {
            category: best.category,
            label,
            confidence,
            // The same test as training-time novelty, widened by the slack.
            unknown: d1
                > self.config.threshold_scale * threshold * (1.0 + self.config.unknown_slack),
            nearest_node: winner,
            distance: d1,
            threshold,
            categories,
            labels,
        })
    }

    /// Ranking penalty `−temperature · win_prior · ln(M_i / ΣM_class)`: with
    /// the whitened metric and temperature 2 this is the log mixing weight of a
    /// Gaussian mixture with the shared covariance, so prototypes that rarely
    /// win count less than a label's main prototypes.
    fn win_prior_bias(&self, temp: f32) -> BTreeMap<NodeId, f32> {
        let mut totals = vec![0.0f64; self.classes.len()];
        for n in self.graph.nodes.values() {
            totals[n.class as usize] += n.wins;
        }
        let beta = f64::from(self.config.win_prior) * f64::from(temp);
        self.graph
            .nodes
            .values()
            .map(|n| {
                let share = (n.wins / totals[n.class as usize].max(f64::MIN_POSITIVE)).max(1e-12);
                (n.id, (-beta * share.ln()) as f32)
            })
            .collect()
    }

    fn nearest_other_category(
        &self,
        q: &[f32],
        probe: Option<&Probe<'_>>,
        category: &str,
    ) -> Option<f32> {
        let metric = self.config.metric;
        // One string comparison per class, not per node.
        let other_class: Vec<bool> = self
            .classes
            .iter()
            .map(|e| e.label.category != category)
            .collect();
        let other = |c: u32| other_class[c as usize];
        if let Some(p) = probe {
            return p
                .nearest(1, |s| other(self.space.classes[s]), None)
                .first()
                .map(|&(d, _)| true_distance(metric, d));
        }
        match &self.index {
            Some(ix) => {
                let keep = |id: NodeId| self.graph.nodes.get(&id).is_some_and(|n| other(n.class));
                let cands = ix.candidates(
                    q,
                    self.config.index.candidates,
                    self.config.index.ef_search,
                    &keep,
                );
                self.rescore(q, cands, 1)
                    .first()
                    .map(|&(d, _)| true_distance(metric, d))
            }
            None => self
                .space
                .probe(q)
                .nearest(1, |s| other(self.space.classes[s]), None)
                .first()
                .map(|&(d, _)| true_distance(metric, d)),
        }
    }

    /// Distance from `x` to the nearest node of every label (exact).
    pub fn class_distances(&self, x: &[f32]) -> Result<Vec<(Label, f32)>, SoinnError> {
        Ok(self
            .label_hits(x)?
            .into_iter()
            .map(|h| (h.label, h.distance))
            .collect())
    }

    /// The nearest node of every label with its distance (exact), in class
    /// table order: everything an open-set or calibrated answer is computed
    /// from.
    pub fn label_hits(&self, x: &[f32]) -> Result<Vec<LabelHit>, SoinnError> {
        self.check_vector(x)?;
        let q = self.to_row(x);
        Ok(self.hits_from(&self.space.probe(&q)))
    }

    fn hits_from(&self, probe: &Probe<'_>) -> Vec<LabelHit> {
        probe
            .nearest_per_class(self.classes.len())
            .into_iter()
            .enumerate()
            .filter(|(_, (d, _))| d.is_finite())
            .map(|(c, (d, node))| LabelHit {
                label: self.classes[c].label.clone(),
                distance: true_distance(self.config.metric, d),
                node,
            })
            .collect()
    }

    fn distances_from(&self, probe: &Probe<'_>) -> Vec<(Label, f32)> {
        self.hits_from(probe)
            .into_iter()
            .map(|h| (h.label, h.distance))
            .collect()
    }

    /// A node's similarity threshold: its longest edge, or for an isolated
    /// node the distance to the nearest other node of its label (LB-SOINN's
    /// novelty test during learning).
    pub fn similarity_threshold(&self, id: NodeId) -> f32 {
        self.threshold(id)
    }

    /// Softmax of `−distance / temperature` over labels; category probabilities
    /// are sums over their labels.
    pub fn class_probabilities(
        &self,
        x: &[f32],
        temperature: f32,
    ) -> Result<ClassProbabilities, SoinnError> {
        check_temperature(temperature)?;
        probabilities_from(self.class_distances(x)?, temperature)
    }

    /// Removes a category (all its labels) or one instance label. Returns the
    /// number of nodes removed.
    pub fn forget(&mut self, category: &str, instance: Option<&str>) -> Result<usize, SoinnError> {
        let targets: Vec<u32> = self
            .class_ids
            .iter()
            .filter(|(l, _)| {
                l.category == category && (instance.is_none() || l.instance.as_deref() == instance)
            })
            .map(|(_, &c)| c)
            .collect();
        if targets.is_empty() {
            return Err(SoinnError::UnknownClass {
                category: category.to_string(),
                instance: instance.map(str::to_string),
            });
        }
        let mut removed = 0;
        for c in targets {
            let ids: Vec<NodeId> = self.members[c as usize].iter().copied().collect();
            removed += ids.len();
            for id in ids {
                self.remove_node(id);
            }
            let entry = &mut self.classes[c as usize];
            entry.active = false;
            let label = entry.label.clone();
            self.class_ids.remove(&label);
            if let Some(w) = &mut self.whiten {
                match self.config.whiten.level {
                    CovarianceLevel::Finest => w.forget_key(&label.key()),
                    CovarianceLevel::Category if instance.is_none() => {
                        w.forget_key(&label.category)
                    }
                    CovarianceLevel::Category => {}
                }
                self.changes.metric = true;
            }
        }
        self.changes.global = true;
        let n = self.space.len();
        if self
            .index
            .as_ref()
            .is_some_and(|ix| ix.needs_rebuild(n, &self.config.index))
        {
            self.index = None;
            self.maintain_index(false);
        }
        Ok(removed)
    }

    pub fn classes(&self) -> Vec<Label> {
        self.class_ids.keys().cloned().collect()
    }

    pub fn stats(&self) -> SoinnStats {
        SoinnStats {
            nodes: self.graph.nodes.len(),
            edges: self.graph.edge_count(),
            inputs: self.inputs,
            counters: self.counters.clone(),
            metric_refreshes: self.whiten.as_ref().map_or(0, |w| w.refreshes),
            index_active: self.index.is_some(),
            classes: self
                .class_ids
                .values()
                .map(|&c| ClassStats {
                    label: self.classes[c as usize].label.clone(),
                    nodes: self.members[c as usize].len(),
                    inputs: self.classes[c as usize].inputs,
                })
                .collect(),
        }
    }

    /// Ids of all nodes, ascending.
    pub fn node_ids(&self) -> Vec<NodeId> {
        self.graph.nodes.keys().copied().collect()
    }

    /// What changed since the previous call.
    pub fn take_changes(&mut self) -> Changes {
        let log = std::mem::take(&mut self.changes);
        Changes {
            upserted_nodes: log
                .upserted
                .into_iter()
                .filter(|id| self.graph.nodes.contains_key(id))
                .collect(),
            removed_nodes: log.removed.into_iter().collect(),
            global_changed: log.global,
            metric_changed: log.metric,
        }
    }

    pub fn node_record(&self, id: NodeId) -> Option<NodeRecord> {
        let node = self.graph.nodes.get(&id)?.clone();
        Some(NodeRecord {
            node,
            row: self.space.row_of(id)?.to_vec(),
            edges: self.graph.edges_of(id),
        })
    }

    pub fn global_state(&self) -> GlobalState {
        GlobalState {
            format: STATE_FORMAT,
            dim: self.dim,
            config: self.config.clone(),
            inputs: self.inputs,
            next_id: self.graph.next_id,
            classes: self.classes.clone(),
            counters: self.counters.clone(),
        }
    }

    pub fn metric_state(&self) -> Option<&WhitenState> {
        self.whiten.as_ref()
    }

    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            global: self.global_state(),
            metric: self.whiten.clone(),
            nodes: self
                .graph
                .nodes
                .keys()
                .filter_map(|&id| self.node_record(id))
                .collect(),
        }
    }

    pub fn from_snapshot(s: Snapshot) -> Result<Self, SoinnError> {
        Self::from_parts(s.global, s.metric, s.nodes)
    }

    /// Rebuilds a network from its stored parts, checking their consistency.
    pub fn from_parts(
        global: GlobalState,
        metric: Option<WhitenState>,
        nodes: Vec<NodeRecord>,
    ) -> Result<Self, SoinnError> {
        let corrupt = |m: String| Err(SoinnError::CorruptState(m));
        if global.format != STATE_FORMAT {
            return corrupt(format!("format {} not supported", global.format));
        }
        let mut s = Self::new(global.dim, global.config)?;
        match (&s.whiten, &metric) {
            (Some(_), Some(m))
                if m.dim == global.dim && m.sigma.len() == global.dim * (global.dim + 1) / 2 => {}
            (None, None) => {}
            _ => return corrupt("metric state does not match the configured metric".into()),
        }
        s.whiten = metric;
        s.inputs = global.inputs;
        s.counters = global.counters;
        s.classes = global.classes;
        s.members = vec![BTreeSet::new(); s.classes.len()];
        for (c, e) in s.classes.iter().enumerate() {
            if e.active && s.class_ids.insert(e.label.clone(), c as u32).is_some() {
                return corrupt(format!("label {:?} appears twice", e.label));
            }
        }
        s.graph.next_id = global.next_id;
        let mut edges = Vec::new();
        for rec in nodes {
            let n = &rec.node;
            if n.weight.len() != s.dim || rec.row.len() != s.dim {
                return corrupt(format!("node {} has wrong dimension", n.id));
            }
            if n.id >= global.next_id || s.graph.nodes.contains_key(&n.id) {
                return corrupt(format!("node id {} duplicated or beyond next_id", n.id));
            }
            if !s.classes.get(n.class as usize).is_some_and(|e| e.active) {
                return corrupt(format!("node {} has unknown class {}", n.id, n.class));
            }
            s.members[n.class as usize].insert(n.id);
            s.space.push(n.id, n.class, &rec.row);
            edges.extend(rec.edges.iter().map(|&(b, age)| (n.id, b, age)));
            s.graph.insert(rec.node);
        }
        for (a, b, age) in edges {
            let (Some(na), Some(nb)) = (s.graph.nodes.get(&a), s.graph.nodes.get(&b)) else {
                return corrupt(format!("edge {a}-{b} has a missing endpoint"));
            };
            if na.class != nb.class || a == b {
                return corrupt(format!("edge {a}-{b} joins different labels"));
            }
            s.graph.adj.entry(a).or_default().insert(b, age);
        }
        for (a, m) in &s.graph.adj {
            for (b, age) in m {
                if s.graph.adj.get(b).and_then(|mb| mb.get(a)) != Some(age) {
                    return corrupt(format!("edge {a}-{b} is not symmetric"));
                }
            }
        }
        if s.space.len() >= s.config.index.min_nodes {
            s.index = Some(AnnIndex::build(&s.space, &s.config.index));
        }
        Ok(s)
    }
}

fn check_temperature(temperature: f32) -> Result<(), SoinnError> {
    if temperature > 0.0 && temperature.is_finite() {
        Ok(())
    } else {
        Err(SoinnError::InvalidConfig(
            "temperature must be positive".into(),
        ))
    }
}

/// Softmax of `−distance / temperature` over labels; category probabilities
/// are sums over their labels.
fn probabilities_from(
    dists: Vec<(Label, f32)>,
    temperature: f32,
) -> Result<ClassProbabilities, SoinnError> {
    if dists.is_empty() {
        return Err(SoinnError::EmptyNetwork);
    }
    let dmin = dists.iter().map(|d| d.1).fold(f32::INFINITY, f32::min);
    let exps: Vec<f32> = dists
        .iter()
        .map(|(_, d)| (-(d - dmin) / temperature).exp())
        .collect();
    let z: f32 = exps.iter().sum();
    let mut labels: Vec<(Label, f32)> = dists
        .into_iter()
        .zip(exps)
        .map(|((l, _), e)| (l, e / z))
        .collect();
    labels.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut cats: BTreeMap<String, f32> = BTreeMap::new();
    for (l, p) in &labels {
        *cats.entry(l.category.clone()).or_insert(0.0) += p;
    }
    let mut categories: Vec<(String, f32)> = cats.into_iter().collect();
    categories.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    Ok(ClassProbabilities { labels, categories })
}

/// E-SOINN's overlap factor from a subclass's mean and peak density.
fn alpha(mean: f64, max: f64) -> f64 {
    if max <= 2.0 * mean {
        0.0
    } else if max <= 3.0 * mean {
        0.5
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests;
