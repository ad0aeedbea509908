//! Calibration measured online. Whenever the service learns the true label of a view the learner scored
//! before it was taught that view (a correction, a labelled unknown, a captured view of a teaching session
//! scored by the network as it was before the session), the view's per-class distances become one held-out
//! sample in a bounded ring (`store::evidence`). `/v1/stats` reports the reliability diagram, ECE and MCE at
//! the temperature in use and at the one the samples would fit.
//!
//! Fitting is an operator call (`POST /v1/calibration/fit`), not automatic: the temperature sets the
//! observation sessions' stopping behaviour, and a service whose stopping rule drifts with every correction
//! is hard to reason about. The fitted value is persisted in the `meta` tree and wins over `--temperature`
//! from then on. It never changes the learner, so the journal and its replay are unaffected.
//!
//! Each sample describes the network that scored it; samples from long ago describe an older, smaller
//! network, which is why the ring is bounded and the oldest samples leave first.
//!
//! Reliability is taken at the level the learner scores: the confidence of a sample is its most probable
//! label's probability, and it is right when that label's category is the true one.

use serde::Serialize;

use super::Engine;
use crate::error::{Error, Result};
use crate::store::evidence::{AnswerRecord, EvidenceRecord, EvidenceSource};
use crate::store::learner::TEMPERATURE_KEY;
use crate::store::migrate::META_TREE;
use lore_calibration::{
    fit_temperature, negative_log_likelihood, reliability, softmax_distances, DistanceSample,
    Reliability, ReliabilityBin, RELIABILITY_BINS,
};
pub use lore_calibration::{informative, mistakes};
use lore_learner::Label;

/// Held-out samples below which `POST /v1/calibration/fit` refuses: fewer say little about a temperature.
pub const MIN_FIT_EVIDENCE: usize = 20;
/// Wrong answers among them the fit needs: without mistakes the likelihood keeps rising as the temperature
/// falls, and the "fit" is only the search's lower bound (every probability 0 or 1).
pub const MIN_FIT_MISTAKES: usize = 3;
/// Key in the `meta` tree of the fitted temperature (f32, big-endian bits).

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EvidenceCounts {
    pub corrections: usize,
    pub unknowns: usize,
    pub teaching: usize,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CalibrationReport {
    /// Held-out samples in the ring (each has a right and a wrong class among the learner's classes).
    pub evidence: usize,
    pub capacity: usize,
    pub sources: EvidenceCounts,
    /// Samples whose most probable label was of a wrong category (the same at every temperature).
    pub mistakes: usize,
    /// The softmax temperature per-view probabilities use now.
    pub temperature: f32,
    /// `config` (the `--temperature` value) or `fitted` (applied by `POST /v1/calibration/fit`).
    pub temperature_source: &'static str,
    pub ece: f32,
    pub mce: f32,
    /// Mean negative log-likelihood of the true categories at `temperature`.
    pub nll: f64,
    pub bins: Vec<ReliabilityBin>,
    /// The temperature minimising the samples' NLL; absent while the evidence holds no mistake.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fitted_temperature: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fitted_ece: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fitted_mce: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fitted_nll: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fitted_bins: Option<Vec<ReliabilityBin>>,
    /// Reliability of the category `confidence` classify returned for the held-out views.
    pub category: AnswerReliability,
    /// Reliability of the `instance_confidence` it returned, for held-out views whose label names an
    /// instance (an instance answer for an instance never taught is always wrong).
    pub instance: AnswerReliability,
    /// The model answers are calibrated with, fitted on the learned views.
    pub held_out: HeldOutSummary,
}

/// Reliability of answers as they were given.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AnswerReliability {
    pub answers: usize,
    pub ece: f32,
    pub mce: f32,
    /// Wrong answers given with a confidence of at least 0.999.
    pub wrong_above_999: usize,
    pub bins: Vec<ReliabilityBin>,
}

/// What the held-out model was fitted on and what it set.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct HeldOutSummary {
    /// Whether it is the model the knowledge as it is now calls for: the learner brings it up to date with
    /// every batch before acknowledging the batch, so this is false only while a batch is being applied.
    pub current: bool,
    /// The knowledge generation of the batch after which it was fitted (it is refitted after each refresh
    /// of the whitened metric and when the label set grows by a quarter or shrinks).
    pub generation: u64,
    /// What the category threshold was set against.
    pub category_evidence: crate::openset::CategoryEvidence,
    /// Learned views it was fitted on, and how long the fit took.
    pub views: usize,
    pub seconds: f64,
    pub samples: crate::openset::SampleCounts,
    pub category: LevelSummary,
    pub instance: LevelSummary,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LevelSummary {
    pub temperature: f32,
    /// `held_out` (fitted on the learned views) or `fallback` (too few of them, or no mistakes).
    pub temperature_source: crate::openset::TemperatureSource,
    pub fit_samples: usize,
    pub fit_mistakes: usize,
    /// Held-out scores the novelty threshold was set from; no threshold below ten.
    pub threshold_samples: usize,
    pub threshold: Option<f32>,
    /// Groups (categories, or finest labels) with a spread of their own, and the pooled spread.
    pub groups_with_scale: usize,
    pub pooled_scale: Option<f32>,
}

