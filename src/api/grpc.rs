//! gRPC front-end (tonic), generated from `proto/lore/v1/lore.proto`. Like the HTTP front-end it only converts
//! messages and errors; the engine does the work.

use std::future::Future;
use std::time::Instant;

use tonic::{Request, Response, Status};

use super::blocking;
use crate::engine::{
    make_label, ClassInfo, Classification, CropInput, Engine, LearnResult, StatsReport,
};
use crate::error::Error;
use crate::observe::{BeliefReport, ObservationStop, ObservePolicy, Viewpoint};
use crate::soinn::Label;
use crate::teach::{SessionState, TeachPolicy, TeachReport};
use crate::telemetry::metrics;
use crate::vision::ImageInput;

pub mod pb {
    tonic::include_proto!("lore.v1");
}

pub use pb::recognition_client::RecognitionClient;
pub use pb::recognition_server::{Recognition, RecognitionServer};

pub fn status_of(error: &Error) -> Status {
    let code = match error {
        Error::InvalidImage(_)
        | Error::InvalidRequest(_)
        | Error::InvalidLabel(_)
        | Error::InvalidVector(_)
        | Error::UnsupportedMediaType(_) => tonic::Code::InvalidArgument,
        Error::NotFound(_) | Error::UnknownNotFound(_) => tonic::Code::NotFound,
        Error::PayloadTooLarge(_) | Error::Overloaded(_) => tonic::Code::ResourceExhausted,
        Error::Conflict(_) | Error::ModelMismatch { .. } => tonic::Code::FailedPrecondition,
        Error::NotReady(_) | Error::ShuttingDown => tonic::Code::Unavailable,
        Error::Model(_)
        | Error::Storage(_)
        | Error::StoreTooNew { .. }
        | Error::Config(_)
        | Error::Internal(_) => tonic::Code::Internal,
    };
    let mut status = Status::new(code, error.to_string());
    if let Ok(value) = error.code().parse() {
        // The stable code travels as metadata so gRPC clients can match on it exactly as HTTP clients do.
        status.metadata_mut().insert("lore-error-code", value);
    }
    status
}

pub struct RecognitionService {
    engine: Engine,
}

impl RecognitionService {
    pub fn new(engine: Engine) -> Self {
        Self { engine }
    }
}

/// Times one call and counts its outcome by status code.
async fn observed<T>(
    rpc: &'static str,
    work: impl Future<Output = Result<T, Error>>,
) -> Result<Response<T>, Status> {
    let started = Instant::now();
    let result = work.await.map_err(|e| status_of(&e));
    let code = match &result {
        Ok(_) => tonic::Code::Ok,
        Err(status) => status.code(),
    };
    metrics().observe_grpc(rpc, &format!("{code:?}"), started.elapsed());
    result.map(Response::new)
}

#[tonic::async_trait]
impl Recognition for RecognitionService {
    async fn get_stats(
        &self,
        _request: Request<pb::GetStatsRequest>,
    ) -> Result<Response<pb::Stats>, Status> {
        let engine = self.engine.clone();
        observed("GetStats", async move {
            let stats = blocking(move || engine.stats()).await?;
            Ok(stats_to_pb(stats))
        })
        .await
    }

    async fn list_classes(
        &self,
        _request: Request<pb::ListClassesRequest>,
    ) -> Result<Response<pb::ListClassesResponse>, Status> {
        let engine = self.engine.clone();
        observed("ListClasses", async move {
            let classes = blocking(move || engine.classes()).await?;
            Ok(pb::ListClassesResponse {
                classes: classes.into_iter().map(class_to_pb).collect(),
            })
        })
        .await
    }

    async fn classify(
        &self,
        request: Request<pb::ClassifyRequest>,
    ) -> Result<Response<pb::ClassifyResponse>, Status> {
        let engine = self.engine.clone();
        observed("Classify", async move {
            let request = request.into_inner();
            let crop = crop_from_pb(request.crop)?;
            let top_k = (request.top_k > 0).then_some(request.top_k as usize);
            Ok(classification_to_pb(engine.classify(&crop, top_k).await?))
        })
        .await
    }

    async fn learn_examples(
        &self,
        request: Request<pb::LearnExamplesRequest>,
    ) -> Result<Response<pb::LearnExamplesResponse>, Status> {
        let engine = self.engine.clone();
        observed("LearnExamples", async move {
            let examples = request
                .into_inner()
                .examples
                .into_iter()
                .map(|e| Ok((crop_from_pb(e.crop)?, label_from_pb(e.label, "label")?)))
                .collect::<Result<Vec<_>, Error>>()?;
            let results = engine.learn_examples(examples).await?;
            Ok(pb::LearnExamplesResponse {
                results: results.into_iter().map(learn_to_pb).collect(),
            })
        })
        .await
    }

