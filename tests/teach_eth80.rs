//! Teaching sessions on ETH-80 features: every training instance is taught
//! through one session of its 41 views, one instance per category held out.
//! Needs the cached features (`LORE_FEATURE_CACHE`, the `.f32` matrix with its
//! `.json` row list beside it); skipped without them.

use lore::engine::teach::{
    eth80_teach_protocol, LabelledViews, ProtocolConfig, ProtocolOutcome, TeachPolicy, Teacher,
};

const DIM: usize = 1280;

fn load() -> Option<(Vec<f32>, Vec<(String, String)>)> {
    let Ok(path) = std::env::var("LORE_FEATURE_CACHE") else {
        eprintln!("skipping: set LORE_FEATURE_CACHE to the ETH-80 feature matrix (.f32)");
        return None;
    };
    let path = std::path::PathBuf::from(path);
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
    let cfg = ProtocolConfig::default();
    let all = eth80_teach_protocol(data, &Teacher::AllViews, &cfg).expect("all views");
    show("all views", &all);
    let taught = eth80_teach_protocol(data, &Teacher::Session(TeachPolicy::default()), &cfg)
        .expect("sessions");
    show("sessions (default policy)", &taught);
    for r in &taught.runs {
        assert_eq!(r.empty_sessions, 0, "every taught instance keeps a view");
    }
    assert!(
        taught.accuracy_mean >= 0.97 * all.accuracy_mean,
        "sessions reach {:.4}, below 97% of all views ({:.4})",
        taught.accuracy_mean,
        all.accuracy_mean
    );
    assert!(
        taught.stored_fraction <= 0.15,
        "sessions store {:.3} of the views",
        taught.stored_fraction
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
