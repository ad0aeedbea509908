//! Conversions between the generated `pb` messages and the engine's types, both ways. Requests become engine
//! inputs through fallible conversions (a missing or malformed field is a validation error, like a malformed
//! HTTP body); engine answers become messages through plain `From` impls. Range checks stay in the engine, so
//! both front-ends refuse the same values with the same error.

use super::pb;
use crate::engine::calibration::{
    AnswerReliability, CalibrationFit, CalibrationReport, HeldOutSummary, LevelSummary,
};
use crate::engine::frames::{FrameAnswer, FrameBox, FrameInput, FrameQuery};
use crate::engine::observe::{ObservationClosed, ObservationOpened};
use crate::engine::teach::{TeachCommitted, TeachStatus};
use crate::engine::unknowns::{LabelledUnknown, SourceInfo, UnknownPage, UnknownSummary};
use crate::engine::{
    existing_label, make_label, ClassInfo, Classification, CropInput, Forgotten, LearnResult,
    ScoredClass, StatsReport,
};
use crate::error::Error;
use crate::observe::{BeliefReport, ObservationStop, ObservePolicy, StepRule, Viewpoint};
use crate::teach::{Selection, StopRule, TeachPolicy, TeachReport};
use lore_learner::Label;
use lore_vision::frame::Region;
use lore_vision::{AugmentOptions, ImageInput};

// --- requests ---------------------------------------------------------------------------------------------

/// A required crop; its RGB image is required too.
pub fn crop(crop: Option<pb::Crop>) -> Result<CropInput, Error> {
    let crop = crop.ok_or_else(|| Error::InvalidRequest("`crop` is required".into()))?;
    Ok(CropInput {
        rgb: image(crop.rgb, "crop.rgb")?
            .ok_or_else(|| Error::InvalidRequest("`crop.rgb` is required".into()))?,
        depth: image(crop.depth, "crop.depth")?,
        mask: image(crop.mask, "crop.mask")?,
    })
}

fn image(image: Option<pb::Image>, field: &str) -> Result<Option<ImageInput>, Error> {
    let Some(image) = image else {
        return Ok(None);
    };
    match image.data {
        None => Err(Error::InvalidRequest(format!(
            "`{field}` has neither `encoded` nor `raw` data"
        ))),
        Some(pb::image::Data::Encoded(bytes)) => Ok(Some(ImageInput::encoded(bytes))),
        Some(pb::image::Data::Raw(raw)) => {
            let channels = u8::try_from(raw.channels).map_err(|_| {
                Error::InvalidImage(format!("`{field}` has {} channels", raw.channels))
            })?;
            Ok(Some(ImageInput::Raw {
                width: raw.width,
                height: raw.height,
                channels,
                data: raw.data.to_vec(),
            }))
        }
    }
}

/// A required label, `field` naming it in the error.
pub fn label(label: Option<pb::Label>, field: &str) -> Result<Label, Error> {
    let label = label.ok_or_else(|| Error::InvalidLabel(format!("`{field}` is required")))?;
    let instance = (!label.instance.is_empty()).then_some(label.instance.as_str());
    make_label(&label.category, instance)
}

/// What the robot had answered: absent, or a label without category, means unknown.
pub fn predicted_label(label: Option<pb::Label>) -> Result<Option<Label>, Error> {
    match label {
        // It names a label already learned, perhaps before today's label rules.
        Some(p) if !p.category.is_empty() => {
            let instance = (!p.instance.is_empty()).then_some(p.instance.as_str());
            existing_label(&p.category, instance).map(Some)
        }
        _ => Ok(None),
    }
}

