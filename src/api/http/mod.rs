//! HTTP front-end (axum). Handlers only translate between JSON/multipart and engine calls, through the types
//! of [`wire`]; all behaviour lives in [`crate::engine`]. Every failure leaves as
//! `{"error": {"code", "message"}}` with a fitting status.
//!
//! Each handler carries its OpenAPI description (`#[utoipa::path]`), and [`api_routes`] registers handlers
//! only through `routes!`, which takes method and path from that description: the router and
//! `/openapi.json` are built from the same list and cannot disagree.

pub mod wire;

use std::sync::LazyLock;
use std::time::Instant;

use super::error::ApiPath as Path;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::{Json, Router};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::auth::Acting;
use super::error::{error_response, ApiError, ApiJson, ApiResult, ErrorBody};
use super::shared::with_viewpoints;
use super::{blocking, openapi};
use crate::engine::Engine;
use crate::error::Error;
use crate::telemetry::metrics;
use wire::body::{
    form_label, form_usize, form_viewpoint, form_viewpoints, optional_json, JsonOrForm,
    LabelRequest,
};
use wire::calibration::CalibrationFit;
use wire::examples::{
    CorrectionForm, CorrectionRequest, ExamplesForm, ExamplesRequest, LearnResult, LearnResults,
};
use wire::fleet::FleetStatus;
use wire::knowledge::{ClassList, Forgotten, Knowledge};
use wire::observation::{
    BeliefReport, ObservationClosed, ObservationList, ObservationOpened, ObservationStep,
    ObserveViewForm, ObserveViewRequest, OpenObservationRequest,
};
use wire::recognition::{
    Classification, ClassifyForm, ClassifyRequest, FrameAnswer, FrameForm, FrameRequest,
};
use wire::service::{Health, Readiness, WhoAmI};
use wire::stats::{AuditList, ChangeMarks, History, StatsReport};
use wire::teaching::{
    OpenTeachRequest, TeachCommitted, TeachList, TeachStatus, TeachViewsForm, TeachViewsQuery,
    TeachViewsRequest,
};
use wire::unknowns::{LabelledUnknown, Unknown, UnknownPage};
use wire::views::{Png, ViewList};

/// Every route with its handler; the document and the router are both made from this.
pub fn api_routes() -> OpenApiRouter<Engine> {
    OpenApiRouter::with_openapi(openapi::base())
        .routes(routes!(healthz))
        .routes(routes!(readyz))
        .routes(routes!(metrics_text))
        .routes(routes!(openapi_document))
        .routes(routes!(whoami))
        .routes(routes!(events))
        .routes(routes!(stats))
        .routes(routes!(stats_history))
        .routes(routes!(fleet_status))
        .routes(routes!(knowledge))
        .routes(routes!(audit))
        .routes(routes!(list_classes))
        .routes(routes!(forget_category))
        .routes(routes!(forget_instance))
        .routes(routes!(forget_label))
        .routes(routes!(classify))
        .routes(routes!(classify_frame))
        .routes(routes!(learn_examples))
        .routes(routes!(correct))
        .routes(routes!(open_observation, list_observations))
        .routes(routes!(get_observation, close_observation))
        .routes(routes!(observe_view))
        .routes(routes!(open_teach, list_teaching))
        .routes(routes!(teach_status, abort_teach))
        .routes(routes!(add_teach_views))
        .routes(routes!(commit_teach))
        .routes(routes!(category_views, forget_instance_named_views))
        .routes(routes!(instance_views))
        .routes(routes!(view_thumbnail))
        .routes(routes!(list_unknowns))
        .routes(routes!(get_unknown, dismiss_unknown))
        .routes(routes!(unknown_crop))
        .routes(routes!(label_unknown))
        .routes(routes!(fit_calibration))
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

/// Process liveness.
#[utoipa::path(get, path = "/healthz", tag = "service", operation_id = "healthz",
    responses((status = 200, description = "The process is alive", body = Health)))]
async fn healthz() -> ApiJson<Health> {
    ApiJson(Health { status: "ok" })
}

/// Readiness: the feature model and the learner running, the store taking writes.
#[utoipa::path(get, path = "/readyz", tag = "service", operation_id = "readyz",
    responses(
        (status = 200, description = "Ready to serve", body = Readiness),
        (status = 503, description = "Not ready: starting, or the feature model, the learner or the store is unusable (`reason` says which)", body = Readiness),
    ))]
async fn readyz(State(engine): State<Engine>) -> Response {
    let readiness = tokio::task::spawn_blocking(move || engine.readiness()).await;
    match readiness.unwrap_or_else(|_| Err("the readiness check failed".into())) {
        Ok(()) => ApiJson(Readiness {
            status: "ready",
            reason: None,
        })
        .into_response(),
        Err(reason) => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(Readiness {
                status: "not_ready",
                reason: Some(reason),
            }),
        )
            .into_response(),
    }
}

