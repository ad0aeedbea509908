//! The one error type the engine returns. Each variant has a stable string code that clients can match on;
//! the HTTP and gRPC front-ends map it to their wire forms in exactly one place each (`api::error`,
//! `api::grpc::status`). The errors of the libraries below convert into it here, variant by variant and without a
//! catch-all, so a new inner variant does not compile until someone decides what it means on the wire.

use std::path::PathBuf;

use lore_features::FeatureError;
use lore_learner::SoinnError;
use lore_vision::frame::FrameError;
use lore_vision::ImageError;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{0}")]
    InvalidImage(String),
    /// A camera frame or one of its boxes that cannot be cut into crops; `code` is the frame error's own.
    #[error("{message}")]
    InvalidFrame { code: &'static str, message: String },
    #[error("{0}")]
    InvalidRequest(String),
    #[error("{0}")]
    InvalidLabel(String),
    #[error("{0}")]
    InvalidVector(String),
    #[error("{0}")]
    NotFound(String),
    /// A queued unknown that is not (or no longer) in the queue: labelled, dismissed or evicted.
    #[error("{0}")]
    UnknownNotFound(String),
    #[error("{0}")]
    PayloadTooLarge(String),
    #[error("{0}")]
    UnsupportedMediaType(String),
    #[error("server is overloaded: {0}")]
    Overloaded(String),
    /// Open sessions hold all the memory they may; retry once one closes or expires.
    #[error("open sessions hold {held} of their {budget} bytes; {needed} more do not fit until a session closes")]
    SessionMemoryExhausted {
        needed: u64,
        held: u64,
        budget: u64,
        retry_after_secs: u64,
    },
    #[error("{0}")]
    Conflict(String),
    /// No key, a malformed one, or one that is not configured.
    #[error("{0}")]
    Unauthenticated(String),
    /// A valid key whose role does not allow the operation; the message names the role needed.
    #[error("{0}")]
    Forbidden(String),
    /// The key's token bucket is empty.
    #[error("{message}")]
    RateLimited {
        message: String,
        retry_after_secs: u64,
    },
    #[error("not ready: {0}")]
    NotReady(String),
    /// A write sent to a fleet replica; `writer` is the URL of the member that takes writes, when known.
    #[error("this server is a read-only replica of its fleet; send writes to the writer{}", writer.as_deref().map(|w| format!(" at {w}")).unwrap_or_else(|| " (not seen yet)".into()))]
    ReadOnlyReplica { writer: Option<String> },
    /// A write that is durable on the writer but that the fleet's stream has not acknowledged in time; it is
    /// published when the stream is back, so retrying it would learn it twice.
    #[error("{0}")]
    FleetUnconfirmed(String),
    /// A writer whose stream was taken over by another writer; it takes no more writes.
    #[error("{0}")]
    FencedWriter(String),
    #[error("model error: {0}")]
    Model(String),
    #[error("storage error: {0}")]
    Storage(String),
    #[error("the store at {path} has schema version {found}, newer than this lore understands ({supported}); upgrade lore")]
    StoreTooNew {
        path: PathBuf,
        found: u32,
        supported: u32,
    },
    #[error("the store was built with feature model {stored}, but {configured} is configured; run `lore rebuild`")]
    ModelMismatch { stored: String, configured: String },
    #[error("configuration error: {0}")]
    Config(String),
    #[error("shutting down")]
    ShuttingDown,
    #[error("internal error: {0}")]
    Internal(String),
}

impl Error {
    /// Seconds a client should wait before trying again, for refusals that pass with time.
    pub fn retry_after_secs(&self) -> Option<u64> {
        match self {
            Error::RateLimited {
                retry_after_secs, ..
            }
            | Error::SessionMemoryExhausted {
                retry_after_secs, ..
            } => Some(*retry_after_secs),
            // A full inference or learner queue drains within about a second.
            Error::Overloaded(_) => Some(1),
            _ => None,
        }
    }

