//! Evidence fusion across the views of one object and the rule that says when enough has been seen.
//!
//! # Fusion rule
//!
//! Views are treated as independent given the class, so the fused belief is the normalised product of the
//! per-view calibrated probabilities, computed in log space: `log b(c) = Σᵥ wᵥ · log pᵥ(c) − log Z`.
//! The weight `wᵥ` is 1 for a view the learner recognises and `unknown_weight` for one it calls unknown,
//! because the probabilities of a view far from every stored node say little about which class is right.
//! Probabilities are floored at [`PROBABILITY_FLOOR`] so one view cannot veto a class outright, and a class
//! first seen in a later view (learnt in the meantime) is charged the floor for the earlier views.
//!
//! Categories and instances are fused separately. The category belief multiplies per-view category
//! probabilities (each already summed over the category's instances), because a new instance of a known
//! category can resemble different stored instances from different sides; the instance belief multiplies
//! instance-label probabilities, which is right when the object is one stored instance. The reported
//! instance is the most probable instance of the predicted category.
//!
//! # Stopping rule
//!
//! Done when the fused confidence reaches `confidence_threshold`, or the fused entropy falls to
//! `entropy_threshold`, or `max_views` views were taken.

use super::bounds;
use super::viewpoints::{StepRule, ViewSphere, Viewpoint};
use lore_learner::{ClassProbabilities, Label};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Smallest per-view probability a class is charged, so an underflowed softmax entry stays finite.
pub const PROBABILITY_FLOOR: f64 = 1e-30;

/// Thresholds of the stopping rule, the fusion weights and the view rule. The defaults come from the ETH-80
/// held-out-instance measurement (`tests/observe_eth80.rs`, fitted temperature): stopping at a fused
/// confidence of 0.99 takes 1.67 views on average for 99.0 % accuracy, against 97.0 % for one view and
/// 99.05 % for always taking five; 0.999 buys 0.03 points for 0.3 more views. The entropy threshold is a
/// second, class-count-independent trigger for sharply peaked beliefs; with eight categories it is implied
/// by the confidence threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObservePolicy {
    /// Stop once the fused top-category probability reaches this.
    pub confidence_threshold: f32,
    /// Stop once the fused category entropy (nats) falls to this.
    pub entropy_threshold: f32,
    /// Stop after this many views whatever the belief.
    pub max_views: usize,
    /// Weight of a view the learner calls unknown, in (0, 1].
    pub unknown_weight: f32,
    /// Number of categories listed in a report.
    pub top_k: usize,
    /// How next-view advice is chosen.
    pub step_rule: StepRule,
}

impl Default for ObservePolicy {
    fn default() -> Self {
        Self {
            confidence_threshold: 0.99,
            entropy_threshold: 0.05,
            max_views: 5,
            unknown_weight: 0.5,
            top_k: 5,
            step_rule: StepRule::LargeStepMirrored,
        }
    }
}

impl ObservePolicy {
    pub fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.confidence_threshold) {
            return Err("confidence_threshold must lie in [0, 1]".into());
        }
        if !(self.entropy_threshold >= 0.0 && self.entropy_threshold.is_finite()) {
            return Err("entropy_threshold must be a non-negative number".into());
        }
        bounds::count_in("max_views", self.max_views, 1..=bounds::MAX_COUNT)?;
        bounds::count_in("top_k", self.top_k, 1..=bounds::MAX_TOP_K)?;
        // A zero weight would leave a session of unknown views with no evidence at all.
        if !(self.unknown_weight > 0.0 && self.unknown_weight <= 1.0) {
            return Err("unknown_weight must lie in (0, 1]".into());
        }
        Ok(())
    }
}

/// What the learner said about one view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewEvidence {
    /// Calibrated category probabilities.
    pub categories: Vec<(String, f32)>,
    /// Calibrated instance-label probabilities.
    pub labels: Vec<(Label, f32)>,
    /// The view's own verdict: no learned category.
    pub unknown: bool,
    /// Its category and instance novelty scores (above 1: beyond the thresholds), when the learner has
    /// them.
    pub novelty: Option<Novelty>,
    /// Where the camera was, when known.
    pub viewpoint: Option<Viewpoint>,
}

