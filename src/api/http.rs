//! HTTP front-end (axum). Handlers only translate between JSON/multipart and engine calls; all behaviour lives
//! in [`crate::engine`]. Every failure leaves as `{"error": {"code", "message"}}` with a fitting status.

use std::time::Instant;

use axum::extract::Path;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::{Json, Router};
use serde::Serialize;

use super::error::{error_response, ApiError, ApiJson, ApiResult};
use super::wire::{self, JsonOrForm};
use super::{blocking, openapi};
use crate::engine::{Classification, Engine, LearnResult};
use crate::error::Error;
use crate::telemetry::metrics;

pub fn router(engine: Engine) -> Router {
    let body_limit = engine.config().max_body_bytes;
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics_text))
        .route("/openapi.json", get(openapi_document))
        .route("/v1/stats", get(stats))
        .route("/v1/classes", get(list_classes))
        .route("/v1/classes/{category}", delete(forget_category))
        .route("/v1/classes/{category}/{instance}", delete(forget_instance))
        .route("/v1/classify", post(classify))
        .route("/v1/examples", post(learn_examples))
        .route("/v1/corrections", post(correct))
        .route("/v1/observe", post(open_observation))
        .route(
            "/v1/observe/{id}",
            get(get_observation).delete(close_observation),
        )
        .route("/v1/observe/{id}/views", post(observe_view))
        .route("/v1/teach", post(open_teach))
        .route("/v1/teach/{id}", get(teach_status).delete(abort_teach))
        .route("/v1/teach/{id}/views", post(add_teach_views))
        .route("/v1/teach/{id}/commit", post(commit_teach))
        .route("/v1/classes/{category}/views", get(category_views))
        .route(
            "/v1/classes/{category}/{instance}/views",
            get(instance_views),
        )
        .route("/v1/views/{id}/thumbnail", get(view_thumbnail))
        .route("/v1/unknowns", get(list_unknowns))
        .route(
            "/v1/unknowns/{id}",
            get(get_unknown).delete(dismiss_unknown),
        )
        .route("/v1/unknowns/{id}/crop", get(unknown_crop))
        .route("/v1/unknowns/{id}/label", post(label_unknown))
        .route("/v1/calibration/fit", post(fit_calibration))
        .fallback(unknown_route)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(middleware::from_fn(record_metrics))
        .with_state(engine)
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

#[derive(Serialize)]
struct Health {
    status: &'static str,
}

async fn healthz() -> ApiJson<Health> {
    ApiJson(Health { status: "ok" })
}

#[derive(Serialize)]
struct Readiness {
    status: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    reason: Option<String>,
}

async fn readyz(State(engine): State<Engine>) -> Response {
    match engine.readiness() {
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

async fn metrics_text(State(engine): State<Engine>) -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        super::metrics::render(&engine),
    )
        .into_response()
}

async fn openapi_document() -> Json<serde_json::Value> {
    Json(openapi::document())
}

async fn stats(State(engine): State<Engine>) -> ApiResult<crate::engine::StatsReport> {
    Ok(ApiJson(blocking(move || engine.stats()).await?))
}

#[derive(Serialize)]
struct ClassList {
    classes: Vec<crate::engine::ClassInfo>,
}

async fn list_classes(State(engine): State<Engine>) -> ApiResult<ClassList> {
    let classes = blocking(move || engine.classes()).await?;
    Ok(ApiJson(ClassList { classes }))
}

async fn classify(
    State(engine): State<Engine>,
    body: JsonOrForm<wire::ClassifyJson>,
) -> ApiResult<Classification> {
    let (crop, top_k) = match body {
        JsonOrForm::Json(json) => (json.crop.to_input()?, json.top_k),
        JsonOrForm::Form(form) => {
            let top_k = wire::form_usize(&form, "top_k")?;
            (form.single_crop()?.0, top_k)
        }
    };
    Ok(ApiJson(engine.classify(&crop, top_k).await?))
}

