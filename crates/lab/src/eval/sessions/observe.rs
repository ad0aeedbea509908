//! The multi-view protocol on a feature cache with held-out instances: the measurement behind the view
//! policy, the temperature and the stopping-rule defaults.
//!
//! Each run holds out one random instance per category and teaches a fresh learner every view of the
//! others (instance by instance, views shuffled). A second learner, taught without one further instance per
//! category, supplies the held-out evidence the temperature is fitted on, so the held-out instances never
//! influence their own calibration. Sessions then start from every view of every held-out instance and
//! follow each view policy; the fused category is scored after each view.

use crate::eval::split::{teaching_order, InstanceGroups};
use lore::observe::{
    ObservationSession, ObservationStop, ObservePolicy, StepRule, ViewEvidence, ViewSphere,
    Viewpoint,
};
use lore_calibration::{
    fit_temperature, reliability, softmax_distances, DistanceSample, Reliability,
};
use lore_learner::{Label, Soinn, SoinnConfig, SoinnError};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One row of the feature matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewRow {
    pub category: String,
    pub instance: String,
    pub viewpoint: Viewpoint,
}

/// How a session chooses its next view.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewPolicy {
    /// The unvisited view farthest from all visited ones.
    LargeStep,
    /// The unvisited view farthest from all visited ones and their opposite-side mirrors.
    LargeStepMirrored,
    /// A uniformly random unvisited view.
    Random,
    /// A uniformly random view, possibly one already seen.
    RandomWithRevisits,
    /// The unvisited view nearest the last one.
    SmallStep,
}

