//! The crops of stored views, one file each under `<data>/views/<id as 16 hex digits>.bin`, beside sled.
//!
//! sled 0.34 rewrites a whole leaf (up to 16 records) whenever it consolidates one and frees a log segment
//! only once nearly all of it is dead, so crops of 10-20 KB kept in a tree leave the store at more than twice
//! its live bytes even after compaction. A file per crop is freed the moment it is deleted.
//!
//! Ordering keeps acknowledged writes and refusals exact: a file is written and made durable before the sled
//! record naming it commits, and deleted only after the record's removal commits. A crash in between leaves
//! an orphan file (no record), which [`ViewFiles::sweep`] removes at open; a record without its file is
//! corruption and reading it fails.

use std::collections::HashSet;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::views::{decode, encode, ViewCrops};
use crate::error::{Error, Result};

/// The folder under the data dir holding the crop files.
pub const VIEWS_DIR: &str = "views";
const EXTENSION: &str = "bin";
const TEMP_EXTENSION: &str = "tmp";

#[derive(Debug, Clone)]
pub struct ViewFiles {
    dir: PathBuf,
}

impl ViewFiles {
    /// The crop folder of the store at `data_dir`, created if needed.
    pub fn open(data_dir: &Path) -> Result<Self> {
        let dir = data_dir.join(VIEWS_DIR);
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        Ok(Self { dir })
    }

    pub fn path_of(&self, id: u64) -> PathBuf {
        self.dir.join(format!("{id:016x}.{EXTENSION}"))
    }

    /// Writes the crops of `id` durably: a temporary file, fsynced, renamed over the final name, and the
    /// folder fsynced. Call [`ViewFiles::sync`] after a batch of these to make the renames durable.
    pub fn write(&self, id: u64, crops: &ViewCrops) -> Result<()> {
        let bytes = encode(crops)?;
        let temp = self.dir.join(format!("{id:016x}.{TEMP_EXTENSION}"));
        let mut file = std::fs::File::create(&temp).map_err(io(&temp))?;
        file.write_all(&bytes).map_err(io(&temp))?;
        file.sync_all().map_err(io(&temp))?;
        drop(file);
        let path = self.path_of(id);
        std::fs::rename(&temp, &path).map_err(io(&path))
    }

    /// Makes the renames and deletions so far durable.
    pub fn sync(&self) -> Result<()> {
        std::fs::File::open(&self.dir)
            .and_then(|f| f.sync_all())
            .map_err(io(&self.dir))
    }

    /// Writes every view's crops and syncs the folder; on failure removes what it wrote.
    pub fn write_all(&self, crops: &[(u64, ViewCrops)]) -> Result<()> {
        for (done, (id, c)) in crops.iter().enumerate() {
            if let Err(e) = self.write(*id, c) {
                self.remove(crops[..done].iter().map(|(id, _)| *id));
                return Err(e);
            }
        }
        self.sync()
    }

    /// The crops of `id`; a missing file is corruption (its record says it exists).
    pub fn read(&self, id: u64) -> Result<ViewCrops> {
        let path = self.path_of(id);
        let bytes = std::fs::read(&path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                Error::Storage(format!(
                    "stored view {id} is corrupt: its crop file {} is missing",
                    path.display()
                ))
            } else {
                Error::Storage(format!(
                    "cannot read the crops of view {id} at {}: {e}",
                    path.display()
                ))
            }
        })?;
        decode(&bytes)
            .map_err(|e| Error::Storage(format!("stored view {id}'s crop file is corrupt: {e}")))
    }

    /// Deletes the files of `ids`, best effort: a file left behind is an orphan the next open sweeps.
    pub fn remove(&self, ids: impl IntoIterator<Item = u64>) {
        for id in ids {
            let path = self.path_of(id);
            if let Err(e) = std::fs::remove_file(&path) {
                if e.kind() != std::io::ErrorKind::NotFound {
                    tracing::warn!(path = %path.display(), error = %e, "cannot delete a view's crop file");
                }
            }
        }
        let _ = self.sync();
    }

    /// Ids and sizes of the crop files present (temporary files excluded).
    pub fn list(&self) -> Result<Vec<(u64, u64)>> {
        let mut out = Vec::new();
        for entry in std::fs::read_dir(&self.dir).map_err(io(&self.dir))? {
            let entry = entry.map_err(io(&self.dir))?;
            let path = entry.path();
            if let Some(id) = file_id(&path) {
                out.push((id, entry.metadata().map_or(0, |m| m.len())));
            }
        }
        Ok(out)
    }

    /// Removes files no record names (a crash between writing a file and committing its record, or between
    /// committing a removal and deleting the file) and leftover temporary files. Returns how many went.
    pub fn sweep(&self, live: &HashSet<u64>) -> Result<usize> {
        let mut swept = 0;
        for entry in std::fs::read_dir(&self.dir).map_err(io(&self.dir))? {
            let path = entry.map_err(io(&self.dir))?.path();
            let orphan = match file_id(&path) {
                Some(id) => !live.contains(&id),
                None => path.extension().is_some_and(|e| e == TEMP_EXTENSION),
            };
            if orphan {
                std::fs::remove_file(&path).map_err(io(&path))?;
                swept += 1;
            }
        }
        if swept > 0 {
            self.sync()?;
        }
        Ok(swept)
    }
}

fn file_id(path: &Path) -> Option<u64> {
    if path.extension()? != EXTENSION {
        return None;
    }
    let stem = path.file_stem()?.to_str()?;
    (stem.len() == 16)
        .then(|| u64::from_str_radix(stem, 16).ok())
        .flatten()
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| {
        Error::Storage(format!(
            "view crop storage failed at {}: {e}",
            path.display()
        ))
    }
}
