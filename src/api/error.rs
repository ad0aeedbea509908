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

/// Characters of client input a message echoes at most.
const ECHO_CHARS: usize = 64;

/// Client input as a message may echo it: at most [`ECHO_CHARS`] characters, then `…`, with control and
/// other invisible characters escaped, so a message stays short and prints as what it is.
pub fn quote(text: &str) -> String {
    let mut quoted: String = text
        .chars()
        .take(ECHO_CHARS)
        .flat_map(char::escape_debug)
        .collect();
    if text.chars().nth(ECHO_CHARS).is_some() {
        quoted.push('…');
    }
    quoted
}

/// A message fit for the wire: every backquoted or double-quoted part (where messages, ours and the
/// deserialiser's, echo input) shortened by [`quote`], and the deserialiser's Rust type names replaced by
/// what they mean in JSON.
pub fn public_message(message: &str) -> String {
    let mut out = String::with_capacity(message.len().min(512));
    let mut rest = message;
    while let Some(start) = rest.find(['`', '"']) {
        let delimiter = &rest[start..start + 1];
        let Some(length) = rest[start + 1..].find(delimiter) else {
            break;
        };
        out.push_str(&plain_words(&rest[..start]));
        let inner = &rest[start + 1..start + 1 + length];
        out.push_str(delimiter);
        if inner.chars().nth(ECHO_CHARS).is_some() || inner.chars().any(char::is_control) {
            out.push_str(&quote(inner));
        } else {
            out.push_str(inner);
        }
        out.push_str(delimiter);
        rest = &rest[start + 2 + length..];
    }
    let tail: String = rest.chars().take(4 * ECHO_CHARS).collect();
    out.push_str(&plain_words(&tail));
    if rest.chars().nth(4 * ECHO_CHARS).is_some() {
        out.push('…');
    }
    out
}

/// serde names the Rust type it expected ("expected usize", "expected struct LabelJson"); clients know
/// JSON types.
fn plain_words(text: &str) -> String {
    let words: Vec<&str> = text.split(' ').collect();
    let mut out: Vec<String> = Vec::with_capacity(words.len());
    let mut i = 0;
    while i < words.len() {
        let (bare, trailing) = split_punctuation(words[i]);
        let named_type = matches!(bare, "struct" | "enum")
            && trailing.is_empty()
            && words.get(i + 1).is_some_and(|w| is_type_name(w));
        if named_type {
            let (_, after) = split_punctuation(words[i + 1]);
            let meaning = if bare == "enum" {
                "a documented value"
            } else {
                "an object"
            };
            out.push(format!("{meaning}{after}"));
            i += 2;
            continue;
        }
        let meaning = match bare {
            "usize" | "u64" | "u32" | "u16" | "u8" => Some("a non-negative integer"),
            "isize" | "i64" | "i32" | "i16" | "i8" => Some("an integer"),
            "f64" | "f32" => Some("a number"),
            "bool" => Some("a boolean"),
            _ => None,
        };
        out.push(match meaning {
            Some(meaning) => format!("{meaning}{trailing}"),
            // Unquoted input too: the deserialiser prefixes the path to the field it failed at.
            None if words[i].chars().nth(ECHO_CHARS).is_some() => quote(words[i]),
            None => words[i].to_owned(),
        });
        i += 1;
    }
    out.join(" ")
}

fn split_punctuation(word: &str) -> (&str, &str) {
    let end = word.trim_end_matches([',', '.', ';', ':', ')']).len();
    word.split_at(end)
}

fn is_type_name(word: &str) -> bool {
    let (bare, _) = split_punctuation(word);
    bare.starts_with(|c: char| c.is_ascii_uppercase())
        && bare.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_json_types_and_echo_little_input() {
        assert_eq!(
            public_message("invalid type: integer `-3`, expected usize at line 1 column 20"),
            "invalid type: integer `-3`, expected a non-negative integer at line 1 column 20"
        );
        assert_eq!(
            public_message("label: invalid type: sequence, expected struct LabelJson"),
            "label: invalid type: sequence, expected an object"
        );
        assert_eq!(
            public_message("expected enum Selection, or f32."),
            "expected a documented value, or a number."
        );
        let long = "x".repeat(500);
        for message in [
            format!("unknown field `{long}`, expected `label`"),
            format!("{long}: unknown field"),
            format!("no route for GET /{long}"),
        ] {
            let public = public_message(&message);
            assert!(!public.contains(&"x".repeat(65)), "{public}");
            assert!(public.contains('…'), "{public}");
        }
        assert_eq!(quote("a\nb\u{202E}"), "a\\nb\\u{202e}");
    }
}
