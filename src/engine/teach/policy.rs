//! How a teaching session picks views and when it stops.

use serde::{Deserialize, Serialize};

use super::TeachError;

/// Which captured view is learned next.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Uniformly among the views not yet selected (the rule of the
    /// view-sampling paper).
    Random,
    /// The unselected view with the lowest margin under the session's network:
    /// the view the current model gets most wrong, so every addition is
    /// placed where the class boundary is weakest.
    HardestFirst,
}

/// The score a session tracks over its captured views; training stops when it
/// plateaus or reaches [`TeachPolicy::target`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Criterion {
    /// Category accuracy over all captured views (the paper's signal). It
    /// saturates almost at once, because a network recognises the other views
    /// of the object it is learning long before it covers unseen instances.
    CapturedAccuracy,
    /// Category accuracy over the captured views not selected yet: a
    /// held-out estimate, no longer inflated by the views already learned.
    UnselectedAccuracy,
    /// Share of captured views recognised with a margin of at least
    /// [`TeachPolicy::margin`]. Correct but marginal views still count as
    /// uncovered, so the session keeps adding views until the object is
    /// separated from its neighbours, not merely recognised.
    MarginCoverage,
    /// Mean over captured views of `min(margin, m) / m`: a graded version of
    /// [`Criterion::MarginCoverage`] that also rewards pushing wrong views
    /// towards the boundary.
    MeanMargin,
}

/// Settings of a teaching session. `Default` is the best setting measured on
/// ETH-80 (see the crate's evaluation notes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TeachPolicy {
    pub selection: Selection,
    pub criterion: Criterion,
    /// Stop after this many additions without an improvement above `min_delta`.
    pub patience: usize,
    pub min_delta: f32,
    /// Stop once the criterion reaches this value (criteria lie in [−1, 1];
    /// 1 means every captured view is covered).
    pub target: f32,
    /// Margin `(d_other − d_own)/(d_other + d_own)` a view needs to count as
    /// covered, for the margin criteria.
    pub margin: f32,
    /// Passes over the selected set after each addition (the paper retrains
    /// on its growing set for several iterations).
    pub replay_passes: usize,
    /// Never stop with fewer selected views than this, so that a taught
    /// instance always exists in the network.
    pub min_views: usize,
    /// Upper bound on selected views; `None` allows every captured view.
    pub max_views: Option<usize>,
    /// On a plateau, drop the additions made after the last improvement:
    /// they did not help the criterion and would only be stored.
    pub keep_best: bool,
}

impl Default for TeachPolicy {
    fn default() -> Self {
        Self {
            selection: Selection::HardestFirst,
            criterion: Criterion::MarginCoverage,
            patience: 3,
            min_delta: 0.0,
            target: 1.0,
            margin: 0.01,
            replay_passes: 0,
            min_views: 1,
            max_views: None,
            keep_best: true,
        }
    }
}

impl TeachPolicy {
    /// The rule of the view-sampling paper: random order, captured-view
    /// accuracy, patience 3.
    pub fn paper() -> Self {
        Self {
            selection: Selection::Random,
            criterion: Criterion::CapturedAccuracy,
            patience: 3,
            min_delta: 0.0,
            target: 1.0,
            margin: 0.0,
            replay_passes: 0,
            min_views: 1,
            max_views: None,
            keep_best: false,
        }
    }

    pub fn validate(&self) -> Result<(), TeachError> {
        let bad = |m: &str| Err(TeachError::InvalidPolicy(m.to_string()));
        if self.patience == 0 {
            return bad("patience must be at least 1");
        }
        if !(self.min_delta >= 0.0 && self.min_delta.is_finite()) {
            return bad("min_delta must be a non-negative number");
        }
        if !self.target.is_finite() {
            return bad("target must be finite");
        }
        if !(self.margin >= 0.0 && self.margin < 1.0) {
            return bad("margin must lie in [0, 1)");
        }
        if self.max_views == Some(0) {
            return bad("max_views must be positive");
        }
        if self.max_views.is_some_and(|m| m < self.min_views) {
            return bad("max_views must not be below min_views");
        }
        Ok(())
    }

