//! Teaching sessions as the service runs them. The robot posts captured views one at a time (perceived once,
//! kept with the session); each is tested and trained on (`teach::TeachSession::offer`) before the upload is
//! answered, so the answer says what to do next (`capture_more`, `next_view`) and the robot's loop is one
//! request per view. Commit learns the selected views into the live network through the single writer and
//! keeps them, and only them, in the view store; abort or expiry leaves no trace.
//!
//! With augmentation on (Finn, Fu & Siranart), commit also learns seeded copies of each kept view under
//! other lighting and on other backgrounds, right after the view's first learning. The copies are made at
//! commit, not during the session: the session's margins decide what to keep and when to stop, and copies
//! of views already selected would only widen those margins without showing anything the robot saw.
//! Copies are journaled as vectors (so a restart replays them exactly) but never stored; the stored view
//! records the options and seed, from which `lore rebuild` regenerates them.

use std::sync::Arc;

use parking_lot::Mutex;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::Serialize;
use tokio::sync::watch;

use super::learner::LearnItem;
use super::perceive::CropInput;
use super::served::{Served, ServedLearner};
use super::sessions::{self, Held};
use super::Engine;
use crate::error::{Error, Result};
use crate::observe::{bounds, Viewpoint};
use crate::store::views::{StoredView, ViewSource};
use crate::teach::{SessionState, TeachError, TeachPolicy, TeachReport, TeachSession};
use lore_learner::Label;
use lore_vision::AugmentOptions;

/// Stored views of other classes sampled to measure how much a session disturbs them.
const PROBE_SIZE: usize = 200;
/// A session's bookkeeping per captured view besides its crop and vectors: rank, margin, curve point and
/// held-out evidence.
const VIEW_BOOKKEEPING_BYTES: u64 = 256;

/// What a session holds for one captured view: the crop, its feature vector and the vector's row in the
/// network's metric (the session's margin cache), and the bookkeeping.
fn captured_view_bytes(crop: &CropInput, dim: usize) -> u64 {
    sessions::crop_bytes(crop) + 2 * sessions::vector_bytes(dim) + VIEW_BOOKKEEPING_BYTES
}

/// The network every teaching session starts from: the live one with its metric brought up to date and held
/// ([`ServedLearner::hold_metric`]), made once per knowledge generation. Sessions fork it, so they share its
/// refreshed whitening statistics (about 16 MB at 1280 dimensions) instead of each holding its own; it is kept
/// until something is learned. The live network's metric is not touched: robots' answers change only when something
/// is learned.
#[derive(Default)]
pub(super) struct SessionBase(Mutex<Option<(u64, Served)>>);

impl SessionBase {
    /// A private copy for a session's first view.
    fn fork(&self, learner: &super::Learner) -> Served {
        let mut cached = self.0.lock();
        let (generation, mut base) = {
            let live = learner.read();
            // Read under the network's lock: the learner bumps it before releasing its write lock, so it
            // names the state copied.
            let generation = learner.generation();
            match cached.as_ref() {
                Some((at, base)) if *at == generation => return base.fork(),
                _ => (generation, live.fork()),
            }
        };
        // The refresh (hundreds of milliseconds) runs on the copy, outside the live network's lock; sessions
        // starting meanwhile wait for it here rather than each doing their own.
        base.hold_metric();
        let fork = base.fork();
        *cached = Some((generation, base));
        fork
    }
}

pub struct TeachEntry {
    session: TeachSession,
    crops: Vec<CropInput>,
    augment: AugmentOptions,
    /// Each captured view scored by the live network when it arrived, before the session taught it anything:
    /// held-out calibration evidence, recorded when (and only if) the session commits.
    evidence: Vec<crate::store::evidence::EvidenceRecord>,
    progress: watch::Sender<TeachReport>,
    /// Uploads accepted but not yet processed (only `wait=false` uploads are answered before); commit waits
    /// for them.
    pending: Arc<watch::Sender<usize>>,
    /// The session memory the crops, vectors, probe and private network take, given back with the entry.
    held: Held,
    opened_by: String,
    opened_at: u64,
}

