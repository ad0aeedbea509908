//! The evaluation protocols of the RGB-D Object Dataset literature, run on cached features for
//! every learner behind [`crate::baselines::OnlineClassifier`].
//!
//! Teaching order is always one object instance at a time, its views shuffled, instances in a
//! random order; with several passes an instance's views are shown again (reshuffled) before the
//! next instance arrives. Every learner of a run sees the same split and the same order.

use std::collections::{BTreeMap, BTreeSet};
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::cache::ViewFeatures;
use super::dataset::{subsample, View};
use super::split::{teaching_order, InstanceGroups};
use crate::baselines::{
    LabelLevel, LogisticRegression, NearestClassMean, NearestNeighbour, OnlineClassifier,
    SoinnLearner, StreamingLda,
};
use lore_calibration::DistanceSample;
use lore_features::{fuse, l2_normalise, Fusion};
use lore_learner::{Label, SoinnConfig};

/// How views are split into training and test sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SplitKind {
    /// Category recognition, one random instance per category held out.
    Loo,
    /// Category recognition, 60 % of every instance's views for training, 40 % for testing.
    Percent,
    /// Instance recognition, the middle camera height held out.
    Lso,
    /// Category recognition on a held-out-instance split, tested after each new category on every
    /// category learned so far.
    Incremental,
}

impl SplitKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Loo => "loo",
            Self::Percent => "percent",
            Self::Lso => "lso",
            Self::Incremental => "incremental",
        }
    }
}

/// A split with its subsampling and number of passes, spelt `<split>[-ss][-<n>it]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub struct Protocol {
    pub split: SplitKind,
    pub subsampled: bool,
    pub passes: usize,
}

impl Protocol {
    pub fn name(&self) -> String {
        let mut s = self.split.name().to_string();
        if self.subsampled {
            s.push_str("-ss");
        }
        if self.passes > 1 {
            s.push_str(&format!("-{}it", self.passes));
        }
        s
    }
}

impl FromStr for Protocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let mut parts = s.split('-');
        let split = match parts.next() {
            Some("loo") => SplitKind::Loo,
            Some("percent") => SplitKind::Percent,
            Some("lso") => SplitKind::Lso,
            Some("incremental") => SplitKind::Incremental,
            _ => return Err(format!("unknown protocol {s:?} (loo, percent, lso, incremental, with optional -ss and -<n>it)")),
        };
        let mut p = Protocol {
            split,
            subsampled: false,
            passes: 1,
        };
        for part in parts {
            if part == "ss" {
                p.subsampled = true;
            } else if let Some(n) = part.strip_suffix("it").and_then(|n| n.parse().ok()) {
                if n == 0 {
                    return Err("passes must be at least 1".into());
                }
                p.passes = n;
            } else {
                return Err(format!("unknown protocol modifier {part:?} in {s:?}"));
            }
        }
        Ok(p)
    }
}

/// The protocols of Part & Lemon's (2017) section IV, in table order; the incremental curve on the
/// subsampled views as in its Fig. 4.
pub const DEFAULT_PROTOCOLS: [&str; 9] = [
    "loo",
    "loo-ss",
    "loo-ss-4it",
    "percent",
    "percent-ss",
    "lso",
    "lso-ss",
    "lso-ss-4it",
    "incremental-ss",
];

/// Which vector a view is represented by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Modality {
    Rgb,
    /// Features of the surface-normals image.
    Depth,
    /// RGB-D, element-wise mean of the normalised modality vectors.
    Average,
    /// RGB-D, the normalised modality vectors side by side.
    Concat,
}

impl Modality {
    pub fn name(self) -> &'static str {
        match self {
            Self::Rgb => "rgb",
            Self::Depth => "depth",
            Self::Average => "average",
            Self::Concat => "concat",
        }
    }

    pub fn needs_depth(self) -> bool {
        self != Self::Rgb
    }
}

/// Row-major unit vectors of one modality for every view.
pub struct Vectors {
    pub dim: usize,
    pub data: Vec<f32>,
}

impl Vectors {
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }
}

