//! What robots ask for: classify a crop, learn labelled crops, correct a mistake, forget a class.

use std::time::Instant;

use super::answer::{Classification, LearnResult, DEFAULT_TOP_K, MAX_TOP_K};
use super::learner::{validate_label, Forgotten, LearnItem};
use super::perceive::{ms, step_names, CropInput};
use super::Engine;
use crate::error::{Error, Result};
use crate::store::views::{StoredView, ViewSource};
use lore_learner::Label;

/// A label to learn, from the wire: trims nothing, treats an empty instance as "none given", and refuses
/// what [`validate_label`] refuses.
pub fn make_label(category: &str, instance: Option<&str>) -> Result<Label> {
    let label = wire_label(category, instance);
    validate_label(&label)?;
    Ok(label)
}

/// A label naming something already learned (to forget it): any non-blank label, so one learned before
/// the rules of [`validate_label`] existed can still be named.
pub fn existing_label(category: &str, instance: Option<&str>) -> Result<Label> {
    let label = wire_label(category, instance);
    super::labels::validate_existing_label(&label)?;
    Ok(label)
}

fn wire_label(category: &str, instance: Option<&str>) -> Label {
    Label {
        category: category.to_string(),
        instance: instance.filter(|i| !i.is_empty()).map(str::to_string),
    }
}

/// How many ranked classes to answer with: the default when none is asked for, refused outside
/// `1..=MAX_TOP_K`.
pub fn checked_top_k(top_k: Option<usize>) -> Result<usize> {
    let top_k = top_k.unwrap_or(DEFAULT_TOP_K);
    if top_k == 0 || top_k > MAX_TOP_K {
        return Err(Error::InvalidRequest(format!(
            "top_k must lie in 1..={MAX_TOP_K}, got {top_k}"
        )));
    }
    Ok(top_k)
}

/// The crop a novel answer keeps for the tutor, made only when the answer is novel.
pub(super) enum NovelCrop {
    /// The crop as the client posted it.
    Posted(CropInput),
    /// A crop cut from a frame, kept as the PNG files a client would have posted.
    Cut(lore_vision::Crop),
}

impl NovelCrop {
    fn into_input(self) -> Result<CropInput> {
        match self {
            NovelCrop::Posted(crop) => Ok(crop),
            NovelCrop::Cut(crop) => CropInput::png(&crop),
        }
    }
}

impl Engine {
    pub async fn classify(&self, crop: &CropInput, top_k: Option<usize>) -> Result<Classification> {
        let top_k = checked_top_k(top_k)?;
        let started = Instant::now();
        let perceived = self.perceive(crop).await?;
        let mut result = self
            .answer_perceived(perceived, top_k, || NovelCrop::Posted(crop.clone()))
            .await?;
        result.timings.total_ms = ms(started);
        Ok(result)
    }

    /// The answer to one perceived crop as a robot gets it: classified, its steps named, queued for the
    /// tutor when it is novel (`novel_crop` gives the crop to keep, only then), and counted.
    pub(super) async fn answer_perceived(
        &self,
        perceived: super::perceive::Perceived,
        top_k: usize,
        novel_crop: impl FnOnce() -> NovelCrop,
    ) -> Result<Classification> {
        let t_search = Instant::now();
        let mut result = self.classify_perceived(&perceived, top_k)?;
        let mut timings = perceived.timings;
        timings.search_ms = ms(t_search);
        super::speed::record_search(timings.search_ms);
        result.steps = step_names(&perceived.report);
        if result.unknown || (result.new_instance && self.config().queue_new_instances) {
            let (vector, prediction) = (perceived.vector, result.stored_prediction());
            let novel = novel_crop();
            // Queueing flushes the store (and a cut crop is encoded first); off the async workers like every
            // other blocking store write.
            let engine = self.clone();
            result.unknown_id = tokio::task::spawn_blocking(move || {
                let crop = novel
                    .into_input()
                    .map_err(
                        |e| tracing::warn!(error = %e, "cannot keep a novel crop for the tutor"),
                    )
                    .ok()?;
                engine.queue_unknown(super::unknowns::Pending {
                    crop,
                    vector,
                    prediction,
                    source: crate::store::unknowns::UnknownSource::Classify,
                    model_id: engine.model_id().to_string(),
                })
            })
            .await
            .ok()
            .flatten()
            .map(|q| q.id);
        }
        result.timings = timings;
        self.counters().add_classification();
        crate::telemetry::metrics().count_outcome(
            crate::telemetry::AnswerSource::Classify,
            crate::telemetry::Outcome::of(result.unknown, result.new_instance),
        );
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
        Ok(self.answer_with_generation(query)?.0)
    }

    /// The answer with the knowledge generation it was computed on, which the learner publishes (with the
    /// open-set model) only after the network has taken in the whole batch that made it.
    pub fn answer_with_generation(
        &self,
        query: &[f32],
    ) -> Result<(Option<crate::openset::Answer>, u64)> {
        let (fitted, generation) = self.learner().open_set();
        let network = self.learner().read();
        let override_t = self.temperature_fitted().then(|| self.temperature());
        Ok((fitted.answer(&*network, query, override_t)?, generation))
    }

    /// Classification of an already extracted feature vector.
    pub fn classify_vector(&self, vector: &[f32], top_k: usize) -> Result<Classification> {
        let (answer, generation) = self.answer_with_generation(vector)?;
        let mut result = Classification::from_answer(answer.as_ref(), top_k);
        result.generation = generation;
        Ok(result)
    }

    /// Learns labelled crops immediately and keeps them in the view store.
    pub async fn learn_examples(
        &self,
        examples: Vec<(CropInput, Label)>,
    ) -> Result<Vec<LearnResult>> {
        self.check_writable()?;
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
            let perceived = self.perceive_to_learn(&crop).await?;
            let (rgb, depth, mask) = crop.stored();
            items.push(LearnItem {
                vector: perceived.vector.clone(),
                label: label.clone(),
                view: Some(StoredView {
                    label,
                    source: ViewSource::Example,
                    rgb,
                    depth,
                    mask,
                    features: perceived.vector,
                    model_id: model_id.clone(),
                    created_at: crate::store::unix_seconds(),
                }),
            });
        }
        let labels: Vec<String> = items
            .iter()
            .map(|i| super::audit::label_text(&i.label))
            .collect();
        let alongside = crate::store::learner::Alongside {
            audit: Some(self.audit_note("learn_examples", labels.join(","))),
            ..Default::default()
        };
        let learned = self.learner().learn_with(items, alongside).await?;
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
        self.check_writable()?;
        validate_label(&label)?;
        let perceived = self.perceive_to_learn(&crop).await?;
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
        let audit = Some(self.audit_note("correct", super::audit::label_text(&label)));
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
                created_at: crate::store::unix_seconds(),
            }),
        };
        let alongside = crate::store::learner::Alongside {
            counters,
            evidence: evidence.into_iter().collect(),
            audit,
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
        self.check_writable()?;
        let label = existing_label(category, instance)?;
        let note = self.audit_note("forget", super::audit::label_text(&label));
        self.learner()
            .forget_with(label.category, label.instance, Some(note))
            .await
    }
}
