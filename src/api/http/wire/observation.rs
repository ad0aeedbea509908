//! Multi-view observation sessions (`/v1/observe`): their policy, the fused belief, and the views they take.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::body::Crop;
use crate::engine::observe as session;
use crate::observe;

/// Thresholds of the stopping rule, the fusion weights and the view rule. The defaults come from the ETH-80
/// held-out-instance measurement (`tests/observe_eth80.rs`, fitted temperature): stopping at a fused
/// confidence of 0.99 takes 1.67 views on average for 99.0 % accuracy, against 97.0 % for one view and
/// 99.05 % for always taking five; 0.999 buys 0.03 points for 0.3 more views. The entropy threshold is a
/// second, class-count-independent trigger for sharply peaked beliefs; with eight categories it is implied
/// by the confidence threshold.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ObservePolicy {
    /// Stop once the fused top-category probability reaches this.
    #[schema(minimum = 0, maximum = 1)]
    pub confidence_threshold: f32,
    /// Stop once the fused category entropy (nats) falls to this.
    #[schema(minimum = 0)]
    pub entropy_threshold: f32,
    /// Stop after this many views whatever the belief.
    #[schema(minimum = 1, maximum = 1000)]
    pub max_views: usize,
    /// Weight of a view the learner calls unknown, in (0, 1].
    #[schema(exclusive_minimum = 0, maximum = 1)]
    pub unknown_weight: f32,
    /// Number of categories listed in a report.
    #[schema(minimum = 1, maximum = 100)]
    pub top_k: usize,
    /// How next-view advice is chosen.
    pub step_rule: StepRule,
}

impl From<observe::ObservePolicy> for ObservePolicy {
    fn from(value: observe::ObservePolicy) -> Self {
        let observe::ObservePolicy {
            confidence_threshold,
            entropy_threshold,
            max_views,
            unknown_weight,
            top_k,
            step_rule,
        } = value;
        Self {
            confidence_threshold,
            entropy_threshold,
            max_views,
            unknown_weight,
            top_k,
            step_rule: step_rule.into(),
        }
    }
}

impl From<ObservePolicy> for observe::ObservePolicy {
    fn from(value: ObservePolicy) -> Self {
        let ObservePolicy {
            confidence_threshold,
            entropy_threshold,
            max_views,
            unknown_weight,
            top_k,
            step_rule,
        } = value;
        Self {
            confidence_threshold,
            entropy_threshold,
            max_views,
            unknown_weight,
            top_k,
            step_rule: step_rule.into(),
        }
    }
}

/// The engine's defaults, which absent fields take and the document shows.
impl Default for ObservePolicy {
    fn default() -> Self {
        observe::ObservePolicy::default().into()
    }
}

/// How the next direction is chosen from the unvisited candidates.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StepRule {
    /// Farthest from all visited directions (maximises the smallest angle to any of them).
    LargeStep,
    /// As `LargeStep`, also keeping away from the opposite-azimuth mirror of every visited direction:
    /// many objects (fruit, cups, cars seen side-on) look alike from opposite sides, so the farthest
    /// direction on the same elevation often repeats the evidence. The default: on ETH-80 it is the best
    /// measured rule for two and three views.
    LargeStepMirrored,
    /// Nearest to the most recent direction; kept as the measured worst case.
    SmallStep,
}

mirror_unit_enum!(
    StepRule,
    observe::StepRule,
    [LargeStep, LargeStepMirrored, SmallStep]
);

/// A camera direction on the view sphere around the object, in degrees. Elevation 90 looks straight down,
/// 0 is level with the object.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct Viewpoint {
    pub azimuth_deg: f32,
    #[schema(minimum = -90, maximum = 90)]
    pub elevation_deg: f32,
}

impl From<observe::Viewpoint> for Viewpoint {
    fn from(value: observe::Viewpoint) -> Self {
        let observe::Viewpoint {
            azimuth_deg,
            elevation_deg,
        } = value;
        Self {
            azimuth_deg,
            elevation_deg,
        }
    }
}

impl From<Viewpoint> for observe::Viewpoint {
    fn from(value: Viewpoint) -> Self {
        let Viewpoint {
            azimuth_deg,
            elevation_deg,
        } = value;
        Self {
            azimuth_deg,
            elevation_deg,
        }
    }
}

/// Why a session is done.
#[derive(Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ObservationStop {
    Confidence,
    Entropy,
    MaxViews,
}

mirror_unit_enum!(
    ObservationStop,
    observe::ObservationStop,
    [Confidence, Entropy, MaxViews]
);

