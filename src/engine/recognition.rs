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
    /// Best category (the top of `top_k`); empty when the learner knows nothing yet.
    pub category: String,
    /// The most probable learned instance of `category`, when its labels name instances.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    /// Probability of `category`, given that the object is of a learned category (calibrated on learned
    /// views scored as new instances).
    pub confidence: f64,
    /// Probability that the object is `instance`: new instances taken into account, so a view of an object
    /// never taught gets a low one (0 without an instance).
    pub instance_confidence: f64,
    /// The object belongs to no learned category.
    pub unknown: bool,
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
        let mut result = self.classify_perceived(&perceived, top_k)?;
        let mut timings = perceived.timings;
        timings.search_ms = ms(t_search);
        result.steps = step_names(&perceived.report);
        if result.unknown || (result.new_instance && self.config().queue_new_instances) {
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

    /// Whether queries are compared with depth: only when every learned view came with depth too.
    pub fn compare_with_depth(&self) -> bool {
        self.learner().store().all_views_have_depth()
    }

    /// Classification of an already perceived crop.
    pub fn classify_perceived(
        &self,
        perceived: &super::perceive::Perceived,
        top_k: usize,
    ) -> Result<Classification> {
        let with_depth = self.compare_with_depth();
        let mut result = self.classify_vector(perceived.query(with_depth), top_k)?;
        result.compared_on = if with_depth && perceived.rgb_vector.is_some() {
            "rgb_depth"
        } else {
            "rgb"
        };
        Ok(result)
    }

    /// The held-out model's answer for a query vector, `None` while the learner knows nothing.
    pub fn answer(&self, query: &[f32]) -> Result<Option<crate::openset::Answer>> {
        let fitted = self.held_out().current();
        let network = self.learner().read();
        if network.node_count() == 0 {
            return Ok(None);
        }
        let hits = network
            .label_hits(query)
            .map_err(super::learner::soinn_error)?;
        let nearest = hits
            .iter()
            .min_by(|a, b| a.distance.total_cmp(&b.distance))
            .map(|h| (h.distance, h.node));
        // The learner's own novelty test, asked only while the held-out model has no threshold.
        let fallback = || match nearest {
            Some((d, node)) => {
                let t = network.similarity_threshold(node);
                if t > 0.0 {
                    d / t
                } else {
                    f32::INFINITY
                }
            }
            None => f32::INFINITY,
        };
        let distances: Vec<(crate::soinn::Label, f32)> =
            hits.iter().map(|h| (h.label.clone(), h.distance)).collect();
        let override_t = self.temperature_fitted().then(|| self.temperature());
        Ok(fitted.model.answer(&distances, fallback, override_t))
    }

    /// Classification of an already extracted feature vector.
    pub fn classify_vector(&self, vector: &[f32], top_k: usize) -> Result<Classification> {
        let Some(answer) = self.answer(vector)? else {
            return Ok(Classification {
                category: String::new(),
                instance: None,
                confidence: 0.0,
                instance_confidence: 0.0,
                unknown: true,
                unknown_score: None,
                new_instance: true,
                new_instance_score: None,
                top_k: Vec::new(),
                top_k_instances: Vec::new(),
                compared_on: "rgb",
                unknown_id: None,
                steps: Vec::new(),
                timings: Timings::default(),
            });
        };
        let top_k_categories = answer
            .categories
            .iter()
            .take(top_k)
            .map(|(category, p)| ScoredClass {
                category: category.clone(),
                instance: None,
                confidence: *p,
            })
            .collect();
        let top_k_instances = answer
            .labels
            .iter()
            .take(top_k)
            .map(|(label, p)| ScoredClass {
                category: label.category.clone(),
                instance: label.instance.clone(),
                confidence: *p,
            })
            .collect();
        let instance = answer.label.instance.clone();
        Ok(Classification {
            category: answer.category,
            instance_confidence: if instance.is_some() {
                answer.label_confidence
            } else {
                0.0
            },
            instance,
            confidence: answer.confidence,
            unknown: answer.unknown,
            unknown_score: Some(answer.unknown_score),
            new_instance: answer.new_instance,
            new_instance_score: Some(answer.new_instance_score),
            top_k: top_k_categories,
            top_k_instances,
            compared_on: "rgb",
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
            perceived.query(self.compare_with_depth()),
            &label,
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
