//! Teaching sessions (`/v1/teach`): their policy and augmentation, their state and learning curve, and the
//! views they are offered.

use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::body::{Crop, LabelRequest};
use super::knowledge::Label;
use super::observation::Viewpoint;
use crate::engine::teach as session;
use crate::teach;

/// Settings of a teaching session. `Default` is the setting measured in `docs/evaluation.md`.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TeachPolicy {
    pub selection: Selection,
    pub stop: StopRule,
    /// Margin `(d_other − d_own)/(d_other + d_own)` a view needs to count as recognised, `d_other` being
    /// the nearest node of another category; a session teaching an instance also needs the view nearer its
    /// own instance than any other of the category.
    #[schema(minimum = 0, exclusive_maximum = 1)]
    pub margin: f32,
    /// Arrivals in a row recognised on arrival (`Arrivals`), or additions without improvement
    /// (`CapturedAccuracy`), before the session stops.
    #[schema(minimum = 1, maximum = 1000)]
    pub patience: usize,
    /// Never stop with fewer learned views than this.
    #[schema(minimum = 0, maximum = 1000)]
    pub min_views: usize,
    /// Upper bound on learned views, at least `min_views`; `None` allows every captured view.
    #[schema(minimum = 1, maximum = 1000)]
    pub max_views: Option<usize>,
    /// Views learned per arrival at most (the hardest first); the rest wait for later arrivals.
    #[schema(minimum = 1, maximum = 1000)]
    pub per_arrival: usize,
    /// Passes over the learned set after each addition (the paper retrains on its growing set).
    #[schema(minimum = 0, maximum = 100)]
    pub replay_passes: usize,
}

impl From<teach::TeachPolicy> for TeachPolicy {
    fn from(value: teach::TeachPolicy) -> Self {
        let teach::TeachPolicy {
            selection,
            stop,
            margin,
            patience,
            min_views,
            max_views,
            per_arrival,
            replay_passes,
        } = value;
        Self {
            selection: selection.into(),
            stop: stop.into(),
            margin,
            patience,
            min_views,
            max_views,
            per_arrival,
            replay_passes,
        }
    }
}

impl From<TeachPolicy> for teach::TeachPolicy {
    fn from(value: TeachPolicy) -> Self {
        let TeachPolicy {
            selection,
            stop,
            margin,
            patience,
            min_views,
            max_views,
            per_arrival,
            replay_passes,
        } = value;
        Self {
            selection: selection.into(),
            stop: stop.into(),
            margin,
            patience,
            min_views,
            max_views,
            per_arrival,
            replay_passes,
        }
    }
}

/// The engine's defaults, which absent fields take and the document shows.
impl Default for TeachPolicy {
    fn default() -> Self {
        teach::TeachPolicy::default().into()
    }
}

/// Which captured view is learned next.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Uniformly among the candidates (the view-sampling rule of *Learning Object Classifiers with Limited
    /// Human Supervision on a Physical Robot*).
    Random,
    /// The candidate with the lowest margin under the session's network: the view the current model gets
    /// most wrong, so every addition is placed where the boundary is weakest.
    HardestFirst,
}

mirror_unit_enum!(Selection, teach::Selection, [Random, HardestFirst]);

/// When a session has seen enough.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StopRule {
    /// Test then train: each arriving view is scored by the session's network before it may be learned;
    /// the session stops once `patience` arrivals in a row were recognised with `margin`. Judged on views
    /// the network was not trained on, the signal says whether new views still teach anything.
    Arrivals,
    /// The rule of *Learning Object Classifiers with Limited Human Supervision on a Physical Robot*: one
    /// random captured view is added per arrival, and the session stops once category accuracy over all
    /// captured views has not improved for `patience` additions. It is judged on views already trained on
    /// and saturates almost at once (kept for comparison).
    CapturedAccuracy,
}

mirror_unit_enum!(StopRule, teach::StopRule, [Arrivals, CapturedAccuracy]);

#[derive(Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SessionState {
    /// No view yet.
    Capturing,
    /// Learning from the views as they arrive.
    Training,
    /// Stopped; waiting for commit or abort. A new view that is not recognised reopens training.
    Plateaued,
    Committed,
    Aborted,
}