    async fn correct(
        &self,
        request: Request<pb::CorrectRequest>,
    ) -> Result<Response<pb::LearnResponse>, Status> {
        let engine = self.engine.clone();
        observed("Correct", async move {
            let request = request.into_inner();
            let crop = crop_from_pb(request.crop)?;
            let label = label_from_pb(request.label, "label")?;
            let predicted = match request.predicted {
                Some(p) if !p.category.is_empty() => Some(label_from_pb(Some(p), "predicted")?),
                _ => None,
            };
            Ok(learn_to_pb(engine.correct(crop, label, predicted).await?))
        })
        .await
    }

    async fn forget(
        &self,
        request: Request<pb::ForgetRequest>,
    ) -> Result<Response<pb::ForgetResponse>, Status> {
        let engine = self.engine.clone();
        observed("Forget", async move {
            let request = request.into_inner();
            let instance = (!request.instance.is_empty()).then_some(request.instance.as_str());
            let done = engine.forget(&request.category, instance).await?;
            Ok(pb::ForgetResponse {
                nodes_removed: done.nodes_removed as u64,
                views_removed: done.views_removed as u64,
            })
        })
        .await
    }

    async fn open_observation(
        &self,
        request: Request<pb::OpenObservationRequest>,
    ) -> Result<Response<pb::OpenObservationResponse>, Status> {
        let engine = self.engine.clone();
        observed("OpenObservation", async move {
            let policy = policy_from_pb(request.into_inner().policy);
            let opened = engine.open_observation(policy)?;
            Ok(pb::OpenObservationResponse { id: opened.id })
        })
        .await
    }

    async fn add_observation_view(
        &self,
        request: Request<pb::ObservationViewRequest>,
    ) -> Result<Response<pb::Belief>, Status> {
        let engine = self.engine.clone();
        observed("AddObservationView", async move {
            let request = request.into_inner();
            let crop = crop_from_pb(request.crop)?;
            let step = engine
                .observe_view(&request.id, &crop, viewpoint_from_pb(request.viewpoint))
                .await?;
            Ok(belief_to_pb(&step.id, step.belief))
        })
        .await
    }

    async fn get_observation(
        &self,
        request: Request<pb::ObservationRef>,
    ) -> Result<Response<pb::Belief>, Status> {
        let engine = self.engine.clone();
        observed("GetObservation", async move {
            let id = request.into_inner().id;
            Ok(belief_to_pb(&id, engine.observation(&id)?))
        })
        .await
    }

    async fn close_observation(
        &self,
        request: Request<pb::ObservationRef>,
    ) -> Result<Response<pb::Belief>, Status> {
        let engine = self.engine.clone();
        observed("CloseObservation", async move {
            let id = request.into_inner().id;
            let closed = engine.close_observation(&id)?;
            let mut belief = belief_to_pb(&id, closed.belief);
            belief.unknown_id = closed.unknown_id.unwrap_or(0);
            Ok(belief)
        })
        .await
    }

    type ObserveStream =
        std::pin::Pin<Box<dyn futures::Stream<Item = Result<pb::Belief, Status>> + Send>>;

    async fn observe(
        &self,
        request: Request<tonic::Streaming<pb::ObservationViewRequest>>,
    ) -> Result<Response<Self::ObserveStream>, Status> {
        let engine = self.engine.clone();
        let mut views = request.into_inner();
        let started = Instant::now();
        let stream = async_stream::try_stream! {
            let mut session: Option<String> = None;
            while let Some(message) = views.message().await? {
                let id = match (&session, message.id.is_empty()) {
                    (Some(id), _) => id.clone(),
                    (None, true) => {
                        let opened = engine.open_observation(None).map_err(|e| status_of(&e))?;
                        session = Some(opened.id.clone());
                        opened.id
                    }
                    (None, false) => {
                        session = Some(message.id.clone());
                        message.id.clone()
                    }
                };
                let crop = crop_from_pb(message.crop).map_err(|e| status_of(&e))?;
                let step = engine
                    .observe_view(&id, &crop, viewpoint_from_pb(message.viewpoint))
                    .await
                    .map_err(|e| status_of(&e))?;
                yield belief_to_pb(&step.id, step.belief);
            }
            if let Some(id) = session {
                let _ = engine.close_observation(&id);
            }
            metrics().observe_grpc("Observe", "Ok", started.elapsed());
        };
        Ok(Response::new(Box::pin(stream)))
    }

