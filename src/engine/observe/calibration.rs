//! Per-view probabilities from the learner's distances, the temperature that calibrates them, and the
//! calibration measures (reliability diagram, ECE, MCE).
//!
//! The learner scores a view by its distance to each class's nearest node, and the probability of a class
//! is `softmax(−distance / T)`. The distance scale depends on the metric (whitened distances are tens of
//! units, cosine ones hundredths), so no fixed `T` is right: it is fitted by minimising the negative
//! log-likelihood of held-out views, i.e. views the learner has not been taught (a new instance, not a new
//! view of a taught one, since that is what recognition faces). `T` does not change any single-view or fused
//! argmax, only how far the probabilities can be trusted, which is what the stopping rule relies on.

pub use crate::openset::calibration::{
    fit_temperature, log_softmax_distances, negative_log_likelihood, reliability,
    softmax_distances, DistanceSample, Reliability, ReliabilityBin,
};
use crate::soinn::{Label, Soinn, SoinnConfig, SoinnError};
use rand::seq::IndexedRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// Category-level samples for the views `held_out` selects, scored by a learner (built with `config`)
/// taught every other view in the given order.
pub fn held_out_samples(
    dim: usize,
    config: &SoinnConfig,
    views: &[(&[f32], &Label)],
    held_out: impl Fn(&Label) -> bool,
) -> Result<Vec<DistanceSample>, SoinnError> {
    let mut net = Soinn::new(dim, config.clone())?;
    for (x, label) in views.iter().filter(|v| !held_out(v.1)) {
        net.learn(x, label)?;
    }
    let mut samples = Vec::new();
    for (x, label) in views.iter().filter(|v| held_out(v.1)) {
        let (labels, distances): (Vec<Label>, Vec<f32>) =
            net.class_distances(x)?.into_iter().unzip();
        samples.push(DistanceSample {
            distances,
            correct: labels
                .iter()
                .map(|l| l.category == label.category)
                .collect(),
        });
    }
    Ok(samples)
}

/// A temperature fitted on stored views.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TemperatureFit {
    pub temperature: f32,
    /// Held-out views it was fitted on.
    pub samples: usize,
    /// Mean held-out NLL at the fitted temperature.
    pub nll: f64,
}

