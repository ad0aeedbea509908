//! Wire front-ends over the shared [`crate::engine::Engine`].

pub mod auth;
pub mod console;
pub mod error;
pub mod grpc;
pub mod http;
pub mod identity;
pub mod metrics;
pub mod openapi;
pub mod server;
pub mod shared;
pub mod tls;

/// Runs store-touching engine work off the async workers.
pub async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> crate::error::Result<T> + Send + 'static,
) -> crate::error::Result<T> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|e| crate::error::Error::Internal(format!("worker task failed: {e}")))?
}
