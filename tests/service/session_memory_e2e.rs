//! What open sessions cost the real server: memory taken by teaching sessions comes back when they close,
//! and all sessions together stay within `--session-memory-bytes`, refusing views beyond it with a typed
//! error that changes nothing.

use crate::common;

use common::{eth80_present, eth80_views, rgb_crops, rgb_form, Server};
use reqwest::blocking::Client;
use serde_json::{json, Value};

/// Learns a few objects, so sessions start from a network of several labels.
fn learn_some(server: &Server) {
    for category in ["car", "pear", "apple", "dog"] {
        let instance = format!("{category}1");
        server
            .client()
            .learn(
                category,
                Some(&instance),
                &rgb_crops(&eth80_views(category, &instance)[..20]),
            )
            .expect("the server learns");
    }
}

fn open_teach(server: &Server, http: &Client, instance: &str) -> String {
    let response = http
        .post(server.url("/v1/teach"))
        .json(&json!({"label": {"category": "cup", "instance": instance}}))
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    let opened: Value = response.json().unwrap();
    opened["id"].as_str().unwrap().to_string()
}

fn post_views(
    server: &Server,
    http: &Client,
    id: &str,
    files: &[std::path::PathBuf],
) -> reqwest::blocking::Response {
    http.post(server.url(&format!("/v1/teach/{id}/views")))
        .multipart(rgb_form(files))
        .send()
        .unwrap()
}

fn abort(server: &Server, http: &Client, id: &str) {
    let response = http
        .delete(server.url(&format!("/v1/teach/{id}")))
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
}

/// A gauge's value in the `/metrics` exposition.
fn gauge(server: &Server, http: &Client, name: &str) -> f64 {
    let text = http
        .get(server.url("/metrics"))
        .send()
        .unwrap()
        .text()
        .unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no {name} in\n{text}"))
}

/// Each teaching session once copied the network's whitening statistics (13 MB at 1280 dimensions), and
/// the freed copies stayed with the process: three rounds of 64 sessions grew it from 0.9 to 1.4 GB.
#[test]
fn teaching_sessions_give_their_memory_back() {
    if !eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    learn_some(&server);
    let cups = eth80_views("cup", "cup1");
    let mut after = Vec::new();
    for _round in 0..3 {
        let ids: Vec<String> = (0..64)
            .map(|k| {
                let id = open_teach(&server, &http, &format!("cup{k}"));
                for v in 0..3 {
                    let file = &cups[(k * 3 + v) % cups.len()];
                    let response = post_views(&server, &http, &id, std::slice::from_ref(file));
                    assert_eq!(response.status().as_u16(), 200, "{:?}", response.text());
                }
                id
            })
            .collect();
        assert_eq!(server.client().stats().unwrap()["sessions"]["teaching"], 64);
        for id in &ids {
            abort(&server, &http, id);
        }
        assert_eq!(
            server.client().stats().unwrap()["sessions"]["memory_bytes"],
            0
        );
        after.push(server.resident_bytes().unwrap());
    }
    eprintln!("resident after each round: {after:?}");
    assert!(
        after[2] as f64 <= 1.5 * after[0] as f64,
        "resident memory kept growing: {after:?}"
    );
}

/// A gauge's value now.
fn held(server: &Server, http: &Client) -> u64 {
    gauge(server, http, "lore_session_memory_bytes") as u64
}

#[test]
fn sessions_stay_within_their_memory_budget() {
    if !eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let cups = eth80_views("cup", "cup1");
    // What two sessions and three views hold, measured under the default budget; the budget of the test is
    // that plus half a view. Sessions live in memory only, so the restarted server has none open.
    let budget = {
        let server = Server::start(data.path(), &[]).expect("lore starts");
        for category in ["car", "pear"] {
            let instance = format!("{category}1");
            server
                .client()
                .learn(
                    category,
                    Some(&instance),
                    &rgb_crops(&eth80_views(category, &instance)[..5]),
                )
                .expect("the server learns");
        }
        assert_eq!(held(&server, &http), 0);
        let a = open_teach(&server, &http, "cup1");
        open_teach(&server, &http, "cup2");
        let opened = held(&server, &http);
        assert!(opened > 0, "the probes are held");
        let mut view = 0;
        for file in &cups[..3] {
            let before = held(&server, &http);
            let response = post_views(&server, &http, &a, std::slice::from_ref(file));
            assert_eq!(response.status().as_u16(), 200, "{:?}", response.text());
            view = held(&server, &http) - before;
            assert!(view >= std::fs::metadata(file).unwrap().len());
        }
        let three = held(&server, &http);
        abort(&server, &http, &a);
        assert!(held(&server, &http) < opened);
        assert!(server.terminate());
        three + view / 2
    };
    let server = Server::start(
        data.path(),
        &["--session-memory-bytes", &budget.to_string()],
    )
    .expect("lore starts");
    assert_eq!(
        gauge(&server, &http, "lore_session_memory_budget_bytes"),
        budget as f64
    );
    assert_eq!(held(&server, &http), 0);
    let a = open_teach(&server, &http, "cup1");
    let b = open_teach(&server, &http, "cup2");
    let opened = held(&server, &http);

    // A single request that could never fit: 413, and nothing held or captured.
    let mut all = cups.clone();
    all.extend(eth80_views("cup", "cup2"));
    let response = post_views(&server, &http, &a, &all);
    assert_eq!(response.status().as_u16(), 413);
    let body: Value = response.json().unwrap();
    assert_eq!(body["error"]["code"], "payload_too_large");
    assert_eq!(held(&server, &http), opened);

    // One view at a time until the budget is full: 429 with Retry-After, the session unchanged.
    let mut captured = 0;
    let refused = loop {
        let response = post_views(&server, &http, &a, std::slice::from_ref(&cups[captured]));
        if response.status().as_u16() != 200 {
            break response;
        }
        captured += 1;
        assert!(captured < cups.len(), "the budget never filled");
    };
    assert_eq!(captured, 3, "room for three views");
    assert_eq!(refused.status().as_u16(), 429);
    let retry_after: u64 = refused.headers()["retry-after"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(retry_after >= 1);
    let body: Value = refused.json().unwrap();
    assert_eq!(body["error"]["code"], "session_memory_exhausted");
    let status: Value = http
        .get(server.url(&format!("/v1/teach/{a}")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(status["captured"], captured);
    let full = held(&server, &http);
    assert!(full > opened && full <= budget, "{full} of {budget}");
    // The other session is refused too: the budget is shared.
    let response = post_views(&server, &http, &b, std::slice::from_ref(&cups[0]));
    assert_eq!(response.status().as_u16(), 429);
    assert_eq!(held(&server, &http), full);

    // Aborting the full session frees its share, and the other session can capture again.
    abort(&server, &http, &a);
    let freed = held(&server, &http);
    assert!(freed < opened, "{freed} >= {opened}");
    let response = post_views(&server, &http, &b, std::slice::from_ref(&cups[0]));
    assert_eq!(response.status().as_u16(), 200, "{:?}", response.text());
    assert!(held(&server, &http) > freed);
    abort(&server, &http, &b);
    assert_eq!(held(&server, &http), 0);
    assert_eq!(
        server.client().stats().unwrap()["sessions"]["memory_bytes"],
        0
    );
}
