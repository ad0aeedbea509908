//! ETH-80 held-out-instance protocol on cached CNN features.
//!
//! Set `LORE_FEATURE_CACHE` to a row-major float32 feature file (N × 1280,
//! L2-normalised); its row metadata is read from the same path with a `.json`
//! extension (`[{category, instance, file}]`). Without it the test is skipped.
//! Run in release mode: each run learns ~3,000 views, with a 1280² covariance. The test runs seeds 0..4
//! (whitened 98.48 %, cosine 95.20 %, streaming LDA 98.78 %); `LORE_ETH80_RUNS=10` runs the ten the floors
//! were measured on.

use crate::features;

use lore_lab::baselines::{LabelLevel, OnlineClassifier, SoinnLearner, StreamingLda};
use lore_lab::eval::feature_rows::{evaluate, load_feature_cache};
use lore_learner::{Metric, SoinnConfig};

const DIM: usize = 1280;

/// Floors are the measured means (whitened 98.9 %, cosine 94.7 %, streaming
/// LDA 98.7 % over seeds 0..10) minus a margin for feature-extraction drift.
const WHITENED_FLOOR: f64 = 0.97;
const COSINE_FLOOR: f64 = 0.90;
/// The whitened network may trail streaming LDA by at most this much.
const LDA_MARGIN: f64 = 0.005;
const MAX_NODE_FRACTION: f64 = 0.10;

#[test]
fn eth80_held_out_instance_protocol() {
    let Some(path) = features::eth80_feature_cache() else {
        return;
    };
    let (features, meta) = match load_feature_cache(&path, &path.with_extension("json")) {
        Ok(v) => v,
        Err(e) => panic!("cannot read feature cache {}: {e}", path.display()),
    };
    let runs: u64 = std::env::var("LORE_ETH80_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4);

    let slda = evaluate(&features, &meta, DIM, 0..runs, &|| {
        Ok(Box::new(StreamingLda::new(DIM, 1e-4)) as Box<dyn OnlineClassifier>)
    })
    .expect("streaming lda protocol");
    let run_soinn = |metric: Metric| {
        let config = SoinnConfig {
            metric,
            ..SoinnConfig::default()
        };
        evaluate(&features, &meta, DIM, 0..runs, &|| {
            Ok(Box::new(SoinnLearner::new(
                DIM,
                config.clone(),
                LabelLevel::Category,
                1,
            )?) as Box<dyn OnlineClassifier>)
        })
        .expect("soinn protocol")
    };
    let whitened = run_soinn(Metric::Whitened);
    let cosine = run_soinn(Metric::Cosine);
    for s in [&slda, &whitened, &cosine] {
        eprintln!(
            "{}: {:.2} ± {:.2} %, stored {:.2} % of training views",
            s.name,
            100.0 * s.mean,
            100.0 * s.std,
            100.0 * s.stored_fraction
        );
    }
    assert!(
        whitened.mean >= WHITENED_FLOOR,
        "whitened accuracy {:.4}",
        whitened.mean
    );
    assert!(
        cosine.mean >= COSINE_FLOOR,
        "cosine accuracy {:.4}",
        cosine.mean
    );
    assert!(
        whitened.mean + LDA_MARGIN >= slda.mean,
        "whitened {:.4} vs streaming lda {:.4}",
        whitened.mean,
        slda.mean
    );
    assert!(whitened.stored_fraction <= MAX_NODE_FRACTION);
    assert!(cosine.stored_fraction <= MAX_NODE_FRACTION);
}
