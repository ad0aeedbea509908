//! The unknown queue through the real servers: crops of a class never taught are queued by classify and by
//! observation sessions that end unsure; a tutor lists, labels (the class becomes known) and dismisses them
//! over HTTP and gRPC; the queue is bounded; bad input changes nothing; an acknowledged label survives a
//! crash and is applied exactly once.

use crate::common;

use std::path::{Path, PathBuf};

use common::{eth80_views, shared_data, Server};
use lore_proto::{pb, RecognitionClient};
use reqwest::blocking::{multipart, Client};
use serde_json::{json, Value};

fn eth80(category: &str, instance: &str, file: &str) -> PathBuf {
    shared_data()
        .join("eth80")
        .join(category)
        .join(instance)
        .join(file)
}

/// Teaches every fourth view of cup1 and car1.
fn teach_cups_and_cars(http: &Client, server: &Server) {
    for (category, instance) in [("cup", "cup1"), ("car", "car1")] {
        let mut form = multipart::Form::new()
            .text("category", category)
            .text("instance", instance);
        for file in eth80_views(category, instance).iter().step_by(4) {
            form = form.part("rgb", multipart::Part::bytes(std::fs::read(file).unwrap()));
        }
        let response = http
            .post(server.url("/v1/examples"))
            .multipart(form)
            .send()
            .unwrap();
        assert_eq!(response.status().as_u16(), 200);
    }
}

/// Classifies a crop the learner must call unknown; returns its queue id.
fn queue_unknown(server: &Server, file: &Path) -> u64 {
    let answer = server.client().classify_file(file).unwrap();
    assert_eq!(answer["unknown"], true, "{}: {answer}", file.display());
    answer["unknown_id"]
        .as_u64()
        .unwrap_or_else(|| panic!("an unknown answer names its queue entry: {answer}"))
}

fn get(http: &Client, server: &Server, path: &str) -> Value {
    let response = http.get(server.url(path)).send().unwrap();
    assert_eq!(response.status().as_u16(), 200, "GET {path}");
    response.json().unwrap()
}

fn stats(http: &Client, server: &Server) -> Value {
    get(http, server, "/v1/stats")
}

/// Figures that must not move when a request is refused.
fn fingerprint(stats: &Value) -> Value {
    json!([
        stats["nodes"],
        stats["edges"],
        stats["stored_views"],
        stats["inputs_learned"],
        stats["labels"],
        stats["unknowns"]["queued"],
        stats["accuracy"]["corrections"],
        stats["accuracy"]["unknowns_labelled"],
    ])
}

fn expect_error(response: reqwest::blocking::Response, status: u16, code: &str) {
    assert_eq!(response.status().as_u16(), status, "expected {code}");
    let body: Value = response.json().unwrap();
    assert_eq!(body["error"]["code"], code, "{body}");
}

fn label(http: &Client, server: &Server, id: u64, body: Value) -> reqwest::blocking::Response {
    http.post(server.url(&format!("/v1/unknowns/{id}/label")))
        .json(&body)
        .send()
        .unwrap()
}

