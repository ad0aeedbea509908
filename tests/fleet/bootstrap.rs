//! A replica that joins a fleet with a long history starts from the writer's checkpoint, not from the
//! stream's first entry.

use crate::common;
use crate::harness::*;

#[test]
fn late_replica_bootstraps_from_checkpoint() {
    let _one = exclusive();
    if !common::eth80_present() {
        return;
    }
    let Some(nats) = Nats::start() else {
        return;
    };
    let http = client();
    let name = fleet_name("late");
    let (writer_dir, replica_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let writer = start_node(
        &nats,
        &name,
        "writer",
        "writer",
        writer_dir.path(),
        &["--fleet-checkpoint-every", "200"],
    );

    // Five instances of five categories, every view: 1,025 learned vectors, one journal entry each.
    let categories = ["apple", "car", "cow", "dog", "pear"];
    let mut objects = Vec::new();
    for category in categories {
        let mut instances: Vec<String> =
            std::fs::read_dir(common::shared_data().join("eth80").join(category))
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
        instances.sort();
        objects.extend(instances.into_iter().take(6).map(|i| (category, i)));
    }
    let (taught_objects, unseen_objects): (Vec<_>, Vec<_>) =
        objects.iter().enumerate().partition(|(i, _)| i % 6 != 5);
    let taught_objects: Vec<(&str, &str)> = taught_objects
        .iter()
        .map(|(_, (c, i))| (*c, i.as_str()))
        .collect();
    let unseen_objects: Vec<(&str, &str)> = unseen_objects
        .iter()
        .map(|(_, (c, i))| (*c, i.as_str()))
        .collect();
    let (taught, seen_views) = eth80_split(&taught_objects, |_| true, |i| i % 20 == 7);
    let (_, unseen_views) = eth80_split(&unseen_objects, |_| false, |i| i % 20 == 7);
    let entries: usize = taught.iter().map(|(_, _, v)| v.len()).sum();
    assert!(entries >= 1000, "{entries} entries");
    for (category, instance, views) in &taught {
        learn(&writer, category, instance, views);
    }
    writer.client().settle().unwrap();
    let checkpointed = wait_fleet(
        &http,
        &writer,
        "the writer's checkpoint of its history",
        CONVERGE,
        |s| s["pending"] == 0 && s["checkpoint_seq"].as_u64().is_some_and(|c| c > 0),
    );

    let replica = start_node(&nats, &name, "replica", "late", replica_dir.path(), &[]);
    let state = converge(&http, &writer, &[&replica]);
    replica.client().settle().unwrap();
    let state = {
        let again = converge(&http, &writer, &[&replica]);
        assert!(again["position"].as_u64() >= state["position"].as_u64());
        again
    };
    let joined = fleet(&http, &replica);
    assert_eq!(
        joined["bootstraps"], 1,
        "a replica joining after {entries} entries loads one checkpoint: {joined}"
    );
    assert!(
        joined["checkpoint_seq"].as_u64().is_some_and(|c| c > 0),
        "the loaded checkpoint: {joined}"
    );
    assert!(
        joined["checkpoint_seq"].as_u64() >= checkpointed["checkpoint_seq"].as_u64(),
        "the replica loaded an older checkpoint than the writer had uploaded: writer {checkpointed}, \
         replica {joined}"
    );
    assert_eq!(joined["state_hash"], state["state_hash"]);
    assert_eq!(joined["diverged"], false, "{joined}");
    let (status, body) = get(&http, &replica, "/readyz");
    assert_eq!(status, 200, "{body}");
    assert_eq!(
        learned_figures(&replica.client().stats().unwrap()),
        learned_figures(&writer.client().stats().unwrap())
    );

    let views: Vec<_> = seen_views.into_iter().chain(unseen_views).collect();
    let expected = classify_all(&writer, &views);
    let answers = classify_all(&replica, &views);
    for ((file, theirs), mine) in views.iter().zip(&expected).zip(&answers) {
        assert_eq!(
            mine,
            theirs,
            "the bootstrapped replica answers {} unlike the writer",
            file.display()
        );
    }
}
