//! Multi-view observation sessions (`/v1/observe`).

use axum::http::StatusCode;

use super::responses::{
    InferenceQueueOrSessionMemoryFull, ModelFailure, NoOpenSession, NotReadyOrShuttingDown,
    PayloadTooLarge, UnsupportedMediaType,
};
use super::wire::body::{form_viewpoint, optional_json, JsonOrForm};
use super::wire::observation::{
    BeliefReport, ObservationClosed, ObservationList, ObservationOpened, ObservationStep,
    ObserveViewForm, ObserveViewRequest, OpenObservationRequest,
};
use crate::api::auth::Acting;
use crate::api::blocking;
use crate::api::error::{ApiJson, ApiPath as Path, ApiResult, ErrorBody};
use crate::error::Error;

/// Open a multi-view observation session. The body is optional: empty means the default policy.
#[utoipa::path(post, path = "/v1/observe", tag = "observation", operation_id = "openObservation",
    request_body(content = Option<OpenObservationRequest>, content_type = "application/json"),
    responses(
        (status = 200, description = "Session id and policy", body = ObservationOpened),
        (status = 400, description = "`invalid_request`: bad JSON or policy", body = ErrorBody),
        PayloadTooLarge,
        (status = 429, description = "`overloaded`: too many open sessions", body = ErrorBody),
    ))]
pub(super) async fn open_observation(
    Acting(engine): Acting,
    body: Result<axum::body::Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<ObservationOpened> {
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            Error::PayloadTooLarge(e.body_text())
        } else {
            Error::InvalidRequest(e.body_text())
        }
    })?;
    let request: OpenObservationRequest = optional_json(&body)?;
    Ok(ApiJson(
        engine
            .open_observation(request.policy.map(Into::into))?
            .into(),
    ))
}

/// Open observation sessions with their fused belief and advised next view (a robot sees its own).
#[utoipa::path(get, path = "/v1/observe", tag = "observation", operation_id = "listObservations",
    responses(
        (status = 200, description = "Open sessions, least recently used first", body = ObservationList),
    ))]
pub(super) async fn list_observations(Acting(engine): Acting) -> ApiResult<ObservationList> {
    let sessions = blocking(move || Ok(engine.list_observations())).await?;
    Ok(ApiJson(sessions.into()))
}

/// The session's current belief.
#[utoipa::path(get, path = "/v1/observe/{id}", tag = "observation", operation_id = "getObservation",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "The fused belief", body = BeliefReport),
        NoOpenSession,
    ))]
pub(super) async fn get_observation(
    Acting(engine): Acting,
    Path(id): Path<String>,
) -> ApiResult<BeliefReport> {
    Ok(ApiJson(engine.observation(&id)?.into()))
}

/// Close the session; one that ends unsure queues its most informative view (`unknown_id`).
#[utoipa::path(delete, path = "/v1/observe/{id}", tag = "observation", operation_id = "closeObservation",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "The final belief", body = ObservationClosed),
        NoOpenSession,
    ))]
pub(super) async fn close_observation(
    Acting(engine): Acting,
    Path(id): Path<String>,
) -> ApiResult<ObservationClosed> {
    Ok(ApiJson(engine.close_observation(&id)?.into()))
}

/// Add a view (optionally with its viewpoint) and get the fused belief.
#[utoipa::path(post, path = "/v1/observe/{id}/views", tag = "observation", operation_id = "observeView",
    params(("id" = String, Path, description = "Session id from `POST /v1/observe`")),
    request_body(content(
        (ObserveViewRequest = "application/json"),
        (ObserveViewForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "Fused belief after this view", body = ObservationStep),
        (status = 400, description = "`invalid_image` or `invalid_request` (bad body or viewpoint)", body = ErrorBody),
        NoOpenSession,
        PayloadTooLarge,
        UnsupportedMediaType,
        InferenceQueueOrSessionMemoryFull,
        NotReadyOrShuttingDown,
        ModelFailure,
    ))]
pub(super) async fn observe_view(
    Acting(engine): Acting,
    Path(id): Path<String>,
    body: JsonOrForm<ObserveViewRequest>,
) -> ApiResult<ObservationStep> {
    let (crop, viewpoint) = match body {
        JsonOrForm::Json(json) => (json.crop.to_input()?, json.viewpoint.map(Into::into)),
        JsonOrForm::Form(form) => {
            let viewpoint = form_viewpoint(&form)?;
            (form.single_crop()?.0, viewpoint)
        }
    };
    Ok(ApiJson(
        engine.observe_view(&id, &crop, viewpoint).await?.into(),
    ))
}
