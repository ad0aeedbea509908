//! The console's files and the endpoints its pages read, through the real binary and the real model: who a
//! key belongs to, what the service knows, the growth history, the open sessions and the live event stream.
//! (The pages themselves are driven in a real browser by the `console` test target.)

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::time::{Duration, Instant};

use crate::common::{eth80_present, eth80_views, rgb_crops, Server};
use lore::access::keys::toml_entry;
use lore::access::Role;
use lore_client::{Client, TlsFiles};
use serde_json::Value;

const ROBOT: &str = "lore_consolerobot000000000000000000000000000000000000000000000000001";
const OTHER_ROBOT: &str = "lore_consolerobot000000000000000000000000000000000000000000000000002";
const TUTOR: &str = "lore_consoletutor000000000000000000000000000000000000000000000000003";
const OPERATOR: &str = "lore_consoleoperator000000000000000000000000000000000000000000000004";
const MONITOR: &str = "lore_consolemonitor0000000000000000000000000000000000000000000000005";

fn start(dir: &Path) -> Server {
    let keys = dir.join("keys.toml");
    let text: String = [
        ("arm-1", Role::Robot, ROBOT),
        ("arm-2", Role::Robot, OTHER_ROBOT),
        ("tim", Role::Tutor, TUTOR),
        ("olga", Role::Operator, OPERATOR),
        ("prometheus", Role::Monitor, MONITOR),
    ]
    .iter()
    .map(|(name, role, key)| toml_entry(name, *role, key))
    .collect();
    std::fs::write(&keys, text).unwrap();
    Server::start(
        &dir.join("store"),
        &[
            "--api-keys",
            keys.to_str().unwrap(),
            "--history-interval-secs",
            "1",
        ],
    )
    .expect("lore starts")
}

fn get(http: &reqwest::blocking::Client, server: &Server, path: &str, key: &str) -> (u16, Value) {
    let response = http.get(server.url(path)).bearer_auth(key).send().unwrap();
    let status = response.status().as_u16();
    (status, response.json().unwrap_or(Value::Null))
}

/// `POST /v1/examples` of one file with the tutor's key.
fn learn(server: &Server, file: &Path, category: &str, instance: &str) {
    Client::new(server.base_url(), &TlsFiles::default(), Some(TUTOR))
        .unwrap()
        .learn(category, Some(instance), &rgb_crops(&[file.to_path_buf()]))
        .expect("the server learns");
}

/// Reads server-sent events until `wanted` accepts one or the time is up.
fn wait_for_event(
    lines: &mut impl Iterator<Item = std::io::Result<String>>,
    deadline: Instant,
    mut wanted: impl FnMut(&str, &Value) -> bool,
) -> bool {
    let mut event = String::new();
    while Instant::now() < deadline {
        let Some(Ok(line)) = lines.next() else {
            return false;
        };
        if let Some(name) = line.strip_prefix("event: ") {
            event = name.to_owned();
        } else if let Some(data) = line.strip_prefix("data: ") {
            let data: Value = serde_json::from_str(data).unwrap();
            if wanted(&event, &data) {
                return true;
            }
        }
    }
    false
}

