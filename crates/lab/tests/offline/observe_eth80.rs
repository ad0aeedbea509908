//! Multi-view observation on ETH-80 with held-out instances: view policies, calibration and the stopping
//! rule, on cached CNN features.
//!
//! Set `LORE_FEATURE_CACHE` to a row-major float32 feature file (N × 1280, L2-normalised) whose `.json`
//! sibling lists `[{category, instance, file}]` with ETH-80 file names (`<instance>-<polar>-<azimuth>.jpg`).
//! Without it the test is skipped. Run in release mode: each run teaches two learners ~2,800 views each.
//! The test runs seeds 0..4; `LORE_ETH80_RUNS` sets another number of runs (10 for the measurement the
//! floors come from).

use crate::features;

use lore::observe::{ObservePolicy, Viewpoint};
use lore_lab::eval::feature_rows::load_feature_cache;
use lore_lab::eval::sessions::observation_markdown;
use lore_lab::eval::sessions::observe::{run_protocol, ObserveProtocolConfig, ViewPolicy, ViewRow};

const DIM: usize = 1280;

/// Floors: the 10-run measurement minus a margin that covers fewer runs.
const ONE_VIEW_FLOOR: f64 = 0.96;
const THREE_VIEW_FLOOR: f64 = 0.985;
/// A later view may cost a session or two out of thousands; more is a regression.
const STEP_SLACK: f64 = 0.005;
/// Fitting must not make calibration worse by more than noise.
const ECE_SLACK: f32 = 0.005;

#[test]
fn eth80_observation_sessions() {
    let Some(path) = features::eth80_feature_cache() else {
        return;
    };
    let (features, meta) = match load_feature_cache(&path, &path.with_extension("json")) {
        Ok(v) => v,
        Err(e) => panic!("cannot read feature cache {}: {e}", path.display()),
    };
    let rows: Vec<ViewRow> = meta
        .iter()
        .map(|m| ViewRow {
            category: m.category.clone(),
            instance: m.instance.clone(),
            viewpoint: Viewpoint::from_eth80_file(&m.file)
                .unwrap_or_else(|| panic!("not an ETH-80 file name: {}", m.file)),
        })
        .collect();
    let runs: u64 = std::env::var("LORE_ETH80_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4);
    let config = ObserveProtocolConfig {
        seeds: (0..runs).collect(),
        ..ObserveProtocolConfig::default()
    };
    let report = run_protocol(&features, &rows, DIM, &config).expect("observation protocol");

    eprintln!(
        "{} runs, temperatures {:?}\n{}",
        report.runs,
        report.temperatures,
        observation_markdown(&report)
    );
    for c in [&report.before, &report.after] {
        eprintln!(
            "T = {:.3}: single view ECE {:.4} MCE {:.4}; three fused views ECE {:.4} MCE {:.4}",
            c.temperature,
            c.single_view.ece,
            c.single_view.mce,
            c.fused_three_views.ece,
            c.fused_three_views.mce
        );
    }

    let curve = |policy: ViewPolicy| -> Vec<f64> {
        report
            .policies
            .iter()
            .find(|p| p.policy == policy)
            .expect("every policy is measured")
            .accuracy
            .iter()
            .map(|a| a.1)
            .collect()
    };
    let large = curve(ViewPolicy::LargeStep);
    let mirrored = curve(ViewPolicy::LargeStepMirrored);
    let random = curve(ViewPolicy::Random);
    let small = curve(ViewPolicy::SmallStep);
    assert!(large[0] >= ONE_VIEW_FLOOR, "one view {:.4}", large[0]);
    for (name, c) in [("large-step", &large), ("mirrored large-step", &mirrored)] {
        assert!(c[2] >= THREE_VIEW_FLOOR, "{name}, three views: {c:?}");
        assert!(c[c.len() - 1] > c[0], "{name}: more views must help: {c:?}");
        for w in c.windows(2) {
            assert!(
                w[1] + STEP_SLACK >= w[0],
                "{name}: accuracy falls with views: {c:?}"
            );
        }
    }
    // Policy differences are a few sessions of a few instances, which fewer than four runs do not resolve
    // (seeds 0..4: two views mirrored 99.77 % against random 99.24 %, three views large-step 99.70 %
    // against small-step 99.24 %).
    if runs >= 4 {
        assert!(
            mirrored[1] > random[1],
            "mirrored {mirrored:?} random {random:?}"
        );
        assert!(
            mirrored[2] >= random[2],
            "mirrored {mirrored:?} random {random:?}"
        );
        assert!(large[2] > small[2], "large {large:?} small {small:?}");
        assert!(
            mirrored[2] > small[2],
            "mirrored {mirrored:?} small {small:?}"
        );
    }

    assert!(
        report.after.single_view.ece <= report.before.single_view.ece + ECE_SLACK,
        "fitted temperature worsens single-view ECE"
    );
    assert!(report
        .temperatures
        .iter()
        .all(|t| t.is_finite() && *t > 0.0));

    let default = ObservePolicy::default();
    let stop = report
        .stopping
        .iter()
        .find(|s| s.policy == default)
        .expect("the default stopping rule is measured");
    assert!(stop.mean_views < default.max_views as f64);
    assert!(
        stop.accuracy >= large[0],
        "stopping early loses to a single view"
    );
}