/// Builds the vectors of `modality`; every view must have normals for the depth modalities.
pub fn vectors(features: &[ViewFeatures], modality: Modality) -> anyhow::Result<Vectors> {
    let first = features.first().context("no views")?;
    let d = first.rgb.len();
    let dim = if modality == Modality::Concat {
        2 * d
    } else {
        d
    };
    let mut data = Vec::with_capacity(features.len() * dim);
    for f in features {
        let normals = f.normals.as_deref();
        if modality.needs_depth() && normals.is_none() {
            bail!("modality {} needs depth on every view", modality.name());
        }
        match modality {
            Modality::Rgb => data.extend(fuse(&f.rgb, None, Fusion::Average)),
            Modality::Depth => {
                let mut v = normals.map(<[f32]>::to_vec).unwrap_or_default();
                l2_normalise(&mut v);
                data.extend(v);
            }
            Modality::Average => data.extend(fuse(&f.rgb, normals, Fusion::Average)),
            Modality::Concat => data.extend(fuse(&f.rgb, normals, Fusion::Concat)),
        }
    }
    Ok(Vectors { dim, data })
}

/// The learners compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum LearnerKind {
    /// lore's supervised LB-SOINN with the service's configuration.
    LbSoinn,
    /// Streaming LDA.
    Slda,
    /// Nearest class mean.
    Ncm,
    /// 1-NN over every training view.
    #[value(name = "1nn")]
    #[serde(rename = "1nn")]
    OneNn,
    /// Offline multinomial logistic regression (the upper bound).
    Logreg,
}

impl LearnerKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::LbSoinn => "lb-soinn",
            Self::Slda => "slda",
            Self::Ncm => "ncm",
            Self::OneNn => "1nn",
            Self::Logreg => "logreg",
        }
    }

    pub const ALL: [LearnerKind; 5] = [
        Self::LbSoinn,
        Self::Slda,
        Self::Ncm,
        Self::OneNn,
        Self::Logreg,
    ];
}

/// Parameters of the learners.
#[derive(Debug, Clone)]
pub struct LearnerParams {
    pub soinn: SoinnConfig,
    /// Neighbours voting in the SOINN's classification.
    pub soinn_k: usize,
    pub slda_shrinkage: f64,
}

fn make_learner(
    kind: LearnerKind,
    dim: usize,
    p: &LearnerParams,
) -> anyhow::Result<Box<dyn OnlineClassifier>> {
    Ok(match kind {
        LearnerKind::LbSoinn => Box::new(SoinnLearner::new(
            dim,
            p.soinn.clone(),
            LabelLevel::Category,
            p.soinn_k,
        )?),
        LearnerKind::Slda => Box::new(StreamingLda::new(dim, p.slda_shrinkage)),
        LearnerKind::Ncm => Box::new(NearestClassMean::new(dim)),
        LearnerKind::OneNn => Box::new(NearestNeighbour::new(dim)),
        LearnerKind::Logreg => Box::new(LogisticRegression::new(dim)),
    })
}

/// One run's split: the teaching stream and the test points.
#[derive(Debug, Clone)]
pub struct Plan {
    /// View indices in teaching order, passes included.
    pub train: Vec<usize>,
    /// After `train[..end]` is learned, test on these views.
    pub checkpoints: Vec<(usize, Vec<usize>)>,
    /// Classes the learners are taught (categories, or instances for `lso`).
    pub instance_level: bool,
}

/// Why a protocol does not apply to a dataset, or `None` when it does.
pub fn not_applicable(split: SplitKind, views: &[View], pool: &[usize]) -> Option<String> {
    let mut by_cat: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for &i in pool {
        by_cat
            .entry(&views[i].category)
            .or_default()
            .insert(&views[i].instance);
    }
    match split {
        SplitKind::Loo | SplitKind::Incremental => {
            if let Some((c, _)) = by_cat.iter().find(|(_, s)| s.len() < 2) {
                return Some(format!("category {c} has a single instance"));
            }
            if split == SplitKind::Incremental && by_cat.len() < 2 {
                return Some("fewer than two categories".into());
            }
            None
        }
        SplitKind::Percent => None,
        SplitKind::Lso => {
            let seqs = sequences(views, pool);
            if seqs.len() < 3 {
                Some("views carry fewer than three recording sequences".into())
            } else {
                None
            }
        }
    }
}