mirror_unit_enum!(
    SessionState,
    teach::SessionState,
    [Capturing, Training, Plateaued, Committed, Aborted]
);

#[derive(Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TeachingStop {
    /// `patience` arrivals in a row recognised on arrival (or, for the comparison rule, no improvement).
    Plateau,
    /// `max_views` learned.
    MaxViews,
}

mirror_unit_enum!(TeachingStop, teach::TeachingStop, [Plateau, MaxViews]);

/// What the session made of one arriving view.
#[derive(Serialize, ToSchema)]
pub struct CurvePoint {
    /// Views captured so far, this one included.
    pub captured: usize,
    /// Views learned after processing it.
    pub selected: usize,
    /// Its margin under the session's network before anything was learned from it.
    pub arrival_margin: f32,
    /// Whether that margin reached the policy's.
    pub recognised: bool,
    /// Arrivals in a row recognised, this one included.
    pub streak: usize,
    /// Category accuracy over all captured views after training.
    pub accuracy: f32,
    /// Captured views recognised with the margin after training.
    pub covered: f32,
    /// Category accuracy over the interference probe after training.
    pub probe_accuracy: Option<f32>,
    /// Probe accuracy lost since the session started (positive is damage).
    pub interference: Option<f32>,
}

impl From<teach::CurvePoint> for CurvePoint {
    fn from(value: teach::CurvePoint) -> Self {
        let teach::CurvePoint {
            captured,
            selected,
            arrival_margin,
            recognised,
            streak,
            accuracy,
            covered,
            probe_accuracy,
            interference,
        } = value;
        Self {
            captured,
            selected,
            arrival_margin,
            recognised,
            streak,
            accuracy,
            covered,
            probe_accuracy,
            interference,
        }
    }
}

/// Status of a session, for the API.
#[derive(Serialize, ToSchema)]
pub struct TeachReport {
    pub label: Label,
    pub state: SessionState,
    pub captured: usize,
    pub selected: usize,
    /// Whether the robot should capture another view.
    pub capture_more: bool,
    pub stop: Option<TeachingStop>,
    /// Arrivals in a row recognised on arrival, and how many the policy wants.
    pub streak: usize,
    pub patience: usize,
    pub interference: Option<f32>,
    pub probe_accuracy_before: Option<f32>,
    /// Where to capture next, when the views came with viewpoints: the direction farthest from every
    /// captured one and its mirror image.
    pub next_view: Option<Viewpoint>,
    /// One point per arrival.
    pub curve: Vec<CurvePoint>,
    pub policy: TeachPolicy,
}

