//! The learner's journal entries: every mutation of the network, in the order it was applied.

use serde::{Deserialize, Serialize};

use lore_learner::Label;

/// One learner mutation, in the order it was applied.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum JournalEntry {
    Learn {
        vector: Vec<f32>,
        label: Label,
    },
    Forget {
        category: String,
        instance: Option<String>,
    },
    /// Re-estimate the whitening from the covariance seen so far (taken when the learner is idle).
    RefreshMetric,
}