impl TeachEntry {
    fn status(&self, id: &str, report: TeachReport) -> TeachStatus {
        TeachStatus {
            id: id.to_owned(),
            opened_by: self.opened_by.clone(),
            opened_at: self.opened_at,
            augment: self.augment.clone(),
            report,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct TeachStatus {
    pub id: String,
    /// The actor who opened the session.
    pub opened_by: String,
    /// Unix seconds.
    pub opened_at: u64,
    /// Augmented copies commit learns with each kept view (`copies` 0: none).
    pub augment: AugmentOptions,
    #[serde(flatten)]
    pub report: TeachReport,
}

#[derive(Debug, Clone, Serialize)]
pub struct TeachCommitted {
    pub id: String,
    pub label: Label,
    pub captured: usize,
    /// Views learned and kept in the view store.
    pub stored: usize,
    /// Captured views dropped because the session did not need them.
    pub discarded: usize,
    /// Augmented copies learned with the stored views (not stored themselves).
    pub augmented: usize,
    pub view_ids: Vec<u64>,
    pub nodes: u64,
    pub report: TeachReport,
}

/// A session's refusal on the wire: closed sessions and empty commits conflict with the session's state.
impl From<TeachError> for Error {
    fn from(e: TeachError) -> Self {
        match e {
            TeachError::Network(e) => e.into(),
            TeachError::Closed(state) => Error::Conflict(format!("the session is {state:?}")),
            TeachError::NoViews => Error::Conflict("no views captured yet".into()),
            TeachError::InvalidPolicy(m) | TeachError::InvalidProtocol(m) => {
                Error::InvalidRequest(format!("invalid teaching policy: {m}"))
            }
        }
    }
}

/// The augmentation sessions get when they do not ask: `--teach-augment-copies` copies with the default
/// lighting and background ranges.
pub fn default_augment(config: &crate::config::Config) -> Result<AugmentOptions> {
    let augment = AugmentOptions {
        copies: config.teach_augment_copies,
        ..AugmentOptions::default()
    };
    augment
        .validate()
        .map_err(|e| Error::Config(format!("teach_augment_copies: {e}")))?;
    Ok(augment)
}

/// The seed of the copies of the view kept at `order` by session `session`: fixed by the server seed and
/// the view's identity, so the same commit always learns the same copies.
fn view_augment_seed(server_seed: u64, session: &str, order: usize) -> u64 {
    // FNV-1a over the session id; collisions only make two sessions' copies alike.
    let h = session.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    });
    lore_vision::augment::copy_seed(server_seed ^ h, order)
}

impl Engine {
    pub fn open_teach(
        &self,
        label: Label,
        policy: Option<TeachPolicy>,
        augment: Option<AugmentOptions>,
    ) -> Result<TeachStatus> {
        self.check_writable()?;
        super::learner::validate_label(&label)?;
        let augment = match augment {
            Some(a) => a,
            None => default_augment(self.config())?,
        };
        augment
            .validate()
            .map_err(|e| Error::InvalidRequest(format!("invalid augmentation: {e}")))?;
        let policy = policy.unwrap_or_default();
        let mut session =
            TeachSession::new(label.clone(), policy, self.config().seed).map_err(Error::from)?;
        let probe = self.interference_probe(&label)?;
        // Each probe item is kept as a vector and as its row in the session's metric.
        let probe_bytes: u64 = probe
            .iter()
            .map(|(v, _)| 2 * sessions::vector_bytes(v.len()) + VIEW_BOOKKEEPING_BYTES)
            .sum();
        let held = self.session_memory().reserve(probe_bytes)?;
        session.set_probe(probe).map_err(Error::from)?;
        let report = session.report();
        let (progress, _) = watch::channel(report.clone());
        let target = super::audit::label_text(&label);
        let id = self.teaching().insert(TeachEntry {
            session,
            crops: Vec::new(),
            augment: augment.clone(),
            evidence: Vec::new(),
            progress,
            pending: Arc::new(watch::channel(0).0),
            held,
            opened_by: self.actor().to_owned(),
            opened_at: crate::store::unix_seconds(),
        })?;
        self.audit_after("open_teach", format!("session {id} for {target}"));
        let entry = self.teaching().get(&id)?;
        let status = entry.lock().status(&id, report);
        Ok(status)
    }

