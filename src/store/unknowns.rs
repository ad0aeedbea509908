//! The unknown queue: crops the learner could not place, kept (bounded, oldest evicted first) until a tutor
//! labels or dismisses them. Ids come from sled's id generator, so key order is arrival order across restarts.
//!
//! Removal by labelling is not done here: it happens inside the learner's journal transaction
//! ([`super::learner::LearnerStore::append`]), so an acknowledged label is learned exactly once.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use parking_lot::Mutex;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use sled::transaction::{ConflictableTransactionError, Transactional};

use super::counters::{bump_in, COUNTERS_TREE, UNKNOWNS_DISMISSED, UNKNOWNS_EVICTED};
use super::views::{decode, encode, key_id, view_key, StoredImage};
use super::Store;
use crate::error::{Error, Result};

pub const UNKNOWN_META_TREE: &str = "unknown_meta";
pub const UNKNOWN_CROPS_TREE: &str = "unknown_crops";

/// Where an unknown came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum UnknownSource {
    Classify,
    /// The most informative view (0-based index) of an observation session that ended unsure.
    Observation {
        session: String,
        view: u32,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredScore {
    pub category: String,
    pub instance: Option<String>,
    pub confidence: f64,
}

/// What the learner answered when the crop was queued.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredPrediction {
    /// Empty when the learner knew nothing.
    pub category: String,
    pub instance: Option<String>,
    pub confidence: f64,
    pub novelty: Option<f64>,
    pub top_k: Vec<StoredScore>,
}

/// The small per-entry record listings read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnknownMeta {
    pub created_at: u64,
    /// When the same crop was last queued again (equal to `created_at` until then).
    pub last_seen: u64,
    /// How often this exact crop was queued.
    pub seen: u32,
    pub source: UnknownSource,
    pub prediction: StoredPrediction,
    /// Feature model the stored vector comes from.
    pub model_id: String,
    pub digest: [u8; 32],
    /// Crop plus feature bytes.
    pub bytes: u64,
}

/// The crop as it came, and its fused feature vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnknownCrop {
    pub rgb: StoredImage,
    pub depth: Option<StoredImage>,
    pub mask: Option<StoredImage>,
    pub features: Vec<f32>,
}

impl UnknownCrop {
    /// Content hash of the images, so the same crop posted again is one entry.
    pub fn digest(&self) -> [u8; 32] {
        let mut hash = Sha256::new();
        for image in [Some(&self.rgb), self.depth.as_ref(), self.mask.as_ref()] {
            match image {
                None => hash.update([0u8]),
                Some(StoredImage::Encoded(bytes)) => {
                    hash.update([1u8]);
                    hash.update((bytes.len() as u64).to_be_bytes());
                    hash.update(bytes);
                }
                Some(StoredImage::Raw {
                    width,
                    height,
                    channels,
                    data,
                }) => {
                    hash.update([2u8]);
                    hash.update(width.to_be_bytes());
                    hash.update(height.to_be_bytes());
                    hash.update([*channels]);
                    hash.update((data.len() as u64).to_be_bytes());
                    hash.update(data);
                }
            }
        }
        hash.finalize().into()
    }

    pub fn bytes(&self) -> u64 {
        (self.rgb.len()
            + self.depth.as_ref().map_or(0, StoredImage::len)
            + self.mask.as_ref().map_or(0, StoredImage::len)
            + self.features.len() * 4) as u64
    }
}

/// What queueing did.
#[derive(Debug, Clone, PartialEq)]
pub struct Queued {
    pub id: u64,
    /// The same crop was already queued; its entry was refreshed instead of adding one.
    pub duplicate: bool,
    pub evicted: usize,
}

#[derive(Clone)]
pub struct UnknownStore {
    store: Store,
    meta: sled::Tree,
    crops: sled::Tree,
    counters: sled::Tree,
    /// Digest → id of the queued crops. Serialises queue writers; entries may go stale when the learner removes
    /// a labelled one, so every hit is checked against the tree.
    by_digest: Arc<Mutex<HashMap<[u8; 32], u64>>>,
    /// Queue changes since open (queued, seen again, labelled, dismissed, evicted), for live front-ends: the
    /// length alone misses one crop leaving as another arrives.
    changes: Arc<AtomicU64>,
}

