//! Learning from labelled crops: bulk examples (`POST /v1/examples`) and corrections (`POST /v1/corrections`).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::body::{Crop, LabelRequest};
use crate::engine::answer;

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Example {
    pub crop: Crop,
    pub label: LabelRequest,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExamplesRequest {
    #[schema(min_items = 1)]
    pub examples: Vec<Example>,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CorrectionRequest {
    pub crop: Crop,
    /// The right label.
    pub label: LabelRequest,
    /// What the robot answered, when it named a category.
    #[serde(default)]
    pub predicted: Option<LabelRequest>,
}

/// Crops of one label as multipart parts (`POST /v1/examples`): one `rgb` part per example, each followed
/// by its optional `depth` and `mask` parts.
#[derive(ToSchema)]
pub struct ExamplesForm {
    #[schema(value_type = Vec<String>, format = Binary, min_items = 1)]
    pub rgb: Vec<Vec<u8>>,
    #[schema(value_type = Option<Vec<String>>, format = Binary, nullable = false)]
    pub depth: Option<Vec<Vec<u8>>>,
    #[schema(value_type = Option<Vec<String>>, format = Binary, nullable = false)]
    pub mask: Option<Vec<Vec<u8>>>,
    /// The label of every crop in the form.
    #[schema(
        pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]"
    )]
    pub category: String,
    #[schema(
        pattern = "^$|[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]",
        nullable = false
    )]
    pub instance: Option<String>,
}

/// A crop the robot got wrong, as multipart parts (`POST /v1/corrections`).
#[derive(ToSchema)]
pub struct CorrectionForm {
    #[schema(value_type = String, format = Binary)]
    pub rgb: Vec<u8>,
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub depth: Option<Vec<u8>>,
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub mask: Option<Vec<u8>>,
    /// The right label.
    #[schema(
        pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]"
    )]
    pub category: String,
    #[schema(
        pattern = "^$|[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]",
        nullable = false
    )]
    pub instance: Option<String>,
    /// What the robot answered.
    #[schema(
        pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]",
        nullable = false
    )]
    pub predicted_category: Option<String>,
    /// Needs `predicted_category`.
    #[schema(
        pattern = "^$|[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]",
        nullable = false
    )]
    pub predicted_instance: Option<String>,
}

#[derive(Serialize, ToSchema)]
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

impl From<answer::LearnResult> for LearnResult {
    fn from(value: answer::LearnResult) -> Self {
        let answer::LearnResult {
            outcome,
            node_id,
            nodes,
            view_id,
            new_class,
            generation,
        } = value;
        Self {
            outcome,
            node_id,
            nodes,
            view_id,
            new_class,
            generation,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct LearnResults {
    /// One per example, in order.
    pub results: Vec<LearnResult>,
}

impl From<Vec<answer::LearnResult>> for LearnResults {
    fn from(results: Vec<answer::LearnResult>) -> Self {
        Self {
            results: results.into_iter().map(Into::into).collect(),
        }
    }
}
