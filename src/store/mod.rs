//! Durable state in sled. Every write a client is told succeeded has been flushed to disk first
//! (sled on its own only fsyncs every 500 ms).

pub mod audit;
pub mod compact;
pub mod counters;
pub mod evidence;
pub mod fleet;
pub mod history;
pub mod journal;
pub mod learner;
pub mod migrate;
pub mod unknowns;
pub mod view_files;
pub mod views;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use parking_lot::Mutex;
use serde::Serialize;

use crate::error::{Error, Result};

/// Key in the `meta` tree naming the feature model whose vectors the learner holds.
const MODEL_ID_KEY: &[u8] = b"model_id";

/// Start-up compaction runs when at least this much is reclaimable...
const COMPACT_AT_START_MIN_BYTES: u64 = 64 << 20;
/// ...and the store takes more than this many times its live bytes. Stored crops are files of their own, so a
/// fresh copy of the records comes close to their live bytes; the bound stays high because a compaction at
/// start-up delays readiness, and `lore compact` is there for an operator who wants the space sooner.
const COMPACT_AT_START_MIN_AMPLIFICATION: f64 = 3.0;
/// How long a measured live size is reused: measuring reads every record.
const USAGE_TTL: Duration = Duration::from_secs(30);

/// Seconds since the Unix epoch: the time stamp every record carries (a clock before 1970 reads 0).
pub fn unix_seconds() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// How the bytes on disk divide into live records and garbage sled has not reclaimed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct StorageUsage {
    /// sled's files (the log, its snapshots and blobs) plus the views' crop files.
    pub on_disk_bytes: u64,
    /// Key plus value bytes of every record in every tree, plus the crop files of stored views (measured at
    /// most every 30 seconds).
    pub live_bytes: u64,
    /// On-disk bytes beyond the live ones: an upper bound of what `lore compact` frees, since sled's fresh copy
    /// of a store takes more than its live bytes too.
    pub reclaimable_bytes: u64,
}
/// Key in the `meta` tree that readiness probes write.
const HEALTH_KEY: &[u8] = b"health_probe";
/// How long a write probe's answer stands, so frequent readiness checks cost one flush per period.
const PROBE_PERIOD: std::time::Duration = std::time::Duration::from_secs(2);

/// When a write probe ran, and its answer.
type Probe = (std::time::Instant, Result<(), String>);

#[derive(Clone)]
pub struct Store {
    db: sled::Db,
    path: PathBuf,
    schema_version: u32,
    live: Arc<Mutex<Option<(Instant, u64)>>>,
    last_probe: std::sync::Arc<parking_lot::Mutex<Option<Probe>>>,
}

impl Store {
    /// Opens (creating if needed) the store at `path`, finishing an interrupted compaction, and applies pending
    /// migrations. A store that is mostly garbage is compacted first (see [`compact`]).
    pub fn open(path: &Path) -> Result<Self> {
        std::fs::create_dir_all(path).map_err(|e| {
            Error::Storage(format!("cannot create data dir {}: {e}", path.display()))
        })?;
        compact::recover(path)?;
        let store = Self::open_db(path)?;
        if store.bytes_on_disk() < COMPACT_AT_START_MIN_BYTES {
            return Ok(store);
        }
        let usage = store.measure_usage()?;
        if !worth_compacting(&usage) {
            return Ok(store);
        }
        drop(store);
        tracing::info!(
            on_disk_bytes = usage.on_disk_bytes,
            live_bytes = usage.live_bytes,
            "compacting the store before start-up"
        );
        let report = compact::compact(path)?;
        tracing::info!(
            before_bytes = report.before_bytes,
            after_bytes = report.after_bytes,
            "store compacted"
        );
        Self::open_db(path)
    }

    fn open_db(path: &Path) -> Result<Self> {
        let db = compact::open_db(compact::sled_config(path), path)?;
        let schema_version = migrate::migrate_to(&db, path, migrate::latest_version())?;
        Ok(Self {
            db,
            path: path.to_path_buf(),
            schema_version,
            live: Arc::new(Mutex::new(None)),
            last_probe: Default::default(),
        })
    }

    /// Whether the store still takes durable writes: a small write to the `meta` tree, flushed, answered
    /// from the last probe within [`PROBE_PERIOD`]. Blocks for the flush.
    pub fn probe_write(&self) -> Result<(), String> {
        let mut last = self.last_probe.lock();
        if let Some((at, answer)) = last.as_ref() {
            if at.elapsed() < PROBE_PERIOD {
                return answer.clone();
            }
        }
        let answer = self
            .write_probe()
            .map_err(|e| format!("the store cannot be written: {e}"));
        *last = Some((std::time::Instant::now(), answer.clone()));
        answer
    }

    fn write_probe(&self) -> Result<()> {
        let meta = self.tree(migrate::META_TREE)?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis() as u64)
            .unwrap_or(0);
        meta.insert(HEALTH_KEY, &now.to_le_bytes())?;
        self.flush()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn schema_version(&self) -> u32 {
        self.schema_version
    }

    pub fn tree(&self, name: &str) -> Result<sled::Tree> {
        Ok(self.db.open_tree(name)?)
    }

    pub fn db(&self) -> &sled::Db {
        &self.db
    }

