//! How an [`Error`] leaves over HTTP: a status chosen by its kind and the body
//! `{"error": {"code", "message"}}` with its stable code; and the JSON extractor whose rejections speak the
//! same format.

use axum::extract::rejection::JsonRejection;
use axum::extract::FromRequest;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

use crate::error::Error;

/// An engine error on its way to the wire.
pub struct ApiError(pub Error);

impl From<Error> for ApiError {
    fn from(e: Error) -> Self {
        ApiError(e)
    }
}

pub fn status_of(error: &Error) -> StatusCode {
    match error {
        Error::InvalidImage(_)
        | Error::InvalidRequest(_)
        | Error::InvalidLabel(_)
        | Error::InvalidVector(_) => StatusCode::BAD_REQUEST,
        Error::NotFound(_) | Error::UnknownNotFound(_) => StatusCode::NOT_FOUND,
        Error::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
        Error::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
        Error::Overloaded(_) | Error::RateLimited { .. } => StatusCode::TOO_MANY_REQUESTS,
        Error::Unauthenticated(_) => StatusCode::UNAUTHORIZED,
        Error::Forbidden(_) => StatusCode::FORBIDDEN,
        Error::Conflict(_) | Error::ModelMismatch { .. } => StatusCode::CONFLICT,
        Error::NotReady(_) | Error::ShuttingDown => StatusCode::SERVICE_UNAVAILABLE,
        Error::Model(_)
        | Error::Storage(_)
        | Error::StoreTooNew { .. }
        | Error::Config(_)
        | Error::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

/// Every failure's body.
#[derive(Serialize, utoipa::ToSchema)]
#[schema(as = Error)]
pub struct ErrorBody<'a> {
    pub error: ErrorDetail<'a>,
}

#[derive(Serialize, utoipa::ToSchema)]
pub struct ErrorDetail<'a> {
    /// Stable machine-readable code, e.g. `invalid_image`, `not_found`, `overloaded`.
    pub code: &'a str,
    /// What went wrong, for people.
    pub message: String,
}

/// The error body with `status`, for failures that arise in the router rather than the engine.
pub fn error_response(status: StatusCode, code: &str, message: String) -> Response {
    let body = ErrorBody {
        error: ErrorDetail { code, message },
    };
    (status, Json(body)).into_response()
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = status_of(&self.0);
        if status.is_server_error() {
            tracing::error!(code = self.0.code(), error = %self.0, "request failed");
        }
        let mut response = error_response(status, self.0.code(), self.0.to_string());
        let headers = response.headers_mut();
        if let Some(secs) = self.0.retry_after_secs() {
            headers.insert(axum::http::header::RETRY_AFTER, secs.into());
        }
        if matches!(self.0, Error::Unauthenticated(_)) {
            headers.insert(
                axum::http::header::WWW_AUTHENTICATE,
                axum::http::HeaderValue::from_static("Bearer realm=\"lore\""),
            );
        }
        response
    }
}

impl From<JsonRejection> for ApiError {
    fn from(rejection: JsonRejection) -> Self {
        let message = rejection.body_text();
        ApiError(match rejection.status() {
            StatusCode::PAYLOAD_TOO_LARGE => Error::PayloadTooLarge(message),
            StatusCode::UNSUPPORTED_MEDIA_TYPE => Error::UnsupportedMediaType(message),
            _ => Error::InvalidRequest(message),
        })
    }
}

/// `axum::Json` whose rejections speak our error format.
#[derive(FromRequest)]
#[from_request(via(axum::Json), rejection(ApiError))]
pub struct ApiJson<T>(pub T);

impl<T: Serialize> IntoResponse for ApiJson<T> {
    fn into_response(self) -> Response {
        Json(self.0).into_response()
    }
}

pub type ApiResult<T> = Result<ApiJson<T>, ApiError>;