/// Fits the temperature for a learner taught `views` (in teaching order): one instance per category
/// (among categories with at least two instances, chosen by `seed`) is held out, a learner taught the rest
/// scores it, and the NLL of the held-out categories is minimised. Holding out whole instances, not views,
/// matches what recognition faces: a new object of a known category. `None` when no category has two
/// instances.
pub fn fit_held_out(
    dim: usize,
    config: &SoinnConfig,
    views: &[(&[f32], &Label)],
    seed: u64,
) -> Result<Option<TemperatureFit>, SoinnError> {
    let mut instances: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for (_, l) in views {
        if let Some(i) = &l.instance {
            instances.entry(&l.category).or_default().insert(i);
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let held: BTreeSet<(&str, &str)> = instances
        .iter()
        .filter(|(_, names)| names.len() >= 2)
        .filter_map(|(c, names)| {
            let names: Vec<&str> = names.iter().copied().collect();
            names.choose(&mut rng).map(|n| (*c, *n))
        })
        .collect();
    if held.is_empty() {
        return Ok(None);
    }
    let samples = held_out_samples(dim, config, views, |l| {
        l.instance
            .as_deref()
            .is_some_and(|i| held.contains(&(l.category.as_str(), i)))
    })?;
    let temperature = fit_temperature(&samples);
    Ok(Some(TemperatureFit {
        temperature,
        samples: samples.len(),
        nll: negative_log_likelihood(&samples, temperature),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softmax_matches_the_learner_and_survives_large_distances() {
        let p = softmax_distances(&[1.0, 2.0, 3.0], 1.0);
        let z = 1.0 + (-1.0f32).exp() + (-2.0f32).exp();
        assert!((p[0] - 1.0 / z).abs() < 1e-6);
        let logp = log_softmax_distances(&[10.0, 5000.0], 1.0);
        assert!(logp[0].abs() < 1e-12);
        assert!((logp[1] + 4990.0).abs() < 1e-6);
    }

    #[test]
    fn fitted_temperature_recovers_the_generating_one() {
        // Samples drawn from softmax(−d/T₀): the NLL minimiser is T₀ in expectation.
        let t0 = 7.5f32;
        let mut state = 12345u64;
        let mut uniform = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) as f32
        };
        let samples: Vec<DistanceSample> = (0..4000)
            .map(|_| {
                let distances: Vec<f32> = (0..6).map(|_| 20.0 + 30.0 * uniform()).collect();
                let p = softmax_distances(&distances, t0);
                let u = uniform();
                let mut acc = 0.0;
                let mut truth = p.len() - 1;
                for (i, q) in p.iter().enumerate() {
                    acc += q;
                    if u < acc {
                        truth = i;
                        break;
                    }
                }
                let correct = (0..6).map(|i| i == truth).collect();
                DistanceSample { distances, correct }
            })
            .collect();
        let t = fit_temperature(&samples);
        assert!((t - t0).abs() / t0 < 0.1, "fitted {t}");
        assert!(negative_log_likelihood(&samples, t) <= negative_log_likelihood(&samples, t0));
    }

    #[test]
    fn uninformative_samples_keep_unit_temperature() {
        assert_eq!(fit_temperature(&[]), 1.0);
        let all_right = DistanceSample {
            distances: vec![1.0, 2.0],
            correct: vec![true, true],
        };
        assert_eq!(fit_temperature(&[all_right]), 1.0);
    }

    #[test]
    fn held_out_fit_on_taught_views() {
        let dim = 8;
        let mut state = 99u64;
        let mut noise = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) as f32 - 0.5
        };
        let mut data: Vec<(Vec<f32>, Label)> = Vec::new();
        for c in 0..2 {
            for i in 0..3 {
                for _ in 0..30 {
                    let x: Vec<f32> = (0..dim)
                        .map(
                            |d| if d == c { 2.0 } else { 0.0 } + 0.3 * i as f32 * noise() + noise(),
                        )
                        .collect();
                    data.push((x, Label::instance(format!("c{c}"), format!("i{i}"))));
                }
            }
        }
        let views: Vec<(&[f32], &Label)> = data.iter().map(|(x, l)| (x.as_slice(), l)).collect();
        let config = SoinnConfig {
            metric: crate::soinn::Metric::Cosine,
            ..SoinnConfig::default()
        };
        let fit = fit_held_out(dim, &config, &views, 0).unwrap().unwrap();
        assert_eq!(fit.samples, 60);
        assert!(fit.temperature.is_finite() && fit.temperature > 0.0);
        let samples = held_out_samples(dim, &config, &views, |l| {
            l.instance.as_deref() == Some("i0")
        })
        .unwrap();
        assert!(negative_log_likelihood(&samples, fit.temperature).is_finite());
        let categories_only: Vec<(Vec<f32>, Label)> = data
            .iter()
            .map(|(x, l)| (x.clone(), Label::category(l.category.clone())))
            .collect();
        let views: Vec<(&[f32], &Label)> = categories_only
            .iter()
            .map(|(x, l)| (x.as_slice(), l))
            .collect();
        assert_eq!(fit_held_out(dim, &config, &views, 0).unwrap(), None);
    }

    #[test]
    fn reliability_bins_and_errors() {
        let conf = [0.05, 0.95, 0.95, 1.0, 0.55, 0.55];
        let ok = [false, true, false, true, true, false];
        let r = reliability(&conf, &ok, 10);
        assert_eq!(r.bins.len(), 10);
        assert_eq!(r.bins[0].count, 1);
        assert_eq!(r.bins[5].count, 2);
        assert_eq!(r.bins[9].count, 3);
        assert!((r.bins[9].accuracy - 2.0 / 3.0).abs() < 1e-6);
        let gap9 = (2.0f32 / 3.0 - (0.95 + 0.95 + 1.0) / 3.0).abs();
        let gap5 = (0.5f32 - 0.55).abs();
        let gap0 = 0.05f32;
        let ece = (gap0 + 2.0 * gap5 + 3.0 * gap9) / 6.0;
        assert!((r.ece - ece).abs() < 1e-5);
        assert!((r.mce - gap9.max(gap5).max(gap0)).abs() < 1e-5);
        // Perfect calibration: confidence equals accuracy.
        let r = reliability(&[1.0, 1.0], &[true, true], 10);
        assert_eq!((r.ece, r.mce), (0.0, 0.0));
    }
}