fn sequences(views: &[View], pool: &[usize]) -> Vec<String> {
    let mut s: Vec<String> = pool
        .iter()
        .filter_map(|&i| views[i].sequence.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    s.sort_by_key(|x| (x.parse::<u64>().unwrap_or(u64::MAX), x.clone()));
    s
}

/// Held-out sequence of `lso`: the middle camera height.
pub fn held_out_sequence(views: &[View], pool: &[usize]) -> Option<String> {
    let s = sequences(views, pool);
    s.get(s.len() / 2).cloned()
}

fn groups<'a>(views: &'a [View], pool: &[usize]) -> InstanceGroups<'a> {
    InstanceGroups::new(
        pool.iter()
            .map(|&i| (i, views[i].category.as_str(), views[i].instance.as_str())),
    )
}

impl Plan {
    /// A plan tested once, after the whole stream.
    fn single(train: Vec<usize>, test: Vec<usize>, instance_level: bool) -> Self {
        let end = train.len();
        Plan {
            train,
            checkpoints: vec![(end, test)],
            instance_level,
        }
    }
}

/// The split of run `seed`.
pub fn plan(
    protocol: Protocol,
    views: &[View],
    all: &[usize],
    subsample_step: usize,
    seed: u64,
) -> anyhow::Result<Plan> {
    let pool = if protocol.subsampled {
        subsample(all, views, subsample_step)
    } else {
        all.to_vec()
    };
    if let Some(why) = not_applicable(protocol.split, views, &pool) {
        bail!("protocol {} does not apply: {why}", protocol.name());
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let groups = groups(views, &pool);
    let passes = protocol.passes;
    let mut train = Vec::new();
    let mut test = Vec::new();
    match protocol.split {
        SplitKind::Loo => {
            let mut taught = Vec::new();
            for drawn in groups.draw(1, &mut rng) {
                test.extend(drawn.drawn[0].1);
                taught.extend(drawn.rows_except(1));
            }
            train = teaching_order(taught, passes, &mut rng);
            Ok(Plan::single(train, test, false))
        }
        SplitKind::Incremental => {
            // Categories arrive one at a time; each one's held-out instance joins the test set with it.
            let mut categories: Vec<&str> = groups.instance_counts().map(|(c, _)| c).collect();
            categories.shuffle(&mut rng);
            let mut checkpoints = Vec::new();
            for category in categories {
                let drawn = groups.draw_category(category, 1, &mut rng);
                test.extend(drawn.drawn[0].1);
                train.extend(teaching_order(drawn.rows_except(1), passes, &mut rng));
                checkpoints.push((train.len(), test.clone()));
            }
            Ok(Plan {
                train,
                checkpoints,
                instance_level: false,
            })
        }
        SplitKind::Percent => {
            let mut taught = Vec::new();
            for (_, _, rows) in groups.instances() {
                let mut rows = rows.to_vec();
                rows.shuffle(&mut rng);
                let n_train = ((rows.len() as f64) * 0.6).round() as usize;
                let n_train = n_train.clamp(1, rows.len());
                test.extend(&rows[n_train..]);
                rows.truncate(n_train);
                taught.push(rows);
            }
            train = teaching_order(taught, passes, &mut rng);
            Ok(Plan::single(train, test, false))
        }
        SplitKind::Lso => {
            let held = held_out_sequence(views, &pool).context("no sequences")?;
            let mut taught = Vec::new();
            for (_, _, rows) in groups.instances() {
                let (t, l): (Vec<usize>, Vec<usize>) = rows
                    .iter()
                    .partition(|&&i| views[i].sequence.as_deref() == Some(held.as_str()));
                test.extend(t);
                if !l.is_empty() {
                    taught.push(l);
                }
            }
            train = teaching_order(taught, passes, &mut rng);
            Ok(Plan::single(train, test, true))
        }
    }
}

/// Measurements of one learner in one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunMeasure {
    pub seed: u64,
    /// Accuracy at each checkpoint (one for every protocol but `incremental`).
    pub accuracy: Vec<f64>,
    pub train_views: usize,
    pub test_views: usize,
    pub stored_vectors: usize,
    pub memory_bytes: usize,
    /// Wall time of the whole teaching stream plus the final fit, in seconds.
    pub learn_seconds: f64,
    /// Mean wall time of one prediction, in milliseconds.
    pub predict_ms: f64,
    /// With calibration, the class distances of every view tested after the whole stream.
    #[serde(skip)]
    pub distances: Vec<DistanceSample>,
}

fn class_of(v: &View, instance_level: bool) -> String {
    if instance_level {
        format!("{}/{}", v.category, v.instance)
    } else {
        v.category.clone()
    }
}

