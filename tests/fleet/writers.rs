//! One writer per fleet: a second one started against a stream it has not seen refuses to run, and the
//! fleet carries on as before.

use std::time::Duration;

use crate::common;
use crate::harness::*;

#[test]
fn second_writer_is_refused() {
    let _one = exclusive();
    if !common::eth80_present() {
        return;
    }
    let Some(nats) = Nats::start() else {
        return;
    };
    let http = client();
    let name = fleet_name("writers");
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    let writer = start_node(&nats, &name, "writer", "writer-1", dirs[0].path(), &[]);
    let replica = start_node(&nats, &name, "replica", "replica", dirs[1].path(), &[]);
    let (batch, _) = eth80_split(
        &[("cup", "cup3"), ("pear", "pear3")],
        |i| i % 4 == 1,
        |_| false,
    );
    for (category, instance, views) in &batch {
        learn(&writer, category, instance, views);
    }
    let before = converge(&http, &writer, &[&replica]);

    let (status, output) = run_to_exit(
        dirs[2].path(),
        &fleet_args(&nats, &name, "writer", "writer-2"),
        Duration::from_secs(120),
    );
    assert!(
        !status.success(),
        "a second writer started ({status}); output:\n{output}"
    );
    assert!(
        output.contains("another writer"),
        "the second writer does not say why it stopped ({status}); output:\n{output}"
    );

    let (status, body) = get(&http, &writer, "/readyz");
    assert_eq!(status, 200, "the first writer after the refusal: {body}");
    let state = fleet(&http, &writer);
    assert_eq!(state["fenced"], false, "{state}");
    assert_eq!(state["position"], before["position"], "{state}");
    learn(
        &writer,
        "cup",
        "cup3",
        &common::eth80_views("cup", "cup3")[2..5],
    );
    let after = converge(&http, &writer, &[&replica]);
    assert!(
        after["position"].as_u64() > before["position"].as_u64(),
        "{after}"
    );
    assert_eq!(
        learned_figures(&replica.client().stats().unwrap()),
        learned_figures(&writer.client().stats().unwrap())
    );
}

/// Two writers that both started on an empty stream: the one that publishes second is refused by the
/// stream (it is not where that writer left it), stops taking writes and says it is not ready; the other
/// carries on, and the replica follows it.
#[test]
fn writer_overtaken_at_run_time_is_fenced() {
    let _one = exclusive();
    if !common::eth80_present() {
        return;
    }
    let Some(nats) = Nats::start() else {
        return;
    };
    let http = client();
    let name = fleet_name("fenced");
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    let first = start_node(&nats, &name, "writer", "writer-1", dirs[0].path(), &[]);
    let replica = start_node(&nats, &name, "replica", "replica", dirs[1].path(), &[]);
    let second = start_node(&nats, &name, "writer", "writer-2", dirs[2].path(), &[]);

    let views = common::eth80_views("horse", "horse2");
    learn(&first, "horse", "horse2", &views[..4]);
    let (status, body) = post_examples(&http, &second, "dog", "dog3", &views[4..6]);
    assert_eq!(
        (status, &body["error"]["code"]),
        (409, &serde_json::json!("fenced_writer")),
        "a write on the writer the stream refused: {body}"
    );
    let state = wait_fleet(
        &http,
        &second,
        "the overtaken writer to report itself fenced",
        CONVERGE,
        |s| s["fenced"] == true,
    );
    assert_eq!(state["ready"], false, "{state}");
    let (status, body) = get(&http, &second, "/readyz");
    assert_eq!(status, 503, "/readyz of a fenced writer: {body}");
    let (status, body) = post_examples(&http, &second, "dog", "dog3", &views[6..7]);
    assert_eq!(
        (status, &body["error"]["code"]),
        (409, &serde_json::json!("fenced_writer")),
        "a later write on the fenced writer: {body}"
    );

    learn(&first, "horse", "horse2", &views[10..13]);
    let state = converge(&http, &first, &[&replica]);
    assert_eq!(state["fenced"], false, "{state}");
    let followed = fleet(&http, &replica);
    assert_eq!(followed["diverged"], false, "{followed}");
    let figures = learned_figures(&replica.client().stats().unwrap());
    assert_eq!(figures, learned_figures(&first.client().stats().unwrap()));
    assert_eq!(
        figures["inputs_learned"], 7,
        "the replica holds the first writer's seven views and nothing of the fenced one: {figures}"
    );
}

/// The writer is gone; the replica that applied everything restarts as the writer on its own store and the
/// fleet goes on from there: it learns, a new replica starts from its checkpoint and holds its network, and
/// the old writer, back again, is refused.
#[test]
fn replica_promoted_to_writer() {
    let _one = exclusive();
    if !common::eth80_present() {
        return;
    }
    let Some(nats) = Nats::start() else {
        return;
    };
    let http = client();
    let name = fleet_name("promote");
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    let writer = start_node(&nats, &name, "writer", "writer-1", dirs[0].path(), &[]);
    let replica = start_node(&nats, &name, "replica", "replica-1", dirs[1].path(), &[]);
    let views = common::eth80_views("apple", "apple2");
    learn(&writer, "apple", "apple2", &views[..6]);
    let before = converge(&http, &writer, &[&replica]);
    assert!(writer.terminate(), "the writer stops cleanly");
    assert!(replica.terminate(), "the replica stops cleanly");

    let promoted = start_node(&nats, &name, "writer", "writer-2", dirs[1].path(), &[]);
    let state = fleet(&http, &promoted);
    assert_eq!(state["role"], "writer", "{state}");
    assert_eq!(state["position"], before["position"], "{state}");
    assert_eq!(state["state_hash"], before["state_hash"], "{state}");
    learn(&promoted, "apple", "apple2", &views[6..9]);
    let fresh = start_node(&nats, &name, "replica", "replica-2", dirs[2].path(), &[]);
    let after = converge(&http, &promoted, &[&fresh]);
    assert!(
        after["position"].as_u64() > before["position"].as_u64(),
        "{after}"
    );
    assert_eq!(
        learned_figures(&fresh.client().stats().unwrap()),
        learned_figures(&promoted.client().stats().unwrap())
    );
    // The promoted writer's own views do not reuse the ids the old writer gave.
    assert_eq!(promoted.client().stats().unwrap()["stored_views"], 9);

    let (status, output) = run_to_exit(
        dirs[0].path(),
        &fleet_args(&nats, &name, "writer", "writer-1"),
        Duration::from_secs(120),
    );
    assert!(
        !status.success() && output.contains("another writer"),
        "the old writer came back ({status}); output:\n{output}"
    );
}
