//! The one place engine errors become gRPC statuses, as `api::error` is for HTTP.

use tonic::{Code, Status};

use crate::error::Error;

/// The status of `error`: a gRPC code by kind, the message, and the stable error code as `lore-error-code`
/// metadata.
pub fn status_of(error: &Error) -> Status {
    let code = match error {
        Error::InvalidImage(_)
        | Error::InvalidFrame { .. }
        | Error::InvalidRequest(_)
        | Error::InvalidLabel(_)
        | Error::InvalidVector(_)
        | Error::UnsupportedMediaType(_) => Code::InvalidArgument,
        Error::NotFound(_) | Error::UnknownNotFound(_) => Code::NotFound,
        Error::PayloadTooLarge(_)
        | Error::Overloaded(_)
        | Error::RateLimited { .. }
        | Error::SessionMemoryExhausted { .. } => Code::ResourceExhausted,
        Error::Unauthenticated(_) => Code::Unauthenticated,
        Error::Forbidden(_) => Code::PermissionDenied,
        Error::Conflict(_)
        | Error::ModelMismatch { .. }
        | Error::ReadOnlyReplica { .. }
        | Error::FencedWriter(_) => Code::FailedPrecondition,
        Error::NotReady(_) | Error::ShuttingDown | Error::FleetUnconfirmed(_) => Code::Unavailable,
        Error::Model(_)
        | Error::Storage(_)
        | Error::StoreTooNew { .. }
        | Error::Config(_)
        | Error::Internal(_) => Code::Internal,
    };
    // Capped like the HTTP message: a long label echoed whole would not even fit in a header.
    let mut status = Status::new(code, crate::api::shared::public_message(&error.to_string()));
    if let Ok(value) = error.code().parse() {
        // The stable code travels as metadata so gRPC clients can match on it exactly as HTTP clients do.
        status.metadata_mut().insert("lore-error-code", value);
    }
    if let Some(secs) = error.retry_after_secs() {
        status.metadata_mut().insert("retry-after", secs.into());
    }
    status
}
