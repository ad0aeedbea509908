//! Durable learner state: a checkpoint (global state, metric statistics, one record per node) plus a journal
//! of every mutation since. A learning call is acknowledged once its journal entry (and the views it learned)
//! are flushed; checkpoints are taken every so many entries and on shutdown, so opening a store replays at most
//! that many steps. The learner is deterministic, so replay reproduces the network exactly.

use sled::transaction::{ConflictableTransactionError, TransactionError, Transactional};

use super::audit::{AuditNote, AuditStore};
use super::counters::{bump_in, COUNTERS_TREE, KNOWLEDGE_GENERATION};
use super::evidence::{EvidenceRecord, EvidenceStore};
use super::fleet::{outbox_key, unix_millis, Bundle, FleetRecord, FleetStore, APPLIED_KEY};
use super::migrate::META_TREE;
use super::unknowns::{not_found, UnknownMeta, UnknownStore};
use super::view_files::ViewFiles;
use super::views::{
    decode, encode, key_id, view_key, StoredView, ViewCrops, ViewMeta, ViewRecord, VIEWS_TREE,
    VIEW_META_TREE,
};
use super::Store;
use crate::error::{Error, Result};
use lore_learner::{GlobalState, NodeId, NodeRecord, Snapshot, WhitenState};

const GLOBAL_TREE: &str = "learner_global";
const NODES_TREE: &str = "learner_nodes";
const JOURNAL_TREE: &str = "learner_journal";

const GLOBAL_KEY: &[u8] = b"global";
/// Key in the `meta` tree of the fitted calibration temperature (f32, big-endian).
pub const TEMPERATURE_KEY: &[u8] = b"temperature";
/// The open-set model the learner fitted last, so a restart (and a replica starting from a bundle) uses the
/// very model the running service used, not one refitted on a later network.
const OPEN_SET_KEY: &[u8] = b"open_set";
const METRIC_KEY: &[u8] = b"metric";
/// Highest journal sequence number the checkpoint includes.
const CHECKPOINT_SEQ_KEY: &[u8] = b"checkpoint_seq";

pub use super::journal::JournalEntry;

/// A view to keep alongside the journal entry that learned it.
pub struct NewView {
    pub id: u64,
    pub view: StoredView,
}

/// Writes that commit or fail together with a batch of journal entries.
#[derive(Debug, Default)]
pub struct Alongside {
    pub removed_views: Vec<u64>,
    /// Queued unknowns the entries answer. Removing them in the journal's transaction is what makes a label
    /// exactly-once: either the label is journaled and the entry gone, or neither; a second label of the same
    /// id finds no entry and aborts the whole batch with `unknown_not_found`.
    pub answered_unknowns: Vec<u64>,
    /// Counter keys bumped by one each.
    pub counters: Vec<String>,
    /// Held-out evidence the learning came with.
    pub evidence: Vec<EvidenceRecord>,
    /// Who asked for the entries, recorded in the audit trail with the first entry's sequence number.
    pub audit: Option<AuditNote>,
    /// A fitted calibration temperature to persist.
    pub temperature: Option<f32>,
}

/// What a commit also records for a fleet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FleetWrite {
    /// Not in a fleet.
    Off,
    /// A writer: the batch goes into the outbox, to be published.
    Outbox { hash_after: bool },
    /// A replica: the batch came at this stream sequence.
    Applied { stream_seq: u64 },
}

/// A committed batch: its journal sequence numbers and, on a writer, its outbox key.
#[derive(Debug, Clone, Default)]
pub struct Committed {
    pub seqs: Vec<u64>,
    pub outbox_key: Option<u64>,
}

/// Running view totals, rebuilt from the view metadata at open and maintained on every write, so statistics
/// never scan the view store.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViewTotals {
    pub views: u64,
    pub bytes: u64,
    /// Views whose crop came without depth.
    pub rgb_only: u64,
    /// Per (category, instance): views and bytes.
    pub per_label: std::collections::BTreeMap<(String, Option<String>), (u64, u64)>,
}

