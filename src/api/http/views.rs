//! The representative view store: the views of a category or an instance, and their thumbnails.

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};

use super::params::numeric_id;
use super::responses::{IdNotANumber, StorageFailure};
use super::wire::views::{Png, ViewList};
use crate::api::blocking;
use crate::api::error::{ApiError, ApiJson, ApiPath as Path, ApiResult, ErrorBody};
use crate::engine::Engine;

/// Stored views of a category, each with its thumbnail's address.
#[utoipa::path(get, path = "/v1/classes/{category}/views", tag = "views", operation_id = "categoryViews",
    params(("category" = String, Path, description = "The category")),
    responses(
        (status = 200, description = "The views", body = ViewList),
        (status = 404, description = "`not_found`: no stored view of this category", body = ErrorBody),
        StorageFailure,
    ))]
pub(super) async fn category_views(
    State(engine): State<Engine>,
    Path(category): Path<String>,
) -> ApiResult<ViewList> {
    let views = blocking(move || engine.list_views(&category, None)).await?;
    Ok(ApiJson(views.into()))
}

/// Stored views of one instance, each with its thumbnail's address.
#[utoipa::path(get, path = "/v1/classes/{category}/{instance}/views", tag = "views", operation_id = "instanceViews",
    params(
        ("category" = String, Path, description = "The instance's category"),
        ("instance" = String, Path, description = "The instance"),
    ),
    responses(
        (status = 200, description = "The views", body = ViewList),
        (status = 404, description = "`not_found`: no stored view of this instance", body = ErrorBody),
        StorageFailure,
    ))]
pub(super) async fn instance_views(
    State(engine): State<Engine>,
    Path((category, instance)): Path<(String, String)>,
) -> ApiResult<ViewList> {
    let views = blocking(move || engine.list_views(&category, Some(&instance))).await?;
    Ok(ApiJson(views.into()))
}

/// PNG thumbnail of a stored view.
#[utoipa::path(get, path = "/v1/views/{id}/thumbnail", tag = "views", operation_id = "viewThumbnail",
    params(("id" = u64, Path, description = "View id, as in a view list or a learn result")),
    responses(
        (status = 200, description = "The thumbnail", content_type = "image/png", body = Png),
        IdNotANumber,
        (status = 404, description = "`not_found`: no stored view with this id", body = ErrorBody),
        StorageFailure,
    ))]
pub(super) async fn view_thumbnail(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let id = numeric_id("a view", &id)?;
    let png = blocking(move || engine.view_thumbnail(id)).await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}