    /// A random sample of stored views of other labels, with their features.
    fn interference_probe(&self, label: &Label) -> Result<Vec<(Vec<f32>, Label)>> {
        let store = self.learner().store();
        let mut others: Vec<u64> = store
            .view_metas()?
            .into_iter()
            .filter(|(_, meta)| meta.label.category != label.category)
            .map(|(id, _)| id)
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.config().seed);
        others.shuffle(&mut rng);
        let mut probe = Vec::new();
        for id in others.into_iter().take(PROBE_SIZE) {
            if let Some(view) = store.view(id)? {
                if view.model_id == self.model_id() {
                    probe.push((view.features, view.label));
                }
            }
        }
        Ok(probe)
    }

    /// Perceives the views and offers them to the session one by one, in order. With `wait` (the default of
    /// the front-ends) the answer is the session's state after it processed them; without, it is answered
    /// once they are perceived and accepted, and processing goes on in the background (commit waits for it).
    pub async fn add_teach_views(
        &self,
        id: &str,
        views: Vec<(CropInput, Option<Viewpoint>)>,
        wait: bool,
    ) -> Result<TeachStatus> {
        if views.is_empty() {
            return Err(Error::InvalidRequest("no views given".into()));
        }
        Viewpoint::validate_all(views.iter().map(|(_, viewpoint)| viewpoint))
            .map_err(Error::InvalidRequest)?;
        let entry = self.teaching().get(id)?;
        // One look at the session before any inference: whether it takes views, whether it may hold these,
        // whether they are its first (and so need a private network), and what it teaches.
        let (pending, first, label) = {
            let entry = entry.lock();
            if matches!(
                entry.session.state(),
                SessionState::Committed | SessionState::Aborted
            ) {
                return Err(Error::Conflict(format!(
                    "the session is {:?}",
                    entry.session.state()
                )));
            }
            bounds::check_captured(entry.crops.len(), views.len())
                .map_err(Error::PayloadTooLarge)?;
            (
                entry.pending.clone(),
                entry.session.network().is_none(),
                entry.session.label().clone(),
            )
        };
        // Reserved before the views are perceived, so a refusal costs no inference and changes nothing;
        // given back if the views are refused later.
        let reservation = {
            let live = self.learner().read();
            let views_bytes: u64 = views
                .iter()
                .map(|(crop, _)| captured_view_bytes(crop, live.dim()))
                .sum();
            let network_bytes = if first { live.fork_bytes() } else { 0 };
            self.session_memory().reserve(views_bytes + network_bytes)?
        };
        pending.send_modify(|n| *n += 1);
        let accepted = self
            .accept_teach_views(id, &entry, &label, views, reservation, wait)
            .await;
        if accepted.is_err() {
            pending.send_modify(|n| *n = n.saturating_sub(1));
        }
        accepted
    }

