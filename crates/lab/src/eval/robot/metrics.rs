//! Figures computed from answers: means over runs, detection (AUROC, ROC curve, rates) and
//! calibration.

use serde::Serialize;

use lore_calibration::stats::mean_std;
use lore_calibration::{reliability, Reliability, RELIABILITY_BINS};

/// Mean and sample standard deviation over runs; `None` figures (a field the server did not send)
/// are left out and counted.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct MeanStd {
    pub mean: Option<f64>,
    pub std: Option<f64>,
    /// Runs (or folds) that had the figure.
    pub n: usize,
}

impl MeanStd {
    pub fn of(xs: impl IntoIterator<Item = Option<f64>>) -> Self {
        let present: Vec<f64> = xs.into_iter().flatten().filter(|x| x.is_finite()).collect();
        if present.is_empty() {
            return Self {
                mean: None,
                std: None,
                n: 0,
            };
        }
        let (m, s) = mean_std(&present);
        Self {
            mean: Some(m),
            std: Some(s),
            n: present.len(),
        }
    }

    /// `m ± s` of a fraction, as percent; "–" when absent.
    pub fn pct(&self) -> String {
        match (self.mean, self.std) {
            (Some(m), Some(s)) => format!("{:.1} ± {:.1}", 100.0 * m, 100.0 * s),
            _ => "–".into(),
        }
    }

    /// `m ± s` with `digits` decimals; "–" when absent.
    pub fn fixed(&self, digits: usize) -> String {
        match (self.mean, self.std) {
            (Some(m), Some(s)) => format!("{m:.digits$} ± {s:.digits$}"),
            _ => "–".into(),
        }
    }
}

/// Fraction of `num` over `den`; `None` for an empty denominator.
pub fn ratio(num: usize, den: usize) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

/// Fraction of present flags that are set; `None` when no answer carried the flag.
pub fn rate(flags: impl IntoIterator<Item = Option<bool>>) -> Option<f64> {
    let (mut set, mut present) = (0usize, 0usize);
    for f in flags.into_iter().flatten() {
        present += 1;
        set += usize::from(f);
    }
    ratio(set, present)
}

/// Area under the ROC curve of `positives` scoring above `negatives` (Mann–Whitney U, ties counted
/// half); `None` unless both sides have scores.
pub fn auroc(positives: &[f64], negatives: &[f64]) -> Option<f64> {
    if positives.is_empty() || negatives.is_empty() {
        return None;
    }
    let mut all: Vec<(f64, bool)> = positives
        .iter()
        .map(|&s| (s, true))
        .chain(negatives.iter().map(|&s| (s, false)))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Ranks from 1, tied scores sharing their mean rank.
    let mut rank_sum = 0.0;
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        let mean_rank = (i + j) as f64 / 2.0 + 1.0;
        rank_sum += mean_rank * all[i..=j].iter().filter(|x| x.1).count() as f64;
        i = j + 1;
    }
    let (p, n) = (positives.len() as f64, negatives.len() as f64);
    Some((rank_sum - p * (p + 1.0) / 2.0) / (p * n))
}

/// The ROC curve as (false positive rate, true positive rate) points from (0, 0) to (1, 1), one per
/// distinct threshold, thinned to at most `max_points`.
pub fn roc_curve(positives: &[f64], negatives: &[f64], max_points: usize) -> Vec<(f64, f64)> {
    if positives.is_empty() || negatives.is_empty() {
        return Vec::new();
    }
    let mut all: Vec<(f64, bool)> = positives
        .iter()
        .map(|&s| (s, true))
        .chain(negatives.iter().map(|&s| (s, false)))
        .collect();
    all.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (p, n) = (positives.len() as f64, negatives.len() as f64);
    let mut points = vec![(0.0, 0.0)];
    let (mut tp, mut fp) = (0.0, 0.0);
    for (k, &(s, pos)) in all.iter().enumerate() {
        if pos {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        if all.get(k + 1).is_none_or(|next| next.0 != s) {
            points.push((fp / n, tp / p));
        }
    }
    let step = points.len().div_ceil(max_points.max(2));
    if step > 1 {
        let last = points.len() - 1;
        points = points
            .into_iter()
            .enumerate()
            .filter(|(k, _)| k % step == 0 || *k == last)
            .map(|(_, p)| p)
            .collect();
    }
    points
}

/// Confidence at or above which a wrong answer counts as overconfident.
pub const OVERCONFIDENT: f64 = 0.999;

/// Calibration of one confidence over a set of answers.
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    pub reliability: Reliability,
    /// Wrong answers with confidence ≥ `OVERCONFIDENT`.
    pub overconfident_wrong: usize,
    /// Answers without the confidence.
    pub absent: usize,
}