impl LevelSummary {
    fn of(level: &crate::openset::Level) -> Self {
        Self {
            temperature: level.temperature,
            temperature_source: level.temperature_source,
            fit_samples: level.fit_samples,
            fit_mistakes: level.fit_mistakes,
            threshold_samples: level.threshold_samples,
            threshold: level.threshold.map(|t| t.at),
            groups_with_scale: level.scales.len(),
            pooled_scale: level.pooled_scale,
        }
    }
}

fn answer_reliability(pairs: impl Iterator<Item = (f32, bool)>) -> AnswerReliability {
    let (confidences, correct): (Vec<f32>, Vec<bool>) = pairs.unzip();
    let r = reliability(&confidences, &correct, RELIABILITY_BINS);
    AnswerReliability {
        answers: confidences.len(),
        ece: r.ece,
        mce: r.mce,
        wrong_above_999: confidences
            .iter()
            .zip(&correct)
            .filter(|(&c, &ok)| c >= 0.999 && !ok)
            .count(),
        bins: r.bins,
    }
}

/// The answer to a fit: what was in use, what is now.
#[derive(Debug, Clone, Serialize)]
pub struct CalibrationFit {
    pub previous_temperature: f32,
    pub temperature: f32,
    pub evidence: usize,
    pub calibration: CalibrationReport,
}

/// Reliability of the samples' most probable labels at `temperature`.
pub fn reliability_at(samples: &[DistanceSample], temperature: f32) -> Reliability {
    let mut confidences = Vec::with_capacity(samples.len());
    let mut correct = Vec::with_capacity(samples.len());
    for s in samples {
        let p = softmax_distances(&s.distances, temperature);
        if let Some((best, &conf)) = p.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) {
            confidences.push(conf);
            correct.push(s.correct.get(best).copied().unwrap_or(false));
        }
    }
    reliability(&confidences, &correct, RELIABILITY_BINS)
}

pub fn report(
    records: &[EvidenceRecord],
    capacity: usize,
    temperature: f32,
    temperature_source: &'static str,
    held_out: HeldOutSummary,
) -> CalibrationReport {
    let samples: Vec<DistanceSample> = records.iter().map(|r| r.sample.clone()).collect();
    let count = |source| records.iter().filter(|r| r.source == source).count();
    let current = reliability_at(&samples, temperature);
    let mistakes = mistakes(&samples);
    let fitted = (mistakes > 0).then(|| {
        let t = fit_temperature(&samples);
        (
            t,
            reliability_at(&samples, t),
            negative_log_likelihood(&samples, t),
        )
    });
    CalibrationReport {
        evidence: samples.len(),
        capacity,
        mistakes,
        sources: EvidenceCounts {
            corrections: count(EvidenceSource::Correction),
            unknowns: count(EvidenceSource::Unknown),
            teaching: count(EvidenceSource::Teach),
        },
        temperature,
        temperature_source,
        ece: current.ece,
        mce: current.mce,
        nll: negative_log_likelihood(&samples, temperature),
        bins: current.bins,
        fitted_temperature: fitted.as_ref().map(|f| f.0),
        fitted_ece: fitted.as_ref().map(|f| f.1.ece),
        fitted_mce: fitted.as_ref().map(|f| f.1.mce),
        fitted_nll: fitted.as_ref().map(|f| f.2),
        fitted_bins: fitted.map(|f| f.1.bins),
        category: answer_reliability(
            records
                .iter()
                .filter_map(|r| r.answer)
                .map(|a| (a.category_confidence, a.category_correct)),
        ),
        instance: answer_reliability(
            records
                .iter()
                .filter_map(|r| r.answer.and_then(|a| a.instance)),
        ),
        held_out,
    }
}

/// The temperature a previous fit persisted, if any.
pub fn stored_temperature(store: &crate::store::Store) -> Result<Option<f32>> {
    let meta = store.tree(META_TREE)?;
    Ok(meta
        .get(TEMPERATURE_KEY)?
        .and_then(|raw| <[u8; 4]>::try_from(raw.as_ref()).ok())
        .map(f32::from_be_bytes)
        .filter(|t| t.is_finite() && *t > 0.0))
}

