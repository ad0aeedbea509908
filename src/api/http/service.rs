//! The service itself: liveness, readiness, metrics, this document, the caller, and the event stream.

use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::wire::service::{Health, Readiness, WhoAmI};
use super::wire::stats::ChangeMarks;
use crate::api::auth::Acting;
use crate::api::error::{ApiJson, ApiResult};
use crate::engine::Engine;

/// Process liveness.
#[utoipa::path(get, path = "/healthz", tag = "service", operation_id = "healthz",
    responses((status = 200, description = "The process is alive", body = Health)))]
pub(super) async fn healthz() -> ApiJson<Health> {
    ApiJson(Health { status: "ok" })
}

/// Readiness: the feature model and the learner running, the store taking writes.
#[utoipa::path(get, path = "/readyz", tag = "service", operation_id = "readyz",
    responses(
        (status = 200, description = "Ready to serve", body = Readiness),
        (status = 503, description = "Not ready: starting, or the feature model, the learner or the store is unusable (`reason` says which)", body = Readiness),
    ))]
pub(super) async fn readyz(State(engine): State<Engine>) -> Response {
    let readiness = tokio::task::spawn_blocking(move || engine.readiness()).await;
    match readiness.unwrap_or_else(|_| Err("the readiness check failed".into())) {
        Ok(()) => ApiJson(Readiness {
            status: "ready",
            reason: None,
        })
        .into_response(),
        Err(reason) => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(Readiness {
                status: "not_ready",
                reason: Some(reason),
            }),
        )
            .into_response(),
    }
}

/// Prometheus metrics.
#[utoipa::path(get, path = "/metrics", tag = "service", operation_id = "metrics",
    responses((status = 200, description = "Prometheus text exposition format 0.0.4",
        content_type = "text/plain", body = String)))]
pub(super) async fn metrics_text(State(engine): State<Engine>) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        crate::api::metrics::render(&engine),
    )
        .into_response()
}

/// This document.
#[utoipa::path(get, path = "/openapi.json", tag = "service", operation_id = "openapi",
    responses((status = 200, description = "The OpenAPI description of this API", body = Object)))]
pub(super) async fn openapi_document() -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        super::document_json(),
    )
        .into_response()
}

/// Who the key belongs to and what it may do; the console asks before it shows a page.
#[utoipa::path(get, path = "/v1/whoami", tag = "service", operation_id = "whoAmI",
    responses(
        (status = 200, description = "The caller", body = WhoAmI),
    ))]
pub(super) async fn whoami(
    State(engine): State<Engine>,
    axum::Extension(caller): axum::Extension<crate::access::Caller>,
) -> ApiResult<WhoAmI> {
    let may = crate::access::Operation::ALL
        .into_iter()
        .filter(|op| caller.role.may(*op))
        .filter(|op| !matches!(op.minimum(), crate::access::Minimum::Public))
        .map(|op| op.name())
        .collect();
    Ok(ApiJson(WhoAmI {
        actor: caller.actor.clone(),
        role: caller.role.name(),
        authenticated: engine.gate().enforced(),
        may,
    }))
}

/// A stream of server-sent events: `change` (the change marks, at connect and whenever they move) and, for
/// callers allowed statistics, `stats` (the `/v1/stats` report, at most every 5 s while things change, every
/// 30 s otherwise). It ends when the server shuts down; clients reconnect.
#[utoipa::path(get, path = "/v1/events", tag = "service", operation_id = "streamEvents",
    responses(
        (status = 200, description = "`text/event-stream` of `change` events (data: ChangeMarks) and `stats` events (data: StatsReport)",
            content_type = "text/event-stream", body = ChangeMarks),
    ))]
pub(super) async fn events(
    Acting(engine): Acting,
    axum::Extension(caller): axum::Extension<crate::access::Caller>,
    closing: Option<axum::Extension<super::events::Closing>>,
) -> Response {
    super::events::stream(engine, &caller, closing.map(|c| c.0)).into_response()
}
