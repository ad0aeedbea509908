//! How an [`Error`] leaves over HTTP: a status chosen by its kind and the body
//! `{"error": {"code", "message"}}` with its stable code; and the JSON, path and query extractors whose
//! rejections speak the same format.

use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, JsonRejection, PathRejection, QueryRejection};
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::de::DeserializeOwned;
use serde::Serialize;

use super::shared::public_message;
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
        | Error::InvalidFrame { .. }
        | Error::InvalidRequest(_)
        | Error::InvalidLabel(_)
        | Error::InvalidVector(_) => StatusCode::BAD_REQUEST,
        Error::NotFound(_) | Error::UnknownNotFound(_) => StatusCode::NOT_FOUND,
        Error::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
        Error::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
        Error::Overloaded(_) | Error::RateLimited { .. } | Error::SessionMemoryExhausted { .. } => {
            StatusCode::TOO_MANY_REQUESTS
        }
        Error::Unauthenticated(_) => StatusCode::UNAUTHORIZED,
        Error::Forbidden(_) => StatusCode::FORBIDDEN,
        Error::Conflict(_)
        | Error::ModelMismatch { .. }
        | Error::ReadOnlyReplica { .. }
        | Error::FencedWriter(_) => StatusCode::CONFLICT,
        Error::NotReady(_) | Error::ShuttingDown | Error::FleetUnconfirmed(_) => {
            StatusCode::SERVICE_UNAVAILABLE
        }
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
        error: ErrorDetail {
            code,
            message: public_message(&message),
        },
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

impl From<BytesRejection> for ApiError {
    fn from(rejection: BytesRejection) -> Self {
        let message = rejection.body_text();
        ApiError(if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
            Error::PayloadTooLarge(message)
        } else {
            Error::InvalidRequest(message)
        })
    }
}

impl From<PathRejection> for ApiError {
    fn from(rejection: PathRejection) -> Self {
        use axum::extract::path::ErrorKind;
        ApiError(match rejection {
            PathRejection::FailedToDeserializePathParams(e) => {
                Error::InvalidRequest(match e.into_kind() {
                    ErrorKind::InvalidUtf8InPathParam { key } => {
                        format!("path parameter `{key}` is not valid UTF-8")
                    }
                    ErrorKind::ParseErrorAtKey { key, value, .. } => {
                        format!("path parameter `{key}` is malformed: `{value}`")
                    }
                    ErrorKind::ParseErrorAtIndex { index, value, .. } => {
                        format!("path parameter {index} is malformed: `{value}`")
                    }
                    ErrorKind::ParseError { value, .. } => {
                        format!("malformed path parameter `{value}`")
                    }
                    _ => "malformed path".to_owned(),
                })
            }
            // The route and its extractor disagree: ours to fix, not the client's.
            other => Error::Internal(other.body_text()),
        })
    }
}

impl From<QueryRejection> for ApiError {
    fn from(rejection: QueryRejection) -> Self {
        let detail = rejection.body_text();
        let detail = detail
            .strip_prefix("Failed to deserialize query string: ")
            .unwrap_or(&detail);
        ApiError(Error::InvalidRequest(format!("bad query: {detail}")))
    }
}

/// `axum::extract::Path` whose rejections speak our error format.
pub struct ApiPath<T>(pub T);

impl<S, T> FromRequestParts<S> for ApiPath<T>
where
    S: Send + Sync,
    T: DeserializeOwned + Send,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        let axum::extract::Path(value) =
            axum::extract::Path::<T>::from_request_parts(parts, state).await?;
        Ok(ApiPath(value))
    }
}

/// `axum::extract::Query` whose rejections speak our error format.
pub struct ApiQuery<T>(pub T);

impl<S, T> FromRequestParts<S> for ApiQuery<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        let axum::extract::Query(value) =
            axum::extract::Query::<T>::from_request_parts(parts, state).await?;
        Ok(ApiQuery(value))
    }
}

/// A JSON object body (`axum::Json` would also take an array of a struct's fields) whose rejections
/// speak our error format.
pub struct ApiJson<T>(pub T);

impl<S, T> FromRequest<S> for ApiJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request(request: Request, state: &S) -> Result<Self, ApiError> {
        if !json_content_type(request.headers()) {
            return Err(ApiError(Error::UnsupportedMediaType(
                "expected a request with `Content-Type: application/json`".into(),
            )));
        }
        let bytes = Bytes::from_request(request, state).await?;
        if bytes.iter().find(|b| !b.is_ascii_whitespace()) != Some(&b'{') {
            return Err(ApiError(Error::InvalidRequest(
                "the body must be a JSON object".into(),
            )));
        }
        let Json(value) = Json::<T>::from_bytes(&bytes)?;
        Ok(ApiJson(value))
    }
}

/// `application/json` or any `application/…+json`, as `axum::Json` accepts.
fn json_content_type(headers: &HeaderMap) -> bool {
    let Some(value) = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
    else {
        return false;
    };
    let essence = value
        .split(';')
        .next()
        .unwrap_or_default()
        .trim()
        .to_ascii_lowercase();
    essence == "application/json"
        || (essence.starts_with("application/") && essence.ends_with("+json"))
}

impl<T: Serialize> IntoResponse for ApiJson<T> {
    fn into_response(self) -> Response {
        Json(self.0).into_response()
    }
}

pub type ApiResult<T> = Result<ApiJson<T>, ApiError>;
