//! The single writer. One thread owns every change to the LB-SOINN network: it makes each change durable
//! (journal entry plus the learned views, flushed) before applying it, brings the open-set model up to date
//! with the result ([`super::heldout`]), and only then answers. Readers classify under a short read lock that is only
//! contended for the duration of one in-memory learning step.
//!
//! Nothing here runs on a timer: the network, its whitening and the open-set model are functions of the
//! batches learned, so answers depend on what was learned and never on when the question came.

use std::sync::Arc;
use std::thread::JoinHandle;

use crossbeam_channel::{Receiver, Sender};
use parking_lot::{Mutex, RwLock};
use tokio::sync::oneshot;

use super::heldout::{HeldOutModel, OpenSetSettings};
use super::served::{CheckpointDelta, Served, ServedLearner};
use crate::error::{Error, Result};
use crate::fleet::{Member, SideItem};
use crate::observe::bounds;
use crate::store::audit::AuditNote;
use crate::store::fleet::FleetRecord;
use crate::store::learner::{Alongside, FleetWrite, JournalEntry, LearnerStore, NewView};
use crate::store::views::{StoredView, ViewCrops};
use crate::telemetry::{metrics, LearnerStep};
use lore_learner::Label;
use lore_learner::{LearnOutcome, SoinnConfig, SoinnError};

/// Commands queued for the writer beyond this are refused with `overloaded`.
const QUEUE_DEPTH: usize = 256;

/// One labelled vector to learn, with the view it came from (kept in the view store).
pub struct LearnItem {
    pub vector: Vec<f32>,
    pub label: Label,
    pub view: Option<StoredView>,
}

#[derive(Debug, Clone)]
pub struct Learned {
    pub outcome: LearnOutcome,
    pub view_id: Option<u64>,
    pub nodes: usize,
    /// The knowledge generation the batch made.
    pub generation: u64,
}

#[derive(Debug, Clone, Copy)]
pub struct Forgotten {
    pub nodes_removed: usize,
    pub views_removed: usize,
    /// The knowledge generation the forget made.
    pub generation: u64,
}

enum Command {
    Learn {
        items: Vec<LearnItem>,
        alongside: Alongside,
        reply: oneshot::Sender<Result<Vec<Learned>>>,
    },
    Forget {
        category: String,
        instance: Option<String>,
        audit: Option<AuditNote>,
        reply: oneshot::Sender<Result<Forgotten>>,
    },
    Checkpoint {
        reply: oneshot::Sender<Result<()>>,
    },
    /// Persist what `alongside` holds with no journal entry (a fitted temperature), so a fleet gets it too.
    Note {
        alongside: Alongside,
        reply: oneshot::Sender<Result<()>>,
    },
    /// A replica: commit and apply a batch the writer published at `stream_seq`.
    Replicate {
        record: Box<FleetRecord>,
        crops: Vec<Option<ViewCrops>>,
        stream_seq: u64,
        reply: oneshot::Sender<Result<Option<String>>>,
    },
}

pub struct Learner {
    network: Arc<RwLock<Served>>,
    /// Bumped after every change applied to the network, so derived state can tell it is stale.
    generation: Arc<std::sync::atomic::AtomicU64>,
    sender: Mutex<Option<Sender<Command>>>,
    worker: Mutex<Option<JoinHandle<()>>>,
    store: LearnerStore,
    fleet: Option<Arc<Member>>,
    /// Outbox key of the newest batch committed, which a write waits to see acknowledged by the fleet.
    last_outbox: Arc<std::sync::atomic::AtomicU64>,
    /// The network hash and the generation it was computed at.
    hash_cache: Mutex<Option<(u64, String)>>,
    /// The open-set model of the network as it stands after the last batch.
    open_set: Arc<HeldOutModel>,
}

