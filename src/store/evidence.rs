//! Held-out calibration evidence: a bounded ring of views whose true label the service learned after the
//! learner had scored them (corrections, labelled unknowns, teaching-session captures scored by the network as
//! it was before the session). Written in the learner's journal transaction together with the learning it
//! came with, so evidence exists exactly when its label was learned. Kept in memory too: it is small (bounded)
//! and read on every statistics call.

use std::collections::VecDeque;
use std::sync::Arc;

use parking_lot::{Mutex, MutexGuard};
use serde::{Deserialize, Serialize};

use super::views::{decode, key_id};
use super::Store;
use crate::engine::observe::DistanceSample;
use crate::error::Result;

pub const EVIDENCE_TREE: &str = "calibration_evidence";

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum EvidenceSource {
    Correction,
    Unknown,
    Teach,
}

/// One held-out view as the learner scored it. The distances describe the network at `created_at`; a network
/// that has learned since would score the view differently.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvidenceRecord {
    pub sample: DistanceSample,
    pub source: EvidenceSource,
    pub created_at: u64,
}

#[derive(Clone)]
pub struct EvidenceStore {
    tree: sled::Tree,
    ring: Arc<Mutex<Ring>>,
}

pub struct Ring {
    pub capacity: usize,
    /// Oldest first, with the key each record is stored under.
    pub records: VecDeque<(u64, EvidenceRecord)>,
    /// Bumped on every change, so derived reports can be cached.
    pub version: u64,
}

impl Ring {
    /// Keys to drop so that `adding` more records fit.
    pub fn evictions(&self, adding: usize) -> Vec<u64> {
        let over = (self.records.len() + adding).saturating_sub(self.capacity);
        self.records.iter().take(over).map(|(k, _)| *k).collect()
    }

    /// Mirrors a committed write.
    pub fn apply(&mut self, evicted: &[u64], added: Vec<(u64, EvidenceRecord)>) {
        for _ in evicted {
            self.records.pop_front();
        }
        self.records.extend(added);
        while self.records.len() > self.capacity {
            self.records.pop_front();
        }
        self.version += 1;
    }
}

impl EvidenceStore {
    /// Loads the ring; records beyond `capacity` (after the capacity was lowered) are dropped, oldest first.
    pub fn open(store: &Store, capacity: usize) -> Result<Self> {
        let tree = store.tree(EVIDENCE_TREE)?;
        let mut records = VecDeque::new();
        for entry in tree.iter() {
            let (key, raw) = entry?;
            records.push_back((key_id(&key)?, decode::<EvidenceRecord>(&raw)?));
        }
        let mut batch = sled::Batch::default();
        let mut trimmed = 0;
        while records.len() > capacity {
            if let Some((key, _)) = records.pop_front() {
                batch.remove(&key.to_be_bytes());
                trimmed += 1;
            }
        }
        if trimmed > 0 {
            tree.apply_batch(batch)?;
            store.flush()?;
        }
        Ok(Self {
            tree,
            ring: Arc::new(Mutex::new(Ring {
                capacity,
                records,
                version: 0,
            })),
        })
    }

    pub fn tree(&self) -> &sled::Tree {
        &self.tree
    }

    /// The ring, locked; writers hold it across their transaction so the mirror stays in step.
    pub fn lock(&self) -> MutexGuard<'_, Ring> {
        self.ring.lock()
    }

    /// The samples and the ring's version.
    pub fn snapshot(&self) -> (u64, Vec<EvidenceRecord>) {
        let ring = self.ring.lock();
        (
            ring.version,
            ring.records.iter().map(|(_, r)| r.clone()).collect(),
        )
    }

    pub fn len(&self) -> usize {
        self.ring.lock().records.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
