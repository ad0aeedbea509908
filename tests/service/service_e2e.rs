//! The real binary, real HTTP and gRPC servers, a real sled store on disk.

use crate::common;

use common::Server;
use lore_proto::{pb, RecognitionClient};
use serde_json::Value;

fn get_json(client: &reqwest::blocking::Client, url: &str) -> (u16, Value) {
    let response = client.get(url).send().expect("request is answered");
    let status = response.status().as_u16();
    (status, response.json().expect("body is JSON"))
}

#[test]
fn serves_health_metrics_and_stats_over_http_and_grpc_and_survives_restart() {
    let data = tempfile::tempdir().unwrap();
    let http = reqwest::blocking::Client::new();
    let runtime = tokio::runtime::Runtime::new().unwrap();

    let server = Server::start(data.path(), &[]).expect("lore starts");
    let (status, health) = get_json(&http, &server.url("/healthz"));
    assert_eq!((status, health["status"].as_str()), (200, Some("ok")));
    let (status, _) = get_json(&http, &server.url("/readyz"));
    assert_eq!(status, 200);
    let (status, stats) = get_json(&http, &server.url("/v1/stats"));
    assert_eq!(status, 200);
    let schema_version = stats["schema_version"].as_u64().unwrap();
    assert_eq!(
        schema_version,
        lore::store::migrate::latest_version() as u64
    );
    assert!(stats["bytes_on_disk"].as_u64().unwrap() > 0);
    let (status, classes) = get_json(&http, &server.url("/v1/classes"));
    assert_eq!(status, 200);
    assert!(classes["classes"].is_array());

    let metrics = http
        .get(server.url("/metrics"))
        .send()
        .unwrap()
        .text()
        .unwrap();
    assert!(metrics
        .contains("lore_http_requests_total{method=\"GET\",route=\"/v1/stats\",status=\"200\"} 1"));
    assert!(metrics.contains("lore_store_bytes_on_disk"));
    assert!(metrics.contains("lore_build_info"));

    let openapi = http.get(server.url("/openapi.json")).send().unwrap();
    let openapi: Value = openapi.json().unwrap();
    assert!(openapi["paths"]["/v1/stats"]["get"].is_object());

    let grpc_url = server.grpc_url().unwrap();
    let grpc_stats = runtime.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(grpc_url.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
        let serving = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: "lore.v1.Recognition".into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            serving.status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );
        let mut client = RecognitionClient::new(channel);
        let classes = client
            .list_classes(pb::ListClassesRequest {})
            .await
            .unwrap()
            .into_inner();
        assert!(classes.classes.len() as u64 == stats["classes"].as_u64().unwrap());
        client
            .get_stats(pb::GetStatsRequest {})
            .await
            .unwrap()
            .into_inner()
    });
    assert_eq!(grpc_stats.schema_version as u64, schema_version);
    assert_eq!(grpc_stats.classes, stats["classes"].as_u64().unwrap());
    let grpc_metrics = http
        .get(server.url("/metrics"))
        .send()
        .unwrap()
        .text()
        .unwrap();
    assert!(grpc_metrics.contains("lore_grpc_requests_total{code=\"Ok\",rpc=\"GetStats\"} 1"));

    assert!(server.terminate(), "graceful shutdown exits cleanly");

    let restarted = Server::start(data.path(), &[]).expect("lore starts");
    let (_, again) = get_json(&http, &restarted.url("/v1/stats"));
    assert_eq!(again["schema_version"], stats["schema_version"]);
    assert_eq!(again["classes"], stats["classes"]);
    assert_eq!(again["nodes"], stats["nodes"]);
    assert_eq!(again["stored_views"], stats["stored_views"]);
    assert!(restarted.terminate());
}

#[test]
fn malformed_requests_get_typed_errors() {
    let data = tempfile::tempdir().unwrap();
    let http = reqwest::blocking::Client::new();
    let server = Server::start(data.path(), &["--max-body-bytes", "4096"]).expect("lore starts");

    let (status, body) = get_json(&http, &server.url("/v1/nowhere"));
    assert_eq!(status, 404);
    assert_eq!(body["error"]["code"], "not_found");

    let response = http.delete(server.url("/v1/stats")).send().unwrap();
    assert_eq!(response.status().as_u16(), 405);
    let body: Value = response.json().unwrap();
    assert_eq!(body["error"]["code"], "method_not_allowed");

    let (_, stats) = get_json(&http, &server.url("/v1/stats"));
    assert_eq!(stats["nodes"], 0);
    assert!(server.terminate());
}

#[test]
fn a_config_file_sets_flags_below_the_environment_and_rejects_unknown_keys() {
    let data = tempfile::tempdir().unwrap();
    let config = data.path().join("lore.toml");
    std::fs::write(&config, "max_body_bytes = 1000\nlog_format = \"json\"\n").unwrap();
    let path = config.to_str().unwrap();
    let server = Server::start_with_env(&data.path().join("db"), &[], &[("LORE_CONFIG", path)])
        .expect("lore starts");
    let response = reqwest::blocking::Client::new()
        .post(server.url("/v1/classify"))
        .header("content-type", "application/json")
        .body(vec![b' '; 2000])
        .send()
        .unwrap();
    assert_eq!(
        response.status().as_u16(),
        413,
        "the file's body limit applies"
    );
    assert!(
        server.log().lines().any(|l| l.starts_with('{')),
        "JSON logs from the file"
    );
    assert!(server.terminate());

    // The environment wins over the file.
    let server = Server::start_with_env(
        &data.path().join("db"),
        &[],
        &[("LORE_CONFIG", path), ("LORE_MAX_BODY_BYTES", "100000")],
    )
    .expect("lore starts");
    let response = reqwest::blocking::Client::new()
        .post(server.url("/v1/classify"))
        .header("content-type", "application/json")
        .body(vec![b' '; 2000])
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 400);
    assert!(server.terminate());

    std::fs::write(&config, "max_bodee_bytes = 1000\n").unwrap();
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_lore"))
        .arg("serve")
        .env("LORE_CONFIG", path)
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("unknown key `max_bodee_bytes`") && stderr.contains("max_body_bytes"),
        "{stderr}"
    );
}
