//! The unknown queue (`/v1/unknowns`): crops the learner called unknown, waiting for a tutor.

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};

use super::params::{int64_id, numeric_id};
use super::responses::{
    IdNotANumber, LearnerQueueFull, NotJson, PayloadTooLarge, ShuttingDown, StorageFailure,
    UnknownNotFound,
};
use super::wire::body::LabelRequest;
use super::wire::unknowns::{LabelledUnknown, Unknown, UnknownPage, UnknownsQuery};
use super::wire::views::Png;
use crate::api::auth::Acting;
use crate::api::blocking;
use crate::api::error::{ApiError, ApiJson, ApiPath as Path, ApiQuery, ApiResult, ErrorBody};
use crate::engine::Engine;
use crate::error::Error;

fn unknown_id(text: &str) -> Result<u64, Error> {
    numeric_id("an unknown", text)
}

/// The unknown queue, newest first: crops the learner called unknown, waiting for a tutor.
#[utoipa::path(get, path = "/v1/unknowns", tag = "unknowns", operation_id = "listUnknowns",
    params(UnknownsQuery),
    responses(
        (status = 200, description = "One page", body = UnknownPage),
        (status = 400, description = "`invalid_request`: bad `limit`, `before` or an unknown parameter", body = ErrorBody),
        StorageFailure,
    ))]
pub(super) async fn list_unknowns(
    State(engine): State<Engine>,
    ApiQuery(query): ApiQuery<UnknownsQuery>,
) -> ApiResult<UnknownPage> {
    // Out of range either way: the engine names the range.
    let limit = query
        .limit
        .map(|l| usize::try_from(l).unwrap_or(usize::MAX));
    let before = int64_id("before", query.before)?;
    let page = blocking(move || engine.list_unknowns(limit, before)).await?;
    Ok(ApiJson(page.into()))
}

/// One queued unknown: when, where from, what the learner answered.
#[utoipa::path(get, path = "/v1/unknowns/{id}", tag = "unknowns", operation_id = "getUnknown",
    params(("id" = u64, Path, description = "Unknown id")),
    responses(
        (status = 200, description = "The entry", body = Unknown),
        IdNotANumber,
        UnknownNotFound,
        StorageFailure,
    ))]
pub(super) async fn get_unknown(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> ApiResult<Unknown> {
    let id = unknown_id(&id)?;
    Ok(ApiJson(blocking(move || engine.unknown(id)).await?.into()))
}

/// Dismiss a queued unknown without learning it.
#[utoipa::path(delete, path = "/v1/unknowns/{id}", tag = "unknowns", operation_id = "dismissUnknown",
    params(("id" = u64, Path, description = "Unknown id")),
    responses(
        (status = 200, description = "The dismissed entry", body = Unknown),
        IdNotANumber,
        UnknownNotFound,
        StorageFailure,
    ))]
pub(super) async fn dismiss_unknown(
    Acting(engine): Acting,
    Path(id): Path<String>,
) -> ApiResult<Unknown> {
    let id = unknown_id(&id)?;
    Ok(ApiJson(
        blocking(move || engine.dismiss_unknown(id)).await?.into(),
    ))
}

/// PNG thumbnail of the queued crop.
#[utoipa::path(get, path = "/v1/unknowns/{id}/crop", tag = "unknowns", operation_id = "getUnknownCrop",
    params(("id" = u64, Path, description = "Unknown id")),
    responses(
        (status = 200, description = "The crop", content_type = "image/png", body = Png),
        IdNotANumber,
        UnknownNotFound,
        StorageFailure,
    ))]
pub(super) async fn unknown_crop(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let id = unknown_id(&id)?;
    let png = blocking(move || engine.unknown_crop_png(id)).await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

/// Learn the queued crop under a label (exactly once) and remove it from the queue; counted as a
/// correction.
#[utoipa::path(post, path = "/v1/unknowns/{id}/label", tag = "unknowns", operation_id = "labelUnknown",
    params(("id" = u64, Path, description = "Unknown id")),
    request_body(content = LabelRequest, content_type = "application/json"),
    responses(
        (status = 200, description = "Learned", body = LabelledUnknown),
        (status = 400, description = "`invalid_label` or `invalid_request` (bad id or JSON)", body = ErrorBody),
        UnknownNotFound,
        PayloadTooLarge,
        NotJson,
        LearnerQueueFull,
        ShuttingDown,
        StorageFailure,
    ))]
pub(super) async fn label_unknown(
    Acting(engine): Acting,
    Path(id): Path<String>,
    ApiJson(label): ApiJson<LabelRequest>,
) -> ApiResult<LabelledUnknown> {
    let id = unknown_id(&id)?;
    Ok(ApiJson(
        engine.label_unknown(id, label.to_label()?).await?.into(),
    ))
}
