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
use crate::error::Result;
use lore_calibration::DistanceSample;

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
    /// What classify answered for the view then; absent in records written before answers were kept.
    pub answer: Option<AnswerRecord>,
}

/// The confidences an answer carried and whether they were right.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AnswerRecord {
    pub category_confidence: f32,
    pub category_correct: bool,
    /// Only when the true label names an instance.
    pub instance: Option<(f32, bool)>,
}

/// The layout before answers were kept.
#[derive(Deserialize)]
struct LegacyRecord {
    sample: DistanceSample,
    source: EvidenceSource,
    created_at: u64,
}

/// Decodes a stored record in either layout.
fn decode_record(raw: &[u8]) -> Result<EvidenceRecord> {
    decode::<EvidenceRecord>(raw).or_else(|e| {
        decode::<LegacyRecord>(raw)
            .map(|r| EvidenceRecord {
                sample: r.sample,
                source: r.source,
                created_at: r.created_at,
                answer: None,
            })
            .map_err(|_| e)
    })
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
            records.push_back((key_id(&key)?, decode_record(&raw)?));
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::learner::{Alongside, LearnerStore};

    fn record(d: f32) -> EvidenceRecord {
        EvidenceRecord {
            sample: DistanceSample {
                distances: vec![d, 2.0],
                correct: vec![true, false],
            },
            source: EvidenceSource::Correction,
            created_at: 0,
            answer: None,
        }
    }

    #[test]
    fn records_of_the_earlier_layout_still_open() {
        #[derive(Serialize)]
        struct Earlier {
            sample: DistanceSample,
            source: EvidenceSource,
            created_at: u64,
        }
        let old = crate::store::views::encode(&Earlier {
            sample: record(0.3).sample,
            source: EvidenceSource::Teach,
            created_at: 7,
        })
        .unwrap();
        let r = decode_record(&old).unwrap();
        assert_eq!(
            (r.source, r.created_at, r.answer),
            (EvidenceSource::Teach, 7, None)
        );
        let mut now = record(0.4);
        now.answer = Some(AnswerRecord {
            category_confidence: 0.9,
            category_correct: true,
            instance: Some((0.4, false)),
        });
        let raw = crate::store::views::encode(&now).unwrap();
        assert_eq!(decode_record(&raw).unwrap(), now);
    }

    #[test]
    fn the_ring_stays_bounded_in_memory_and_on_disk() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let learner = LearnerStore::open_with(&store, 3).unwrap();
        let write = |records: Vec<EvidenceRecord>| {
            learner
                .append(
                    &[],
                    &[],
                    &Alongside {
                        evidence: records,
                        ..Alongside::default()
                    },
                )
                .unwrap();
        };
        write(vec![record(0.1), record(0.2)]);
        write((3..=7).map(|i| record(i as f32 / 10.0)).collect());
        let (_, kept) = learner.evidence().snapshot();
        let firsts: Vec<f32> = kept.iter().map(|r| r.sample.distances[0]).collect();
        assert_eq!(firsts, vec![0.5, 0.6, 0.7], "the newest stay");
        assert_eq!(learner.evidence().tree().len(), 3);
        write(vec![record(0.8)]);
        assert_eq!(learner.evidence().tree().len(), 3);
        drop(learner);
        let reopened = LearnerStore::open_with(&store, 2).unwrap();
        let (_, kept) = reopened.evidence().snapshot();
        assert_eq!(kept.len(), 2);
        assert_eq!(kept[1].sample.distances[0], 0.8);
        assert_eq!(reopened.evidence().tree().len(), 2);
    }
}
