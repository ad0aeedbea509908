//! The values the network takes and gives: labels, errors, learning outcomes,
//! predictions and statistics.

use super::graph::NodeId;
use serde::{Deserialize, Serialize};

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

    pub(super) fn validate(&self) -> Result<(), SoinnError> {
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

    pub(super) fn key(&self) -> String {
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
