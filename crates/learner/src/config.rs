//! The learner's parameters and the choices among its rules.

use super::metric::{Metric, WhitenConfig};
use super::search::IndexConfig;
use super::types::SoinnError;
use serde::{Deserialize, Serialize};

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
    pub(super) fn validate(&self) -> Result<(), SoinnError> {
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
