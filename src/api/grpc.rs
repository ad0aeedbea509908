//! gRPC front-end (tonic), generated from `proto/lore/v1/lore.proto`. Like the HTTP front-end it only converts
//! messages and errors; the engine does the work.

use std::future::Future;
use std::time::Instant;

use tonic::{Request, Response, Status};

use super::blocking;
use super::metrics::metrics;
use crate::engine::{ClassInfo, Engine, StatsReport};
use crate::error::Error;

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
        Error::NotFound(_) => tonic::Code::NotFound,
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
    metrics().observe_grpc(rpc, code, started.elapsed());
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
}

fn stats_to_pb(s: StatsReport) -> pb::Stats {
    pb::Stats {
        classes: s.classes,
        nodes: s.nodes,
        edges: s.edges,
        stored_views: s.stored_views,
        bytes_on_disk: s.bytes_on_disk,
        schema_version: s.schema_version,
        uptime_seconds: s.uptime_seconds,
        model_id: s.model_id,
        ..Default::default()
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