#[derive(Serialize)]
struct LearnResults {
    results: Vec<LearnResult>,
}

async fn learn_examples(
    State(engine): State<Engine>,
    body: JsonOrForm<wire::ExamplesJson>,
) -> ApiResult<LearnResults> {
    let examples = match body {
        JsonOrForm::Json(json) => json
            .examples
            .iter()
            .map(|e| Ok((e.crop.to_input()?, e.label.to_label()?)))
            .collect::<Result<Vec<_>, Error>>()?,
        JsonOrForm::Form(form) => {
            // A form carries one label for all of its crops.
            let label = wire::form_label(&form, "")?
                .ok_or_else(|| Error::InvalidLabel("the form has no `category` field".into()))?;
            form.crops
                .into_iter()
                .map(|crop| (crop, label.clone()))
                .collect()
        }
    };
    let results = engine.learn_examples(examples).await?;
    Ok(ApiJson(LearnResults { results }))
}

async fn correct(
    State(engine): State<Engine>,
    body: JsonOrForm<wire::CorrectionJson>,
) -> ApiResult<LearnResult> {
    let (crop, label, predicted) = match body {
        JsonOrForm::Json(json) => (
            json.crop.to_input()?,
            json.label.to_label()?,
            json.predicted.as_ref().map(|p| p.to_label()).transpose()?,
        ),
        JsonOrForm::Form(form) => {
            let label = wire::form_label(&form, "")?
                .ok_or_else(|| Error::InvalidLabel("the form has no `category` field".into()))?;
            let predicted = wire::form_label(&form, "predicted_")?;
            (form.single_crop()?.0, label, predicted)
        }
    };
    Ok(ApiJson(engine.correct(crop, label, predicted).await?))
}

#[derive(Serialize)]
struct ForgetResult {
    nodes_removed: usize,
    views_removed: usize,
}

async fn forget_category(
    State(engine): State<Engine>,
    Path(category): Path<String>,
) -> ApiResult<ForgetResult> {
    let done = engine.forget(&category, None).await?;
    Ok(ApiJson(ForgetResult {
        nodes_removed: done.nodes_removed,
        views_removed: done.views_removed,
    }))
}

async fn forget_instance(
    State(engine): State<Engine>,
    Path((category, instance)): Path<(String, String)>,
) -> ApiResult<ForgetResult> {
    let done = engine.forget(&category, Some(&instance)).await?;
    Ok(ApiJson(ForgetResult {
        nodes_removed: done.nodes_removed,
        views_removed: done.views_removed,
    }))
}

async fn open_observation(
    State(engine): State<Engine>,
    body: axum::body::Bytes,
) -> ApiResult<crate::engine::observe::ObservationOpened> {
    let request: wire::OpenObservationJson = wire::optional_json(&body)?;
    Ok(ApiJson(engine.open_observation(request.policy)?))
}

async fn observe_view(
    State(engine): State<Engine>,
    Path(id): Path<String>,
    body: JsonOrForm<wire::ObserveViewJson>,
) -> ApiResult<crate::engine::observe::ObservationStep> {
    let (crop, viewpoint) = match body {
        JsonOrForm::Json(json) => (json.crop.to_input()?, json.viewpoint),
        JsonOrForm::Form(form) => {
            let viewpoint = wire::form_viewpoint(&form)?;
            (form.single_crop()?.0, viewpoint)
        }
    };
    Ok(ApiJson(engine.observe_view(&id, &crop, viewpoint).await?))
}