fn unwrap_tx(e: sled::transaction::TransactionError<Error>) -> Error {
    match e {
        sled::transaction::TransactionError::Abort(e) => e,
        sled::transaction::TransactionError::Storage(e) => Error::Storage(e.to_string()),
    }
}

pub fn not_found(id: u64) -> Error {
    Error::UnknownNotFound(format!(
        "no queued unknown {id} (labelled, dismissed or evicted)"
    ))
}

impl UnknownStore {
    pub fn open(store: &Store) -> Result<Self> {
        let meta = store.tree(UNKNOWN_META_TREE)?;
        let mut by_digest = HashMap::new();
        for entry in meta.iter() {
            let (key, raw) = entry?;
            let record: UnknownMeta = decode(&raw)?;
            by_digest.insert(record.digest, key_id(&key)?);
        }
        Ok(Self {
            store: store.clone(),
            crops: store.tree(UNKNOWN_CROPS_TREE)?,
            counters: store.tree(COUNTERS_TREE)?,
            meta,
            by_digest: Arc::new(Mutex::new(by_digest)),
            changes: Arc::new(AtomicU64::new(0)),
        })
    }

    /// Changes to the queue since the store opened.
    pub fn changes(&self) -> u64 {
        self.changes.load(Ordering::Relaxed)
    }

    fn changed(&self) {
        self.changes.fetch_add(1, Ordering::Relaxed);
    }

    pub fn meta_tree(&self) -> &sled::Tree {
        &self.meta
    }

    pub fn crops_tree(&self) -> &sled::Tree {
        &self.crops
    }

    /// Queues a crop, evicting the oldest entries beyond `capacity` in the same transaction. A crop already
    /// queued (same bytes) is counted as seen again instead. Durable on return.
    pub fn push(
        &self,
        mut meta: UnknownMeta,
        crop: UnknownCrop,
        capacity: usize,
    ) -> Result<Queued> {
        if capacity == 0 {
            return Err(Error::Internal(
                "the unknown queue is disabled (capacity 0)".into(),
            ));
        }
        meta.digest = crop.digest();
        meta.bytes = crop.bytes();
        let mut by_digest = self.by_digest.lock();
        if let Some(&id) = by_digest.get(&meta.digest) {
            if let Some(raw) = self.meta.get(view_key(id))? {
                let mut existing: UnknownMeta = decode(&raw)?;
                existing.seen = existing.seen.saturating_add(1);
                existing.last_seen = meta.created_at;
                self.meta.insert(view_key(id), encode(&existing)?)?;
                self.changed();
                self.store.flush()?;
                return Ok(Queued {
                    id,
                    duplicate: true,
                    evicted: 0,
                });
            }
            by_digest.remove(&meta.digest);
        }
        let len = self.meta.len();
        let evict: Vec<(sled::IVec, UnknownMeta)> = self
            .meta
            .iter()
            .take((len + 1).saturating_sub(capacity))
            .map(|e| {
                let (k, v) = e?;
                Ok((k, decode(&v)?))
            })
            .collect::<Result<_>>()?;
        let id = self.store.generate_id()?;
        let meta_bytes = encode(&meta)?;
        let crop_bytes = encode(&crop)?;
        (&self.meta, &self.crops, &self.counters)
            .transaction(|(meta_tx, crops_tx, counters_tx)| {
                for (key, _) in &evict {
                    meta_tx.remove(key)?;
                    crops_tx.remove(key)?;
                }
                if !evict.is_empty() {
                    bump_in(counters_tx, UNKNOWNS_EVICTED, evict.len() as u64)?;
                }
                meta_tx.insert(&view_key(id), meta_bytes.as_slice())?;
                crops_tx.insert(&view_key(id), crop_bytes.as_slice())?;
                Ok::<_, ConflictableTransactionError<Error>>(())
            })
            .map_err(unwrap_tx)?;
        self.changed();
        self.store.flush()?;
        for (_, old) in &evict {
            by_digest.remove(&old.digest);
        }
        by_digest.insert(meta.digest, id);
        Ok(Queued {
            id,
            duplicate: false,
            evicted: evict.len(),
        })
    }