    async fn open_teach(
        &self,
        request: Request<pb::OpenTeachRequest>,
    ) -> Result<Response<pb::TeachStatus>, Status> {
        let engine = self.engine.clone();
        observed("OpenTeach", async move {
            let request = request.into_inner();
            let label = label_from_pb(request.label, "label")?;
            let policy: Option<TeachPolicy> = if request.policy_json.trim().is_empty() {
                None
            } else {
                Some(serde_json::from_str(&request.policy_json).map_err(|e| {
                    Error::InvalidRequest(format!("policy_json is not a teaching policy: {e}"))
                })?)
            };
            let augment = if request.augment_json.trim().is_empty() {
                None
            } else {
                Some(serde_json::from_str(&request.augment_json).map_err(|e| {
                    Error::InvalidRequest(format!("augment_json is not an augmentation: {e}"))
                })?)
            };
            let status = engine.open_teach(label, policy, augment)?;
            Ok(teach_to_pb(&status.id, status.report))
        })
        .await
    }

    async fn add_teach_views(
        &self,
        request: Request<pb::TeachViewsRequest>,
    ) -> Result<Response<pb::TeachStatus>, Status> {
        let engine = self.engine.clone();
        observed("AddTeachViews", async move {
            let request = request.into_inner();
            let crops = request
                .crops
                .into_iter()
                .map(|c| crop_from_pb(Some(c)))
                .collect::<Result<Vec<_>, Error>>()?;
            let viewpoints = request
                .viewpoints
                .iter()
                .map(|v| Viewpoint::new(v.azimuth_deg as f32, v.elevation_deg as f32))
                .collect();
            let views = crate::api::wire::with_viewpoints(crops, viewpoints)?;
            let status = engine
                .add_teach_views(&request.id, views, !request.no_wait)
                .await?;
            Ok(teach_to_pb(&status.id, status.report))
        })
        .await
    }

    async fn get_teach(
        &self,
        request: Request<pb::TeachRef>,
    ) -> Result<Response<pb::TeachStatus>, Status> {
        let engine = self.engine.clone();
        observed("GetTeach", async move {
            let status = engine.teach_status(&request.into_inner().id)?;
            Ok(teach_to_pb(&status.id, status.report))
        })
        .await
    }

    async fn commit_teach(
        &self,
        request: Request<pb::TeachRef>,
    ) -> Result<Response<pb::TeachCommitted>, Status> {
        let engine = self.engine.clone();
        observed("CommitTeach", async move {
            let done = engine.commit_teach(&request.into_inner().id).await?;
            Ok(pb::TeachCommitted {
                id: done.id,
                captured: done.captured as u32,
                stored: done.stored as u32,
                discarded: done.discarded as u32,
                view_ids: done.view_ids,
                nodes: done.nodes,
                augmented: done.augmented as u32,
            })
        })
        .await
    }

    async fn abort_teach(
        &self,
        request: Request<pb::TeachRef>,
    ) -> Result<Response<pb::TeachStatus>, Status> {
        let engine = self.engine.clone();
        observed("AbortTeach", async move {
            let status = engine.abort_teach(&request.into_inner().id)?;
            Ok(teach_to_pb(&status.id, status.report))
        })
        .await
    }

    type WatchTeachStream =
        std::pin::Pin<Box<dyn futures::Stream<Item = Result<pb::TeachStatus, Status>> + Send>>;

    async fn watch_teach(
        &self,
        request: Request<pb::TeachRef>,
    ) -> Result<Response<Self::WatchTeachStream>, Status> {
        let id = request.into_inner().id;
        let mut progress = self.engine.watch_teach(&id).map_err(|e| status_of(&e))?;
        let stream = async_stream::stream! {
            loop {
                let report = progress.borrow_and_update().clone();
                let finished = !matches!(report.state, SessionState::Capturing | SessionState::Training);
                yield Ok(teach_to_pb(&id, report));
                if finished || progress.changed().await.is_err() {
                    break;
                }
            }
        };
        Ok(Response::new(Box::pin(stream)))
    }

    async fn list_unknowns(
        &self,
        request: Request<pb::ListUnknownsRequest>,
    ) -> Result<Response<pb::ListUnknownsResponse>, Status> {
        let engine = self.engine.clone();
        observed("ListUnknowns", async move {
            let request = request.into_inner();
            let limit = (request.limit > 0).then_some(request.limit as usize);
            let before = (request.before > 0).then_some(request.before);
            let page = blocking(move || engine.list_unknowns(limit, before)).await?;
            Ok(pb::ListUnknownsResponse {
                unknowns: page.unknowns.into_iter().map(unknown_to_pb).collect(),
                total: page.total,
                capacity: page.capacity,
                next_cursor: page.next_cursor.unwrap_or(0),
            })
        })
        .await
    }