async fn get_observation(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> ApiResult<crate::observe::BeliefReport> {
    Ok(ApiJson(engine.observation(&id)?))
}

async fn close_observation(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> ApiResult<crate::engine::observe::ObservationClosed> {
    Ok(ApiJson(engine.close_observation(&id)?))
}

use crate::engine::teach::{TeachCommitted, TeachStatus};

async fn open_teach(
    State(engine): State<Engine>,
    ApiJson(request): ApiJson<wire::OpenTeachJson>,
) -> ApiResult<TeachStatus> {
    Ok(ApiJson(engine.open_teach(
        request.label.to_label()?,
        request.policy,
        request.augment,
    )?))
}

async fn add_teach_views(
    State(engine): State<Engine>,
    Path(id): Path<String>,
    query: Result<
        axum::extract::Query<wire::TeachViewsQuery>,
        axum::extract::rejection::QueryRejection,
    >,
    body: JsonOrForm<wire::TeachViewsJson>,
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
            wire::with_viewpoints(crops, json.viewpoints)?
        }
        JsonOrForm::Form(form) => {
            let viewpoints = wire::form_viewpoints(&form)?;
            wire::with_viewpoints(form.crops, viewpoints)?
        }
    };
    Ok(ApiJson(engine.add_teach_views(&id, views, wait).await?))
}

async fn teach_status(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> ApiResult<TeachStatus> {
    Ok(ApiJson(engine.teach_status(&id)?))
}

async fn commit_teach(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> ApiResult<TeachCommitted> {
    Ok(ApiJson(engine.commit_teach(&id).await?))
}

async fn abort_teach(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> ApiResult<TeachStatus> {
    Ok(ApiJson(engine.abort_teach(&id)?))
}

#[derive(Serialize)]
struct ViewList {
    views: Vec<wire::ViewJson>,
}

async fn category_views(
    State(engine): State<Engine>,
    Path(category): Path<String>,
) -> ApiResult<ViewList> {
    let views = blocking(move || engine.list_views(&category, None)).await?;
    Ok(ApiJson(ViewList {
        views: views.into_iter().map(wire::ViewJson::from).collect(),
    }))
}

async fn instance_views(
    State(engine): State<Engine>,
    Path((category, instance)): Path<(String, String)>,
) -> ApiResult<ViewList> {
    let views = blocking(move || engine.list_views(&category, Some(&instance))).await?;
    Ok(ApiJson(ViewList {
        views: views.into_iter().map(wire::ViewJson::from).collect(),
    }))
}

async fn view_thumbnail(
    State(engine): State<Engine>,
    Path(id): Path<u64>,
) -> Result<Response, ApiError> {
    let png = blocking(move || engine.view_thumbnail(id)).await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

use crate::engine::unknowns::LabelledUnknown;

fn unknown_id(text: &str) -> Result<u64, Error> {
    text.parse()
        .map_err(|_| Error::InvalidRequest(format!("`{text}` is not an unknown id (a number)")))
}

async fn list_unknowns(
    State(engine): State<Engine>,
    axum::extract::RawQuery(query): axum::extract::RawQuery,
) -> ApiResult<wire::UnknownPageJson> {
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
            value.parse::<u64>().map_err(|_| {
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

async fn get_unknown(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> ApiResult<wire::UnknownJson> {
    let id = unknown_id(&id)?;
    Ok(ApiJson(blocking(move || engine.unknown(id)).await?.into()))
}

async fn unknown_crop(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let id = unknown_id(&id)?;
    let png = blocking(move || engine.unknown_crop_png(id)).await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

async fn label_unknown(
    State(engine): State<Engine>,
    Path(id): Path<String>,
    ApiJson(label): ApiJson<wire::LabelJson>,
) -> ApiResult<LabelledUnknown> {
    let id = unknown_id(&id)?;
    Ok(ApiJson(engine.label_unknown(id, label.to_label()?).await?))
}

async fn dismiss_unknown(
    State(engine): State<Engine>,
    Path(id): Path<String>,
) -> ApiResult<wire::UnknownJson> {
    let id = unknown_id(&id)?;
    Ok(ApiJson(
        blocking(move || engine.dismiss_unknown(id)).await?.into(),
    ))
}

async fn fit_calibration(
    State(engine): State<Engine>,
) -> ApiResult<crate::engine::calibration::CalibrationFit> {
    Ok(ApiJson(blocking(move || engine.fit_calibration()).await?))
}
