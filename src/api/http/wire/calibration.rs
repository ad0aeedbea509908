//! Confidence calibration on held-out evidence (`POST /v1/calibration/fit`, and the `calibration` of
//! `/v1/stats`).

use serde::Serialize;
use utoipa::ToSchema;

use crate::engine::calibration;
use crate::openset;
use lore_calibration as reliability;

/// The answer to a fit: what was in use, what is now.
#[derive(Serialize, ToSchema)]
pub struct CalibrationFit {
    pub previous_temperature: f32,
    pub temperature: f32,
    pub evidence: usize,
    pub calibration: CalibrationReport,
}

impl From<calibration::CalibrationFit> for CalibrationFit {
    fn from(value: calibration::CalibrationFit) -> Self {
        let calibration::CalibrationFit {
            previous_temperature,
            temperature,
            evidence,
            calibration,
        } = value;
        Self {
            previous_temperature,
            temperature,
            evidence,
            calibration: calibration.into(),
        }
    }
}

#[derive(Serialize, ToSchema)]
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
    #[schema(nullable = false)]
    pub fitted_temperature: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub fitted_ece: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub fitted_mce: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub fitted_nll: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub fitted_bins: Option<Vec<ReliabilityBin>>,
    /// Reliability of the category `confidence` classify returned for the held-out views.
    pub category: AnswerReliability,
    /// Reliability of the `instance_confidence` it returned, for held-out views whose label names an
    /// instance (an instance answer for an instance never taught is always wrong).
    pub instance: AnswerReliability,
    /// The model answers are calibrated with, fitted on the learned views.
    pub held_out: HeldOutSummary,
}

impl From<calibration::CalibrationReport> for CalibrationReport {
    fn from(value: calibration::CalibrationReport) -> Self {
        let calibration::CalibrationReport {
            evidence,
            capacity,
            sources,
            mistakes,
            temperature,
            temperature_source,
            ece,
            mce,
            nll,
            bins,
            fitted_temperature,
            fitted_ece,
            fitted_mce,
            fitted_nll,
            fitted_bins,
            category,
            instance,
            held_out,
        } = value;
        Self {
            evidence,
            capacity,
            sources: sources.into(),
            mistakes,
            temperature,
            temperature_source,
            ece,
            mce,
            nll,
            bins: bins.into_iter().map(Into::into).collect(),
            fitted_temperature,
            fitted_ece,
            fitted_mce,
            fitted_nll,
            fitted_bins: fitted_bins.map(|v| v.into_iter().map(Into::into).collect()),
            category: category.into(),
            instance: instance.into(),
            held_out: held_out.into(),
        }
    }
}

#[derive(Serialize, ToSchema)]
// The recorded document describes this schema with the doc comment that strayed onto the engine's struct
// from the constant above it; it stays until the contract is next re-recorded.
#[schema(description = "Key in the `meta` tree of the fitted temperature (f32, big-endian bits).")]
pub struct EvidenceCounts {
    pub corrections: usize,
    pub unknowns: usize,
    pub teaching: usize,
}

impl From<calibration::EvidenceCounts> for EvidenceCounts {
    fn from(value: calibration::EvidenceCounts) -> Self {
        let calibration::EvidenceCounts {
            corrections,
            unknowns,
            teaching,
        } = value;
        Self {
            corrections,
            unknowns,
            teaching,
        }
    }
}

/// Reliability of answers as they were given.
#[derive(Serialize, ToSchema)]
pub struct AnswerReliability {
    pub answers: usize,
    pub ece: f32,
    pub mce: f32,
    /// Wrong answers given with a confidence of at least 0.999.
    pub wrong_above_999: usize,
    pub bins: Vec<ReliabilityBin>,
}

impl From<calibration::AnswerReliability> for AnswerReliability {
    fn from(value: calibration::AnswerReliability) -> Self {
        let calibration::AnswerReliability {
            answers,
            ece,
            mce,
            wrong_above_999,
            bins,
        } = value;
        Self {
            answers,
            ece,
            mce,
            wrong_above_999,
            bins: bins.into_iter().map(Into::into).collect(),
        }
    }
}

/// What the held-out model was fitted on and what it set.
#[derive(Serialize, ToSchema)]
pub struct HeldOutSummary {
    /// Whether it is the model the knowledge as it is now calls for: the learner brings it up to date with
    /// every batch before acknowledging the batch, so this is false only while a batch is being applied.
    pub current: bool,
    /// The knowledge generation of the batch after which it was fitted (it is refitted after each refresh
    /// of the whitened metric and when the label set grows by a quarter or shrinks).
    pub generation: u64,
    /// What the category threshold was set against.
    pub category_evidence: CategoryEvidence,
    /// Learned views it was fitted on, and how long the fit took.
    pub views: usize,
    pub seconds: f64,
    pub samples: SampleCounts,
    pub category: LevelSummary,
    pub instance: LevelSummary,
}