    /// Newest first: up to `limit` entries older than `before` (all when `None`).
    pub fn list(&self, limit: usize, before: Option<u64>) -> Result<Vec<(u64, UnknownMeta)>> {
        let range = match before {
            Some(b) => self.meta.range(..view_key(b)),
            None => self.meta.range::<&[u8], _>(..),
        };
        range
            .rev()
            .take(limit)
            .map(|e| {
                let (k, v) = e?;
                Ok((key_id(&k)?, decode(&v)?))
            })
            .collect()
    }

    /// Entries queued; bounded by the capacity, so counting is cheap.
    pub fn len(&self) -> usize {
        self.meta.len()
    }

    pub fn is_empty(&self) -> bool {
        self.meta.is_empty()
    }

    pub fn get(&self, id: u64) -> Result<Option<UnknownMeta>> {
        self.meta.get(view_key(id))?.map(|v| decode(&v)).transpose()
    }

    pub fn crop(&self, id: u64) -> Result<Option<UnknownCrop>> {
        self.crops
            .get(view_key(id))?
            .map(|v| decode(&v))
            .transpose()
    }

    /// Drops an entry without learning it.
    pub fn dismiss(&self, id: u64) -> Result<UnknownMeta> {
        let mut by_digest = self.by_digest.lock();
        let removed = (&self.meta, &self.crops, &self.counters)
            .transaction(|(meta_tx, crops_tx, counters_tx)| {
                let Some(raw) = meta_tx.remove(&view_key(id))? else {
                    return Err(ConflictableTransactionError::Abort(not_found(id)));
                };
                crops_tx.remove(&view_key(id))?;
                bump_in(counters_tx, UNKNOWNS_DISMISSED, 1)?;
                Ok(raw)
            })
            .map_err(unwrap_tx)?;
        self.changed();
        self.store.flush()?;
        let meta: UnknownMeta = decode(&removed)?;
        by_digest.remove(&meta.digest);
        Ok(meta)
    }

    /// Forgets the digest of an entry the learner removed (labelled), so the same crop can be queued again.
    pub fn answered(&self, digests: &[[u8; 32]]) {
        let mut by_digest = self.by_digest.lock();
        for d in digests {
            by_digest.remove(d);
        }
        if !digests.is_empty() {
            self.changed();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::learner::{Alongside, JournalEntry, LearnerStore, NewView};
    use crate::store::views::{StoredView, ViewSource};
    use lore_learner::Label;

    fn meta() -> UnknownMeta {
        UnknownMeta {
            created_at: 1,
            last_seen: 1,
            seen: 1,
            source: UnknownSource::Classify,
            prediction: StoredPrediction {
                category: "cup".into(),
                instance: None,
                confidence: 0.6,
                novelty: Some(1.4),
                top_k: Vec::new(),
            },
            model_id: "m".into(),
            digest: [0; 32],
            bytes: 0,
        }
    }

    fn crop(byte: u8) -> UnknownCrop {
        UnknownCrop {
            rgb: StoredImage::Encoded(vec![byte; 16]),
            depth: None,
            mask: None,
            features: vec![1.0, 0.0],
        }
    }

    #[test]
    fn bounded_deduplicated_and_dismissable() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let queue = UnknownStore::open(&store).unwrap();
        let a = queue.push(meta(), crop(1), 2).unwrap();
        let again = queue.push(meta(), crop(1), 2).unwrap();
        assert_eq!((again.id, again.duplicate), (a.id, true));
        assert_eq!(queue.get(a.id).unwrap().unwrap().seen, 2);
        let b = queue.push(meta(), crop(2), 2).unwrap();
        let c = queue.push(meta(), crop(3), 2).unwrap();
        assert_eq!(c.evicted, 1);
        assert!(queue.get(a.id).unwrap().is_none() && queue.crop(a.id).unwrap().is_none());
        let listed: Vec<u64> = queue
            .list(10, None)
            .unwrap()
            .into_iter()
            .map(|e| e.0)
            .collect();
        assert_eq!(listed, vec![c.id, b.id]);
        assert_eq!(queue.list(10, Some(c.id)).unwrap()[0].0, b.id);
        queue.dismiss(b.id).unwrap();
        assert_eq!(queue.dismiss(b.id).unwrap_err().code(), "unknown_not_found");
        assert_eq!(queue.len(), 1);
        // An evicted crop posted again is a new entry.
        assert!(!queue.push(meta(), crop(1), 2).unwrap().duplicate);
        drop(queue);
        let reopened = UnknownStore::open(&store).unwrap();
        assert_eq!(reopened.len(), 2);
        assert!(reopened.push(meta(), crop(3), 2).unwrap().duplicate);
    }

    #[test]
    fn every_change_of_the_queue_counts_even_when_its_length_stays() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let queue = UnknownStore::open(&store).unwrap();
        let a = queue.push(meta(), crop(1), 8).unwrap();
        assert_eq!(queue.changes(), 1);
        queue.push(meta(), crop(1), 8).unwrap();
        assert_eq!(queue.changes(), 2, "seen again");
        let length = queue.len();
        queue.dismiss(a.id).unwrap();
        queue.push(meta(), crop(2), 8).unwrap();
        assert_eq!(queue.len(), length);
        assert_eq!(queue.changes(), 4, "one left as another came");
        assert!(queue.dismiss(a.id).is_err());
        queue.answered(&[]);
        assert_eq!(queue.changes(), 4, "nothing changed");
    }