/// A count where 0 stands for "the default".
/// A whole-frame request; the frame and its colour image are required.
pub fn frame_query(request: pb::ClassifyFrameRequest) -> Result<FrameQuery, Error> {
    let frame = request
        .frame
        .ok_or_else(|| Error::InvalidRequest("`frame` is required".into()))?;
    let boxes = request
        .boxes
        .into_iter()
        .enumerate()
        .map(|(index, b)| {
            let region = b.region.ok_or_else(|| {
                Error::InvalidRequest(format!("`boxes[{index}].region` is required"))
            })?;
            Ok(FrameBox {
                region: Region {
                    x: region.x,
                    y: region.y,
                    width: region.width,
                    height: region.height,
                },
                id: (!b.id.is_empty()).then_some(b.id),
            })
        })
        .collect::<Result<Vec<_>, Error>>()?;
    Ok(FrameQuery {
        frame: FrameInput {
            rgb: image(frame.rgb, "frame.rgb")?
                .ok_or_else(|| Error::InvalidRequest("`frame.rgb` is required".into()))?,
            depth: image(frame.depth, "frame.depth")?,
            labels: image(frame.labels, "frame.labels")?,
        },
        boxes,
        top_k: nonzero(request.top_k),
        frame_id: (!request.frame_id.is_empty()).then_some(request.frame_id),
    })
}

pub fn nonzero(value: u32) -> Option<usize> {
    (value > 0).then_some(value as usize)
}

impl From<pb::Viewpoint> for Viewpoint {
    fn from(v: pb::Viewpoint) -> Self {
        Viewpoint::new(v.azimuth_deg as f32, v.elevation_deg as f32)
    }
}

/// Each crop with its viewpoint: one viewpoint per crop, or none at all.
pub fn teach_views(
    crops: Vec<pb::Crop>,
    viewpoints: Vec<pb::Viewpoint>,
) -> Result<Vec<(CropInput, Option<Viewpoint>)>, Error> {
    let crops = crops
        .into_iter()
        .map(|c| crop(Some(c)))
        .collect::<Result<Vec<_>, Error>>()?;
    let viewpoints = viewpoints.into_iter().map(Viewpoint::from).collect();
    crate::api::shared::with_viewpoints(crops, viewpoints)
}

/// An enum field's value, refusing numbers this build does not know (a newer client's) instead of silently
/// taking the default.
fn known<E: TryFrom<i32>>(value: i32, field: &str) -> Result<E, Error> {
    E::try_from(value).map_err(|_| Error::InvalidRequest(format!("`{field}` has no value {value}")))
}

impl TryFrom<pb::ObservePolicy> for ObservePolicy {
    type Error = Error;

    fn try_from(p: pb::ObservePolicy) -> Result<Self, Error> {
        use pb::observe_policy::StepRule as Rule;
        let default = ObservePolicy::default();
        let step_rule = match known(p.step_rule, "policy.step_rule")? {
            Rule::Unspecified => default.step_rule,
            Rule::LargeStep => StepRule::LargeStep,
            Rule::LargeStepMirrored => StepRule::LargeStepMirrored,
            Rule::SmallStep => StepRule::SmallStep,
        };
        Ok(ObservePolicy {
            confidence_threshold: p
                .confidence_threshold
                .map_or(default.confidence_threshold, |v| v as f32),
            entropy_threshold: p
                .entropy_threshold
                .map_or(default.entropy_threshold, |v| v as f32),
            max_views: p.max_views.map_or(default.max_views, |v| v as usize),
            unknown_weight: p
                .unknown_weight
                .map_or(default.unknown_weight, |v| v as f32),
            top_k: p.top_k.map_or(default.top_k, |v| v as usize),
            step_rule,
        })
    }
}

impl TryFrom<pb::TeachPolicy> for TeachPolicy {
    type Error = Error;

    fn try_from(p: pb::TeachPolicy) -> Result<Self, Error> {
        use pb::teach_policy::{Selection as PbSelection, StopRule as PbStopRule};
        let default = TeachPolicy::default();
        let selection = match known(p.selection, "policy.selection")? {
            PbSelection::Unspecified => default.selection,
            PbSelection::Random => Selection::Random,
            PbSelection::HardestFirst => Selection::HardestFirst,
        };
        let stop = match known(p.stop, "policy.stop")? {
            PbStopRule::Unspecified => default.stop,
            PbStopRule::Arrivals => StopRule::Arrivals,
            PbStopRule::CapturedAccuracy => StopRule::CapturedAccuracy,
        };
        Ok(TeachPolicy {
            selection,
            stop,
            margin: p.margin.map_or(default.margin, |v| v as f32),
            patience: p.patience.map_or(default.patience, |v| v as usize),
            min_views: p.min_views.map_or(default.min_views, |v| v as usize),
            max_views: p.max_views.map(|v| v as usize).or(default.max_views),
            per_arrival: p.per_arrival.map_or(default.per_arrival, |v| v as usize),
            replay_passes: p
                .replay_passes
                .map_or(default.replay_passes, |v| v as usize),
        })
    }
}