impl Engine {
    /// The held-out sample of a view whose true label is `truth`, scored by the live network before it learns
    /// the view, with the answer classify gave for it; `None` when it would say nothing (empty network, or the
    /// category not yet known).
    pub fn held_out_evidence(
        &self,
        vector: &[f32],
        truth: &Label,
        source: EvidenceSource,
    ) -> Option<EvidenceRecord> {
        let (labels, distances): (Vec<_>, Vec<f32>) = {
            let network = self.learner().read();
            if network.node_count() == 0 {
                return None;
            }
            network.class_distances(vector).ok()?.into_iter().unzip()
        };
        let sample = DistanceSample {
            distances,
            correct: labels
                .iter()
                .map(|l: &Label| l.category == truth.category)
                .collect(),
        };
        if !informative(&sample) {
            return None;
        }
        let answer = self.answer(vector).ok().flatten().map(|a| AnswerRecord {
            category_confidence: a.confidence as f32,
            category_correct: a.category == truth.category,
            instance: truth
                .instance
                .is_some()
                .then(|| (a.label_confidence as f32, a.label == *truth)),
        });
        Some(EvidenceRecord {
            sample,
            source,
            created_at: crate::store::unix_seconds(),
            answer,
        })
    }

    /// The category temperature in use and where it comes from: an operator's fit, the held-out model, or
    /// the configuration.
    pub fn category_temperature(&self) -> (f32, &'static str) {
        if self.temperature_fitted() {
            return (self.temperature(), "fitted");
        }
        let fitted = self.held_out();
        match fitted.model.category.temperature_source {
            crate::openset::TemperatureSource::HeldOut => {
                (fitted.model.category.temperature, "held_out")
            }
            crate::openset::TemperatureSource::Fallback => (self.temperature(), "config"),
        }
    }

    fn held_out_summary(&self) -> HeldOutSummary {
        let (fitted, published) = self.learner().open_set();
        HeldOutSummary {
            current: published == self.learner().knowledge_generation(),
            generation: fitted.generation,
            category_evidence: fitted.model.category_evidence,
            views: fitted.views,
            seconds: fitted.seconds,
            samples: fitted.model.samples.clone(),
            category: LevelSummary::of(&fitted.model.category),
            instance: LevelSummary::of(&fitted.model.instance),
        }
    }

    /// Calibration over the evidence ring; the part computed from the ring is cached until the ring or the
    /// temperature changes.
    pub fn calibration(&self) -> CalibrationReport {
        let evidence = self.learner().store().evidence();
        let (temperature, source) = self.category_temperature();
        let version = evidence.lock().version;
        let held_out = self.held_out_summary();
        let mut cache = self.inner.calibration_cache.lock();
        if let Some((v, t, report)) = cache.as_ref() {
            if *v == version && *t == temperature.to_bits() {
                let mut report = report.clone();
                report.temperature_source = source;
                report.held_out = held_out;
                return report;
            }
        }
        let (version, records) = evidence.snapshot();
        let report = report(
            &records,
            self.config().calibration_capacity,
            temperature,
            source,
            held_out,
        );
        *cache = Some((version, temperature.to_bits(), report.clone()));
        report
    }

    /// Fits the temperature on the evidence, applies it to every later per-view probability and persists it
    /// (through the learner, so a fleet's replicas get it too).
    pub async fn fit_calibration(&self) -> Result<CalibrationFit> {
        self.check_writable()?;
        let engine = self.clone();
        let (temperature, evidence) = tokio::task::spawn_blocking(move || engine.fit_temperature())
            .await
            .map_err(|e| Error::Internal(format!("the fit stopped: {e}")))??;
        let previous = self.temperature();
        self.learner().record_temperature(temperature).await?;
        self.audit_after(
            "fit_calibration",
            format!("temperature {previous} -> {temperature}"),
        );
        self.set_temperature(temperature, true);
        tracing::info!(
            previous,
            temperature,
            evidence,
            "calibration temperature fitted and applied"
        );
        let engine = self.clone();
        let calibration = tokio::task::spawn_blocking(move || engine.calibration())
            .await
            .map_err(|e| Error::Internal(format!("the report stopped: {e}")))?;
        Ok(CalibrationFit {
            previous_temperature: previous,
            temperature,
            evidence,
            calibration,
        })
    }

    /// The temperature the evidence fits, and how many samples it rests on; refused while the evidence is
    /// too thin to fit.
    fn fit_temperature(&self) -> Result<(f32, usize)> {
        let (_, records) = self.learner().store().evidence().snapshot();
        if records.len() < MIN_FIT_EVIDENCE {
            return Err(Error::Conflict(format!(
                "{} held-out samples; fitting needs at least {MIN_FIT_EVIDENCE} (corrections, labelled \
                 unknowns and teaching sessions add them)",
                records.len()
            )));
        }
        let samples: Vec<DistanceSample> = records.iter().map(|r| r.sample.clone()).collect();
        let wrong = mistakes(&samples);
        if wrong < MIN_FIT_MISTAKES {
            return Err(Error::Conflict(format!(
                "the {} held-out samples hold {wrong} wrong answers; fitting needs at least \
                 {MIN_FIT_MISTAKES}, since without mistakes any small enough temperature fits",
                records.len()
            )));
        }
        let temperature = fit_temperature(&samples);
        if !(temperature.is_finite() && temperature > 0.0) {
            return Err(Error::Internal(format!(
                "the fit gave an unusable temperature {temperature}"
            )));
        }
        Ok((temperature, records.len()))
    }
}