impl ViewPolicy {
    pub const ALL: [ViewPolicy; 5] = [
        ViewPolicy::LargeStep,
        ViewPolicy::LargeStepMirrored,
        ViewPolicy::Random,
        ViewPolicy::RandomWithRevisits,
        ViewPolicy::SmallStep,
    ];
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserveProtocolConfig {
    pub seeds: Vec<u64>,
    pub soinn: SoinnConfig,
    /// Fused accuracy is reported after these numbers of views.
    pub steps: Vec<usize>,
    /// Weights of unknown views to compare (mirrored large steps, fixed budget).
    pub unknown_weights: Vec<f32>,
    /// Stopping rules to trade off, each following its own step rule's advice.
    pub stopping: Vec<ObservePolicy>,
    /// The temperature "before" fitting, the service's default.
    pub initial_temperature: f32,
    /// `k` passed to `classify` for the unknown verdict.
    pub classify_k: usize,
}

impl Default for ObserveProtocolConfig {
    fn default() -> Self {
        let stop = |confidence: f32, entropy: f32, step_rule: StepRule| ObservePolicy {
            confidence_threshold: confidence,
            entropy_threshold: entropy,
            max_views: 5,
            step_rule,
            ..ObservePolicy::default()
        };
        let mut stopping = Vec::new();
        for rule in [StepRule::LargeStep, StepRule::LargeStepMirrored] {
            for (confidence, entropy) in [
                (0.9, 0.0),
                (0.95, 0.0),
                (0.99, 0.0),
                (0.999, 0.0),
                (0.9999, 0.0),
                (1.0, 0.1),
                (1.0, 0.01),
            ] {
                stopping.push(stop(confidence, entropy, rule));
            }
        }
        stopping.push(ObservePolicy::default());
        Self {
            seeds: (0..10).collect(),
            soinn: SoinnConfig::default(),
            steps: vec![1, 2, 3, 5],
            unknown_weights: vec![1.0, 0.5, 0.25],
            stopping,
            initial_temperature: 1.0,
            classify_k: 3,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyAccuracy {
    pub policy: ViewPolicy,
    /// (views, fused category accuracy), one per configured step.
    pub accuracy: Vec<(usize, f64)>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnknownWeightAccuracy {
    pub unknown_weight: f32,
    pub accuracy: Vec<(usize, f64)>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoppingPoint {
    pub policy: ObservePolicy,
    pub mean_views: f64,
    pub accuracy: f64,
    /// Fraction of sessions that ended by the view limit rather than by the belief.
    pub hit_max_views: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionCalibration {
    pub temperature: f32,
    /// Single held-out views.
    pub single_view: Reliability,
    /// Fused beliefs after three mirrored large-step views.
    pub fused_three_views: Reliability,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProtocolReport {
    pub runs: usize,
    pub sessions_per_policy: usize,
    /// Fitted temperature of each run.
    pub temperatures: Vec<f32>,
    /// Fraction of held-out views the learner called unknown.
    pub unknown_rate: f64,
    pub policies: Vec<PolicyAccuracy>,
    /// Accuracy of fusing every view of the instance.
    pub all_views_accuracy: f64,
    pub unknown_weights: Vec<UnknownWeightAccuracy>,
    pub before: SessionCalibration,
    pub after: SessionCalibration,
    pub stopping: Vec<StoppingPoint>,
}

#[derive(Debug, thiserror::Error)]
pub enum ObserveProtocolError {
    #[error("{rows} rows but {values} feature values for dimension {dim}")]
    Shape {
        rows: usize,
        values: usize,
        dim: usize,
    },
    #[error("category {0} needs at least three instances (held out, calibration, taught)")]
    TooFewInstances(String),
    #[error("no seeds or no steps configured")]
    Empty,
    #[error(transparent)]
    Learner(#[from] SoinnError),
}

/// What the learner says about one held-out view, at any temperature.
struct Scored {
    labels: Vec<Label>,
    distances: Vec<f32>,
    unknown: bool,
}

impl Scored {
    fn evidence(&self, temperature: f32, viewpoint: Viewpoint) -> ViewEvidence {
        let p = softmax_distances(&self.distances, temperature);
        let mut cats: BTreeMap<String, f32> = BTreeMap::new();
        for (l, q) in self.labels.iter().zip(&p) {
            *cats.entry(l.category.clone()).or_insert(0.0) += q;
        }
        ViewEvidence {
            categories: cats.into_iter().collect(),
            labels: self.labels.iter().cloned().zip(p).collect(),
            unknown: self.unknown,
            novelty: None,
            viewpoint: Some(viewpoint),
        }
    }
}

#[derive(Default)]
struct Predictions {
    confidence: Vec<f32>,
    correct: Vec<bool>,
}

impl Predictions {
    fn push(&mut self, confidence: f32, correct: bool) {
        self.confidence.push(confidence);
        self.correct.push(correct);
    }

    fn reliability(&self) -> Reliability {
        reliability(&self.confidence, &self.correct, 10)
    }
}

/// Top-category predictions at one temperature, single views and fused.
#[derive(Default)]
struct Confidences {
    single: Predictions,
    fused: Predictions,
}

/// The held-out views of one instance, indexed like the view sphere's candidates.
struct HeldOutInstance {
    category: String,
    views: Vec<Scored>,
}

/// Category-level samples for the views `held_out` selects, scored by a learner (built with `config`)
/// taught every other view in the given order.
fn held_out_samples(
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

fn teach(
    features: &[f32],
    labels: &[Label],
    dim: usize,
    config: &SoinnConfig,
    order: &[usize],
) -> Result<Soinn, SoinnError> {
    let mut net = Soinn::new(dim, config.clone())?;
    for &i in order {
        net.learn(&features[i * dim..(i + 1) * dim], &labels[i])?;
    }
    Ok(net)
}

fn score(net: &Soinn, x: &[f32], k: usize) -> Result<Scored, SoinnError> {
    let (labels, distances) = net.class_distances(x)?.into_iter().unzip();
    Ok(Scored {
        labels,
        distances,
        unknown: net.classify(x, k)?.unknown,
    })
}

/// The view sequence a policy takes from `start`, `len` views long.
fn sequence(
    policy: ViewPolicy,
    sphere: &ViewSphere,
    start: usize,
    len: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<usize> {
    let n = sphere.candidates.len();
    let mut seq = vec![start];
    match policy {
        ViewPolicy::LargeStep | ViewPolicy::LargeStepMirrored | ViewPolicy::SmallStep => {
            let rule = match policy {
                ViewPolicy::LargeStep => StepRule::LargeStep,
                ViewPolicy::LargeStepMirrored => StepRule::LargeStepMirrored,
                _ => StepRule::SmallStep,
            };
            let mut visited = vec![sphere.candidates[start]];
            while seq.len() < len {
                let Some(i) = sphere.next_index(&visited, rule) else {
                    break;
                };
                seq.push(i);
                visited.push(sphere.candidates[i]);
            }
        }
        ViewPolicy::Random => {
            let mut rest: Vec<usize> = (0..n).filter(|&i| i != start).collect();
            rest.shuffle(rng);
            seq.extend(rest.into_iter().take(len.saturating_sub(1)));
        }
        ViewPolicy::RandomWithRevisits => {
            while seq.len() < len {
                seq.push(rng.random_range(0..n));
            }
        }
    }
    seq
}

/// Fused category correctness after each view of `seq`.
fn fused_correct(
    held: &HeldOutInstance,
    sphere: &ViewSphere,
    seq: &[usize],
    temperature: f32,
    policy: &ObservePolicy,
) -> Vec<(bool, f32)> {
    let mut session = ObservationSession::with_sphere(policy.clone(), sphere.clone());
    seq.iter()
        .map(|&i| {
            let r = session.add_view(held.views[i].evidence(temperature, sphere.candidates[i]));
            (r.category == held.category, r.confidence)
        })
        .collect()
}

/// Runs the protocol. `rows[i]` describes row `i` of the row-major `features` (`rows.len() × dim`).
pub fn run_protocol(
    features: &[f32],
    rows: &[ViewRow],
    dim: usize,
    config: &ObserveProtocolConfig,
) -> Result<ProtocolReport, ObserveProtocolError> {
    if dim == 0 || features.len() != rows.len() * dim {
        return Err(ObserveProtocolError::Shape {
            rows: rows.len(),
            values: features.len(),
            dim,
        });
    }
    if config.seeds.is_empty() || config.steps.is_empty() {
        return Err(ObserveProtocolError::Empty);
    }
    let max_steps = config.steps.iter().copied().max().unwrap_or(1);
    let groups = InstanceGroups::new(
        rows.iter()
            .enumerate()
            .map(|(i, r)| (i, r.category.as_str(), r.instance.as_str())),
    );
    if let Some((cat, _)) = groups.instance_counts().find(|(_, n)| *n < 3) {
        return Err(ObserveProtocolError::TooFewInstances(cat.to_string()));
    }
    // The sphere is the union of the cache's directions, so sessions step exactly between stored views.
    let mut directions: Vec<Viewpoint> = Vec::new();
    for r in rows {
        if !directions.contains(&r.viewpoint) {
            directions.push(r.viewpoint);
        }
    }
    let sphere = ViewSphere::new(directions);
    let labels: Vec<Label> = rows
        .iter()
        .map(|r| Label::instance(r.category.clone(), r.instance.clone()))
        .collect();
    let slot = |v: &Viewpoint| sphere.candidates.iter().position(|c| c == v);

    let fixed = |unknown_weight: f32| ObservePolicy {
        confidence_threshold: 1.0,
        entropy_threshold: 0.0,
        max_views: usize::MAX,
        unknown_weight,
        ..ObservePolicy::default()
    };
    let default_weight = ObservePolicy::default().unknown_weight;

    let mut temperatures = Vec::new();
    let mut right: BTreeMap<ViewPolicy, Vec<usize>> = BTreeMap::new();
    let mut weight_right: Vec<Vec<usize>> =
        vec![vec![0; config.steps.len()]; config.unknown_weights.len()];
    let mut stop_views = vec![0usize; config.stopping.len()];
    let mut stop_right = vec![0usize; config.stopping.len()];
    let mut stop_max = vec![0usize; config.stopping.len()];
    let mut all_right = 0usize;
    let mut instances = 0usize;
    let mut sessions = 0usize;
    let (mut views_scored, mut views_unknown) = (0usize, 0usize);
    let mut calib: [Confidences; 2] = Default::default();

    for &seed in &config.seeds {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Per category: the first drawn instance is tested, the second taught but held out of the
        // temperature's evidence, the rest taught.
        let mut test: Vec<(String, Vec<usize>)> = Vec::new();
        let mut calibration_instances: Vec<(&str, Option<&str>)> = Vec::new();
        let mut taught: Vec<Vec<usize>> = Vec::new();
        for drawn in groups.draw(2, &mut rng) {
            test.push((drawn.category.to_string(), drawn.drawn[0].1.to_vec()));
            calibration_instances.push((drawn.category, Some(drawn.drawn[1].0)));
            taught.extend(drawn.rows_except(1));
        }
        let order = teaching_order(taught, 1, &mut rng);

        let teaching: Vec<(&[f32], &Label)> = order
            .iter()
            .map(|&i| (&features[i * dim..(i + 1) * dim], &labels[i]))
            .collect();
        let samples = held_out_samples(dim, &config.soinn, &teaching, |l| {
            calibration_instances.contains(&(l.category.as_str(), l.instance.as_deref()))
        })?;
        let temperature = fit_temperature(&samples);
        temperatures.push(temperature);

        let net = teach(features, &labels, dim, &config.soinn, &order)?;
        let mut held = Vec::new();
        for (cat, views) in &test {
            let mut scored: Vec<Option<Scored>> =
                (0..sphere.candidates.len()).map(|_| None).collect();
            for &i in views {
                let s = score(&net, &features[i * dim..(i + 1) * dim], config.classify_k)?;
                views_scored += 1;
                views_unknown += usize::from(s.unknown);
                if let Some(k) = slot(&rows[i].viewpoint) {
                    scored[k] = Some(s);
                }
            }
            // Sessions need every direction; an instance with a missing view is scored on single views only.
            if let Some(views) = scored.into_iter().collect::<Option<Vec<Scored>>>() {
                held.push(HeldOutInstance {
                    category: cat.clone(),
                    views,
                });
            }
        }

        for h in &held {
            instances += 1;
            let every: Vec<usize> = (0..sphere.candidates.len()).collect();
            all_right += usize::from(
                fused_correct(h, &sphere, &every, temperature, &fixed(default_weight))
                    .last()
                    .is_some_and(|r| r.0),
            );
            for start in 0..sphere.candidates.len() {
                sessions += 1;
                for (c, t) in [config.initial_temperature, temperature]
                    .into_iter()
                    .enumerate()
                {
                    let s = &h.views[start];
                    let p = s.evidence(t, sphere.candidates[start]);
                    let (top, conf) = p
                        .categories
                        .iter()
                        .max_by(|a, b| a.1.total_cmp(&b.1))
                        .map_or((String::new(), 0.0), |(k, q)| (k.clone(), *q));
                    calib[c].single.push(conf, top == h.category);
                    let seq = sequence(ViewPolicy::LargeStepMirrored, &sphere, start, 3, &mut rng);
                    if let Some(&(ok, conf)) =
                        fused_correct(h, &sphere, &seq, t, &fixed(default_weight)).get(2)
                    {
                        calib[c].fused.push(conf, ok);
                    }
                }
                for policy in ViewPolicy::ALL {
                    let seq = sequence(policy, &sphere, start, max_steps, &mut rng);
                    let fused =
                        fused_correct(h, &sphere, &seq, temperature, &fixed(default_weight));
                    let counts = right
                        .entry(policy)
                        .or_insert_with(|| vec![0; config.steps.len()]);
                    for (j, &k) in config.steps.iter().enumerate() {
                        counts[j] += usize::from(fused.get(k - 1).is_some_and(|r| r.0));
                    }
                }
                let seq = sequence(
                    ViewPolicy::LargeStepMirrored,
                    &sphere,
                    start,
                    max_steps,
                    &mut rng,
                );
                for (w, &weight) in config.unknown_weights.iter().enumerate() {
                    let fused = fused_correct(h, &sphere, &seq, temperature, &fixed(weight));
                    for (j, &k) in config.steps.iter().enumerate() {
                        weight_right[w][j] += usize::from(fused.get(k - 1).is_some_and(|r| r.0));
                    }
                }
                for (p, policy) in config.stopping.iter().enumerate() {
                    let mut session =
                        ObservationSession::with_sphere(policy.clone(), sphere.clone());
                    let mut next = Some(start);
                    let mut last = None;
                    while let Some(i) = next {
                        let r = session
                            .add_view(h.views[i].evidence(temperature, sphere.candidates[i]));
                        next = r.next_view.as_ref().and_then(slot);
                        let finished = r.done || next.is_none();
                        last = Some(r);
                        if finished {
                            break;
                        }
                    }
                    if let Some(r) = last {
                        stop_views[p] += r.views;
                        stop_right[p] += usize::from(r.category == h.category);
                        stop_max[p] +=
                            usize::from(r.stop_reason == Some(ObservationStop::MaxViews));
                    }
                }
            }
        }
    }

    let n = sessions.max(1) as f64;
    let accuracy = |counts: &[usize]| -> Vec<(usize, f64)> {
        config
            .steps
            .iter()
            .zip(counts)
            .map(|(&k, &c)| (k, c as f64 / n))
            .collect()
    };
    let calibration = |c: usize, temperature: f32| SessionCalibration {
        temperature,
        single_view: calib[c].single.reliability(),
        fused_three_views: calib[c].fused.reliability(),
    };
    let mean_t = temperatures.iter().sum::<f32>() / temperatures.len().max(1) as f32;
    Ok(ProtocolReport {
        runs: config.seeds.len(),
        sessions_per_policy: sessions,
        unknown_rate: views_unknown as f64 / views_scored.max(1) as f64,
        policies: right
            .iter()
            .map(|(&policy, counts)| PolicyAccuracy {
                policy,
                accuracy: accuracy(counts),
            })
            .collect(),
        all_views_accuracy: all_right as f64 / instances.max(1) as f64,
        unknown_weights: config
            .unknown_weights
            .iter()
            .zip(&weight_right)
            .map(|(&unknown_weight, counts)| UnknownWeightAccuracy {
                unknown_weight,
                accuracy: accuracy(counts),
            })
            .collect(),
        before: calibration(0, config.initial_temperature),
        after: calibration(1, mean_t),
        stopping: config
            .stopping
            .iter()
            .enumerate()
            .map(|(p, policy)| StoppingPoint {
                policy: policy.clone(),
                mean_views: stop_views[p] as f64 / n,
                accuracy: stop_right[p] as f64 / n,
                hit_max_views: stop_max[p] as f64 / n,
            })
            .collect(),
        temperatures,
    })
}
