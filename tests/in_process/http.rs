//! The HTTP router in process (`tower::ServiceExt::oneshot`, no socket): status codes and stable error
//! codes per error class, JSON and multipart bodies, and the operational endpoints.

use axum::body::Body;
use axum::http::{header, Method, Request, StatusCode};
use axum::Router;
use base64::Engine as _;
use serde_json::{json, Value};
use tower::ServiceExt;

use crate::support::*;

struct Reply {
    status: StatusCode,
    content_type: String,
    body: Vec<u8>,
}

impl Reply {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "{e}: {} {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    /// The stable code of an error reply, after checking the status it came with.
    fn error(&self, status: StatusCode) -> String {
        assert_eq!(
            self.status,
            status,
            "{}",
            String::from_utf8_lossy(&self.body)
        );
        let body = self.json();
        assert!(body["error"]["message"].is_string(), "{body}");
        body["error"]["code"].as_str().unwrap().to_owned()
    }

    fn ok(&self) -> Value {
        assert_eq!(
            self.status,
            StatusCode::OK,
            "{}",
            String::from_utf8_lossy(&self.body)
        );
        self.json()
    }
}

async fn send(app: &Router, request: Request<Body>) -> Reply {
    let response = app.clone().oneshot(request).await.unwrap();
    let status = response.status();
    let content_type = response
        .headers()
        .get(header::CONTENT_TYPE)
        .map(|v| v.to_str().unwrap().to_owned())
        .unwrap_or_default();
    let body = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap()
        .to_vec();
    Reply {
        status,
        content_type,
        body,
    }
}

fn empty(method: Method, uri: &str) -> Request<Body> {
    Request::builder()
        .method(method)
        .uri(uri)
        .body(Body::empty())
        .unwrap()
}

fn with_json(method: Method, uri: &str, body: &Value) -> Request<Body> {
    raw(
        method,
        uri,
        "application/json",
        body.to_string().into_bytes(),
    )
}

fn raw(method: Method, uri: &str, content_type: &str, body: Vec<u8>) -> Request<Body> {
    Request::builder()
        .method(method)
        .uri(uri)
        .header(header::CONTENT_TYPE, content_type)
        .body(Body::from(body))
        .unwrap()
}

const BOUNDARY: &str = "lore-test-boundary";

/// A multipart body: `(name, Some(bytes))` file parts and `(name, None)`-less text fields.
fn multipart(uri: &str, files: &[(&str, Vec<u8>)], fields: &[(&str, &str)]) -> Request<Body> {
    let mut body = Vec::new();
    for (name, bytes) in files {
        body.extend(
            format!(
                "--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"; \
                 filename=\"{name}.png\"\r\nContent-Type: image/png\r\n\r\n"
            )
            .into_bytes(),
        );
        body.extend(bytes);
        body.extend(b"\r\n");
    }
    for (name, value) in fields {
        body.extend(
            format!(
                "--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n{value}\r\n"
            )
            .into_bytes(),
        );
    }
    body.extend(format!("--{BOUNDARY}--\r\n").into_bytes());
    raw(
        Method::POST,
        uri,
        &format!("multipart/form-data; boundary={BOUNDARY}"),
        body,
    )
}

fn b64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

fn crop_json(category: &str, view: u32) -> Value {
    json!({"rgb": b64(&png(category, view))})
}

fn examples_json(categories: &[&str]) -> Value {
    let examples: Vec<Value> = categories
        .iter()
        .flat_map(|c| {
            TAUGHT_VIEWS.map(|v| json!({"crop": crop_json(c, v), "label": {"category": c}}))
        })
        .collect();
    json!({ "examples": examples })
}