/// The class distances of `x` as a calibration sample: which classes share `truth`'s category.
fn distance_sample(
    learner: &dyn OnlineClassifier,
    x: &[f32],
    truth: &str,
) -> anyhow::Result<Option<DistanceSample>> {
    let Some(d) = learner.class_distances(x) else {
        return Ok(None);
    };
    let (classes, distances): (Vec<String>, Vec<f32>) = d?.into_iter().unzip();
    Ok(Some(DistanceSample {
        distances,
        correct: classes.iter().map(|c| c == truth).collect(),
    }))
}

fn labels_of(plan: &Plan, views: &[View], rows: &[usize]) -> Vec<Label> {
    rows.iter()
        .map(|&i| {
            let v = &views[i];
            if plan.instance_level {
                Label::category(class_of(v, true))
            } else {
                Label::instance(v.category.clone(), v.instance.clone())
            }
        })
        .collect()
}

/// Runs one learner through one plan; with `calibrate`, keeps the class distances of the views
/// tested after the whole stream (for learners that score by distance).
pub fn run_learner(
    kind: LearnerKind,
    params: &LearnerParams,
    plan: &Plan,
    views: &[View],
    vectors: &Vectors,
    seed: u64,
    calibrate: bool,
) -> anyhow::Result<RunMeasure> {
    let mut learner = make_learner(kind, vectors.dim, params)?;
    let labels = labels_of(plan, views, &plan.train);
    let mut learn_seconds = 0.0;
    let mut predict_seconds = 0.0;
    let mut predictions = 0usize;
    let mut accuracy = Vec::new();
    let mut at = 0usize;
    let mut last_test = 0usize;
    for (end, test) in &plan.checkpoints {
        let t = Instant::now();
        for (&i, label) in plan.train[at..*end].iter().zip(&labels[at..*end]) {
            learner
                .learn(vectors.row(i), label)
                .with_context(|| format!("{} learning", kind.name()))?;
        }
        learner.finish()?;
        learn_seconds += t.elapsed().as_secs_f64();
        at = *end;
        let t = Instant::now();
        let mut correct = 0usize;
        for &i in test {
            if learner.predict(vectors.row(i))? == class_of(&views[i], plan.instance_level) {
                correct += 1;
            }
        }
        predict_seconds += t.elapsed().as_secs_f64();
        predictions += test.len();
        accuracy.push(correct as f64 / test.len().max(1) as f64);
        last_test = test.len();
    }
    let mut distances = Vec::new();
    if let (true, Some((_, test))) = (calibrate, plan.checkpoints.last()) {
        for &i in test {
            let truth = class_of(&views[i], plan.instance_level);
            distances.extend(distance_sample(learner.as_ref(), vectors.row(i), &truth)?);
        }
    }
    Ok(RunMeasure {
        seed,
        accuracy,
        train_views: plan.train.len(),
        test_views: last_test,
        stored_vectors: learner.stored_vectors(),
        memory_bytes: learner.memory_bytes(),
        learn_seconds,
        predict_ms: predict_seconds * 1000.0 / predictions.max(1) as f64,
        distances,
    })
}

/// The nested split the temperature of run `seed` is fitted on: one taught instance per category
/// (among categories with at least two) is held out of `plan.train`. Returns the remaining stream
/// (order kept) and the held-out views; `None` when no category has two taught instances.
pub fn calibration_split(
    plan: &Plan,
    views: &[View],
    seed: u64,
) -> Option<(Vec<usize>, Vec<usize>)> {
    let mut unique = plan.train.clone();
    unique.sort_unstable();
    unique.dedup();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut held = Vec::new();
    let groups = groups(views, &unique);
    let categories: Vec<&str> = groups
        .instance_counts()
        .filter(|(_, n)| *n >= 2)
        .map(|(c, _)| c)
        .collect();
    for category in categories {
        held.extend(groups.draw_category(category, 1, &mut rng).drawn[0].1);
    }
    if held.is_empty() {
        return None;
    }
    let is_held: BTreeSet<usize> = held.iter().copied().collect();
    let taught = plan
        .train
        .iter()
        .copied()
        .filter(|i| !is_held.contains(i))
        .collect();
    Some((taught, held))
}

