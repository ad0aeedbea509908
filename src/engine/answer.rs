//! What an answer says, in the engine's terms: a classification with its ranked categories and instances,
//! the outcome of learning one example, and the prediction recorded with a queued unknown. Every path that
//! scores a view (classify, observation, the unknown queue) ranks it here, so they cannot disagree.

use serde::{Deserialize, Serialize};

use super::learner::Learned;
use super::perceive::Timings;
use crate::openset::Answer;
use crate::store::unknowns::{StoredPrediction, StoredScore};
use lore_learner::LearnAction;

pub const DEFAULT_TOP_K: usize = 5;
pub const MAX_TOP_K: usize = 100;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ScoredClass {
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub instance: Option<String>,
    pub confidence: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Classification {
    /// Best category (the top of `top_k`); empty when the learner knows nothing yet.
    pub category: String,
    /// The most probable learned instance of `category`, when its labels name instances.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    /// Probability of `category` for an object of a learned category (calibrated on learned views scored as
    /// new instances); when `unknown` is set, times `1 − p_unknown`, so then always below one half.
    pub confidence: f64,
    /// Probability that the object is `instance`: new instances taken into account, so a view of an object
    /// never taught gets a low one (0 without an instance).
    pub instance_confidence: f64,
    /// The object belongs to no learned category: `unknown_score` above 1, where `p_unknown` passes one half.
    pub unknown: bool,
    /// Probability that the object belongs to no learned category (1 while nothing is learned).
    pub p_unknown: f64,
    /// Probability that the object is none of the learned instances, a new instance of a learned category or
    /// unknown (so at least `p_unknown`).
    pub p_new_instance: f64,
    /// Category novelty: 0 for a typical new instance of a learned category, above 1 beyond the threshold
    /// that sets `unknown`; absent while the learner knows nothing.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unknown_score: Option<f64>,
    /// The object is none of the learned instances (a new instance of a learned category, or unknown).
    pub new_instance: bool,
    /// Instance novelty, on the same scale as `unknown_score` against new views of learned instances.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub new_instance_score: Option<f64>,
    /// Ranked categories with their probabilities.
    pub top_k: Vec<ScoredClass>,
    /// Ranked finest labels (instances where known) with the probability of being that one.
    pub top_k_instances: Vec<ScoredClass>,
    /// The modalities the crop was compared on: `rgb_depth` when it came with depth and every learned view
    /// did too, `rgb` otherwise.
    pub compared_on: &'static str,
    /// Id of the unknown-queue entry holding this crop, when it was queued.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unknown_id: Option<u64>,
    /// The knowledge generation the answer was computed on: committed learning batches (examples,
    /// corrections, labelled unknowns, teaching commits, forgets) over the store's life. An answer given
    /// after a learning call was acknowledged has at least the generation that call returned; the same crop
    /// asked at the same generation gets the same answer, on any replica and after a restart.
    pub generation: u64,
    pub steps: Vec<String>,
    pub timings: Timings,
}

#[derive(Debug, Clone, Serialize)]
pub struct LearnResult {
    /// `inserted`, `updated` or `conflict`.
    pub outcome: &'static str,
    pub node_id: u64,
    pub nodes: u64,
    pub view_id: Option<u64>,
    pub new_class: bool,
    /// The knowledge generation this learning made: every answer computed from now on has at least it.
    pub generation: u64,
}

fn action_name(action: LearnAction) -> &'static str {
    match action {
        LearnAction::Inserted => "inserted",
        LearnAction::Updated => "updated",
        LearnAction::Conflict => "conflict",
    }
}

impl From<Learned> for LearnResult {
    fn from(l: Learned) -> Self {
        LearnResult {
            outcome: action_name(l.outcome.action),
            node_id: l.outcome.node,
            nodes: l.nodes as u64,
            view_id: l.view_id,
            new_class: l.outcome.new_class,
            generation: l.generation,
        }
    }
}

impl Classification {
    /// The answer ranked to `top_k` categories and finest labels; `None` (nothing learned yet) is unknown
    /// with nothing ranked.
    pub fn from_answer(answer: Option<&Answer>, top_k: usize) -> Self {
        let mut result = Classification {
            category: String::new(),
            instance: None,
            confidence: 0.0,
            instance_confidence: 0.0,
            unknown: true,
            p_unknown: 1.0,
            p_new_instance: 1.0,
            unknown_score: None,
            new_instance: true,
            new_instance_score: None,
            top_k: Vec::new(),
            top_k_instances: Vec::new(),
            compared_on: "rgb",
            unknown_id: None,
            generation: 0,
            steps: Vec::new(),
            timings: Timings::default(),
        };
        let Some(answer) = answer else {
            return result;
        };
        result.top_k = answer
            .categories
            .iter()
            .take(top_k)
            .map(|(category, p)| ScoredClass {
                category: category.clone(),
                instance: None,
                confidence: *p,
            })
            .collect();
        result.top_k_instances = answer
            .labels
            .iter()
            .take(top_k)
            .map(|(label, p)| ScoredClass {
                category: label.category.clone(),
                instance: label.instance.clone(),
                confidence: *p,
            })
            .collect();
        result.category = answer.category.clone();
        result.instance = answer.label.instance.clone();
        result.instance_confidence = if result.instance.is_some() {
            answer.label_confidence
        } else {
            0.0
        };
        result.confidence = answer.confidence;
        result.unknown = answer.unknown;
        result.p_unknown = answer.unknown_probability;
        result.p_new_instance = answer.new_instance_probability;
        result.unknown_score = Some(answer.unknown_score);
        result.new_instance = answer.new_instance;
        result.new_instance_score = Some(answer.new_instance_score);
        result
    }

    /// What the unknown queue records of this answer.
    pub fn stored_prediction(&self) -> StoredPrediction {
        StoredPrediction {
            category: self.category.clone(),
            instance: self.instance.clone(),
            confidence: self.confidence,
            novelty: self.unknown_score,
            top_k: self
                .top_k
                .iter()
                .map(|s| StoredScore {
                    category: s.category.clone(),
                    instance: s.instance.clone(),
                    confidence: s.confidence,
                })
                .collect(),
        }
    }
}