/// Unset fields take the defaults, as an absent JSON field does.
pub fn augment_options(a: pb::AugmentOptions) -> AugmentOptions {
    {
        let default = AugmentOptions::default();
        AugmentOptions {
            copies: a.copies.map_or(default.copies, |v| v as usize),
            lighting: a.lighting.unwrap_or(default.lighting),
            background: a.background.unwrap_or(default.background),
            lightness_range: a
                .lightness_range
                .map_or(default.lightness_range, |v| v as f32),
            colour_range: a.colour_range.map_or(default.colour_range, |v| v as f32),
            feather_px: a.feather_px.map_or(default.feather_px, |v| v as f32),
        }
    }
}

// --- answers ----------------------------------------------------------------------------------------------

/// A setting as the decimal it was written as: widening an `f32` exposes its binary rounding (0.12 would read
/// 0.11999999731779099), and the shortest decimal that reads back as the same `f32` is what a person typed.
fn setting(value: f32) -> f64 {
    value.to_string().parse().unwrap_or(f64::from(value))
}

impl From<&ObservePolicy> for pb::ObservePolicy {
    fn from(p: &ObservePolicy) -> Self {
        use pb::observe_policy::StepRule as Rule;
        let step_rule = match p.step_rule {
            StepRule::LargeStep => Rule::LargeStep,
            StepRule::LargeStepMirrored => Rule::LargeStepMirrored,
            StepRule::SmallStep => Rule::SmallStep,
        };
        pb::ObservePolicy {
            confidence_threshold: Some(setting(p.confidence_threshold)),
            entropy_threshold: Some(setting(p.entropy_threshold)),
            max_views: Some(p.max_views as u32),
            unknown_weight: Some(setting(p.unknown_weight)),
            top_k: Some(p.top_k as u32),
            step_rule: step_rule.into(),
        }
    }
}

impl From<&TeachPolicy> for pb::TeachPolicy {
    fn from(p: &TeachPolicy) -> Self {
        use pb::teach_policy::{Selection as PbSelection, StopRule as PbStopRule};
        let selection = match p.selection {
            Selection::Random => PbSelection::Random,
            Selection::HardestFirst => PbSelection::HardestFirst,
        };
        let stop = match p.stop {
            StopRule::Arrivals => PbStopRule::Arrivals,
            StopRule::CapturedAccuracy => PbStopRule::CapturedAccuracy,
        };
        pb::TeachPolicy {
            selection: selection.into(),
            stop: stop.into(),
            margin: Some(setting(p.margin)),
            patience: Some(p.patience as u32),
            min_views: Some(p.min_views as u32),
            max_views: p.max_views.map(|v| v as u32),
            per_arrival: Some(p.per_arrival as u32),
            replay_passes: Some(p.replay_passes as u32),
        }
    }
}

fn pb_augment_options(a: &AugmentOptions) -> pb::AugmentOptions {
    {
        pb::AugmentOptions {
            copies: Some(a.copies as u32),
            lighting: Some(a.lighting),
            background: Some(a.background),
            lightness_range: Some(setting(a.lightness_range)),
            colour_range: Some(setting(a.colour_range)),
            feather_px: Some(setting(a.feather_px)),
        }
    }
}

fn pb_label(l: Label) -> pb::Label {
    {
        pb::Label {
            category: l.category,
            instance: l.instance.unwrap_or_default(),
        }
    }
}

impl From<Viewpoint> for pb::Viewpoint {
    fn from(v: Viewpoint) -> Self {
        pb::Viewpoint {
            azimuth_deg: f64::from(v.azimuth_deg),
            elevation_deg: f64::from(v.elevation_deg),
        }
    }
}

impl From<ScoredClass> for pb::ScoredClass {
    fn from(c: ScoredClass) -> Self {
        pb::ScoredClass {
            category: c.category,
            instance: c.instance.unwrap_or_default(),
            confidence: c.confidence,
        }
    }
}