/// Checks an item the way the learner would, without touching it, so nothing invalid reaches the journal.
fn validate(network: &impl ServedLearner, vector: &[f32], label: &Label) -> Result<()> {
    bounds::check_vector(vector, network.dim()).map_err(|e| {
        Error::InvalidVector(match e {
            SoinnError::DimensionMismatch { expected, got } => {
                format!("vector has {got} dimensions, expected {expected}")
            }
            SoinnError::NonFinite { index } => format!("vector component {index} is not finite"),
            SoinnError::ZeroVector => "vector has zero norm".into(),
            other => other.to_string(),
        })
    })?;
    // New labels were held to `validate_label` where they entered; here only what the network needs, so a
    // rebuild relearns labels stored before today's rules.
    super::labels::validate_existing_label(label)
}

pub use super::labels::validate_label;

impl Learner {
    /// Recovers the network from the store (checkpoint plus journal replay) and starts the writer thread.
    pub fn open(
        store: LearnerStore,
        dim: usize,
        config: SoinnConfig,
        checkpoint_every: usize,
        open_set: Option<OpenSetSettings>,
    ) -> Result<Self> {
        Self::open_in_fleet(store, dim, config, checkpoint_every, open_set, None)
    }

    /// As [`Learner::open`], as a member of a fleet: a writer also commits every batch to its outbox, a
    /// replica takes batches only from the fleet. Without `open_set` the open-set model is never fitted (a
    /// learner that answers no query, such as a rebuild's).
    pub fn open_in_fleet(
        store: LearnerStore,
        dim: usize,
        config: SoinnConfig,
        checkpoint_every: usize,
        open_set: Option<OpenSetSettings>,
        fleet: Option<Arc<Member>>,
    ) -> Result<Self> {
        let recovered = store.recover()?;
        let mut network = match recovered.checkpoint {
            Some(snapshot) => Served::restore(snapshot).map_err(Error::from)?,
            None => Served::create(dim, config).map_err(Error::from)?,
        };
        if network.dim() != dim {
            return Err(Error::ModelMismatch {
                stored: format!("a {}-dimensional feature model", network.dim()),
                configured: format!("a {dim}-dimensional one"),
            });
        }
        let replayed = recovered.journal.len();
        let mut last_seq = 0;
        for (seq, entry) in recovered.journal {
            // Replay repeats exactly what was applied before, including calls that failed then.
            let _ = apply(&mut network, &entry);
            last_seq = seq;
        }
        network.prepare_metric();
        tracing::info!(nodes = network.node_count(), replayed, "learner recovered");
        let knowledge = store.knowledge_generation()?;
        let open_set = Arc::new(match open_set {
            Some(settings) => HeldOutModel::fitted(store.clone(), settings, &network, knowledge)?,
            None => HeldOutModel::unfitted(&Default::default(), knowledge),
        });
        let last_outbox = Arc::new(std::sync::atomic::AtomicU64::new(
            store.fleet().last_outbox_key()?,
        ));
        // A writer starts by giving new replicas a checkpoint of where it stands.
        if let Some(outbound) = fleet.as_ref().and_then(|m| m.outbound()) {
            let bundle = store.export_bundle(network.snapshot())?;
            outbound.send_side(SideItem::Bundle {
                covers: last_outbox.load(std::sync::atomic::Ordering::Acquire),
                bundle: Box::new(bundle),
            });
        }
        let network = Arc::new(RwLock::new(network));
        let generation = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let (sender, receiver) = crossbeam_channel::bounded(QUEUE_DEPTH);
        let mut writer = Writer {
            fleet: fleet.clone(),
            last_outbox: last_outbox.clone(),
            since_hash: 0,
            since_bundle: 0,
            network: network.clone(),
            generation: generation.clone(),
            store: store.clone(),
            last_seq,
            since_checkpoint: replayed,
            checkpoint_every: checkpoint_every.max(1),
            rewrite_all: false,
            open_set: open_set.clone(),
        };
        let worker = std::thread::Builder::new()
            .name("lore-learner".into())
            .spawn(move || {
                super::priority::run_in_background();
                writer.run(receiver)
            })
            .map_err(|e| Error::Internal(format!("cannot start learner thread: {e}")))?;
        Ok(Self {
            network,
            generation,
            sender: Mutex::new(Some(sender)),
            worker: Mutex::new(Some(worker)),
            store,
            fleet,
            last_outbox,
            hash_cache: Mutex::new(None),
            open_set,
        })
    }

