//! The gRPC service in process: unary calls straight on the service implementation, the streaming ones
//! through a server on a loopback port; every error class arrives with its `tonic::Code` and its stable
//! code in the `lore-error-code` metadata.

use lore::api::grpc::{Recognition, RecognitionServer, RecognitionService};
use lore::error::Error;
use lore_proto::{pb, RecognitionClient};
use tonic::{Code, Request, Status};

use crate::support::*;

fn pb_crop(category: &str, view: u32) -> pb::Crop {
    pb::Crop {
        rgb: Some(pb::Image {
            data: Some(pb::image::Data::Encoded(png(category, view))),
        }),
        ..Default::default()
    }
}

fn pb_label(category: &str) -> pb::Label {
    pb::Label {
        category: category.to_owned(),
        ..Default::default()
    }
}

/// The status's code and its stable lore code.
fn codes(status: Status) -> (Code, String) {
    let lore_code = status
        .metadata()
        .get("lore-error-code")
        .map(|v| v.to_str().unwrap().to_owned())
        .unwrap_or_default();
    (status.code(), lore_code)
}

fn expect_err<T: std::fmt::Debug>(result: Result<tonic::Response<T>, Status>) -> (Code, String) {
    codes(result.expect_err("the call should fail"))
}

async fn taught_service() -> (TestEngine, RecognitionService) {
    let engine = taught().await;
    let service = RecognitionService::new(engine.engine());
    (engine, service)
}

#[test]
fn every_error_class_maps_to_one_grpc_code_and_keeps_its_stable_code() {
    let cases = [
        (Error::InvalidImage(String::new()), Code::InvalidArgument),
        (Error::InvalidRequest(String::new()), Code::InvalidArgument),
        (Error::InvalidLabel(String::new()), Code::InvalidArgument),
        (Error::InvalidVector(String::new()), Code::InvalidArgument),
        (
            Error::UnsupportedMediaType(String::new()),
            Code::InvalidArgument,
        ),
        (Error::NotFound(String::new()), Code::NotFound),
        (Error::UnknownNotFound(String::new()), Code::NotFound),
        (
            Error::PayloadTooLarge(String::new()),
            Code::ResourceExhausted,
        ),
        (Error::Overloaded(String::new()), Code::ResourceExhausted),
        (session_memory_exhausted(), Code::ResourceExhausted),
        (Error::Conflict(String::new()), Code::FailedPrecondition),
        (
            Error::ModelMismatch {
                stored: "a".into(),
                configured: "b".into(),
            },
            Code::FailedPrecondition,
        ),
        (Error::NotReady(String::new()), Code::Unavailable),
        (Error::ShuttingDown, Code::Unavailable),
        (Error::Model(String::new()), Code::Internal),
        (Error::Storage(String::new()), Code::Internal),
        (Error::Config(String::new()), Code::Internal),
        (Error::Internal(String::new()), Code::Internal),
        (
            Error::StoreTooNew {
                path: "x".into(),
                found: 9,
                supported: 1,
            },
            Code::Internal,
        ),
    ];
    for (error, code) in cases {
        let status = lore::api::grpc::status_of(&error);
        assert_eq!(status.code(), code, "{error:?}");
        assert_eq!(codes(status).1, error.code(), "{error:?}");
    }
}

fn session_memory_exhausted() -> Error {
    Error::SessionMemoryExhausted {
        needed: 10,
        held: 95,
        budget: 100,
        retry_after_secs: 5,
    }
}

/// A client refused for session memory is told when to come back.
#[test]
fn session_memory_refusals_say_when_to_retry() {
    use axum::response::IntoResponse;
    let response = lore::api::error::ApiError(session_memory_exhausted()).into_response();
    assert_eq!(response.status().as_u16(), 429);
    assert_eq!(response.headers()["retry-after"], "5");
    // A full inference queue drains within about a second.
    let response = lore::api::error::ApiError(Error::Overloaded(String::new())).into_response();
    assert_eq!(response.headers()["retry-after"], "1");
    let response = lore::api::error::ApiError(Error::NotFound(String::new())).into_response();
    assert!(response.headers().get("retry-after").is_none());
}

