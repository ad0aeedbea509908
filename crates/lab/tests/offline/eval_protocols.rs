//! `lore-lab eval` protocols on real data: a small ETH-80 subset (8 categories × 3 instances) and the
//! RGB-D Object Dataset subset, with the real feature model. Floors are the figures measured with
//! these settings (docs/evaluation.md) less a margin for run-to-run and platform drift.
//!
//! Data is read from `../shared/data` (or `$LORE_SHARED_DATA`); without it the test is skipped.
//! The model must be installed in `./models` (or `$LORE_MODEL_DIR`). Features are cached under the
//! test's target tmp dir, so only the first run pays for extraction (about 30 s). Run in release
//! mode for speed: `cargo test --release --test offline eval_protocols`.

use std::path::PathBuf;

use lore_lab::eval::protocols::{LearnerKind, Modality, SplitKind};
use lore_lab::eval::{evaluate, EvalArgs, Preprocess, Report};

fn shared_data() -> Option<PathBuf> {
    let dir = std::env::var_os("LORE_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    if dir.join("eth80").is_dir() && dir.join("rgbd-washington").is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "skipping eval protocols: no eth80/ and rgbd-washington/ under {} (set LORE_SHARED_DATA)",
            dir.display()
        );
        None
    }
}

fn model_dir() -> PathBuf {
    let dir = std::env::var_os("LORE_MODEL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models"));
    assert!(
        dir.join("efficientnet-lite0.json").is_file(),
        "feature model missing in {}: run `cargo run --release -- setup-model`",
        dir.display()
    );
    dir
}

fn args(dataset: PathBuf) -> EvalArgs {
    let mut a = EvalArgs::new(dataset);
    a.model_dir = model_dir();
    a.cache_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("eval-feature-cache");
    a.out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("eval-out");
    a
}

/// The first three instances of each ETH-80 category, `plain`.
fn eth80_subset(data: &std::path::Path, runs: u64, protocols: &[&str]) -> EvalArgs {
    let mut a = args(data.join("eth80"));
    a.max_instances = Some(3);
    a.runs = runs;
    a.preprocess = vec![Preprocess::Plain];
    a.protocols = protocols.iter().map(|p| p.parse().unwrap()).collect();
    a
}

fn accuracy(r: &Report, protocol: &str, m: Modality, l: LearnerKind) -> (f64, f64) {
    let sec = r
        .sections
        .iter()
        .find(|s| s.protocol.name() == protocol)
        .unwrap_or_else(|| panic!("no section {protocol}"));
    let cell = sec
        .cells
        .iter()
        .find(|c| c.modality == m && c.learner == l)
        .unwrap_or_else(|| panic!("no cell {protocol}/{m:?}/{l:?}"));
    let a = cell.aggregate();
    eprintln!(
        "{protocol} {} {}: {:.1} ± {:.1} %, {:.0} stored",
        m.name(),
        l.name(),
        100.0 * a.accuracy_mean,
        100.0 * a.accuracy_std,
        a.stored_vectors
    );
    (a.accuracy_mean, a.stored_vectors)
}

