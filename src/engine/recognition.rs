//! What robots ask for: classify a crop, learn labelled crops, correct a mistake, forget a class.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::learner::{validate_label, Forgotten, LearnItem, Learned};
use super::perceive::{ms, step_names, CropInput, Timings};
use super::Engine;
use crate::error::{Error, Result};
use crate::soinn::{Label, LearnAction};
use crate::store::views::{StoredView, ViewSource};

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
    /// Best category; empty when the learner knows nothing yet.
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    /// Probability of `category`.
    pub confidence: f64,
    /// Probability of `instance` (0 without one).
    pub instance_confidence: f64,
    /// The crop lies outside the similarity threshold of its nearest node: probably an object not taught yet.
    pub unknown: bool,
    /// Ranked categories with their probabilities.
    pub top_k: Vec<ScoredClass>,
    /// Ranked finest labels (instances where known) with their probabilities.
    pub top_k_instances: Vec<ScoredClass>,
    /// Distance to the nearest node over that node's similarity threshold (> 1 means outside it);
    /// absent while the learner knows nothing.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub novelty: Option<f64>,
    /// Id of the unknown-queue entry holding this crop, when it was called unknown and queued.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unknown_id: Option<u64>,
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
        }
    }
}

/// Labels from the wire: trims nothing, rejects empty parts, treats an empty instance as "none given".
pub fn make_label(category: &str, instance: Option<&str>) -> Result<Label> {
    let label = Label {
        category: category.to_string(),
        instance: instance.filter(|i| !i.is_empty()).map(str::to_string),
    };
    validate_label(&label)?;
    Ok(label)
}

fn unix_seconds() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

impl Engine {
    pub async fn classify(&self, crop: &CropInput, top_k: Option<usize>) -> Result<Classification> {
        let top_k = top_k.unwrap_or(DEFAULT_TOP_K);
        if top_k == 0 || top_k > MAX_TOP_K {
            return Err(Error::InvalidRequest(format!(
                "top_k must lie in 1..={MAX_TOP_K}, got {top_k}"
            )));
        }
        let started = Instant::now();
        let perceived = self.perceive(crop).await?;
        let t_search = Instant::now();
        let mut result = self.classify_vector(&perceived.vector, top_k)?;
        let mut timings = perceived.timings;
        timings.search_ms = ms(t_search);
        result.steps = step_names(&perceived.report);
        if result.unknown {
            let pending = super::unknowns::Pending {
                crop: crop.clone(),
                vector: perceived.vector,
                prediction: super::unknowns::prediction_of(&result),
                source: crate::store::unknowns::UnknownSource::Classify,
                model_id: self.model_id().to_string(),
            };
            // Queueing flushes the store; off the async workers like every other blocking store write.
            let engine = self.clone();
            result.unknown_id = tokio::task::spawn_blocking(move || engine.queue_unknown(pending))
                .await
                .ok()
                .flatten()
                .map(|q| q.id);
        }
        timings.total_ms = ms(started);
        result.timings = timings;
        self.counters().add_classification();
        Ok(result)
    }

    /// Classification of an already extracted feature vector.
    pub fn classify_vector(&self, vector: &[f32], top_k: usize) -> Result<Classification> {
        let network = self.learner().read();
        if network.node_count() == 0 {
            return Ok(Classification {
                category: String::new(),
                instance: None,
                confidence: 0.0,
                instance_confidence: 0.0,
                unknown: true,
                top_k: Vec::new(),
                top_k_instances: Vec::new(),
                novelty: None,
                unknown_id: None,
                steps: Vec::new(),
                timings: Timings::default(),
            });
        }
        let (prediction, probabilities) = network
            .classify_with_probabilities(vector, top_k.max(3), self.temperature())
            .map_err(super::learner::soinn_error)?;
        drop(network);
        let mut categories: Vec<ScoredClass> = probabilities
            .categories
            .iter()
            .map(|(category, p)| ScoredClass {
                category: category.clone(),
                instance: None,
                confidence: f64::from(*p),
            })
            .collect();
        categories.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        let mut labels: Vec<ScoredClass> = probabilities
            .labels
            .iter()
            .map(|(label, p)| ScoredClass {
                category: label.category.clone(),
                instance: label.instance.clone(),
                confidence: f64::from(*p),
            })
            .collect();
        labels.sort_by(|a, b| b.confidence.total_cmp(&a.confidence));
        let confidence = categories
            .iter()
            .find(|c| c.category == prediction.category)
            .map_or(0.0, |c| c.confidence);
        let instance = prediction.label.instance.clone();
        let instance_confidence = labels
            .iter()
            .find(|l| {
                l.category == prediction.category && l.instance == instance && instance.is_some()
            })
            .map_or(0.0, |l| l.confidence);
        categories.truncate(top_k);
        labels.truncate(top_k);
        let novelty = (prediction.threshold > 0.0)
            .then(|| f64::from(prediction.distance / prediction.threshold));
        Ok(Classification {
            category: prediction.category,
            instance,
            confidence,
            instance_confidence,
            unknown: prediction.unknown,
            top_k: categories,
            top_k_instances: labels,
            novelty,
            unknown_id: None,
            steps: Vec::new(),
            timings: Timings::default(),
        })
    }