impl ViewTotals {
    fn add(&mut self, meta: &ViewMeta) {
        self.views += 1;
        self.bytes += meta.bytes;
        self.rgb_only += u64::from(!meta.depth);
        let e = self
            .per_label
            .entry((meta.label.category.clone(), meta.label.instance.clone()))
            .or_default();
        e.0 += 1;
        e.1 += meta.bytes;
    }

    fn remove(&mut self, meta: &ViewMeta) {
        self.views = self.views.saturating_sub(1);
        self.bytes = self.bytes.saturating_sub(meta.bytes);
        self.rgb_only = self.rgb_only.saturating_sub(u64::from(!meta.depth));
        let key = (meta.label.category.clone(), meta.label.instance.clone());
        if let Some(e) = self.per_label.get_mut(&key) {
            e.0 = e.0.saturating_sub(1);
            e.1 = e.1.saturating_sub(meta.bytes);
            if e.0 == 0 {
                self.per_label.remove(&key);
            }
        }
    }
}

/// Default bound of the calibration evidence ring.
pub const DEFAULT_EVIDENCE_CAPACITY: usize = 2048;

#[derive(Clone)]
pub struct LearnerStore {
    store: Store,
    global: sled::Tree,
    nodes: sled::Tree,
    journal: sled::Tree,
    views: sled::Tree,
    view_meta: sled::Tree,
    view_files: ViewFiles,
    counters: sled::Tree,
    meta: sled::Tree,
    fleet: FleetStore,
    unknowns: UnknownStore,
    evidence: EvidenceStore,
    audit: AuditStore,
    totals: std::sync::Arc<parking_lot::Mutex<ViewTotals>>,
}

/// What opening finds: the last checkpoint (if any) and the journal entries after it.
pub struct Recovered {
    pub checkpoint: Option<Snapshot>,
    pub journal: Vec<(u64, JournalEntry)>,
}

fn unwrap_tx(e: TransactionError<Error>) -> Error {
    match e {
        TransactionError::Abort(e) => e,
        TransactionError::Storage(e) => Error::Storage(e.to_string()),
    }
}

impl LearnerStore {
    pub fn open(store: &Store) -> Result<Self> {
        Self::open_with(store, DEFAULT_EVIDENCE_CAPACITY)
    }

    /// As [`LearnerStore::open`], keeping at most `evidence_capacity` calibration samples.
    pub fn open_with(store: &Store, evidence_capacity: usize) -> Result<Self> {
        let view_meta = store.tree(VIEW_META_TREE)?;
        let mut totals = ViewTotals::default();
        let mut ids = std::collections::HashSet::new();
        for entry in view_meta.iter() {
            let (key, raw) = entry?;
            ids.insert(key_id(&key)?);
            totals.add(&decode(&raw)?);
        }
        let view_files = ViewFiles::open(store.path())?;
        let swept = view_files.sweep(&ids)?;
        if swept > 0 {
            tracing::info!(
                files = swept,
                "removed crop files no stored view names (left by a crash)"
            );
        }
        Ok(Self {
            store: store.clone(),
            global: store.tree(GLOBAL_TREE)?,
            nodes: store.tree(NODES_TREE)?,
            journal: store.tree(JOURNAL_TREE)?,
            views: store.tree(VIEWS_TREE)?,
            view_meta,
            view_files,
            counters: store.tree(COUNTERS_TREE)?,
            meta: store.tree(META_TREE)?,
            fleet: FleetStore::open(store)?,
            unknowns: UnknownStore::open(store)?,
            evidence: EvidenceStore::open(store, evidence_capacity)?,
            audit: AuditStore::open(store)?,
            totals: std::sync::Arc::new(parking_lot::Mutex::new(totals)),
        })
    }

    pub fn unknowns(&self) -> &UnknownStore {
        &self.unknowns
    }

    pub fn evidence(&self) -> &EvidenceStore {
        &self.evidence
    }