/// Prometheus metrics.
#[utoipa::path(get, path = "/metrics", tag = "service", operation_id = "metrics",
    responses((status = 200, description = "Prometheus text exposition format 0.0.4",
        content_type = "text/plain", body = String)))]
async fn metrics_text(State(engine): State<Engine>) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        super::metrics::render(&engine),
    )
        .into_response()
}

/// This document.
#[utoipa::path(get, path = "/openapi.json", tag = "service", operation_id = "openapi",
    responses((status = 200, description = "The OpenAPI description of this API", body = Object)))]
async fn openapi_document() -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        document_json(),
    )
        .into_response()
}

/// Who the key belongs to and what it may do; the console asks before it shows a page.
#[utoipa::path(get, path = "/v1/whoami", tag = "service", operation_id = "whoAmI",
    responses(
        (status = 200, description = "The caller", body = WhoAmI),
    ))]
async fn whoami(
    State(engine): State<Engine>,
    axum::Extension(caller): axum::Extension<crate::access::Caller>,
) -> ApiResult<WhoAmI> {
    let may = crate::access::Operation::ALL
        .into_iter()
        .filter(|op| caller.role.may(*op))
        .filter(|op| !matches!(op.minimum(), crate::access::Minimum::Public))
        .map(|op| op.name())
        .collect();
    Ok(ApiJson(WhoAmI {
        actor: caller.actor.clone(),
        role: caller.role.name(),
        authenticated: engine.gate().enforced(),
        may,
    }))
}

/// A stream of server-sent events: `change` (the change marks, at connect and whenever they move) and, for
/// callers allowed statistics, `stats` (the `/v1/stats` report, at most every 5 s while things change, every
/// 30 s otherwise). It ends when the server shuts down; clients reconnect.
#[utoipa::path(get, path = "/v1/events", tag = "service", operation_id = "streamEvents",
    responses(
        (status = 200, description = "`text/event-stream` of `change` events (data: ChangeMarks) and `stats` events (data: StatsReport)",
            content_type = "text/event-stream", body = ChangeMarks),
    ))]
async fn events(
    Acting(engine): Acting,
    axum::Extension(caller): axum::Extension<crate::access::Caller>,
    closing: Option<axum::Extension<super::events::Closing>>,
) -> Response {
    super::events::stream(engine, &caller, closing.map(|c| c.0)).into_response()
}

const MAX_SINCE: u64 = (1 << 53) - 1;

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct HistoryQuery {
    since: Option<u64>,
}

/// The growth history: classes, nodes, stored views and bytes over time (a point a minute while something
/// changes, one an hour otherwise; the newest 20,000 are kept).
#[utoipa::path(get, path = "/v1/stats/history", tag = "service", operation_id = "getStatsHistory",
    params(
        ("since" = Option<u64>, Query, maximum = 9007199254740991_u64, description = "Only points taken at or after this time (unix seconds)"),
    ),
    responses(
        (status = 200, description = "Points, oldest first", body = History),
        (status = 400, description = "`invalid_request`: a bad `since` or an unknown parameter", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn stats_history(
    State(engine): State<Engine>,
    query: Result<axum::extract::Query<HistoryQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<History> {
    let axum::extract::Query(query) =
        query.map_err(|e| ApiError(Error::InvalidRequest(e.body_text())))?;
    let since = query.since.unwrap_or(0);
    // The documented bound: the largest integer a JavaScript client reads exactly.
    if since > MAX_SINCE {
        return Err(ApiError(Error::InvalidRequest(format!(
            "since must be a time in unix seconds, at most {MAX_SINCE}"
        ))));
    }
    let points = blocking(move || engine.history_since(since)).await?;
    Ok(ApiJson(points.into()))
}

/// Every category and instance with what it rests on (nodes, inputs, stored views), when it last changed,
/// its held-out accuracy and its corrections.
#[utoipa::path(get, path = "/v1/knowledge", tag = "classes", operation_id = "getKnowledge",
    responses(
        (status = 200, description = "What the service knows", body = Knowledge),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn knowledge(State(engine): State<Engine>) -> ApiResult<Knowledge> {
    Ok(ApiJson(blocking(move || engine.knowledge()).await?.into()))
}

/// Open observation sessions with their fused belief and advised next view (a robot sees its own).
#[utoipa::path(get, path = "/v1/observe", tag = "observation", operation_id = "listObservations",
    responses(
        (status = 200, description = "Open sessions, least recently used first", body = ObservationList),
    ))]
async fn list_observations(Acting(engine): Acting) -> ApiResult<ObservationList> {
    let sessions = blocking(move || Ok(engine.list_observations())).await?;
    Ok(ApiJson(sessions.into()))
}

/// Open teaching sessions with their captured and selected views and curve, for watching them live.
#[utoipa::path(get, path = "/v1/teach", tag = "teaching", operation_id = "listTeach",
    responses(
        (status = 200, description = "Open sessions, least recently used first", body = TeachList),
    ))]
