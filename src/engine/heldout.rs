//! The held-out model ([`crate::openset`]) as part of the learned state.
//!
//! The single learner thread keeps it, on a schedule of the learned state ([`HeldOutModel`]), before it
//! acknowledges a batch, fitting on a deterministic sample of the stored views: the model is a function of
//! what was learned, never of when anybody asked. So an answer computed after an acknowledged learn already
//! reflects it, the same crop asked twice with nothing learned in between gets the same answer, and a restart
//! (which replays the journal into the same network), a second server fed the same batches, or a fleet
//! replica applying the writer's batches all arrive at the same model.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

use parking_lot::{Mutex, RwLock};
use serde::{Deserialize, Serialize};

use super::served::ServedLearner;
use crate::error::Result;
use crate::openset::{OpenSetConfig, OpenSetModel};
use crate::store::learner::LearnerStore;
use lore_learner::{HeldOutSet, Label};

/// Labels whose views are corrected against the covariance per held-out view: enough for every score and
/// probability an answer uses, few enough to stay cheap.
const CANDIDATE_LABELS: usize = 16;
/// Views fitted on at most; labels keep fewer each beyond it.
const MAX_VIEWS: usize = 8192;

/// A fitted model and what it was fitted on.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Fitted {
    pub model: OpenSetModel,
    /// Knowledge generation of the batch after which it was fitted (see
    /// [`LearnerStore::knowledge_generation`]).
    pub generation: u64,
    /// Stored views it was fitted on.
    pub views: usize,
    pub seconds: f64,
    /// How often each label's held-out views were put in the right category.
    pub per_label: BTreeMap<Label, HeldOutAccuracy>,
}

impl Fitted {
    /// The answer for a query vector on `network` (the network this model was fitted on), `None` while the
    /// network knows nothing. `category_temperature` is an operator's fitted temperature, which wins.
    pub fn answer(
        &self,
        network: &impl ServedLearner,
        query: &[f32],
        category_temperature: Option<f32>,
    ) -> Result<Option<crate::openset::Answer>> {
        if network.node_count() == 0 {
            return Ok(None);
        }
        // The background costs a pass over every node row: only for a model that uses it.
        let (hits, background) = if self.model.background.is_some() {
            network.label_hits_with_background(query)
        } else {
            network.label_hits(query).map(|hits| (hits, None))
        }
        .map_err(crate::error::Error::from)?;
        let nearest = hits
            .iter()
            .min_by(|a, b| a.distance.total_cmp(&b.distance))
            .map(|h| (h.distance, h.node));
        // The learner's own novelty test, asked only while the held-out model has no threshold.
        let fallback = || match nearest {
            Some((d, node)) => {
                let t = network.similarity_threshold(node);
                if t > 0.0 {
                    d / t
                } else {
                    f32::INFINITY
                }
            }
            None => f32::INFINITY,
        };
        let distances: Vec<(Label, f32)> =
            hits.iter().map(|h| (h.label.clone(), h.distance)).collect();
        Ok(self
            .model
            .answer(&distances, background, fallback, category_temperature))
    }
}

/// Leave-one-view-out accuracy of one label: each of its sampled stored views scored with the view's own share
/// taken out of the network, counted right when the nearest label is of the view's category.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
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
            if let Some(view) = store.view_record(id)? {
                self.views.insert(id, (view.label, view.features));
            }
        }
        Ok(())
    }
}

/// What the fit reads besides the network: the settings and the view store.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenSetSettings {
    pub config: OpenSetConfig,
    /// Stored views sampled per label (at most [`MAX_VIEWS`] in all).
    pub views_per_label: usize,
}

/// A fit as persisted: the model with what it was fitted on, and the state of the network that schedules
/// the next one.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PersistedFit<'a> {
    fitted: std::borrow::Cow<'a, Fitted>,
    schedule: Schedule,
    /// The settings it was fitted with: other settings at the next start call for a refit.
    config: OpenSetConfig,
    views_per_label: usize,
}