    pub fn audit(&self) -> &AuditStore {
        &self.audit
    }

    pub fn fleet(&self) -> &FleetStore {
        &self.fleet
    }

    /// Stored views in total and per label, without reading the store.
    pub fn view_totals(&self) -> ViewTotals {
        self.totals.lock().clone()
    }

    /// Stored views in total, from the running totals.
    pub fn stored_views(&self) -> u64 {
        self.totals.lock().views
    }

    /// Whether every stored view came with depth (and there is at least one).
    pub fn all_views_have_depth(&self) -> bool {
        let totals = self.totals.lock();
        totals.views > 0 && totals.rgb_only == 0
    }

    /// Recounts the view metadata; what [`LearnerStore::view_totals`] must equal.
    pub fn count_views(&self) -> Result<ViewTotals> {
        let mut totals = ViewTotals::default();
        for (_, meta) in self.view_metas()? {
            totals.add(&meta);
        }
        Ok(totals)
    }

    /// A fresh id for a view; unique across restarts.
    pub fn new_view_id(&self) -> Result<u64> {
        // A store that was a fleet replica holds views under its writer's ids, which its own counter knows
        // nothing of; once promoted to writer it must not give one of them out again.
        loop {
            let id = self.store.generate_id()?;
            if !self.view_meta.contains_key(view_key(id))? {
                return Ok(id);
            }
        }
    }

    /// Writes journal entries, new views and everything `alongside` atomically, then flushes. Returns the
    /// sequence numbers given to the entries.
    pub fn append(
        &self,
        entries: &[JournalEntry],
        new_views: &[NewView],
        alongside: &Alongside,
    ) -> Result<Vec<u64>> {
        Ok(self
            .commit(entries, new_views, alongside, FleetWrite::Off)?
            .seqs)
    }