impl From<Classification> for pb::ClassifyResponse {
    fn from(c: Classification) -> Self {
        pb::ClassifyResponse {
            category: c.category,
            instance: c.instance.unwrap_or_default(),
            confidence: c.confidence,
            instance_confidence: c.instance_confidence,
            unknown: c.unknown,
            top_k: c.top_k.into_iter().map(Into::into).collect(),
            top_k_instances: c.top_k_instances.into_iter().map(Into::into).collect(),
            steps: c.steps,
            timings: Some(pb::Timings {
                decode_ms: c.timings.decode_ms,
                preprocess_ms: c.timings.preprocess_ms,
                features_ms: c.timings.features_ms,
                search_ms: c.timings.search_ms,
                total_ms: c.timings.total_ms,
            }),
            unknown_id: c.unknown_id.unwrap_or(0),
            unknown_score: c.unknown_score,
            new_instance: c.new_instance,
            new_instance_score: c.new_instance_score,
            compared_on: c.compared_on.to_string(),
            p_unknown: c.p_unknown,
            p_new_instance: c.p_new_instance,
            generation: c.generation,
        }
    }
}

fn pb_region(r: Region) -> pb::Region {
    {
        pb::Region {
            x: r.x,
            y: r.y,
            width: r.width,
            height: r.height,
        }
    }
}

impl From<FrameAnswer> for pb::ClassifyFrameResponse {
    fn from(a: FrameAnswer) -> Self {
        let t = a.timings;
        pb::ClassifyFrameResponse {
            frame_id: a.frame_id.unwrap_or_default(),
            objects: a
                .objects
                .into_iter()
                .map(|o| pb::FrameObjectAnswer {
                    id: o.id.unwrap_or_default(),
                    region: Some(pb_region(o.region)),
                    label: o.label.map(u32::from).unwrap_or(0),
                    answer: Some(o.answer.into()),
                })
                .collect(),
            timings: Some(pb::FrameTimings {
                decode_ms: t.decode_ms,
                cut_ms: t.cut_ms,
                preprocess_ms: t.preprocess_ms,
                features_ms: t.features_ms,
                search_ms: t.search_ms,
                total_ms: t.total_ms,
            }),
        }
    }
}

impl From<LearnResult> for pb::LearnResponse {
    fn from(r: LearnResult) -> Self {
        pb::LearnResponse {
            outcome: r.outcome.to_string(),
            node_id: r.node_id,
            nodes: r.nodes,
            view_id: r.view_id.unwrap_or(0),
            new_class: r.new_class,
            generation: r.generation,
        }
    }
}

impl From<Forgotten> for pb::ForgetResponse {
    fn from(done: Forgotten) -> Self {
        pb::ForgetResponse {
            nodes_removed: done.nodes_removed as u64,
            views_removed: done.views_removed as u64,
            generation: done.generation,
        }
    }
}

impl From<ClassInfo> for pb::ClassInfo {
    fn from(c: ClassInfo) -> Self {
        pb::ClassInfo {
            category: c.category,
            nodes: c.nodes,
            instances: c
                .instances
                .into_iter()
                .map(|i| pb::InstanceInfo {
                    instance: i.instance,
                    nodes: i.nodes,
                })
                .collect(),
        }
    }
}