    /// Committed batches over the store's life (see [`LearnerStore::knowledge_generation`]); 0 if the store
    /// cannot be read, which [`Learner::health`] reports on its own.
    pub fn knowledge_generation(&self) -> u64 {
        self.store.knowledge_generation().unwrap_or(0)
    }

    /// The open-set model every answer uses, and the knowledge generation of the last batch applied.
    pub fn open_set(&self) -> (Arc<super::heldout::Fitted>, u64) {
        self.open_set.current()
    }

    /// SHA-256 of the network as it stands (see [`crate::fleet::hash`]); recomputed only after a change.
    pub fn state_hash(&self) -> String {
        let generation = self.generation();
        if let Some((at, hash)) = self.hash_cache.lock().as_ref() {
            if *at == generation {
                return hash.clone();
            }
        }
        let snapshot = self.read().snapshot();
        let hash = crate::fleet::hash::state_hash(&snapshot);
        *self.hash_cache.lock() = Some((generation, hash.clone()));
        hash
    }

    /// Refuses what this member may not change: everything on a replica, everything on a fenced writer.
    pub fn check_writable(&self) -> Result<()> {
        match &self.fleet {
            Some(member) if member.is_replica() => Err(member.read_only()),
            Some(member) => member
                .outbound()
                .map_or(Ok(()), |outbound| outbound.check_writable()),
            None => Ok(()),
        }
    }

    /// Waits, on a writer acknowledging fleet-wide, for the fleet's stream to hold every batch committed so
    /// far (which includes the caller's).
    async fn confirmed(&self) -> Result<()> {
        match self.fleet.as_ref().and_then(|m| m.outbound()) {
            Some(outbound) => {
                outbound
                    .confirmed(self.last_outbox.load(std::sync::atomic::Ordering::Acquire))
                    .await
            }
            None => Ok(()),
        }
    }

    /// A replica: commits and applies a batch the writer published; the network hash after it when the
    /// batch asks for one.
    pub async fn replicate(
        &self,
        record: FleetRecord,
        crops: Vec<Option<ViewCrops>>,
        stream_seq: u64,
    ) -> Result<Option<String>> {
        let (reply, rx) = oneshot::channel();
        // Blocking send: the follower is the only producer on a replica and must not drop a batch.
        let sender = {
            let guard = self.sender.lock();
            guard.as_ref().ok_or(Error::ShuttingDown)?.clone()
        };
        let command = Command::Replicate {
            record: Box::new(record),
            crops,
            stream_seq,
            reply,
        };
        tokio::task::spawn_blocking(move || sender.send(command).is_ok())
            .await
            .map_err(|e| Error::Internal(e.to_string()))?
            .then_some(())
            .ok_or(Error::ShuttingDown)?;
        rx.await.map_err(|_| Error::ShuttingDown)?
    }

    /// Persists a fitted calibration temperature through the journal's transaction (and, on a writer, the
    /// fleet's stream).
    pub async fn record_temperature(&self, temperature: f32) -> Result<()> {
        self.check_writable()?;
        let (reply, rx) = oneshot::channel();
        self.send(Command::Note {
            alongside: Alongside {
                temperature: Some(temperature),
                ..Alongside::default()
            },
            reply,
        })?;
        rx.await.map_err(|_| Error::ShuttingDown)??;
        self.confirmed().await
    }

    /// Why the learner cannot take changes now, if it cannot: shut down, or its thread has stopped.
    pub fn health(&self) -> std::result::Result<(), String> {
        if self.sender.lock().is_none() {
            return Err("the learner is shut down".into());
        }
        match self.worker.lock().as_ref() {
            Some(worker) if !worker.is_finished() => Ok(()),
            _ => Err("the learner thread has stopped".into()),
        }
    }

