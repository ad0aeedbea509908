//! Replicas that followed the writer's stream answer exactly as the writer does, and refuse to learn.

use lore_proto::{pb, RecognitionClient};
use serde_json::{json, Value};

use crate::common;
use crate::harness::{self, *};

#[test]
fn replicas_answer_as_the_writer() {
    let _one = exclusive();
    if !common::eth80_present() {
        return;
    }
    let Some(nats) = Nats::start() else {
        return;
    };
    let http = client();
    let name = fleet_name("replicas");
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    // A network hash every ten entries, so replicas compare theirs several times over this test.
    let writer = start_node(
        &nats,
        &name,
        "writer",
        "writer",
        dirs[0].path(),
        &["--fleet-hash-every", "10"],
    );
    let replicas = [
        start_node(&nats, &name, "replica", "replica-a", dirs[1].path(), &[]),
        start_node(&nats, &name, "replica", "replica-b", dirs[2].path(), &[]),
    ];
    let replica_refs: Vec<_> = replicas.iter().collect();

    let objects = [
        ("apple", "apple1"),
        ("apple", "apple2"),
        ("car", "car1"),
        ("car", "car2"),
        ("cup", "cup1"),
        ("cup", "cup2"),
    ];
    let (taught, held_back) = eth80_split(&objects, |i| i % 4 == 0, |i| i % 10 == 5);
    for (category, instance, views) in &taught {
        learn(&writer, category, instance, views);
    }
    let entries: usize = taught.iter().map(|(_, _, v)| v.len()).sum();

    let state = settle_all(&http, &writer, &replica_refs);
    assert!(
        state["position"].as_u64().unwrap() > 0,
        "the writer acknowledged nothing after {entries} entries: {state}"
    );
    let writer_stats = writer.client().stats().unwrap();
    assert_eq!(
        writer_stats["inputs_learned"].as_u64(),
        Some(entries as u64),
        "{writer_stats}"
    );

    let expected = classify_all(&writer, &held_back);
    assert!(
        expected
            .iter()
            .any(|a| a["category"].as_str().is_some_and(|c| !c.is_empty())),
        "the writer names no category for any held-back view: {expected:?}"
    );
    for replica in &replicas {
        let answers = classify_all(replica, &held_back);
        for ((file, mine), theirs) in held_back.iter().zip(&answers).zip(&expected) {
            assert_eq!(
                mine,
                theirs,
                "replica {} answers {} unlike the writer",
                replica.http_addr(),
                file.display()
            );
        }
    }
    // Classifying may queue unknowns; whatever it wrote reaches the replicas too.
    let state = converge(&http, &writer, &replica_refs);
    let hash = state["state_hash"].as_str().unwrap().to_string();
    assert_eq!(hash.len(), 64, "state_hash is hex SHA-256: {state}");
    assert_eq!(state["role"], "writer");
    assert_eq!(state["enabled"], true);
    assert_eq!(state["fleet"], name.as_str());
    assert_eq!(state["ack"], "fleet");
    assert_eq!(state["fenced"], false);

    for replica in &replicas {
        let (status, body) = get(&http, replica, "/readyz");
        assert_eq!(status, 200, "replica /readyz: {body}");
        let view = fleet(&http, replica);
        assert_eq!(view["role"], "replica", "{view}");
        assert_eq!(view["state_hash"], hash.as_str(), "{view}");
        assert_eq!(view["diverged"], false, "{view}");
        assert_eq!(view["ready"], true, "{view}");
        assert_eq!(view["writer"]["node"], "writer", "{view}");
        assert_eq!(
            learned_figures(&replica.client().stats().unwrap()),
            learned_figures(&writer.client().stats().unwrap()),
            "replica {} learned otherwise than the writer",
            replica.http_addr()
        );
    }

    // A replica refuses to learn, names the writer, and changes nothing.
    let replica = &replicas[0];
    let before = learned_figures(&replica.client().stats().unwrap());
    let position = fleet(&http, replica)["position"].clone();
    let (status, body) = post_examples(
        &http,
        replica,
        "tomato",
        "tomato1",
        &common::eth80_views("tomato", "tomato1")[..2],
    );
    assert_eq!(status, 409, "POST /v1/examples on a replica: {body}");
    assert_eq!(body["error"]["code"], "read_only_replica", "{body}");
    let held = &held_back[0];
    let correction = reqwest::blocking::multipart::Form::new()
        .text("category", "tomato")
        .part(
            "rgb",
            reqwest::blocking::multipart::Part::bytes(std::fs::read(held).unwrap())
                .file_name("view.jpg"),
        );
    let refusals = [
        (
            "POST /v1/corrections",
            http.post(replica.url("/v1/corrections"))
                .multipart(correction)
                .send()
                .unwrap(),
        ),
        (
            "DELETE /v1/classes/apple",
            http.delete(replica.url("/v1/classes/apple"))
                .send()
                .unwrap(),
        ),
        (
            "POST /v1/classes:forget",
            http.post(replica.url("/v1/classes:forget"))
                .json(&json!({ "category": "car", "instance": "car1" }))
                .send()
                .unwrap(),
        ),
    ];
    for (call, response) in refusals {
        let status = response.status().as_u16();
        let refusal: Value = response.json().unwrap_or(Value::Null);
        assert_eq!(
            (status, &refusal["error"]["code"]),
            (409, &json!("read_only_replica")),
            "{call} on a replica: {refusal}"
        );
    }
    let grpc = tokio::runtime::Runtime::new()
        .unwrap()
        .block_on(async {
            let mut client = RecognitionClient::connect(replica.grpc_url().unwrap())
                .await
                .unwrap();
            client
                .forget(pb::ForgetRequest {
                    category: "cup".into(),
                    instance: String::new(),
                })
                .await
        })
        .expect_err("gRPC Forget on a replica is refused");
    assert_eq!(grpc.code(), tonic::Code::FailedPrecondition, "{grpc:?}");
    assert_eq!(learned_figures(&replica.client().stats().unwrap()), before);
    assert_eq!(fleet(&http, replica)["position"], position);
    assert_eq!(fleet(&http, replica)["state_hash"], hash.as_str());

    for replica in &replicas {
        let view = fleet_brief(&http, replica);
        let checks = &view["hash_checks"];
        assert!(
            checks["matched"].as_u64().is_some_and(|m| m > 0) && checks["mismatched"] == 0,
            "the replica compared network hashes with the writer's: {view}"
        );
        assert!(
            view["lag_ms"]["samples"].as_u64().is_some_and(|n| n > 0),
            "the replica measures its lag: {view}"
        );
    }

    // The writer sees both replicas through their heartbeats.
    let seen = wait_fleet(
        &http,
        &writer,
        "the writer to list both replicas as peers",
        harness::CONVERGE,
        |state| {
            ["replica-a", "replica-b"].iter().all(|node| {
                peers(state).iter().any(|p| {
                    p["node"] == *node
                        && p["role"] == "replica"
                        && p["position"] == state["position"]
                })
            })
        },
    );
    for peer in peers(&seen) {
        assert_eq!(peer["diverged"], false, "{seen}");
    }
    let stats = writer.client().stats().unwrap();
    assert!(
        stats["fleet"].is_object(),
        "/v1/stats has no fleet: {stats}"
    );
    assert_eq!(stats["fleet"]["role"], "writer");
    assert_eq!(stats["fleet"]["position"], state["position"]);

    let metrics = http
        .get(writer.url("/metrics"))
        .send()
        .unwrap()
        .text()
        .unwrap();
    for metric in [
        "lore_fleet_position",
        "lore_fleet_pending_entries",
        "lore_fleet_publish_seconds",
        "lore_fleet_peers",
    ] {
        assert!(metrics.contains(metric), "/metrics has no {metric}");
    }

    // Last, as it fails alone when the writer advertises an address other than the one it listens on:
    // replicas tell clients where to send writes.
    let message = body["error"]["message"].as_str().unwrap_or_default();
    assert!(
        message.contains(&writer.url("")),
        "the refusal names the writer at {}: {message}",
        writer.url("")
    );
    for replica in &replicas {
        let view = fleet(&http, replica);
        assert_eq!(
            view["writer"]["url"]
                .as_str()
                .map(|u| u.trim_end_matches('/')),
            Some(writer.url("").as_str()),
            "{view}"
        );
    }
    assert_eq!(
        state["writer"]["url"]
            .as_str()
            .map(|u| u.trim_end_matches('/')),
        Some(writer.url("").as_str()),
        "{state}"
    );
}

fn peers(state: &Value) -> Vec<Value> {
    state["peers"].as_array().cloned().unwrap_or_default()
}