impl From<teach::TeachReport> for TeachReport {
    fn from(value: teach::TeachReport) -> Self {
        let teach::TeachReport {
            label,
            state,
            captured,
            selected,
            capture_more,
            stop,
            streak,
            patience,
            interference,
            probe_accuracy_before,
            next_view,
            curve,
            policy,
        } = value;
        Self {
            label: label.into(),
            state: state.into(),
            captured,
            selected,
            capture_more,
            stop: stop.map(Into::into),
            streak,
            patience,
            interference,
            probe_accuracy_before,
            next_view: next_view.map(Into::into),
            curve: curve.into_iter().map(Into::into).collect(),
            policy: policy.into(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct TeachStatus {
    pub id: String,
    /// The actor who opened the session.
    pub opened_by: String,
    /// Unix seconds.
    pub opened_at: u64,
    /// Augmented copies commit learns with each kept view (`copies` 0: none).
    pub augment: AugmentOptions,
    #[serde(flatten)]
    pub report: TeachReport,
}

impl From<session::TeachStatus> for TeachStatus {
    fn from(value: session::TeachStatus) -> Self {
        let session::TeachStatus {
            id,
            opened_by,
            opened_at,
            augment,
            report,
        } = value;
        Self {
            id,
            opened_by,
            opened_at,
            augment: augment.into(),
            report: report.into(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct TeachCommitted {
    pub id: String,
    pub label: Label,
    pub captured: usize,
    /// Views learned and kept in the view store.
    pub stored: usize,
    /// Captured views dropped because the session did not need them.
    pub discarded: usize,
    /// Augmented copies learned with the stored views (not stored themselves).
    pub augmented: usize,
    pub view_ids: Vec<u64>,
    pub nodes: u64,
    pub report: TeachReport,
}

impl From<session::TeachCommitted> for TeachCommitted {
    fn from(value: session::TeachCommitted) -> Self {
        let session::TeachCommitted {
            id,
            label,
            captured,
            stored,
            discarded,
            augmented,
            view_ids,
            nodes,
            report,
        } = value;
        Self {
            id,
            label: label.into(),
            captured,
            stored,
            discarded,
            augmented,
            view_ids,
            nodes,
            report: report.into(),
        }
    }
}

/// Which augmentations to apply and how strongly. The defaults draw nothing (`copies = 0`).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentOptions {
    /// Augmented copies per view, at most [`MAX_COPIES`].
    pub copies: usize,
    /// Shift L*, a* and b* of the whole crop.
    pub lighting: bool,
    /// Replace the background (needs a mask, or depth to derive one; crops without either keep theirs).
    pub background: bool,
    /// L* offsets are drawn uniformly from ±this (L* spans 0–100).
    pub lightness_range: f32,
    /// a* and b* offsets are drawn uniformly from ±this.
    pub colour_range: f32,
    /// Width, in pixels of the crop, of the band inside the object's edge that blends into the new
    /// background: mask edges are never exact, and a hard cut leaves a rim of the old background.
    pub feather_px: f32,
}

impl From<lore_vision::AugmentOptions> for AugmentOptions {
    fn from(value: lore_vision::AugmentOptions) -> Self {
        let lore_vision::AugmentOptions {
            copies,
            lighting,
            background,
            lightness_range,
            colour_range,
            feather_px,
        } = value;
        Self {
            copies,
            lighting,
            background,
            lightness_range,
            colour_range,
            feather_px,
        }
    }
}

impl From<AugmentOptions> for lore_vision::AugmentOptions {
    fn from(value: AugmentOptions) -> Self {
        let AugmentOptions {
            copies,
            lighting,
            background,
            lightness_range,
            colour_range,
            feather_px,
        } = value;
        Self {
            copies,
            lighting,
            background,
            lightness_range,
            colour_range,
            feather_px,
        }
    }
}

/// The engine's defaults, which absent fields take and the document shows.
impl Default for AugmentOptions {
    fn default() -> Self {
        lore_vision::AugmentOptions::default().into()
    }
}

#[derive(Serialize, ToSchema)]
pub struct TeachList {
    pub sessions: Vec<TeachStatus>,
}

impl From<Vec<session::TeachStatus>> for TeachList {
    fn from(sessions: Vec<session::TeachStatus>) -> Self {
        Self {
            sessions: sessions.into_iter().map(Into::into).collect(),
        }
    }
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct OpenTeachRequest {
    pub label: LabelRequest,
    /// View selection and stopping rule; absent: the defaults.
    #[serde(default)]
    pub policy: Option<TeachPolicy>,
    /// Augmented copies learned with each kept view; absent: the server's `--teach-augment-copies`.
    #[serde(default)]
    pub augment: Option<AugmentOptions>,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TeachViewsRequest {
    #[schema(min_items = 1)]
    pub crops: Vec<Crop>,
    /// One per crop when given: where the camera was.
    #[serde(default)]
    pub viewpoints: Vec<Viewpoint>,
}

#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct TeachViewsQuery {
    /// false: answer once the views are accepted, before they are processed (default true)
    #[serde(default)]
    pub wait: Option<bool>,
}

/// Captured views of a teaching session as multipart parts (`POST /v1/teach/{id}/views`): `rgb` parts, each
/// followed by its optional `depth` and `mask`, and one `azimuth_deg`/`elevation_deg` pair per crop or none.
#[derive(ToSchema)]
pub struct TeachViewsForm {
    #[schema(value_type = Vec<String>, format = Binary, min_items = 1)]
    pub rgb: Vec<Vec<u8>>,
    #[schema(value_type = Option<Vec<String>>, format = Binary, nullable = false)]
    pub depth: Option<Vec<Vec<u8>>>,
    #[schema(value_type = Option<Vec<String>>, format = Binary, nullable = false)]
    pub mask: Option<Vec<Vec<u8>>>,
    #[schema(nullable = false)]
    pub azimuth_deg: Option<Vec<f32>>,
    #[schema(nullable = false)]
    pub elevation_deg: Option<Vec<f32>>,
}
