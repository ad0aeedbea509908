//! Where a request's time goes, reported into the metrics registry: the stages perception already times,
//! the search, and the inference thread's own figures (the feature service knows no registry, so the engine
//! installs this observer on it).

use std::time::Duration;

use super::perceive::Timings;
use crate::telemetry::{metrics, Stage};
use lore_features::InferenceObserver;

fn seconds(ms: f64) -> Duration {
    Duration::try_from_secs_f64(ms / 1000.0).unwrap_or_default()
}

/// Decode, preprocessing and feature time of one perceived crop.
pub(super) fn record_perception(timings: &Timings) {
    let m = metrics();
    m.observe_stage(Stage::Decode, seconds(timings.decode_ms));
    m.observe_stage(Stage::Preprocess, seconds(timings.preprocess_ms));
    m.observe_stage(Stage::Features, seconds(timings.features_ms));
}

/// The learner search and open-set answer for one perceived crop.
pub(super) fn record_search(search_ms: f64) {
    metrics().observe_stage(Stage::Search, seconds(search_ms));
}

/// Reports the inference thread's queue waits and backend calls.
pub(super) struct InferenceMetrics;

impl InferenceObserver for InferenceMetrics {
    fn batch_started(&self, waited: Duration) {
        metrics().observe_queue_wait(waited);
    }

    fn backend_call(&self, images: usize, took: Duration, ok: bool) {
        metrics().observe_inference(images, took, ok);
    }
}
