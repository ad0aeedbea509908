//! HTTP front-end (axum). Handlers only translate between JSON/multipart and engine calls, through the types
//! of [`wire`]; all behaviour lives in [`crate::engine`]. Every failure leaves as
//! `{"error": {"code", "message"}}` with a fitting status.
//!
//! Handlers live by resource, one module each. Each carries its OpenAPI description (`#[utoipa::path]`),
//! naming the failures several operations share by their types in [`responses`], and [`api_routes`]
//! registers handlers only through `routes!`, which takes method and path from that description: the router
//! and `/openapi.json` are built from the same list and cannot disagree. Query parameters are a
//! `Deserialize + IntoParams` type of [`wire`] read with [`ApiQuery`](crate::api::error::ApiQuery), so one
//! declaration both parses and documents them.

pub mod events;
pub mod responses;
pub mod wire;

mod calibration;
mod examples;
mod knowledge;
mod observation;
mod params;
mod recognition;
mod service;
mod stats;
mod teaching;
mod unknowns;
mod views;

use std::sync::LazyLock;
use std::time::Instant;

use axum::extract::{DefaultBodyLimit, MatchedPath, Request};
use axum::http::StatusCode;
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::Router;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::{error_response, ApiError};
use super::openapi;
use crate::engine::Engine;
use crate::error::Error;
use crate::telemetry::metrics;

/// Every route with its handler; the document and the router are both made from this.
pub fn api_routes() -> OpenApiRouter<Engine> {
    OpenApiRouter::with_openapi(openapi::base())
        .routes(routes!(service::healthz))
        .routes(routes!(service::readyz))
        .routes(routes!(service::metrics_text))
        .routes(routes!(service::openapi_document))
        .routes(routes!(service::whoami))
        .routes(routes!(service::events))
        .routes(routes!(stats::stats))
        .routes(routes!(stats::stats_history))
        .routes(routes!(stats::fleet_status))
        .routes(routes!(knowledge::knowledge))
        .routes(routes!(stats::audit))
        .routes(routes!(knowledge::list_classes))
        .routes(routes!(knowledge::forget_category))
        .routes(routes!(knowledge::forget_instance))
        .routes(routes!(knowledge::forget_label))
        .routes(routes!(recognition::classify))
        .routes(routes!(recognition::classify_frame))
        .routes(routes!(examples::learn_examples))
        .routes(routes!(examples::correct))
        .routes(routes!(
            observation::open_observation,
            observation::list_observations
        ))
        .routes(routes!(
            observation::get_observation,
            observation::close_observation
        ))
        .routes(routes!(observation::observe_view))
        .routes(routes!(teaching::open_teach, teaching::list_teaching))
        .routes(routes!(teaching::teach_status, teaching::abort_teach))
        .routes(routes!(teaching::add_teach_views))
        .routes(routes!(teaching::commit_teach))
        .routes(routes!(
            views::category_views,
            knowledge::forget_instance_named_views
        ))
        .routes(routes!(views::instance_views))
        .routes(routes!(views::view_thumbnail))
        .routes(routes!(unknowns::list_unknowns))
        .routes(routes!(unknowns::get_unknown, unknowns::dismiss_unknown))
        .routes(routes!(unknowns::unknown_crop))
        .routes(routes!(unknowns::label_unknown))
        .routes(routes!(calibration::fit_calibration))
}

/// The whole OpenAPI document.
pub fn document() -> utoipa::openapi::OpenApi {
    api_routes().into_openapi()
}

/// The document as served, rendered once.
fn document_json() -> &'static str {
    static JSON: LazyLock<String> = LazyLock::new(|| {
        // Serialising plain data into a String cannot fail; an empty object keeps the route answering if
        // it ever did.
        document().to_json().unwrap_or_else(|_| "{}".to_owned())
    });
    &JSON
}

pub fn router(engine: Engine) -> Router {
    let body_limit = engine.config().max_body_bytes;
    let (routes, _) = api_routes().split_for_parts();
    routes
        .route_layer(middleware::from_fn_with_state(
            engine.clone(),
            super::auth::gate,
        ))
        // The console's files are public (they hold no data); its API calls pass the gate like any other.
        .merge(super::console::routes())
        .fallback(unknown_route)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(middleware::from_fn(refuse_long_uris))
        .layer(middleware::from_fn(record_metrics))
        .with_state(engine)
}

/// Longest request target (path and query) served. Every label fits in far less, even percent-encoded;
/// this is below the server library's own limit, which answers with an empty body.
pub const MAX_URI_BYTES: usize = 8 * 1024;