    /// Learns labelled crops immediately and keeps them in the view store.
    pub async fn learn_examples(
        &self,
        examples: Vec<(CropInput, Label)>,
        source: ViewSource,
    ) -> Result<Vec<LearnResult>> {
        if examples.is_empty() {
            return Err(Error::InvalidRequest("no examples given".into()));
        }
        let max = self.config().max_examples_per_request;
        if examples.len() > max {
            return Err(Error::PayloadTooLarge(format!(
                "{} examples in one request; at most {max}",
                examples.len()
            )));
        }
        for (_, label) in &examples {
            validate_label(label)?;
        }
        let model_id = self.model_id().to_string();
        let mut items = Vec::with_capacity(examples.len());
        for (crop, label) in examples {
            let perceived = self.perceive(&crop).await?;
            let (rgb, depth, mask) = crop.stored();
            items.push(LearnItem {
                vector: perceived.vector.clone(),
                label: label.clone(),
                view: Some(StoredView {
                    label,
                    source: source.clone(),
                    rgb,
                    depth,
                    mask,
                    features: perceived.vector,
                    model_id: model_id.clone(),
                    created_at: unix_seconds(),
                }),
            });
        }
        let learned = self.learner().learn(items).await?;
        Ok(learned.into_iter().map(LearnResult::from).collect())
    }

    /// A crop the robot got wrong: learned like an example and counted against the predicted class, in one
    /// transaction. The network that made the mistake scores the crop first, which makes it held-out
    /// calibration evidence.
    pub async fn correct(
        &self,
        crop: CropInput,
        label: Label,
        predicted: Option<Label>,
    ) -> Result<LearnResult> {
        validate_label(&label)?;
        let perceived = self.perceive(&crop).await?;
        let evidence = self.held_out_evidence(
            &perceived.vector,
            &label.category,
            crate::store::evidence::EvidenceSource::Correction,
        );
        let mut counters = vec![
            crate::store::counters::CORRECTIONS_KEY.to_string(),
            format!(
                "{}{}",
                crate::store::counters::PREFIX_CORRECTED,
                label.category
            ),
        ];
        if let Some(p) = predicted.as_ref().filter(|p| !p.category.is_empty()) {
            counters.push(format!(
                "{}{}",
                crate::store::counters::PREFIX_MISTAKEN,
                p.category
            ));
        }
        let (rgb, depth, mask) = crop.stored();
        let item = LearnItem {
            vector: perceived.vector.clone(),
            label: label.clone(),
            view: Some(StoredView {
                label,
                source: ViewSource::Correction,
                rgb,
                depth,
                mask,
                features: perceived.vector,
                model_id: self.model_id().to_string(),
                created_at: unix_seconds(),
            }),
        };
        let alongside = crate::store::learner::Alongside {
            counters,
            evidence: evidence.into_iter().collect(),
            ..Default::default()
        };
        self.learner()
            .learn_with(vec![item], alongside)
            .await?
            .pop()
            .map(LearnResult::from)
            .ok_or_else(|| Error::Internal("the learner returned no result".into()))
    }

    pub async fn forget(&self, category: &str, instance: Option<&str>) -> Result<Forgotten> {
        let label = make_label(category, instance)?;
        self.learner().forget(label.category, label.instance).await
    }
}