async fn taught_router() -> (TestEngine, Router) {
    let engine = taught().await;
    let app = lore::api::http::router(engine.engine());
    (engine, app)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operational_endpoints_answer() {
    let engine = open();
    let app = lore::api::http::router(engine.engine());
    assert_eq!(
        send(&app, empty(Method::GET, "/healthz")).await.ok(),
        json!({"status": "ok"})
    );
    assert_eq!(
        send(&app, empty(Method::GET, "/readyz")).await.ok()["status"],
        "ready"
    );

    let metrics = send(&app, empty(Method::GET, "/metrics")).await;
    assert_eq!(metrics.status, StatusCode::OK);
    assert!(metrics.content_type.starts_with("text/plain"));
    let text = String::from_utf8(metrics.body).unwrap();
    assert!(text.contains("lore_model_info"), "{text}");
    assert!(text.contains("lore_http_requests_total"), "{text}");

    let openapi = send(&app, empty(Method::GET, "/openapi.json")).await;
    assert!(openapi.content_type.starts_with("application/json"));
    let document = openapi.ok();
    assert!(document["openapi"].as_str().unwrap().starts_with('3'));
    assert!(document["paths"]["/v1/classify"].is_object(), "{document}");
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn learning_and_classifying_with_json_and_multipart() {
    let engine = open();
    let app = lore::api::http::router(engine.engine());
    let learned = send(
        &app,
        with_json(Method::POST, "/v1/examples", &examples_json(&TAUGHT)),
    )
    .await
    .ok();
    assert_eq!(learned["results"].as_array().unwrap().len(), 8);

    // A form carries one label for all of its crops.
    let learned = send(
        &app,
        multipart(
            "/v1/examples",
            &[("rgb", png(NOVEL, 0)), ("rgb", png(NOVEL, 2))],
            &[("category", NOVEL)],
        ),
    )
    .await
    .ok();
    assert_eq!(learned["results"].as_array().unwrap().len(), 2);

    let answer = send(
        &app,
        with_json(
            Method::POST,
            "/v1/classify",
            &json!({"crop": crop_json("ball", 1), "top_k": 2}),
        ),
    )
    .await
    .ok();
    assert_eq!(answer["category"], "ball", "{answer}");
    assert_eq!(answer["top_k"].as_array().unwrap().len(), 2);

    let answer = send(
        &app,
        multipart("/v1/classify", &[("rgb", png(NOVEL, 1))], &[("top_k", "1")]),
    )
    .await
    .ok();
    assert_eq!(answer["category"], NOVEL, "{answer}");

    let classes = send(&app, empty(Method::GET, "/v1/classes")).await.ok();
    assert_eq!(classes["classes"].as_array().unwrap().len(), 3);
    let stats = send(&app, empty(Method::GET, "/v1/stats")).await.ok();
    assert_eq!(stats["stored_views"], 10);
    assert_eq!(stats["accuracy"]["classifications"], 2);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn routing_errors_have_their_codes() {
    let (engine, app) = taught_router().await;
    let reply = send(&app, empty(Method::GET, "/v1/nothing-here")).await;
    assert_eq!(reply.error(StatusCode::NOT_FOUND), "not_found");
    let reply = send(&app, empty(Method::GET, "/v1/classify")).await;
    assert_eq!(
        reply.error(StatusCode::METHOD_NOT_ALLOWED),
        "method_not_allowed"
    );
    let reply = send(
        &app,
        raw(Method::POST, "/v1/classify", "text/plain", b"ball".to_vec()),
    )
    .await;
    assert_eq!(
        reply.error(StatusCode::UNSUPPORTED_MEDIA_TYPE),
        "unsupported_media_type"
    );
    let reply = send(&app, empty(Method::POST, "/v1/classify")).await;
    assert_eq!(
        reply.error(StatusCode::UNSUPPORTED_MEDIA_TYPE),
        "unsupported_media_type"
    );
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_are_refused_with_their_codes_and_change_nothing() {
    let (engine, app) = taught_router().await;
    let before = engine.stats().unwrap();
    let bad_request = [
        // Not JSON at all.
        raw(
            Method::POST,
            "/v1/classify",
            "application/json",
            b"{not json".to_vec(),
        ),
        // A field the endpoint does not know.
        with_json(
            Method::POST,
            "/v1/classify",
            &json!({"crop": crop_json("ball", 1), "colour": "red"}),
        ),
        with_json(
            Method::POST,
            "/v1/classify",
            &json!({"crop": crop_json("ball", 1), "top_k": 0}),
        ),
        // A multipart form without a crop.
        multipart("/v1/classify", &[], &[("top_k", "1")]),
        multipart(
            "/v1/classify",
            &[("rgb", png("ball", 1))],
            &[("top_k", "many")],
        ),
        empty(Method::GET, "/v1/unknowns?limit=0"),
        empty(Method::GET, "/v1/unknowns?colour=red"),
        empty(Method::GET, "/v1/unknowns/not-a-number"),
    ];
    for request in bad_request {
        let uri = request.uri().to_string();
        let reply = send(&app, request).await;
        assert_eq!(
            reply.error(StatusCode::BAD_REQUEST),
            "invalid_request",
            "{uri}"
        );
    }

    let invalid_image = [
        with_json(
            Method::POST,
            "/v1/classify",
            &json!({"crop": {"rgb": "***not base64***"}}),
        ),
        with_json(
            Method::POST,
            "/v1/classify",
            &json!({"crop": {"rgb": b64(b"not an image")}}),
        ),
        multipart(
            "/v1/examples",
            &[("rgb", b"not an image".to_vec())],
            &[("category", "ball")],
        ),
    ];
    for request in invalid_image {
        let reply = send(&app, request).await;
        assert_eq!(reply.error(StatusCode::BAD_REQUEST), "invalid_image");
    }

    let invalid_label = [
        with_json(
            Method::POST,
            "/v1/examples",
            &json!({"examples": [{"crop": crop_json("ball", 1), "label": {"category": ""}}]}),
        ),
        multipart("/v1/examples", &[("rgb", png("ball", 1))], &[]),
        multipart(
            "/v1/examples",
            &[("rgb", png("ball", 1))],
            &[("instance", "red")],
        ),
        with_json(
            Method::POST,
            "/v1/corrections",
            &json!({"crop": crop_json("ball", 1), "label": {"category": ""}}),
        ),
    ];
    for request in invalid_label {
        let reply = send(&app, request).await;
        assert_eq!(reply.error(StatusCode::BAD_REQUEST), "invalid_label");
    }

    let after = engine.stats().unwrap();
    assert_eq!(after.nodes, before.nodes);
    assert_eq!(after.stored_views, before.stored_views);
    assert_eq!(after.accuracy.corrections, 0);
    assert_eq!(after.unknowns.queued, 0);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_bodies_are_refused() {
    let engine = open_with(|c| {
        c.max_body_bytes = 64 * 1024;
        c.max_examples_per_request = 2;
    });
    let app = lore::api::http::router(engine.engine());
    let big = vec![7u8; 100 * 1024];
    let reply = send(
        &app,
        with_json(
            Method::POST,
            "/v1/classify",
            &json!({"crop": {"rgb": b64(&big)}}),
        ),
    )
    .await;
    assert_eq!(
        reply.error(StatusCode::PAYLOAD_TOO_LARGE),
        "payload_too_large"
    );
    let reply = send(&app, multipart("/v1/classify", &[("rgb", big)], &[])).await;
    assert_eq!(
        reply.error(StatusCode::PAYLOAD_TOO_LARGE),
        "payload_too_large"
    );
    let three = multipart(
        "/v1/examples",
        &[
            ("rgb", png("ball", 1)),
            ("rgb", png("ball", 3)),
            ("rgb", png("ball", 5)),
        ],
        &[("category", "ball")],
    );
    let reply = send(&app, three).await;
    assert_eq!(
        reply.error(StatusCode::PAYLOAD_TOO_LARGE),
        "payload_too_large"
    );
    assert_eq!(engine.stats().unwrap().stored_views, 0);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn conflicts_and_missing_things() {
    let (engine, app) = taught_router().await;
    let reply = send(&app, empty(Method::POST, "/v1/calibration/fit")).await;
    assert_eq!(reply.error(StatusCode::CONFLICT), "conflict");

    for uri in ["/v1/unknowns/12345", "/v1/unknowns/12345/crop"] {
        let reply = send(&app, empty(Method::GET, uri)).await;
        assert_eq!(
            reply.error(StatusCode::NOT_FOUND),
            "unknown_not_found",
            "{uri}"
        );
    }
    let reply = send(&app, empty(Method::DELETE, "/v1/unknowns/12345")).await;
    assert_eq!(reply.error(StatusCode::NOT_FOUND), "unknown_not_found");
    for (method, uri) in [
        (Method::GET, "/v1/observe/nope"),
        (Method::DELETE, "/v1/observe/nope"),
        (Method::GET, "/v1/teach/nope"),
        (Method::POST, "/v1/teach/nope/commit"),
        (Method::GET, "/v1/classes/nothing/views"),
        (Method::GET, "/v1/views/999999/thumbnail"),
        (Method::DELETE, "/v1/classes/nothing"),
    ] {
        let reply = send(&app, empty(method, uri)).await;
        assert_eq!(reply.error(StatusCode::NOT_FOUND), "not_found", "{uri}");
    }

    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_unknown_queue_over_http() {
    // A learner that knows nothing calls every crop unknown.
    let engine = open();
    let app = lore::api::http::router(engine.engine());
    let answer = send(
        &app,
        with_json(
            Method::POST,
            "/v1/classify",
            &json!({"crop": crop_json(NOVEL, 0)}),
        ),
    )
    .await
    .ok();
    assert_eq!(answer["unknown"], true, "{answer}");
    let first = answer["unknown_id"].as_u64().unwrap();
    let second = send(
        &app,
        multipart("/v1/classify", &[("rgb", png(NOVEL, 1))], &[]),
    )
    .await
    .ok()["unknown_id"]
        .as_u64()
        .unwrap();

    let page = send(&app, empty(Method::GET, "/v1/unknowns?limit=1"))
        .await
        .ok();
    assert_eq!(page["total"], 2);
    assert_eq!(page["unknowns"][0]["id"], second);
    assert_eq!(
        page["unknowns"][0]["crop"],
        format!("/v1/unknowns/{second}/crop")
    );
    let cursor = page["next_cursor"].as_u64().unwrap();
    let older = send(
        &app,
        empty(
            Method::GET,
            &format!("/v1/unknowns?limit=1&before={cursor}"),
        ),
    )
    .await
    .ok();
    assert_eq!(older["unknowns"][0]["id"], first);
    assert!(older.get("next_cursor").is_none(), "{older}");

    let crop = send(
        &app,
        empty(Method::GET, &format!("/v1/unknowns/{first}/crop")),
    )
    .await;
    assert_eq!(crop.status, StatusCode::OK);
    assert_eq!(crop.content_type, "image/png");
    assert!(image::load_from_memory(&crop.body).is_ok());

    let reply = send(
        &app,
        with_json(
            Method::POST,
            &format!("/v1/unknowns/{first}/label"),
            &json!({"category": ""}),
        ),
    )
    .await;
    assert_eq!(reply.error(StatusCode::BAD_REQUEST), "invalid_label");
    let labelled = send(
        &app,
        with_json(
            Method::POST,
            &format!("/v1/unknowns/{first}/label"),
            &json!({"category": NOVEL}),
        ),
    )
    .await
    .ok();
    assert_eq!(labelled["label"]["category"], NOVEL);
    let dismissed = send(
        &app,
        empty(Method::DELETE, &format!("/v1/unknowns/{second}")),
    )
    .await
    .ok();
    assert_eq!(dismissed["id"], second);
    let page = send(&app, empty(Method::GET, "/v1/unknowns")).await.ok();
    assert_eq!(page["total"], 0);
    let reply = send(
        &app,
        with_json(
            Method::POST,
            &format!("/v1/unknowns/{first}/label"),
            &json!({"category": NOVEL}),
        ),
    )
    .await;
    assert_eq!(reply.error(StatusCode::NOT_FOUND), "unknown_not_found");
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn observation_and_teaching_over_http() {
    let (engine, app) = taught_router().await;
    let opened = send(&app, empty(Method::POST, "/v1/observe")).await.ok();
    let id = opened["id"].as_str().unwrap().to_owned();
    let reply = send(
        &app,
        with_json(
            Method::POST,
            "/v1/observe",
            &json!({"policy": {"max_views": 0}}),
        ),
    )
    .await;
    assert_eq!(reply.error(StatusCode::BAD_REQUEST), "invalid_request");

    let step = send(
        &app,
        multipart(
            &format!("/v1/observe/{id}/views"),
            &[("rgb", png("ball", 1))],
            &[("azimuth_deg", "0"), ("elevation_deg", "10")],
        ),
    )
    .await
    .ok();
    assert_eq!(step["view_category"], "ball", "{step}");
    let reply = send(
        &app,
        multipart(
            &format!("/v1/observe/{id}/views"),
            &[("rgb", png("ball", 3))],
            &[("azimuth_deg", "0")],
        ),
    )
    .await;
    assert_eq!(reply.error(StatusCode::BAD_REQUEST), "invalid_request");
    let step = send(
        &app,
        with_json(
            Method::POST,
            &format!("/v1/observe/{id}/views"),
            &json!({"crop": crop_json("ball", 3)}),
        ),
    )
    .await
    .ok();
    assert_eq!(step["views"], 2, "{step}");
    let belief = send(&app, empty(Method::GET, &format!("/v1/observe/{id}")))
        .await
        .ok();
    assert_eq!(belief["category"], "ball");
    let closed = send(&app, empty(Method::DELETE, &format!("/v1/observe/{id}")))
        .await
        .ok();
    assert_eq!(closed["views"], 2);

    let opened = send(
        &app,
        with_json(
            Method::POST,
            "/v1/teach",
            &json!({"label": {"category": NOVEL}, "policy": {"patience": 2}}),
        ),
    )
    .await
    .ok();
    let id = opened["id"].as_str().unwrap().to_owned();
    let reply = send(
        &app,
        with_json(
            Method::POST,
            "/v1/teach",
            &json!({"label": {"category": NOVEL}, "policy": {"patience": 0}}),
        ),
    )
    .await;
    assert_eq!(reply.error(StatusCode::BAD_REQUEST), "invalid_request");
    let status = send(
        &app,
        multipart(
            &format!("/v1/teach/{id}/views"),
            &[("rgb", png(NOVEL, 0)), ("rgb", png(NOVEL, 1))],
            &[],
        ),
    )
    .await
    .ok();
    assert_eq!(status["captured"], 2, "{status}");
    let status = send(
        &app,
        with_json(
            Method::POST,
            &format!("/v1/teach/{id}/views?wait=true"),
            &json!({"crops": [crop_json(NOVEL, 2)], "viewpoints": [{"azimuth_deg": 0.0, "elevation_deg": 0.0}, {"azimuth_deg": 90.0, "elevation_deg": 0.0}]}),
        ),
    )
    .await;
    assert_eq!(status.error(StatusCode::BAD_REQUEST), "invalid_request");
    let status = send(&app, empty(Method::GET, &format!("/v1/teach/{id}")))
        .await
        .ok();
    assert_eq!(status["captured"], 2);
    let committed = send(&app, empty(Method::POST, &format!("/v1/teach/{id}/commit")))
        .await
        .ok();
    assert_eq!(committed["captured"], 2);
    let stored = committed["stored"].as_u64().unwrap();

    let views = send(
        &app,
        empty(Method::GET, &format!("/v1/classes/{NOVEL}/views")),
    )
    .await
    .ok();
    let views = views["views"].as_array().unwrap();
    assert_eq!(views.len() as u64, stored);
    let thumbnail_path = views[0]["thumbnail"].as_str().unwrap();
    let thumbnail = send(&app, empty(Method::GET, thumbnail_path)).await;
    assert_eq!(thumbnail.status, StatusCode::OK);
    assert_eq!(thumbnail.content_type, "image/png");

    let forgotten = send(&app, empty(Method::DELETE, &format!("/v1/classes/{NOVEL}")))
        .await
        .ok();
    assert_eq!(forgotten["views_removed"], stored);
    engine.shutdown().await;
}

/// The OpenAPI document is the wire contract robots, tutors and the console are written against: any change
/// to it, from a renamed field to a reordered schema, shows up here first. After an intended change, record
/// the new document with `LORE_RECORD_OPENAPI=1` and review the diff of `tests/fixtures/openapi.json`.
#[test]
fn openapi_document_is_the_recorded_contract() {
    let recorded_path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/openapi.json");
    let served = lore::api::http::document()
        .to_pretty_json()
        .expect("the document serialises");
    if std::env::var_os("LORE_RECORD_OPENAPI").is_some() {
        std::fs::write(recorded_path, format!("{served}\n")).expect("record the document");
    }
    let recorded = std::fs::read_to_string(recorded_path).expect("tests/fixtures/openapi.json");
    assert!(
        recorded.trim_end() == served,
        "/openapi.json differs from tests/fixtures/openapi.json; if the change is intended, re-record it \
         with LORE_RECORD_OPENAPI=1 and review the diff"
    );
}
