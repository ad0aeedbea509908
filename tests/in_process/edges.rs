//! Inputs at the edges of the contract: labels that would display as something else, malformed requests of
//! every kind (each answered with the documented error body), undecodable gRPC messages, out-of-range
//! policies, and readiness when a part of the engine is unusable.

use axum::body::Body;
use axum::http::{header, Method, Request, StatusCode};
use axum::Router;
use base64::Engine as _;
use lore::api::grpc::{Recognition, RecognitionServer, RecognitionService};
use lore::store::learner::{Alongside, JournalEntry, LearnerStore};
use lore::store::Store;
use lore_proto::pb;
use serde_json::{json, Value};
use tonic::{Code, Status};
use tower::ServiceExt;

use crate::support::*;

async fn send(app: &Router, request: Request<Body>) -> (StatusCode, Value) {
    let response = app.clone().oneshot(request).await.unwrap();
    let status = response.status();
    let body = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    let value = serde_json::from_slice(&body).unwrap_or_else(|e| {
        panic!(
            "{status}: the body is not JSON ({e}): {:?}",
            String::from_utf8_lossy(&body)
        )
    });
    (status, value)
}

fn request(method: Method, uri: &str, content_type: Option<&str>, body: Vec<u8>) -> Request<Body> {
    let mut builder = Request::builder().method(method).uri(uri);
    if let Some(content_type) = content_type {
        builder = builder.header(header::CONTENT_TYPE, content_type);
    }
    builder.body(Body::from(body)).unwrap()
}

fn post_json(uri: &str, body: &Value) -> Request<Body> {
    request(
        Method::POST,
        uri,
        Some("application/json"),
        body.to_string().into_bytes(),
    )
}

const BOUNDARY: &str = "edge-boundary";

/// A multipart body of one `rgb` file and text fields given as raw bytes.
fn multipart(uri: &str, rgb: &[u8], fields: &[(&str, &[u8])]) -> Request<Body> {
    let mut body = Vec::new();
    body.extend(
        format!(
            "--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"rgb\"; filename=\"rgb.png\"\r\n\
             Content-Type: image/png\r\n\r\n"
        )
        .into_bytes(),
    );
    body.extend(rgb);
    body.extend(b"\r\n");
    for (name, value) in fields {
        body.extend(
            format!("--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n")
                .into_bytes(),
        );
        body.extend(*value);
        body.extend(b"\r\n");
    }
    body.extend(format!("--{BOUNDARY}--\r\n").into_bytes());
    request(
        Method::POST,
        uri,
        Some(&format!("multipart/form-data; boundary={BOUNDARY}")),
        body,
    )
}

fn b64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

fn example(category: &str, instance: Option<&str>) -> Value {
    json!({"examples": [{
        "crop": {"rgb": b64(&png("ball", 0))},
        "label": {"category": category, "instance": instance},
    }]})
}

/// The documented error body's code, after checking the status and that the message names no Rust type.
fn error_code(status: StatusCode, body: &Value, expected: StatusCode, what: &str) -> String {
    assert_eq!(status, expected, "{what}: {body}");
    let message = body["error"]["message"]
        .as_str()
        .unwrap_or_else(|| panic!("{what}: no message in {body}"));
    for rust in [
        "::",
        "usize",
        "u32",
        "u64",
        "struct ",
        "Json",
        "String",
        "alloc",
        "Rejection",
    ] {
        assert!(!message.contains(rust), "{what}: `{rust}` in {message:?}");
    }
    assert!(message.chars().count() < 400, "{what}: {message:?}");
    body["error"]["code"]
        .as_str()
        .unwrap_or_else(|| panic!("{what}: no code in {body}"))
        .to_owned()
}