/// The two novelty levels of one view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Novelty {
    pub unknown_score: f64,
    pub new_instance_score: f64,
    /// Probability that the object is of no learned category.
    pub unknown_probability: f64,
    /// Probability that the object is none of the learned instances.
    pub new_instance_probability: f64,
}

/// Probabilities pooled as log-odds are kept this far from 0 and 1, so that a view whose answer had no fitted
/// curve (a probability of exactly 0 or 1) weighs like a very sure one rather than infinitely.
const POOLED_PROBABILITY_FLOOR: f64 = 1e-6;

fn log_odds(p: f64) -> f64 {
    let p = p.clamp(POOLED_PROBABILITY_FLOOR, 1.0 - POOLED_PROBABILITY_FLOOR);
    (p / (1.0 - p)).ln()
}

fn from_log_odds(l: f64) -> f64 {
    1.0 / (1.0 + (-l).exp())
}

/// Sums of the views' novelty, for their means.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct NoveltySums {
    unknown_score: f64,
    new_instance_score: f64,
    unknown_log_odds: f64,
    new_instance_log_odds: f64,
    views: usize,
}

impl ViewEvidence {
    pub fn new(
        probabilities: ClassProbabilities,
        unknown: bool,
        viewpoint: Option<Viewpoint>,
    ) -> Self {
        Self {
            categories: probabilities.categories,
            labels: probabilities.labels,
            unknown,
            novelty: None,
            viewpoint,
        }
    }
}

/// Why a session is done.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationStop {
    Confidence,
    Entropy,
    MaxViews,
}

/// The fused belief after a view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BeliefReport {
    /// Views fused so far.
    pub views: usize,
    /// The most probable categories with their fused probabilities, best first.
    pub categories: Vec<(String, f32)>,
    pub category: String,
    /// The most probable stored instance of `category`, when instances were taught.
    pub instance: Option<String>,
    /// Fused probability of that instance label.
    pub instance_confidence: f32,
    /// Fused probability of `category`.
    pub confidence: f32,
    /// Shannon entropy (nats) of the fused category distribution.
    pub entropy: f32,
    /// Top minus second fused category probability.
    pub margin: f32,
    /// Fraction of views whose own top category differs from the fused one.
    pub variation_ratio: f32,
    /// Entropy of the mean per-view distribution minus the mean per-view entropy: how much the views
    /// disagree, as opposed to each being unsure.
    pub mutual_information: f32,
    /// The object belongs to no learned category: `p_unknown` is above one half (without novelty scores,
    /// most views were called unknown).
    pub unknown: bool,
    pub unknown_views: usize,
    /// Mean category novelty over the views (above 1 wherever `unknown` is set, as long as the views were
    /// answered by one open-set model).
    pub unknown_score: Option<f32>,
    /// The views' `p_unknown` pooled as the mean of their log-odds (a logarithmic opinion pool: views of
    /// one object are far from independent, so their evidence is averaged, not summed).
    pub p_unknown: Option<f32>,
    /// The object is none of the learned instances: `p_new_instance` is above one half.
    pub new_instance: bool,
    /// Mean instance novelty over the views.
    pub new_instance_score: Option<f32>,
    /// The views' `p_new_instance` pooled as `p_unknown` is, and at least `p_unknown`.
    pub p_new_instance: Option<f32>,
    /// The stopping rule says enough evidence has been gathered.
    pub done: bool,
    pub stop_reason: Option<ObservationStop>,
    /// Where to look next (only while not done and with viewpoints given).
    pub next_view: Option<Viewpoint>,
}

/// Weighted sums of log-probabilities over the views of one session.
#[derive(Debug, Clone, PartialEq)]
struct LogBelief<K: Ord> {
    log: BTreeMap<K, f64>,
    weight: f64,
}

impl<K: Ord> Default for LogBelief<K> {
    fn default() -> Self {
        Self {
            log: BTreeMap::new(),
            weight: 0.0,
        }
    }
}

