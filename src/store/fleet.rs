//! What a fleet member keeps about replication, in the same sled store as the state it replicates.
//!
//! A writer commits every learner batch together with an outbox record (one transaction), so a batch is never
//! durable locally without also being due for publication; the publisher removes the record once the stream
//! acknowledged it. A replica commits each batch it receives together with the stream sequence it came at,
//! so after a crash it resumes at exactly the next one.

use serde::{Deserialize, Serialize};

use super::evidence::EvidenceRecord;
use super::journal::JournalEntry;
use super::views::{decode, encode, ViewRecord};
use super::Store;
use crate::error::Result;
use lore_learner::Snapshot;

pub const FLEET_TREE: &str = "fleet";

const OUTBOX_PREFIX: u8 = b'o';
/// Writer: `(stream sequence, outbox key)` of the last record the stream acknowledged.
pub(crate) const PUBLISHED_KEY: &[u8] = b"published";
/// Replica: the last stream sequence applied.
pub(crate) const APPLIED_KEY: &[u8] = b"applied";
/// Who this store is in a fleet: a random id given once, named in every message a writer publishes.
const STORE_ID_KEY: &[u8] = b"store_id";

/// One learner batch as it travels to replicas: everything the writer committed with it, except the crop
/// images (they travel through the object store, named by view id).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FleetRecord {
    pub entries: Vec<JournalEntry>,
    /// New stored views, without their crops.
    pub views: Vec<(u64, ViewRecord)>,
    pub removed_views: Vec<u64>,
    pub counters: Vec<String>,
    pub evidence: Vec<EvidenceRecord>,
    /// A calibration temperature fitted on the writer.
    pub temperature: Option<f32>,
    /// Whether the writer publishes a hash of the network as it stands after this batch; a replica hashes its
    /// own at the same point, to compare when the writer's hash arrives.
    pub hash_after: bool,
    /// The writer's wall clock at the local commit (milliseconds since the epoch), for replica lag.
    pub committed_at_ms: u64,
}

/// A replica's starting point: the network and the state beside it at one stream sequence.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Bundle {
    pub snapshot: Snapshot,
    pub views: Vec<(u64, ViewRecord)>,
    pub evidence: Vec<EvidenceRecord>,
    pub counters: Vec<(String, u64)>,
    pub temperature: Option<f32>,
    /// The writer's open-set model, encoded: a replica answers with the very model the writer uses.
    pub open_set: Option<Vec<u8>>,
}

/// A bundle as stored in the object store: where in the stream it stands and who wrote it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BundleFile {
    pub writer: String,
    pub stream_seq: u64,
    pub bundle: Bundle,
}

pub fn outbox_key(key: u64) -> [u8; 9] {
    let mut out = [0u8; 9];
    out[0] = OUTBOX_PREFIX;
    out[1..].copy_from_slice(&key.to_be_bytes());
    out
}

fn u64_at(raw: &[u8], at: usize) -> Option<u64> {
    raw.get(at..at + 8)
        .and_then(|b| <[u8; 8]>::try_from(b).ok())
        .map(u64::from_be_bytes)
}

/// The replication state of one store.
#[derive(Clone)]
pub struct FleetStore {
    store: Store,
    tree: sled::Tree,
}

impl FleetStore {
    pub fn open(store: &Store) -> Result<Self> {
        Ok(Self {
            store: store.clone(),
            tree: store.tree(FLEET_TREE)?,
        })
    }

    pub(crate) fn tree(&self) -> &sled::Tree {
        &self.tree
    }

    /// This store's fleet id, made on first use.
    pub fn store_id(&self) -> Result<String> {
        if let Some(raw) = self.tree.get(STORE_ID_KEY)? {
            return Ok(String::from_utf8_lossy(&raw).into_owned());
        }
        let id = uuid::Uuid::new_v4().simple().to_string();
        self.tree.insert(STORE_ID_KEY, id.as_bytes())?;
        self.store.flush()?;
        Ok(id)
    }

    /// Outbox records not yet acknowledged by the stream, oldest first.
    pub fn pending(&self, limit: usize) -> Result<Vec<(u64, FleetRecord)>> {
        let mut out = Vec::new();
        for entry in self.tree.range(outbox_key(0)..=outbox_key(u64::MAX)) {
            let (key, raw) = entry?;
            if let Some(k) = u64_at(&key, 1) {
                out.push((k, decode(&raw)?));
            }
            if out.len() >= limit {
                break;
            }
        }
        Ok(out)
    }

    pub fn pending_count(&self) -> usize {
        self.tree
            .range(outbox_key(0)..=outbox_key(u64::MAX))
            .count()
    }

    /// The newest outbox key ever given, published or not.
    pub fn last_outbox_key(&self) -> Result<u64> {
        let pending = match self.tree.range(outbox_key(0)..=outbox_key(u64::MAX)).last() {
            Some(entry) => u64_at(&entry?.0, 1).unwrap_or(0),
            None => 0,
        };
        Ok(pending.max(self.published()?.map_or(0, |(_, key)| key)))
    }

    /// `(stream sequence, outbox key)` of the last acknowledged record.
    pub fn published(&self) -> Result<Option<(u64, u64)>> {
        Ok(self
            .tree
            .get(PUBLISHED_KEY)?
            .and_then(|raw| Some((u64_at(&raw, 0)?, u64_at(&raw, 8)?))))
    }

    /// Marks the outbox up to `key` acknowledged at `stream_seq`. Not flushed: a crash that loses this finds
    /// the records in the stream at start-up and marks them again.
    pub fn mark_published(&self, stream_seq: u64, key: u64) -> Result<()> {
        let mut batch = sled::Batch::default();
        for entry in self.tree.range(outbox_key(0)..=outbox_key(key)) {
            batch.remove(entry?.0);
        }
        let mut value = stream_seq.to_be_bytes().to_vec();
        value.extend_from_slice(&key.to_be_bytes());
        batch.insert(PUBLISHED_KEY, value);
        self.tree.apply_batch(batch)?;
        Ok(())
    }

    /// The last stream sequence this replica applied.
    pub fn applied(&self) -> Result<Option<u64>> {
        Ok(self.tree.get(APPLIED_KEY)?.and_then(|raw| u64_at(&raw, 0)))
    }

    pub fn set_applied(&self, stream_seq: u64) -> Result<()> {
        self.tree.insert(APPLIED_KEY, &stream_seq.to_be_bytes())?;
        self.store.flush()
    }
}

pub fn encode_record(record: &FleetRecord) -> Result<Vec<u8>> {
    encode(record)
}

pub fn decode_record(raw: &[u8]) -> Result<FleetRecord> {
    decode(raw)
}

pub fn unix_millis() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}
