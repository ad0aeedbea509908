//! Teaching sessions (`/v1/teach`): a label taught from as few captured views as it needs.

use super::responses::{
    InferenceQueueOrSessionMemoryFull, LearnerQueueFull, ModelFailure, NoOpenSession, NotJson,
    NotReadyOrShuttingDown, PayloadTooLarge, ShuttingDown, StorageFailure, UnsupportedMediaType,
};
use super::wire::body::{form_viewpoints, JsonOrForm};
use super::wire::teaching::{
    OpenTeachRequest, TeachCommitted, TeachList, TeachStatus, TeachViewsForm, TeachViewsQuery,
    TeachViewsRequest,
};
use crate::api::auth::Acting;
use crate::api::blocking;
use crate::api::error::{ApiError, ApiJson, ApiPath as Path, ApiQuery, ApiResult, ErrorBody};
use crate::api::shared::with_viewpoints;
use crate::error::Error;

/// Open a teaching session for one label.
#[utoipa::path(post, path = "/v1/teach", tag = "teaching", operation_id = "openTeach",
    request_body(content = OpenTeachRequest, content_type = "application/json"),
    responses(
        (status = 200, description = "The new session", body = TeachStatus),
        (status = 400, description = "`invalid_label` or `invalid_request` (bad JSON, policy or augmentation)", body = ErrorBody),
        PayloadTooLarge,
        NotJson,
        (status = 429, description = "`overloaded`: too many open sessions; `session_memory_exhausted` (with `Retry-After`): open sessions hold all the memory they may", body = ErrorBody),
        StorageFailure,
    ))]
pub(super) async fn open_teach(
    Acting(engine): Acting,
    ApiJson(request): ApiJson<OpenTeachRequest>,
) -> ApiResult<TeachStatus> {
    Ok(ApiJson(
        engine
            .open_teach(
                request.label.to_label()?,
                request.policy.map(Into::into),
                request.augment.map(Into::into),
            )?
            .into(),
    ))
}

/// Open teaching sessions with their captured and selected views and curve, for watching them live.
#[utoipa::path(get, path = "/v1/teach", tag = "teaching", operation_id = "listTeach",
    responses(
        (status = 200, description = "Open sessions, least recently used first", body = TeachList),
    ))]
pub(super) async fn list_teaching(Acting(engine): Acting) -> ApiResult<TeachList> {
    let sessions = blocking(move || Ok(engine.list_teaching())).await?;
    Ok(ApiJson(sessions.into()))
}

/// The session's state, learning curve and whether to capture more.
#[utoipa::path(get, path = "/v1/teach/{id}", tag = "teaching", operation_id = "getTeach",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "Status", body = TeachStatus),
        NoOpenSession,
    ))]
pub(super) async fn teach_status(
    Acting(engine): Acting,
    Path(id): Path<String>,
) -> ApiResult<TeachStatus> {
    Ok(ApiJson(engine.teach_status(&id)?.into()))
}

/// Abort the session: nothing is learned or kept.
#[utoipa::path(delete, path = "/v1/teach/{id}", tag = "teaching", operation_id = "abortTeach",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "The final status", body = TeachStatus),
        NoOpenSession,
        (status = 409, description = "`conflict`: the session is already closed", body = ErrorBody),
    ))]
pub(super) async fn abort_teach(
    Acting(engine): Acting,
    Path(id): Path<String>,
) -> ApiResult<TeachStatus> {
    Ok(ApiJson(engine.abort_teach(&id)?.into()))
}

/// Offer captured views (one at a time, as the robot captures them). The answer is the state after the
/// session processed them: whether to capture more, and where.
#[utoipa::path(post, path = "/v1/teach/{id}/views", tag = "teaching", operation_id = "addTeachViews",
    params(
        ("id" = String, Path, description = "Session id from `POST /v1/teach`"),
        TeachViewsQuery,
    ),
    request_body(content(
        (TeachViewsRequest = "application/json"),
        (TeachViewsForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "Status after the views", body = TeachStatus),
        (status = 400, description = "`invalid_image` or `invalid_request` (bad body, query or viewpoints)", body = ErrorBody),
        NoOpenSession,
        (status = 409, description = "`conflict`: the session is closed", body = ErrorBody),
        (status = 413, description = "`payload_too_large`: body too large, too many views in one session, or more than the whole session memory budget", body = ErrorBody),
        UnsupportedMediaType,
        InferenceQueueOrSessionMemoryFull,
        NotReadyOrShuttingDown,
        ModelFailure,
    ))]
pub(super) async fn add_teach_views(
    Acting(engine): Acting,
    Path(id): Path<String>,
    // Judged once the body is read: refused before, the upload would be cut off mid-way.
    query: Result<ApiQuery<TeachViewsQuery>, ApiError>,
    body: JsonOrForm<TeachViewsRequest>,
) -> ApiResult<TeachStatus> {
    let ApiQuery(query) = query?;
    let wait = query.wait.unwrap_or(true);
    let views = match body {
        JsonOrForm::Json(json) => {
            let crops = json
                .crops
                .iter()
                .map(|c| c.to_input())
                .collect::<Result<Vec<_>, Error>>()?;
            with_viewpoints(crops, json.viewpoints.into_iter().map(Into::into).collect())?
        }
        JsonOrForm::Form(form) => {
            let viewpoints = form_viewpoints(&form)?;
            with_viewpoints(form.crops, viewpoints)?
        }
    };
    Ok(ApiJson(
        engine.add_teach_views(&id, views, wait).await?.into(),
    ))
}

/// Learn the selected views into the live network and keep them (and only them).
#[utoipa::path(post, path = "/v1/teach/{id}/commit", tag = "teaching", operation_id = "commitTeach",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "What was stored and discarded", body = TeachCommitted),
        NoOpenSession,
        (status = 409, description = "`conflict`: closed, without views, or still processing", body = ErrorBody),
        LearnerQueueFull,
        ShuttingDown,
        StorageFailure,
    ))]
pub(super) async fn commit_teach(
    Acting(engine): Acting,
    Path(id): Path<String>,
) -> ApiResult<TeachCommitted> {
    Ok(ApiJson(engine.commit_teach(&id).await?.into()))
}
