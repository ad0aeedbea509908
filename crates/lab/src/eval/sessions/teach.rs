//! The held-out-instance teaching protocol on a multi-view data set such as
//! ETH-80, offline (in-process, on cached features): per run one random
//! instance of every category is held out, the others (or some of them) are
//! taught through one session each, offered their views one at a time in
//! random order until the session says to stop (or all at once, as a robot
//! that captures everything first would), and the held-out views are
//! classified at the end. The online figure comes from `lore-lab eval --robot`,
//! which makes the same calls through the running server.

use std::time::Instant;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::eval::split::InstanceGroups;
use lore::teach::{TeachError, TeachPolicy, TeachSession, TeachingStop};
use lore_calibration::stats::mean_std;
use lore_learner::{Label, Soinn, SoinnConfig};

/// Feature rows with their (category, instance).
#[derive(Debug, Clone, Copy)]
pub struct LabelledViews<'a> {
    pub dim: usize,
    /// Row-major, `labels.len() × dim`.
    pub features: &'a [f32],
    pub labels: &'a [(String, String)],
}

impl LabelledViews<'_> {
    fn row(&self, i: usize) -> &[f32] {
        &self.features[i * self.dim..(i + 1) * self.dim]
    }
}

/// How each training instance is taught.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Teacher {
    /// Learn every view (shuffled within the instance): the reference.
    AllViews,
    /// Learn a random subset of this many views per instance.
    RandomSubset(usize),
    /// One session per instance, committed before the next one starts.
    Session(TeachPolicy),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeachProtocolConfig {
    pub seeds: Vec<u64>,
    pub soinn: SoinnConfig,
    /// Neighbours for classifying held-out views, as the engine classifies.
    pub k: usize,
    /// Size of each session's interference probe, drawn from the views stored
    /// for other categories so far.
    pub probe_size: usize,
    /// Instances taught per category (the others are unused); `None` teaches
    /// every instance but the held-out one.
    pub taught_per_category: Option<usize>,
    /// Offer each instance's views in one batch instead of one at a time.
    pub all_at_once: bool,
}

