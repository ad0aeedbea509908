//! Access control through the real binary: every route and RPC against every kind of caller, refusal to
//! serve unauthenticated on a reachable address, key rotation without restart, rate limits, the audit trail.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::common;

use common::Server;
use lore::access::keys::toml_entry;
use lore::access::Role;
use lore_proto::{pb, RecognitionClient};
use serde_json::Value;

const ROBOT: &str = "lore_robotkey0000000000000000000000000000000000000000000000000000001";
const TUTOR: &str = "lore_tutorkey0000000000000000000000000000000000000000000000000000002";
const ALICE: &str = "lore_alicekey0000000000000000000000000000000000000000000000000000003";
const LATER: &str = "lore_laterkey0000000000000000000000000000000000000000000000000000004";

fn keys_file(dir: &Path, entries: &[(&str, Role, &str)]) -> std::path::PathBuf {
    let path = dir.join("keys.toml");
    let text: String = entries
        .iter()
        .map(|(name, role, key)| toml_entry(name, *role, key))
        .collect();
    std::fs::write(&path, text).unwrap();
    path
}

fn call(
    http: &reqwest::blocking::Client,
    server: &Server,
    method: &str,
    path: &str,
    key: Option<&str>,
) -> (u16, String) {
    let url = server.url(path);
    let mut request = match method {
        "GET" => http.get(url),
        "POST" => http
            .post(url)
            .header("content-type", "application/json")
            .body("{}"),
        "DELETE" => http.delete(url),
        other => panic!("{other}"),
    };
    if let Some(key) = key {
        request = request.header("authorization", format!("Bearer {key}"));
    }
    let response = request.send().unwrap();
    let status = response.status().as_u16();
    // An event stream never ends; its head is the answer.
    let streaming = response
        .headers()
        .get("content-type")
        .is_some_and(|v| v == "text/event-stream");
    if streaming {
        return (status, String::new());
    }
    (status, response.text().unwrap_or_default())
}

fn concrete(template: &str) -> String {
    template
        .split('/')
        .map(|s| if s.starts_with('{') { "0" } else { s })
        .collect::<Vec<_>>()
        .join("/")
}

