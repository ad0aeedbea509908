//! The unknown queue (`/v1/unknowns`): crops the learner called unknown, waiting for a tutor.

use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::examples::LearnResult;
use super::knowledge::Label;
use crate::engine::unknowns;

#[derive(Serialize, ToSchema)]
pub struct UnknownSummary {
    pub id: u64,
    pub created_at: u64,
    pub last_seen: u64,
    pub seen: u32,
    pub source: SourceInfo,
    pub prediction: PredictionInfo,
    pub model_id: String,
    pub bytes: u64,
}

impl From<unknowns::UnknownSummary> for UnknownSummary {
    fn from(value: unknowns::UnknownSummary) -> Self {
        let unknowns::UnknownSummary {
            id,
            created_at,
            last_seen,
            seen,
            source,
            prediction,
            model_id,
            bytes,
        } = value;
        Self {
            id,
            created_at,
            last_seen,
            seen,
            source: source.into(),
            prediction: prediction.into(),
            model_id,
            bytes,
        }
    }
}

#[derive(Serialize, ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SourceInfo {
    Classify,
    Observation { session: String, view: u32 },
}

impl From<unknowns::SourceInfo> for SourceInfo {
    fn from(value: unknowns::SourceInfo) -> Self {
        match value {
            unknowns::SourceInfo::Classify => Self::Classify,
            unknowns::SourceInfo::Observation { session, view } => {
                Self::Observation { session, view }
            }
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct PredictionInfo {
    /// Empty when the learner knew nothing yet.
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub instance: Option<String>,
    pub confidence: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub novelty: Option<f64>,
    pub top_k: Vec<ScoreInfo>,
}

impl From<unknowns::PredictionInfo> for PredictionInfo {
    fn from(value: unknowns::PredictionInfo) -> Self {
        let unknowns::PredictionInfo {
            category,
            instance,
            confidence,
            novelty,
            top_k,
        } = value;
        Self {
            category,
            instance,
            confidence,
            novelty,
            top_k: top_k.into_iter().map(Into::into).collect(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ScoreInfo {
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub instance: Option<String>,
    pub confidence: f64,
}

impl From<unknowns::ScoreInfo> for ScoreInfo {
    fn from(value: unknowns::ScoreInfo) -> Self {
        let unknowns::ScoreInfo {
            category,
            instance,
            confidence,
        } = value;
        Self {
            category,
            instance,
            confidence,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct LabelledUnknown {
    pub id: u64,
    pub label: Label,
    pub learned: LearnResult,
}

impl From<unknowns::LabelledUnknown> for LabelledUnknown {
    fn from(value: unknowns::LabelledUnknown) -> Self {
        let unknowns::LabelledUnknown { id, label, learned } = value;
        Self {
            id,
            label: label.into(),
            learned: learned.into(),
        }
    }
}

/// A queued unknown with the address its crop is served at.
#[derive(Serialize, ToSchema)]
pub struct Unknown {
    #[serde(flatten)]
    pub unknown: UnknownSummary,
    /// Path of the crop's PNG thumbnail.
    pub crop: String,
}

impl From<unknowns::UnknownSummary> for Unknown {
    fn from(unknown: unknowns::UnknownSummary) -> Self {
        let crop = format!("/v1/unknowns/{}/crop", unknown.id);
        Self {
            unknown: unknown.into(),
            crop,
        }
    }
}

/// One page of the unknown queue, newest first.
#[derive(Serialize, ToSchema)]
pub struct UnknownPage {
    pub unknowns: Vec<Unknown>,
    /// Entries queued in all.
    pub total: u64,
    pub capacity: u64,
    /// Pass as `before` for the next (older) page; absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub next_cursor: Option<u64>,
}

impl From<unknowns::UnknownPage> for UnknownPage {
    fn from(value: unknowns::UnknownPage) -> Self {
        let unknowns::UnknownPage {
            unknowns,
            total,
            capacity,
            next_cursor,
        } = value;
        Self {
            unknowns: unknowns.into_iter().map(Unknown::from).collect(),
            total,
            capacity,
            next_cursor,
        }
    }
}

#[derive(Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct UnknownsQuery {
    /// Entries per page (default 50)
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<u64>,
    /// Only entries older than this id: the previous page's `next_cursor`
    // Also read as `cursor`, since the page calls the value `next_cursor`.
    #[serde(alias = "cursor")]
    pub before: Option<u64>,
}
