//! The audit trail: one record per mutation (who, what, on what, when), newest 10,000 kept.
//!
//! A mutation that goes through the learner journal writes its record in the journal's transaction, with the
//! journal sequence number it got, so every journal entry's actor is recoverable (while the record is kept)
//! without changing how journal entries are encoded. The journal is compacted into checkpoints and its
//! bincode encoding has no room for new fields without a migration; the trail outlives compaction and is
//! readable JSON. Other mutations (dismissals, sessions, calibration) write their record on their own.

use std::collections::BTreeMap;
use std::sync::Arc;

use parking_lot::Mutex;
use serde::{Deserialize, Serialize};

use super::views::{key_id, view_key};
use super::Store;
use crate::error::{Error, Result};

pub const AUDIT_TREE: &str = "audit";

/// Records kept; the oldest go first.
pub const AUDIT_CAPACITY: usize = 10_000;

/// What a mutating call says about itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AuditNote {
    pub actor: String,
    pub operation: &'static str,
    pub target: String,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AuditRecord {
    /// Increasing with time.
    pub id: u64,
    /// Unix seconds.
    pub at: u64,
    pub actor: String,
    pub operation: String,
    pub target: String,
    /// The journal sequence number of the (first) entry the mutation wrote, when it wrote one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub journal_seq: Option<u64>,
}

#[derive(Clone)]
pub struct AuditStore {
    db: sled::Db,
    tree: sled::Tree,
    capacity: usize,
    /// Records in the tree (sled's own `len` scans it).
    len: Arc<Mutex<usize>>,
}

impl AuditStore {
    pub fn open(store: &Store) -> Result<Self> {
        Self::open_with(store, AUDIT_CAPACITY)
    }

    pub fn open_with(store: &Store, capacity: usize) -> Result<Self> {
        let tree = store.tree(AUDIT_TREE)?;
        let len = tree.len();
        Ok(Self {
            db: store.db().clone(),
            tree,
            capacity: capacity.max(1),
            len: Arc::new(Mutex::new(len)),
        })
    }

    pub fn tree(&self) -> &sled::Tree {
        &self.tree
    }

    /// The key and encoded record of `note`, to insert (in a transaction or on its own).
    pub fn prepare(
        &self,
        note: &AuditNote,
        journal_seq: Option<u64>,
    ) -> Result<([u8; 8], Vec<u8>)> {
        let record = AuditRecord {
            id: self.db.generate_id()?,
            at: super::unix_seconds(),
            actor: note.actor.clone(),
            operation: note.operation.to_owned(),
            target: note.target.clone(),
            journal_seq,
        };
        let bytes = serde_json::to_vec(&record)
            .map_err(|e| Error::Internal(format!("encoding an audit record failed: {e}")))?;
        Ok((view_key(record.id), bytes))
    }

    /// Counts records inserted in a transaction and drops the oldest beyond the bound.
    pub fn inserted(&self, added: usize) -> Result<()> {
        let mut len = self.len.lock();
        *len += added;
        while *len > self.capacity {
            if self.tree.pop_min()?.is_none() {
                *len = 0;
                break;
            }
            *len -= 1;
        }
        Ok(())
    }

    /// Writes one record on its own. Durable with the caller's next flush.
    pub fn record(&self, note: &AuditNote) -> Result<()> {
        let (key, bytes) = self.prepare(note, None)?;
        self.tree.insert(key, bytes)?;
        self.inserted(1)
    }

    fn decode(raw: &[u8]) -> Result<AuditRecord> {
        serde_json::from_slice(raw)
            .map_err(|e| Error::Storage(format!("audit record is corrupt: {e}")))
    }

    /// Newest first, at most `limit`, only `actor`'s when given, only older than `before` when given.
    pub fn recent(
        &self,
        actor: Option<&str>,
        before: Option<u64>,
        limit: usize,
    ) -> Result<Vec<AuditRecord>> {
        let range = match before {
            Some(id) => self.tree.range(..view_key(id)),
            None => self.tree.range::<&[u8], _>(..),
        };
        let mut out = Vec::new();
        for entry in range.rev() {
            if out.len() >= limit {
                break;
            }
            let (key, raw) = entry?;
            key_id(&key)?;
            let record = Self::decode(&raw)?;
            if actor.is_none_or(|a| a == record.actor) {
                out.push(record);
            }
        }
        Ok(out)
    }

    /// Records kept per actor.
    pub fn per_actor(&self) -> Result<BTreeMap<String, u64>> {
        let mut counts = BTreeMap::new();
        for entry in self.tree.iter() {
            let (_, raw) = entry?;
            *counts.entry(Self::decode(&raw)?.actor).or_insert(0) += 1;
        }
        Ok(counts)
    }

    pub fn len(&self) -> usize {
        *self.len.lock()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn note(actor: &str, target: &str) -> AuditNote {
        AuditNote {
            actor: actor.into(),
            operation: "forget",
            target: target.into(),
        }
    }

    #[test]
    fn the_trail_is_bounded_newest_first_and_filterable() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let audit = AuditStore::open_with(&store, 3).unwrap();
        for (actor, target) in [("a", "1"), ("b", "2"), ("a", "3"), ("a", "4")] {
            audit.record(&note(actor, target)).unwrap();
        }
        assert_eq!(audit.len(), 3);
        let targets: Vec<_> = audit
            .recent(None, None, 10)
            .unwrap()
            .into_iter()
            .map(|r| r.target)
            .collect();
        assert_eq!(targets, ["4", "3", "2"]);
        let mine = audit.recent(Some("a"), None, 1).unwrap();
        assert_eq!(mine[0].target, "4");
        let older = audit.recent(None, Some(mine[0].id), 10).unwrap();
        assert_eq!(older.len(), 2);
        assert_eq!(
            audit.per_actor().unwrap(),
            BTreeMap::from([("a".into(), 2), ("b".into(), 1)])
        );
        drop(audit);
        // The count survives reopening.
        assert_eq!(AuditStore::open_with(&store, 3).unwrap().len(), 3);
    }
}
