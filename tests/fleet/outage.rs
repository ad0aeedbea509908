//! Crashes: a replica killed while the writer goes on learning, and the NATS server itself killed under a
//! running fleet. Neither may lose or duplicate an entry the writer acknowledged.

use std::time::Duration;

use crate::common;
use crate::harness::*;

#[test]
fn killed_replica_catches_up() {
    let _one = exclusive();
    if !common::eth80_present() {
        return;
    }
    let Some(nats) = Nats::start() else {
        return;
    };
    let http = client();
    let name = fleet_name("rejoin");
    let (writer_dir, replica_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // Frequent checkpoints, so that a checkpoint newer than the replica's store exists when it comes back:
    // catching up from its own store must still be the way it takes.
    let writer = start_node(
        &nats,
        &name,
        "writer",
        "writer",
        writer_dir.path(),
        &["--fleet-checkpoint-every", "25"],
    );
    let replica = start_node(&nats, &name, "replica", "replica", replica_dir.path(), &[]);

    let (before, _) = eth80_split(
        &[("pear", "pear1"), ("dog", "dog1")],
        |i| i % 2 == 0,
        |_| false,
    );
    for (category, instance, views) in &before {
        learn(&writer, category, instance, views);
    }
    let state = converge(&http, &writer, &[&replica]);
    let position = state["position"].as_u64().unwrap();
    let followed = fleet(&http, &replica);
    replica.kill();

    let (after, _) = eth80_split(
        &[("pear", "pear2"), ("dog", "dog2"), ("horse", "horse1")],
        |i| i % 2 == 0,
        |_| false,
    );
    for (category, instance, views) in &after {
        learn(&writer, category, instance, views);
    }
    wait_fleet(
        &http,
        &writer,
        "a checkpoint past the killed replica's position",
        CONVERGE,
        |s| s["checkpoint_seq"].as_u64().is_some_and(|c| c > position),
    );

    let replica = start_node(&nats, &name, "replica", "replica", replica_dir.path(), &[]);
    let state = converge(&http, &writer, &[&replica]);
    assert!(state["position"].as_u64().unwrap() > position, "{state}");
    let resumed = fleet(&http, &replica);
    // The count of checkpoints loaded is this process's own, or kept across restarts; either way it did not
    // grow, and the newest checkpoint (past the replica's position) is not the one it stands on.
    let loaded_again =
        resumed["bootstraps"] != 0 && resumed["bootstraps"] != followed["bootstraps"];
    let newer_checkpoint = resumed["checkpoint_seq"]
        .as_u64()
        .is_some_and(|c| c > position);
    assert!(
        !loaded_again && !newer_checkpoint,
        "the restarted replica loaded a checkpoint instead of resuming from its own store at {position}: \
         before the kill {followed}, after {resumed}"
    );
    assert_eq!(resumed["state_hash"], state["state_hash"]);
    assert_eq!(resumed["diverged"], false, "{resumed}");
    assert_eq!(
        learned_figures(&replica.client().stats().unwrap()),
        learned_figures(&writer.client().stats().unwrap())
    );
    let (status, body) = get(&http, &replica, "/readyz");
    assert_eq!(status, 200, "{body}");
}

#[test]
fn nats_restart_loses_no_acknowledged_entry() {
    let _one = exclusive();
    if !common::eth80_present() {
        return;
    }
    let Some(mut nats) = Nats::start() else {
        return;
    };
    let http = client();
    let name = fleet_name("outage");
    let (writer_dir, replica_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let writer = start_node(
        &nats,
        &name,
        "writer",
        "writer",
        writer_dir.path(),
        &["--fleet-ack-timeout-ms", "2000"],
    );
    let replica = start_node(&nats, &name, "replica", "replica", replica_dir.path(), &[]);

    let (batch, _) = eth80_split(
        &[("cow", "cow1"), ("horse", "horse1"), ("cup", "cup1")],
        |i| i % 3 == 0,
        |_| false,
    );
    for (category, instance, views) in &batch {
        learn(&writer, category, instance, views);
    }
    let acknowledged = converge(&http, &writer, &[&replica]);
    let position = acknowledged["position"].as_u64().unwrap();
    let inputs = writer.client().stats().unwrap()["inputs_learned"]
        .as_u64()
        .unwrap();

    nats.kill();
    let outage_views = &common::eth80_views("tomato", "tomato1")[..3];
    let (status, body) = post_examples(&http, &writer, "tomato", "tomato1", outage_views);
    assert_eq!(
        status, 503,
        "a write the stream cannot confirm answers 503: {body}"
    );
    assert_eq!(body["error"]["code"], "fleet_unconfirmed", "{body}");
    let during = fleet(&http, &writer);
    // The write is durable on the writer even though it was not confirmed.
    assert_eq!(
        writer.client().stats().unwrap()["inputs_learned"].as_u64(),
        Some(inputs + outage_views.len() as u64)
    );

    std::thread::sleep(Duration::from_secs(1));
    nats.restart();
    let state = converge(&http, &writer, &[&replica]);
    assert!(
        state["position"].as_u64().unwrap() > position,
        "the write made during the outage was never published: {state}"
    );
    assert_eq!(state["pending"], 0);
    let (writer_figures, replica_figures) = (
        learned_figures(&writer.client().stats().unwrap()),
        learned_figures(&replica.client().stats().unwrap()),
    );
    assert_eq!(replica_figures, writer_figures);
    assert_eq!(
        replica.client().stats().unwrap()["inputs_learned"].as_u64(),
        Some(inputs + outage_views.len() as u64),
        "the replica lacks acknowledged entries or holds some twice"
    );
    let view = fleet(&http, &replica);
    assert_eq!(view["diverged"], false, "{view}");
    assert_eq!(view["state_hash"], state["state_hash"]);

    // The fleet goes on taking writes once the stream is back.
    learn(
        &writer,
        "tomato",
        "tomato1",
        &common::eth80_views("tomato", "tomato1")[10..12],
    );
    converge(&http, &writer, &[&replica]);

    // Checked last so that a stale figure does not hide how the fleet recovered.
    assert!(
        during["pending"].as_u64().is_some_and(|p| p > 0),
        "the unconfirmed write is pending on the writer during the outage: {during}"
    );
}

/// With `--fleet-ack local` a write is answered once it is durable on the writer, stream or not, and
/// reaches the replicas when the stream is back.
#[test]
fn local_ack_answers_during_an_outage() {
    let _one = exclusive();
    if !common::eth80_present() {
        return;
    }
    let Some(mut nats) = Nats::start() else {
        return;
    };
    let http = client();
    let name = fleet_name("local");
    let (writer_dir, replica_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let writer = start_node(
        &nats,
        &name,
        "writer",
        "writer",
        writer_dir.path(),
        &["--fleet-ack", "local"],
    );
    let replica = start_node(&nats, &name, "replica", "replica", replica_dir.path(), &[]);
    let views = common::eth80_views("apple", "apple3");
    learn(&writer, "apple", "apple3", &views[..5]);
    let before = converge(&http, &writer, &[&replica]);
    assert_eq!(before["ack"], "local", "{before}");

    nats.kill();
    let started = std::time::Instant::now();
    learn(&writer, "apple", "apple3", &views[5..8]);
    assert!(
        started.elapsed() < Duration::from_secs(4),
        "a locally acknowledged write waited {:?} for the stream",
        started.elapsed()
    );
    nats.restart();
    let state = converge(&http, &writer, &[&replica]);
    assert!(
        state["position"].as_u64() > before["position"].as_u64(),
        "{state}"
    );
    assert_eq!(
        replica.client().stats().unwrap()["inputs_learned"].as_u64(),
        Some(8),
        "the replica holds every view once"
    );
}
