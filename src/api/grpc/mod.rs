//! gRPC front-end (tonic), generated from `proto/lore/v1/lore.proto`. Like the HTTP front-end it only converts
//! messages (`convert`) and errors (`status`); the engine does the work.

mod codec;
mod convert;
mod status;

use std::future::Future;
use std::time::Instant;

use tonic::{Request, Response, Status};

use super::blocking;
use crate::engine::Engine;
use crate::error::Error;
use crate::teach::SessionState;
use crate::telemetry::metrics;

pub use status::status_of;

/// The engine acting for the caller, or the refusal as a status.
fn acting<T>(engine: &Engine, request: &Request<T>, rpc: &str) -> Result<Engine, Status> {
    super::auth::acting(engine, request, rpc).map_err(|e| status_of(&e))
}

/// The server side of the contract, generated over `lore_proto`'s messages.
mod server {
    tonic::include_proto!("lore.v1");
}

use lore_proto::pb;
pub use server::recognition_server::{Recognition, RecognitionServer};

/// Frames of one `ClassifyFrames` stream being worked on at once.
const FRAMES_IN_FLIGHT: usize = 2;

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
        request: Request<pb::GetStatsRequest>,
    ) -> Result<Response<pb::Stats>, Status> {
        let engine = acting(&self.engine, &request, "GetStats")?;
        observed("GetStats", async move {
            Ok(blocking(move || engine.stats()).await?.into())
        })
        .await
    }

    async fn list_classes(
        &self,
        request: Request<pb::ListClassesRequest>,
    ) -> Result<Response<pb::ListClassesResponse>, Status> {
        let engine = acting(&self.engine, &request, "ListClasses")?;
        observed("ListClasses", async move {
            let classes = blocking(move || engine.classes()).await?;
            Ok(pb::ListClassesResponse {
                classes: classes.into_iter().map(Into::into).collect(),
            })
        })
        .await
    }

    async fn classify(
        &self,
        request: Request<pb::ClassifyRequest>,
    ) -> Result<Response<pb::ClassifyResponse>, Status> {
        let engine = acting(&self.engine, &request, "Classify")?;
        observed("Classify", async move {
            let request = request.into_inner();
            let crop = convert::crop(request.crop)?;
            let top_k = convert::nonzero(request.top_k);
            Ok(engine.classify(&crop, top_k).await?.into())
        })
        .await
    }

    async fn classify_frame(
        &self,
        request: Request<pb::ClassifyFrameRequest>,
    ) -> Result<Response<pb::ClassifyFrameResponse>, Status> {
        let engine = acting(&self.engine, &request, "ClassifyFrame")?;
        observed("ClassifyFrame", async move {
            let query = convert::frame_query(request.into_inner())?;
            Ok(engine.classify_frame(query).await?.into())
        })
        .await
    }

    type ClassifyFramesStream = std::pin::Pin<
        Box<dyn futures::Stream<Item = Result<pb::ClassifyFrameResponse, Status>> + Send>,
    >;

    async fn classify_frames(
        &self,
        request: Request<tonic::Streaming<pb::ClassifyFrameRequest>>,
    ) -> Result<Response<Self::ClassifyFramesStream>, Status> {
        use futures::StreamExt;
        let engine = acting(&self.engine, &request, "ClassifyFrames")?;
        let started = Instant::now();
        // Two frames in flight: the next one is decoded, cut and preprocessed while the network runs on
        // this one, and the answers still leave in the order the frames came.
        let answers = request
            .into_inner()
            .map(move |message| {
                let engine = engine.clone();
                async move {
                    let query = convert::frame_query(message?).map_err(|e| status_of(&e))?;
                    let answer = engine
                        .classify_frame(query)
                        .await
                        .map_err(|e| status_of(&e))?;
                    Ok::<_, Status>(pb::ClassifyFrameResponse::from(answer))
                }
            })
            .buffered(FRAMES_IN_FLIGHT);
        let stream = async_stream::stream! {
            futures::pin_mut!(answers);
            let mut code = tonic::Code::Ok;
            while let Some(answer) = answers.next().await {
                let failed = answer.as_ref().err().map(Status::code);
                yield answer;
                if let Some(failed) = failed {
                    // The first refused frame ends the stream with its status.
                    code = failed;
                    break;
                }
            }
            metrics().observe_grpc("ClassifyFrames", &format!("{code:?}"), started.elapsed());
        };
        Ok(Response::new(Box::pin(stream)))
    }

    async fn learn_examples(
        &self,
        request: Request<pb::LearnExamplesRequest>,
    ) -> Result<Response<pb::LearnExamplesResponse>, Status> {
        let engine = acting(&self.engine, &request, "LearnExamples")?;
        observed("LearnExamples", async move {
            let examples = request
                .into_inner()
                .examples
                .into_iter()
                .map(|e| Ok((convert::crop(e.crop)?, convert::label(e.label, "label")?)))
                .collect::<Result<Vec<_>, Error>>()?;
            let results = engine.learn_examples(examples).await?;
            Ok(pb::LearnExamplesResponse {
                results: results.into_iter().map(Into::into).collect(),
            })
        })
        .await
    }

    async fn correct(
        &self,
        request: Request<pb::CorrectRequest>,
    ) -> Result<Response<pb::LearnResponse>, Status> {
        let engine = acting(&self.engine, &request, "Correct")?;
        observed("Correct", async move {
            let request = request.into_inner();
            let crop = convert::crop(request.crop)?;
            let label = convert::label(request.label, "label")?;
            let predicted = convert::predicted_label(request.predicted)?;
            Ok(engine.correct(crop, label, predicted).await?.into())
        })
        .await
    }

    async fn forget(
        &self,
        request: Request<pb::ForgetRequest>,
    ) -> Result<Response<pb::ForgetResponse>, Status> {
        let engine = acting(&self.engine, &request, "Forget")?;
        observed("Forget", async move {
            let request = request.into_inner();
            let instance = (!request.instance.is_empty()).then_some(request.instance.as_str());
            Ok(engine.forget(&request.category, instance).await?.into())
        })
        .await
    }

    async fn open_observation(
        &self,
        request: Request<pb::OpenObservationRequest>,
    ) -> Result<Response<pb::OpenObservationResponse>, Status> {
        let engine = acting(&self.engine, &request, "OpenObservation")?;
        observed("OpenObservation", async move {
            let policy = request
                .into_inner()
                .policy
                .map(TryInto::try_into)
                .transpose()?;
            Ok(engine.open_observation(policy)?.into())
        })
        .await
    }

    async fn add_observation_view(
        &self,
        request: Request<pb::ObservationViewRequest>,
    ) -> Result<Response<pb::Belief>, Status> {
        let engine = acting(&self.engine, &request, "AddObservationView")?;
        observed("AddObservationView", async move {
            let request = request.into_inner();
            let crop = convert::crop(request.crop)?;
            let viewpoint = request.viewpoint.map(Into::into);
            let step = engine.observe_view(&request.id, &crop, viewpoint).await?;
            Ok(convert::belief(&step.id, step.belief))
        })
        .await
    }

    async fn get_observation(
        &self,
        request: Request<pb::ObservationRef>,
    ) -> Result<Response<pb::Belief>, Status> {
        let engine = acting(&self.engine, &request, "GetObservation")?;
        observed("GetObservation", async move {
            let id = request.into_inner().id;
            Ok(convert::belief(&id, engine.observation(&id)?))
        })
        .await
    }

    async fn close_observation(
        &self,
        request: Request<pb::ObservationRef>,
    ) -> Result<Response<pb::Belief>, Status> {
        let engine = acting(&self.engine, &request, "CloseObservation")?;
        observed("CloseObservation", async move {
            let id = request.into_inner().id;
            Ok(convert::closed_belief(&id, engine.close_observation(&id)?))
        })
        .await
    }

    type ObserveStream =
        std::pin::Pin<Box<dyn futures::Stream<Item = Result<pb::Belief, Status>> + Send>>;

    async fn observe(
        &self,
        request: Request<tonic::Streaming<pb::ObservationViewRequest>>,
    ) -> Result<Response<Self::ObserveStream>, Status> {
        let engine = acting(&self.engine, &request, "Observe")?;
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
                let crop = convert::crop(message.crop).map_err(|e| status_of(&e))?;
                let step = engine
                    .observe_view(&id, &crop, message.viewpoint.map(Into::into))
                    .await
                    .map_err(|e| status_of(&e))?;
                yield convert::belief(&step.id, step.belief);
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
        let engine = acting(&self.engine, &request, "OpenTeach")?;
        observed("OpenTeach", async move {
            let request = request.into_inner();
            let label = convert::label(request.label, "label")?;
            let policy = request.policy.map(TryInto::try_into).transpose()?;
            let augment = request.augment.map(convert::augment_options);
            Ok(engine.open_teach(label, policy, augment)?.into())
        })
        .await
    }

    async fn add_teach_views(
        &self,
        request: Request<pb::TeachViewsRequest>,
    ) -> Result<Response<pb::TeachStatus>, Status> {
        let engine = acting(&self.engine, &request, "AddTeachViews")?;
        observed("AddTeachViews", async move {
            let request = request.into_inner();
            let views = convert::teach_views(request.crops, request.viewpoints)?;
            let wait = !request.no_wait;
            Ok(engine
                .add_teach_views(&request.id, views, wait)
                .await?
                .into())
        })
        .await
    }

    async fn get_teach(
        &self,
        request: Request<pb::TeachRef>,
    ) -> Result<Response<pb::TeachStatus>, Status> {
        let engine = acting(&self.engine, &request, "GetTeach")?;
        observed("GetTeach", async move {
            Ok(engine.teach_status(&request.into_inner().id)?.into())
        })
        .await
    }

    async fn commit_teach(
        &self,
        request: Request<pb::TeachRef>,
    ) -> Result<Response<pb::TeachCommitted>, Status> {
        let engine = acting(&self.engine, &request, "CommitTeach")?;
        observed("CommitTeach", async move {
            Ok(engine.commit_teach(&request.into_inner().id).await?.into())
        })
        .await
    }

    async fn abort_teach(
        &self,
        request: Request<pb::TeachRef>,
    ) -> Result<Response<pb::TeachStatus>, Status> {
        let engine = acting(&self.engine, &request, "AbortTeach")?;
        observed("AbortTeach", async move {
            Ok(engine.abort_teach(&request.into_inner().id)?.into())
        })
        .await
    }

    type WatchTeachStream =
        std::pin::Pin<Box<dyn futures::Stream<Item = Result<pb::TeachStatus, Status>> + Send>>;

    async fn watch_teach(
        &self,
        request: Request<pb::TeachRef>,
    ) -> Result<Response<Self::WatchTeachStream>, Status> {
        let engine = acting(&self.engine, &request, "WatchTeach")?;
        let id = request.into_inner().id;
        // A session's augmentation is fixed when it opens; progress updates carry only the report.
        let augment = engine.teach_status(&id).map_err(|e| status_of(&e))?.augment;
        let mut progress = engine.watch_teach(&id).map_err(|e| status_of(&e))?;
        let stream = async_stream::stream! {
            loop {
                let report = progress.borrow_and_update().clone();
                let finished = !matches!(report.state, SessionState::Capturing | SessionState::Training);
                yield Ok(convert::teach_progress(&id, &augment, report));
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
        let engine = acting(&self.engine, &request, "ListUnknowns")?;
        observed("ListUnknowns", async move {
            let request = request.into_inner();
            let limit = convert::nonzero(request.limit);
            let before = (request.before > 0).then_some(request.before);
            Ok(blocking(move || engine.list_unknowns(limit, before))
                .await?
                .into())
        })
        .await
    }

    async fn get_unknown(
        &self,
        request: Request<pb::UnknownRef>,
    ) -> Result<Response<pb::Unknown>, Status> {
        let engine = acting(&self.engine, &request, "GetUnknown")?;
        observed("GetUnknown", async move {
            let id = request.into_inner().id;
            Ok(blocking(move || engine.unknown(id)).await?.into())
        })
        .await
    }

    async fn get_unknown_crop(
        &self,
        request: Request<pb::UnknownRef>,
    ) -> Result<Response<pb::UnknownCrop>, Status> {
        let engine = acting(&self.engine, &request, "GetUnknownCrop")?;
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
        let engine = acting(&self.engine, &request, "LabelUnknown")?;
        observed("LabelUnknown", async move {
            let request = request.into_inner();
            let label = convert::label(request.label, "label")?;
            Ok(engine.label_unknown(request.id, label).await?.into())
        })
        .await
    }

    async fn dismiss_unknown(
        &self,
        request: Request<pb::UnknownRef>,
    ) -> Result<Response<pb::Unknown>, Status> {
        let engine = acting(&self.engine, &request, "DismissUnknown")?;
        observed("DismissUnknown", async move {
            let id = request.into_inner().id;
            Ok(blocking(move || engine.dismiss_unknown(id)).await?.into())
        })
        .await
    }

    async fn fit_calibration(
        &self,
        request: Request<pb::FitCalibrationRequest>,
    ) -> Result<Response<pb::CalibrationFit>, Status> {
        let engine = acting(&self.engine, &request, "FitCalibration")?;
        observed("FitCalibration", async move {
            Ok(engine.fit_calibration().await?.into())
        })
        .await
    }
}