    /// As [`LearnerStore::append`], also writing what `fleet` says in the same transaction: an outbox record
    /// on a writer, the stream position on a replica.
    pub fn commit(
        &self,
        entries: &[JournalEntry],
        new_views: &[NewView],
        alongside: &Alongside,
        fleet: FleetWrite,
    ) -> Result<Committed> {
        let mut seqs = Vec::with_capacity(entries.len());
        let mut encoded = Vec::with_capacity(entries.len());
        for entry in entries {
            seqs.push(self.store.generate_id()?);
            encoded.push(encode(entry)?);
        }
        let mut crops = Vec::with_capacity(new_views.len());
        let mut views = Vec::with_capacity(new_views.len());
        let mut outbound_views = Vec::new();
        for v in new_views {
            let (record, crop) = v.view.split();
            views.push((v.id, encode(&record)?, encode(&v.view.meta())?));
            crops.push((v.id, crop));
            if matches!(fleet, FleetWrite::Outbox { .. }) {
                outbound_views.push((v.id, record));
            }
        }
        // The outbox key orders records as they commit: the first entry's sequence number, or a fresh id.
        let outbox = match fleet {
            FleetWrite::Outbox { hash_after } => {
                let key = match seqs.first() {
                    Some(seq) => *seq,
                    None => self.store.generate_id()?,
                };
                let record = FleetRecord {
                    entries: entries.to_vec(),
                    views: outbound_views,
                    removed_views: alongside.removed_views.clone(),
                    counters: alongside.counters.clone(),
                    evidence: alongside.evidence.clone(),
                    temperature: alongside.temperature,
                    hash_after,
                    committed_at_ms: unix_millis(),
                };
                Some((key, encode(&record)?))
            }
            _ => None,
        };
        let applied = match fleet {
            FleetWrite::Applied { stream_seq } => Some(stream_seq),
            _ => None,
        };
        let mut removed_metas = Vec::with_capacity(alongside.removed_views.len());
        for id in &alongside.removed_views {
            if let Some(raw) = self.view_meta.get(view_key(*id))? {
                removed_metas.push(decode::<ViewMeta>(&raw)?);
            }
        }
        let mut evidence_ring = self.evidence.lock();
        // A batch larger than the ring keeps only its newest records, so the tree never outgrows the bound.
        let added = &alongside.evidence
            [alongside.evidence.len() - alongside.evidence.len().min(evidence_ring.capacity)..];
        let evicted = evidence_ring.evictions(added.len());
        let mut evidence = Vec::with_capacity(added.len());
        for record in added {
            evidence.push((self.store.generate_id()?, encode(record)?));
        }
        let audit = match &alongside.audit {
            Some(note) => Some(self.audit.prepare(note, seqs.first().copied())?),
            None => None,
        };
        // Crop files first: a crash before the commit leaves orphans the next open sweeps.
        self.view_files.write_all(&crops)?;
        let written = || crops.iter().map(|(id, _)| *id);
        let answered: Vec<UnknownMeta> = match (
            &self.journal,
            &self.views,
            &self.view_meta,
            self.unknowns.meta_tree(),
            self.unknowns.crops_tree(),
            &self.counters,
            self.evidence.tree(),
            self.audit.tree(),
            &self.meta,
            self.fleet.tree(),
        )
            .transaction(
                |(
                    journal,
                    views_tx,
                    meta_tx,
                    unknown_meta,
                    unknown_crops,
                    counters,
                    evidence_tx,
                    audit_tx,
                    store_meta,
                    fleet_tx,
                )| {
                    let mut answered = Vec::with_capacity(alongside.answered_unknowns.len());
                    for id in &alongside.answered_unknowns {
                        let Some(raw) = unknown_meta.remove(&view_key(*id))? else {
                            return Err(ConflictableTransactionError::Abort(not_found(*id)));
                        };
                        unknown_crops.remove(&view_key(*id))?;
                        answered.push(raw);
                    }
                    for (seq, bytes) in seqs.iter().zip(&encoded) {
                        journal.insert(&seq.to_be_bytes(), bytes.as_slice())?;
                    }
                    for (id, view, meta) in &views {
                        views_tx.insert(&view_key(*id), view.as_slice())?;
                        meta_tx.insert(&view_key(*id), meta.as_slice())?;
                    }
                    for id in &alongside.removed_views {
                        views_tx.remove(&view_key(*id))?;
                        meta_tx.remove(&view_key(*id))?;
                    }
                    for key in &alongside.counters {
                        bump_in(counters, key, 1)?;
                    }
                    // Every batch that changes what answers are computed from is a new generation of
                    // knowledge (on a replica too, which commits the writer's batches one for one).
                    if !entries.is_empty() || alongside.temperature.is_some() {
                        bump_in(counters, KNOWLEDGE_GENERATION, 1)?;
                    }
                    for key in &evicted {
                        evidence_tx.remove(&view_key(*key))?;
                    }
                    for (key, bytes) in &evidence {
                        evidence_tx.insert(&view_key(*key), bytes.as_slice())?;
                    }
                    if let Some((key, bytes)) = &audit {
                        audit_tx.insert(key, bytes.as_slice())?;
                    }
                    if let Some(t) = alongside.temperature {
                        store_meta.insert(TEMPERATURE_KEY, &t.to_be_bytes())?;
                    }
                    if let Some((key, bytes)) = &outbox {
                        fleet_tx.insert(&outbox_key(*key), bytes.as_slice())?;
                    }
                    if let Some(seq) = applied {
                        fleet_tx.insert(APPLIED_KEY, &seq.to_be_bytes())?;
                    }
                    Ok::<_, ConflictableTransactionError<Error>>(answered)
                },
            ) {
            Ok(answered) => answered,
            Err(e) => {
                self.view_files.remove(written());
                return Err(unwrap_tx(e));
            }
        }
        .iter()
        .map(|raw| decode(raw))
        .collect::<Result<_>>()?;
        // A replica's batch needs no flush of its own: the transaction is atomic, and one lost in a crash
        // comes again from the stream, whose position it carries.
        if !matches!(fleet, FleetWrite::Applied { .. }) {
            self.store.flush()?;
        }
        self.audit.inserted(usize::from(audit.is_some()))?;
        // Only once the removal is durable: a crash before this leaves orphans, never a record without its file.
        if !alongside.removed_views.is_empty() {
            self.view_files
                .remove(alongside.removed_views.iter().copied());
        }
        evidence_ring.apply(
            &evicted,
            evidence
                .iter()
                .map(|(k, _)| *k)
                .zip(added.iter().cloned())
                .collect(),
        );
        drop(evidence_ring);
        {
            let mut totals = self.totals.lock();
            for meta in &removed_metas {
                totals.remove(meta);
            }
            for v in new_views {
                totals.add(&v.view.meta());
            }
        }
        self.unknowns
            .answered(&answered.iter().map(|m| m.digest).collect::<Vec<_>>());
        Ok(Committed {
            seqs,
            outbox_key: outbox.map(|(key, _)| key),
        })
    }