    /// Bytes the store occupies on disk: sled's own accounting of its files plus the views' crop files.
    pub fn bytes_on_disk(&self) -> u64 {
        self.db.size_on_disk().unwrap_or(0)
            + compact::dir_bytes(&self.path.join(view_files::VIEWS_DIR))
    }

    /// On-disk, live and reclaimable bytes. The live figure reads every record, so it is measured at most every
    /// [`USAGE_TTL`]; statistics calls and metric scrapes in between reuse it.
    pub fn usage(&self) -> Result<StorageUsage> {
        let on_disk = self.bytes_on_disk();
        let mut cached = self.live.lock();
        let live = match *cached {
            Some((at, live)) if at.elapsed() < USAGE_TTL => live,
            _ => {
                let live = self.live_bytes()?;
                *cached = Some((Instant::now(), live));
                live
            }
        };
        Ok(usage_of(on_disk, live))
    }

    /// As [`Store::usage`], measured now.
    pub fn measure_usage(&self) -> Result<StorageUsage> {
        let live = self.live_bytes()?;
        *self.live.lock() = Some((Instant::now(), live));
        Ok(usage_of(self.bytes_on_disk(), live))
    }

    fn live_bytes(&self) -> Result<u64> {
        let mut live = 0u64;
        for name in self.db.tree_names() {
            for entry in self.db.open_tree(name)?.iter() {
                let (key, value) = entry?;
                live += (key.len() + value.len()) as u64;
            }
        }
        // A crop file is live while a view record names it; orphans (left by a crash) are reclaimable.
        let metas = self.db.open_tree(views::VIEW_META_TREE)?;
        let dir = self.path.join(view_files::VIEWS_DIR);
        if dir.exists() {
            for (id, bytes) in view_files::ViewFiles::open(&self.path)?.list()? {
                if metas.contains_key(views::view_key(id))? {
                    live += bytes;
                }
            }
        }
        Ok(live)
    }

    /// A fresh id, above every id handed out before (across restarts and compactions).
    pub fn generate_id(&self) -> Result<u64> {
        Ok(self.db.generate_id()?)
    }

    /// Makes everything written so far durable. Call before acknowledging a write.
    pub fn flush(&self) -> Result<()> {
        let started = std::time::Instant::now();
        self.db.flush()?;
        crate::telemetry::metrics().observe_store_flush(started.elapsed());
        Ok(())
    }

    pub fn model_id(&self) -> Result<Option<String>> {
        let meta = self.tree(migrate::META_TREE)?;
        Ok(meta
            .get(MODEL_ID_KEY)?
            .map(|v| String::from_utf8_lossy(&v).into_owned()))
    }

    /// Records which feature model the stored vectors come from, or refuses when it differs from the one recorded.
    pub fn bind_model(&self, model_id: &str) -> Result<()> {
        let meta = self.tree(migrate::META_TREE)?;
        match meta.compare_and_swap(MODEL_ID_KEY, None::<&[u8]>, Some(model_id.as_bytes()))? {
            Ok(()) => self.flush(),
            Err(current) => {
                let stored = current
                    .current
                    .map(|v| String::from_utf8_lossy(&v).into_owned())
                    .unwrap_or_default();
                if stored == model_id {
                    Ok(())
                } else {
                    Err(Error::ModelMismatch {
                        stored,
                        configured: model_id.to_string(),
                    })
                }
            }
        }
    }

    /// Replaces the recorded model id, used by `lore rebuild` once every vector has been re-extracted.
    pub fn rebind_model(&self, model_id: &str) -> Result<()> {
        self.tree(migrate::META_TREE)?
            .insert(MODEL_ID_KEY, model_id.as_bytes())?;
        self.flush()
    }
}

/// Whether start-up compaction would free a lot, both absolutely and relative to what a fresh copy takes.
fn worth_compacting(usage: &StorageUsage) -> bool {
    usage.reclaimable_bytes >= COMPACT_AT_START_MIN_BYTES
        && usage.on_disk_bytes as f64
            >= COMPACT_AT_START_MIN_AMPLIFICATION * usage.live_bytes as f64
}

fn usage_of(on_disk_bytes: u64, live_bytes: u64) -> StorageUsage {
    StorageUsage {
        on_disk_bytes,
        live_bytes,
        reclaimable_bytes: on_disk_bytes.saturating_sub(live_bytes),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn start_up_compaction_needs_much_garbage_in_bytes_and_in_share() {
        const MB: u64 = 1 << 20;
        assert!(worth_compacting(&usage_of(100 * MB, 20 * MB)));
        // Mostly garbage, but little of it.
        assert!(!worth_compacting(&usage_of(60 * MB, 5 * MB)));
        // Much garbage, but no more than a fresh copy would keep.
        assert!(!worth_compacting(&usage_of(500 * MB, 200 * MB)));
    }

    #[test]
    fn model_binding_is_recorded_and_enforced() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        assert_eq!(store.schema_version(), migrate::latest_version());
        store.bind_model("m@1").unwrap();
        store.bind_model("m@1").unwrap();
        let err = store.bind_model("other@2").unwrap_err();
        assert_eq!(err.code(), "model_mismatch");
        drop(store);
        let reopened = Store::open(dir.path()).unwrap();
        assert_eq!(reopened.model_id().unwrap().as_deref(), Some("m@1"));
    }
}