async fn refuse_long_uris(request: Request, next: Next) -> Response {
    let length = request
        .uri()
        .path_and_query()
        .map_or(0, |p| p.as_str().len());
    if length > MAX_URI_BYTES {
        return error_response(
            StatusCode::URI_TOO_LONG,
            "uri_too_long",
            format!(
                "the request target is {length} bytes long; at most {MAX_URI_BYTES} (name a long label \
                 in a body, e.g. `POST /v1/classes:forget`)"
            ),
        );
    }
    next.run(request).await
}

async fn record_metrics(request: Request, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_owned())
        .unwrap_or_else(|| "unmatched".to_owned());
    let method = request.method().as_str().to_owned();
    let started = Instant::now();
    let response = next.run(request).await;
    metrics().observe_http(
        &route,
        &method,
        response.status().as_u16(),
        started.elapsed(),
    );
    response
}

async fn unknown_route(request: Request) -> ApiError {
    ApiError(Error::NotFound(format!(
        "no route for {} {}",
        request.method(),
        request.uri().path()
    )))
}

async fn method_not_allowed(request: Request) -> Response {
    let message = format!(
        "{} is not allowed on {}",
        request.method(),
        request.uri().path()
    );
    error_response(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        message,
    )
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use axum::body::Body;
    use axum::http::{header, Method};
    use tower::ServiceExt;

    use super::*;

    const METHODS: [Method; 5] = [
        Method::GET,
        Method::POST,
        Method::PUT,
        Method::PATCH,
        Method::DELETE,
    ];

    /// Every (path template, method) the document lists.
    fn documented() -> BTreeSet<(String, Method)> {
        let document = document();
        let mut operations = BTreeSet::new();
        for (path, item) in document.paths.paths {
            for (method, operation) in [
                (Method::GET, &item.get),
                (Method::POST, &item.post),
                (Method::PUT, &item.put),
                (Method::PATCH, &item.patch),
                (Method::DELETE, &item.delete),
                (Method::HEAD, &item.head),
                (Method::OPTIONS, &item.options),
                (Method::TRACE, &item.trace),
            ] {
                if operation.is_some() {
                    operations.insert((path.clone(), method));
                }
            }
        }
        operations
    }

    /// A concrete path for a template: every parameter `0`, which parses as any id.
    fn concrete(template: &str) -> String {
        template
            .split('/')
            .map(|segment| {
                if segment.starts_with('{') {
                    "0"
                } else {
                    segment
                }
            })
            .collect::<Vec<_>>()
            .join("/")
    }

    async fn call(router: &Router, method: Method, path: &str) -> (StatusCode, String) {
        let request = Request::builder()
            .method(method)
            .uri(path)
            .body(Body::empty())
            .unwrap();
        let response = router.clone().oneshot(request).await.unwrap();
        let status = response.status();
        // An event stream never ends; its head is the answer.
        if response.headers().get(header::CONTENT_TYPE)
            == Some(&header::HeaderValue::from_static("text/event-stream"))
        {
            return (status, String::new());
        }
        let body = axum::body::to_bytes(response.into_body(), usize::MAX)
            .await
            .unwrap();
        (status, String::from_utf8_lossy(&body).into_owned())
    }

    /// The router's own refusals, as opposed to a handler's answer.
    fn unrouted(status: StatusCode, body: &str) -> bool {
        status == StatusCode::METHOD_NOT_ALLOWED
            || (status == StatusCode::NOT_FOUND && body.contains("no route for"))
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_router_serves_exactly_the_documented_operations() {
        let dir = tempfile::tempdir().unwrap();
        let config = crate::config::Config::with_data_dir(dir.path());
        let engine =
            Engine::open_with_features(config, lore_features::synthetic_service(16).unwrap())
                .unwrap();
        let router = router(engine.clone());

        let documented = documented();
        assert!(documented.len() >= 28, "{documented:?}");
        for (template, method) in &documented {
            let path = concrete(template);
            let (status, body) = call(&router, method.clone(), &path).await;
            assert!(
                !unrouted(status, &body),
                "{method} {template} is documented but not routed: {status} {body}"
            );
        }

        // Every other method on a documented path is refused by the router, so the router serves no
        // operation on these paths that the document leaves out.
        let paths: BTreeSet<&String> = documented.iter().map(|(path, _)| path).collect();
        for template in paths {
            for method in METHODS {
                if documented.contains(&(template.clone(), method.clone())) {
                    continue;
                }
                let (status, body) = call(&router, method.clone(), &concrete(template)).await;
                assert_eq!(
                    status,
                    StatusCode::METHOD_NOT_ALLOWED,
                    "{method} {template} is served but not documented: {body}"
                );
            }
        }

        let (status, body) = call(&router, Method::GET, "/v2/nothing").await;
        assert!(unrouted(status, &body), "{status} {body}");

        // The served document is the generated one.
        let (status, body) = call(&router, Method::GET, "/openapi.json").await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(body, document_json());

        tokio::task::spawn_blocking(move || engine.shutdown())
            .await
            .unwrap()
            .unwrap();
    }
}
