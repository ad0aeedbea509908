//! `lore-lab eval --robot` end to end: the real binary starts real servers and teaches and tests them over
//! HTTP on a small part of ETH-80 (Leibe & Schiele 2003). Checks the report's structure and the
//! answers' consistency, and floors at the goals on what it measured: on this subset
//! (`lore-lab eval ../shared/data/eth80 --robot --robot-no-masks --robot-protocols teach,loco --runs 1
//! --max-categories 4`) sessions reached 1.000 against 1.000 for all views with 6.5 % of the offered
//! views stored and 22 % captured; leaving one category out gave AUROC 1.000, `unknown` on 100 % of
//! new-category views and 1.6 % of known-category views. A second run, `--robot-protocols stability`
//! on 5 categories, checks that re-asked crops get the same answers.

use lore_client::locations;

use std::process::Command;

use serde_json::Value;

const CATEGORIES: usize = 4;

fn as_usize(v: &Value) -> usize {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}")) as usize
}

/// Runs `lore-lab eval ../shared/data/eth80 --robot --robot-no-masks` with `args` into a temporary folder; the
/// parsed report, what the command printed, the report's markdown and the folder. `None` (with a message)
/// without ETH-80 or the feature model.
fn robot_eval(args: &[&str]) -> Option<(Value, Value, String, tempfile::TempDir)> {
    let dataset = locations::data_set("eth80")?;
    let model_dir = locations::model_dir();
    if !model_dir.join("efficientnet-lite0.json").is_file() {
        eprintln!(
            "skipping: no feature model in {} (run `cargo run --release -- setup-model`)",
            model_dir.display()
        );
        return None;
    }
    let out = tempfile::tempdir().unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_lore-lab"))
        .arg("eval")
        .arg(&dataset)
        .args(["--robot", "--robot-no-masks", "--json"])
        .args(args)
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
        "lore-lab eval --robot failed:\n{stderr}"
    );
    let written = std::fs::read_to_string(out.path().join("report.json")).unwrap();
    let report: Value = serde_json::from_str(&written).unwrap();
    let printed: Value = serde_json::from_slice(&output.stdout).unwrap();
    let markdown = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    Some((report, printed, markdown, out))
}

#[test]
fn robot_mode_teaches_and_tests_real_servers() {
    let categories = CATEGORIES.to_string();
    let args = [
        "--robot-protocols",
        "teach,loco",
        "--runs",
        "1",
        "--max-categories",
        &categories,
    ];
    let Some((report, printed, markdown, out)) = robot_eval(&args) else {
        return;
    };
    assert_eq!(printed, report, "stdout and report.json differ");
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
    // Asked at once after the last learn and pooled under one threshold, four categories without masks
    // (three known per fold) give 0.86 through the server; the same protocol in-process over other random
    // splits gives 0.90–1.00. The full eight-category protocol is in docs/evaluation.md.
    assert!(pooled_auroc >= 0.8, "unknown_score AUROC {pooled_auroc:.3}");
    // Beside the per-fold means, the figures pooled over every fold's answers at the server's one
    // threshold.
    let pooled = &loco["pooled"];
    let novel: usize = folds.iter().map(|f| as_usize(&f["novel_views"])).sum();
    let known: usize = folds.iter().map(|f| as_usize(&f["known_views"])).sum();
    assert_eq!(as_usize(&pooled["answers"]), novel + known, "{pooled}");
    assert_eq!(as_usize(&pooled["category"]["novel"]), novel, "{pooled}");
    assert_eq!(as_usize(&pooled["category"]["learned"]), known, "{pooled}");
    assert!(
        (pooled["category"]["auroc"].as_f64().unwrap() - pooled_auroc).abs() < 1e-12,
        "{pooled}"
    );
    for rate in ["flag_rate_novel", "flag_rate_learned", "accuracy_learned"] {
        let x = pooled["category"][rate].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&x), "{rate}: {pooled}");
    }
    assert!(markdown.contains("Pooled over every fold's answers ("));
    assert!(
        report["notes"].as_array().unwrap().iter().any(|n| n
            .as_str()
            .unwrap()
            .contains("immediately after the last acknowledged learn")),
        "{}",
        report["notes"]
    );
    let tpr = loco["overall"]["tpr"]["mean"].as_f64().unwrap();
    let fpr = loco["overall"]["fpr"]["mean"].as_f64().unwrap();
    // Asked at once on this four-category, maskless subset: 0.75 and 0.154 (one fold of three known
    // categories calls no new cup unknown). The eight-category figures are in docs/evaluation.md.
    assert!(tpr >= 0.60, "unknown on {tpr:.3} of new-category views");
    assert!(fpr <= 0.25, "unknown on {fpr:.3} of known-category views");
}

/// `--robot-protocols stability` on 5 ETH-80 categories (4 learned, 1 never learned): the same crops
/// re-asked for 10 s after the last acknowledged learn must get the same answers (without
/// `timings`), and a fleet replica the answers of its writer. The twin and restart comparisons are
/// reported; only their structure is checked here.
#[test]
fn robot_mode_answers_do_not_drift() {
    let args = [
        "--robot-protocols",
        "stability",
        "--runs",
        "1",
        "--max-categories",
        "5",
    ];
    let Some((report, _, markdown, _out)) = robot_eval(&args) else {
        return;
    };
    let runs = report["stability"].as_array().unwrap();
    assert_eq!(runs.len(), 1);
    let run = &runs[0];
    assert_eq!(as_usize(&run["crops"]), 50, "{run}");
    assert_eq!(as_usize(&run["learned"]), 4 * 2 * 10, "{run}");
    let reask = &run["reask"];
    assert!(as_usize(&reask["compared"]) >= 50, "{run}");
    assert_eq!(as_usize(&reask["failed"]), 0, "{run}");
    assert_eq!(
        as_usize(&reask["differing"]),
        0,
        "answers drifted with nothing learned: {}",
        reask["examples"]
    );
    for check in ["twin", "restart"] {
        assert_eq!(as_usize(&run[check]["compared"]), 50, "{check}: {run}");
    }
    // With a nats-server (CI installs one) a fleet replica is asked too, and must answer as its writer.
    if lore_client::nats::installed().is_some() {
        let replica = &run["replica"];
        assert_eq!(as_usize(&replica["compared"]), 50, "{run}");
        assert_eq!(
            as_usize(&replica["differing"]),
            0,
            "the replica answers otherwise than its writer: {}",
            replica["examples"]
        );
    } else {
        assert!(run["replica"].is_null(), "{run}");
    }
    assert!(markdown.contains("### Answer stability"));
}