    /// The stable machine-readable code, part of the wire contract.
    pub fn code(&self) -> &'static str {
        match self {
            Error::InvalidImage(_) => "invalid_image",
            Error::InvalidFrame { code, .. } => code,
            Error::InvalidRequest(_) => "invalid_request",
            Error::InvalidLabel(_) => "invalid_label",
            Error::InvalidVector(_) => "invalid_vector",
            Error::NotFound(_) => "not_found",
            Error::UnknownNotFound(_) => "unknown_not_found",
            Error::PayloadTooLarge(_) => "payload_too_large",
            Error::UnsupportedMediaType(_) => "unsupported_media_type",
            Error::Overloaded(_) => "overloaded",
            Error::SessionMemoryExhausted { .. } => "session_memory_exhausted",
            Error::Conflict(_) => "conflict",
            Error::Unauthenticated(_) => "unauthenticated",
            Error::Forbidden(_) => "forbidden",
            Error::RateLimited { .. } => "rate_limited",
            Error::NotReady(_) => "not_ready",
            Error::ReadOnlyReplica { .. } => "read_only_replica",
            Error::FleetUnconfirmed(_) => "fleet_unconfirmed",
            Error::FencedWriter(_) => "fenced_writer",
            Error::Model(_) => "model_error",
            Error::Storage(_) => "storage_error",
            Error::StoreTooNew { .. } => "store_too_new",
            Error::ModelMismatch { .. } => "model_mismatch",
            Error::Config(_) => "config_error",
            Error::ShuttingDown => "shutting_down",
            Error::Internal(_) => "internal",
        }
    }
}

impl From<sled::Error> for Error {
    fn from(e: sled::Error) -> Self {
        Error::Storage(e.to_string())
    }
}

impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Self {
        Error::Storage(e.to_string())
    }
}

impl From<SoinnError> for Error {
    fn from(e: SoinnError) -> Self {
        let message = e.to_string();
        match e {
            SoinnError::DimensionMismatch { .. }
            | SoinnError::NonFinite { .. }
            | SoinnError::ZeroVector => Error::InvalidVector(message),
            SoinnError::EmptyLabel => Error::InvalidLabel(message),
            SoinnError::UnknownClass { .. } | SoinnError::EmptyNetwork => Error::NotFound(message),
            SoinnError::InvalidConfig(_) => Error::Config(message),
            SoinnError::CorruptState(_) => Error::Storage(message),
        }
    }
}

impl From<FeatureError> for Error {
    fn from(e: FeatureError) -> Self {
        match e {
            FeatureError::Overloaded => Error::Overloaded(e.to_string()),
            FeatureError::Shutdown => Error::ShuttingDown,
            FeatureError::InvalidInput(m) => Error::InvalidImage(m),
            FeatureError::ModelMissing { .. }
            | FeatureError::Manifest { .. }
            | FeatureError::Corrupt { .. }
            | FeatureError::Io { .. }
            | FeatureError::Runtime(_)
            | FeatureError::Setup(_) => Error::Model(e.to_string()),
        }
    }
}

impl From<ImageError> for Error {
    fn from(e: ImageError) -> Self {
        let message = e.to_string();
        match e {
            ImageError::TooLarge { .. } => Error::PayloadTooLarge(message),
            ImageError::Invalid { .. }
            | ImageError::TooSmall { .. }
            | ImageError::SizeMismatch { .. }
            | ImageError::EmptyDepth
            | ImageError::EmptyMask
            | ImageError::InvalidOptions(_) => Error::InvalidImage(message),
        }
    }
}

impl From<FrameError> for Error {
    fn from(e: FrameError) -> Self {
        match e {
            FrameError::Image(e) => e.into(),
            FrameError::SizeMismatch { .. }
            | FrameError::OutsideFrame { .. }
            | FrameError::TooSmall { .. }
            | FrameError::TooManyObjects { .. }
            | FrameError::NoObjects => Error::InvalidFrame {
                code: e.code(),
                message: e.to_string(),
            },
        }
    }
}