async fn list_teaching(Acting(engine): Acting) -> ApiResult<TeachList> {
    let sessions = blocking(move || Ok(engine.list_teaching())).await?;
    Ok(ApiJson(sessions.into()))
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct FleetQuery {
    hash: Option<bool>,
}

/// This server's place in its fleet: role, stream position, replica lag, network hash checks, and the other
/// members heard from. `{"enabled": false}` on a server without `--fleet`.
#[utoipa::path(get, path = "/v1/fleet", tag = "service", operation_id = "getFleet",
    params(
        ("hash" = Option<bool>, Query, description = "Include the network's SHA-256 (default true; a pass over the whole network after each change)"),
    ),
    responses(
        (status = 200, description = "Replication state", body = FleetStatus),
        (status = 400, description = "`invalid_request`: an unknown parameter", body = ErrorBody),
    ))]
async fn fleet_status(
    State(engine): State<Engine>,
    query: Result<axum::extract::Query<FleetQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<FleetStatus> {
    let axum::extract::Query(query) =
        query.map_err(|e| ApiError(Error::InvalidRequest(e.body_text())))?;
    let with_hash = query.hash.unwrap_or(true);
    Ok(ApiJson(
        blocking(move || Ok(engine.fleet_status(with_hash)))
            .await?
            .into(),
    ))
}

/// Storage, learner, accuracy and calibration statistics.
#[utoipa::path(get, path = "/v1/stats", tag = "service", operation_id = "getStats",
    responses(
        (status = 200, description = "Current figures", body = StatsReport),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn stats(State(engine): State<Engine>) -> ApiResult<StatsReport> {
    Ok(ApiJson(blocking(move || engine.stats()).await?.into()))
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct AuditQuery {
    actor: Option<String>,
    limit: Option<u64>,
    before: Option<u64>,
}

/// The audit trail: recent mutations with their actors, newest first (the newest 10,000 are kept).
#[utoipa::path(get, path = "/v1/audit", tag = "service", operation_id = "listAudit",
    params(
        ("actor" = Option<String>, Query, description = "Only this actor's mutations (a key name, certificate subject or `anonymous`)"),
        ("limit" = Option<u64>, Query, minimum = 1, maximum = 1000, description = "Most entries (default 100)"),
        ("before" = Option<u64>, Query, description = "Only entries older than this id (the last id of the previous page)"),
    ),
    responses(
        (status = 200, description = "Recent mutations", body = AuditList),
        (status = 400, description = "`invalid_request`: bad `limit` or `before`, or an unknown parameter", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn audit(
    State(engine): State<Engine>,
    query: Result<axum::extract::Query<AuditQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<AuditList> {
    let axum::extract::Query(query) =
        query.map_err(|e| ApiError(Error::InvalidRequest(e.body_text())))?;
    // Ids are documented as int64, like every other id on the wire.
    if query.before.is_some_and(|id| i64::try_from(id).is_err()) {
        return Err(ApiError(Error::InvalidRequest(
            "before must be an id between 0 and 2^63 - 1".into(),
        )));
    }
    let limit = query
        .limit
        .map(|l| usize::try_from(l).unwrap_or(usize::MAX));
    let mutations =
        blocking(move || engine.audit(query.actor.as_deref(), query.before, limit)).await?;
    Ok(ApiJson(mutations.into()))
}

/// Known categories with their instances and node counts.
#[utoipa::path(get, path = "/v1/classes", tag = "classes", operation_id = "listClasses",
    responses(
        (status = 200, description = "Known classes", body = ClassList),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn list_classes(State(engine): State<Engine>) -> ApiResult<ClassList> {
    let classes = blocking(move || engine.classes()).await?;
    Ok(ApiJson(classes.into()))
}

/// Label one RGB-D crop, or call it unknown (then it joins the unknown queue).
#[utoipa::path(post, path = "/v1/classify", tag = "recognition", operation_id = "classify",
    request_body(content(
        (ClassifyRequest = "application/json"),
        (ClassifyForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "The answer", body = Classification),
        (status = 400, description = "`invalid_image` or `invalid_request` (bad body, `top_k` outside 1..=100)", body = ErrorBody),
        (status = 413, description = "`payload_too_large`: body or image too large", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`: neither JSON nor multipart", body = ErrorBody),
        (status = 429, description = "`overloaded`: the inference queue is full", body = ErrorBody),
        (status = 503, description = "`not_ready` or `shutting_down`", body = ErrorBody),
        (status = 500, description = "Model or storage failure", body = ErrorBody),
    ))]
async fn classify(
    State(engine): State<Engine>,
    body: JsonOrForm<ClassifyRequest>,
) -> ApiResult<Classification> {
    let (crop, top_k) = match body {
        JsonOrForm::Json(json) => (json.crop.to_input()?, json.top_k),
        JsonOrForm::Form(form) => {
            let top_k = form_usize(&form, "top_k")?;
            (form.single_crop()?.0, top_k)
        }
    };
    Ok(ApiJson(engine.classify(&crop, top_k).await?.into()))
}

/// Label every object of one aligned camera frame: the crops are cut out server-side (the depth crop from
/// the depth frame over the same box) and run through the network together; each object gets the answer
/// `POST /v1/classify` gives for the same crop (novel ones join the unknown queue).
#[utoipa::path(post, path = "/v1/frames", tag = "recognition", operation_id = "classifyFrame",
    request_body(content(
        (FrameRequest = "application/json"),
        (FrameForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "One answer per object, in box order (or ascending label order)", body = FrameAnswer),
        (status = 400, description = "`invalid_image`, `invalid_request`, `frame_size_mismatch` (depth or labels not the size of rgb), `box_outside_frame`, `box_too_small`, `too_many_objects` (over `--max-frame-objects`), `no_objects`", body = ErrorBody),
        (status = 413, description = "`payload_too_large`: body or image too large", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`: neither JSON nor multipart", body = ErrorBody),
        (status = 429, description = "`overloaded`: the inference queue is full", body = ErrorBody),
        (status = 503, description = "`not_ready` or `shutting_down`", body = ErrorBody),
        (status = 500, description = "Model or storage failure", body = ErrorBody),
    ))]
async fn classify_frame(
    State(engine): State<Engine>,
    body: JsonOrForm<FrameRequest>,
) -> ApiResult<FrameAnswer> {
    let query = match body {
        JsonOrForm::Json(json) => json.to_query()?,
        JsonOrForm::Form(form) => FrameRequest::form_query(form)?,
    };
    Ok(ApiJson(engine.classify_frame(query).await?.into()))
}

/// Learn labelled crops immediately (bulk import); each is kept as a representative view.
#[utoipa::path(post, path = "/v1/examples", tag = "recognition", operation_id = "learnExamples",
    request_body(content(
        (ExamplesRequest = "application/json"),
        (ExamplesForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "One result per example", body = LearnResults),
        (status = 400, description = "`invalid_image`, `invalid_label` or `invalid_request`", body = ErrorBody),
        (status = 413, description = "`payload_too_large`", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`", body = ErrorBody),
        (status = 429, description = "`overloaded`: inference or learner queue full", body = ErrorBody),
        (status = 503, description = "`not_ready` or `shutting_down`", body = ErrorBody),
        (status = 500, description = "Model or storage failure", body = ErrorBody),
    ))]
async fn learn_examples(
    Acting(engine): Acting,
    body: JsonOrForm<ExamplesRequest>,
) -> ApiResult<LearnResults> {
    let examples = match body {
        JsonOrForm::Json(json) => json
            .examples
            .iter()
            .map(|e| Ok((e.crop.to_input()?, e.label.to_label()?)))
            .collect::<Result<Vec<_>, Error>>()?,
        JsonOrForm::Form(form) => {
            // A form carries one label for all of its crops.
            let label = form_label(&form, "")?
                .ok_or_else(|| Error::InvalidLabel("the form has no `category` field".into()))?;
            form.crops
                .into_iter()
                .map(|crop| (crop, label.clone()))
                .collect()
        }
    };
    let results = engine.learn_examples(examples).await?;
    Ok(ApiJson(results.into()))
}

/// A crop the robot got wrong, with the right label: learned, kept and counted.
#[utoipa::path(post, path = "/v1/corrections", tag = "recognition", operation_id = "correct",
    request_body(content(
        (CorrectionRequest = "application/json"),
        (CorrectionForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "Learned", body = LearnResult),
        (status = 400, description = "`invalid_image`, `invalid_label` or `invalid_request`", body = ErrorBody),
        (status = 413, description = "`payload_too_large`", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`", body = ErrorBody),
        (status = 429, description = "`overloaded`: inference or learner queue full", body = ErrorBody),
        (status = 503, description = "`not_ready` or `shutting_down`", body = ErrorBody),
        (status = 500, description = "Model or storage failure", body = ErrorBody),
    ))]
async fn correct(
    Acting(engine): Acting,
    body: JsonOrForm<CorrectionRequest>,
) -> ApiResult<LearnResult> {
    let (crop, label, predicted) = match body {
        JsonOrForm::Json(json) => (
            json.crop.to_input()?,
            json.label.to_label()?,
            json.predicted
                .as_ref()
                .map(|p| p.to_existing_label())
                .transpose()?,
        ),
        JsonOrForm::Form(form) => {
            let label = form_label(&form, "")?
                .ok_or_else(|| Error::InvalidLabel("the form has no `category` field".into()))?;
            let predicted = form_label(&form, "predicted_")?;
            (form.single_crop()?.0, label, predicted)
        }
    };
    Ok(ApiJson(
        engine.correct(crop, label, predicted).await?.into(),
    ))
}

/// Forget a category: its nodes and stored views.
#[utoipa::path(delete, path = "/v1/classes/{category}", tag = "classes", operation_id = "forgetCategory",
    params(("category" = String, Path, pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]", description = "The category to forget (not blank)")),
    responses(
        (status = 200, description = "What was removed", body = Forgotten),
        (status = 400, description = "`invalid_label`: a blank category", body = ErrorBody),
        (status = 404, description = "`not_found`: no such category", body = ErrorBody),
        (status = 429, description = "`overloaded`: the learner queue is full", body = ErrorBody),
        (status = 503, description = "`shutting_down`", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn forget_category(
    Acting(engine): Acting,
    Path(category): Path<String>,
) -> ApiResult<Forgotten> {
    let done = engine.forget(&category, None).await?;
    Ok(ApiJson(done.into()))
}

/// Forget one instance of a category: its nodes and stored views.
#[utoipa::path(delete, path = "/v1/classes/{category}/{instance}", tag = "classes", operation_id = "forgetInstance",
    params(
        ("category" = String, Path, pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]", description = "The instance's category (not blank)"),
        ("instance" = String, Path, pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]", description = "The instance to forget (not blank)"),
    ),
    responses(
        (status = 200, description = "What was removed", body = Forgotten),
        (status = 400, description = "`invalid_label`: a blank category or instance", body = ErrorBody),
        (status = 404, description = "`not_found`: no such instance", body = ErrorBody),
        (status = 429, description = "`overloaded`: the learner queue is full", body = ErrorBody),
        (status = 503, description = "`shutting_down`", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn forget_instance(
    Acting(engine): Acting,
    Path((category, instance)): Path<(String, String)>,
) -> ApiResult<Forgotten> {
    let done = engine.forget(&category, Some(&instance)).await?;
    Ok(ApiJson(done.into()))
}

/// Forget an instance named `views`, whose `DELETE` path is the same as the category's view list.
#[utoipa::path(delete, path = "/v1/classes/{category}/views", tag = "classes", operation_id = "forgetInstanceNamedViews",
    params(("category" = String, Path, pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]", description = "The instance's category (not blank)")),
    responses(
        (status = 200, description = "What was removed", body = Forgotten),
        (status = 400, description = "`invalid_label`: a blank category", body = ErrorBody),
        (status = 404, description = "`not_found`: no such instance", body = ErrorBody),
        (status = 429, description = "`overloaded`: the learner queue is full", body = ErrorBody),
        (status = 503, description = "`shutting_down`", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn forget_instance_named_views(
    State(engine): State<Engine>,
    Path(category): Path<String>,
) -> ApiResult<Forgotten> {
    let done = engine.forget(&category, Some("views")).await?;
    Ok(ApiJson(done.into()))
}

/// Forget a category, or one instance of it, named in the body: for labels that do not fit in a URL (such
/// as ones learned before labels were limited to 128 bytes). Any existing label is accepted.
#[utoipa::path(post, path = "/v1/classes:forget", tag = "classes", operation_id = "forgetLabel",
    request_body(content = LabelRequest, content_type = "application/json"),
    responses(
        (status = 200, description = "What was removed", body = Forgotten),
        (status = 400, description = "`invalid_label` (a blank category or instance) or `invalid_request` (bad JSON)", body = ErrorBody),
        (status = 404, description = "`not_found`: no such category or instance", body = ErrorBody),
        (status = 413, description = "`payload_too_large`", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`: not JSON", body = ErrorBody),
        (status = 429, description = "`overloaded`: the learner queue is full", body = ErrorBody),
        (status = 503, description = "`shutting_down`", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn forget_label(
    State(engine): State<Engine>,
    ApiJson(label): ApiJson<LabelRequest>,
) -> ApiResult<Forgotten> {
    let label = label.to_existing_label()?;
    let done = engine
        .forget(&label.category, label.instance.as_deref())
        .await?;
    Ok(ApiJson(done.into()))
}

/// Open a multi-view observation session. The body is optional: empty means the default policy.
#[utoipa::path(post, path = "/v1/observe", tag = "observation", operation_id = "openObservation",
    request_body(content = Option<OpenObservationRequest>, content_type = "application/json"),
    responses(
        (status = 200, description = "Session id and policy", body = ObservationOpened),
        (status = 400, description = "`invalid_request`: bad JSON or policy", body = ErrorBody),
        (status = 413, description = "`payload_too_large`", body = ErrorBody),
        (status = 429, description = "`overloaded`: too many open sessions", body = ErrorBody),
    ))]
async fn open_observation(
    Acting(engine): Acting,
    body: Result<axum::body::Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<ObservationOpened> {
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            Error::PayloadTooLarge(e.body_text())
        } else {
            Error::InvalidRequest(e.body_text())
        }
    })?;
    let request: OpenObservationRequest = optional_json(&body)?;
    Ok(ApiJson(
        engine
            .open_observation(request.policy.map(Into::into))?
            .into(),
    ))
}

/// Add a view (optionally with its viewpoint) and get the fused belief.
#[utoipa::path(post, path = "/v1/observe/{id}/views", tag = "observation", operation_id = "observeView",
    params(("id" = String, Path, description = "Session id from `POST /v1/observe`")),
    request_body(content(
        (ObserveViewRequest = "application/json"),
        (ObserveViewForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "Fused belief after this view", body = ObservationStep),
        (status = 400, description = "`invalid_image` or `invalid_request` (bad body or viewpoint)", body = ErrorBody),
        (status = 404, description = "`not_found`: no open session with this id", body = ErrorBody),
        (status = 413, description = "`payload_too_large`", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`", body = ErrorBody),
        (status = 429, description = "`overloaded`: the inference queue is full; `session_memory_exhausted` (with `Retry-After`): open sessions hold all the memory they may", body = ErrorBody),
        (status = 503, description = "`not_ready` or `shutting_down`", body = ErrorBody),
        (status = 500, description = "Model failure", body = ErrorBody),
    ))]
async fn observe_view(
    Acting(engine): Acting,
    Path(id): Path<String>,
    body: JsonOrForm<ObserveViewRequest>,
) -> ApiResult<ObservationStep> {
    let (crop, viewpoint) = match body {
        JsonOrForm::Json(json) => (json.crop.to_input()?, json.viewpoint.map(Into::into)),
        JsonOrForm::Form(form) => {
            let viewpoint = form_viewpoint(&form)?;
            (form.single_crop()?.0, viewpoint)
        }
    };
    Ok(ApiJson(
        engine.observe_view(&id, &crop, viewpoint).await?.into(),
    ))
}

/// The session's current belief.
#[utoipa::path(get, path = "/v1/observe/{id}", tag = "observation", operation_id = "getObservation",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "The fused belief", body = BeliefReport),
        (status = 404, description = "`not_found`: no open session with this id", body = ErrorBody),
    ))]
async fn get_observation(
    Acting(engine): Acting,
    Path(id): Path<String>,
) -> ApiResult<BeliefReport> {
    Ok(ApiJson(engine.observation(&id)?.into()))
}

/// Close the session; one that ends unsure queues its most informative view (`unknown_id`).
#[utoipa::path(delete, path = "/v1/observe/{id}", tag = "observation", operation_id = "closeObservation",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "The final belief", body = ObservationClosed),
        (status = 404, description = "`not_found`: no open session with this id", body = ErrorBody),
    ))]
async fn close_observation(
    Acting(engine): Acting,
    Path(id): Path<String>,
) -> ApiResult<ObservationClosed> {
    Ok(ApiJson(engine.close_observation(&id)?.into()))
}

/// Open a teaching session for one label.
#[utoipa::path(post, path = "/v1/teach", tag = "teaching", operation_id = "openTeach",
    request_body(content = OpenTeachRequest, content_type = "application/json"),
    responses(
        (status = 200, description = "The new session", body = TeachStatus),
        (status = 400, description = "`invalid_label` or `invalid_request` (bad JSON, policy or augmentation)", body = ErrorBody),
        (status = 413, description = "`payload_too_large`", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`: not JSON", body = ErrorBody),
        (status = 429, description = "`overloaded`: too many open sessions; `session_memory_exhausted` (with `Retry-After`): open sessions hold all the memory they may", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn open_teach(
    Acting(engine): Acting,
    ApiJson(request): ApiJson<OpenTeachRequest>,
) -> ApiResult<TeachStatus> {
    Ok(ApiJson(
        engine
            .open_teach(
                request.label.to_label()?,
                request.policy.map(Into::into),
                request.augment.map(Into::into),
            )?
            .into(),
    ))
}

/// Offer captured views (one at a time, as the robot captures them). The answer is the state after the
/// session processed them: whether to capture more, and where.
#[utoipa::path(post, path = "/v1/teach/{id}/views", tag = "teaching", operation_id = "addTeachViews",
    params(
        ("id" = String, Path, description = "Session id from `POST /v1/teach`"),
        ("wait" = Option<bool>, Query, description = "false: answer once the views are accepted, before they are processed (default true)"),
    ),
    request_body(content(
        (TeachViewsRequest = "application/json"),
        (TeachViewsForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "Status after the views", body = TeachStatus),
        (status = 400, description = "`invalid_image` or `invalid_request` (bad body, query or viewpoints)", body = ErrorBody),
        (status = 404, description = "`not_found`: no open session with this id", body = ErrorBody),
        (status = 409, description = "`conflict`: the session is closed", body = ErrorBody),
        (status = 413, description = "`payload_too_large`: body too large, too many views in one session, or more than the whole session memory budget", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`", body = ErrorBody),
        (status = 429, description = "`overloaded`: the inference queue is full; `session_memory_exhausted` (with `Retry-After`): open sessions hold all the memory they may", body = ErrorBody),
        (status = 503, description = "`not_ready` or `shutting_down`", body = ErrorBody),
        (status = 500, description = "Model failure", body = ErrorBody),
    ))]
async fn add_teach_views(
    Acting(engine): Acting,
    Path(id): Path<String>,
    query: Result<axum::extract::Query<TeachViewsQuery>, axum::extract::rejection::QueryRejection>,
    body: JsonOrForm<TeachViewsRequest>,
) -> ApiResult<TeachStatus> {
    let wait = query
        .map_err(|e| Error::InvalidRequest(format!("bad query: {}", e.body_text())))?
        .wait
        .unwrap_or(true);
    let views = match body {
        JsonOrForm::Json(json) => {
            let crops = json
                .crops
                .iter()
                .map(|c| c.to_input())
                .collect::<Result<Vec<_>, Error>>()?;
            with_viewpoints(crops, json.viewpoints.into_iter().map(Into::into).collect())?
        }
        JsonOrForm::Form(form) => {
            let viewpoints = form_viewpoints(&form)?;
            with_viewpoints(form.crops, viewpoints)?
        }
    };
    Ok(ApiJson(
        engine.add_teach_views(&id, views, wait).await?.into(),
    ))
}

/// The session's state, learning curve and whether to capture more.
#[utoipa::path(get, path = "/v1/teach/{id}", tag = "teaching", operation_id = "getTeach",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "Status", body = TeachStatus),
        (status = 404, description = "`not_found`: no open session with this id", body = ErrorBody),
    ))]
async fn teach_status(Acting(engine): Acting, Path(id): Path<String>) -> ApiResult<TeachStatus> {
    Ok(ApiJson(engine.teach_status(&id)?.into()))
}

/// Learn the selected views into the live network and keep them (and only them).
#[utoipa::path(post, path = "/v1/teach/{id}/commit", tag = "teaching", operation_id = "commitTeach",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "What was stored and discarded", body = TeachCommitted),
        (status = 404, description = "`not_found`: no open session with this id", body = ErrorBody),
        (status = 409, description = "`conflict`: closed, without views, or still processing", body = ErrorBody),
        (status = 429, description = "`overloaded`: the learner queue is full", body = ErrorBody),
        (status = 503, description = "`shutting_down`", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn commit_teach(Acting(engine): Acting, Path(id): Path<String>) -> ApiResult<TeachCommitted> {
    Ok(ApiJson(engine.commit_teach(&id).await?.into()))
}

/// Abort the session: nothing is learned or kept.
#[utoipa::path(delete, path = "/v1/teach/{id}", tag = "teaching", operation_id = "abortTeach",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "The final status", body = TeachStatus),
        (status = 404, description = "`not_found`: no open session with this id", body = ErrorBody),
        (status = 409, description = "`conflict`: the session is already closed", body = ErrorBody),
    ))]
async fn abort_teach(Acting(engine): Acting, Path(id): Path<String>) -> ApiResult<TeachStatus> {
    Ok(ApiJson(engine.abort_teach(&id)?.into()))
}

/// Stored views of a category, each with its thumbnail's address.
#[utoipa::path(get, path = "/v1/classes/{category}/views", tag = "views", operation_id = "categoryViews",
    params(("category" = String, Path, description = "The category")),
    responses(
        (status = 200, description = "The views", body = ViewList),
        (status = 404, description = "`not_found`: no stored view of this category", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn category_views(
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
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn instance_views(
    State(engine): State<Engine>,
    Path((category, instance)): Path<(String, String)>,
) -> ApiResult<ViewList> {
    let views = blocking(move || engine.list_views(&category, Some(&instance))).await?;
    Ok(ApiJson(views.into()))
}

/// A non-negative integer of the path or query. The document types them as int64, the widest integer
/// every client has, so larger ones are refused like any other malformed number.
fn int64_number(text: &str) -> Option<u64> {
    text.parse::<u64>()
        .ok()
        .filter(|n| i64::try_from(*n).is_ok())
}

/// A numeric id from the path; a malformed one is `invalid_request`, like every other bad input.
fn numeric_id(what: &str, text: &str) -> Result<u64, Error> {
    int64_number(text)
        .ok_or_else(|| Error::InvalidRequest(format!("`{text}` is not {what} id (a number)")))
}

/// PNG thumbnail of a stored view.
#[utoipa::path(get, path = "/v1/views/{id}/thumbnail", tag = "views", operation_id = "viewThumbnail",
    params(("id" = u64, Path, description = "View id, as in a view list or a learn result")),
    responses(
        (status = 200, description = "The thumbnail", content_type = "image/png", body = Png),
        (status = 400, description = "`invalid_request`: the id is not a number", body = ErrorBody),
        (status = 404, description = "`not_found`: no stored view with this id", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn view_thumbnail(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let id = numeric_id("a view", &id)?;
    let png = blocking(move || engine.view_thumbnail(id)).await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

fn unknown_id(text: &str) -> Result<u64, Error> {
    numeric_id("an unknown", text)
}

/// The unknown queue, newest first: crops the learner called unknown, waiting for a tutor.
#[utoipa::path(get, path = "/v1/unknowns", tag = "unknowns", operation_id = "listUnknowns",
    params(
        ("limit" = Option<u64>, Query, minimum = 1, maximum = 500, description = "Entries per page (default 50)"),
        ("before" = Option<u64>, Query, description = "Only entries older than this id: the previous page's `next_cursor`"),
    ),
    responses(
        (status = 200, description = "One page", body = UnknownPage),
        (status = 400, description = "`invalid_request`: bad `limit`, `before` or an unknown parameter", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn list_unknowns(
    State(engine): State<Engine>,
    axum::extract::RawQuery(query): axum::extract::RawQuery,
) -> ApiResult<UnknownPage> {
    let mut limit = None;
    let mut before = None;
    for pair in query
        .as_deref()
        .unwrap_or("")
        .split('&')
        .filter(|p| !p.is_empty())
    {
        let (key, value) = pair.split_once('=').unwrap_or((pair, ""));
        let number = || {
            int64_number(value).ok_or_else(|| {
                Error::InvalidRequest(format!("`{key}` must be a non-negative integer"))
            })
        };
        match key {
            "limit" => limit = Some(number()? as usize),
            "before" | "cursor" => before = Some(number()?),
            other => {
                return Err(ApiError(Error::InvalidRequest(format!(
                    "unknown query parameter `{other}`; known: limit, before"
                ))))
            }
        }
    }
    let page = blocking(move || engine.list_unknowns(limit, before)).await?;
    Ok(ApiJson(page.into()))
}

/// One queued unknown: when, where from, what the learner answered.
#[utoipa::path(get, path = "/v1/unknowns/{id}", tag = "unknowns", operation_id = "getUnknown",
    params(("id" = u64, Path, description = "Unknown id")),
    responses(
        (status = 200, description = "The entry", body = Unknown),
        (status = 400, description = "`invalid_request`: the id is not a number", body = ErrorBody),
        (status = 404, description = "`unknown_not_found`", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn get_unknown(State(engine): State<Engine>, Path(id): Path<String>) -> ApiResult<Unknown> {
    let id = unknown_id(&id)?;
    Ok(ApiJson(blocking(move || engine.unknown(id)).await?.into()))
}

/// PNG thumbnail of the queued crop.
#[utoipa::path(get, path = "/v1/unknowns/{id}/crop", tag = "unknowns", operation_id = "getUnknownCrop",
    params(("id" = u64, Path, description = "Unknown id")),
    responses(
        (status = 200, description = "The crop", content_type = "image/png", body = Png),
        (status = 400, description = "`invalid_request`: the id is not a number", body = ErrorBody),
        (status = 404, description = "`unknown_not_found`", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn unknown_crop(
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
        (status = 404, description = "`unknown_not_found`", body = ErrorBody),
        (status = 413, description = "`payload_too_large`", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`: not JSON", body = ErrorBody),
        (status = 429, description = "`overloaded`: the learner queue is full", body = ErrorBody),
        (status = 503, description = "`shutting_down`", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn label_unknown(
    Acting(engine): Acting,
    Path(id): Path<String>,
    ApiJson(label): ApiJson<LabelRequest>,
) -> ApiResult<LabelledUnknown> {
    let id = unknown_id(&id)?;
    Ok(ApiJson(
        engine.label_unknown(id, label.to_label()?).await?.into(),
    ))
}

/// Dismiss a queued unknown without learning it.
#[utoipa::path(delete, path = "/v1/unknowns/{id}", tag = "unknowns", operation_id = "dismissUnknown",
    params(("id" = u64, Path, description = "Unknown id")),
    responses(
        (status = 200, description = "The dismissed entry", body = Unknown),
        (status = 400, description = "`invalid_request`: the id is not a number", body = ErrorBody),
        (status = 404, description = "`unknown_not_found`", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn dismiss_unknown(Acting(engine): Acting, Path(id): Path<String>) -> ApiResult<Unknown> {
    let id = unknown_id(&id)?;
    Ok(ApiJson(
        blocking(move || engine.dismiss_unknown(id)).await?.into(),
    ))
}

/// Fit the softmax temperature on the held-out evidence and apply it (persisted).
#[utoipa::path(post, path = "/v1/calibration/fit", tag = "calibration", operation_id = "fitCalibration",
    responses(
        (status = 200, description = "Previous and new temperature, with the calibration at the new one",
            body = CalibrationFit),
        (status = 409, description = "`conflict`: too little evidence, or too few mistakes in it", body = ErrorBody),
        (status = 500, description = "Storage failure", body = ErrorBody),
    ))]
async fn fit_calibration(Acting(engine): Acting) -> ApiResult<CalibrationFit> {
    Ok(ApiJson(engine.fit_calibration().await?.into()))
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use axum::body::Body;
    use axum::http::Method;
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
            Engine::open_with_features(config, crate::features::synthetic_service(16).unwrap())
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