    #[test]
    fn answering_an_unknown_commits_with_the_journal_exactly_once() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let learner = LearnerStore::open(&store).unwrap();
        let queued = learner.unknowns().push(meta(), crop(7), 8).unwrap();
        let label = Label::category("horse");
        let entry = JournalEntry::Learn {
            vector: vec![1.0, 0.0],
            label: label.clone(),
        };
        let view = |id| NewView {
            id,
            view: StoredView {
                label: label.clone(),
                source: ViewSource::Unknown { id: queued.id },
                rgb: StoredImage::Encoded(vec![7; 16]),
                depth: None,
                mask: None,
                features: vec![1.0, 0.0],
                model_id: "m".into(),
                created_at: 1,
            },
        };
        let alongside = Alongside {
            answered_unknowns: vec![queued.id],
            counters: vec!["unknowns_labelled".into()],
            ..Alongside::default()
        };
        let first = learner.new_view_id().unwrap();
        learner
            .append(std::slice::from_ref(&entry), &[view(first)], &alongside)
            .unwrap();
        assert!(learner.unknowns().get(queued.id).unwrap().is_none());
        assert_eq!(learner.recover().unwrap().journal.len(), 1);
        // The same answer again aborts everything: no journal entry, no view, no counter.
        let second = learner.new_view_id().unwrap();
        let err = learner
            .append(std::slice::from_ref(&entry), &[view(second)], &alongside)
            .unwrap_err();
        assert_eq!(err.code(), "unknown_not_found");
        assert_eq!(learner.recover().unwrap().journal.len(), 1);
        assert!(learner.view(second).unwrap().is_none());
        // The refused request's crop file was removed again; the committed one's is kept.
        let files = crate::store::view_files::ViewFiles::open(dir.path()).unwrap();
        assert!(!files.path_of(second).exists());
        assert!(files.path_of(first).exists());
        assert_eq!(learner.view_totals(), learner.count_views().unwrap());
        assert_eq!(learner.view_totals().views, 1);
        let counters = crate::store::counters::ServiceCounters::open(&store).unwrap();
        assert_eq!(counters.report().unwrap().unknowns_labelled, 1);
        // The crop can be queued again once its entry was answered.
        assert!(
            !learner
                .unknowns()
                .push(meta(), crop(7), 8)
                .unwrap()
                .duplicate
        );
        // Running totals follow removals too.
        learner
            .append(
                &[JournalEntry::Forget {
                    category: "horse".into(),
                    instance: None,
                }],
                &[],
                &Alongside {
                    removed_views: vec![first],
                    ..Alongside::default()
                },
            )
            .unwrap();
        assert_eq!(learner.view_totals(), learner.count_views().unwrap());
        assert_eq!(learner.view_totals().views, 0);
        assert!(!files.path_of(first).exists());
        drop(learner);
        assert_eq!(LearnerStore::open(&store).unwrap().view_totals().views, 0);
    }
}
