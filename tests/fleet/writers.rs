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
        learn(&http, &writer, category, instance, views);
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
        &http,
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
        learned_figures(&replica.stats(&http)),
        learned_figures(&writer.stats(&http))
    );
}