#[test]
fn tutor_lists_labels_and_dismisses_unknowns() {
    if !common::eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &["--unknown-capacity", "3"]).expect("lore starts");
    teach_cups_and_cars(&http, &server);

    // A horse was never taught: it is called unknown and queued with what the learner answered.
    let horse = eth80("horse", "horse1", "horse1-022-180.jpg");
    let id = queue_unknown(&server, &horse);
    let page = get(&http, &server, "/v1/unknowns");
    assert_eq!(page["total"], 1, "{page}");
    assert_eq!(page["capacity"], 3);
    let entry = &page["unknowns"][0];
    assert_eq!(entry["id"], id);
    assert_eq!(entry["source"]["kind"], "classify");
    assert_eq!(entry["seen"], 1);
    assert!(["cup", "car"].contains(&entry["prediction"]["category"].as_str().unwrap()));
    assert!(!entry["prediction"]["top_k"].as_array().unwrap().is_empty());
    assert!(entry["model_id"].as_str().is_some_and(|m| !m.is_empty()));
    assert_eq!(get(&http, &server, &format!("/v1/unknowns/{id}"))["id"], id);

    // The same crop again is the same entry, seen twice.
    assert_eq!(queue_unknown(&server, &horse), id);
    let entry = get(&http, &server, &format!("/v1/unknowns/{id}"));
    assert_eq!(entry["seen"], 2);
    assert_eq!(get(&http, &server, "/v1/unknowns")["total"], 1);

    // Its crop is served as a PNG thumbnail.
    let response = http
        .get(server.url(&format!("/v1/unknowns/{id}/crop")))
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    assert_eq!(response.headers()["content-type"], "image/png");
    let thumbnail = image::load_from_memory(&response.bytes().unwrap()).unwrap();
    assert!(thumbnail.width() <= 96 && thumbnail.height() <= 96);

    // Bad input changes nothing.
    let before = stats(&http, &server);
    expect_error(
        label(&http, &server, id, json!({"category": ""})),
        400,
        "invalid_label",
    );
    expect_error(
        label(&http, &server, id + 1000, json!({"category": "horse"})),
        404,
        "unknown_not_found",
    );
    expect_error(
        http.delete(server.url(&format!("/v1/unknowns/{}", id + 1000)))
            .send()
            .unwrap(),
        404,
        "unknown_not_found",
    );
    expect_error(
        http.get(server.url("/v1/unknowns/nope")).send().unwrap(),
        400,
        "invalid_request",
    );
    expect_error(
        http.get(server.url("/v1/unknowns?limit=0")).send().unwrap(),
        400,
        "invalid_request",
    );
    assert_eq!(fingerprint(&stats(&http, &server)), fingerprint(&before));
    assert_eq!(get(&http, &server, "/v1/unknowns")["total"], 1);

    // Labelling learns it through the writer, keeps the crop as a view and empties the entry.
    let response = label(
        &http,
        &server,
        id,
        json!({"category": "horse", "instance": "horse1"}),
    );
    assert_eq!(response.status().as_u16(), 200);
    let labelled: Value = response.json().unwrap();
    assert_eq!(labelled["id"], id);
    assert_eq!(labelled["learned"]["new_class"], true, "{labelled}");
    let after = stats(&http, &server);
    assert_eq!(after["unknowns"]["queued"], 0);
    assert_eq!(
        after["stored_views"].as_u64().unwrap(),
        before["stored_views"].as_u64().unwrap() + 1
    );
    assert_eq!(
        after["inputs_learned"].as_u64().unwrap(),
        before["inputs_learned"].as_u64().unwrap() + 1
    );
    assert_eq!(after["accuracy"]["unknowns_labelled"], 1);
    assert_eq!(after["accuracy"]["corrections"], 1);
    assert_eq!(after["accuracy"]["corrected_to"]["horse"], 1);
    expect_error(
        http.get(server.url(&format!("/v1/unknowns/{id}")))
            .send()
            .unwrap(),
        404,
        "unknown_not_found",
    );
    // A second label of the same entry is refused and learns nothing.
    expect_error(
        label(&http, &server, id, json!({"category": "horse"})),
        404,
        "unknown_not_found",
    );
    assert_eq!(fingerprint(&stats(&http, &server)), fingerprint(&after));
    // The class is known now.
    let answer = server.client().classify_file(&horse).unwrap();
    assert_eq!(answer["category"], "horse", "{answer}");
    assert_eq!(answer["unknown"], false, "{answer}");
    assert!(answer.get("unknown_id").is_none());

    // Dismissing drops an entry without learning it.
    let pear = queue_unknown(&server, &eth80("pear", "pear1", "pear1-022-180.jpg"));
    let before = stats(&http, &server);
    let response = http
        .delete(server.url(&format!("/v1/unknowns/{pear}")))
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    let after = stats(&http, &server);
    assert_eq!(after["unknowns"]["queued"], 0);
    assert_eq!(after["inputs_learned"], before["inputs_learned"]);
    assert_eq!(after["accuracy"]["unknowns_dismissed"], 1);
    expect_error(
        label(&http, &server, pear, json!({"category": "pear"})),
        404,
        "unknown_not_found",
    );

    // Bounded: four unknowns into a queue of three evict the oldest.
    let tomatoes: Vec<u64> = ["000-000", "022-180", "045-090", "068-270"]
        .iter()
        .map(|v| {
            queue_unknown(
                &server,
                &eth80("tomato", "tomato1", &format!("tomato1-{v}.jpg")),
            )
        })
        .collect();
    let page = get(&http, &server, "/v1/unknowns");
    assert_eq!(page["total"], 3, "{page}");
    let listed: Vec<u64> = page["unknowns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|u| u["id"].as_u64().unwrap())
        .collect();
    assert_eq!(
        listed,
        vec![tomatoes[3], tomatoes[2], tomatoes[1]],
        "newest first"
    );
    expect_error(
        http.get(server.url(&format!("/v1/unknowns/{}", tomatoes[0])))
            .send()
            .unwrap(),
        404,
        "unknown_not_found",
    );
    assert_eq!(stats(&http, &server)["accuracy"]["unknowns_evicted"], 1);
    let metrics = http
        .get(server.url("/metrics"))
        .send()
        .unwrap()
        .text()
        .unwrap();
    assert!(metrics.contains("lore_unknowns_queued 3"), "{metrics}");
    assert!(
        metrics.contains("lore_unknown_evictions_total 1"),
        "{metrics}"
    );

    // Paging with a cursor.
    let first = get(&http, &server, "/v1/unknowns?limit=2");
    assert_eq!(first["unknowns"].as_array().unwrap().len(), 2);
    let cursor = first["next_cursor"].as_u64().unwrap();
    let second = get(
        &http,
        &server,
        &format!("/v1/unknowns?limit=2&before={cursor}"),
    );
    assert_eq!(second["unknowns"].as_array().unwrap().len(), 1);
    assert_eq!(second["unknowns"][0]["id"], tomatoes[1]);
    assert!(second.get("next_cursor").is_none());
    assert_eq!(second["total"], 3);

    // The same over gRPC.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let grpc_url = server.grpc_url().unwrap();
    let (listed, crop, labelled, missing) = runtime.block_on(async move {
        let mut client = RecognitionClient::connect(grpc_url).await.unwrap();
        let listed = client
            .list_unknowns(pb::ListUnknownsRequest {
                limit: 10,
                before: 0,
            })
            .await
            .unwrap()
            .into_inner();
        let newest = listed.unknowns[0].id;
        let got = client
            .get_unknown(pb::UnknownRef { id: newest })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(got.source, "classify");
        let crop = client
            .get_unknown_crop(pb::UnknownRef { id: newest })
            .await
            .unwrap()
            .into_inner();
        let labelled = client
            .label_unknown(pb::LabelUnknownRequest {
                id: newest,
                label: Some(pb::Label {
                    category: "tomato".into(),
                    instance: String::new(),
                }),
            })
            .await
            .unwrap()
            .into_inner();
        let dismissed = client
            .dismiss_unknown(pb::UnknownRef {
                id: listed.unknowns[1].id,
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(dismissed.id, listed.unknowns[1].id);
        let missing = client
            .dismiss_unknown(pb::UnknownRef { id: newest })
            .await
            .unwrap_err();
        (listed, crop, labelled, missing)
    });
    assert_eq!(listed.total, 3);
    assert_eq!(listed.unknowns[0].id, tomatoes[3]);
    assert!(image::load_from_memory(&crop.png).is_ok());
    assert_eq!(labelled.id, tomatoes[3]);
    assert!(labelled.learned.unwrap().new_class);
    assert_eq!(missing.code(), tonic::Code::NotFound);
    assert_eq!(
        missing.metadata().get("lore-error-code").unwrap(),
        "unknown_not_found"
    );
    let page = get(&http, &server, "/v1/unknowns");
    assert_eq!(page["total"], 1);
    assert_eq!(page["unknowns"][0]["id"], tomatoes[1]);

    // Labels of categories the learner did not know say nothing about calibration; one of a known
    // category (tomato, since the gRPC label) is held-out evidence.
    assert_eq!(stats(&http, &server)["calibration"]["evidence"], 0);
    let response = label(&http, &server, tomatoes[1], json!({"category": "tomato"}));
    assert_eq!(response.status().as_u16(), 200);
    let calibration = stats(&http, &server)["calibration"].clone();
    assert_eq!(calibration["evidence"], 1, "{calibration}");
    assert_eq!(calibration["sources"]["unknowns"], 1);
    assert!(server.terminate());
}

#[test]
fn an_observation_that_ends_unsure_queues_one_view() {
    if !common::eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    teach_cups_and_cars(&http, &server);
    server.client().settle().unwrap();

    let opened: Value = http
        .post(server.url("/v1/observe"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let session = opened["id"].as_str().unwrap().to_string();
    // Two views of an object never taught: each one alone is unknown.
    for file in ["dog1-022-000.jpg", "dog1-045-180.jpg"] {
        let form = multipart::Form::new().part(
            "rgb",
            multipart::Part::bytes(std::fs::read(eth80("dog", "dog1", file)).unwrap()),
        );
        let step: Value = http
            .post(server.url(&format!("/v1/observe/{session}/views")))
            .multipart(form)
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_eq!(step["view_unknown"], true, "{step}");
    }
    assert_eq!(
        get(&http, &server, "/v1/unknowns")["total"],
        0,
        "session views are not queued one by one"
    );
    let closed: Value = http
        .delete(server.url(&format!("/v1/observe/{session}")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(closed["unknown"], true, "{closed}");
    let id = closed["unknown_id"]
        .as_u64()
        .expect("the session queued a view");
    let page = get(&http, &server, "/v1/unknowns");
    assert_eq!(page["total"], 1, "{page}");
    let entry = &page["unknowns"][0];
    assert_eq!(entry["id"], id);
    assert_eq!(entry["source"]["kind"], "observation");
    assert_eq!(entry["source"]["session"], session.as_str());
    assert!(entry["source"]["view"].as_u64().unwrap() < 2);

    // A confident session of a taught object queues nothing (three views of one learned instance reach
    // 0.96 fused: a stopping rule at 0.9 is met).
    let opened: Value = http
        .post(server.url("/v1/observe"))
        .json(&json!({"policy": {"confidence_threshold": 0.9}}))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let session = opened["id"].as_str().unwrap().to_string();
    let views = eth80_views("car", "car1");
    for file in views.iter().step_by(4).take(3) {
        let form = multipart::Form::new()
            .part("rgb", multipart::Part::bytes(std::fs::read(file).unwrap()));
        let step: Value = http
            .post(server.url(&format!("/v1/observe/{session}/views")))
            .multipart(form)
            .send()
            .unwrap()
            .json()
            .unwrap();
        if step["done"] == true {
            break;
        }
    }
    let closed: Value = http
        .delete(server.url(&format!("/v1/observe/{session}")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(closed["category"], "car", "{closed}");
    assert_eq!(closed["done"], true, "{closed}");
    assert!(closed.get("unknown_id").is_none(), "{closed}");
    assert_eq!(get(&http, &server, "/v1/unknowns")["total"], 1);
    assert!(server.terminate());
}

#[test]
fn an_acknowledged_label_survives_a_crash_exactly_once() {
    if !common::eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    teach_cups_and_cars(&http, &server);
    let horse = eth80("horse", "horse1", "horse1-022-180.jpg");
    let id = queue_unknown(&server, &horse);
    let other = queue_unknown(&server, &eth80("pear", "pear1", "pear1-022-180.jpg"));
    let before = stats(&http, &server);
    let response = label(&http, &server, id, json!({"category": "horse"}));
    assert_eq!(response.status().as_u16(), 200);
    let acknowledged = stats(&http, &server);
    // A crash right after the acknowledgement.
    server.kill();

    let restarted = Server::start(data.path(), &[]).expect("lore starts");
    let recovered = stats(&http, &restarted);
    assert_eq!(fingerprint(&recovered), fingerprint(&acknowledged));
    assert_eq!(
        recovered["inputs_learned"].as_u64().unwrap(),
        before["inputs_learned"].as_u64().unwrap() + 1,
        "learned exactly once"
    );
    assert_eq!(recovered["accuracy"]["unknowns_labelled"], 1);
    assert_eq!(recovered["unknowns"]["queued"], 1);
    expect_error(
        http.get(restarted.url(&format!("/v1/unknowns/{id}")))
            .send()
            .unwrap(),
        404,
        "unknown_not_found",
    );
    expect_error(
        label(&http, &restarted, id, json!({"category": "horse"})),
        404,
        "unknown_not_found",
    );
    assert_eq!(
        fingerprint(&stats(&http, &restarted)),
        fingerprint(&acknowledged)
    );
    // The entry not labelled survived with its crop.
    assert_eq!(
        get(&http, &restarted, &format!("/v1/unknowns/{other}"))["id"],
        other
    );
    assert_eq!(
        restarted.client().classify_file(&horse).unwrap()["category"],
        "horse"
    );
    assert!(restarted.terminate());
}

#[test]
fn an_abandoned_unsure_observation_queues_its_view_when_it_expires() {
    if !common::eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &["--session-idle-secs", "1"]).expect("lore starts");
    teach_cups_and_cars(&http, &server);
    let opened: Value = http
        .post(server.url("/v1/observe"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let session = opened["id"].as_str().unwrap().to_string();
    let form = multipart::Form::new().part(
        "rgb",
        multipart::Part::bytes(std::fs::read(eth80("cow", "cow1", "cow1-022-000.jpg")).unwrap()),
    );
    let step: Value = http
        .post(server.url(&format!("/v1/observe/{session}/views")))
        .multipart(form)
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(step["view_unknown"], true, "{step}");
    // Nobody closes it; the server's sweep expires it without any request touching the sessions.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let page = loop {
        let page = get(&http, &server, "/v1/unknowns");
        if page["total"] == 1 {
            break page;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the expired session queued nothing: {page}"
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    };
    assert_eq!(page["unknowns"][0]["source"]["session"], session.as_str());
    assert_eq!(page["unknowns"][0]["source"]["view"], 0);
    expect_error(
        http.get(server.url(&format!("/v1/observe/{session}")))
            .send()
            .unwrap(),
        404,
        "not_found",
    );
    assert!(server.terminate());
}
