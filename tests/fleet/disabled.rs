//! Without `--fleet` nothing of the fleet runs, and its endpoints say so.

use serde_json::{json, Value};

use crate::common::Server;
use crate::harness::*;

#[test]
fn without_fleet_no_nats() {
    let _one = exclusive();
    let data = tempfile::tempdir().unwrap();
    let http = client();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    let (status, body) = get(&http, &server, "/v1/fleet");
    assert_eq!(status, 200, "{body}");
    assert_eq!(body, json!({ "enabled": false }));
    let stats = server.client().stats().unwrap();
    assert_eq!(stats.get("fleet"), Some(&Value::Null), "{stats}");
    let (status, body) = get(&http, &server, "/readyz");
    assert_eq!(status, 200, "{body}");
    assert!(server.terminate(), "graceful shutdown exits cleanly");
}
