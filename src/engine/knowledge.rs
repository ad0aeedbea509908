//! What the service knows, category by category and instance by instance: the console's knowledge page.
//!
//! One answer joins the network (nodes, inputs), the view store (views, bytes, the newest view's time), the
//! correction counters and the held-out model's leave-one-view-out accuracy, so a tutor sees in one place what
//! each label rests on and how well it is recognised.

use std::collections::BTreeMap;

use serde::Serialize;

use super::heldout::HeldOutAccuracy;
use super::stats::LabelKey;
use super::Engine;
use crate::error::Result;

#[derive(Debug, Clone, Serialize)]
pub struct Knowledge {
    pub categories: Vec<CategoryKnowledge>,
    /// Whether the held-out accuracies describe the network as it is now (they are refitted shortly after
    /// the learner goes quiet).
    pub held_out_current: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct CategoryKnowledge {
    pub category: String,
    pub nodes: u64,
    pub inputs: u64,
    pub views: u64,
    pub view_bytes: u64,
    /// Unix seconds of the newest stored view of the category; absent when it keeps none.
    pub last_change: Option<u64>,
    pub held_out: HeldOutAccuracy,
    /// Corrections whose right answer was this category (it was missed).
    pub corrected_to: u64,
    /// Corrections where the robot had answered this category (a false positive).
    pub mistaken_for: u64,
    pub instances: Vec<InstanceKnowledge>,
}

#[derive(Debug, Clone, Serialize)]
pub struct InstanceKnowledge {
    /// Absent for what was learned with the category alone.
    pub instance: Option<String>,
    pub nodes: u64,
    pub inputs: u64,
    pub views: u64,
    pub view_bytes: u64,
    pub last_change: Option<u64>,
    pub held_out: HeldOutAccuracy,
}

impl Engine {
    pub fn knowledge(&self) -> Result<Knowledge> {
        let learner_stats = self.learner().read().stats();
        let labels = super::stats::per_label(self, &learner_stats);
        let mut newest: BTreeMap<LabelKey, u64> = BTreeMap::new();
        for (_, meta) in self.learner().store().view_metas()? {
            let at = newest
                .entry((meta.label.category, meta.label.instance))
                .or_default();
            *at = (*at).max(meta.created_at);
        }
        let fitted = self.held_out();
        let mut held_out: BTreeMap<LabelKey, HeldOutAccuracy> = BTreeMap::new();
        for (label, accuracy) in &fitted.per_label {
            held_out.insert((label.category.clone(), label.instance.clone()), *accuracy);
        }
        let counters = self.counters().report()?;
        let mut categories: BTreeMap<String, CategoryKnowledge> = BTreeMap::new();
        for ((category, instance), storage) in labels {
            let key = (category.clone(), instance.clone());
            let last_change = newest.get(&key).copied();
            let accuracy = held_out.get(&key).copied().unwrap_or_default();
            let entry = categories
                .entry(category.clone())
                .or_insert_with(|| CategoryKnowledge {
                    corrected_to: counters.corrected_to.get(&category).copied().unwrap_or(0),
                    mistaken_for: counters.mistaken_for.get(&category).copied().unwrap_or(0),
                    category,
                    nodes: 0,
                    inputs: 0,
                    views: 0,
                    view_bytes: 0,
                    last_change: None,
                    held_out: HeldOutAccuracy::default(),
                    instances: Vec::new(),
                });
            entry.nodes += storage.nodes;
            entry.inputs += storage.inputs;
            entry.views += storage.views;
            entry.view_bytes += storage.view_bytes;
            entry.last_change = entry.last_change.max(last_change);
            entry.held_out.samples += accuracy.samples;
            entry.held_out.correct += accuracy.correct;
            entry.instances.push(InstanceKnowledge {
                instance,
                nodes: storage.nodes,
                inputs: storage.inputs,
                views: storage.views,
                view_bytes: storage.view_bytes,
                last_change,
                held_out: accuracy,
            });
        }
        Ok(Knowledge {
            categories: categories.into_values().collect(),
            held_out_current: self.learner().open_set().1 == self.learner().knowledge_generation(),
        })
    }
}