impl From<StatsReport> for pb::Stats {
    fn from(s: StatsReport) -> Self {
        let l = s.learner;
        pb::Stats {
            classes: s.classes,
            labels: s.labels,
            nodes: s.nodes,
            edges: s.edges,
            stored_views: s.stored_views,
            view_bytes: s.view_bytes,
            bytes_on_disk: s.bytes_on_disk,
            schema_version: s.schema_version,
            uptime_seconds: s.uptime_seconds,
            model_id: s.model_id,
            inputs_learned: s.inputs_learned,
            learner: Some(pb::LearnerCounters {
                inserted: l.inserted,
                updated: l.updated,
                conflicts: l.conflicts,
                splits: l.splits,
                noise_removed: l.noise_removed,
                metric_refreshes: l.metric_refreshes,
                index_active: l.index_active,
            }),
            per_class: s
                .per_class
                .into_iter()
                .map(|c| pb::ClassStats {
                    category: c.category,
                    instance: c.instance.unwrap_or_default(),
                    nodes: c.nodes,
                    inputs: c.inputs,
                    views: c.views,
                    view_bytes: c.view_bytes,
                })
                .collect(),
            accuracy: Some(pb::Accuracy {
                classifications: s.accuracy.classifications,
                corrections: s.accuracy.corrections,
                corrected_to: s.accuracy.corrected_to.into_iter().collect(),
                mistaken_for: s.accuracy.mistaken_for.into_iter().collect(),
                unknowns_labelled: s.accuracy.unknowns_labelled,
                unknowns_dismissed: s.accuracy.unknowns_dismissed,
                unknowns_evicted: s.accuracy.unknowns_evicted,
            }),
            unknowns: Some(pb::UnknownQueue {
                queued: s.unknowns.queued,
                capacity: s.unknowns.capacity,
            }),
            calibration: Some(s.calibration.into()),
        }
    }
}

fn bins(bins: &[lore_calibration::ReliabilityBin]) -> Vec<pb::ReliabilityBin> {
    bins.iter()
        .map(|b| pb::ReliabilityBin {
            lower: f64::from(b.lower),
            upper: f64::from(b.upper),
            count: b.count as u64,
            mean_confidence: f64::from(b.mean_confidence),
            accuracy: f64::from(b.accuracy),
        })
        .collect()
}

impl From<CalibrationReport> for pb::Calibration {
    fn from(c: CalibrationReport) -> Self {
        pb::Calibration {
            evidence: c.evidence as u64,
            capacity: c.capacity as u64,
            from_corrections: c.sources.corrections as u64,
            from_unknowns: c.sources.unknowns as u64,
            from_teaching: c.sources.teaching as u64,
            mistakes: c.mistakes as u64,
            temperature: f64::from(c.temperature),
            temperature_source: c.temperature_source.to_string(),
            ece: f64::from(c.ece),
            mce: f64::from(c.mce),
            nll: c.nll,
            bins: bins(&c.bins),
            fitted_temperature: c.fitted_temperature.map_or(0.0, f64::from),
            fitted_ece: c.fitted_ece.map_or(0.0, f64::from),
            fitted_mce: c.fitted_mce.map_or(0.0, f64::from),
            fitted_nll: c.fitted_nll.unwrap_or(0.0),
            fitted_bins: c.fitted_bins.as_deref().map(bins).unwrap_or_default(),
            category: Some((&c.category).into()),
            instance: Some((&c.instance).into()),
            held_out: Some((&c.held_out).into()),
        }
    }
}

impl From<&AnswerReliability> for pb::AnswerReliability {
    fn from(a: &AnswerReliability) -> Self {
        pb::AnswerReliability {
            answers: a.answers as u64,
            ece: f64::from(a.ece),
            mce: f64::from(a.mce),
            wrong_above_999: a.wrong_above_999 as u64,
            bins: bins(&a.bins),
        }
    }
}

impl From<&LevelSummary> for pb::HeldOutLevel {
    fn from(l: &LevelSummary) -> Self {
        pb::HeldOutLevel {
            temperature: f64::from(l.temperature),
            temperature_source: snake(&l.temperature_source),
            fit_samples: l.fit_samples as u64,
            fit_mistakes: l.fit_mistakes as u64,
            threshold_samples: l.threshold_samples as u64,
            threshold: l.threshold.map_or(0.0, f64::from),
            groups_with_scale: l.groups_with_scale as u64,
            pooled_scale: l.pooled_scale.map_or(0.0, f64::from),
        }
    }
}

impl From<&HeldOutSummary> for pb::HeldOutModel {
    fn from(h: &HeldOutSummary) -> Self {
        pb::HeldOutModel {
            current: h.current,
            generation: h.generation,
            category_evidence: h.category_evidence.name().to_string(),
            views: h.views as u64,
            seconds: h.seconds,
            new_views: h.samples.new_views as u64,
            new_instances: h.samples.new_instances as u64,
            new_categories: h.samples.new_categories as u64,
            category: Some((&h.category).into()),
            instance: Some((&h.instance).into()),
        }
    }
}