    async fn accept_teach_views(
        &self,
        id: &str,
        entry: &Arc<Mutex<TeachEntry>>,
        label: &Label,
        views: Vec<(CropInput, Option<Viewpoint>)>,
        reservation: Held,
        wait: bool,
    ) -> Result<TeachStatus> {
        // Every crop is perceived before any is offered, so a bad one leaves the session unchanged.
        let mut vectors = Vec::with_capacity(views.len());
        for (crop, viewpoint) in &views {
            vectors.push((self.perceive_to_learn(crop).await?.vector, *viewpoint));
        }
        let evidence: Vec<_> = vectors
            .iter()
            .filter_map(|(v, _)| {
                self.held_out_evidence(v, label, crate::store::evidence::EvidenceSource::Teach)
            })
            .collect();
        let crops: Vec<CropInput> = views.into_iter().map(|(c, _)| c).collect();
        let engine = self.clone();
        let session_entry = entry.clone();
        let session_id = id.to_string();
        let work = tokio::task::spawn_blocking(move || {
            let mut guard = session_entry.lock();
            // The live network is read-locked only to copy it: training and measuring on the copy can take
            // tens of milliseconds, and a learner write queued behind a long read would stall classification.
            let dim = engine.learner().read().dim();
            // The session forks only if it still has no network: an upload racing this one to the first
            // view may have given it one since `first` was read.
            let offered = guard.session.offer_with(vectors, dim, || {
                engine.session_base().fork(engine.learner())
            });
            let outcome = offered.map(|()| {
                guard.crops.extend(crops);
                guard.evidence.extend(evidence);
                guard.held.absorb(reservation);
            });
            let report = guard.session.report();
            // A waiting caller is answered with the state these views left, read under this same lock.
            let status = wait.then(|| guard.status(&session_id, report.clone()));
            guard.progress.send_replace(report);
            engine.note_session_view();
            guard.pending.send_modify(|n| *n = n.saturating_sub(1));
            if let Err(e) = &outcome {
                tracing::warn!(session = %session_id, error = %e, "teaching views refused");
            }
            outcome.map(|()| status).map_err(Error::from)
        });
        if wait {
            let status = work
                .await
                .map_err(|e| Error::Internal(format!("teaching task failed: {e}")))??;
            if let Some(status) = status {
                return Ok(status);
            }
        }
        let guard = entry.lock();
        Ok(guard.status(id, guard.session.report()))
    }

    pub fn teach_status(&self, id: &str) -> Result<TeachStatus> {
        let entry = self.teaching().get(id)?;
        let guard = entry.lock();
        Ok(guard.status(id, guard.session.report()))
    }

    /// Every open teaching session, for the console's watch list.
    pub fn list_teaching(&self) -> Vec<TeachStatus> {
        self.teaching()
            .list()
            .into_iter()
            .map(|(id, entry)| {
                let guard = entry.lock();
                guard.status(&id, guard.session.report())
            })
            .collect()
    }

    /// Progress updates of a session, for streaming front-ends.
    pub fn watch_teach(&self, id: &str) -> Result<watch::Receiver<TeachReport>> {
        Ok(self.teaching().get(id)?.lock().progress.subscribe())
    }