/// `(confidence, correct)` pairs, `None` confidence where the answer lacked it.
pub fn calibration(samples: &[(Option<f64>, bool)]) -> Calibration {
    let present: Vec<(f32, bool)> = samples
        .iter()
        .filter_map(|(c, ok)| c.map(|c| (c as f32, *ok)))
        .collect();
    let conf: Vec<f32> = present.iter().map(|p| p.0).collect();
    let right: Vec<bool> = present.iter().map(|p| p.1).collect();
    Calibration {
        reliability: reliability(&conf, &right, RELIABILITY_BINS),
        overconfident_wrong: present
            .iter()
            .filter(|(c, ok)| !ok && f64::from(*c) >= OVERCONFIDENT)
            .count(),
        absent: samples.len() - present.len(),
    }
}

/// Calibration of the probability of an event (`p_unknown`: the object is of no learned category)
/// against whether it held: the same bins, with "right" meaning the event held. A wrong answer at
/// confidence ≥ `OVERCONFIDENT` is one on the wrong side of the event: probability ≥ 0.999 where it
/// did not hold, or ≤ 0.001 where it did.
pub fn event_calibration(samples: &[(Option<f64>, bool)]) -> Calibration {
    let mut c = calibration(samples);
    c.overconfident_wrong = samples
        .iter()
        .filter_map(|(p, event)| p.map(|p| (p, *event)))
        .filter(|&(p, event)| {
            if event {
                1.0 - p >= OVERCONFIDENT
            } else {
                p >= OVERCONFIDENT
            }
        })
        .count();
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auroc_counts_ties_half_and_orders_scores() {
        assert_eq!(auroc(&[2.0, 3.0], &[0.0, 1.0]), Some(1.0));
        assert_eq!(auroc(&[0.0], &[1.0]), Some(0.0));
        assert_eq!(auroc(&[1.0, 1.0], &[1.0]), Some(0.5));
        assert_eq!(auroc(&[1.0], &[]), None);
        let a = auroc(&[0.9, 0.4, 0.7], &[0.5, 0.1]).unwrap();
        assert!((a - 5.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn roc_runs_from_corner_to_corner() {
        let c = roc_curve(&[0.9, 0.4, 0.7], &[0.5, 0.1], 100);
        assert_eq!(c.first(), Some(&(0.0, 0.0)));
        assert_eq!(c.last(), Some(&(1.0, 1.0)));
        assert_eq!(c.len(), 6);
        let pos: Vec<f64> = (0..1000).map(|i| i as f64).collect();
        let thin = roc_curve(&pos, &[0.5], 50);
        assert!(thin.len() <= 51 && thin.last() == Some(&(1.0, 1.0)));
    }

    #[test]
    fn rates_and_means_skip_absent_values() {
        assert_eq!(rate([Some(true), None, Some(false)]), Some(0.5));
        assert_eq!(rate([None, None]), None);
        let m = MeanStd::of([Some(0.5), None, Some(0.7)]);
        assert_eq!(m.n, 2);
        assert!((m.mean.unwrap() - 0.6).abs() < 1e-12);
        assert_eq!(MeanStd::of([None]).pct(), "–");
        let c = calibration(&[(Some(1.0), false), (Some(0.5), true), (None, true)]);
        assert_eq!((c.overconfident_wrong, c.absent), (1, 1));
        let e = event_calibration(&[(Some(0.0), true), (Some(1.0), true), (Some(0.9995), false)]);
        assert_eq!((e.overconfident_wrong, e.absent), (2, 0));
    }
}