impl From<CalibrationFit> for pb::CalibrationFit {
    fn from(fit: CalibrationFit) -> Self {
        pb::CalibrationFit {
            previous_temperature: f64::from(fit.previous_temperature),
            temperature: f64::from(fit.temperature),
            evidence: fit.evidence as u64,
            calibration: Some(fit.calibration.into()),
        }
    }
}

/// A unit enum's name as the HTTP API spells it (its serde name).
fn snake<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_value(value)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

impl From<ObservationOpened> for pb::OpenObservationResponse {
    fn from(opened: ObservationOpened) -> Self {
        pb::OpenObservationResponse {
            policy: Some((&opened.policy).into()),
            id: opened.id,
        }
    }
}

/// The belief of session `id`.
pub fn belief(id: &str, b: BeliefReport) -> pb::Belief {
    pb::Belief {
        id: id.to_string(),
        views: b.views as u32,
        categories: b
            .categories
            .into_iter()
            .map(|(category, p)| pb::CategoryProbability {
                category,
                probability: f64::from(p),
            })
            .collect(),
        category: b.category,
        instance: b.instance.unwrap_or_default(),
        instance_confidence: f64::from(b.instance_confidence),
        confidence: f64::from(b.confidence),
        entropy: f64::from(b.entropy),
        margin: f64::from(b.margin),
        variation_ratio: f64::from(b.variation_ratio),
        mutual_information: f64::from(b.mutual_information),
        unknown: b.unknown,
        unknown_views: b.unknown_views as u32,
        unknown_score: b.unknown_score.map(f64::from),
        new_instance: b.new_instance,
        new_instance_score: b.new_instance_score.map(f64::from),
        p_unknown: b.p_unknown.map(f64::from),
        p_new_instance: b.p_new_instance.map(f64::from),
        done: b.done,
        stop_reason: b
            .stop_reason
            .map(|r| match r {
                ObservationStop::Confidence => "confidence",
                ObservationStop::Entropy => "entropy",
                ObservationStop::MaxViews => "max_views",
            })
            .unwrap_or_default()
            .to_string(),
        next_view: b.next_view.map(Into::into),
        unknown_id: 0,
    }
}

/// The final belief of session `id`, with the unknown-queue entry it left.
pub fn closed_belief(id: &str, closed: ObservationClosed) -> pb::Belief {
    pb::Belief {
        unknown_id: closed.unknown_id.unwrap_or(0),
        ..belief(id, closed.belief)
    }
}

/// The status of teaching session `id` with augmentation `augment`, from its report.
pub fn teach_progress(id: &str, augment: &AugmentOptions, r: TeachReport) -> pb::TeachStatus {
    pb::TeachStatus {
        id: id.to_string(),
        state: snake(&r.state),
        captured: r.captured as u32,
        selected: r.selected as u32,
        interference: r.interference.map_or(0.0, f64::from),
        capture_more: r.capture_more,
        stop: r.stop.as_ref().map(snake).unwrap_or_default(),
        curve: r
            .curve
            .iter()
            .map(|p| pb::TeachCurvePoint {
                selected: p.selected as u32,
                accuracy: f64::from(p.accuracy),
                interference: p.interference.map_or(0.0, f64::from),
                captured: p.captured as u32,
                arrival_margin: f64::from(p.arrival_margin),
                recognised: p.recognised,
                streak: p.streak as u32,
                covered: f64::from(p.covered),
            })
            .collect(),
        streak: r.streak as u32,
        patience: r.patience as u32,
        next_view: r.next_view.map(Into::into),
        policy: Some((&r.policy).into()),
        augment: Some(pb_augment_options(augment)),
        label: Some(pb_label(r.label)),
    }
}

impl From<TeachStatus> for pb::TeachStatus {
    fn from(status: TeachStatus) -> Self {
        teach_progress(&status.id, &status.augment, status.report)
    }
}

impl From<TeachCommitted> for pb::TeachCommitted {
    fn from(done: TeachCommitted) -> Self {
        pb::TeachCommitted {
            id: done.id,
            captured: done.captured as u32,
            stored: done.stored as u32,
            discarded: done.discarded as u32,
            view_ids: done.view_ids,
            nodes: done.nodes,
            augmented: done.augmented as u32,
        }
    }
}