/// The fused belief after a view.
#[derive(Serialize, ToSchema)]
pub struct BeliefReport {
    /// Views fused so far.
    pub views: usize,
    /// The most probable categories with their fused probabilities, best first.
    pub categories: Vec<(String, f32)>,
    pub category: String,
    /// The most probable stored instance of `category`, when instances were taught.
    pub instance: Option<String>,
    /// Fused probability of that instance label.
    pub instance_confidence: f32,
    /// Fused probability of `category`.
    pub confidence: f32,
    /// Shannon entropy (nats) of the fused category distribution.
    pub entropy: f32,
    /// Top minus second fused category probability.
    pub margin: f32,
    /// Fraction of views whose own top category differs from the fused one.
    pub variation_ratio: f32,
    /// Entropy of the mean per-view distribution minus the mean per-view entropy: how much the views
    /// disagree, as opposed to each being unsure.
    pub mutual_information: f32,
    /// The object belongs to no learned category: `p_unknown` is above one half (without novelty scores,
    /// most views were called unknown).
    pub unknown: bool,
    pub unknown_views: usize,
    /// Mean category novelty over the views (above 1 wherever `unknown` is set, as long as the views were
    /// answered by one open-set model).
    pub unknown_score: Option<f32>,
    /// The views' `p_unknown` pooled as the mean of their log-odds (a logarithmic opinion pool: views of
    /// one object are far from independent, so their evidence is averaged, not summed).
    pub p_unknown: Option<f32>,
    /// The object is none of the learned instances: `p_new_instance` is above one half.
    pub new_instance: bool,
    /// Mean instance novelty over the views.
    pub new_instance_score: Option<f32>,
    /// The views' `p_new_instance` pooled as `p_unknown` is, and at least `p_unknown`.
    pub p_new_instance: Option<f32>,
    /// The stopping rule says enough evidence has been gathered.
    pub done: bool,
    pub stop_reason: Option<ObservationStop>,
    /// Where to look next (only while not done and with viewpoints given).
    pub next_view: Option<Viewpoint>,
}

impl From<observe::BeliefReport> for BeliefReport {
    fn from(value: observe::BeliefReport) -> Self {
        let observe::BeliefReport {
            views,
            categories,
            category,
            instance,
            instance_confidence,
            confidence,
            entropy,
            margin,
            variation_ratio,
            mutual_information,
            unknown,
            unknown_views,
            unknown_score,
            p_unknown,
            new_instance,
            new_instance_score,
            p_new_instance,
            done,
            stop_reason,
            next_view,
        } = value;
        Self {
            views,
            categories,
            category,
            instance,
            instance_confidence,
            confidence,
            entropy,
            margin,
            variation_ratio,
            mutual_information,
            unknown,
            unknown_views,
            unknown_score,
            p_unknown,
            new_instance,
            new_instance_score,
            p_new_instance,
            done,
            stop_reason: stop_reason.map(Into::into),
            next_view: next_view.map(Into::into),
        }
    }
}

/// One open session as a list shows it.
#[derive(Serialize, ToSchema)]
pub struct ObservationListing {
    pub id: String,
    /// The actor who opened it.
    pub opened_by: String,
    /// Unix seconds.
    pub opened_at: u64,
    #[serde(flatten)]
    pub belief: BeliefReport,
}

impl From<session::ObservationListing> for ObservationListing {
    fn from(value: session::ObservationListing) -> Self {
        let session::ObservationListing {
            id,
            opened_by,
            opened_at,
            belief,
        } = value;
        Self {
            id,
            opened_by,
            opened_at,
            belief: belief.into(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ObservationOpened {
    pub id: String,
    pub policy: ObservePolicy,
}

impl From<session::ObservationOpened> for ObservationOpened {
    fn from(value: session::ObservationOpened) -> Self {
        let session::ObservationOpened { id, policy } = value;
        Self {
            id,
            policy: policy.into(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ObservationStep {
    pub id: String,
    #[serde(flatten)]
    pub belief: BeliefReport,
    /// The view's own (unfused) best category, and its own two novelty verdicts.
    pub view_category: String,
    pub view_unknown: bool,
    pub view_new_instance: bool,
    pub total_ms: f64,
}

impl From<session::ObservationStep> for ObservationStep {
    fn from(value: session::ObservationStep) -> Self {
        let session::ObservationStep {
            id,
            belief,
            view_category,
            view_unknown,
            view_new_instance,
            total_ms,
        } = value;
        Self {
            id,
            belief: belief.into(),
            view_category,
            view_unknown,
            view_new_instance,
            total_ms,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ObservationClosed {
    #[serde(flatten)]
    pub belief: BeliefReport,
    /// The unknown-queue entry of the session's most informative view, when it ended unsure.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub unknown_id: Option<u64>,
}

impl From<session::ObservationClosed> for ObservationClosed {
    fn from(value: session::ObservationClosed) -> Self {
        let session::ObservationClosed { belief, unknown_id } = value;
        Self {
            belief: belief.into(),
            unknown_id,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ObservationList {
    pub sessions: Vec<ObservationListing>,
}

impl From<Vec<session::ObservationListing>> for ObservationList {
    fn from(sessions: Vec<session::ObservationListing>) -> Self {
        Self {
            sessions: sessions.into_iter().map(Into::into).collect(),
        }
    }
}

#[derive(Debug, Deserialize, Default, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct OpenObservationRequest {
    /// Stopping rule and fusion settings; absent: the defaults.
    #[serde(default)]
    pub policy: Option<ObservePolicy>,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ObserveViewRequest {
    pub crop: Crop,
    /// Where the camera was, for next-view advice.
    #[serde(default)]
    pub viewpoint: Option<Viewpoint>,
}

/// One view of an observation session as multipart parts (`POST /v1/observe/{id}/views`).
#[derive(ToSchema)]
pub struct ObserveViewForm {
    #[schema(value_type = String, format = Binary)]
    pub rgb: Vec<u8>,
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub depth: Option<Vec<u8>>,
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub mask: Option<Vec<u8>>,
    /// Camera azimuth in degrees; with `elevation_deg` or not at all.
    #[schema(nullable = false)]
    pub azimuth_deg: Option<f32>,
    /// Camera elevation in degrees (-90..=90); with `azimuth_deg` or not at all.
    #[schema(minimum = -90, maximum = 90, nullable = false)]
    pub elevation_deg: Option<f32>,
}