/// What decides when the model is refitted, read from the network after a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
struct Schedule {
    /// Refreshes of the whitened metric so far: a refresh rescales every distance, so the model is refitted
    /// after each (they come each time the inputs grow by a quarter).
    metric_refreshes: u64,
    /// Labels the network had; a quarter more (or any fewer, after a forget) also asks for a refit, which
    /// keeps new labels' scales coming once the metric is frozen.
    labels: usize,
}

impl Schedule {
    fn of(network: &impl ServedLearner) -> Self {
        let stats = network.stats();
        Self {
            metric_refreshes: stats.metric_refreshes,
            labels: stats.classes.len(),
        }
    }

    /// Whether a network in state `now` needs a model newer than one fitted at `self`.
    fn refit_due(&self, now: &Schedule) -> bool {
        now.metric_refreshes != self.metric_refreshes
            || now.labels < self.labels
            || now.labels * 4 >= self.labels * 5 + 4
    }
}

/// The model every answer uses, with the knowledge generation answers name.
#[derive(Clone)]
struct Published {
    fitted: Arc<Fitted>,
    generation: u64,
}

/// The open-set model of the knowledge, kept by the learner thread.
///
/// A full fit scores every sampled view without itself and without its instance: about 0.5 ms a view, far
/// more than a learning step, so refitting after every batch would multiply what learning costs. The model
/// is refitted instead on a schedule that depends on the learned state alone ([`Schedule`]): after each
/// refresh of the whitened metric (which rescales every distance the model was fitted on) and when the
/// label set grows by a quarter or shrinks. Between refits the model's thresholds, scales and temperatures
/// stay those of the last fit while the network's distances take in every batch at once; labels newer than
/// the fit take the pooled scales. A fit is persisted before the batch that caused it is acknowledged, so a
/// restart, which replays the journal into the same network, resumes with the same model, and a replica,
/// which applies the writer's batches, refits at the same points (a bundle carries the model).
pub struct HeldOutModel {
    published: RwLock<Published>,
    /// Only the learner thread fits; `None` for a learner that answers no query.
    fitter: Mutex<Option<Fitter>>,
}

struct Fitter {
    store: LearnerStore,
    settings: OpenSetSettings,
    sample: Sample,
    schedule: Schedule,
}

impl Fitter {
    fn fit(&mut self, network: &impl ServedLearner, generation: u64) -> Result<Fitted> {
        let started = Instant::now();
        self.sample
            .refresh(&self.store, self.settings.views_per_label)?;
        let mut by_label: BTreeMap<&Label, Vec<(&[f32], &Label)>> = BTreeMap::new();
        for (label, vector) in self.sample.views.values() {
            by_label
                .entry(label)
                .or_default()
                .push((vector.as_slice(), label));
        }
        let mut set = HeldOutSet::default();
        let background = self
            .settings
            .config
            .background
            .then(|| network.background_row())
            .flatten();
        for views in by_label.values() {
            // A view of another dimension (a store rebuilt for another model) cannot be scored; skip it.
            let Ok(part) = network.held_out(views, CANDIDATE_LABELS, background.as_deref()) else {
                continue;
            };
            if set.labels.is_empty() {
                set.labels = part.labels;
            }
            set.samples.extend(part.samples);
        }
        let model = OpenSetModel::fit(&set, &self.settings.config);
        Ok(Fitted {
            model,
            generation,
            views: set.samples.len(),
            seconds: started.elapsed().as_secs_f64(),
            per_label: accuracy_by_label(&set),
        })
    }

    /// Fits and persists; the schedule moves on only once the fit is durable.
    fn fit_and_keep(&mut self, network: &impl ServedLearner, generation: u64) -> Result<Fitted> {
        let fitted = self.fit(network, generation)?;
        let schedule = Schedule::of(network);
        let persisted = PersistedFit {
            fitted: std::borrow::Cow::Borrowed(&fitted),
            schedule,
            config: self.settings.config.clone(),
            views_per_label: self.settings.views_per_label,
        };
        self.store
            .set_open_set(&crate::store::views::encode(&persisted)?)?;
        self.schedule = schedule;
        Ok(fitted)
    }
}