/// Held-out samples for the temperature of one LB-SOINN run: a network configured and taught like
/// the evaluated one, but without the instances [`calibration_split`] holds out, scores those.
pub fn temperature_samples(
    params: &LearnerParams,
    plan: &Plan,
    views: &[View],
    vectors: &Vectors,
    seed: u64,
) -> anyhow::Result<Vec<DistanceSample>> {
    let Some((taught, held)) = calibration_split(plan, views, seed) else {
        return Ok(Vec::new());
    };
    let mut learner = make_learner(LearnerKind::LbSoinn, vectors.dim, params)?;
    for (&i, label) in taught.iter().zip(labels_of(plan, views, &taught)) {
        learner.learn(vectors.row(i), &label)?;
    }
    learner.finish()?;
    let mut samples = Vec::new();
    for &i in &held {
        let truth = class_of(&views[i], plan.instance_level);
        samples.extend(distance_sample(learner.as_ref(), vectors.row(i), &truth)?);
    }
    Ok(samples)
}

/// Every run of one protocol × modality × learner.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    pub protocol: String,
    pub modality: Modality,
    pub learner: LearnerKind,
    pub runs: Vec<RunMeasure>,
}

/// What one worker task runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Job {
    /// A learner through a plan.
    Learner(LearnerKind),
    /// The held-out samples of LB-SOINN's temperature ([`temperature_samples`]).
    Temperature,
}

/// One independent unit of an evaluation: a job on one run's plan and one modality's vectors.
#[derive(Clone, Copy)]
pub struct Task<'a> {
    pub job: Job,
    pub plan: &'a Plan,
    pub vectors: &'a Vectors,
    pub seed: u64,
    /// Keep the final test views' class distances ([`run_learner`]).
    pub calibrate: bool,
}

/// What a task produced, with its wall time.
pub enum Outcome {
    Run(RunMeasure),
    Temperature(Vec<DistanceSample>),
}

impl Task<'_> {
    /// Rough relative cost, so that the longest tasks start first.
    fn cost(&self) -> f64 {
        let per_view = match self.job {
            Job::Learner(LearnerKind::LbSoinn) | Job::Temperature => 4.0,
            Job::Learner(LearnerKind::Slda) => 1.0,
            Job::Learner(LearnerKind::Logreg) | Job::Learner(LearnerKind::OneNn) => 0.5,
            Job::Learner(LearnerKind::Ncm) => 0.01,
        };
        per_view * self.plan.train.len() as f64 * self.plan.checkpoints.len() as f64
    }

    fn run(&self, params: &LearnerParams, views: &[View]) -> anyhow::Result<(Outcome, f64)> {
        let t = Instant::now();
        let out = match self.job {
            Job::Learner(kind) => Outcome::Run(run_learner(
                kind,
                params,
                self.plan,
                views,
                self.vectors,
                self.seed,
                self.calibrate,
            )?),
            Job::Temperature => Outcome::Temperature(temperature_samples(
                params,
                self.plan,
                views,
                self.vectors,
                self.seed,
            )?),
        };
        Ok((out, t.elapsed().as_secs_f64()))
    }
}

/// Runs `tasks` on `jobs` threads, the costliest first, and returns their outcomes (with wall
/// times) in task order: every task is deterministic, so results do not depend on `jobs`. After a
/// failure no new task starts and the first error in task order is returned. `progress` is called
/// with the number of finished tasks.
pub fn run_tasks(
    tasks: &[Task],
    views: &[View],
    params: &LearnerParams,
    jobs: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> anyhow::Result<Vec<(Outcome, f64)>> {
    let mut order: Vec<usize> = (0..tasks.len()).collect();
    order.sort_by(|&a, &b| tasks[b].cost().total_cmp(&tasks[a].cost()));
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let mut slots: Vec<Option<anyhow::Result<(Outcome, f64)>>> = Vec::new();
    slots.resize_with(tasks.len(), || None);
    let slots = Mutex::new(slots);
    std::thread::scope(|s| {
        for _ in 0..jobs.clamp(1, tasks.len().max(1)) {
            s.spawn(|| {
                while !failed.load(Ordering::Relaxed) {
                    let Some(&t) = order.get(next.fetch_add(1, Ordering::Relaxed)) else {
                        break;
                    };
                    let r = tasks[t].run(params, views);
                    failed.fetch_or(r.is_err(), Ordering::Relaxed);
                    if let Ok(mut g) = slots.lock() {
                        g[t] = Some(r);
                    }
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1);
                }
            });
        }
    });
    let slots = slots
        .into_inner()
        .map_err(|_| anyhow::anyhow!("an evaluation thread panicked"))?;
    let mut out = Vec::with_capacity(tasks.len());
    for (t, r) in slots.into_iter().enumerate() {
        match r {
            Some(r) => out.push(r?),
            None if failed.load(Ordering::Relaxed) => continue,
            None => bail!("task {t} did not run"),
        }
    }
    if out.len() < tasks.len() {
        bail!("an evaluation task failed");
    }
    Ok(out)
}