#[test]
fn every_error_class_maps_to_one_http_status() {
    use axum::http::StatusCode;
    let cases = [
        (Error::InvalidImage(String::new()), StatusCode::BAD_REQUEST),
        (Error::InvalidVector(String::new()), StatusCode::BAD_REQUEST),
        (Error::UnknownNotFound(String::new()), StatusCode::NOT_FOUND),
        (
            Error::Overloaded(String::new()),
            StatusCode::TOO_MANY_REQUESTS,
        ),
        (session_memory_exhausted(), StatusCode::TOO_MANY_REQUESTS),
        (
            Error::ModelMismatch {
                stored: "a".into(),
                configured: "b".into(),
            },
            StatusCode::CONFLICT,
        ),
        (Error::ShuttingDown, StatusCode::SERVICE_UNAVAILABLE),
        (
            Error::NotReady(String::new()),
            StatusCode::SERVICE_UNAVAILABLE,
        ),
        (
            Error::Storage(String::new()),
            StatusCode::INTERNAL_SERVER_ERROR,
        ),
    ];
    for (error, status) in cases {
        assert_eq!(lore::api::error::status_of(&error), status, "{error:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recognition_calls_learn_classify_and_forget() {
    let engine = open();
    let service = RecognitionService::new(engine.engine());
    let examples = TAUGHT
        .into_iter()
        .flat_map(|c| {
            TAUGHT_VIEWS.map(|v| pb::LabelledCrop {
                crop: Some(pb_crop(c, v)),
                label: Some(pb_label(c)),
            })
        })
        .collect();
    let learned = service
        .learn_examples(Request::new(pb::LearnExamplesRequest { examples }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(learned.results.len(), 8);

    let answer = service
        .classify(Request::new(pb::ClassifyRequest {
            crop: Some(pb_crop("stripes", 1)),
            top_k: 1,
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(answer.category, "stripes");
    assert_eq!(answer.top_k.len(), 1);

    let corrected = service
        .correct(Request::new(pb::CorrectRequest {
            crop: Some(pb_crop(NOVEL, 0)),
            label: Some(pb_label(NOVEL)),
            predicted: Some(pb_label("ball")),
        }))
        .await
        .unwrap()
        .into_inner();
    assert!(corrected.new_class);

    let stats = service
        .get_stats(Request::new(pb::GetStatsRequest {}))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(stats.classes, 3);
    assert_eq!(stats.stored_views, 9);
    let accuracy = stats.accuracy.unwrap();
    assert_eq!(accuracy.corrections, 1);
    assert_eq!(accuracy.mistaken_for.get("ball"), Some(&1));

    let forgotten = service
        .forget(Request::new(pb::ForgetRequest {
            category: NOVEL.into(),
            ..Default::default()
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(forgotten.views_removed, 1);
    let classes = service
        .list_classes(Request::new(pb::ListClassesRequest {}))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(classes.classes.len(), 2);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_calls_carry_their_codes() {
    let engine = open_with(|c| {
        c.max_examples_per_request = 1;
        c.max_sessions = 1;
    });
    let service = RecognitionService::new(engine.engine());
    let before = engine.stats().unwrap();

    let no_crop = service
        .classify(Request::new(pb::ClassifyRequest::default()))
        .await;
    assert_eq!(
        expect_err(no_crop),
        (Code::InvalidArgument, "invalid_request".into())
    );
    let garbage = service
        .classify(Request::new(pb::ClassifyRequest {
            crop: Some(pb::Crop {
                rgb: Some(pb::Image {
                    data: Some(pb::image::Data::Encoded(b"not an image".to_vec())),
                }),
                ..Default::default()
            }),
            top_k: 0,
        }))
        .await;
    assert_eq!(
        expect_err(garbage),
        (Code::InvalidArgument, "invalid_image".into())
    );
    let too_many_ranked = service
        .classify(Request::new(pb::ClassifyRequest {
            crop: Some(pb_crop("ball", 1)),
            top_k: 100_000,
        }))
        .await;
    assert_eq!(
        expect_err(too_many_ranked),
        (Code::InvalidArgument, "invalid_request".into())
    );
    let no_label = service
        .correct(Request::new(pb::CorrectRequest {
            crop: Some(pb_crop("ball", 1)),
            ..Default::default()
        }))
        .await;
    assert_eq!(
        expect_err(no_label),
        (Code::InvalidArgument, "invalid_label".into())
    );
    let two = (0..2)
        .map(|v| pb::LabelledCrop {
            crop: Some(pb_crop("ball", v)),
            label: Some(pb_label("ball")),
        })
        .collect();
    let too_many = service
        .learn_examples(Request::new(pb::LearnExamplesRequest { examples: two }))
        .await;
    assert_eq!(
        expect_err(too_many),
        (Code::ResourceExhausted, "payload_too_large".into())
    );
    let forget_nothing = service
        .forget(Request::new(pb::ForgetRequest {
            category: "nothing".into(),
            ..Default::default()
        }))
        .await;
    assert_eq!(
        expect_err(forget_nothing),
        (Code::NotFound, "not_found".into())
    );
    let no_unknown = service
        .get_unknown(Request::new(pb::UnknownRef { id: 4242 }))
        .await;
    assert_eq!(
        expect_err(no_unknown),
        (Code::NotFound, "unknown_not_found".into())
    );
    let no_session = service
        .get_observation(Request::new(pb::ObservationRef { id: "nope".into() }))
        .await;
    assert_eq!(expect_err(no_session), (Code::NotFound, "not_found".into()));
    let fit = service
        .fit_calibration(Request::new(pb::FitCalibrationRequest {}))
        .await;
    assert_eq!(
        expect_err(fit),
        (Code::FailedPrecondition, "conflict".into())
    );

    service
        .open_observation(Request::new(pb::OpenObservationRequest::default()))
        .await
        .unwrap();
    let second = service
        .open_observation(Request::new(pb::OpenObservationRequest::default()))
        .await;
    assert_eq!(
        expect_err(second),
        (Code::ResourceExhausted, "overloaded".into())
    );

    let bad_policy = service
        .open_teach(Request::new(pb::OpenTeachRequest {
            label: Some(pb_label(NOVEL)),
            policy: Some(pb::TeachPolicy {
                patience: Some(0),
                ..Default::default()
            }),
            ..Default::default()
        }))
        .await;
    assert_eq!(
        expect_err(bad_policy),
        (Code::InvalidArgument, "invalid_request".into())
    );
    // An enum value this server does not know is refused, not taken for the default.
    let unknown_rule = service
        .open_teach(Request::new(pb::OpenTeachRequest {
            label: Some(pb_label(NOVEL)),
            policy: Some(pb::TeachPolicy {
                stop: 99,
                ..Default::default()
            }),
            ..Default::default()
        }))
        .await;
    assert_eq!(
        expect_err(unknown_rule),
        (Code::InvalidArgument, "invalid_request".into())
    );

    let after = engine.stats().unwrap();
    assert_eq!(after.nodes, before.nodes);
    assert_eq!(after.stored_views, before.stored_views);
    assert_eq!(after.accuracy.corrections, 0);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_unknown_queue_over_grpc() {
    // A learner that knows nothing calls every crop unknown.
    let engine = open();
    let service = RecognitionService::new(engine.engine());
    // A fresh store's first id is 0, which `ClassifyResponse.unknown_id` uses for "not queued"; the
    // first entry is queued and dismissed beforehand so that every id below is unambiguous.
    let first = engine.classify(&crop("ball", 0), None).await.unwrap();
    engine.dismiss_unknown(first.unknown_id.unwrap()).unwrap();
    let mut ids = Vec::new();
    for view in 0..2 {
        let answer = service
            .classify(Request::new(pb::ClassifyRequest {
                crop: Some(pb_crop(NOVEL, view)),
                top_k: 0,
            }))
            .await
            .unwrap()
            .into_inner();
        assert!(answer.unknown, "{answer:?}");
        assert_ne!(answer.unknown_id, 0);
        ids.push(answer.unknown_id);
    }
    let page = service
        .list_unknowns(Request::new(pb::ListUnknownsRequest {
            limit: 1,
            before: 0,
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(page.total, 2);
    assert_eq!(page.unknowns[0].id, ids[1]);
    assert_eq!(page.unknowns[0].source, "classify");
    assert_eq!(page.next_cursor, ids[1]);

    let crop = service
        .get_unknown_crop(Request::new(pb::UnknownRef { id: ids[0] }))
        .await
        .unwrap()
        .into_inner();
    assert!(image::load_from_memory(&crop.png).is_ok());

    let bad_label = service
        .label_unknown(Request::new(pb::LabelUnknownRequest {
            id: ids[0],
            label: Some(pb_label("")),
        }))
        .await;
    assert_eq!(
        expect_err(bad_label),
        (Code::InvalidArgument, "invalid_label".into())
    );
    let labelled = service
        .label_unknown(Request::new(pb::LabelUnknownRequest {
            id: ids[0],
            label: Some(pb_label(NOVEL)),
        }))
        .await
        .unwrap()
        .into_inner();
    assert!(labelled.learned.unwrap().new_class);
    service
        .dismiss_unknown(Request::new(pb::UnknownRef { id: ids[1] }))
        .await
        .unwrap();
    for id in ids {
        let gone = service
            .dismiss_unknown(Request::new(pb::UnknownRef { id }))
            .await;
        assert_eq!(
            expect_err(gone),
            (Code::NotFound, "unknown_not_found".into())
        );
    }
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn teaching_over_grpc() {
    let (engine, service) = taught_service().await;
    let opened = service
        .open_teach(Request::new(pb::OpenTeachRequest {
            label: Some(pb_label(NOVEL)),
            policy: Some(pb::TeachPolicy {
                patience: Some(2),
                ..Default::default()
            }),
            ..Default::default()
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(opened.state, "capturing");
    assert_eq!(opened.patience, 2);
    let status = service
        .add_teach_views(Request::new(pb::TeachViewsRequest {
            id: opened.id.clone(),
            crops: vec![pb_crop(NOVEL, 0), pb_crop(NOVEL, 1)],
            ..Default::default()
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(status.captured, 2);
    let mismatched = service
        .add_teach_views(Request::new(pb::TeachViewsRequest {
            id: opened.id.clone(),
            crops: vec![pb_crop(NOVEL, 2)],
            viewpoints: vec![pb::Viewpoint::default(), pb::Viewpoint::default()],
            ..Default::default()
        }))
        .await;
    assert_eq!(
        expect_err(mismatched),
        (Code::InvalidArgument, "invalid_request".into())
    );
    let status = service
        .get_teach(Request::new(pb::TeachRef {
            id: opened.id.clone(),
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(status.captured, 2);
    let committed = service
        .commit_teach(Request::new(pb::TeachRef {
            id: opened.id.clone(),
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(committed.captured, 2);
    assert_eq!(committed.view_ids.len() as u32, committed.stored);
    let again = service
        .abort_teach(Request::new(pb::TeachRef { id: opened.id }))
        .await;
    assert_eq!(expect_err(again), (Code::NotFound, "not_found".into()));
    engine.shutdown().await;
}

/// Serves the engine's gRPC service on a loopback port; the client and the server task.
async fn serve(
    engine: lore::engine::Engine,
) -> (
    RecognitionClient<tonic::transport::Channel>,
    tokio::task::JoinHandle<()>,
) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let server = tokio::spawn(async move {
        tonic::transport::Server::builder()
            .add_service(RecognitionServer::new(RecognitionService::new(engine)))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener))
            .await
            .unwrap();
    });
    let client = RecognitionClient::connect(format!("http://{addr}"))
        .await
        .unwrap();
    (client, server)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_over_a_loopback_server() {
    let engine = taught().await;
    let (mut client, server) = serve(engine.engine()).await;

    // Observe: the first message opens the session, each view is answered with the fused belief.
    let views: Vec<pb::ObservationViewRequest> = [1, 3, 5]
        .into_iter()
        .map(|v| pb::ObservationViewRequest {
            crop: Some(pb_crop("ball", v)),
            ..Default::default()
        })
        .collect();
    let mut beliefs = client
        .observe(tokio_stream::iter(views))
        .await
        .unwrap()
        .into_inner();
    let mut seen = Vec::new();
    while let Some(belief) = beliefs.message().await.unwrap() {
        seen.push(belief);
    }
    assert_eq!(seen.len(), 3);
    assert_eq!(seen[2].views, 3);
    assert_eq!(seen[2].category, "ball");
    assert!(seen.iter().all(|b| b.id == seen[0].id && !b.id.is_empty()));

    // A bad view ends the stream with its code.
    let bad = pb::ObservationViewRequest {
        crop: None,
        ..Default::default()
    };
    let mut beliefs = client
        .observe(tokio_stream::iter(vec![bad]))
        .await
        .unwrap()
        .into_inner();
    let status = beliefs.message().await.unwrap_err();
    assert_eq!(
        codes(status),
        (Code::InvalidArgument, "invalid_request".into())
    );

    // WatchTeach: the current state, then every change until the session ends.
    let opened = client
        .open_teach(pb::OpenTeachRequest {
            label: Some(pb_label(NOVEL)),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let mut progress = client
        .watch_teach(pb::TeachRef {
            id: opened.id.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    let first = progress.message().await.unwrap().unwrap();
    assert_eq!(first.state, "capturing");
    client
        .add_teach_views(pb::TeachViewsRequest {
            id: opened.id.clone(),
            crops: vec![pb_crop(NOVEL, 0)],
            ..Default::default()
        })
        .await
        .unwrap();
    client
        .abort_teach(pb::TeachRef {
            id: opened.id.clone(),
        })
        .await
        .unwrap();
    let mut last = first;
    while let Some(status) = progress.message().await.unwrap() {
        last = status;
    }
    assert_eq!(last.state, "aborted");
    let missing = client
        .watch_teach(pb::TeachRef { id: opened.id })
        .await
        .unwrap_err();
    assert_eq!(codes(missing), (Code::NotFound, "not_found".into()));

    server.abort();
    engine.shutdown().await;
}