impl From<UnknownSummary> for pb::Unknown {
    fn from(u: UnknownSummary) -> Self {
        let (source, session, view) = match u.source {
            SourceInfo::Classify => ("classify", String::new(), 0),
            SourceInfo::Observation { session, view } => ("observation", session, view),
        };
        pb::Unknown {
            id: u.id,
            created_at: u.created_at,
            last_seen: u.last_seen,
            seen: u.seen,
            source: source.to_string(),
            session,
            view,
            prediction: Some(pb::UnknownPrediction {
                category: u.prediction.category,
                instance: u.prediction.instance.unwrap_or_default(),
                confidence: u.prediction.confidence,
                novelty: u.prediction.novelty.unwrap_or(0.0),
                top_k: u
                    .prediction
                    .top_k
                    .into_iter()
                    .map(|s| pb::ScoredClass {
                        category: s.category,
                        instance: s.instance.unwrap_or_default(),
                        confidence: s.confidence,
                    })
                    .collect(),
            }),
            model_id: u.model_id,
            bytes: u.bytes,
        }
    }
}

impl From<UnknownPage> for pb::ListUnknownsResponse {
    fn from(page: UnknownPage) -> Self {
        pb::ListUnknownsResponse {
            unknowns: page.unknowns.into_iter().map(Into::into).collect(),
            total: page.total,
            capacity: page.capacity,
            next_cursor: page.next_cursor.unwrap_or(0),
        }
    }
}

impl From<LabelledUnknown> for pb::LabelUnknownResponse {
    fn from(done: LabelledUnknown) -> Self {
        pb::LabelUnknownResponse {
            id: done.id,
            label: Some(pb_label(done.label)),
            learned: Some(done.learned.into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unset_fields_take_the_defaults() {
        assert_eq!(
            TeachPolicy::try_from(pb::TeachPolicy::default()).unwrap(),
            TeachPolicy::default()
        );
        assert_eq!(
            ObservePolicy::try_from(pb::ObservePolicy::default()).unwrap(),
            ObservePolicy::default()
        );
        assert_eq!(
            augment_options(pb::AugmentOptions::default()),
            AugmentOptions::default()
        );
    }

    #[test]
    fn set_fields_survive_the_round_trip() {
        let policy = TeachPolicy {
            margin: 0.3,
            max_views: Some(12),
            per_arrival: 2,
            replay_passes: 1,
            ..TeachPolicy::paper()
        };
        let wire = pb::TeachPolicy::from(&policy);
        assert_eq!(wire.margin, Some(0.3));
        assert_eq!(TeachPolicy::try_from(wire).unwrap(), policy);

        let observe = ObservePolicy {
            confidence_threshold: 0.0,
            max_views: 9,
            step_rule: StepRule::SmallStep,
            ..ObservePolicy::default()
        };
        assert_eq!(
            ObservePolicy::try_from(pb::ObservePolicy::from(&observe)).unwrap(),
            observe
        );

        let augment = AugmentOptions {
            copies: 3,
            lighting: false,
            feather_px: 0.0,
            ..AugmentOptions::default()
        };
        assert_eq!(augment_options(pb_augment_options(&augment)), augment);
    }

    #[test]
    fn an_explicit_zero_is_not_the_default() {
        let wire = pb::TeachPolicy {
            patience: Some(0),
            ..Default::default()
        };
        assert_eq!(TeachPolicy::try_from(wire).unwrap().patience, 0);
        let wire = pb::AugmentOptions {
            lightness_range: Some(0.0),
            ..Default::default()
        };
        assert_eq!(augment_options(wire).lightness_range, 0.0);
    }

    #[test]
    fn unknown_enum_values_are_refused() {
        let wire = pb::TeachPolicy {
            selection: 42,
            ..Default::default()
        };
        let error = TeachPolicy::try_from(wire).unwrap_err();
        assert_eq!(error.code(), "invalid_request");
        assert!(error.to_string().contains("policy.selection"), "{error}");
    }
}
