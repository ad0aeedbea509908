//! Teaching with augmented copies through the real server: bad options are refused, a session commits,
//! only the captured views it selected are stored, the copies are learned but not stored, and a crash and
//! restart (journal replay) gives back exactly the same network.

use crate::common;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use common::{eth80_present, eth80_views, Crop, Server};
use lore_client::http::crop_form;
use lore_proto::{pb, RecognitionClient};
use reqwest::blocking::Client;
use serde_json::{json, Value};

/// RGB parts, each followed by its ETH-80 mask, so background replacement has a foreground.
fn with_masks(files: &[PathBuf]) -> Vec<Crop> {
    files
        .iter()
        .map(|f| {
            let crop = Crop::read_with_companions(f).unwrap();
            assert!(crop.mask.is_some(), "{} has no mask beside it", f.display());
            crop
        })
        .collect()
}

/// What the network answers for a few views it was not taught, down to the distances.
fn answers(http: &Client, server: &Server, probes: &[PathBuf]) -> Vec<Value> {
    probes
        .iter()
        .map(|f| {
            let mut v: Value = http
                .post(server.url("/v1/classify"))
                .multipart(crop_form(&with_masks(std::slice::from_ref(f))).text("top_k", "5"))
                .send()
                .unwrap()
                .json()
                .unwrap();
            v.as_object_mut().unwrap().remove("timings");
            v
        })
        .collect()
}

fn open(http: &Client, server: &Server, body: Value) -> reqwest::blocking::Response {
    http.post(server.url("/v1/teach"))
        .json(&body)
        .send()
        .unwrap()
}

