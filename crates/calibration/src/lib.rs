//! Probabilities from distances and how far they can be trusted: softmax over nearest-node distances at a
//! temperature, the temperature that minimises the negative log-likelihood of held-out views, and the
//! calibration measures of Guo et al. 2017 (reliability diagram, ECE, MCE).
//!
//! The learner scores a view by its distance to each class's nearest node, and the probability of a class
//! is `softmax(−distance / T)`. The distance scale depends on the metric (whitened distances are tens of
//! units, cosine ones hundredths), so no fixed `T` is right: it is fitted on views the learner has not been
//! taught. `T` changes no argmax, only how far the probabilities can be trusted.

pub mod stats;

use serde::{Deserialize, Serialize};

/// Equal-width confidence bins of every reliability diagram lore reports, so the service's and the
/// evaluations' diagrams line up bin for bin.
pub const RELIABILITY_BINS: usize = 10;

/// One held-out view: its distance to each class, and which classes are right for it (for category-level
/// calibration, every instance label of the true category).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistanceSample {
    pub distances: Vec<f32>,
    pub correct: Vec<bool>,
}

/// Log-probabilities `−d/T − log Σ exp(−d/T)`, exact even where the probabilities underflow `f32`.
pub fn log_softmax_distances(distances: &[f32], temperature: f32) -> Vec<f64> {
    let t = f64::from(temperature);
    let dmin = distances
        .iter()
        .map(|&d| f64::from(d))
        .fold(f64::INFINITY, f64::min);
    let shifted: Vec<f64> = distances
        .iter()
        .map(|&d| -(f64::from(d) - dmin) / t)
        .collect();
    let lse = shifted.iter().map(|s| s.exp()).sum::<f64>().ln();
    shifted.into_iter().map(|s| s - lse).collect()
}

/// Probabilities as the learner's `class_probabilities` computes them.
pub fn softmax_distances(distances: &[f32], temperature: f32) -> Vec<f32> {
    log_softmax_distances(distances, temperature)
        .into_iter()
        .map(|l| l.exp() as f32)
        .collect()
}

/// Log of the probability a sample's correct classes get together at `temperature`; `None` without one.
fn log_probability_of_right(sample: &DistanceSample, temperature: f32) -> Option<f64> {
    let right: Vec<f64> = log_softmax_distances(&sample.distances, temperature)
        .into_iter()
        .zip(&sample.correct)
        .filter(|(_, &c)| c)
        .map(|(l, _)| l)
        .collect();
    let m = right.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (!right.is_empty()).then(|| m + right.iter().map(|l| (l - m).exp()).sum::<f64>().ln())
}

/// The mean of `f` over the samples' log-probabilities of their correct classes (0 without any).
fn mean_over_right(samples: &[DistanceSample], temperature: f32, f: impl Fn(f64) -> f64) -> f64 {
    let (total, n) = samples
        .iter()
        .filter_map(|s| log_probability_of_right(s, temperature))
        .fold((0.0, 0usize), |(t, n), l| (t + f(l), n + 1));
    if n == 0 {
        0.0
    } else {
        total / n as f64
    }
}

/// Mean negative log-likelihood of the correct classes at `temperature`.
pub fn negative_log_likelihood(samples: &[DistanceSample], temperature: f32) -> f64 {
    mean_over_right(samples, temperature, |l| -l)
}