#[test]
fn every_route_and_rpc_admits_exactly_the_roles_the_table_says() {
    let data = tempfile::tempdir().unwrap();
    let keys = keys_file(
        data.path(),
        &[
            ("arm-7", Role::Robot, ROBOT),
            ("tim", Role::Tutor, TUTOR),
            ("alice", Role::Operator, ALICE),
        ],
    );
    let store = data.path().join("store");
    let server =
        Server::start(&store, &["--api-keys", keys.to_str().unwrap()]).expect("lore starts");
    let http = reqwest::blocking::Client::new();
    let stats_before: Value =
        serde_json::from_str(&call(&http, &server, "GET", "/v1/stats", Some(ALICE)).1).unwrap();

    let callers: [(&str, Option<&str>, Option<Role>); 5] = [
        ("no key", None, None),
        ("wrong key", Some("lore_wrong"), None),
        ("robot", Some(ROBOT), Some(Role::Robot)),
        ("tutor", Some(TUTOR), Some(Role::Tutor)),
        ("operator", Some(ALICE), Some(Role::Operator)),
    ];
    // Refusals first (they must change nothing), then the allowed calls.
    for pass in ["refused", "allowed"] {
        for (method, template, operation) in lore::api::auth::HTTP_OPERATIONS {
            for (who, key, role) in &callers {
                let allowed = match role {
                    Some(r) => r.may(*operation),
                    None => operation.minimum() == lore::access::Minimum::Public,
                };
                if (pass == "allowed") != allowed {
                    continue;
                }
                let (status, body) = call(&http, &server, method, &concrete(template), *key);
                if allowed {
                    assert!(
                        status != 401 && status != 403,
                        "{who}: {method} {template} should be allowed: {status} {body}"
                    );
                } else {
                    let expected = if role.is_none() { 401 } else { 403 };
                    assert_eq!(status, expected, "{who}: {method} {template}: {body}");
                }
            }
        }
        if pass == "refused" {
            let after: Value =
                serde_json::from_str(&call(&http, &server, "GET", "/v1/stats", Some(ALICE)).1)
                    .unwrap();
            for field in ["nodes", "stored_views", "inputs_learned"] {
                assert_eq!(after[field], stats_before[field], "{field}");
            }
            assert_eq!(after["mutations"]["recent"].as_array().unwrap().len(), 0);
        }
    }

    // gRPC: a read-only RPC per role boundary, with and without keys.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(server.grpc_url().unwrap())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut client = RecognitionClient::new(channel.clone());
        let with = |key: Option<&str>| {
            let mut request = tonic::Request::new(pb::GetStatsRequest {});
            if let Some(key) = key {
                request
                    .metadata_mut()
                    .insert("authorization", format!("Bearer {key}").parse().unwrap());
            }
            request
        };
        for (key, code) in [
            (None, Some(tonic::Code::Unauthenticated)),
            (Some("lore_wrong"), Some(tonic::Code::Unauthenticated)),
            (Some(ROBOT), Some(tonic::Code::PermissionDenied)),
            (Some(TUTOR), Some(tonic::Code::PermissionDenied)),
            (Some(ALICE), None),
        ] {
            let result = client.get_stats(with(key)).await;
            assert_eq!(result.as_ref().err().map(|s| s.code()), code, "{key:?}");
        }
        // Every RPC × every caller: an empty message (a valid protobuf of any request type) is enough to reach
        // the access check, which comes before any validation of the request.
        for (rpc, operation) in lore::api::auth::GRPC_OPERATIONS {
            for (who, key, role) in &callers {
                let allowed = match role {
                    Some(r) => r.may(*operation),
                    None => operation.minimum() == lore::access::Minimum::Public,
                };
                let mut grpc = tonic::client::Grpc::new(channel.clone());
                grpc.ready().await.unwrap();
                let path = format!("/lore.v1.Recognition/{rpc}").parse().unwrap();
                let mut request = tonic::Request::new(());
                if let Some(key) = key {
                    request
                        .metadata_mut()
                        .insert("authorization", format!("Bearer {key}").parse().unwrap());
                }
                let codec = tonic_prost::ProstCodec::<(), ()>::default();
                let call = grpc.unary(request, path, codec);
                // A streaming RPC that was let in may keep its stream open: that is an admission too.
                let code = match tokio::time::timeout(Duration::from_secs(5), call).await {
                    Ok(Err(status)) => Some(status.code()),
                    Ok(Ok(_)) | Err(_) => None,
                };
                if allowed {
                    assert!(
                        !matches!(
                            code,
                            Some(tonic::Code::Unauthenticated | tonic::Code::PermissionDenied)
                        ),
                        "{who}: {rpc} should be allowed: {code:?}"
                    );
                } else {
                    let expected = if role.is_none() {
                        tonic::Code::Unauthenticated
                    } else {
                        tonic::Code::PermissionDenied
                    };
                    assert_eq!(code, Some(expected), "{who}: {rpc}");
                }
            }
        }
        let mut request = tonic::Request::new(pb::ListUnknownsRequest::default());
        request
            .metadata_mut()
            .insert("authorization", format!("Bearer {TUTOR}").parse().unwrap());
        client.list_unknowns(request).await.unwrap();
    });

    // A forget by alice is in the trail with her name; her key is nowhere in the log or the store.
    let (status, _) = call(
        &http,
        &server,
        "DELETE",
        "/v1/classes/nothing-here",
        Some(ALICE),
    );
    assert_eq!(status, 404);
    let (status, _) = call(&http, &server, "POST", "/v1/observe", Some(ROBOT));
    assert_eq!(status, 200);
    let (_, body) = call(&http, &server, "GET", "/v1/audit?actor=arm-7", Some(ALICE));
    let audit: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(audit["mutations"][0]["actor"], "arm-7", "{audit}");
    assert_eq!(audit["mutations"][0]["operation"], "open_observation");
    let stats: Value =
        serde_json::from_str(&call(&http, &server, "GET", "/v1/stats", Some(ALICE)).1).unwrap();
    assert!(
        stats["mutations"]["per_actor"]["arm-7"].as_u64().unwrap() >= 1,
        "{stats}"
    );
    drop(server);
    let log = std::fs::read_dir(&store).unwrap().count();
    assert!(log > 0);
    for entry in walk(&store) {
        let bytes = std::fs::read(&entry).unwrap();
        for key in [ROBOT, TUTOR, ALICE] {
            assert!(
                !bytes.windows(key.len()).any(|w| w == key.as_bytes()),
                "{} holds a key",
                entry.display()
            );
        }
    }
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(walk(&path));
        } else {
            out.push(path);
        }
    }
    out
}