impl<K: Ord + Clone> LogBelief<K> {
    fn add<'a>(&mut self, probabilities: impl IntoIterator<Item = (&'a K, f32)>, weight: f64)
    where
        K: 'a,
    {
        let floor = PROBABILITY_FLOOR.ln();
        let mut seen: BTreeMap<K, f64> = BTreeMap::new();
        for (k, p) in probabilities {
            // Duplicate keys can only come from a malformed view; summing keeps them a probability.
            *seen.entry(k.clone()).or_insert(0.0) += f64::from(p).max(0.0);
        }
        for (k, p) in &seen {
            let entry = self.log.entry(k.clone()).or_insert(self.weight * floor);
            *entry += weight * p.max(PROBABILITY_FLOOR).ln();
        }
        for (k, l) in self.log.iter_mut() {
            if !seen.contains_key(k) {
                *l += weight * floor;
            }
        }
        self.weight += weight;
    }

    /// The normalised distribution, best first (ties by key).
    fn distribution(&self) -> Vec<(K, f64)> {
        let m = self.log.values().copied().fold(f64::NEG_INFINITY, f64::max);
        let exps: Vec<(K, f64)> = self
            .log
            .iter()
            .map(|(k, &l)| (k.clone(), (l - m).exp()))
            .collect();
        let z: f64 = exps.iter().map(|e| e.1).sum();
        let mut out: Vec<(K, f64)> = exps.into_iter().map(|(k, e)| (k, e / z)).collect();
        out.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        out
    }
}

fn entropy<'a>(p: impl IntoIterator<Item = &'a f64>) -> f64 {
    p.into_iter()
        .filter(|&&q| q > 0.0)
        .map(|&q| -q * q.ln())
        .sum()
}

/// The views of one object, fused as they arrive.
#[derive(Debug, Clone)]
pub struct ObservationSession {
    policy: ObservePolicy,
    sphere: ViewSphere,
    categories: LogBelief<String>,
    labels: LogBelief<Label>,
    views: usize,
    unknown_views: usize,
    visited: Vec<Viewpoint>,
    view_tops: Vec<String>,
    /// Sum of the per-view category distributions and of their entropies, for the mutual information.
    view_mass: BTreeMap<String, f64>,
    view_entropy: f64,
    novelty: NoveltySums,
}

impl ObservationSession {
    /// A session advising over the ETH-80-like default view sphere.
    pub fn new(policy: ObservePolicy) -> Self {
        Self::with_sphere(policy, ViewSphere::default())
    }

    pub fn with_sphere(policy: ObservePolicy, sphere: ViewSphere) -> Self {
        Self {
            policy,
            sphere,
            categories: LogBelief::default(),
            labels: LogBelief::default(),
            views: 0,
            unknown_views: 0,
            visited: Vec::new(),
            view_tops: Vec::new(),
            view_mass: BTreeMap::new(),
            view_entropy: 0.0,
            novelty: NoveltySums::default(),
        }
    }

    pub fn policy(&self) -> &ObservePolicy {
        &self.policy
    }

    pub fn sphere(&self) -> &ViewSphere {
        &self.sphere
    }

    pub fn views(&self) -> usize {
        self.views
    }

    pub fn visited(&self) -> &[Viewpoint] {
        &self.visited
    }

    /// Fuses one view and reports the belief. A view without any category is counted but adds no evidence.
    pub fn add_view(&mut self, view: ViewEvidence) -> BeliefReport {
        let weight = if view.unknown {
            f64::from(self.policy.unknown_weight)
        } else {
            1.0
        };
        self.views += 1;
        self.unknown_views += usize::from(view.unknown);
        if let Some(n) = view.novelty {
            let sums = &mut self.novelty;
            sums.unknown_score += n.unknown_score;
            sums.new_instance_score += n.new_instance_score;
            sums.unknown_log_odds += log_odds(n.unknown_probability);
            sums.new_instance_log_odds += log_odds(n.new_instance_probability);
            sums.views += 1;
        }
        if let Some(v) = view.viewpoint {
            self.visited.push(v);
        }
        if !view.categories.is_empty() {
            self.categories
                .add(view.categories.iter().map(|(k, p)| (k, *p)), weight);
            let z: f64 = view
                .categories
                .iter()
                .map(|c| f64::from(c.1).max(0.0))
                .sum();
            if z > 0.0 {
                let own: Vec<f64> = view
                    .categories
                    .iter()
                    .map(|c| f64::from(c.1).max(0.0) / z)
                    .collect();
                for ((k, _), q) in view.categories.iter().zip(&own) {
                    *self.view_mass.entry(k.clone()).or_insert(0.0) += q;
                }
                self.view_entropy += entropy(&own);
            }
            let top = view
                .categories
                .iter()
                .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
                .map(|c| c.0.clone())
                .unwrap_or_default();
            self.view_tops.push(top);
        }
        if !view.labels.is_empty() {
            self.labels
                .add(view.labels.iter().map(|(k, p)| (k, *p)), weight);
        }
        self.report()
    }