impl From<calibration::HeldOutSummary> for HeldOutSummary {
    fn from(value: calibration::HeldOutSummary) -> Self {
        let calibration::HeldOutSummary {
            current,
            generation,
            category_evidence,
            views,
            seconds,
            samples,
            category,
            instance,
        } = value;
        Self {
            current,
            generation,
            category_evidence: category_evidence.into(),
            views,
            seconds,
            samples: samples.into(),
            category: category.into(),
            instance: instance.into(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct LevelSummary {
    pub temperature: f32,
    /// `held_out` (fitted on the learned views) or `fallback` (too few of them, or no mistakes).
    pub temperature_source: TemperatureSource,
    pub fit_samples: usize,
    pub fit_mistakes: usize,
    /// Held-out scores the novelty threshold was set from; no threshold below ten.
    pub threshold_samples: usize,
    pub threshold: Option<f32>,
    /// Groups (categories, or finest labels) with a spread of their own, and the pooled spread.
    pub groups_with_scale: usize,
    pub pooled_scale: Option<f32>,
}

impl From<calibration::LevelSummary> for LevelSummary {
    fn from(value: calibration::LevelSummary) -> Self {
        let calibration::LevelSummary {
            temperature,
            temperature_source,
            fit_samples,
            fit_mistakes,
            threshold_samples,
            threshold,
            groups_with_scale,
            pooled_scale,
        } = value;
        Self {
            temperature,
            temperature_source: temperature_source.into(),
            fit_samples,
            fit_mistakes,
            threshold_samples,
            threshold,
            groups_with_scale,
            pooled_scale,
        }
    }
}

/// One bin of a reliability diagram: predictions whose confidence lies in `(lower, upper]` (the first bin
/// also takes confidence 0).
#[derive(Serialize, ToSchema)]
pub struct ReliabilityBin {
    pub lower: f32,
    pub upper: f32,
    pub count: usize,
    /// Mean confidence of the bin's predictions; 0 for an empty bin.
    pub mean_confidence: f32,
    /// Fraction of the bin's predictions that were right; 0 for an empty bin.
    pub accuracy: f32,
}

impl From<reliability::ReliabilityBin> for ReliabilityBin {
    fn from(value: reliability::ReliabilityBin) -> Self {
        let reliability::ReliabilityBin {
            lower,
            upper,
            count,
            mean_confidence,
            accuracy,
        } = value;
        Self {
            lower,
            upper,
            count,
            mean_confidence,
            accuracy,
        }
    }
}

/// What the category-level threshold was set against.
#[derive(Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum CategoryEvidence {
    /// Held-out new instances of categories that keep another instance: the `coverage` share of them
    /// scores below the threshold.
    NewInstances,
    /// No category has two instances, so nothing says how far a category's other instances lie: an object
    /// is called unknown only when it is as far from every category as the held-out new categories are (all
    /// but the least novel `1 − coverage` of them score above the threshold); nearer ones are new instances.
    NewCategories,
    /// Too few held-out samples: the learner's own novelty test stands in.
    None,
}

mirror_unit_enum!(
    CategoryEvidence,
    openset::CategoryEvidence,
    [NewInstances, NewCategories, None]
);

#[derive(Serialize, ToSchema)]
pub struct SampleCounts {
    /// Learned views scored without themselves.
    pub new_views: usize,
    /// Learned views scored without their instance, while their category keeps another.
    pub new_instances: usize,
    /// Learned views scored without their instance, which was their category's only one.
    pub new_categories: usize,
}

impl From<openset::SampleCounts> for SampleCounts {
    fn from(value: openset::SampleCounts) -> Self {
        let openset::SampleCounts {
            new_views,
            new_instances,
            new_categories,
        } = value;
        Self {
            new_views,
            new_instances,
            new_categories,
        }
    }
}

/// Where a level's temperature came from.
#[derive(Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TemperatureSource {
    /// Fitted on the held-out samples: by likelihood, or, with too few mistakes among them to pin that
    /// down, so that their mean confidence is their smoothed accuracy.
    HeldOut,
    /// Too few held-out samples: the configured (or operator-fitted) value.
    Fallback,
}

mirror_unit_enum!(
    TemperatureSource,
    openset::TemperatureSource,
    [HeldOut, Fallback]
);