    async fn get_unknown(
        &self,
        request: Request<pb::UnknownRef>,
    ) -> Result<Response<pb::Unknown>, Status> {
        let engine = self.engine.clone();
        observed("GetUnknown", async move {
            let id = request.into_inner().id;
            Ok(unknown_to_pb(blocking(move || engine.unknown(id)).await?))
        })
        .await
    }

    async fn get_unknown_crop(
        &self,
        request: Request<pb::UnknownRef>,
    ) -> Result<Response<pb::UnknownCrop>, Status> {
        let engine = self.engine.clone();
        observed("GetUnknownCrop", async move {
            let id = request.into_inner().id;
            let png = blocking(move || engine.unknown_crop_png(id)).await?;
            Ok(pb::UnknownCrop { id, png })
        })
        .await
    }

    async fn label_unknown(
        &self,
        request: Request<pb::LabelUnknownRequest>,
    ) -> Result<Response<pb::LabelUnknownResponse>, Status> {
        let engine = self.engine.clone();
        observed("LabelUnknown", async move {
            let request = request.into_inner();
            let label = label_from_pb(request.label, "label")?;
            let done = engine.label_unknown(request.id, label).await?;
            Ok(pb::LabelUnknownResponse {
                id: done.id,
                label: Some(pb::Label {
                    category: done.label.category,
                    instance: done.label.instance.unwrap_or_default(),
                }),
                learned: Some(learn_to_pb(done.learned)),
            })
        })
        .await
    }

    async fn dismiss_unknown(
        &self,
        request: Request<pb::UnknownRef>,
    ) -> Result<Response<pb::Unknown>, Status> {
        let engine = self.engine.clone();
        observed("DismissUnknown", async move {
            let id = request.into_inner().id;
            Ok(unknown_to_pb(
                blocking(move || engine.dismiss_unknown(id)).await?,
            ))
        })
        .await
    }

    async fn fit_calibration(
        &self,
        _request: Request<pb::FitCalibrationRequest>,
    ) -> Result<Response<pb::CalibrationFit>, Status> {
        let engine = self.engine.clone();
        observed("FitCalibration", async move {
            let fit = blocking(move || engine.fit_calibration()).await?;
            Ok(pb::CalibrationFit {
                previous_temperature: f64::from(fit.previous_temperature),
                temperature: f64::from(fit.temperature),
                evidence: fit.evidence as u64,
                calibration: Some(calibration_to_pb(fit.calibration)),
            })
        })
        .await
    }
}

