//! Teaching sessions through the real server, as a robot runs them: one view per request, each answer saying
//! whether to capture more; a plateau reached, only the learned views kept on commit; abort and bad input leave
//! no trace.

use crate::common;

use common::{eth80_present, eth80_views, rgb_crops, rgb_form, Server};

/// ETH-80's file names carry the camera's polar angle and azimuth: `<instance>-<polar>-<azimuth>.jpg`.
fn eth80_viewpoint(file: &std::path::Path) -> (f32, f32) {
    let name = file.file_stem().unwrap().to_string_lossy().into_owned();
    let mut parts = name.rsplit('-');
    let azimuth: f32 = parts.next().unwrap().parse().unwrap();
    let polar: f32 = parts.next().unwrap().parse().unwrap();
    (azimuth, 90.0 - polar)
}
use lore_proto::{pb, RecognitionClient};
use reqwest::blocking::{multipart, Client};
use serde_json::{json, Value};

#[test]
fn teaches_an_object_keeping_only_the_views_it_needed() {
    if !eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    for (category, instance) in [("car", "car1"), ("pear", "pear1")] {
        server
            .client()
            .learn(
                category,
                Some(instance),
                &rgb_crops(&eth80_views(category, instance)[..20]),
            )
            .expect("the server learns");
    }
    let before = server.client().stats().unwrap();

    // Bad input to open: an empty label, an unknown policy field.
    let response = http
        .post(server.url("/v1/teach"))
        .json(&json!({"label": {"category": ""}}))
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 400);
    let response = http
        .post(server.url("/v1/teach"))
        .json(&json!({"label": {"category": "cup"}, "policy": {"patience": 0}}))
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 400);

    let opened: Value = http
        .post(server.url("/v1/teach"))
        .json(&json!({"label": {"category": "cup", "instance": "cup1"}}))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let id = opened["id"].as_str().unwrap().to_string();
    assert_eq!(opened["state"], "capturing");
    assert_eq!(opened["capture_more"], true);
    // A bad view is refused and not captured.
    let bad = multipart::Form::new().part("rgb", multipart::Part::bytes(b"junk".to_vec()));
    assert_eq!(
        http.post(server.url(&format!("/v1/teach/{id}/views")))
            .multipart(bad)
            .send()
            .unwrap()
            .status()
            .as_u16(),
        400
    );
    // The robot's loop: one view per request, each answer the state after the session processed it, until
    // the session says to stop. Viewpoints come along, so each answer also says where to look next.
    let offered = eth80_views("cup", "cup1");
    let mut status = Value::Null;
    for (k, file) in offered.iter().enumerate() {
        let (azimuth, elevation) = eth80_viewpoint(file);
        status = http
            .post(server.url(&format!("/v1/teach/{id}/views")))
            .multipart(
                rgb_form(std::slice::from_ref(file))
                    .text("azimuth_deg", azimuth.to_string())
                    .text("elevation_deg", elevation.to_string()),
            )
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_eq!(status["captured"], k + 1, "{status}");
        assert_eq!(status["curve"].as_array().unwrap().len(), k + 1);
        assert!(status["selected"].as_u64().unwrap() >= 1, "{status}");
        if k == 0 {
            assert_eq!(
                status["state"], "training",
                "one view says nothing about the next"
            );
            assert_eq!(status["curve"][0]["recognised"], false);
        }
        if status["capture_more"] == false {
            break;
        }
        assert!(status["next_view"]["azimuth_deg"].is_number(), "{status}");
    }
    assert_eq!(status["state"], "plateaued", "{status}");
    assert_eq!(status["stop"], "plateau");
    let captured = status["captured"].as_u64().unwrap() as usize;
    assert!(
        captured < offered.len(),
        "stopped before the views ran out: {status}"
    );
    assert_eq!(status["next_view"], Value::Null);
    let curve = status["curve"].as_array().unwrap();
    let patience = status["patience"].as_u64().unwrap() as usize;
    assert!(curve[curve.len() - patience..]
        .iter()
        .all(|p| p["recognised"] == true));
    // A GET says the same.
    let again: Value = http
        .get(server.url(&format!("/v1/teach/{id}")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(again["captured"], status["captured"]);
    assert_eq!(again["selected"], status["selected"]);
    // Until commit the half-taught class is invisible.
    assert_eq!(server.client().stats().unwrap()["labels"], before["labels"]);

    let committed: Value = http
        .post(server.url(&format!("/v1/teach/{id}/commit")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let stored = committed["stored"].as_u64().unwrap();
    assert!(
        stored >= 1 && stored < captured as u64,
        "only the views it learned are kept: {committed}"
    );
    assert_eq!(
        committed["discarded"].as_u64().unwrap() + stored,
        captured as u64
    );
    let after = server.client().stats().unwrap();
    assert_eq!(
        after["stored_views"].as_u64().unwrap(),
        before["stored_views"].as_u64().unwrap() + stored
    );
    let listed: Value = http
        .get(server.url("/v1/classes/cup/cup1/views"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(listed["views"].as_array().unwrap().len() as u64, stored);
    let thumbnail = listed["views"][0]["thumbnail"].as_str().unwrap();
    let png = http.get(server.url(thumbnail)).send().unwrap();
    assert_eq!(png.headers()["content-type"], "image/png");
    assert!(png.bytes().unwrap().starts_with(b"\x89PNG"));
    assert_eq!(
        http.get(server.url(&format!("/v1/teach/{id}")))
            .send()
            .unwrap()
            .status()
            .as_u16(),
        404
    );

    // An aborted session leaves nothing behind.
    let opened: Value = http
        .post(server.url("/v1/teach"))
        .json(&json!({"label": {"category": "horse"}}))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let id = opened["id"].as_str().unwrap().to_string();
    // Without waiting, the answer comes once the views are accepted; abort still leaves nothing.
    let early: Value = http
        .post(server.url(&format!("/v1/teach/{id}/views?wait=false")))
        .multipart(rgb_form(&eth80_views("horse", "horse1")[..10]))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert!(early["captured"].as_u64().unwrap() <= 10, "{early}");
    assert_eq!(
        http.post(server.url(&format!("/v1/teach/{id}/views?wait=maybe")))
            .multipart(rgb_form(&eth80_views("horse", "horse1")[..1]))
            .send()
            .unwrap()
            .status()
            .as_u16(),
        400
    );
    assert_eq!(
        http.delete(server.url(&format!("/v1/teach/{id}")))
            .send()
            .unwrap()
            .status()
            .as_u16(),
        200
    );
    let end = server.client().stats().unwrap();
    assert_eq!(end["stored_views"], after["stored_views"]);
    assert_eq!(end["labels"], after["labels"]);
    assert_eq!(
        http.post(server.url("/v1/teach/nope/commit"))
            .send()
            .unwrap()
            .status()
            .as_u16(),
        404
    );
    // The gRPC twins, with progress streamed as views are learned.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let grpc_url = server.grpc_url().unwrap();
    let crops: Vec<pb::Crop> = eth80_views("cow", "cow1")
        .iter()
        .map(|f| pb::Crop {
            rgb: Some(pb::Image {
                data: Some(pb::image::Data::Encoded(std::fs::read(f).unwrap())),
            }),
            depth: None,
            mask: None,
        })
        .collect();
    let (statuses, committed) = runtime.block_on(async move {
        let mut client = RecognitionClient::connect(grpc_url).await.unwrap();
        let opened = client
            .open_teach(pb::OpenTeachRequest {
                label: Some(pb::Label {
                    category: "cow".into(),
                    instance: String::new(),
                }),
                policy: None,
                augment: None,
            })
            .await
            .unwrap()
            .into_inner();
        // Without a policy the session runs with the defaults, reported in full.
        let policy = opened.policy.unwrap();
        assert_eq!(policy.margin, Some(0.12), "{policy:?}");
        assert_eq!(policy.patience, Some(5));
        assert_eq!(policy.max_views, None);
        assert_eq!(
            policy.selection(),
            pb::teach_policy::Selection::HardestFirst
        );
        assert_eq!(policy.stop(), pb::teach_policy::StopRule::Arrivals);
        assert_eq!(opened.augment.unwrap().copies, Some(0));
        let mut watch = client
            .watch_teach(pb::TeachRef {
                id: opened.id.clone(),
            })
            .await
            .unwrap()
            .into_inner();
        let mut answers = Vec::new();
        for crop in crops {
            let answer = client
                .add_teach_views(pb::TeachViewsRequest {
                    id: opened.id.clone(),
                    crops: vec![crop],
                    viewpoints: Vec::new(),
                    no_wait: false,
                })
                .await
                .unwrap()
                .into_inner();
            let more = answer.capture_more;
            answers.push(answer);
            if !more {
                break;
            }
        }
        // The stream sends the latest status (it may skip intermediate ones): read until it shows the
        // last answer's.
        let mut statuses = Vec::new();
        let last_captured = answers.last().unwrap().captured;
        while let Some(status) = watch.message().await.unwrap() {
            let caught_up = status.captured == last_captured;
            statuses.push(status);
            if caught_up {
                break;
            }
        }
        let committed = client
            .commit_teach(pb::TeachRef { id: opened.id })
            .await
            .unwrap()
            .into_inner();
        (statuses, committed)
    });
    // The stream follows the answers, and the session stops once its arrivals are recognised.
    let last = statuses.last().unwrap();
    assert_eq!(last.state, "plateaued", "{last:?}");
    assert!(!last.capture_more);
    assert_eq!(last.captured, committed.captured);
    assert!(committed.stored >= 1 && committed.stored < committed.captured);
    assert!(server.terminate());
}

#[test]
fn a_crash_mid_session_leaves_nothing_and_a_committed_session_survives() {
    if !eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    server
        .client()
        .learn("car", None, &rgb_crops(&eth80_views("car", "car1")[..10]))
        .expect("the server learns");

    let open = |label: Value| -> String {
        let opened: Value = http
            .post(server.url("/v1/teach"))
            .json(&json!({ "label": label }))
            .send()
            .unwrap()
            .json()
            .unwrap();
        opened["id"].as_str().unwrap().to_string()
    };
    let committed_id = open(json!({"category": "cup"}));
    let posted = http
        .post(server.url(&format!("/v1/teach/{committed_id}/views")))
        .multipart(rgb_form(&eth80_views("cup", "cup1")))
        .send()
        .unwrap();
    assert!(posted.status().is_success());
    let committed: Value = http
        .post(server.url(&format!("/v1/teach/{committed_id}/commit")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let committed_stats = server.client().stats().unwrap();

    let half_taught = open(json!({"category": "horse"}));
    let posted = http
        .post(server.url(&format!("/v1/teach/{half_taught}/views")))
        .multipart(rgb_form(&eth80_views("horse", "horse1")))
        .send()
        .unwrap();
    assert!(posted.status().is_success());
    server.kill();

    let restarted = Server::start(data.path(), &[]).expect("lore starts");
    let after = restarted.client().stats().unwrap();
    assert_eq!(after["stored_views"], committed_stats["stored_views"]);
    assert_eq!(after["labels"], committed_stats["labels"]);
    assert_eq!(after["nodes"], committed_stats["nodes"]);
    let classes: Value = http
        .get(restarted.url("/v1/classes"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let names: Vec<&str> = classes["classes"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|c| c["category"].as_str())
        .collect();
    assert_eq!(
        names,
        ["car", "cup"],
        "the half-taught horse must not appear"
    );
    let listed: Value = http
        .get(restarted.url("/v1/classes/cup/views"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(
        listed["views"].as_array().unwrap().len() as u64,
        committed["stored"].as_u64().unwrap()
    );
    let status = http
        .get(restarted.url(&format!("/v1/teach/{half_taught}")))
        .send()
        .unwrap();
    assert_eq!(status.status().as_u16(), 404);
    assert!(restarted.terminate());
}

/// The gRPC contract as a client without the .proto file sees it (server reflection), and the typed teaching
/// and observation settings: reported in full, checked like the HTTP API's, refused with the same codes.
#[test]
fn grpc_reflection_and_typed_settings() {
    use prost::Message as _;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    use tonic_reflection::pb::v1::ServerReflectionRequest;

    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let grpc_url = server.grpc_url().unwrap();
    runtime.block_on(async move {
        let channel = tonic::transport::Endpoint::from_shared(grpc_url)
            .unwrap()
            .connect()
            .await
            .unwrap();

        // Reflection: the services, then the file that defines the recognition service.
        let mut reflection = ServerReflectionClient::new(channel.clone());
        let ask = |request: MessageRequest| ServerReflectionRequest {
            host: String::new(),
            message_request: Some(request),
        };
        let requests = vec![
            ask(MessageRequest::ListServices(String::new())),
            ask(MessageRequest::FileContainingSymbol(
                "lore.v1.Recognition".into(),
            )),
        ];
        let mut answers = reflection
            .server_reflection_info(tokio_stream::iter(requests))
            .await
            .unwrap()
            .into_inner();
        let Some(MessageResponse::ListServicesResponse(listed)) =
            answers.message().await.unwrap().unwrap().message_response
        else {
            panic!("no service list");
        };
        let services: Vec<&str> = listed.service.iter().map(|s| s.name.as_str()).collect();
        for expected in [
            "lore.v1.Recognition",
            "grpc.health.v1.Health",
            "grpc.reflection.v1.ServerReflection",
        ] {
            assert!(services.contains(&expected), "{services:?}");
        }
        let Some(MessageResponse::FileDescriptorResponse(files)) =
            answers.message().await.unwrap().unwrap().message_response
        else {
            panic!("no file descriptor");
        };
        let file = files
            .file_descriptor_proto
            .iter()
            .map(|bytes| prost_types::FileDescriptorProto::decode(bytes.as_slice()).unwrap())
            .find(|f| f.package() == "lore.v1")
            .expect("the lore.v1 file");
        assert_eq!(file.name(), "lore/v1/lore.proto");
        let recognition = file
            .service
            .iter()
            .find(|s| s.name() == "Recognition")
            .unwrap();
        assert!(recognition.method.iter().any(|m| m.name() == "OpenTeach"));
        let message = |name: &str| {
            file.message_type
                .iter()
                .find(|m| m.name() == name)
                .unwrap_or_else(|| panic!("no message {name}"))
        };
        let fields = |name: &str| -> Vec<String> {
            message(name)
                .field
                .iter()
                .map(|f| f.name().to_string())
                .collect()
        };
        for field in ["selection", "stop", "margin", "patience", "max_views"] {
            assert!(fields("TeachPolicy").contains(&field.to_string()));
        }
        assert!(fields("AugmentOptions").contains(&"copies".to_string()));
        assert!(message("OpenTeachRequest")
            .reserved_name
            .contains(&"policy_json".to_string()));
        // Comments travel with the descriptor, so a reflecting client shows the documentation too.
        let documented = file.source_code_info.as_ref().is_some_and(|info| {
            info.location
                .iter()
                .any(|l| l.leading_comments().contains("default 0.12"))
        });
        assert!(documented, "the descriptor carries the .proto comments");

        // Typed settings: what is set is used, the rest takes the defaults, and the status reports all.
        let mut client = RecognitionClient::new(channel);
        let label = || {
            Some(pb::Label {
                category: "cup".into(),
                instance: String::new(),
            })
        };
        let opened = client
            .open_teach(pb::OpenTeachRequest {
                label: label(),
                policy: Some(pb::TeachPolicy {
                    selection: pb::teach_policy::Selection::Random.into(),
                    patience: Some(3),
                    max_views: Some(7),
                    ..Default::default()
                }),
                augment: Some(pb::AugmentOptions {
                    copies: Some(2),
                    lighting: Some(false),
                    ..Default::default()
                }),
            })
            .await
            .unwrap()
            .into_inner();
        let policy = opened.policy.unwrap();
        assert_eq!(policy.selection(), pb::teach_policy::Selection::Random);
        assert_eq!(policy.stop(), pb::teach_policy::StopRule::Arrivals);
        assert_eq!(
            (policy.patience, policy.max_views, policy.margin),
            (Some(3), Some(7), Some(0.12))
        );
        assert_eq!(opened.patience, 3);
        let augment = opened.augment.unwrap();
        assert_eq!(
            (augment.copies, augment.lighting, augment.background),
            (Some(2), Some(false), Some(true))
        );
        assert_eq!(augment.lightness_range, Some(25.0));
        let watched = client
            .watch_teach(pb::TeachRef {
                id: opened.id.clone(),
            })
            .await
            .unwrap()
            .into_inner()
            .message()
            .await
            .unwrap()
            .unwrap();
        assert_eq!(watched.policy, opened.policy);
        assert_eq!(watched.augment, opened.augment);
        client
            .abort_teach(pb::TeachRef { id: opened.id })
            .await
            .unwrap();

        // Refusals: a policy the engine rejects, an enum value this server does not know, an augmentation out
        // of range; all INVALID_ARGUMENT with the HTTP API's stable code.
        let refusals = [
            (
                Some(pb::TeachPolicy {
                    patience: Some(0),
                    ..Default::default()
                }),
                None,
                "patience",
            ),
            (
                Some(pb::TeachPolicy {
                    stop: 9,
                    ..Default::default()
                }),
                None,
                "policy.stop",
            ),
            (
                Some(pb::TeachPolicy {
                    min_views: Some(4),
                    max_views: Some(2),
                    ..Default::default()
                }),
                None,
                "max_views",
            ),
            (
                None,
                Some(pb::AugmentOptions {
                    copies: Some(1),
                    feather_px: Some(40.0),
                    ..Default::default()
                }),
                "feather_px",
            ),
        ];
        for (policy, augment, mentioned) in refusals {
            let refused = client
                .open_teach(pb::OpenTeachRequest {
                    label: label(),
                    policy,
                    augment,
                })
                .await
                .unwrap_err();
            assert_eq!(refused.code(), tonic::Code::InvalidArgument, "{refused:?}");
            assert_eq!(
                refused.metadata().get("lore-error-code").unwrap(),
                "invalid_request"
            );
            assert!(refused.message().contains(mentioned), "{refused:?}");
        }

        // Observation policies: explicit values, zero included, are used; the session reports the policy.
        let opened = client
            .open_observation(pb::OpenObservationRequest {
                policy: Some(pb::ObservePolicy {
                    entropy_threshold: Some(0.0),
                    max_views: Some(3),
                    step_rule: pb::observe_policy::StepRule::SmallStep.into(),
                    ..Default::default()
                }),
            })
            .await
            .unwrap()
            .into_inner();
        let policy = opened.policy.unwrap();
        assert_eq!(
            (
                policy.entropy_threshold,
                policy.max_views,
                policy.confidence_threshold
            ),
            (Some(0.0), Some(3), Some(0.99))
        );
        assert_eq!(policy.step_rule(), pb::observe_policy::StepRule::SmallStep);
        let refused = client
            .open_observation(pb::OpenObservationRequest {
                policy: Some(pb::ObservePolicy {
                    max_views: Some(0),
                    ..Default::default()
                }),
            })
            .await
            .unwrap_err();
        assert_eq!(refused.code(), tonic::Code::InvalidArgument);
    });
    assert!(server.terminate());
}
