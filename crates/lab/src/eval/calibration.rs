//! How far LB-SOINN's probabilities can be trusted on held-out instances, before and after fitting
//! the temperature.
//!
//! The probability of a class is `softmax(−distance / T)` over the distances of a view to each
//! class's nearest node, as the service computes it ([`lore_calibration`]). In
//! each `loo` run the test views are the held-out instances; `T` is fitted (minimum negative
//! log-likelihood) on a nested split of the *training* data, one further instance per category held
//! out of a second network taught the rest, so the test views never influence their own
//! calibration. "Before" is `T = 1`, the raw distances. A fit split the learner gets entirely right
//! carries no information about `T` (the likelihood keeps rising as `T` falls), so such a run keeps
//! the service's default temperature, as the service itself refuses a fit without mistakes.

use serde::Serialize;

use super::cache::Preprocess;
use super::protocols::Modality;
use lore::config::DEFAULT_TEMPERATURE;
use lore::engine::calibration::{mistakes, MIN_FIT_MISTAKES};
use lore_calibration::{
    fit_temperature, negative_log_likelihood, reliability, softmax_distances, DistanceSample,
    Reliability, RELIABILITY_BINS,
};

/// Calibration of one preprocessing × protocol × modality, pooled over runs.
#[derive(Debug, Clone, Serialize)]
pub struct CalibrationResult {
    pub preprocess: Preprocess,
    pub protocol: String,
    pub modality: Modality,
    /// Fitted temperature of each run (the default where the fit split had too few mistakes).
    pub temperatures: Vec<f32>,
    /// Runs whose fit split had fewer than `MIN_FIT_MISTAKES` mistakes and kept the default.
    pub unfitted_runs: usize,
    /// Held-out training views the temperatures were fitted on, over all runs.
    pub fit_views: usize,
    /// Test views scored, over all runs.
    pub test_views: usize,
    /// At `T = 1`.
    pub before: Reliability,
    /// At each run's fitted temperature.
    pub after: Reliability,
    /// Mean negative log-likelihood of the test views' categories at `T = 1` and fitted.
    pub nll_before: f64,
    pub nll_after: f64,
}

impl CalibrationResult {
    pub fn mean_temperature(&self) -> f32 {
        self.temperatures.iter().sum::<f32>() / self.temperatures.len().max(1) as f32
    }
}

/// Confidence of the top class at `temperature` and whether it is right.
fn top(sample: &DistanceSample, temperature: f32) -> (f32, bool) {
    let p = softmax_distances(&sample.distances, temperature);
    p.iter()
        .zip(&sample.correct)
        .max_by(|a, b| a.0.total_cmp(b.0))
        .map_or((0.0, false), |(&q, &ok)| (q, ok))
}

/// Pools the runs: each is `(test samples, temperature-fit samples)`.
pub fn calibrate<'a>(
    preprocess: Preprocess,
    protocol: String,
    modality: Modality,
    runs: impl IntoIterator<Item = (&'a [DistanceSample], &'a [DistanceSample])>,
) -> CalibrationResult {
    let (mut conf, mut right) = ([Vec::new(), Vec::new()], [Vec::new(), Vec::new()]);
    let mut temperatures = Vec::new();
    let mut unfitted_runs = 0;
    let (mut fit_views, mut nll) = (0, [0.0f64; 2]);
    for (test, fit) in runs {
        let t = if mistakes(fit) >= MIN_FIT_MISTAKES {
            fit_temperature(fit)
        } else {
            unfitted_runs += 1;
            DEFAULT_TEMPERATURE
        };
        temperatures.push(t);
        fit_views += fit.len();
        for (k, temperature) in [1.0, t].into_iter().enumerate() {
            nll[k] += negative_log_likelihood(test, temperature) * test.len() as f64;
            for s in test {
                let (c, ok) = top(s, temperature);
                conf[k].push(c);
                right[k].push(ok);
            }
        }
    }
    let n = conf[0].len();
    CalibrationResult {
        preprocess,
        protocol,
        modality,
        temperatures,
        unfitted_runs,
        fit_views,
        test_views: n,
        before: reliability(&conf[0], &right[0], RELIABILITY_BINS),
        after: reliability(&conf[1], &right[1], RELIABILITY_BINS),
        nll_before: nll[0] / n.max(1) as f64,
        nll_after: nll[1] / n.max(1) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fitting_sharpens_an_underconfident_softmax() {
        // Distances 0 and 1: at T = 1 the top class gets 0.73 though it is always right.
        let s = |right: bool| DistanceSample {
            distances: vec![0.0, 1.0],
            correct: vec![right, !right],
        };
        let fit: Vec<DistanceSample> = (0..30).map(|i| s(i % 10 != 0)).collect();
        let test: Vec<DistanceSample> = (0..20).map(|i| s(i % 10 != 0)).collect();
        let r = calibrate(
            Preprocess::Plain,
            "loo".into(),
            Modality::Rgb,
            [(test.as_slice(), fit.as_slice())],
        );
        assert_eq!(r.test_views, 20);
        assert_eq!(r.fit_views, 30);
        assert_eq!(r.unfitted_runs, 0);
        assert!(r.temperatures[0] < 1.0);
        assert!(r.after.ece < r.before.ece, "{r:?}");
        assert!(r.nll_after <= r.nll_before);
    }

    #[test]
    fn a_fit_split_without_mistakes_keeps_the_default() {
        let right = DistanceSample {
            distances: vec![0.0, 1.0],
            correct: vec![true, false],
        };
        let fit = vec![right.clone(); 40];
        let test = vec![right; 5];
        let r = calibrate(
            Preprocess::Plain,
            "loo".into(),
            Modality::Rgb,
            [(test.as_slice(), fit.as_slice())],
        );
        assert_eq!(r.unfitted_runs, 1);
        assert_eq!(r.temperatures, vec![DEFAULT_TEMPERATURE]);
    }
}