fn unknown_to_pb(u: crate::engine::unknowns::UnknownSummary) -> pb::Unknown {
    use crate::engine::unknowns::SourceInfo;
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

fn bins_to_pb(bins: &[crate::calibration::ReliabilityBin]) -> Vec<pb::ReliabilityBin> {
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

fn calibration_to_pb(c: crate::engine::calibration::CalibrationReport) -> pb::Calibration {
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
        bins: bins_to_pb(&c.bins),
        fitted_temperature: c.fitted_temperature.map_or(0.0, f64::from),
        fitted_ece: c.fitted_ece.map_or(0.0, f64::from),
        fitted_mce: c.fitted_mce.map_or(0.0, f64::from),
        fitted_nll: c.fitted_nll.unwrap_or(0.0),
        fitted_bins: c.fitted_bins.as_deref().map(bins_to_pb).unwrap_or_default(),
        category: Some(answers_to_pb(&c.category)),
        instance: Some(answers_to_pb(&c.instance)),
        held_out: Some(held_out_to_pb(&c.held_out)),
    }
}

fn answers_to_pb(a: &crate::engine::calibration::AnswerReliability) -> pb::AnswerReliability {
    pb::AnswerReliability {
        answers: a.answers as u64,
        ece: f64::from(a.ece),
        mce: f64::from(a.mce),
        wrong_above_999: a.wrong_above_999 as u64,
        bins: bins_to_pb(&a.bins),
    }
}

fn held_out_to_pb(h: &crate::engine::calibration::HeldOutSummary) -> pb::HeldOutModel {
    let level = |l: &crate::engine::calibration::LevelSummary| pb::HeldOutLevel {
        temperature: f64::from(l.temperature),
        temperature_source: snake(&l.temperature_source),
        fit_samples: l.fit_samples as u64,
        fit_mistakes: l.fit_mistakes as u64,
        threshold_samples: l.threshold_samples as u64,
        threshold: l.threshold.map_or(0.0, f64::from),
        groups_with_scale: l.groups_with_scale as u64,
        pooled_scale: l.pooled_scale.map_or(0.0, f64::from),
    };
    pb::HeldOutModel {
        current: h.current,
        views: h.views as u64,
        seconds: h.seconds,
        new_views: h.samples.new_views as u64,
        new_instances: h.samples.new_instances as u64,
        new_categories: h.samples.new_categories as u64,
        category: Some(level(&h.category)),
        instance: Some(level(&h.instance)),
    }
}

fn snake<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_value(value)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

fn teach_to_pb(id: &str, r: TeachReport) -> pb::TeachStatus {
    pb::TeachStatus {
        id: id.to_string(),
        label: Some(pb::Label {
            category: r.label.category.clone(),
            instance: r.label.instance.clone().unwrap_or_default(),
        }),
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
        next_view: r.next_view.map(|v| pb::Viewpoint {
            azimuth_deg: f64::from(v.azimuth_deg),
            elevation_deg: f64::from(v.elevation_deg),
        }),
    }
}

fn policy_from_pb(policy: Option<pb::ObservePolicy>) -> Option<ObservePolicy> {
    let policy = policy?;
    let mut out = ObservePolicy::default();
    if policy.confidence_threshold > 0.0 {
        out.confidence_threshold = policy.confidence_threshold as f32;
    }
    if policy.entropy_threshold > 0.0 {
        out.entropy_threshold = policy.entropy_threshold as f32;
    }
    if policy.max_views > 0 {
        out.max_views = policy.max_views as usize;
    }
    if policy.unknown_weight > 0.0 {
        out.unknown_weight = policy.unknown_weight as f32;
    }
    Some(out)
}

fn viewpoint_from_pb(v: Option<pb::Viewpoint>) -> Option<Viewpoint> {
    v.map(|v| Viewpoint::new(v.azimuth_deg as f32, v.elevation_deg as f32))
}

fn belief_to_pb(id: &str, b: BeliefReport) -> pb::Belief {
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
        next_view: b.next_view.map(|v| pb::Viewpoint {
            azimuth_deg: f64::from(v.azimuth_deg),
            elevation_deg: f64::from(v.elevation_deg),
        }),
        unknown_id: 0,
    }
}

fn image_from_pb(image: Option<pb::Image>, field: &str) -> Result<Option<ImageInput>, Error> {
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

fn crop_from_pb(crop: Option<pb::Crop>) -> Result<CropInput, Error> {
    let crop = crop.ok_or_else(|| Error::InvalidRequest("`crop` is required".into()))?;
    Ok(CropInput {
        rgb: image_from_pb(crop.rgb, "crop.rgb")?
            .ok_or_else(|| Error::InvalidRequest("`crop.rgb` is required".into()))?,
        depth: image_from_pb(crop.depth, "crop.depth")?,
        mask: image_from_pb(crop.mask, "crop.mask")?,
    })
}

fn label_from_pb(label: Option<pb::Label>, field: &str) -> Result<Label, Error> {
    let label = label.ok_or_else(|| Error::InvalidLabel(format!("`{field}` is required")))?;
    let instance = (!label.instance.is_empty()).then_some(label.instance.as_str());
    make_label(&label.category, instance)
}

fn scored_to_pb(c: crate::engine::ScoredClass) -> pb::ScoredClass {
    pb::ScoredClass {
        category: c.category,
        instance: c.instance.unwrap_or_default(),
        confidence: c.confidence,
    }
}

fn classification_to_pb(c: Classification) -> pb::ClassifyResponse {
    pb::ClassifyResponse {
        category: c.category,
        instance: c.instance.unwrap_or_default(),
        confidence: c.confidence,
        instance_confidence: c.instance_confidence,
        unknown: c.unknown,
        top_k: c.top_k.into_iter().map(scored_to_pb).collect(),
        top_k_instances: c.top_k_instances.into_iter().map(scored_to_pb).collect(),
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
    }
}

fn learn_to_pb(r: LearnResult) -> pb::LearnResponse {
    pb::LearnResponse {
        outcome: r.outcome.to_string(),
        node_id: r.node_id,
        nodes: r.nodes,
        view_id: r.view_id.unwrap_or(0),
        new_class: r.new_class,
    }
}

fn stats_to_pb(s: StatsReport) -> pb::Stats {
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
        calibration: Some(calibration_to_pb(s.calibration)),
    }
}

fn class_to_pb(c: ClassInfo) -> pb::ClassInfo {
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
