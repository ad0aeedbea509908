//! How a teaching session picks views and when it stops.

use serde::{Deserialize, Serialize};

use super::TeachError;
use crate::observe::bounds;

/// Which captured view is learned next.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Uniformly among the candidates (the view-sampling rule of *Learning Object Classifiers with Limited
    /// Human Supervision on a Physical Robot*).
    Random,
    /// The candidate with the lowest margin under the session's network: the view the current model gets
    /// most wrong, so every addition is placed where the boundary is weakest.
    HardestFirst,
}

/// When a session has seen enough.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopRule {
    /// Test then train: each arriving view is scored by the session's network before it may be learned;
    /// the session stops once `patience` arrivals in a row were recognised with `margin`. Judged on views
    /// the network was not trained on, the signal says whether new views still teach anything.
    Arrivals,
    /// The rule of *Learning Object Classifiers with Limited Human Supervision on a Physical Robot*: one
    /// random captured view is added per arrival, and the session stops once category accuracy over all
    /// captured views has not improved for `patience` additions. It is judged on views already trained on
    /// and saturates almost at once (kept for comparison).
    CapturedAccuracy,
}

use crate::observe::bounds::{MAX_COUNT, MAX_REPLAY_PASSES};

/// Settings of a teaching session. `Default` is the setting measured in `docs/evaluation.md`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TeachPolicy {
    pub selection: Selection,
    pub stop: StopRule,
    /// Margin `(d_other − d_own)/(d_other + d_own)` a view needs to count as recognised, `d_other` being
    /// the nearest node of another category; a session teaching an instance also needs the view nearer its
    /// own instance than any other of the category.
    pub margin: f32,
    /// Arrivals in a row recognised on arrival (`Arrivals`), or additions without improvement
    /// (`CapturedAccuracy`), before the session stops.
    pub patience: usize,
    /// Never stop with fewer learned views than this.
    pub min_views: usize,
    /// Upper bound on learned views, at least `min_views`; `None` allows every captured view.
    pub max_views: Option<usize>,
    /// Views learned per arrival at most (the hardest first); the rest wait for later arrivals.
    pub per_arrival: usize,
    /// Passes over the learned set after each addition (the paper retrains on its growing set).
    pub replay_passes: usize,
}

impl Default for TeachPolicy {
    fn default() -> Self {
        Self {
            selection: Selection::HardestFirst,
            stop: StopRule::Arrivals,
            margin: 0.12,
            patience: 5,
            min_views: 1,
            max_views: None,
            per_arrival: 1,
            replay_passes: 0,
        }
    }
}

impl TeachPolicy {
    /// The view-sampling paper's rule: random order, captured-view accuracy, patience 3.
    pub fn paper() -> Self {
        Self {
            selection: Selection::Random,
            stop: StopRule::CapturedAccuracy,
            margin: 0.0,
            patience: 3,
            min_views: 1,
            max_views: None,
            per_arrival: 1,
            replay_passes: 0,
        }
    }

    pub fn validate(&self) -> Result<(), TeachError> {
        let bad = |m: &str| Err(TeachError::InvalidPolicy(m.to_string()));
        let count = |name: &str, value: usize, range| {
            bounds::count_in(name, value, range).map_err(TeachError::InvalidPolicy)
        };
        count("patience", self.patience, 1..=MAX_COUNT)?;
        count("min_views", self.min_views, 0..=MAX_COUNT)?;
        // A zero maximum or per-arrival count is refused below, with its own reason.
        if let Some(max_views) = self.max_views.filter(|&m| m != 0) {
            count("max_views", max_views, 1..=MAX_COUNT)?;
        }
        if self.per_arrival != 0 {
            count("per_arrival", self.per_arrival, 1..=MAX_COUNT)?;
        }
        count("replay_passes", self.replay_passes, 0..=MAX_REPLAY_PASSES)?;
        if !(self.margin >= 0.0 && self.margin < 1.0) {
            return bad("margin must lie in [0, 1)");
        }
        if self.per_arrival == 0 {
            return bad("per_arrival must be at least 1");
        }
        if self.max_views == Some(0) {
            return bad("max_views must be positive");
        }
        if self.max_views.is_some_and(|m| m < self.min_views) {
            return bad("max_views must not be below min_views");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_policies_are_rejected() {
        assert!(TeachPolicy::default().validate().is_ok());
        assert!(TeachPolicy::paper().validate().is_ok());
        for bad in [
            TeachPolicy {
                patience: 0,
                ..TeachPolicy::default()
            },
            TeachPolicy {
                max_views: Some(0),
                ..TeachPolicy::default()
            },
            TeachPolicy {
                margin: 1.0,
                ..TeachPolicy::default()
            },
            TeachPolicy {
                per_arrival: 0,
                ..TeachPolicy::default()
            },
            TeachPolicy {
                min_views: u32::MAX as usize,
                ..TeachPolicy::default()
            },
            TeachPolicy {
                replay_passes: MAX_REPLAY_PASSES + 1,
                ..TeachPolicy::default()
            },
            TeachPolicy {
                patience: MAX_COUNT + 1,
                ..TeachPolicy::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn unknown_policy_fields_are_refused() {
        assert!(serde_json::from_str::<TeachPolicy>(r#"{"patience": 3}"#).is_ok());
        for bad in [
            r#"{"patiense": 3}"#,
            r#"{"min_views": -3}"#,
            r#"{"confidence_threshold": 0.5}"#,
        ] {
            assert!(serde_json::from_str::<TeachPolicy>(bad).is_err(), "{bad}");
        }
    }
}