#[test]
fn refuses_a_reachable_address_without_keys_unless_told() {
    let data = tempfile::tempdir().unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_lore"))
        .args([
            "serve",
            "--http-addr",
            "0.0.0.0:0",
            "--grpc-addr",
            "127.0.0.1:0",
            "--data-dir",
        ])
        .arg(data.path())
        .arg("--model-dir")
        .arg(common::model_dir())
        .env_remove("LORE_CONFIG")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    assert!(!output.status.success());
    let message = String::from_utf8_lossy(&output.stderr);
    assert!(
        message.contains("--api-keys") && message.contains("--allow-unauthenticated"),
        "{message}"
    );

    let allowed = Server::start(data.path(), &["--allow-unauthenticated"]).expect("lore starts");
    assert!(allowed.terminate());
}

#[test]
fn rotated_keys_work_without_a_restart_and_a_tiny_bucket_refuses() {
    let data = tempfile::tempdir().unwrap();
    let keys = keys_file(data.path(), &[("alice", Role::Operator, ALICE)]);
    let server = Server::start(
        &data.path().join("store"),
        &[
            "--api-keys",
            keys.to_str().unwrap(),
            "--rate-limit-robot",
            "0.2",
        ],
    )
    .expect("lore starts");
    let http = reqwest::blocking::Client::new();
    let wait_for = |key: &str, expected: u16| {
        let deadline = std::time::Instant::now() + Duration::from_secs(20);
        loop {
            let (status, _) = call(&http, &server, "GET", "/v1/stats", Some(key));
            if status == expected {
                return;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "{key}: still {status}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    };
    wait_for(ALICE, 200);
    // Rewriting the file: the new key works, the removed one is refused.
    keys_file(data.path(), &[("alice-2", Role::Operator, LATER)]);
    wait_for(LATER, 200);
    wait_for(ALICE, 401);
    // SIGHUP, after a broken file was refused.
    std::fs::write(&keys, "not toml [").unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    wait_for(LATER, 200);
    keys_file(
        data.path(),
        &[
            ("alice-2", Role::Operator, LATER),
            ("arm", Role::Robot, ROBOT),
        ],
    );
    let pid = server.pid().to_string();
    assert!(Command::new("kill")
        .args(["-HUP", &pid])
        .status()
        .unwrap()
        .success());
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    loop {
        let (status, _) = call(&http, &server, "GET", "/v1/classes", Some(ROBOT));
        if status == 403 {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "{status}");
        std::thread::sleep(Duration::from_millis(100));
    }
    // The robot bucket (0.2/s, burst 1) is empty after the 403s above or one more call.
    let mut limited = None;
    for _ in 0..3 {
        let response = http
            .post(server.url("/v1/observe"))
            .header("authorization", format!("Bearer {ROBOT}"))
            .header("content-type", "application/json")
            .body("{}")
            .send()
            .unwrap();
        if response.status().as_u16() == 429 {
            limited = Some(response);
            break;
        }
    }
    let limited = limited.expect("a 429");
    let retry: u64 = limited.headers()["retry-after"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!((1..=5).contains(&retry), "{retry}");
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(server.grpc_url().unwrap())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut client = RecognitionClient::new(channel.clone());
        let mut request = tonic::Request::new(pb::OpenObservationRequest::default());
        request
            .metadata_mut()
            .insert("authorization", format!("Bearer {ROBOT}").parse().unwrap());
        let status = client.open_observation(request).await.unwrap_err();
        assert_eq!(status.code(), tonic::Code::ResourceExhausted);
        assert!(status.metadata().get("retry-after").is_some());
    });
    let log = server.log();
    assert!(log.contains("NOT reloaded"), "{log}");
    for key in [ALICE, LATER, ROBOT] {
        assert!(!log.contains(key), "the log holds a key");
    }
}
