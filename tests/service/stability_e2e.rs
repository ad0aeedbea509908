//! An answer is a function of what was learned and of the crop: asked right after the last acknowledged
//! learn, asked again and again with nothing learned in between, asked of a second server fed the same
//! batches, and asked after a crash and restart, the same crop gets the same answer (apart from its
//! timings), and every answer names the knowledge generation the learning acknowledged.

use crate::common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{eth80_views, rgb_crops, shared_data, Server};
use serde_json::Value;

/// The README's quick start: every view of one cup and one apple, one request each.
const TAUGHT: [(&str, &str); 2] = [("cup", "cup1"), ("apple", "apple1")];

/// Learns each taught instance in one request; the generation each acknowledgement names.
fn teach(server: &Server) -> Vec<u64> {
    TAUGHT
        .iter()
        .map(|(category, instance)| {
            let body = server
                .client()
                .learn(
                    category,
                    Some(instance),
                    &rgb_crops(&eth80_views(category, instance)),
                )
                .expect("the server learns");
            let generations: Vec<u64> = body["results"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r["generation"].as_u64().expect("a generation per result"))
                .collect();
            assert!(
                generations.windows(2).all(|w| w[0] == w[1]),
                "one batch, one generation"
            );
            generations[0]
        })
        .collect()
}

/// Views never learned: new views and new instances of the taught categories, and other categories.
fn questions() -> Vec<PathBuf> {
    let mut out = Vec::new();
    for (category, instance) in [
        ("cup", "cup2"),
        ("cup", "cup3"),
        ("apple", "apple2"),
        ("horse", "horse1"),
        ("car", "car1"),
    ] {
        out.extend(eth80_views(category, instance).into_iter().step_by(20));
    }
    out.push(shared_data().join("eth80/cup/cup2/cup2-022-000.jpg"));
    out
}

/// The answer without what may differ between two identical questions: how long it took.
fn answer(server: &Server, file: &Path) -> Value {
    let mut v = server.client().classify_file(file).unwrap();
    v.as_object_mut().unwrap().remove("timings");
    v
}

/// The calibration a server reports, without the fit's duration.
fn calibration(server: &Server) -> Value {
    let mut c = server.client().stats().unwrap()["calibration"].clone();
    c["held_out"].as_object_mut().unwrap().remove("seconds");
    c
}

#[test]
fn answers_depend_on_the_knowledge_alone() {
    if !common::eth80_present() {
        return;
    }
    let (dir_a, dir_b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let a = Server::start(dir_a.path(), &[]).expect("lore starts");
    let generations = teach(&a);
    assert!(generations[1] > generations[0]);
    let files = questions();
    // Asked at once, right after the last acknowledgement.
    let first: Vec<Value> = files.iter().map(|f| answer(&a, f)).collect();
    for v in &first {
        assert_eq!(v["generation"].as_u64(), Some(generations[1]), "{v}");
        let p_unknown = v["p_unknown"].as_f64().unwrap();
        assert_eq!(v["unknown"].as_bool(), Some(p_unknown > 0.5), "{v}");
        if v["unknown"] == true {
            assert!(v["confidence"].as_f64().unwrap() < 0.5, "{v}");
        }
        assert!(
            v["p_new_instance"].as_f64().unwrap() >= p_unknown - 1e-12,
            "{v}"
        );
    }
    // The quick start's example: a new cup, with only one instance per category, is a cup and a new
    // instance, not an unknown category.
    let cup2 = first.last().unwrap();
    assert_eq!(cup2["category"], "cup", "{cup2}");
    assert_eq!(cup2["unknown"], false, "{cup2}");
    assert_eq!(cup2["new_instance"], true, "{cup2}");
    assert!(calibration(&a)["held_out"]["current"] == true);

    // Asked again for a while: nothing changes by itself.
    let until = Instant::now() + Duration::from_secs(4);
    let mut rounds = 0;
    while Instant::now() < until {
        for (f, expected) in files.iter().zip(&first) {
            assert_eq!(&answer(&a, f), expected, "{} moved", f.display());
        }
        rounds += 1;
    }
    assert!(rounds >= 2);
    let calibrated = calibration(&a);

    // A second server fed the same batches agrees exactly.
    let b = Server::start(dir_b.path(), &[]).expect("lore starts");
    assert_eq!(teach(&b), generations);
    for (f, expected) in files.iter().zip(&first) {
        assert_eq!(&answer(&b, f), expected, "{} differs", f.display());
    }
    assert_eq!(calibration(&b), calibrated);
    drop(b);

    // A crash and a restart: the journal replays into the same knowledge.
    a.kill();
    let restarted = Server::start(dir_a.path(), &[]).expect("lore starts");
    for (f, expected) in files.iter().zip(&first) {
        assert_eq!(
            &answer(&restarted, f),
            expected,
            "{} differs after the restart",
            f.display()
        );
    }
    assert_eq!(calibration(&restarted), calibrated);
    assert!(restarted.terminate());
}