const BAD_LABELS: [&str; 12] = [
    "ball\n",
    "ba\u{0}ll",
    "\u{1b}[31mball",
    "\u{202E}llab",
    "ball\u{2066}",
    "ba\u{200B}ll",
    " ball",
    "ball ",
    "a/b",
    "a\\b",
    "..",
    ".",
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn labels_that_display_as_something_else_are_refused_on_every_path() {
    let engine = taught().await;
    let app = lore::api::http::router(engine.engine());
    let long = "x".repeat(129);
    let mut bad: Vec<&str> = BAD_LABELS.to_vec();
    bad.push(&long);

    for label in &bad {
        for body in [example(label, None), example("ball", Some(label))] {
            let (status, reply) = send(&app, post_json("/v1/examples", &body)).await;
            let code = error_code(status, &reply, StatusCode::BAD_REQUEST, label);
            assert_eq!(code, "invalid_label", "{label:?}");
        }
        let correction =
            json!({"crop": {"rgb": b64(&png("ball", 1))}, "label": {"category": label}});
        let (status, reply) = send(&app, post_json("/v1/corrections", &correction)).await;
        assert_eq!(
            error_code(status, &reply, StatusCode::BAD_REQUEST, label),
            "invalid_label"
        );
        let teach = json!({"label": {"category": label}});
        let (status, reply) = send(&app, post_json("/v1/teach", &teach)).await;
        assert_eq!(
            error_code(status, &reply, StatusCode::BAD_REQUEST, label),
            "invalid_label"
        );
        let form = multipart(
            "/v1/examples",
            &png("ball", 0),
            &[("category", label.as_bytes())],
        );
        let (status, reply) = send(&app, form).await;
        assert_eq!(
            error_code(status, &reply, StatusCode::BAD_REQUEST, label),
            "invalid_label"
        );
    }

    // A multipart label is decoded strictly: invalid UTF-8 is refused, not learned as U+FFFD.
    let form = multipart(
        "/v1/examples",
        &png("ball", 0),
        &[("category", b"ba\xffll")],
    );
    let (status, reply) = send(&app, form).await;
    assert_eq!(
        error_code(status, &reply, StatusCode::BAD_REQUEST, "invalid UTF-8"),
        "invalid_label"
    );

    // The longest label allowed, and labels of other scripts, are learned.
    let longest = "y".repeat(128);
    for label in [longest.as_str(), "玩具车", "Tasse (blau)"] {
        let (status, reply) = send(&app, post_json("/v1/examples", &example(label, None))).await;
        assert_eq!(status, StatusCode::OK, "{label}: {reply}");
    }

    // gRPC refuses the same labels with the same stable code.
    let service = RecognitionService::new(engine.engine());
    for label in &bad {
        let request = pb::LearnExamplesRequest {
            examples: vec![pb::LabelledCrop {
                crop: Some(pb::Crop {
                    rgb: Some(pb::Image {
                        data: Some(pb::image::Data::Encoded(png("ball", 0))),
                    }),
                    ..Default::default()
                }),
                label: Some(pb::Label {
                    category: label.to_string(),
                    ..Default::default()
                }),
            }],
        };
        let status = service
            .learn_examples(tonic::Request::new(request))
            .await
            .expect_err(label);
        assert_eq!(
            codes(status),
            (Code::InvalidArgument, "invalid_label".into()),
            "{label:?}"
        );
    }

    // Nothing of it was learned.
    let (status, classes) = send(&app, request(Method::GET, "/v1/classes", None, vec![])).await;
    assert_eq!(status, StatusCode::OK);
    let names: Vec<&str> = classes["classes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["category"].as_str().unwrap())
        .collect();
    for label in &bad {
        assert!(!names.contains(label), "{label:?} was learned");
    }
    engine.shutdown().await;
}

fn codes(status: Status) -> (Code, String) {
    let code = status
        .metadata()
        .get("lore-error-code")
        .map(|v| v.to_str().unwrap().to_owned())
        .unwrap_or_default();
    (status.code(), code)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_legacy_label_too_long_for_a_url_can_still_be_forgotten() {
    // A store written before labels were limited: its learner journal holds a 100 KB category, written
    // through the store layer as the old code did.
    let engine = taught().await;
    let vector = engine.perceive(&crop("checker", 0)).await.unwrap().vector;
    let dir = engine.shutdown().await;
    let legacy = "L".repeat(100_000);
    {
        let store = Store::open(dir.path()).unwrap();
        let learner = LearnerStore::open(&store).unwrap();
        learner
            .append(
                &[JournalEntry::Learn {
                    vector,
                    label: label(&legacy),
                }],
                &[],
                &Alongside::default(),
            )
            .unwrap();
    }
    let engine = wrap(reopen(&dir, |_| {}), dir);
    let app = lore::api::http::router(engine.engine());
    let known = |classes: &Value| {
        classes["classes"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c["category"] == legacy.as_str())
    };
    let (_, classes) = send(&app, request(Method::GET, "/v1/classes", None, vec![])).await;
    assert!(known(&classes), "the legacy label opens with the store");

    // A path that long (as long as a URI may be at all) is refused with the documented body, pointing at the
    // body form.
    let uri = format!("/v1/classes/{}", &legacy[..60_000]);
    let (status, reply) = send(&app, request(Method::DELETE, &uri, None, vec![])).await;
    assert_eq!(
        error_code(status, &reply, StatusCode::URI_TOO_LONG, "long path"),
        "uri_too_long"
    );
    assert!(known(
        &send(&app, request(Method::GET, "/v1/classes", None, vec![]))
            .await
            .1
    ));

    let (status, reply) = send(
        &app,
        post_json("/v1/classes:forget", &json!({"category": legacy})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{reply}");
    assert!(reply["nodes_removed"].as_u64().unwrap() >= 1, "{reply}");
    let (_, classes) = send(&app, request(Method::GET, "/v1/classes", None, vec![])).await;
    assert!(!known(&classes), "forgotten");

    // Forgetting by body still refuses blanks and unknown labels, with the usual codes.
    let (status, reply) = send(
        &app,
        post_json("/v1/classes:forget", &json!({"category": " "})),
    )
    .await;
    assert_eq!(
        error_code(status, &reply, StatusCode::BAD_REQUEST, "blank"),
        "invalid_label"
    );
    let (status, reply) = send(
        &app,
        post_json("/v1/classes:forget", &json!({"category": legacy})),
    )
    .await;
    assert_eq!(
        error_code(status, &reply, StatusCode::NOT_FOUND, "again"),
        "not_found"
    );
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_malformed_request_gets_the_documented_error_body() {
    let engine = taught().await;
    let app = lore::api::http::router(engine.engine());
    let teach = json!({"label": {"category": "cup"}});
    let (status, opened) = send(&app, post_json("/v1/teach", &teach)).await;
    assert_eq!(status, StatusCode::OK, "{opened}");
    let session = opened["id"].as_str().unwrap().to_owned();
    let long_key = "k".repeat(300);
    let long_value = "v".repeat(300);

    let json_type = Some("application/json");
    let cases: Vec<(&str, Request<Body>, StatusCode, &str)> = vec![
        (
            "non-numeric view id",
            request(Method::GET, "/v1/views/abc/thumbnail", None, vec![]),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "view id not UTF-8",
            request(Method::GET, "/v1/views/%ff/thumbnail", None, vec![]),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "session id not UTF-8",
            request(Method::GET, "/v1/teach/%ff%fe", None, vec![]),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "category not UTF-8",
            request(Method::DELETE, "/v1/classes/%c3%28", None, vec![]),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "bad query value",
            request(
                Method::POST,
                &format!("/v1/teach/{session}/views?wait=perhaps"),
                json_type,
                json!({"crops": [{"rgb": b64(&png("ball", 0))}]})
                    .to_string()
                    .into_bytes(),
            ),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "array for an object",
            post_json("/v1/teach", &json!([{"category": "cup"}, null, null])),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "number for a label",
            post_json("/v1/teach", &json!({"label": 5})),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "negative count",
            post_json(
                "/v1/teach",
                &json!({"label": {"category": "cup"}, "policy": {"min_views": -3}}),
            ),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "long unknown field",
            post_json(
                "/v1/teach",
                &json!({"label": {"category": "cup"}, long_key.clone(): 1}),
            ),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "long string for a number",
            post_json(
                "/v1/classify",
                &json!({"crop": {"rgb": b64(&png("ball", 0))}, "top_k": long_value.clone()}),
            ),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "truncated JSON",
            request(
                Method::POST,
                "/v1/teach",
                json_type,
                b"{\"label\":".to_vec(),
            ),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "no content type",
            request(
                Method::POST,
                "/v1/teach",
                None,
                teach.to_string().into_bytes(),
            ),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
        ),
        (
            "broken multipart",
            request(
                Method::POST,
                "/v1/examples",
                Some("multipart/form-data; boundary=x"),
                b"--x\r\nnot a part".to_vec(),
            ),
            StatusCode::BAD_REQUEST,
            "invalid_request",
        ),
        (
            "long path",
            request(
                Method::GET,
                &format!("/v1/classes/{}/views", "c".repeat(20_000)),
                None,
                vec![],
            ),
            StatusCode::URI_TOO_LONG,
            "uri_too_long",
        ),
        (
            "unknown route with a long path",
            request(
                Method::GET,
                &format!("/v2/{}", "p".repeat(2_000)),
                None,
                vec![],
            ),
            StatusCode::NOT_FOUND,
            "not_found",
        ),
    ];
    for (what, request, status, code) in cases {
        let (got, body) = send(&app, request).await;
        assert_eq!(error_code(got, &body, status, what), code, "{what}: {body}");
        let message = body["error"]["message"].as_str().unwrap();
        assert!(!message.contains(&"k".repeat(65)), "{what}: {message}");
        assert!(!message.contains(&"v".repeat(65)), "{what}: {message}");
        assert!(!message.contains(&"p".repeat(300)), "{what}: {message}");
    }
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn policies_refuse_unknown_fields_and_out_of_range_values() {
    let engine = taught().await;
    let app = lore::api::http::router(engine.engine());
    for policy in [
        json!({"min_views": -3}),
        json!({"patiense": 3}),
        json!({"patience": 1_000_000}),
        json!({"replay_passes": 1_000_000}),
        json!({"max_views": 4_294_967_295_u64}),
        json!({"confidence_threshold": 0.5}),
    ] {
        let body = json!({"label": {"category": "cup"}, "policy": policy});
        let (status, reply) = send(&app, post_json("/v1/teach", &body)).await;
        assert_eq!(
            error_code(status, &reply, StatusCode::BAD_REQUEST, "teach policy"),
            "invalid_request",
            "{policy}"
        );
    }
    for policy in [
        json!({"min_views": -3}),
        json!({"max_view": 3}),
        json!({"top_k": 0}),
        json!({"max_views": 4_294_967_295_u64}),
    ] {
        let (status, reply) =
            send(&app, post_json("/v1/observe", &json!({"policy": policy}))).await;
        assert_eq!(
            error_code(status, &reply, StatusCode::BAD_REQUEST, "observe policy"),
            "invalid_request",
            "{policy}"
        );
    }
    // The typed gRPC messages are held to the same ranges.
    let service = RecognitionService::new(engine.engine());
    let request = pb::OpenTeachRequest {
        label: Some(pb::Label {
            category: "cup".into(),
            ..Default::default()
        }),
        policy: Some(pb::TeachPolicy {
            min_views: Some(u32::MAX),
            ..Default::default()
        }),
        ..Default::default()
    };
    let status = service
        .open_teach(tonic::Request::new(request))
        .await
        .expect_err("a huge min_views");
    assert_eq!(
        codes(status),
        (Code::InvalidArgument, "invalid_request".into())
    );
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sixteen_bit_mask_is_refused() {
    let engine = taught().await;
    let app = lore::api::http::router(engine.engine());
    let mut mask = Vec::new();
    let pixels: Vec<u8> = (0..SIDE * SIDE)
        .flat_map(|_| 1000u16.to_be_bytes())
        .collect();
    image::codecs::png::PngEncoder::new(&mut mask)
        .write_image(&pixels, SIDE, SIDE, image::ExtendedColorType::L16)
        .unwrap();
    let body = json!({"crop": {"rgb": b64(&png("ball", 0)), "mask": b64(&mask)}});
    let (status, reply) = send(&app, post_json("/v1/classify", &body)).await;
    assert_eq!(
        error_code(status, &reply, StatusCode::BAD_REQUEST, "16-bit mask"),
        "invalid_image"
    );
    engine.shutdown().await;
}

use image::ImageEncoder as _;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn readiness_fails_once_the_model_or_the_learner_is_gone() {
    for part in ["feature model", "learner"] {
        let engine = open();
        let app = lore::api::http::router(engine.engine());
        let (status, body) = send(&app, request(Method::GET, "/readyz", None, vec![])).await;
        assert_eq!(
            (status, body["status"].as_str()),
            (StatusCode::OK, Some("ready"))
        );
        let handle = engine.engine();
        tokio::task::spawn_blocking(move || match part {
            "learner" => handle.learner().shutdown(),
            _ => handle.perceiver().features.shutdown(),
        })
        .await
        .unwrap();
        let (status, body) = send(&app, request(Method::GET, "/readyz", None, vec![])).await;
        assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE, "{part}: {body}");
        assert_eq!(body["status"], "not_ready");
        let reason = body["reason"].as_str().unwrap();
        assert!(reason.contains(part), "{part}: {reason}");
        engine.shutdown().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn committing_a_session_without_views_is_a_conflict() {
    let engine = taught().await;
    let app = lore::api::http::router(engine.engine());
    let (_, opened) = send(
        &app,
        post_json("/v1/teach", &json!({"label": {"category": "cup"}})),
    )
    .await;
    let id = opened["id"].as_str().unwrap();
    let commit = request(
        Method::POST,
        &format!("/v1/teach/{id}/commit"),
        None,
        vec![],
    );
    let (status, reply) = send(&app, commit).await;
    assert_eq!(
        error_code(status, &reply, StatusCode::CONFLICT, "empty commit"),
        "conflict"
    );
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_instance_named_views_can_be_forgotten() {
    let engine = taught().await;
    let app = lore::api::http::router(engine.engine());
    let (status, reply) = send(
        &app,
        post_json("/v1/examples", &example("ball", Some("views"))),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{reply}");
    let (status, reply) = send(
        &app,
        request(Method::DELETE, "/v1/classes/ball/views", None, vec![]),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{reply}");
    assert!(reply["nodes_removed"].as_u64().unwrap() >= 1, "{reply}");
    // The category's other views stay listed.
    let (status, views) = send(
        &app,
        request(Method::GET, "/v1/classes/ball/views", None, vec![]),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{views}");
    assert!(!views["views"].as_array().unwrap().is_empty());
    engine.shutdown().await;
}

/// Sends its bytes as the message, unencoded, and reads any answer as bytes.
#[derive(Default, Clone)]
struct RawCodec;

struct RawEncoder;
struct RawDecoder;

impl tonic::codec::Encoder for RawEncoder {
    type Item = Vec<u8>;
    type Error = Status;

    fn encode(
        &mut self,
        item: Vec<u8>,
        buf: &mut tonic::codec::EncodeBuf<'_>,
    ) -> Result<(), Status> {
        bytes::BufMut::put_slice(buf, &item);
        Ok(())
    }
}

impl tonic::codec::Decoder for RawDecoder {
    type Item = Vec<u8>;
    type Error = Status;

    fn decode(&mut self, buf: &mut tonic::codec::DecodeBuf<'_>) -> Result<Option<Vec<u8>>, Status> {
        let remaining = bytes::Buf::remaining(buf);
        Ok(Some(bytes::Buf::copy_to_bytes(buf, remaining).to_vec()))
    }
}

impl tonic::codec::Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawEncoder;
    type Decoder = RawDecoder;

    fn encoder(&mut self) -> RawEncoder {
        RawEncoder
    }

    fn decoder(&mut self) -> RawDecoder {
        RawDecoder
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_undecodable_grpc_message_is_an_invalid_argument() {
    let engine = taught().await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let service = RecognitionServer::new(RecognitionService::new(engine.engine()));
    let server = tokio::spawn(async move {
        tonic::transport::Server::builder()
            .add_service(service)
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener))
            .await
            .unwrap();
    });
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let garbage: [&[u8]; 3] = [
        // Field 1, length-delimited, claiming more bytes than follow.
        b"\x0a\xff\xff\xff\x0f\x01",
        // A wire type protobuf does not have.
        b"\x0f\x0f\x0f\x0f",
        // A label whose category is not UTF-8.
        b"\x0a\x07\x12\x05\x0a\x03\xff\xfe\xfd",
    ];
    for (method, bytes) in [
        ("LearnExamples", garbage[0]),
        ("Classify", garbage[1]),
        ("LearnExamples", garbage[2]),
        ("Forget", garbage[1]),
    ] {
        let mut grpc = tonic::client::Grpc::new(channel.clone());
        grpc.ready().await.unwrap();
        let path =
            axum::http::uri::PathAndQuery::try_from(format!("/lore.v1.Recognition/{method}"))
                .unwrap();
        let status = grpc
            .unary(tonic::Request::new(bytes.to_vec()), path, RawCodec)
            .await
            .expect_err(method);
        assert_eq!(
            codes(status.clone()),
            (Code::InvalidArgument, "invalid_request".into()),
            "{method}: {status:?}"
        );
        assert!(!status.message().contains("::"), "{}", status.message());
    }
    server.abort();
    engine.shutdown().await;
}