impl HeldOutModel {
    /// The model for the network as recovered: the persisted one when the network is where it was fitted
    /// (nothing learned since has called for a refit), else a fit now.
    pub fn fitted(
        store: LearnerStore,
        settings: OpenSetSettings,
        network: &impl ServedLearner,
        generation: u64,
    ) -> Result<Self> {
        let now = Schedule::of(network);
        let stored = match store.open_set()? {
            Some(bytes) => match crate::store::views::decode::<PersistedFit<'static>>(&bytes) {
                Ok(p) => Some(p),
                Err(e) => {
                    tracing::warn!(error = %e, "the stored open-set model cannot be read; refitting");
                    None
                }
            },
            None => None,
        };
        let stored = stored.filter(|p| {
            !p.schedule.refit_due(&now)
                && p.config == settings.config
                && p.views_per_label == settings.views_per_label
        });
        let mut fitter = Fitter {
            store,
            settings,
            sample: Sample::default(),
            schedule: now,
        };
        let fitted = match stored {
            Some(p) => {
                fitter.schedule = p.schedule;
                p.fitted.into_owned()
            }
            None => {
                let f = fitter.fit_and_keep(network, generation)?;
                tracing::info!(
                    views = f.views,
                    seconds = f.seconds,
                    generation,
                    "held-out model fitted"
                );
                f
            }
        };
        Ok(Self {
            published: RwLock::new(Published {
                fitted: Arc::new(fitted),
                generation,
            }),
            fitter: Mutex::new(Some(fitter)),
        })
    }

    /// A model that is never fitted (a learner opened for a rebuild, which answers no query): the fallback
    /// temperature and the learner's own novelty test.
    pub fn unfitted(config: &OpenSetConfig, generation: u64) -> Self {
        Self {
            published: RwLock::new(Published {
                fitted: Arc::new(Fitted {
                    model: OpenSetModel::empty(config),
                    generation,
                    views: 0,
                    seconds: 0.0,
                    per_label: BTreeMap::new(),
                }),
                generation,
            }),
            fitter: Mutex::new(None),
        }
    }

    /// After a batch that made `generation`: refits on `network` if the schedule asks for it, then publishes
    /// the model with the generation. Called by the learner thread, the only writer, before it acknowledges
    /// the batch. A failed fit keeps the previous model (and retries at the next batch).
    pub(super) fn after_batch(&self, network: &impl ServedLearner, generation: u64) {
        let mut guard = self.fitter.lock();
        let mut fitted = self.published.read().fitted.clone();
        if let Some(fitter) = guard.as_mut() {
            if fitter.schedule.refit_due(&Schedule::of(network)) {
                match fitter.fit_and_keep(network, generation) {
                    Ok(f) => {
                        tracing::debug!(
                            views = f.views,
                            seconds = f.seconds,
                            generation,
                            "held-out model refitted"
                        );
                        fitted = Arc::new(f);
                    }
                    Err(e) => tracing::warn!(error = %e, "cannot refit the held-out model"),
                }
            }
        }
        *self.published.write() = Published { fitted, generation };
    }

    /// The model answers use now and the knowledge generation it stands for.
    pub fn current(&self) -> (Arc<Fitted>, u64) {
        let p = self.published.read();
        (p.fitted.clone(), p.generation)
    }
}

#[cfg(test)]
mod tests {
    use super::Schedule;

    fn at(metric_refreshes: u64, labels: usize) -> Schedule {
        Schedule {
            metric_refreshes,
            labels,
        }
    }

    /// Refits follow the learned state: a metric refresh, a quarter more labels, or fewer labels.
    #[test]
    fn refits_follow_refreshes_and_label_growth() {
        let fitted = at(3, 8);
        assert!(!fitted.refit_due(&at(3, 8)));
        assert!(!fitted.refit_due(&at(3, 10)), "fewer than a quarter more");
        assert!(fitted.refit_due(&at(3, 11)));
        assert!(fitted.refit_due(&at(4, 8)), "the metric was refreshed");
        assert!(fitted.refit_due(&at(3, 7)), "a label was forgotten");
        assert!(at(0, 0).refit_due(&at(0, 1)), "the first label");
    }
}