#[test]
fn eth80_subset_protocols() {
    let Some(data) = shared_data() else { return };
    let a = eth80_subset(&data, 3, &["loo", "percent-ss", "incremental"]);
    let r = evaluate(&a, false).expect("evaluation");
    assert_eq!(r.summary.categories, 8);
    assert_eq!(r.summary.views, 8 * 3 * 41);
    // Depth modalities do not apply to RGB-only data; lso needs sequences.
    assert_eq!(r.modalities(), vec![Modality::Rgb]);
    assert!(
        r.skipped.iter().any(|s| s.starts_with("lso"))
            || !r
                .sections
                .iter()
                .any(|s| s.protocol.split == SplitKind::Lso)
    );

    let rgb = Modality::Rgb;
    let (soinn, soinn_nodes) = accuracy(&r, "loo", rgb, LearnerKind::LbSoinn);
    let (slda, _) = accuracy(&r, "loo", rgb, LearnerKind::Slda);
    let (ncm, _) = accuracy(&r, "loo", rgb, LearnerKind::Ncm);
    let (nn, nn_stored) = accuracy(&r, "loo", rgb, LearnerKind::OneNn);
    let (lr, _) = accuracy(&r, "loo", rgb, LearnerKind::Logreg);
    for (name, got, floor) in [
        ("lb-soinn", soinn, FLOOR_LOO_SOINN),
        ("slda", slda, FLOOR_LOO_SLDA),
        ("ncm", ncm, FLOOR_LOO_NCM),
        ("1nn", nn, FLOOR_LOO_1NN),
        ("logreg", lr, FLOOR_LOO_LOGREG),
    ] {
        assert!(got >= floor, "{name} loo accuracy {got:.3} below {floor}");
    }
    // 1-NN keeps every taught view (2 instances × 41 views × 8 categories); the network far fewer.
    assert_eq!(nn_stored, 2.0 * 41.0 * 8.0);
    assert!(soinn_nodes < 0.5 * nn_stored, "{soinn_nodes} nodes");
    let (pc, _) = accuracy(&r, "percent-ss", rgb, LearnerKind::LbSoinn);
    assert!(pc >= FLOOR_PERCENT_SOINN, "percent-ss {pc:.3}");

    // The incremental curve has one point per category and starts perfect (one known class).
    let inc = r
        .sections
        .iter()
        .find(|s| s.protocol.split == SplitKind::Incremental)
        .expect("incremental section");
    for c in &inc.cells {
        let curve = c.curve();
        assert_eq!(curve.len(), 8);
        assert!((curve[0].0 - 1.0).abs() < 1e-9, "{:?}", c.learner);
        assert_eq!(c.runs[0].accuracy.last(), Some(&c.runs[0].accuracy[7]));
    }
    // LB-SOINN's probabilities on the held-out instances, with the temperature fitted on a nested
    // held-out instance of the training views.
    assert_eq!(r.calibration.len(), 1);
    let cal = &r.calibration[0];
    eprintln!(
        "calibration: T {:?}, ECE {:.4} -> {:.4}, MCE {:.3} -> {:.3}",
        cal.temperatures, cal.before.ece, cal.after.ece, cal.before.mce, cal.after.mce
    );
    assert_eq!(cal.test_views, 3 * 8 * 41);
    assert_eq!(cal.fit_views, 3 * 8 * 41);
    assert!(cal.temperatures.iter().all(|t| t.is_finite() && *t > 0.0));
    assert!(
        cal.after.ece <= cal.before.ece + ECE_SLACK,
        "fitting worsens ECE: {:.4} -> {:.4}",
        cal.before.ece,
        cal.after.ece
    );
    assert!(cal.nll_after <= cal.nll_before + 0.01);
    let plots = lore_lab::eval::plot::write_all(&r, &a.out).expect("plots");
    assert_eq!(plots.len(), 3);
    let diagram = plots
        .iter()
        .find(|p| p.to_string_lossy().contains("reliability-plain-loo-rgb"))
        .expect("reliability diagram");
    assert!(std::fs::read_to_string(diagram)
        .unwrap()
        .contains("perfect calibration"));
    assert!(std::fs::read_to_string(&plots[0])
        .unwrap()
        .starts_with("<svg"));
    assert!(r.markdown().contains("| loo |"));
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let Some(data) = shared_data() else { return };
    let mut a = eth80_subset(&data, 2, &["loo-ss-4it", "incremental-ss"]);
    a.learners = vec![
        LearnerKind::Slda,
        LearnerKind::Ncm,
        LearnerKind::OneNn,
        LearnerKind::Logreg,
    ];
    let outcome = |jobs: usize| {
        let mut a = a.clone();
        a.jobs = jobs;
        let r = evaluate(&a, false).expect("evaluation");
        r.sections
            .iter()
            .flat_map(|s| {
                s.cells.iter().map(move |c| {
                    let runs: Vec<(u64, Vec<f64>, usize)> = c
                        .runs
                        .iter()
                        .map(|r| (r.seed, r.accuracy.clone(), r.stored_vectors))
                        .collect();
                    (s.protocol.name(), c.learner, runs)
                })
            })
            .collect::<Vec<_>>()
    };
    let one = outcome(1);
    assert_eq!(one.len(), 2 * 4);
    assert_eq!(one, outcome(3));
}