    /// The criterion value of one measurement.
    pub(crate) fn score(&self, margins: &[f32], selected: &[bool]) -> f32 {
        let pick = |only_unselected: bool| {
            margins
                .iter()
                .zip(selected)
                .filter(move |(_, &s)| !(only_unselected && s))
                .map(|(&m, _)| m)
        };
        match self.criterion {
            Criterion::CapturedAccuracy => share(pick(false), |m| m > 0.0),
            Criterion::UnselectedAccuracy => {
                // With every view selected there is nothing held out; the
                // captured accuracy is the only estimate left.
                if selected.iter().all(|&s| s) {
                    share(pick(false), |m| m > 0.0)
                } else {
                    share(pick(true), |m| m > 0.0)
                }
            }
            Criterion::MarginCoverage => {
                let t = self.margin;
                share(pick(false), |m| m > 0.0 && m >= t)
            }
            Criterion::MeanMargin => {
                let t = self.margin.max(f32::EPSILON);
                mean(pick(false).map(|m| m.min(t) / t))
            }
        }
    }
}

fn share(values: impl Iterator<Item = f32>, hit: impl Fn(f32) -> bool) -> f32 {
    let (mut n, mut k) = (0usize, 0usize);
    for v in values {
        n += 1;
        k += usize::from(hit(v));
    }
    if n == 0 {
        0.0
    } else {
        k as f32 / n as f32
    }
}

fn mean(values: impl Iterator<Item = f32>) -> f32 {
    let (mut n, mut s) = (0usize, 0.0f64);
    for v in values {
        n += 1;
        s += f64::from(v);
    }
    if n == 0 {
        0.0
    } else {
        (s / n as f64) as f32
    }
}

/// Patience bookkeeping over the curve of criterion values.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct Plateau {
    pub best: Option<f32>,
    /// Selected count at the best value.
    pub best_at: usize,
    /// Additions since the best value.
    pub since: usize,
}

impl Plateau {
    pub fn observe(&mut self, value: f32, selected: usize, min_delta: f32) {
        match self.best {
            Some(b) if value <= b + min_delta => self.since += 1,
            _ => {
                self.best = Some(value);
                self.best_at = selected;
                self.since = 0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn criteria_score_margins() {
        let margins = [0.5, 0.05, -0.2, 0.3];
        let selected = [true, false, false, false];
        let mut p = TeachPolicy {
            criterion: Criterion::CapturedAccuracy,
            ..TeachPolicy::default()
        };
        assert_eq!(p.score(&margins, &selected), 0.75);
        p.criterion = Criterion::UnselectedAccuracy;
        assert!((p.score(&margins, &selected) - 2.0 / 3.0).abs() < 1e-6);
        p.criterion = Criterion::MarginCoverage;
        p.margin = 0.1;
        assert_eq!(p.score(&margins, &selected), 0.5);
        p.criterion = Criterion::MeanMargin;
        let expected = (1.0 + 0.5 - 2.0 + 1.0) / 4.0;
        assert!((p.score(&margins, &selected) - expected).abs() < 1e-6);
    }

    #[test]
    fn plateau_counts_additions_without_improvement() {
        let mut t = Plateau::default();
        t.observe(0.5, 0, 0.01);
        t.observe(0.505, 1, 0.01);
        t.observe(0.7, 2, 0.01);
        t.observe(0.7, 3, 0.01);
        assert_eq!((t.best_at, t.since), (2, 1));
    }

    #[test]
    fn invalid_policies_are_rejected() {
        assert!(TeachPolicy::default().validate().is_ok());
        assert!(TeachPolicy::paper().validate().is_ok());
        let p = TeachPolicy {
            patience: 0,
            ..TeachPolicy::default()
        };
        assert!(p.validate().is_err());
        let p = TeachPolicy {
            max_views: Some(0),
            ..TeachPolicy::default()
        };
        assert!(p.validate().is_err());
    }
}