    /// Read access for classification; hold it only for one query.
    pub fn read(&self) -> parking_lot::RwLockReadGuard<'_, Served> {
        self.network.read()
    }

    /// The shared network and generation counter, for derived state kept by other threads.
    pub fn handles(&self) -> (Arc<RwLock<Served>>, Arc<std::sync::atomic::AtomicU64>) {
        (self.network.clone(), self.generation.clone())
    }

    /// Changes applied to the network since the learner opened.
    pub fn generation(&self) -> u64 {
        self.generation.load(std::sync::atomic::Ordering::Acquire)
    }

    pub fn store(&self) -> &LearnerStore {
        &self.store
    }

    fn send(&self, command: Command) -> Result<()> {
        let guard = self.sender.lock();
        let sender = guard.as_ref().ok_or(Error::ShuttingDown)?;
        sender.try_send(command).map_err(|e| match e {
            crossbeam_channel::TrySendError::Full(_) => {
                Error::Overloaded("the learner queue is full".into())
            }
            crossbeam_channel::TrySendError::Disconnected(_) => Error::ShuttingDown,
        })
    }

    pub async fn learn(&self, items: Vec<LearnItem>) -> Result<Vec<Learned>> {
        self.learn_with(items, Alongside::default()).await
    }

    /// Learns `items`, committing `alongside` in the same transaction as their journal entries.
    pub async fn learn_with(
        &self,
        items: Vec<LearnItem>,
        alongside: Alongside,
    ) -> Result<Vec<Learned>> {
        self.check_writable()?;
        let (reply, rx) = oneshot::channel();
        self.send(Command::Learn {
            items,
            alongside,
            reply,
        })?;
        let learned = rx.await.map_err(|_| Error::ShuttingDown)??;
        self.confirmed().await?;
        Ok(learned)
    }

    pub async fn forget(&self, category: String, instance: Option<String>) -> Result<Forgotten> {
        self.forget_with(category, instance, None).await
    }

    /// Forgets, writing `audit` in the journal entry's transaction.
    pub async fn forget_with(
        &self,
        category: String,
        instance: Option<String>,
        audit: Option<AuditNote>,
    ) -> Result<Forgotten> {
        self.check_writable()?;
        let (reply, rx) = oneshot::channel();
        self.send(Command::Forget {
            category,
            instance,
            audit,
            reply,
        })?;
        let forgotten = rx.await.map_err(|_| Error::ShuttingDown)??;
        self.confirmed().await?;
        Ok(forgotten)
    }

    pub fn checkpoint_blocking(&self) -> Result<()> {
        let (reply, rx) = oneshot::channel();
        self.send(Command::Checkpoint { reply })?;
        rx.blocking_recv().map_err(|_| Error::ShuttingDown)?
    }

    /// Stops taking commands, lets the queued ones finish, writes a final checkpoint.
    pub fn shutdown(&self) {
        self.sender.lock().take();
        if let Some(worker) = self.worker.lock().take() {
            let _ = worker.join();
        }
    }
}

fn step_took(step: LearnerStep, started: std::time::Instant) {
    metrics().observe_learner_step(step, started.elapsed());
}

fn apply(
    network: &mut impl ServedLearner,
    entry: &JournalEntry,
) -> std::result::Result<Applied, SoinnError> {
    match entry {
        JournalEntry::Learn { vector, label } => network.learn(vector, label).map(Applied::Learn),
        JournalEntry::Forget { category, instance } => network
            .forget(category, instance.as_deref())
            .map(Applied::Forget),
        JournalEntry::RefreshMetric => {
            network.refresh_metric();
            Ok(Applied::Refresh)
        }
    }
}

enum Applied {
    Learn(LearnOutcome),
    Forget(usize),
    Refresh,
}

struct Writer {
    fleet: Option<Arc<Member>>,
    last_outbox: Arc<std::sync::atomic::AtomicU64>,
    /// Journal entries since the last network hash / checkpoint handed to the fleet publisher.
    since_hash: usize,
    since_bundle: usize,
    network: Arc<RwLock<Served>>,
    generation: Arc<std::sync::atomic::AtomicU64>,
    store: LearnerStore,
    last_seq: u64,
    since_checkpoint: usize,
    checkpoint_every: usize,
    /// Set when a checkpoint failed, so the next one rewrites every node record.
    rewrite_all: bool,
    open_set: Arc<HeldOutModel>,
}

