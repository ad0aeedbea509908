//! Durable state in sled. Every write a client is told succeeded has been flushed to disk first
//! (sled on its own only fsyncs every 500 ms).

pub mod audit;
pub mod counters;
pub mod evidence;
pub mod learner;
pub mod migrate;
pub mod unknowns;
pub mod views;

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Key in the `meta` tree naming the feature model whose vectors the learner holds.
const MODEL_ID_KEY: &[u8] = b"model_id";

#[derive(Clone)]
pub struct Store {
    db: sled::Db,
    path: PathBuf,
    schema_version: u32,
}

impl Store {
    /// Opens (creating if needed) the store at `path` and applies pending migrations.
    pub fn open(path: &Path) -> Result<Self> {
        std::fs::create_dir_all(path).map_err(|e| {
            Error::Storage(format!("cannot create data dir {}: {e}", path.display()))
        })?;
        let db = sled::Config::new()
            .path(path)
            .mode(sled::Mode::HighThroughput)
            .open()
            .map_err(|e| Error::Storage(format!("cannot open store at {}: {e}", path.display())))?;
        let schema_version = migrate::migrate_to(&db, path, migrate::latest_version())?;
        Ok(Self {
            db,
            path: path.to_path_buf(),
            schema_version,
        })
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

    /// Bytes the store occupies on disk (sled's own accounting of its files).
    pub fn bytes_on_disk(&self) -> u64 {
        self.db.size_on_disk().unwrap_or(0)
    }

    /// Makes everything written so far durable. Call before acknowledging a write.
    pub fn flush(&self) -> Result<()> {
        self.db.flush()?;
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

#[cfg(test)]
mod tests {
    use super::*;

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