#[test]
fn the_console_and_the_endpoints_it_reads() {
    if !eth80_present() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let server = start(dir.path());
    let http = reqwest::blocking::Client::new();

    // The files are public, typed, locked down by their policy, and revalidated by their tag.
    let page = http.get(server.url("/console/")).send().unwrap();
    assert_eq!(page.status().as_u16(), 200);
    let csp = page.headers()["content-security-policy"]
        .to_str()
        .unwrap()
        .to_owned();
    assert!(
        csp.contains("script-src 'self'") && csp.contains("frame-ancestors 'none'"),
        "{csp}"
    );
    assert!(page.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    let etag = page.headers()["etag"].clone();
    assert!(page
        .text()
        .unwrap()
        .contains(r#"<script type="module" src="/console/main.js">"#));
    let again = http
        .get(server.url("/console/"))
        .header("if-none-match", etag)
        .send()
        .unwrap();
    assert_eq!(again.status().as_u16(), 304);
    let script = http.get(server.url("/console/main.js")).send().unwrap();
    assert!(script.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/javascript"));
    // The entry module's imports resolve beside it, and are served as scripts too (a module with another
    // type is refused by the browser).
    assert!(script.text().unwrap().contains("from './api.js'"));
    let imported = http.get(server.url("/console/api.js")).send().unwrap();
    assert_eq!(imported.status().as_u16(), 200);
    assert!(imported.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/javascript"));
    let missing = http.get(server.url("/console/nothing.js")).send().unwrap();
    assert_eq!(missing.status().as_u16(), 404);
    assert_eq!(
        missing.json::<Value>().unwrap()["error"]["code"],
        "not_found"
    );
    let redirect = reqwest::blocking::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap()
        .get(server.url("/console"))
        .send()
        .unwrap();
    assert_eq!(redirect.headers()["location"], "/console/");

    // Who each key belongs to; a monitor may ask too, and no key is no one.
    for (key, role, actor) in [
        (ROBOT, "robot", "arm-1"),
        (TUTOR, "tutor", "tim"),
        (OPERATOR, "operator", "olga"),
        (MONITOR, "monitor", "prometheus"),
    ] {
        let (status, me) = get(&http, &server, "/v1/whoami", key);
        assert_eq!(status, 200, "{role}: {me}");
        assert_eq!(
            (me["role"].as_str(), me["actor"].as_str()),
            (Some(role), Some(actor))
        );
        assert_eq!(me["authenticated"], true);
        let may: Vec<&str> = me["may"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert_eq!(
            may.contains(&"forget"),
            role == "operator",
            "{role}: {may:?}"
        );
        assert_eq!(
            may.contains(&"teach"),
            role == "operator" || role == "tutor",
            "{role}: {may:?}"
        );
    }
    let anonymous = http.get(server.url("/v1/whoami")).send().unwrap();
    assert_eq!(anonymous.status().as_u16(), 401);
    for path in ["/v1/knowledge", "/v1/events", "/v1/teach"] {
        assert_eq!(get(&http, &server, path, ROBOT).0, 403, "{path}");
    }
    assert_eq!(get(&http, &server, "/v1/stats/history", TUTOR).0, 403);

    // The operator's event stream: a change and the statistics at once, then a change when a view is learned.
    let events = http
        .get(server.url("/v1/events"))
        .bearer_auth(OPERATOR)
        .send()
        .unwrap();
    assert_eq!(events.status().as_u16(), 200);
    assert_eq!(events.headers()["content-type"], "text/event-stream");
    let mut lines = BufReader::new(events).lines();
    let soon = || Instant::now() + Duration::from_secs(30);
    assert!(wait_for_event(&mut lines, soon(), |e, d| e == "change" && d["nodes"] == 0));
    assert!(wait_for_event(&mut lines, soon(), |e, d| e == "stats" && d["nodes"] == 0));

    let cups = eth80_views("cup", "cup1");
    let apples = eth80_views("apple", "apple1");
    learn(&server, &cups[0], "cup", "cup1");
    learn(&server, &cups[10], "cup", "cup1");
    learn(&server, &apples[0], "apple", "apple1");
    assert!(
        wait_for_event(&mut lines, soon(), |e, d| e == "change"
            && d["stored_views"] == 3),
        "no change event after learning"
    );
    drop(lines);

    // What the service knows, by category and instance.
    let (status, knowledge) = get(&http, &server, "/v1/knowledge", TUTOR);
    assert_eq!(status, 200, "{knowledge}");
    let categories = knowledge["categories"].as_array().unwrap();
    let names: Vec<&str> = categories
        .iter()
        .map(|c| c["category"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["apple", "cup"]);
    let cup = &categories[1];
    assert_eq!(cup["views"], 2);
    assert!(cup["nodes"].as_u64().unwrap() >= 1);
    assert_eq!(cup["instances"][0]["instance"], "cup1");
    let stats = server_stats(&http, &server);
    assert!(cup["last_change"].as_u64().unwrap() > 1_700_000_000);
    assert_eq!(
        categories
            .iter()
            .map(|c| c["nodes"].as_u64().unwrap())
            .sum::<u64>(),
        stats["nodes"].as_u64().unwrap()
    );

    // The growth history ends at the service as it is now and saw it grow.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let (status, history) = get(&http, &server, "/v1/stats/history", OPERATOR);
        assert_eq!(status, 200);
        let points = history["points"].as_array().unwrap();
        let last = points.last().unwrap();
        assert_eq!(last["stored_views"], 3);
        let grew = points.iter().any(|p| p["stored_views"] == 0) || points.len() >= 2;
        if grew
            && points
                .windows(2)
                .all(|w| w[0]["at"].as_u64() <= w[1]["at"].as_u64())
        {
            break;
        }
        assert!(Instant::now() < deadline, "no history: {history}");
        std::thread::sleep(Duration::from_millis(300));
    }
    for bad in ["yesterday", "9007199254740992"] {
        let path = format!("/v1/stats/history?since={bad}");
        let (status, body) = get(&http, &server, &path, OPERATOR);
        assert_eq!(
            (status, body["error"]["code"].as_str()),
            (400, Some("invalid_request")),
            "{bad}"
        );
    }

    // Open sessions: a robot sees its own observation sessions, a tutor sees every session and who opened it.
    let open = |key: &str| -> String {
        let response = http
            .post(server.url("/v1/observe"))
            .bearer_auth(key)
            .json(&serde_json::json!({}))
            .send()
            .unwrap();
        assert!(response.status().is_success());
        response.json::<Value>().unwrap()["id"]
            .as_str()
            .unwrap()
            .to_owned()
    };
    let mine = open(ROBOT);
    let theirs = open(OTHER_ROBOT);
    let listed = |key: &str| -> Vec<(String, String)> {
        let (status, list) = get(&http, &server, "/v1/observe", key);
        assert_eq!(status, 200, "{list}");
        list["sessions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                (
                    s["id"].as_str().unwrap().to_owned(),
                    s["opened_by"].as_str().unwrap().to_owned(),
                )
            })
            .collect()
    };
    assert_eq!(listed(ROBOT), [(mine.clone(), "arm-1".to_owned())]);
    let all = listed(TUTOR);
    assert!(
        all.contains(&(mine, "arm-1".into())) && all.contains(&(theirs, "arm-2".into())),
        "{all:?}"
    );

    let teach = http
        .post(server.url("/v1/teach"))
        .bearer_auth(TUTOR)
        .json(&serde_json::json!({"label": {"category": "horse", "instance": "horse1"}}))
        .send()
        .unwrap();
    assert!(teach.status().is_success(), "{:?}", teach.text());
    let teach: Value = teach.json().unwrap();
    let (status, sessions) = get(&http, &server, "/v1/teach", OPERATOR);
    assert_eq!(status, 200);
    let session = &sessions["sessions"][0];
    assert_eq!(session["id"], teach["id"]);
    assert_eq!(session["opened_by"], "tim");
    assert!(session["opened_at"].as_u64().unwrap() > 1_700_000_000);
}

fn server_stats(http: &reqwest::blocking::Client, server: &Server) -> Value {
    get(http, server, "/v1/stats", OPERATOR).1
}