/// The tasks of one protocol: every modality × learner × run, in that order (see [`collect_cells`]).
pub fn protocol_tasks<'a>(
    plans: &'a [Plan],
    seeds: &[u64],
    modalities: &[(Modality, &'a Vectors)],
    learners: &[LearnerKind],
    calibrate: bool,
) -> Vec<Task<'a>> {
    let mut tasks = Vec::new();
    for &(_, vectors) in modalities {
        for &l in learners {
            for (plan, &seed) in plans.iter().zip(seeds) {
                tasks.push(Task {
                    job: Job::Learner(l),
                    plan,
                    vectors,
                    seed,
                    calibrate: calibrate && l == LearnerKind::LbSoinn,
                });
            }
        }
    }
    tasks
}

/// Groups one protocol's run measurements (in [`protocol_tasks`] order) into cells.
pub fn collect_cells(
    protocol: Protocol,
    modalities: &[Modality],
    learners: &[LearnerKind],
    runs_per_cell: usize,
    runs: impl IntoIterator<Item = RunMeasure>,
) -> Vec<Cell> {
    let mut runs = runs.into_iter();
    let mut cells = Vec::new();
    for &modality in modalities {
        for &learner in learners {
            cells.push(Cell {
                protocol: protocol.name(),
                modality,
                learner,
                runs: runs.by_ref().take(runs_per_cell).collect(),
            });
        }
    }
    cells
}

#[cfg(test)]
mod tests {
    use super::*;

    fn toy() -> Vec<View> {
        let mut v = Vec::new();
        for c in ["a", "b"] {
            for i in 0..3 {
                for seq in ["1", "2", "4"] {
                    for f in 0..10u64 {
                        v.push(View {
                            category: c.into(),
                            instance: format!("{c}{i}"),
                            sequence: Some(seq.into()),
                            frame: f,
                            rgb: format!("{c}{i}_{seq}_{f}").into(),
                            mask: None,
                            depth: None,
                        });
                    }
                }
            }
        }
        v
    }

    #[test]
    fn protocol_names_round_trip() {
        for name in DEFAULT_PROTOCOLS {
            assert_eq!(name.parse::<Protocol>().unwrap().name(), name);
        }
        assert!("loo-xx".parse::<Protocol>().is_err());
    }

    #[test]
    fn splits_are_disjoint_and_ordered_by_instance() {
        let views = toy();
        let all: Vec<usize> = (0..views.len()).collect();
        let p = plan("loo-ss-4it".parse().unwrap(), &views, &all, 5, 3).unwrap();
        let test: BTreeSet<usize> = p.checkpoints[0].1.iter().copied().collect();
        assert!(p.train.iter().all(|i| !test.contains(i)));
        // 2 categories × 2 taught instances × 3 sequences × 2 subsampled frames × 4 passes.
        assert_eq!(p.train.len(), 2 * 2 * 3 * 2 * 4);
        // Instances arrive one at a time.
        let mut seen = Vec::new();
        for &i in &p.train {
            if seen.last() != Some(&views[i].instance) {
                assert!(!seen.contains(&views[i].instance));
                seen.push(views[i].instance.clone());
            }
        }
        let l = plan("lso".parse().unwrap(), &views, &all, 5, 0).unwrap();
        assert!(l.instance_level);
        assert!(l.checkpoints[0]
            .1
            .iter()
            .all(|&i| views[i].sequence.as_deref() == Some("2")));
        assert!(l
            .train
            .iter()
            .all(|&i| views[i].sequence.as_deref() != Some("2")));
        let inc = plan("incremental".parse().unwrap(), &views, &all, 5, 0).unwrap();
        assert_eq!(inc.checkpoints.len(), 2);
        assert!(inc.checkpoints[0].1.len() < inc.checkpoints[1].1.len());
        let pc = plan("percent".parse().unwrap(), &views, &all, 5, 0).unwrap();
        assert_eq!(pc.train.len() + pc.checkpoints[0].1.len(), views.len());
    }
}