/// The temperature minimising the held-out NLL.
///
/// The search runs over `log T` between 10⁻⁴ and 10² times the typical gap between a view's two nearest
/// classes, which brackets every useful temperature for any metric: a coarse grid first (the NLL of a
/// multi-label "correct" set need not be unimodal), then golden-section refinement around the best grid
/// point. Returns 1.0 when the samples carry no information (no sample with both a correct and a wrong
/// class).
pub fn fit_temperature(samples: &[DistanceSample]) -> f32 {
    let Some(scale) = typical_gap(samples) else {
        return 1.0;
    };
    let nll = |log_t: f64| negative_log_likelihood(samples, log_t.exp() as f32);
    let (lo, hi) = ((scale * 1e-4).ln(), (scale * 1e2).ln());
    const GRID: usize = 48;
    let step = (hi - lo) / GRID as f64;
    let best = (0..=GRID)
        .map(|i| (i, nll(lo + step * i as f64)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(0, |(i, _)| i);
    let (mut a, mut b) = (
        lo + step * best.saturating_sub(1) as f64,
        lo + step * (best + 1).min(GRID) as f64,
    );
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - phi * (b - a);
    let mut d = a + phi * (b - a);
    let (mut fc, mut fd) = (nll(c), nll(d));
    for _ in 0..40 {
        if fc <= fd {
            b = d;
            d = c;
            fd = fc;
            c = b - phi * (b - a);
            fc = nll(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + phi * (b - a);
            fd = nll(d);
        }
    }
    ((a + b) / 2.0).exp() as f32
}

/// The temperature at which the samples' mean probability of their right classes is `target`.
///
/// With few mistakes among the samples the likelihood keeps rising as the temperature falls, so
/// [`fit_temperature`] cannot be used; matching the mean confidence to a smoothed held-out accuracy (say
/// `(right + 1)/(n + 2)`) still sets the temperature from what the samples show. The mean falls as the
/// temperature rises wherever the nearest class is right, so bisection over `log T` (the same bracket as
/// [`fit_temperature`]) finds it; a target beyond the bracket's reach gets the bracket's end.
pub fn temperature_for_accuracy(samples: &[DistanceSample], target: f64) -> f32 {
    let Some(scale) = typical_gap(samples) else {
        return 1.0;
    };
    let mean_right = |log_t: f64| mean_over_right(samples, log_t.exp() as f32, f64::exp);
    let (mut lo, mut hi) = ((scale * 1e-4).ln(), (scale * 1e2).ln());
    for _ in 0..40 {
        let mid = (lo + hi) / 2.0;
        if mean_right(mid) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    ((lo + hi) / 2.0).exp() as f32
}

/// The median gap between a sample's two nearest classes, over the samples with a right and a wrong class.
fn typical_gap(samples: &[DistanceSample]) -> Option<f64> {
    let mut gaps: Vec<f64> = samples
        .iter()
        .filter(|s| s.correct.iter().any(|&c| c) && s.correct.iter().any(|&c| !c))
        .filter_map(|s| {
            let mut d: Vec<f64> = s.distances.iter().map(|&d| f64::from(d)).collect();
            d.sort_by(f64::total_cmp);
            (d.len() >= 2).then(|| d[1] - d[0])
        })
        .filter(|g| g.is_finite() && *g > 0.0)
        .collect();
    stats::median(&mut gaps)
}

/// One bin of a reliability diagram: predictions whose confidence lies in `(lower, upper]` (the first bin
/// also takes confidence 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReliabilityBin {
    pub lower: f32,
    pub upper: f32,
    pub count: usize,
    /// Mean confidence of the bin's predictions; 0 for an empty bin.
    pub mean_confidence: f32,
    /// Fraction of the bin's predictions that were right; 0 for an empty bin.
    pub accuracy: f32,
}

/// Reliability-diagram data with its scalar summaries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reliability {
    /// Expected calibration error: `Σ |Bₙ|/N · |acc(Bₙ) − conf(Bₙ)|`.
    pub ece: f32,
    /// Maximum calibration error over the non-empty bins.
    pub mce: f32,
    pub count: usize,
    pub bins: Vec<ReliabilityBin>,
}

/// Bins the predictions' confidences into `bins` equal-width bins over [0, 1].
pub fn reliability(confidences: &[f32], correct: &[bool], bins: usize) -> Reliability {
    let bins = bins.max(1);
    let mut sum_conf = vec![0.0f64; bins];
    let mut sum_right = vec![0usize; bins];
    let mut counts = vec![0usize; bins];
    let n = confidences.len().min(correct.len());
    for (&p, &ok) in confidences.iter().zip(correct) {
        let p = p.clamp(0.0, 1.0);
        // Bins are closed on the right, so a confidence of exactly 1 lands in the top bin.
        let b = ((f64::from(p) * bins as f64).ceil() as usize).clamp(1, bins) - 1;
        sum_conf[b] += f64::from(p);
        sum_right[b] += usize::from(ok);
        counts[b] += 1;
    }
    let mut ece = 0.0f64;
    let mut mce = 0.0f64;
    let out = (0..bins)
        .map(|b| {
            let (conf, acc) = if counts[b] == 0 {
                (0.0, 0.0)
            } else {
                let c = counts[b] as f64;
                (sum_conf[b] / c, sum_right[b] as f64 / c)
            };
            if counts[b] > 0 {
                let gap = (acc - conf).abs();
                ece += counts[b] as f64 / n as f64 * gap;
                mce = mce.max(gap);
            }
            ReliabilityBin {
                lower: b as f32 / bins as f32,
                upper: (b + 1) as f32 / bins as f32,
                count: counts[b],
                mean_confidence: conf as f32,
                accuracy: acc as f32,
            }
        })
        .collect();
    Reliability {
        ece: ece as f32,
        mce: mce as f32,
        count: n,
        bins: out,
    }
}

/// A sample only says something about calibration when the learner knows both a right and a wrong class.
pub fn informative(sample: &DistanceSample) -> bool {
    sample.correct.iter().any(|&c| c)
        && sample.correct.iter().any(|&c| !c)
        && sample.distances.iter().all(|d| d.is_finite())
}

/// Samples whose most probable label is of a wrong category.
pub fn mistakes(samples: &[DistanceSample]) -> usize {
    samples
        .iter()
        .filter(|s| {
            s.distances
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(b.1))
                .is_some_and(|(i, _)| !s.correct.get(i).copied().unwrap_or(false))
        })
        .count()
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
    fn a_temperature_for_an_accuracy_gives_that_mean_confidence() {
        // Every nearest class right: the likelihood has no optimum, the accuracy target still sets one.
        let samples: Vec<DistanceSample> = (0..30)
            .map(|i| DistanceSample {
                distances: vec![10.0, 12.0 + (i % 5) as f32, 20.0],
                correct: vec![true, false, false],
            })
            .collect();
        let mean_right = |t: f32| {
            samples
                .iter()
                .map(|s| f64::from(softmax_distances(&s.distances, t)[0]))
                .sum::<f64>()
                / samples.len() as f64
        };
        for target in [0.9, 0.97] {
            let t = temperature_for_accuracy(&samples, target);
            assert!(
                (mean_right(t) - target).abs() < 1e-4,
                "T {t}: {}",
                mean_right(t)
            );
        }
        // A higher accuracy asks for a colder softmax.
        assert!(temperature_for_accuracy(&samples, 0.97) < temperature_for_accuracy(&samples, 0.9));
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
