//! Where programs run from the source tree (tests, benchmarks, the lab) find the feature model and the shared
//! data sets: beside the repository unless the environment says otherwise, so every crate of the workspace
//! finds the same ones.

use std::path::{Path, PathBuf};

/// The repository this crate was built from.
fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The repository's model directory (filled by `lore setup-model`), unless `LORE_MODEL_DIR` says otherwise.
pub fn model_dir() -> PathBuf {
    std::env::var_os("LORE_MODEL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| repository().join("models"))
}

/// The data set `sub` of [`shared_data`], or `None` with a message for the test or run that skips without it.
pub fn data_set(sub: &str) -> Option<PathBuf> {
    let dir = shared_data().join(sub);
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "skipping: {} not found (set LORE_SHARED_DATA)",
            dir.display()
        );
        None
    }
}

/// `../shared/data` beside the repository, unless `LORE_SHARED_DATA` says otherwise.
pub fn shared_data() -> PathBuf {
    std::env::var_os("LORE_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| repository().join("../shared/data"))
}