    pub fn recover(&self) -> Result<Recovered> {
        let checkpoint_seq = match self.global.get(CHECKPOINT_SEQ_KEY)? {
            Some(raw) => Some(key_id(&raw)?),
            None => None,
        };
        let checkpoint = match self.global.get(GLOBAL_KEY)? {
            None => None,
            Some(global) => {
                let global: GlobalState = decode(&global)?;
                let metric: Option<WhitenState> = match self.global.get(METRIC_KEY)? {
                    Some(raw) => decode(&raw)?,
                    None => None,
                };
                let mut nodes = Vec::with_capacity(self.nodes.len());
                for entry in self.nodes.iter() {
                    let (_, raw) = entry?;
                    nodes.push(decode::<NodeRecord>(&raw)?);
                }
                Some(Snapshot {
                    global,
                    metric,
                    nodes,
                })
            }
        };
        let mut journal = Vec::new();
        for entry in self.journal.iter() {
            let (key, raw) = entry?;
            let seq = key_id(&key)?;
            // Entries the checkpoint already includes may survive a crash between checkpoint and truncation.
            if checkpoint_seq.is_some_and(|done| seq <= done) {
                continue;
            }
            journal.push((seq, decode::<JournalEntry>(&raw)?));
        }
        Ok(Recovered {
            checkpoint,
            journal,
        })
    }

    /// Writes a checkpoint covering the journal up to `upto_seq`, then drops those entries.
    pub fn checkpoint(
        &self,
        global: &GlobalState,
        metric: Option<&WhitenState>,
        upserts: &[NodeRecord],
        removed: &[NodeId],
        upto_seq: u64,
    ) -> Result<()> {
        let global = encode(global)?;
        let metric = encode(&metric)?;
        let upserts = upserts
            .iter()
            .map(|r| Ok((r.node.id, encode(r)?)))
            .collect::<Result<Vec<_>>>()?;
        (&self.global, &self.nodes)
            .transaction(|(global_tx, nodes_tx)| {
                for (id, bytes) in &upserts {
                    nodes_tx.insert(&id.to_be_bytes(), bytes.as_slice())?;
                }
                for id in removed {
                    nodes_tx.remove(&id.to_be_bytes())?;
                }
                global_tx.insert(GLOBAL_KEY, global.as_slice())?;
                global_tx.insert(METRIC_KEY, metric.as_slice())?;
                global_tx.insert(CHECKPOINT_SEQ_KEY, &upto_seq.to_be_bytes())?;
                Ok::<_, ConflictableTransactionError<Error>>(())
            })
            .map_err(unwrap_tx)?;
        self.store.flush()?;
        let mut batch = sled::Batch::default();
        for entry in self.journal.range(..=upto_seq.to_be_bytes()) {
            let (key, _) = entry?;
            batch.remove(key);
        }
        self.journal.apply_batch(batch)?;
        self.store.flush()?;
        Ok(())
    }