    /// The belief after the views so far.
    pub fn report(&self) -> BeliefReport {
        let mut cats = self.categories.distribution();
        // Of the categories given that the object is of a learned one (the weighing below scales them all).
        let h = entropy(cats.iter().map(|c| &c.1));
        // Novelty is evidence over views, like log-likelihoods: its mean decides. Each view's probability is
        // logistic in its score with the flag at one half, so under one open-set model the mean log-odds are
        // above 0 exactly where the mean score is above 1.
        let sums = self.novelty;
        let scored = sums.views;
        let mean = |sum: f64| sum / scored.max(1) as f64;
        let unknown_score = (scored > 0).then(|| mean(sums.unknown_score));
        let new_instance_score = (scored > 0).then(|| mean(sums.new_instance_score));
        let p_unknown = (scored > 0).then(|| from_log_odds(mean(sums.unknown_log_odds)));
        let p_new_instance = (scored > 0)
            .then(|| from_log_odds(mean(sums.new_instance_log_odds)).max(p_unknown.unwrap_or(0.0)));
        let unknown = match p_unknown {
            Some(p) => p > 0.5,
            None => 2 * self.unknown_views > self.views,
        };
        let new_instance = unknown || p_new_instance.is_some_and(|p| p > 0.5);
        // The fused categories are those of an object of a learned category; once the belief is that it is of
        // none, they are weighed by the chance that it is one after all, as a single answer's are.
        if let (true, Some(p)) = (unknown, p_unknown) {
            for (_, q) in &mut cats {
                *q *= 1.0 - p;
            }
        }
        let (category, confidence) = cats
            .first()
            .map_or((String::new(), 0.0), |(c, p)| (c.clone(), *p));
        let second = cats.get(1).map_or(0.0, |c| c.1);

        let instance = self
            .labels
            .distribution()
            .into_iter()
            .find(|(l, _)| l.category == category);
        // An instance answer is only as probable as the object being a learned instance at all.
        let known_instance = 1.0 - p_new_instance.unwrap_or(0.0);
        let evidence_views = self.view_tops.len();
        let variation_ratio = if evidence_views == 0 {
            0.0
        } else {
            self.view_tops.iter().filter(|t| **t != category).count() as f64 / evidence_views as f64
        };
        let mutual_information = if evidence_views == 0 {
            0.0
        } else {
            let n = evidence_views as f64;
            let mean: Vec<f64> = self.view_mass.values().map(|m| m / n).collect();
            (entropy(&mean) - self.view_entropy / n).max(0.0)
        };
        let stop_reason = if self.views == 0 {
            None
        } else if confidence >= f64::from(self.policy.confidence_threshold) {
            Some(ObservationStop::Confidence)
        } else if !cats.is_empty() && h <= f64::from(self.policy.entropy_threshold) {
            Some(ObservationStop::Entropy)
        } else if self.views >= self.policy.max_views {
            Some(ObservationStop::MaxViews)
        } else {
            None
        };
        let done = stop_reason.is_some();
        let next_view = if done {
            None
        } else {
            self.sphere.next_view(&self.visited, self.policy.step_rule)
        };
        BeliefReport {
            views: self.views,
            categories: cats
                .iter()
                .take(self.policy.top_k.max(1))
                .map(|(c, p)| (c.clone(), *p as f32))
                .collect(),
            category,
            instance: instance.as_ref().and_then(|(l, _)| l.instance.clone()),
            instance_confidence: instance.map_or(0.0, |(_, p)| (p * known_instance) as f32),
            confidence: confidence as f32,
            entropy: h as f32,
            margin: (confidence - second) as f32,
            variation_ratio: variation_ratio as f32,
            mutual_information: mutual_information as f32,
            unknown,
            unknown_views: self.unknown_views,
            unknown_score: unknown_score.map(|s| s as f32),
            p_unknown: p_unknown.map(|p| p as f32),
            new_instance,
            new_instance_score: new_instance_score.map(|s| s as f32),
            p_new_instance: p_new_instance.map(|p| p as f32),
            done,
            stop_reason,
            next_view,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(cats: &[(&str, f32)], unknown: bool, viewpoint: Option<Viewpoint>) -> ViewEvidence {
        ViewEvidence {
            categories: cats.iter().map(|(c, p)| (c.to_string(), *p)).collect(),
            labels: cats
                .iter()
                .map(|(c, p)| (Label::instance(*c, format!("{c}1")), *p))
                .collect(),
            unknown,
            novelty: None,
            viewpoint,
        }
    }

    #[test]
    fn fused_belief_is_the_normalised_product() {
        let mut s = ObservationSession::new(ObservePolicy {
            confidence_threshold: 1.0,
            entropy_threshold: 0.0,
            ..ObservePolicy::default()
        });
        s.add_view(view(
            &[("cup", 0.6), ("car", 0.3), ("dog", 0.1)],
            false,
            None,
        ));
        let r = s.add_view(view(
            &[("cup", 0.2), ("car", 0.7), ("dog", 0.1)],
            false,
            None,
        ));
        let raw = [0.6 * 0.2, 0.3 * 0.7, 0.1 * 0.1];
        let z: f64 = raw.iter().sum();
        assert_eq!(r.category, "car");
        assert!((f64::from(r.confidence) - raw[1] / z).abs() < 1e-6);
        assert!((f64::from(r.margin) - (raw[1] - raw[0]) / z).abs() < 1e-6);
        assert_eq!(r.instance.as_deref(), Some("car1"));
        let p: Vec<f64> = raw.iter().map(|x| x / z).collect();
        assert!((f64::from(r.entropy) - entropy(&p)).abs() < 1e-5);
        assert_eq!(r.variation_ratio, 0.5);
        assert!(r.mutual_information > 0.0);
        assert!(!r.done);
    }

    #[test]
    fn unknown_views_weigh_less() {
        let policy = ObservePolicy {
            confidence_threshold: 1.0,
            entropy_threshold: 0.0,
            unknown_weight: 0.25,
            ..ObservePolicy::default()
        };
        let mut s = ObservationSession::new(policy);
        s.add_view(view(&[("cup", 0.7), ("car", 0.3)], false, None));
        let r = s.add_view(view(&[("cup", 0.1), ("car", 0.9)], true, None));
        // 0.7·0.1^¼ against 0.3·0.9^¼: the unknown view cannot overturn the known one.
        assert_eq!(r.category, "cup");
        assert_eq!(r.unknown_views, 1);
        assert!(!r.unknown);
        let r = s.add_view(view(&[("cup", 0.5), ("car", 0.5)], true, None));
        assert!(r.unknown);
    }

    /// A view whose novelty comes from one open-set model: probability logistic in the score, one half at 1.
    fn novel_view(
        cats: &[(&str, f32)],
        unknown_score: f64,
        new_instance_score: f64,
    ) -> ViewEvidence {
        let p = |s: f64| 1.0 / (1.0 + (-3.0 * (s - 1.0)).exp());
        ViewEvidence {
            unknown: unknown_score > 1.0,
            novelty: Some(Novelty {
                unknown_score,
                new_instance_score,
                unknown_probability: p(unknown_score),
                new_instance_probability: p(new_instance_score).max(p(unknown_score)),
            }),
            ..view(cats, false, None)
        }
    }

    #[test]
    fn fused_novelty_flags_agree_with_their_pooled_probabilities() {
        let mut s = ObservationSession::new(ObservePolicy {
            confidence_threshold: 1.0,
            entropy_threshold: 0.0,
            unknown_weight: 1.0,
            ..ObservePolicy::default()
        });
        let r = s.add_view(novel_view(&[("cup", 0.9), ("car", 0.1)], 0.2, 1.4));
        assert!(!r.unknown && r.new_instance, "{r:?}");
        assert!(r.p_unknown.unwrap() < 0.5 && r.p_new_instance.unwrap() > 0.5);
        assert!(
            (r.confidence - 0.9).abs() < 1e-6,
            "a known object keeps its confidence"
        );
        // Mean score 1.3 over the two views: unknown, and the pooled log-odds say so too.
        let r = s.add_view(novel_view(&[("cup", 0.8), ("car", 0.2)], 2.4, 2.4));
        assert!((r.unknown_score.unwrap() - 1.3).abs() < 1e-6);
        assert!(r.unknown && r.new_instance, "{r:?}");
        let p = r.p_unknown.unwrap();
        assert!(p > 0.5 && r.p_new_instance.unwrap() >= p, "{r:?}");
        // Known-category probabilities are weighed by the chance that the object is of one after all.
        assert_eq!(r.category, "cup");
        assert!(r.confidence < 0.5, "{r:?}");
        let known = 0.9 * 0.8 / (0.9 * 0.8 + 0.1 * 0.2);
        assert!((f64::from(r.confidence) - known * (1.0 - f64::from(p))).abs() < 1e-5);
        assert!((r.instance_confidence) <= 1.0 - r.p_new_instance.unwrap() + 1e-6);
    }

    #[test]
    fn classes_learnt_mid_session_are_charged_the_floor() {
        let mut s = ObservationSession::new(ObservePolicy::default());
        s.add_view(view(&[("cup", 0.9), ("car", 0.1)], false, None));
        let r = s.add_view(view(
            &[("cup", 0.2), ("car", 0.1), ("pear", 0.7)],
            false,
            None,
        ));
        assert_eq!(r.category, "cup");
        assert_eq!(r.categories.len(), 3);
        assert!(r.categories[2].1 < 1e-20);
    }

    #[test]
    fn stopping_rule() {
        let mut s = ObservationSession::new(ObservePolicy {
            confidence_threshold: 0.95,
            entropy_threshold: 0.0,
            max_views: 3,
            ..ObservePolicy::default()
        });
        let r = s.add_view(view(&[("cup", 0.8), ("car", 0.2)], false, None));
        assert!(!r.done);
        let r = s.add_view(view(&[("cup", 0.8), ("car", 0.2)], false, None));
        // 0.64 / (0.64 + 0.04) ≈ 0.94: not yet.
        assert!(!r.done);
        let r = s.add_view(view(&[("cup", 0.8), ("car", 0.2)], false, None));
        assert_eq!(r.stop_reason, Some(ObservationStop::Confidence));

        let mut s = ObservationSession::new(ObservePolicy {
            confidence_threshold: 1.0,
            entropy_threshold: 0.0,
            max_views: 2,
            ..ObservePolicy::default()
        });
        s.add_view(view(&[("cup", 0.5), ("car", 0.5)], false, None));
        let r = s.add_view(view(&[("cup", 0.5), ("car", 0.5)], false, None));
        assert_eq!(r.stop_reason, Some(ObservationStop::MaxViews));

        let mut s = ObservationSession::new(ObservePolicy {
            confidence_threshold: 1.0,
            entropy_threshold: 0.2,
            ..ObservePolicy::default()
        });
        let r = s.add_view(view(&[("cup", 0.97), ("car", 0.03)], false, None));
        assert_eq!(r.stop_reason, Some(ObservationStop::Entropy));
    }

    #[test]
    fn advice_follows_the_visited_views() {
        let mut s = ObservationSession::new(ObservePolicy {
            confidence_threshold: 1.0,
            entropy_threshold: 0.0,
            max_views: 10,
            step_rule: StepRule::LargeStep,
            ..ObservePolicy::default()
        });
        let r = s.add_view(view(&[("cup", 0.5), ("car", 0.5)], false, None));
        assert_eq!(r.next_view, None);
        let first = Viewpoint::new(0.0, 0.0);
        let r = s.add_view(view(&[("cup", 0.5), ("car", 0.5)], false, Some(first)));
        let next = r.next_view.unwrap();
        assert!(first.angle_to(&next) > 150.0);
        let r = s.add_view(view(&[("cup", 0.5), ("car", 0.5)], false, Some(next)));
        let third = r.next_view.unwrap();
        assert!(first.angle_to(&third) > 45.0 && next.angle_to(&third) > 45.0);
    }

    #[test]
    fn policy_round_trips_and_validates() {
        let p: ObservePolicy = serde_json::from_str(r#"{"max_views": 3}"#).unwrap();
        assert_eq!(p.max_views, 3);
        assert_eq!(
            p.confidence_threshold,
            ObservePolicy::default().confidence_threshold
        );
        assert!(p.validate().is_ok());
        assert!(ObservePolicy {
            max_views: 0,
            ..ObservePolicy::default()
        }
        .validate()
        .is_err());
    }
}
