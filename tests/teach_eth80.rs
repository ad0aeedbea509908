//! Teaching sessions on ETH-80 features: every training instance is taught
//! through one session of its 41 views, one instance per category held out.
//! Needs the cached features (`LORE_FEATURE_CACHE`, the `.f32` matrix with its
//! `.json` row list beside it); skipped without them.

mod common;

use lore::engine::teach::{
    eth80_teach_protocol, LabelledViews, ProtocolConfig, ProtocolOutcome, TeachPolicy, Teacher,
};

const DIM: usize = 1280;

/// The feature matrix and the (category, instance) of every row.
type Cache = (Vec<f32>, Vec<(String, String)>);

fn load() -> Option<Cache> {
    let path = common::eth80_feature_cache()?;
    let bytes = std::fs::read(&path).expect("read feature matrix");
    let features: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let text = std::fs::read_to_string(path.with_extension("json")).expect("read row list");
    let rows: Vec<serde_json::Value> = serde_json::from_str(&text).expect("parse row list");
    let labels: Vec<(String, String)> = rows
        .iter()
        .map(|r| {
            (
                r["category"].as_str().expect("category").to_string(),
                r["instance"].as_str().expect("instance").to_string(),
            )
        })
        .collect();
    assert_eq!(
        features.len(),
        labels.len() * DIM,
        "matrix and row list disagree"
    );
    Some((features, labels))
}

fn show(name: &str, o: &ProtocolOutcome) {
    eprintln!(
        "{name:<40} acc {:.4} ± {:.4}  stored {:.4}  interference {:+.4}  session {:.1} ms",
        o.accuracy_mean, o.accuracy_std, o.stored_fraction, o.interference, o.session_ms
    );
}