impl Writer {
    fn bump(&self) {
        self.generation
            .fetch_add(1, std::sync::atomic::Ordering::Release);
    }

    /// Brings the open-set model up to the network as the last batch left it (refitting when its schedule
    /// asks for it), before that batch is answered.
    fn refit(&self) {
        let started = std::time::Instant::now();
        let generation = match self.store.knowledge_generation() {
            Ok(g) => g,
            Err(e) => {
                tracing::warn!(error = %e, "cannot read the knowledge generation");
                return;
            }
        };
        self.open_set.after_batch(&*self.network.read(), generation);
        step_took(LearnerStep::OpenSet, started);
    }

    fn run(&mut self, commands: Receiver<Command>) {
        while let Ok(command) = commands.recv() {
            // Timed up to the answer, not the send: the step is what a caller waits for.
            let started = std::time::Instant::now();
            match command {
                Command::Learn {
                    items,
                    alongside,
                    reply,
                } => {
                    let learned = self.learn(items, alongside);
                    step_took(LearnerStep::Learn, started);
                    self.refit();
                    let _ = reply.send(learned);
                }
                Command::Forget {
                    category,
                    instance,
                    audit,
                    reply,
                } => {
                    let forgotten = self.forget(category, instance, audit);
                    step_took(LearnerStep::Forget, started);
                    if forgotten.is_ok() {
                        self.refit();
                    }
                    let _ = reply.send(forgotten);
                }
                Command::Checkpoint { reply } => {
                    let written = self.checkpoint();
                    step_took(LearnerStep::Checkpoint, started);
                    let _ = reply.send(written);
                }
                Command::Note { alongside, reply } => {
                    let noted = self.commit(&[], &[], &alongside).map(|(_, hash_after)| {
                        self.after_apply(0, hash_after);
                    });
                    // A temperature changes answers: a new generation, published like a batch's.
                    self.refit();
                    let _ = reply.send(noted);
                }
                Command::Replicate {
                    record,
                    crops,
                    stream_seq,
                    reply,
                } => {
                    let applied = self.replicate(*record, crops, stream_seq);
                    step_took(LearnerStep::Learn, started);
                    self.refit();
                    let _ = reply.send(applied);
                }
            }
            if self.since_checkpoint >= self.checkpoint_every {
                let started = std::time::Instant::now();
                if let Err(e) = self.checkpoint() {
                    tracing::error!(error = %e, "learner checkpoint failed; the journal keeps growing");
                }
                step_took(LearnerStep::Checkpoint, started);
            }
        }
        if self.since_checkpoint > 0 {
            if let Err(e) = self.checkpoint() {
                tracing::error!(error = %e, "final learner checkpoint failed; the journal will be replayed");
            }
        }
    }

    fn learn(&mut self, items: Vec<LearnItem>, alongside: Alongside) -> Result<Vec<Learned>> {
        if items.is_empty() {
            return Err(Error::InvalidRequest("nothing to learn".into()));
        }
        {
            let network = self.network.read();
            for (i, item) in items.iter().enumerate() {
                validate(&*network, &item.vector, &item.label).map_err(|e| match e {
                    Error::InvalidVector(m) => Error::InvalidVector(format!("example {i}: {m}")),
                    Error::InvalidLabel(m) => Error::InvalidLabel(format!("example {i}: {m}")),
                    other => other,
                })?;
            }
        }
        let mut entries = Vec::with_capacity(items.len());
        let mut views = Vec::new();
        let mut view_ids = Vec::with_capacity(items.len());
        for item in items {
            let view_id = match item.view {
                Some(view) => {
                    let id = self.store.new_view_id()?;
                    views.push(NewView { id, view });
                    Some(id)
                }
                None => None,
            };
            view_ids.push(view_id);
            entries.push(JournalEntry::Learn {
                vector: item.vector,
                label: item.label,
            });
        }
        let (seqs, hash_after) = self.commit(&entries, &views, &alongside)?;
        let generation = self.store.knowledge_generation()?;
        let (mut learned, first_error) = self.apply_committed(&entries, &seqs, view_ids);
        for l in &mut learned {
            l.generation = generation;
        }
        self.after_apply(entries.len(), hash_after);
        match first_error {
            Some(e) => Err(e),
            None => Ok(learned),
        }
    }