    /// Drops the network (checkpoint and journal), keeping the views; the start of a rebuild.
    /// Calibration evidence goes too: its distances were measured in the old feature space.
    pub fn reset(&self) -> Result<()> {
        let mut ring = self.evidence.lock();
        for tree in [
            &self.global,
            &self.nodes,
            &self.journal,
            self.evidence.tree(),
        ] {
            tree.clear()?;
        }
        let evicted: Vec<u64> = ring.records.iter().map(|(k, _)| *k).collect();
        ring.apply(&evicted, Vec::new());
        self.meta.remove(OPEN_SET_KEY)?;
        self.store.flush()
    }

    /// Rewrites stored views in place (same ids), e.g. with re-extracted features.
    pub fn replace_views(&self, views: &[(u64, StoredView)]) -> Result<()> {
        let mut totals = self.totals.lock();
        for chunk in views.chunks(256) {
            let mut records = sled::Batch::default();
            let mut metas = sled::Batch::default();
            let mut crops = Vec::with_capacity(chunk.len());
            for (id, view) in chunk {
                if let Some(raw) = self.view_meta.get(view_key(*id))? {
                    totals.remove(&decode(&raw)?);
                }
                totals.add(&view.meta());
                let (record, crop) = view.split();
                records.insert(&view_key(*id), encode(&record)?);
                metas.insert(&view_key(*id), encode(&view.meta())?);
                crops.push((*id, crop));
            }
            // Same ids, so each file is replaced atomically by its rename; the crops are durable before the
            // records that describe them change.
            for (id, crop) in &crops {
                self.view_files.write(*id, crop)?;
            }
            self.view_files.sync()?;
            self.views.apply_batch(records)?;
            self.view_meta.apply_batch(metas)?;
        }
        self.store.flush()
    }

    /// Everything a replica needs beside `snapshot` to start where this store stands: the views (without
    /// crops), the calibration evidence, the counters and the fitted temperature.
    pub fn export_bundle(&self, snapshot: Snapshot) -> Result<Bundle> {
        let mut views = Vec::with_capacity(self.views.len());
        for entry in self.views.iter() {
            let (key, raw) = entry?;
            views.push((key_id(&key)?, decode::<ViewRecord>(&raw)?));
        }
        let mut counters = Vec::new();
        for entry in self.counters.iter() {
            let (key, raw) = entry?;
            if let Ok(value) = <[u8; 8]>::try_from(raw.as_ref()) {
                counters.push((
                    String::from_utf8_lossy(&key).into_owned(),
                    u64::from_be_bytes(value),
                ));
            }
        }
        let temperature = self
            .meta
            .get(TEMPERATURE_KEY)?
            .and_then(|raw| <[u8; 4]>::try_from(raw.as_ref()).ok())
            .map(f32::from_be_bytes);
        Ok(Bundle {
            snapshot,
            views,
            evidence: self.evidence.snapshot().1,
            counters,
            temperature,
            open_set: self.meta.get(OPEN_SET_KEY)?.map(|v| v.to_vec()),
        })
    }

    /// The encoded open-set model last persisted by [`LearnerStore::set_open_set`].
    pub fn open_set(&self) -> Result<Option<Vec<u8>>> {
        Ok(self.meta.get(OPEN_SET_KEY)?.map(|v| v.to_vec()))
    }

    /// Persists the encoded open-set model, durably: it is written before the batch that made it is
    /// acknowledged.
    pub fn set_open_set(&self, encoded: &[u8]) -> Result<()> {
        self.meta.insert(OPEN_SET_KEY, encoded)?;
        self.store.flush()
    }