#[test]
fn washington_instance_recognition() {
    let Some(data) = shared_data() else { return };
    let mut a = args(data.join("rgbd-washington"));
    a.runs = 2;
    a.protocols = ["lso", "percent"]
        .iter()
        .map(|p| p.parse().unwrap())
        .collect();
    a.modalities = vec![Modality::Rgb, Modality::Depth, Modality::Average];
    a.learners = vec![LearnerKind::LbSoinn, LearnerKind::Slda, LearnerKind::OneNn];
    let r = evaluate(&a, false).expect("evaluation");
    assert_eq!(r.summary.categories, 4);
    // One instance per category: no held-out-instance protocol.
    assert!(r
        .sections
        .iter()
        .all(|s| s.protocol.split != SplitKind::Loo));
    let lso = r
        .sections
        .iter()
        .find(|s| s.protocol.split == SplitKind::Lso)
        .expect("lso section");
    assert_eq!(lso.held_out_sequence.as_deref(), Some("2"));
    let (rgb, _) = accuracy(&r, "lso", Modality::Rgb, LearnerKind::LbSoinn);
    let (depth, _) = accuracy(&r, "lso", Modality::Depth, LearnerKind::LbSoinn);
    let (avg, _) = accuracy(&r, "lso", Modality::Average, LearnerKind::LbSoinn);
    assert!(rgb >= FLOOR_LSO_RGB, "lso rgb {rgb:.3}");
    assert!(depth >= FLOOR_LSO_DEPTH, "lso depth {depth:.3}");
    assert!(avg >= FLOOR_LSO_AVERAGE, "lso average {avg:.3}");
    let (pc, _) = accuracy(&r, "percent", Modality::Average, LearnerKind::Slda);
    assert!(
        pc >= FLOOR_PERCENT_WASHINGTON,
        "percent average slda {pc:.3}"
    );
}

// ETH-80, first 3 instances of each category, `plain`, seeds 0..3, measured: LB-SOINN 75.6 ± 1.1 %,
// streaming LDA 75.8 ± 1.6, NCM 73.8 ± 2.6, 1-NN 75.6 ± 4.4, logistic regression 77.2 ± 3.4 (77.1 ± 3.7
// with the earlier gradient-descent fit); percent-ss LB-SOINN 94.4 ± 1.6. Floors sit about two standard
// deviations below. Calibration on the same runs: fitted T 0.90, 1.24, 1.45; ECE 0.104 -> 0.084.
const FLOOR_LOO_SOINN: f64 = 0.72;
const FLOOR_LOO_SLDA: f64 = 0.72;
const FLOOR_LOO_NCM: f64 = 0.68;
const FLOOR_LOO_1NN: f64 = 0.66;
const FLOOR_LOO_LOGREG: f64 = 0.70;
const FLOOR_PERCENT_SOINN: f64 = 0.90;
/// Fitting the temperature must not make the held-out ECE worse by more than noise.
const ECE_SLACK: f32 = 0.01;
// The RGB-D subset's four objects are told apart perfectly by every modality (measured 100 % for
// 2 and for 5 runs); the floors allow a few misread views.
const FLOOR_LSO_RGB: f64 = 0.97;
const FLOOR_LSO_DEPTH: f64 = 0.90;
const FLOOR_LSO_AVERAGE: f64 = 0.97;
const FLOOR_PERCENT_WASHINGTON: f64 = 0.97;

/// `lore-lab eval --sessions`: both session protocols run on the cached subset, and what they report is
/// consistent with what a session does (it stores fewer views than teaching every view, and the
/// observation curve covers every configured step).
#[test]
fn eth80_subset_session_protocols() {
    use lore_lab::eval::sessions::{evaluate as sessions, SessionProtocol};
    let Some(data) = shared_data() else { return };
    let mut a = eth80_subset(&data, 1, &[]);
    a.sessions = vec![SessionProtocol::Teach, SessionProtocol::Observe];
    let r = sessions(&a).expect("session protocols");
    assert_eq!(r.teach.len(), 3);
    let every = &r.teach[0].outcome;
    let session = &r.teach[1].outcome;
    assert!((every.stored_fraction - 1.0).abs() < 1e-9, "{every:?}");
    assert!(session.stored_fraction < every.stored_fraction);
    assert!(session.accuracy_mean > 0.5, "{session:?}");
    let observe = r.observe.as_ref().expect("ETH-80 names carry viewpoints");
    assert!(observe.policies.iter().all(|p| p.accuracy.len() == 4));
    assert!(observe.all_views_accuracy > 0.5);
    assert!(r.markdown().contains("## Teaching") && r.markdown().contains("## Observation"));
}
