//! The held-out model ([`crate::openset`]) kept up to date as the network grows.
//!
//! A background thread refits it once the learner has been quiet for a moment after a change (after the idle
//! metric refresh, which would otherwise invalidate a fit at once), from a deterministic sample of the stored
//! views: the same store always gives the same model, so answers after a restart equal those before it. Each
//! label's views are scored under a short read lock of their own, so learning never waits long; a change
//! between two labels abandons the fit, which starts again once the learner is quiet.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use parking_lot::{Mutex, RwLock};
use serde::Serialize;

use crate::error::Result;
use crate::openset::{OpenSetConfig, OpenSetModel};
use crate::soinn::{HeldOutSet, Label, Soinn};
use crate::store::learner::LearnerStore;

/// Labels whose views are corrected against the covariance per held-out view: enough for every score and
/// probability an answer uses, few enough to stay cheap.
const CANDIDATE_LABELS: usize = 16;
/// Views fitted on at most; labels keep fewer each beyond it.
const MAX_VIEWS: usize = 8192;
/// How often the thread looks for a change.
const POLL: Duration = Duration::from_millis(100);

/// A fitted model and what it was fitted on.
#[derive(Debug, Clone, Serialize)]
pub struct Fitted {
    pub model: OpenSetModel,
    /// Learner generation the model describes.
    pub generation: u64,
    /// Stored views it was fitted on.
    pub views: usize,
    pub seconds: f64,
    /// How often each label's held-out views were put in the right category.
    pub per_label: BTreeMap<Label, HeldOutAccuracy>,
}

/// Leave-one-view-out accuracy of one label: each of its sampled stored views scored with the view's own share
/// taken out of the network, counted right when the nearest label is of the view's category.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, utoipa::ToSchema)]
pub struct HeldOutAccuracy {
    pub samples: u64,
    pub correct: u64,
}

fn accuracy_by_label(set: &HeldOutSet) -> BTreeMap<Label, HeldOutAccuracy> {
    let mut out: BTreeMap<Label, HeldOutAccuracy> = BTreeMap::new();
    for sample in &set.samples {
        let Some(distances) = &sample.without_view else {
            continue;
        };
        let nearest = distances
            .iter()
            .enumerate()
            .filter(|(_, d)| d.is_finite())
            .min_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i);
        let Some(own) = set.labels.get(sample.label) else {
            continue;
        };
        let entry = out.entry(own.clone()).or_default();
        entry.samples += 1;
        if nearest.and_then(|i| set.labels.get(i)).map(|l| &l.category) == Some(&own.category) {
            entry.correct += 1;
        }
    }
    out
}

/// Shared between the engine and the refitting thread.
pub struct HeldOutModel {
    fitted: RwLock<Arc<Fitted>>,
    stop: AtomicBool,
    worker: Mutex<Option<std::thread::JoinHandle<()>>>,
}

/// What a fit reads: the network, its generation counter and the view store.
#[derive(Clone)]
pub struct Sources {
    pub network: Arc<RwLock<Soinn>>,
    pub generation: Arc<AtomicU64>,
    pub store: LearnerStore,
    pub config: OpenSetConfig,
    pub views_per_label: usize,
}

/// The views a fit uses, kept between fits so that only new ones are read from the store.
#[derive(Default)]
struct Sample {
    views: BTreeMap<u64, (Label, Vec<f32>)>,
}