#[test]
fn an_augmented_session_commits_stores_only_captured_views_and_replays_exactly() {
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
                &with_masks(&eth80_views(category, instance)[..10]),
            )
            .expect("the server learns");
    }
    let before = server.client().stats().unwrap();

    // Bad options are refused with a typed error and open nothing.
    for augment in [
        json!({"copies": 9}),
        json!({"copies": 2, "lighting": false, "background": false}),
        json!({"copies": 2, "lightness_range": -1.0}),
        json!({"copies": 2, "sparkle": true}),
    ] {
        let response = open(
            &http,
            &server,
            json!({"label": {"category": "cup"}, "augment": augment}),
        );
        assert_eq!(response.status().as_u16(), 400, "{augment}");
        let body: Value = response.json().unwrap();
        assert_eq!(body["error"]["code"], "invalid_request", "{body}");
    }

    let opened: Value = open(
        &http,
        &server,
        json!({"label": {"category": "cup", "instance": "cup1"}, "augment": {"copies": 2}}),
    )
    .json()
    .unwrap();
    assert_eq!(opened["augment"]["copies"], 2, "{opened}");
    let id = opened["id"].as_str().unwrap().to_string();
    let captured = eth80_views("cup", "cup1");
    let response = http
        .post(server.url(&format!("/v1/teach/{id}/views")))
        .multipart(crop_form(&with_masks(&captured)))
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let status: Value = http
            .get(server.url(&format!("/v1/teach/{id}")))
            .send()
            .unwrap()
            .json()
            .unwrap();
        if status["state"] != "training" && status["state"] != "capturing" {
            assert_eq!(status["state"], "plateaued", "{status}");
            // Copies are made at commit: the session selects and measures captured views only.
            assert_eq!(status["captured"], captured.len());
            break;
        }
        assert!(Instant::now() < deadline, "the session never stopped");
        std::thread::sleep(Duration::from_millis(100));
    }
    let committed: Value = http
        .post(server.url(&format!("/v1/teach/{id}/commit")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let stored = committed["stored"].as_u64().unwrap();
    assert!(stored >= 1 && stored < captured.len() as u64, "{committed}");
    assert_eq!(committed["augmented"].as_u64().unwrap(), 2 * stored);
    assert_eq!(
        committed["discarded"].as_u64().unwrap() + stored,
        captured.len() as u64
    );
    let after = server.client().stats().unwrap();
    assert_eq!(
        after["stored_views"].as_u64().unwrap(),
        before["stored_views"].as_u64().unwrap() + stored,
        "copies are learned, never stored"
    );
    let listed: Value = http
        .get(server.url("/v1/classes/cup/cup1/views"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(listed["views"].as_array().unwrap().len() as u64, stored);

    let probes: Vec<PathBuf> = ["cup2", "car2", "pear2"]
        .iter()
        .flat_map(|i| {
            let category = i.trim_end_matches('2');
            eth80_views(category, i).into_iter().step_by(10)
        })
        .collect();
    // The idle metric refresh (journaled too) folds the commit into the metric, and the held-out model is
    // refitted after it; answers are compared once both are done.
    server.client().settle().unwrap();
    let answered = answers(&http, &server, &probes);

    // gRPC: an out-of-range augmentation is INVALID_ARGUMENT with the same stable code as over HTTP.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let refused = runtime.block_on(async {
        let mut client = RecognitionClient::connect(server.grpc_url().unwrap())
            .await
            .unwrap();
        client
            .open_teach(pb::OpenTeachRequest {
                label: Some(pb::Label {
                    category: "horse".into(),
                    instance: String::new(),
                }),
                policy: None,
                augment: Some(pb::AugmentOptions {
                    copies: Some(100),
                    ..Default::default()
                }),
            })
            .await
            .unwrap_err()
    });
    assert_eq!(refused.code(), tonic::Code::InvalidArgument);
    assert_eq!(
        refused.metadata().get("lore-error-code").unwrap(),
        "invalid_request"
    );

    // A crash: the restarted server rebuilds the network from checkpoint and journal, copies included.
    server.kill();
    let restarted =
        Server::start(data.path(), &["--teach-augment-copies", "1"]).expect("lore starts");
    let replayed = restarted.client().stats().unwrap();
    assert_eq!(replayed["nodes"], after["nodes"]);
    assert_eq!(replayed["stored_views"], after["stored_views"]);
    assert_eq!(replayed["labels"], after["labels"]);
    restarted.client().settle().unwrap();
    assert_eq!(answers(&http, &restarted, &probes), answered);

    // The server default applies to sessions that do not ask.
    let opened: Value = open(&http, &restarted, json!({"label": {"category": "horse"}}))
        .json()
        .unwrap();
    assert_eq!(opened["augment"]["copies"], 1, "{opened}");
    let id = opened["id"].as_str().unwrap();
    assert!(http
        .delete(restarted.url(&format!("/v1/teach/{id}")))
        .send()
        .unwrap()
        .status()
        .is_success());
    assert!(restarted.terminate());

    // `lore rebuild` regenerates the copies from the stored views and their seeds, the same each time.
    let rebuild = || -> Value {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_lore"))
            .arg("rebuild")
            .arg("--data-dir")
            .arg(data.path())
            .arg("--model-dir")
            .arg(common::model_dir())
            .env_remove("LORE_CONFIG")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let first = rebuild();
    assert_eq!(first["views"], after["stored_views"], "{first}");
    assert_eq!(first["augmented"], committed["augmented"], "{first}");
    let rebuilt = Server::start(data.path(), &[]).expect("lore starts");
    let rebuilt_answers = answers(&http, &rebuilt, &probes);
    assert!(rebuilt.terminate());
    let second = rebuild();
    assert_eq!(second, first);
    let again = Server::start(data.path(), &[]).expect("lore starts");
    // Each rebuild relearns every view, so each is a new knowledge generation; the answers are the same.
    let without_generation = |answers: Vec<Value>| -> Vec<Value> {
        answers
            .into_iter()
            .map(|mut v| {
                v.as_object_mut().unwrap().remove("generation");
                v
            })
            .collect()
    };
    assert_eq!(
        without_generation(answers(&http, &again, &probes)),
        without_generation(rebuilt_answers)
    );
    assert!(again.terminate());

    // A default over the maximum is a configuration error at start-up.
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_lore"))
        .arg("serve")
        .arg("--data-dir")
        .arg(data.path())
        .args(["--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0"])
        .arg("--model-dir")
        .arg(common::model_dir())
        .args(["--teach-augment-copies", "9"])
        .env_remove("LORE_CONFIG")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(!status.success());
}