impl Default for TeachProtocolConfig {
    fn default() -> Self {
        Self {
            seeds: (0..10).collect(),
            soinn: SoinnConfig::default(),
            k: 3,
            probe_size: 50,
            taught_per_category: None,
            all_at_once: false,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunOutcome {
    pub seed: u64,
    /// Category accuracy over the held-out instances' views.
    pub accuracy: f64,
    /// Stored views over views shown.
    pub stored_fraction: f64,
    /// Captured (offered before the session said stop) views over views shown.
    pub captured_fraction: f64,
    /// Mean probe accuracy lost per session (positive is damage).
    pub interference: f64,
    /// Mean wall time of a session from first step to stop.
    pub session_ms: f64,
    /// Sessions that stored no view.
    pub empty_sessions: usize,
    /// Why the sessions stopped.
    pub stops: StopCounts,
    pub sessions: usize,
    pub nodes: usize,
}

#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StopCounts {
    pub plateau: usize,
    pub max_views: usize,
    /// The instance's views ran out while the session still asked for more.
    pub exhausted: usize,
}

impl StopCounts {
    fn count(&mut self, reason: Option<TeachingStop>) {
        match reason {
            Some(TeachingStop::Plateau) => self.plateau += 1,
            Some(TeachingStop::MaxViews) => self.max_views += 1,
            None => self.exhausted += 1,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProtocolOutcome {
    pub runs: Vec<RunOutcome>,
    pub accuracy_mean: f64,
    pub accuracy_std: f64,
    pub stored_fraction: f64,
    pub captured_fraction: f64,
    pub interference: f64,
    pub session_ms: f64,
}

/// Runs the protocol for every seed of `cfg`.
pub fn eth80_teach_protocol(
    data: LabelledViews<'_>,
    teacher: &Teacher,
    cfg: &TeachProtocolConfig,
) -> Result<ProtocolOutcome, TeachError> {
    if data.dim == 0 || data.features.len() != data.labels.len() * data.dim {
        return Err(TeachError::InvalidProtocol(
            "features do not match labels × dim".into(),
        ));
    }
    let runs = cfg
        .seeds
        .iter()
        .map(|&seed| run(data, teacher, cfg, seed))
        .collect::<Result<Vec<_>, _>>()?;
    let pick = |f: fn(&RunOutcome) -> f64| runs.iter().map(f).collect::<Vec<f64>>();
    let (accuracy_mean, accuracy_std) = mean_std(&pick(|r| r.accuracy));
    Ok(ProtocolOutcome {
        accuracy_mean,
        accuracy_std,
        stored_fraction: mean_std(&pick(|r| r.stored_fraction)).0,
        captured_fraction: mean_std(&pick(|r| r.captured_fraction)).0,
        interference: mean_std(&pick(|r| r.interference)).0,
        session_ms: mean_std(&pick(|r| r.session_ms)).0,
        runs,
    })
}

fn run(
    data: LabelledViews<'_>,
    teacher: &Teacher,
    cfg: &TeachProtocolConfig,
    seed: u64,
) -> Result<RunOutcome, TeachError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let groups = InstanceGroups::new(
        data.labels
            .iter()
            .enumerate()
            .map(|(i, (c, inst))| (i, c.as_str(), inst.as_str())),
    );
    let mut held_out: Vec<(&str, Vec<usize>)> = Vec::new();
    let mut train: Vec<(&str, &str, Vec<usize>)> = Vec::new();
    // Per category, its instances in a random order: the first held out, the next ones taught.
    let taught = cfg.taught_per_category.unwrap_or(usize::MAX);
    for drawn in groups.shuffle(&mut rng) {
        let Some(&(_, held)) = drawn.drawn.first() else {
            continue;
        };
        held_out.push((drawn.category, held.to_vec()));
        let chosen: Vec<&str> = drawn.drawn[1..]
            .iter()
            .take(taught)
            .map(|(n, _)| *n)
            .collect();
        train.extend(
            drawn
                .all
                .iter()
                .filter(|(n, _)| chosen.contains(n))
                .map(|&(inst, rows)| (drawn.category, inst, rows.to_vec())),
        );
    }
    train.shuffle(&mut rng);

    let mut net = Soinn::new(data.dim, cfg.soinn.clone())?;
    // Stored views so far, for interference probes.
    let mut stored: Vec<(usize, Label)> = Vec::new();
    let (mut shown, mut captured, mut interference, mut session_ms) =
        (0usize, 0usize, Vec::new(), Vec::new());
    let mut empty_sessions = 0;
    let mut stops = StopCounts::default();
    for (ordinal, (c, inst, rows)) in train.iter_mut().enumerate() {
        rows.shuffle(&mut rng);
        shown += rows.len();
        let label = Label::instance(*c, *inst);
        let keep: Vec<usize> = match teacher {
            Teacher::AllViews => rows.clone(),
            Teacher::RandomSubset(n) => rows.iter().copied().take(*n).collect(),
            Teacher::Session(policy) => {
                let session_seed = seed.wrapping_mul(1_000_003).wrapping_add(ordinal as u64);
                let mut session = TeachSession::new(label.clone(), policy.clone(), session_seed)?;
                let mut others: Vec<&(usize, Label)> =
                    stored.iter().filter(|(_, l)| l.category != *c).collect();
                others.shuffle(&mut rng);
                let probe = others
                    .into_iter()
                    .take(cfg.probe_size)
                    .map(|(i, l)| (data.row(*i).to_vec(), l.clone()))
                    .collect();
                let start = Instant::now();
                session.set_probe(probe)?;
                if cfg.all_at_once {
                    let all = rows.iter().map(|&i| (data.row(i).to_vec(), None)).collect();
                    session.offer(all, &net)?;
                } else {
                    for &i in rows.iter() {
                        session.offer(vec![(data.row(i).to_vec(), None)], &net)?;
                        if !session.capture_more() {
                            break;
                        }
                    }
                }
                captured += session.captured();
                session_ms.push(start.elapsed().as_secs_f64() * 1e3);
                stops.count(session.stop_reason());
                if let Some(i) = session.report().interference {
                    interference.push(f64::from(i));
                }
                let selected = session.selected().to_vec();
                let plan = session.commit()?;
                plan.apply(&mut net)?;
                selected.into_iter().map(|k| rows[k]).collect()
            }
        };
        if !matches!(teacher, Teacher::Session(_)) {
            captured += rows.len();
            for &i in &keep {
                net.learn(data.row(i), &label)?;
            }
        }
        if keep.is_empty() {
            empty_sessions += 1;
        }
        stored.extend(keep.into_iter().map(|i| (i, label.clone())));
    }

    let (mut correct, mut total) = (0usize, 0usize);
    for (c, rows) in &held_out {
        for &i in rows {
            total += 1;
            if net.classify(data.row(i), cfg.k)?.category == *c {
                correct += 1;
            }
        }
    }
    // A run whose sessions all stopped before learning anything has no interference to average: 0, not NaN.
    let mean = |v: &[f64]| if v.is_empty() { 0.0 } else { mean_std(v).0 };
    Ok(RunOutcome {
        seed,
        accuracy: correct as f64 / total.max(1) as f64,
        stored_fraction: stored.len() as f64 / shown.max(1) as f64,
        captured_fraction: captured as f64 / shown.max(1) as f64,
        interference: mean(&interference),
        session_ms: mean(&session_ms),
        empty_sessions,
        stops,
        sessions: train.len(),
        nodes: net.node_count(),
    })
}