/// A stable pseudo-random rank of a view id, so each label's sample is the same whatever the order of
/// arrival, and changes little as views come and go.
fn rank(id: u64) -> u64 {
    let mut x = id.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

impl Sample {
    /// Brings the sample up to date with the store: up to `per_label` views of every label, the
    /// lowest-ranked ones.
    fn refresh(&mut self, store: &LearnerStore, per_label: usize) -> Result<()> {
        let metas = store.view_metas()?;
        let labels = metas
            .iter()
            .map(|(_, m)| &m.label)
            .collect::<std::collections::BTreeSet<_>>()
            .len()
            .max(1);
        let per_label = per_label.min((MAX_VIEWS / labels).max(2));
        let mut by_label: BTreeMap<&Label, Vec<(u64, u64)>> = BTreeMap::new();
        for (id, meta) in &metas {
            by_label
                .entry(&meta.label)
                .or_default()
                .push((rank(*id), *id));
        }
        let mut wanted = std::collections::BTreeSet::new();
        for ids in by_label.values_mut() {
            ids.sort_unstable();
            wanted.extend(ids.iter().take(per_label).map(|&(_, id)| id));
        }
        self.views.retain(|id, _| wanted.contains(id));
        for id in wanted {
            if self.views.contains_key(&id) {
                continue;
            }
            if let Some(view) = store.view(id)? {
                self.views.insert(id, (view.label, view.features));
            }
        }
        Ok(())
    }
}

impl Sources {
    /// One fit; `None` when the network changed while it ran.
    fn fit(&self, sample: &mut Sample) -> Result<Option<Fitted>> {
        let started = Instant::now();
        let generation = self.generation.load(Ordering::Acquire);
        sample.refresh(&self.store, self.views_per_label)?;
        let mut by_label: BTreeMap<&Label, Vec<(&[f32], &Label)>> = BTreeMap::new();
        for (label, vector) in sample.views.values() {
            by_label
                .entry(label)
                .or_default()
                .push((vector.as_slice(), label));
        }
        let mut set = HeldOutSet::default();
        for views in by_label.values() {
            let network = self.network.read();
            if self.generation.load(Ordering::Acquire) != generation {
                return Ok(None);
            }
            // A view of another dimension (a store rebuilt for another model) cannot be scored; skip it.
            let Ok(part) = network.held_out(views, CANDIDATE_LABELS) else {
                continue;
            };
            drop(network);
            if set.labels.is_empty() {
                set.labels = part.labels;
            }
            set.samples.extend(part.samples);
        }
        let model = OpenSetModel::fit(&set, &self.config);
        Ok(Some(Fitted {
            model,
            generation,
            views: set.samples.len(),
            seconds: started.elapsed().as_secs_f64(),
            per_label: accuracy_by_label(&set),
        }))
    }
}

impl HeldOutModel {
    /// Fits once now (so the first answers are already calibrated) and starts the refitting thread, which
    /// waits for `quiet` without changes before each fit.
    pub fn start(sources: Sources, quiet: Duration) -> Result<Arc<Self>> {
        let mut sample = Sample::default();
        let first = loop {
            if let Some(f) = sources.fit(&mut sample)? {
                break f;
            }
        };
        tracing::info!(
            views = first.views,
            seconds = first.seconds,
            "held-out model fitted"
        );
        let this = Arc::new(Self {
            fitted: RwLock::new(Arc::new(first)),
            stop: AtomicBool::new(false),
            worker: Mutex::new(None),
        });
        let keeper = this.clone();
        let worker = std::thread::Builder::new()
            .name("lore-held-out".into())
            // Not in the background like the learner: until a refit catches up with a metric refresh, answers
            // compare new distances with old thresholds, so the refit is part of answering correctly.
            .spawn(move || keeper.run(sources, sample, quiet))
            .map_err(|e| {
                crate::error::Error::Internal(format!("cannot start the held-out thread: {e}"))
            })?;
        *this.worker.lock() = Some(worker);
        Ok(this)
    }

    fn run(&self, sources: Sources, mut sample: Sample, quiet: Duration) {
        let mut seen = sources.generation.load(Ordering::Acquire);
        let mut changed_at = Instant::now();
        while !self.stop.load(Ordering::Acquire) {
            std::thread::sleep(POLL);
            let now = sources.generation.load(Ordering::Acquire);
            if now != seen {
                seen = now;
                changed_at = Instant::now();
                continue;
            }
            if now == self.fitted.read().generation || changed_at.elapsed() < quiet {
                continue;
            }
            match sources.fit(&mut sample) {
                Ok(Some(fitted)) => {
                    tracing::debug!(
                        views = fitted.views,
                        seconds = fitted.seconds,
                        generation = fitted.generation,
                        "held-out model refitted"
                    );
                    *self.fitted.write() = Arc::new(fitted);
                }
                Ok(None) => {}
                Err(e) => {
                    tracing::warn!(error = %e, "cannot refit the held-out model");
                    changed_at = Instant::now();
                }
            }
        }
    }

    pub fn current(&self) -> Arc<Fitted> {
        self.fitted.read().clone()
    }

    pub fn shutdown(&self) {
        self.stop.store(true, Ordering::Release);
        if let Some(worker) = self.worker.lock().take() {
            let _ = worker.join();
        }
    }
}
