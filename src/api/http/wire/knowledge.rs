//! What the learner knows (`GET /v1/knowledge`, `GET /v1/classes`) and forgetting it.

use serde::Serialize;
use utoipa::ToSchema;

use crate::engine::{heldout, knowledge, learner, stats};

#[derive(Serialize, ToSchema)]
pub struct Knowledge {
    pub categories: Vec<CategoryKnowledge>,
    /// Whether the held-out accuracies describe the network as it is now (they are refitted shortly after
    /// the learner goes quiet).
    pub held_out_current: bool,
}

impl From<knowledge::Knowledge> for Knowledge {
    fn from(value: knowledge::Knowledge) -> Self {
        let knowledge::Knowledge {
            categories,
            held_out_current,
        } = value;
        Self {
            categories: categories.into_iter().map(Into::into).collect(),
            held_out_current,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct CategoryKnowledge {
    pub category: String,
    pub nodes: u64,
    pub inputs: u64,
    pub views: u64,
    pub view_bytes: u64,
    /// Unix seconds of the newest stored view of the category; absent when it keeps none.
    #[schema(nullable = false)]
    pub last_change: Option<u64>,
    pub held_out: HeldOutAccuracy,
    /// Corrections whose right answer was this category (it was missed).
    pub corrected_to: u64,
    /// Corrections where the robot had answered this category (a false positive).
    pub mistaken_for: u64,
    pub instances: Vec<InstanceKnowledge>,
}

impl From<knowledge::CategoryKnowledge> for CategoryKnowledge {
    fn from(value: knowledge::CategoryKnowledge) -> Self {
        let knowledge::CategoryKnowledge {
            category,
            nodes,
            inputs,
            views,
            view_bytes,
            last_change,
            held_out,
            corrected_to,
            mistaken_for,
            instances,
        } = value;
        Self {
            category,
            nodes,
            inputs,
            views,
            view_bytes,
            last_change,
            held_out: held_out.into(),
            corrected_to,
            mistaken_for,
            instances: instances.into_iter().map(Into::into).collect(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct InstanceKnowledge {
    /// Absent for what was learned with the category alone.
    #[schema(nullable = false)]
    pub instance: Option<String>,
    pub nodes: u64,
    pub inputs: u64,
    pub views: u64,
    pub view_bytes: u64,
    #[schema(nullable = false)]
    pub last_change: Option<u64>,
    pub held_out: HeldOutAccuracy,
}

impl From<knowledge::InstanceKnowledge> for InstanceKnowledge {
    fn from(value: knowledge::InstanceKnowledge) -> Self {
        let knowledge::InstanceKnowledge {
            instance,
            nodes,
            inputs,
            views,
            view_bytes,
            last_change,
            held_out,
        } = value;
        Self {
            instance,
            nodes,
            inputs,
            views,
            view_bytes,
            last_change,
            held_out: held_out.into(),
        }
    }
}

/// Leave-one-view-out accuracy of one label: each of its sampled stored views scored with the view's own share
/// taken out of the network, counted right when the nearest label is of the view's category.
#[derive(Serialize, ToSchema)]
pub struct HeldOutAccuracy {
    pub samples: u64,
    pub correct: u64,
}

impl From<heldout::HeldOutAccuracy> for HeldOutAccuracy {
    fn from(value: heldout::HeldOutAccuracy) -> Self {
        let heldout::HeldOutAccuracy { samples, correct } = value;
        Self { samples, correct }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ClassInfo {
    pub category: String,
    pub nodes: u64,
    pub instances: Vec<InstanceInfo>,
}

impl From<stats::ClassInfo> for ClassInfo {
    fn from(value: stats::ClassInfo) -> Self {
        let stats::ClassInfo {
            category,
            nodes,
            instances,
        } = value;
        Self {
            category,
            nodes,
            instances: instances.into_iter().map(Into::into).collect(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct InstanceInfo {
    pub instance: String,
    pub nodes: u64,
}

impl From<stats::InstanceInfo> for InstanceInfo {
    fn from(value: stats::InstanceInfo) -> Self {
        let stats::InstanceInfo { instance, nodes } = value;
        Self { instance, nodes }
    }
}

/// Hierarchical label: a category, optionally refined by an instance.
#[derive(Serialize, ToSchema)]
pub struct Label {
    pub category: String,
    pub instance: Option<String>,
}

impl From<lore_learner::Label> for Label {
    fn from(value: lore_learner::Label) -> Self {
        let lore_learner::Label { category, instance } = value;
        Self { category, instance }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ClassList {
    pub classes: Vec<ClassInfo>,
}

impl From<Vec<stats::ClassInfo>> for ClassList {
    fn from(classes: Vec<stats::ClassInfo>) -> Self {
        Self {
            classes: classes.into_iter().map(Into::into).collect(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct Forgotten {
    pub nodes_removed: usize,
    pub views_removed: usize,
    /// The knowledge generation the forget made.
    pub generation: u64,
}

impl From<learner::Forgotten> for Forgotten {
    fn from(value: learner::Forgotten) -> Self {
        let learner::Forgotten {
            nodes_removed,
            views_removed,
            generation,
        } = value;
        Self {
            nodes_removed,
            views_removed,
            generation,
        }
    }
}
