//! `lore-lab bench` end to end: the real binary times the bare model, starts a real server of itself, drives it
//! over HTTP and gRPC with Washington RGB-D crops, and reports every phase and goal. Few requests: this
//! checks the command, not the figures (those are in docs/benchmarks.md).

use std::process::Command;

use serde_json::Value;

use lore_client::locations::{model_dir, shared_data};

#[test]
fn the_benchmark_reports_every_phase_and_goal_against_the_bare_model() {
    let dataset = shared_data().join("rgbd-washington");
    if !dataset.is_dir() {
        eprintln!("skipping: no RGB-D crops at {}", dataset.display());
        return;
    }
    let out = tempfile::tempdir().unwrap();
    let json = out.path().join("bench.json");
    let run = Command::new(env!("CARGO_BIN_EXE_lore-lab"))
        .args([
            "bench",
            "--requests",
            "12",
            "--seconds",
            "1",
            "--clients",
            "2",
        ])
        .arg("--dataset")
        .arg(&dataset)
        .arg("--model-dir")
        .arg(model_dir())
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "lore-lab bench failed:\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let text = String::from_utf8_lossy(&run.stdout);
    assert!(text.contains("bare model"), "{text}");
    let report: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let phases: Vec<&str> = report["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    for phase in [
        "http rgbd 1 client",
        "grpc rgbd 1 client",
        "http rgb 1 client",
        "grpc rgb 1 client",
        "http rgbd 2 clients",
        "http rgb 2 clients",
        "http rgbd while teaching",
        "http rgbd frame 5 objects",
        "grpc rgbd frame 5 objects",
    ] {
        assert!(phases.contains(&phase), "{phase} missing from {phases:?}");
    }
    for p in report["phases"].as_array().unwrap() {
        assert!(p["latency"]["n"].as_u64().unwrap() > 0, "{p}");
        assert!(p["latency"]["p50_ms"].as_f64().unwrap() > 0.0, "{p}");
    }
    let bare = &report["bare"];
    // Eight images cost more than one or two: the floor was really measured. (One against two is left out:
    // with this test's few runs beside the other tests, a factor of two drowns in the machine's noise.)
    let bare_p50 = |batch: &str| bare[batch]["p50_ms"].as_f64().unwrap();
    assert!(bare_p50("batch8") > bare_p50("batch2"), "{bare}");
    assert!(bare_p50("batch8") > bare_p50("batch1"), "{bare}");
    let goals = report["goals"].as_array().unwrap();
    assert_eq!(goals.len(), 11, "{goals:?}");
    for g in goals {
        let value = g["value"].as_f64().unwrap();
        assert!(value.is_finite() && value > 0.0, "{g}");
    }
    // The server reported its stages. Each figure is a median over the requests, and a sum of medians need
    // not stay below the median of the sums, so the parts may pass the total by a little, never by much.
    let stages = &report["stages"];
    let total = stages["total_ms"].as_f64().unwrap();
    let parts: Vec<f64> = ["decode_ms", "preprocess_ms", "features_ms", "search_ms"]
        .iter()
        .map(|k| stages[*k].as_f64().unwrap())
        .collect();
    assert!(parts.iter().all(|&p| p > 0.0 && p <= total), "{stages}");
    assert!(parts.iter().sum::<f64>() <= total * 1.1, "{stages}");
}