    /// Commits a batch, with its outbox record on a fleet writer; the journal sequence numbers and whether
    /// the fleet gets a network hash after it.
    fn commit(
        &mut self,
        entries: &[JournalEntry],
        views: &[NewView],
        alongside: &Alongside,
    ) -> Result<(Vec<u64>, bool)> {
        let Some(outbound) = self.fleet.as_ref().and_then(|m| m.outbound()) else {
            return Ok((self.store.append(entries, views, alongside)?, false));
        };
        let hash_after =
            !entries.is_empty() && self.since_hash + entries.len() >= outbound.hash_every;
        let committed =
            self.store
                .commit(entries, views, alongside, FleetWrite::Outbox { hash_after })?;
        if let Some(key) = committed.outbox_key {
            self.last_outbox
                .fetch_max(key, std::sync::atomic::Ordering::AcqRel);
        }
        outbound.notify_committed();
        Ok((committed.seqs, hash_after))
    }

    /// After a committed batch of `entries` entries is applied: on a fleet writer, the network hash and the
    /// checkpoint, when they are due, for the publisher to send after the batch.
    fn after_apply(&mut self, entries: usize, hash_after: bool) {
        let Some(outbound) = self.fleet.as_ref().and_then(|m| m.outbound()).cloned() else {
            return;
        };
        let covers = self.last_outbox.load(std::sync::atomic::Ordering::Acquire);
        self.since_hash += entries;
        self.since_bundle += entries;
        if hash_after {
            self.since_hash = 0;
            let hash = crate::fleet::hash::state_hash(&self.network.read().snapshot());
            outbound.send_side(SideItem::Hash { covers, hash });
        }
        if self.since_bundle >= outbound.checkpoint_every {
            self.since_bundle = 0;
            let snapshot = self.network.read().snapshot();
            match self.store.export_bundle(snapshot) {
                Ok(bundle) => outbound.send_side(SideItem::Bundle {
                    covers,
                    bundle: Box::new(bundle),
                }),
                Err(e) => tracing::warn!(error = %e, "cannot prepare a fleet checkpoint"),
            }
        }
    }

    /// A replica's step: the writer's batch, committed with its stream position and applied as the writer
    /// applied it.
    fn replicate(
        &mut self,
        record: FleetRecord,
        crops: Vec<Option<ViewCrops>>,
        stream_seq: u64,
    ) -> Result<Option<String>> {
        let FleetRecord {
            entries,
            views,
            removed_views,
            counters,
            evidence,
            temperature,
            hash_after,
            committed_at_ms: _,
        } = record;
        let new_views: Vec<NewView> = views
            .into_iter()
            .zip(crops)
            .filter_map(|((id, record), crops)| {
                crops.map(|crops| NewView {
                    id,
                    view: StoredView::join(record, crops),
                })
            })
            .collect();
        let alongside = Alongside {
            removed_views,
            counters,
            evidence,
            temperature,
            ..Alongside::default()
        };
        let committed = self.store.commit(
            &entries,
            &new_views,
            &alongside,
            FleetWrite::Applied { stream_seq },
        )?;
        let no_views = vec![None; entries.len()];
        // Failed entries failed on the writer too; what matters is that both applied the same ones.
        let _ = self.apply_committed(&entries, &committed.seqs, no_views);
        Ok(hash_after.then(|| crate::fleet::hash::state_hash(&self.network.read().snapshot())))
    }