    /// Replaces the learner's state with `bundle` (a replica starting over), positioned at `stream_seq`.
    /// Views whose crops are `None` were forgotten on the writer since and are left out. Open the store anew
    /// afterwards: the running totals and the evidence ring are those of the state replaced.
    pub fn install_bundle(
        &self,
        bundle: Bundle,
        crops: Vec<Option<ViewCrops>>,
        stream_seq: u64,
    ) -> Result<()> {
        for tree in [
            &self.global,
            &self.nodes,
            &self.journal,
            &self.views,
            &self.view_meta,
            &self.counters,
            self.evidence.tree(),
        ] {
            tree.clear()?;
        }
        let Bundle {
            snapshot,
            views,
            evidence,
            counters,
            temperature,
            open_set,
        } = bundle;
        let mut kept = Vec::with_capacity(views.len());
        for ((id, record), crop) in views.into_iter().zip(crops) {
            if let Some(crop) = crop {
                kept.push((id, StoredView::join(record, crop)));
            }
        }
        self.replace_views(&kept)?;
        let mut batch = sled::Batch::default();
        for record in &evidence {
            batch.insert(&self.store.generate_id()?.to_be_bytes(), encode(record)?);
        }
        self.evidence.tree().apply_batch(batch)?;
        let mut batch = sled::Batch::default();
        for (key, value) in &counters {
            batch.insert(key.as_bytes(), &value.to_be_bytes());
        }
        self.counters.apply_batch(batch)?;
        match temperature {
            Some(t) => self.meta.insert(TEMPERATURE_KEY, &t.to_be_bytes())?,
            None => self.meta.remove(TEMPERATURE_KEY)?,
        };
        match open_set {
            Some(m) => self.meta.insert(OPEN_SET_KEY, m)?,
            None => self.meta.remove(OPEN_SET_KEY)?,
        };
        let records: Vec<NodeRecord> = snapshot.nodes;
        self.checkpoint(&snapshot.global, snapshot.metric.as_ref(), &records, &[], 0)?;
        self.fleet.set_applied(stream_seq)
    }

    /// Ids of the node records in the last checkpoint.
    pub fn stored_node_ids(&self) -> Result<Vec<NodeId>> {
        self.nodes.iter().keys().map(|k| key_id(&k?)).collect()
    }

    pub fn journal_len(&self) -> usize {
        self.journal.len()
    }

    /// A stored view's record (label and features) without its crops, which live in files of their own.
    pub fn view_record(&self, id: u64) -> Result<Option<ViewRecord>> {
        self.views
            .get(view_key(id))?
            .map(|raw| decode::<ViewRecord>(&raw))
            .transpose()
    }

    /// The knowledge generation: committed batches that changed the network, over the store's life. It is a
    /// counter bumped in each batch's own transaction, so it survives a crash exactly as the batch does, and
    /// replicas and bundles carry it like every other counter.
    pub fn knowledge_generation(&self) -> Result<u64> {
        Ok(self
            .counters
            .get(KNOWLEDGE_GENERATION)?
            .and_then(|raw| <[u8; 8]>::try_from(raw.as_ref()).ok())
            .map_or(0, u64::from_be_bytes))
    }

    pub fn view(&self, id: u64) -> Result<Option<StoredView>> {
        match self.views.get(view_key(id))? {
            Some(raw) => {
                let record: ViewRecord = decode(&raw)?;
                Ok(Some(StoredView::join(record, self.view_files.read(id)?)))
            }
            None => Ok(None),
        }
    }

    /// A stored view's crops, `None` when there is no such view.
    pub fn view_crops(&self, id: u64) -> Result<Option<ViewCrops>> {
        if !self.views.contains_key(view_key(id))? {
            return Ok(None);
        }
        match self.view_files.read(id) {
            Ok(crops) => Ok(Some(crops)),
            // Forgotten between the two reads.
            Err(_) if !self.views.contains_key(view_key(id))? => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Every view's id and metadata, in id order.
    pub fn view_metas(&self) -> Result<Vec<(u64, super::views::ViewMeta)>> {
        let mut out = Vec::with_capacity(self.view_meta.len());
        for entry in self.view_meta.iter() {
            let (key, raw) = entry?;
            out.push((key_id(&key)?, decode(&raw)?));
        }
        Ok(out)
    }

    pub fn view_count(&self) -> usize {
        self.view_meta.len()
    }
}
