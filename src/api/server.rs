//! Runs both front-ends over one engine, with graceful shutdown: stop accepting, let in-flight requests
//! finish (bounded by the grace period), then flush the store.

use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;

use axum::serve::ListenerExt;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tonic::transport::server::TcpIncoming;
use tower_http::timeout::TimeoutLayer;

use super::grpc::{RecognitionServer, RecognitionService};
use super::http;
use super::tls::{self, FrontEnd, GrpcIdentityLayer, TlsServer};
use crate::engine::Engine;
use crate::error::{Error, Result};
use lore_proto::pb;

/// Addresses actually bound (useful when the configured port was 0).
#[derive(Debug, Clone, Copy)]
pub struct BoundAddrs {
    pub http: SocketAddr,
    pub grpc: SocketAddr,
}

/// Serves until `shutdown` resolves, then drains and flushes.
pub async fn serve(
    engine: Engine,
    shutdown: impl Future<Output = ()> + Send + 'static,
    on_bound: impl FnOnce(BoundAddrs) + Send,
) -> Result<()> {
    let config = engine.config().clone();
    // Certificates first: a bad file stops start-up before any port is taken.
    let tls = config.tls()?.map(TlsServer::load).transpose()?;
    let http_listener = TcpListener::bind(config.http_addr)
        .await
        .map_err(|e| Error::Config(format!("cannot bind HTTP on {}: {e}", config.http_addr)))?;
    let grpc_listener = TcpListener::bind(config.grpc_addr)
        .await
        .map_err(|e| Error::Config(format!("cannot bind gRPC on {}: {e}", config.grpc_addr)))?;
    let bound = BoundAddrs {
        http: http_listener.local_addr()?,
        grpc: grpc_listener.local_addr()?,
    };
    let over_tls = tls.is_some();
    let mutual_tls = tls.as_ref().is_some_and(|tls| tls.verifies_clients());
    tracing::info!(addr = %bound.http, tls = over_tls, mutual_tls, "lore http listening on {}", bound.http);
    tracing::info!(addr = %bound.grpc, tls = over_tls, mutual_tls, "lore grpc listening on {}", bound.grpc);
    on_bound(bound);

    let (stop_tx, stop_rx) = watch::channel(false);
    tokio::spawn(async move {
        shutdown.await;
        tracing::info!("shutdown requested: no new connections, draining in-flight requests");
        let _ = stop_tx.send(true);
    });

    // Sessions expire when their registry is touched; this sweep makes an abandoned observation end (and queue
    // its view when unsure) even on a quiet server.
    let sweeper = {
        let engine = engine.clone();
        let every = Duration::from_secs(config.session_idle_secs.clamp(1, 30));
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            loop {
                tick.tick().await;
                let engine = engine.clone();
                let _ = tokio::task::spawn_blocking(move || engine.sweep_sessions()).await;
            }
        })
    };

    // The growth history the console charts, sampled off the async workers.
    let historian = (config.history_interval_secs > 0).then(|| {
        let engine = engine.clone();
        let every = Duration::from_secs(config.history_interval_secs);
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            loop {
                tick.tick().await;
                let engine = engine.clone();
                let recorded = tokio::task::spawn_blocking(move || engine.record_history()).await;
                if let Ok(Err(e)) = recorded {
                    tracing::warn!(error = %e, "cannot record the growth history");
                }
            }
        })
    });

    let timeout = Duration::from_secs(config.request_timeout_secs);
    // The timeout bounds the time to a response's head, so event streams outlive it; they end on `Closing`.
    let app = http::router(engine.clone())
        .layer(TimeoutLayer::with_status_code(
            axum::http::StatusCode::REQUEST_TIMEOUT,
            timeout,
        ))
        .layer(axum::Extension(http::events::Closing(stop_rx.clone())));
    let mut http_stop = stop_rx.clone();
    let http_tls = tls.clone();
    let http_task = tokio::spawn(async move {
        let stopped = async move {
            let _ = http_stop.wait_for(|stop| *stop).await;
        };
        match http_tls {
            Some(tls) => {
                tls::serve_http(tls.incoming(http_listener, FrontEnd::Http), app, stopped).await
            }
            None => {
                axum::serve(http_listener.tap_io(tls::no_delay), app)
                    .with_graceful_shutdown(stopped)
                    .await
            }
        }
    });

    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<RecognitionServer<RecognitionService>>()
        .await;
    let recognition = RecognitionServer::new(RecognitionService::new(engine.clone()))
        .max_decoding_message_size(config.max_body_bytes)
        .max_encoding_message_size(config.max_body_bytes);
    // Reflection lets generic clients (grpcurl, grpcui) list and describe the services without the .proto files;
    // v1alpha too, for clients that predate v1.
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_error = |e| Error::Internal(format!("gRPC reflection: {e}"));
    let reflection_v1 = reflection().build_v1().map_err(reflection_error)?;
    let reflection_v1alpha = reflection().build_v1alpha().map_err(reflection_error)?;
    let mut grpc_stop = stop_rx.clone();
    let grpc_tls = tls.clone();
    let grpc_task = tokio::spawn(async move {
        let stopped = async move {
            let _ = grpc_stop.wait_for(|stop| *stop).await;
        };
        let router = tonic::transport::Server::builder()
            .timeout(timeout)
            .layer(GrpcIdentityLayer)
            .add_service(health_service)
            .add_service(recognition)
            .add_service(reflection_v1)
            .add_service(reflection_v1alpha);
        match grpc_tls {
            Some(tls) => {
                router
                    .serve_with_incoming_shutdown(
                        tls.incoming(grpc_listener, FrontEnd::Grpc),
                        stopped,
                    )
                    .await
            }
            None => {
                let incoming = TcpIncoming::from(grpc_listener).with_nodelay(Some(true));
                router.serve_with_incoming_shutdown(incoming, stopped).await
            }
        }
    });

    let mut grace_rx = stop_rx;
    let grace = Duration::from_secs(config.shutdown_grace_secs);
    let drained = async {
        let http = http_task.await;
        let grpc = grpc_task.await;
        (http, grpc)
    };
    tokio::pin!(drained);
    let (http_result, grpc_result) = tokio::select! {
        results = &mut drained => results,
        _ = async {
            let _ = grace_rx.wait_for(|stop| *stop).await;
            tokio::time::sleep(grace).await;
        } => {
            tracing::warn!(grace_secs = config.shutdown_grace_secs, "grace period over; abandoning unfinished requests");
            engine.shutdown()?;
            return Ok(());
        }
    };
    sweeper.abort();
    if let Some(historian) = historian {
        historian.abort();
    }
    engine.shutdown()?;
    http_result
        .map_err(|e| Error::Internal(format!("HTTP server task failed: {e}")))?
        .map_err(|e| Error::Internal(format!("HTTP server failed: {e}")))?;
    grpc_result
        .map_err(|e| Error::Internal(format!("gRPC server task failed: {e}")))?
        .map_err(|e| Error::Internal(format!("gRPC server failed: {e}")))?;
    Ok(())
}