#[test]
fn sessions_keep_few_views_and_nearly_all_accuracy() {
    let Some((features, labels)) = load() else {
        return;
    };
    let data = LabelledViews {
        dim: DIM,
        features: &features,
        labels: &labels,
    };
    // The floors below were measured over ten seeds. An unoptimised build
    // learns 1280-d whitened features too slowly for that, so it runs seed 0
    // alone unless LORE_TEACH_RUNS says otherwise (seed 0 clears the floors
    // too: 0.9634 against 0.9695 for all views).
    let runs: u64 = std::env::var("LORE_TEACH_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(if cfg!(debug_assertions) { 1 } else { 10 });
    if runs < 10 {
        eprintln!(
            "running {runs} of the 10 measured seeds; set LORE_TEACH_RUNS=10 for the full protocol"
        );
    }
    let cfg = ProtocolConfig {
        seeds: (0..runs).collect(),
        ..ProtocolConfig::default()
    };
    let all = eth80_teach_protocol(data, &Teacher::AllViews, &cfg).expect("all views");
    show("all views", &all);
    let taught = eth80_teach_protocol(data, &Teacher::Session(TeachPolicy::default()), &cfg)
        .expect("sessions");
    show("sessions (default policy)", &taught);
    for r in &taught.runs {
        assert_eq!(r.empty_sessions, 0, "every taught instance keeps a view");
    }
    // Measured over seeds 0..10: all views 0.9796, sessions 0.9780 (99.8%)
    // storing 9.4% of the views. The goal is 97% with at most 15% stored; the
    // floors sit between the goal and the measurement.
    assert!(
        taught.accuracy_mean >= 0.98 * all.accuracy_mean,
        "sessions reach {:.4}, below 98% of all views ({:.4})",
        taught.accuracy_mean,
        all.accuracy_mean
    );
    assert!(
        taught.stored_fraction <= 0.12,
        "sessions store {:.3} of the views",
        taught.stored_fraction
    );
    assert!(
        taught.interference <= 0.01,
        "sessions cost other categories {:.4} of their probe accuracy",
        taught.interference
    );
}

/// The per-step cost stays low: one session over 100 views of one category
/// (its first three instances, relabelled as one object) against a network
/// holding every other category.
#[test]
fn a_hundred_view_session_is_fast() {
    use lore::engine::teach::{SessionState, TeachSession};
    use lore::soinn::{Label, Soinn, SoinnConfig};
    let Some((features, labels)) = load() else {
        return;
    };
    let row = |i: usize| features[i * DIM..(i + 1) * DIM].to_vec();
    let category = labels[0].0.clone();
    let mut net = Soinn::new(DIM, SoinnConfig::default()).expect("network");
    for (i, (c, inst)) in labels.iter().enumerate() {
        if *c != category {
            net.learn(&row(i), &Label::instance(c.as_str(), inst.as_str()))
                .expect("learn");
        }
    }
    let views: Vec<Vec<f32>> = (0..labels.len())
        .filter(|&i| labels[i].0 == category)
        .take(100)
        .map(row)
        .collect();
    assert_eq!(views.len(), 100);
    let start = std::time::Instant::now();
    let mut session = TeachSession::new(
        Label::instance(category.as_str(), "taught"),
        TeachPolicy::default(),
        0,
    )
    .expect("session");
    session.add_views(views).expect("views");
    while session.state() != SessionState::Plateaued {
        session.step(&net).expect("step");
    }
    let elapsed = start.elapsed();
    eprintln!(
        "100-view session: {} views selected in {:.1} ms",
        session.selected().len(),
        elapsed.as_secs_f64() * 1e3
    );
    if !cfg!(debug_assertions) {
        assert!(elapsed.as_secs_f64() < 1.0, "took {elapsed:?}");
    }
}

/// The table of stopping criteria and selection policies behind the default
/// (about half an hour in release):
/// `LORE_FEATURE_CACHE=… cargo test --release --test teach_eth80 -- --ignored --nocapture`.
#[test]
#[ignore = "the full candidate table takes about half an hour; run on demand"]
fn candidate_table() {
    use lore::engine::teach::{Criterion, Selection};
    let Some((features, labels)) = load() else {
        return;
    };
    let data = LabelledViews {
        dim: DIM,
        features: &features,
        labels: &labels,
    };
    let cfg = ProtocolConfig::default();
    let session = |selection, criterion, margin: f32| {
        Teacher::Session(TeachPolicy {
            selection,
            criterion,
            margin,
            ..TeachPolicy::default()
        })
    };
    let mut candidates = vec![
        ("all views".to_string(), Teacher::AllViews),
        (
            "paper rule".to_string(),
            Teacher::Session(TeachPolicy::paper()),
        ),
        (
            "random, captured accuracy, keep best".to_string(),
            session(Selection::Random, Criterion::CapturedAccuracy, 0.0),
        ),
        (
            "random, unselected accuracy".to_string(),
            session(Selection::Random, Criterion::UnselectedAccuracy, 0.0),
        ),
        (
            "hardest, captured accuracy".to_string(),
            session(Selection::HardestFirst, Criterion::CapturedAccuracy, 0.0),
        ),
        (
            "random, margin 0.01".to_string(),
            session(Selection::Random, Criterion::MarginCoverage, 0.01),
        ),
    ];
    for m in [0.005, 0.01, 0.015, 0.02, 0.03, 0.05] {
        candidates.push((
            format!("hardest, margin {m}"),
            session(Selection::HardestFirst, Criterion::MarginCoverage, m),
        ));
    }
    for m in [0.02, 0.03] {
        candidates.push((
            format!("hardest, mean margin {m}"),
            session(Selection::HardestFirst, Criterion::MeanMargin, m),
        ));
    }
    candidates.push((
        "hardest, margin 0.01, replay 1".to_string(),
        Teacher::Session(TeachPolicy {
            replay_passes: 1,
            ..TeachPolicy::default()
        }),
    ));
    for n in [2, 4, 6] {
        candidates.push((format!("random subset of {n}"), Teacher::RandomSubset(n)));
    }
    for (name, teacher) in &candidates {
        let o = eth80_teach_protocol(data, teacher, &cfg).expect("protocol");
        show(name, &o);
    }
}