    /// Applies committed entries one at a time. Every journaled entry is applied, even after a failure, so
    /// memory matches what replay will rebuild; the first failure is returned beside what was learned.
    fn apply_committed(
        &mut self,
        entries: &[JournalEntry],
        seqs: &[u64],
        view_ids: Vec<Option<u64>>,
    ) -> (Vec<Learned>, Option<Error>) {
        let mut learned = Vec::with_capacity(entries.len());
        let mut first_error = None;
        for ((entry, seq), view_id) in entries.iter().zip(seqs).zip(view_ids) {
            self.last_seq = *seq;
            self.since_checkpoint += 1;
            // The lock is taken per step, so a reader waits for one learning step at most, never a whole batch;
            // a metric refresh the step triggers is computed beforehand under the shared lock.
            let prepared = match entry {
                JournalEntry::Learn { vector, label } => {
                    self.network.read().prepare_learning_refresh(vector, label)
                }
                // A replayed refresh (on a replica) is computed under the shared lock too.
                JournalEntry::RefreshMetric => self.network.read().prepare_metric_refresh(),
                JournalEntry::Forget { .. } => None,
            };
            let mut network = self.network.write();
            let applied = match (entry, prepared) {
                (JournalEntry::Learn { vector, label }, Some(prepared)) => network
                    .learn_prepared(vector, label, Some(prepared))
                    .map(Applied::Learn),
                (JournalEntry::RefreshMetric, Some(prepared)) => {
                    network.install_metric_refresh(prepared);
                    Ok(Applied::Refresh)
                }
                _ => apply(&mut *network, entry),
            };
            self.bump();
            match applied {
                Ok(Applied::Learn(outcome)) => learned.push(Learned {
                    outcome,
                    view_id,
                    nodes: network.node_count(),
                    generation: 0,
                }),
                Ok(Applied::Forget(_) | Applied::Refresh) => {}
                Err(e) => {
                    first_error.get_or_insert(Error::from(e));
                }
            }
        }
        (learned, first_error)
    }

    fn forget(
        &mut self,
        category: String,
        instance: Option<String>,
        audit: Option<AuditNote>,
    ) -> Result<Forgotten> {
        let known = self.network.read().classes().iter().any(|label| {
            label.category == category
                && instance
                    .as_ref()
                    .is_none_or(|i| label.instance.as_ref() == Some(i))
        });
        if !known {
            return Err(Error::NotFound(match &instance {
                Some(i) => format!("no class {category}/{i}"),
                None => format!("no class {category}"),
            }));
        }
        let removed_views: Vec<u64> = self
            .store
            .view_metas()?
            .into_iter()
            .filter(|(_, meta)| {
                meta.label.category == category
                    && instance
                        .as_ref()
                        .is_none_or(|i| meta.label.instance.as_ref() == Some(i))
            })
            .map(|(id, _)| id)
            .collect();
        let entry = JournalEntry::Forget { category, instance };
        let views_removed = removed_views.len();
        let (seqs, hash_after) = self.commit(
            std::slice::from_ref(&entry),
            &[],
            &Alongside {
                removed_views,
                audit,
                ..Alongside::default()
            },
        )?;
        let applied = {
            // Bumped before the lock is released, as every change is, so a reader that sees the new state
            // also sees its new generation.
            let mut network = self.network.write();
            let applied = apply(&mut *network, &entry);
            self.bump();
            applied
        };
        self.last_seq = seqs[0];
        self.since_checkpoint += 1;
        self.after_apply(1, hash_after);
        let applied = applied.map_err(Error::from)?;
        let nodes_removed = match applied {
            Applied::Forget(n) => n,
            Applied::Learn(_) | Applied::Refresh => 0,
        };
        Ok(Forgotten {
            nodes_removed,
            views_removed,
            generation: self.store.knowledge_generation()?,
        })
    }

    fn checkpoint(&mut self) -> Result<()> {
        let stored_ids = if self.rewrite_all {
            Some(self.store.stored_node_ids()?)
        } else {
            None
        };
        let CheckpointDelta {
            global,
            metric,
            upserts,
            removed,
        } = self.network.write().checkpoint_delta(stored_ids);
        let written =
            self.store
                .checkpoint(&global, metric.as_ref(), &upserts, &removed, self.last_seq);
        self.rewrite_all = written.is_err();
        written?;
        self.since_checkpoint = 0;
        tracing::debug!(nodes = upserts.len(), "learner checkpoint written");
        Ok(())
    }
}
