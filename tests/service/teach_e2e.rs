//! Teaching sessions through the real server, as a robot runs them: one view per request, each answer saying
//! whether to capture more; a plateau reached, only the learned views kept on commit; abort and bad input leave
//! no trace.

use crate::common;

use common::{eth80_present, eth80_views, rgb_form, LoreProcess};

/// ETH-80's file names carry the camera's polar angle and azimuth: `<instance>-<polar>-<azimuth>.jpg`.
fn eth80_viewpoint(file: &std::path::Path) -> (f32, f32) {
    let name = file.file_stem().unwrap().to_string_lossy().into_owned();
    let mut parts = name.rsplit('-');
    let azimuth: f32 = parts.next().unwrap().parse().unwrap();
    let polar: f32 = parts.next().unwrap().parse().unwrap();
    (azimuth, 90.0 - polar)
}
use lore::api::grpc::{pb, RecognitionClient};
use reqwest::blocking::{multipart, Client};
use serde_json::{json, Value};

#[test]
fn teaches_an_object_keeping_only_the_views_it_needed() {
    if !eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = LoreProcess::start(data.path(), &["--idle-refresh-ms", "50"]);
    for (category, instance) in [("car", "car1"), ("pear", "pear1")] {
        let form = rgb_form(&eth80_views(category, instance)[..20])
            .text("category", category)
            .text("instance", instance);
        server.learn(&http, form);
    }
    let before = server.stats(&http);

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
    assert_eq!(server.stats(&http)["labels"], before["labels"]);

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
    let after = server.stats(&http);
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
    let end = server.stats(&http);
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
    let grpc_url = server.grpc_url();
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
                policy_json: String::new(),
                augment_json: String::new(),
            })
            .await
            .unwrap()
            .into_inner();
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
    let server = LoreProcess::start(data.path(), &[]);
    let form = rgb_form(&eth80_views("car", "car1")[..10]).text("category", "car");
    server.learn(&http, form);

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
    let committed_stats = server.stats(&http);

    let half_taught = open(json!({"category": "horse"}));
    let posted = http
        .post(server.url(&format!("/v1/teach/{half_taught}/views")))
        .multipart(rgb_form(&eth80_views("horse", "horse1")))
        .send()
        .unwrap();
    assert!(posted.status().is_success());
    server.kill();

    let restarted = LoreProcess::start(data.path(), &[]);
    let after = restarted.stats(&http);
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