    /// Waits for accepted uploads to be processed, then learns the selected views into the live network and
    /// keeps them. A session may be committed before it plateaued: the tutor decides when enough is enough.
    pub async fn commit_teach(&self, id: &str) -> Result<TeachCommitted> {
        self.check_writable()?;
        let entry = self.teaching().get(id)?;
        let mut pending = entry.lock().pending.subscribe();
        let limit = std::time::Duration::from_secs(self.config().request_timeout_secs);
        if tokio::time::timeout(limit, pending.wait_for(|n| *n == 0))
            .await
            .is_err()
        {
            return Err(Error::Conflict(
                "the session is still processing views; commit again once it has".into(),
            ));
        }
        // Copies are extracted before the session is closed, so a failure leaves it open and the live network
        // untouched.
        let (selected, selected_crops, augment) = {
            let guard = entry.lock();
            let selected = guard.session.selected().to_vec();
            let crops: Vec<CropInput> = selected.iter().map(|&i| guard.crops[i].clone()).collect();
            (selected, crops, guard.augment.clone())
        };
        let mut extracted = std::collections::HashMap::new();
        if augment.enabled() {
            for (k, (&captured, crop)) in selected.iter().zip(&selected_crops).enumerate() {
                let seed = view_augment_seed(self.config().seed, id, k);
                let vectors = self
                    .perceiver()
                    .perceive_augmented(crop, &augment, seed)
                    .await?;
                extracted.insert((captured, k), vectors);
            }
        }
        let (plan, crops, evidence, report) = {
            let mut guard = entry.lock();
            let plan = guard.session.commit().map_err(Error::from)?;
            let report = guard.session.report();
            guard.progress.send_replace(report.clone());
            self.note_session_view();
            (
                plan,
                std::mem::take(&mut guard.crops),
                std::mem::take(&mut guard.evidence),
                report,
            )
        };
        let mut copies: Vec<Vec<Vec<f32>>> = Vec::with_capacity(plan.views.len());
        let mut seeds = Vec::with_capacity(plan.views.len());
        for k in 0..plan.views.len() {
            let captured = plan.captured_indices[k];
            let seed = view_augment_seed(self.config().seed, id, k);
            seeds.push(seed);
            copies.push(match extracted.remove(&(captured, k)) {
                Some(vectors) => vectors,
                // Views added while the copies were extracted changed the selection.
                None if augment.enabled() => {
                    self.perceiver()
                        .perceive_augmented(&crops[captured], &augment, seed)
                        .await?
                }
                None => Vec::new(),
            });
        }
        let augmented: usize = copies.iter().map(Vec::len).sum();
        self.teaching().remove(id)?;
        let model_id = self.model_id().to_string();
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let mut stored_once = vec![false; plan.views.len()];
        let mut items: Vec<LearnItem> = Vec::with_capacity(plan.learn_order.len() + augmented);
        for &k in &plan.learn_order {
            // Replay passes learn a view again; it is stored once, with its selection order, and its copies
            // follow that first learning only.
            let first = !std::mem::replace(&mut stored_once[k], true);
            let view = first.then(|| {
                let (rgb, depth, mask) = crops[plan.captured_indices[k]].stored();
                let source = if augment.enabled() {
                    ViewSource::TeachAugmented {
                        session: id.to_string(),
                        order: k as u32,
                        augment: augment.clone(),
                        seed: seeds[k],
                    }
                } else {
                    ViewSource::Teach {
                        session: id.to_string(),
                        order: k as u32,
                    }
                };
                StoredView {
                    label: plan.label.clone(),
                    source,
                    rgb,
                    depth,
                    mask,
                    features: plan.views[k].clone(),
                    model_id: model_id.clone(),
                    created_at: now,
                }
            });
            items.push(LearnItem {
                vector: plan.views[k].clone(),
                label: plan.label.clone(),
                view,
            });
            if first {
                items.extend(copies[k].iter().map(|vector| LearnItem {
                    vector: vector.clone(),
                    label: plan.label.clone(),
                    view: None,
                }));
            }
        }
        let (view_ids, nodes) = if items.is_empty() {
            (Vec::new(), self.learner().read().node_count() as u64)
        } else {
            let alongside = crate::store::learner::Alongside {
                evidence,
                audit: Some(self.audit_note(
                    "commit_teach",
                    format!("session {id} for {}", super::audit::label_text(&plan.label)),
                )),
                ..Default::default()
            };
            let learned = self.learner().learn_with(items, alongside).await?;
            let nodes = learned.last().map_or(0, |l| l.nodes as u64);
            (
                learned.into_iter().filter_map(|l| l.view_id).collect(),
                nodes,
            )
        };
        Ok(TeachCommitted {
            id: id.to_string(),
            label: plan.label,
            captured: crops.len(),
            stored: view_ids.len(),
            discarded: crops.len() - view_ids.len(),
            augmented,
            view_ids,
            nodes,
            report,
        })
    }

    pub fn abort_teach(&self, id: &str) -> Result<TeachStatus> {
        let entry = self.teaching().remove(id)?;
        let mut guard = entry.lock();
        guard.session.abort().map_err(Error::from)?;
        let report = guard.session.report();
        guard.progress.send_replace(report.clone());
        self.note_session_view();
        self.audit_after("abort_teach", format!("session {id}"));
        Ok(guard.status(id, report))
    }
}
