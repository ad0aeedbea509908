//! `lore eval --robot` end to end: the real binary starts real servers and teaches and tests them over
//! HTTP on a small part of ETH-80 (Leibe & Schiele 2003). Checks the report's structure and the
//! answers' consistency, and floors at the goals on what it measured: on this subset
//! (`lore eval ../shared/data/eth80 --robot --robot-no-masks --robot-protocols teach,loco --runs 1
//! --max-categories 4`) sessions reached 1.000 against 1.000 for all views with 6.5 % of the offered
//! views stored and 22 % captured; leaving one category out gave AUROC 1.000, `unknown` on 100 % of
//! new-category views and 1.6 % of known-category views.

use crate::common;

use std::process::Command;

use serde_json::Value;

const CATEGORIES: usize = 4;

fn as_usize(v: &Value) -> usize {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}")) as usize
}

#[test]
fn robot_mode_teaches_and_tests_real_servers() {
    if !common::eth80_present() {
        return;
    }
    let model_dir = common::model_dir();
    if !model_dir.join("efficientnet-lite0.json").is_file() {
        eprintln!(
            "skipping: no feature model in {} (run `cargo run --release -- setup-model`)",
            model_dir.display()
        );
        return;
    }
    let out = tempfile::tempdir().unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_lore"))
        .arg("eval")
        .arg(common::shared_data().join("eth80"))
        .args([
            "--robot",
            "--robot-no-masks",
            "--robot-protocols",
            "teach,loco",
        ])
        .args(["--runs", "1"])
        .args(["--max-categories", &CATEGORIES.to_string(), "--json"])
        .arg("--model-dir")
        .arg(&model_dir)
        .arg("--out")
        .arg(out.path())
        .env_remove("LORE_CONFIG")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "lore eval --robot failed:\n{stderr}"
    );

    let written = std::fs::read_to_string(out.path().join("report.json")).unwrap();
    let report: Value = serde_json::from_str(&written).unwrap();
    let printed: Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(printed, report, "stdout and report.json differ");
    let markdown = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    assert!(
        markdown.contains("### Teaching sessions")
            && markdown.contains("### Category-level unknowns")
    );
    for plot in ["robot-teach-eth80.svg", "robot-roc-category-eth80.svg"] {
        let svg = std::fs::read_to_string(out.path().join(plot)).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{plot}"
        );
    }

    let summary = &report["summary"];
    assert_eq!(as_usize(&summary["categories"]), CATEGORIES);
    let views_per_instance = as_usize(&summary["views"]) / as_usize(&summary["instances"]);
    assert_eq!(report["server"]["spawned"], true);
    assert_eq!(report["protocols"], serde_json::json!(["teach", "loco"]));

    // Teaching: 3 taught and 1 held-out instance per category, every view of a taught one offered.
    let runs = report["teach"].as_array().unwrap();
    assert_eq!(runs.len(), 1);
    let run = &runs[0];
    let sessions = run["sessions"].as_array().unwrap();
    assert_eq!(sessions.len(), 3 * CATEGORIES);
    let (mut offered, mut captured, mut stored) = (0, 0, 0);
    for s in sessions {
        let (o, c, st) = (
            as_usize(&s["offered"]),
            as_usize(&s["captured"]),
            as_usize(&s["stored"]),
        );
        assert_eq!(o, views_per_instance, "{s}");
        assert!(c >= 1 && c <= o, "{s}");
        assert!(st >= 1 && st <= c, "{s}");
        (offered, captured, stored) = (offered + o, captured + c, stored + st);
    }
    assert_eq!(as_usize(&run["offered"]), offered);
    assert_eq!(as_usize(&run["captured"]), captured);
    assert_eq!(as_usize(&run["stored"]), stored);
    assert_eq!(
        as_usize(&run["test_views"]),
        CATEGORIES * views_per_instance
    );
    assert_eq!(as_usize(&run["baseline"]["learned"]), offered);
    let accuracy = run["accuracy"].as_f64().unwrap();
    let all_views = run["baseline"]["accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&accuracy) && (0.0..=1.0).contains(&all_views));

    // Leave one category out: one fold per category, each on its own network.
    let folds = report["loco"].as_array().unwrap();
    assert_eq!(folds.len(), CATEGORIES);
    let mut held: Vec<&str> = folds
        .iter()
        .map(|f| f["held_out_category"].as_str().unwrap())
        .collect();
    held.sort();
    held.dedup();
    assert_eq!(held.len(), CATEGORIES);
    for f in folds {
        let known = CATEGORIES - 1;
        assert_eq!(as_usize(&f["learned"]), known * 9 * 10, "{f}");
        assert_eq!(
            as_usize(&f["known_views"]),
            known * views_per_instance,
            "{f}"
        );
        assert_eq!(as_usize(&f["novel_views"]), 10 * views_per_instance, "{f}");
        assert!(
            f["auroc"].as_f64().is_some(),
            "no category-level score: {f}"
        );
    }

    // Every answer: no failed request, and the category always heads its ranked list.
    let checks = report["checks"].as_object().unwrap();
    for name in ["teaching network", "teach: all views", "loco"] {
        assert!(checks.contains_key(name), "no checks for {name}");
    }
    let answers: usize = checks.values().map(|c| as_usize(&c["answers"])).sum();
    assert_eq!(
        answers,
        2 * CATEGORIES * views_per_instance
            + folds
                .iter()
                .map(|f| as_usize(&f["known_views"]) + as_usize(&f["novel_views"]))
                .sum::<usize>()
    );
    for (name, c) in checks {
        assert_eq!(as_usize(&c["failed_requests"]), 0, "{name}: {c}");
        assert_eq!(
            as_usize(&c["top_k_violations"]),
            0,
            "{name}: answers whose category is not the top of top_k: {}",
            c["violation_examples"]
        );
    }

    // Floors: the goals, which the measurement above clears with room.
    assert!(
        accuracy >= 0.97 * all_views,
        "sessions reach {accuracy:.3} against {all_views:.3} for all views"
    );
    let fraction = |key: &str| as_usize(&run[key]) as f64 / offered as f64;
    assert!(
        fraction("stored") <= 0.15,
        "stored {:.3}",
        fraction("stored")
    );
    assert!(
        fraction("captured") <= 0.40,
        "captured {:.3}",
        fraction("captured")
    );
    let loco = &report["aggregates"]["loco"];
    let pooled_auroc = loco["pooled_auroc"].as_f64().unwrap();
    assert!(
        pooled_auroc >= 0.95,
        "unknown_score AUROC {pooled_auroc:.3}"
    );
    let tpr = loco["overall"]["tpr"]["mean"].as_f64().unwrap();
    let fpr = loco["overall"]["fpr"]["mean"].as_f64().unwrap();
    assert!(tpr >= 0.80, "unknown on {tpr:.3} of new-category views");
    assert!(fpr <= 0.10, "unknown on {fpr:.3} of known-category views");
}
