//! Compaction: rewrites the live data into a fresh sled database and swaps it in.
//!
//! sled 0.34 writes a log of segments and reuses a segment only once nearly everything in it is dead, so a store
//! that is flushed after every acknowledged write, rewrites tree nodes on every insert and removes views keeps
//! most of its garbage: forgetting half the views frees almost nothing on disk. Copying every tree into a new
//! database leaves only live records.
//!
//! The swap happens inside the data directory, so it works when that directory is a mount point:
//! 1. the copy is written to `<data>/compact-tmp` and fsynced, then a marker file listing its entries is
//!    written and fsynced: from here on the new store is complete and the swap rolls forward;
//! 2. every entry of the old store is moved into `<data>/compact-old`;
//! 3. every entry listed in the marker is moved from `compact-tmp` into `<data>`;
//! 4. the marker, `compact-tmp` and `compact-old` are removed.
//!
//! [`recover`] runs before every open and finishes whatever a crash interrupted: without the marker the copy
//! is incomplete and is deleted (the old store is untouched); with it, steps 2 to 4 are repeated, each being
//! idempotent. While step 2 runs, every entry of the marker is still in `compact-tmp`; once step 3 has moved
//! one, step 2 is done, so recovery can tell the two apart.

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};

/// Where the new database is built.
pub const TEMP_DIR: &str = "compact-tmp";
/// Where the old database's files wait until the new ones are in place.
pub const OLD_DIR: &str = "compact-old";
/// Written into [`TEMP_DIR`] once the copy is complete and durable; lists the entries to move in.
const COMPLETE_MARKER: &str = "COMPLETE";

/// sled's default; the persisted id counter must stay a multiple of it (sled asserts so when it opens).
const IDGEN_PERSIST_INTERVAL: u64 = 1_000_000;
/// Records per write batch while copying a tree.
const BATCH_BYTES: usize = 4 << 20;

/// The views' crop files live beside sled and are not part of the copy: the swap leaves their folder in place.
const KEPT_IN_PLACE: &str = super::view_files::VIEWS_DIR;

/// What a compaction did.
#[derive(Debug, Clone, Serialize)]
pub struct CompactReport {
    pub before_bytes: u64,
    pub after_bytes: u64,
    /// Key plus value bytes of every record copied.
    pub live_bytes: u64,
    pub trees: usize,
    pub records: u64,
    /// False when the copy was no smaller than the store (small stores, where sled's fixed overhead
    /// dominates): the copy is then discarded and the store left as it was.
    pub swapped: bool,
}

/// How sled is configured for the store; compaction writes its copy with the same settings.
pub(super) fn sled_config(path: &Path) -> sled::Config {
    sled::Config::new()
        .path(path)
        .mode(sled::Mode::HighThroughput)
}

/// Opens the sled database at `path`, saying plainly when another process (a running server) holds it.
pub(super) fn open_db(config: sled::Config, path: &Path) -> Result<sled::Db> {
    // sled lets go of its file lock only when its flusher thread has ended, a moment after the last handle of
    // a database is dropped; a reopen within that moment (in this process) waits for it rather than failing.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
    let mut opened = config.open();
    while matches!(&opened, Err(e) if is_lock_error(e)) && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(20));
        opened = config.open();
    }
    opened.map_err(|e| {
        let message = e.to_string();
        if is_lock_error(&e) {
            Error::Storage(format!(
                "the store at {} is in use by another process (is a lore server running on it?); \
                 stop it first",
                path.display()
            ))
        } else {
            Error::Storage(format!(
                "cannot open store at {}: {message}",
                path.display()
            ))
        }
    })
}

fn is_lock_error(error: &sled::Error) -> bool {
    error.to_string().contains("could not acquire lock")
}

/// Compacts the store at `dir` (which no process may hold open). Refuses, changing nothing, when a server
/// holds it.
pub fn compact(dir: &Path) -> Result<CompactReport> {
    let report = build(dir)?;
    let temp = dir.join(TEMP_DIR);
    let sled_bytes = report
        .before_bytes
        .saturating_sub(dir_bytes(&dir.join(KEPT_IN_PLACE)));
    if dir_bytes(&temp) >= sled_bytes {
        remove_dir(&temp)?;
        return Ok(report);
    }
    swap_in(dir, None)?;
    Ok(CompactReport {
        after_bytes: dir_bytes(dir),
        swapped: true,
        ..report
    })
}

/// Step 1: writes the copy and its marker. Holding the old database open for the copy is what refuses a
/// running server (sled locks its files).
fn build(dir: &Path) -> Result<CompactReport> {
    recover(dir)?;
    let before_bytes = dir_bytes(dir);
    let source = open_db(sled_config(dir), dir)?;
    let temp = dir.join(TEMP_DIR);
    let (trees, records, live_bytes) = copy_into(&source, &temp)?;
    drop(source);
    write_marker(&temp)?;
    Ok(CompactReport {
        before_bytes,
        after_bytes: before_bytes,
        live_bytes,
        trees,
        records,
        swapped: false,
    })
}

/// Copies every tree of `source` into a new database at `temp` and carries sled's id generator over, so ids
/// handed out after the swap stay above every id stored (journal sequence numbers and keys rely on it).
fn copy_into(source: &sled::Db, temp: &Path) -> Result<(usize, u64, u64)> {
    if temp.exists() {
        remove_dir(temp)?;
    }
    let next_id = source.generate_id()?;
    // sled starts the counter of a reopened database two persist intervals above the persisted one; with an
    // interval of half the old counter (rounded up to a multiple of the default), one reopen lifts the new
    // database's counter above `next_id`.
    let interval = (next_id / 2 / IDGEN_PERSIST_INTERVAL + 1) * IDGEN_PERSIST_INTERVAL;
    let (mut records, mut live_bytes) = (0u64, 0u64);
    let names = source.tree_names();
    {
        let target = open_db(sled_config(temp).idgen_persist_interval(interval), temp)?;
        for name in &names {
            let from = source.open_tree(name)?;
            let to = target.open_tree(name)?;
            let mut batch = sled::Batch::default();
            let mut pending = 0usize;
            for entry in from.iter() {
                let (key, value) = entry?;
                let size = key.len() + value.len();
                live_bytes += size as u64;
                records += 1;
                pending += size;
                batch.insert(key, value);
                if pending >= BATCH_BYTES {
                    to.apply_batch(std::mem::take(&mut batch))?;
                    pending = 0;
                }
            }
            to.apply_batch(batch)?;
        }
        target.flush()?;
    }
    {
        let target = open_db(sled_config(temp).idgen_persist_interval(interval), temp)?;
        target.generate_id()?;
        target.flush()?;
    }
    let target = open_db(sled_config(temp), temp)?;
    let first = target.generate_id()?;
    target.flush()?;
    drop(target);
    if first <= next_id {
        remove_dir(temp)?;
        return Err(Error::Storage(format!(
            "compaction could not carry the id counter over ({first} <= {next_id}); the store is unchanged"
        )));
    }
    Ok((names.len(), records, live_bytes))
}

fn write_marker(temp: &Path) -> Result<()> {
    let mut entries = entry_names(temp)?;
    entries.retain(|n| n != COMPLETE_MARKER);
    for entry in &entries {
        sync_tree(&temp.join(entry))?;
    }
    sync_dir(temp)?;
    let marker = temp.join(COMPLETE_MARKER);
    let mut file = std::fs::File::create(&marker).map_err(io(&marker))?;
    std::io::Write::write_all(&mut file, entries.join("\n").as_bytes()).map_err(io(&marker))?;
    file.sync_all().map_err(io(&marker))?;
    sync_dir(temp)
}

/// Steps 2 to 4. `stop_after_moves` simulates a crash after that many renames (tests only).
fn swap_in(dir: &Path, stop_after_moves: Option<usize>) -> Result<()> {
    let temp = dir.join(TEMP_DIR);
    let old = dir.join(OLD_DIR);
    let marker = temp.join(COMPLETE_MARKER);
    let listed = std::fs::read_to_string(&marker).map_err(io(&marker))?;
    let new_entries: Vec<&str> = listed.lines().filter(|l| !l.is_empty()).collect();
    let mut moves = 0usize;
    let mut step = |from: &Path, to: &Path| -> Result<bool> {
        if stop_after_moves.is_some_and(|n| moves >= n) {
            return Ok(false);
        }
        std::fs::rename(from, to).map_err(io(from))?;
        moves += 1;
        Ok(true)
    };
    if new_entries.iter().all(|e| temp.join(e).exists()) {
        std::fs::create_dir_all(&old).map_err(io(&old))?;
        for entry in entry_names(dir)? {
            if entry == TEMP_DIR || entry == OLD_DIR || entry == KEPT_IN_PLACE {
                continue;
            }
            let target = old.join(&entry);
            if target.exists() {
                remove_path(&target)?;
            }
            if !step(&dir.join(&entry), &target)? {
                return Ok(());
            }
        }
        sync_dir(&old)?;
        sync_dir(dir)?;
    }
    for entry in &new_entries {
        let from = temp.join(entry);
        if from.exists() && !step(&from, &dir.join(entry))? {
            return Ok(());
        }
    }
    sync_dir(dir)?;
    std::fs::remove_file(&marker).map_err(io(&marker))?;
    remove_dir(&temp)?;
    if old.exists() {
        remove_dir(&old)?;
    }
    sync_dir(dir)
}

/// Finishes or undoes a compaction a crash interrupted; a no-op on a store without one.
pub fn recover(dir: &Path) -> Result<()> {
    let temp = dir.join(TEMP_DIR);
    if temp.join(COMPLETE_MARKER).exists() {
        tracing::warn!(dir = %dir.display(), "finishing an interrupted compaction");
        swap_in(dir, None)?;
    } else if temp.exists() {
        tracing::warn!(dir = %dir.display(), "discarding an incomplete compaction");
        remove_dir(&temp)?;
    }
    let old = dir.join(OLD_DIR);
    if old.exists() {
        remove_dir(&old)?;
    }
    Ok(())
}

/// Bytes of every file under `dir` (what `du --apparent-size` counts).
pub fn dir_bytes(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => dir_bytes(&e.path()),
            _ => e.metadata().map_or(0, |m| m.len()),
        })
        .sum()
}

fn entry_names(dir: &Path) -> Result<Vec<String>> {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let entry = entry.map_err(io(dir))?;
        names.push(entry.file_name().to_string_lossy().into_owned());
    }
    names.sort();
    Ok(names)
}

/// fsyncs a file, or every file below a directory and the directory itself.
fn sync_tree(path: &Path) -> Result<()> {
    if path.is_dir() {
        for entry in entry_names(path)? {
            sync_tree(&path.join(entry))?;
        }
        sync_dir(path)
    } else {
        std::fs::File::open(path)
            .and_then(|f| f.sync_all())
            .map_err(io(path))
    }
}

fn sync_dir(path: &Path) -> Result<()> {
    std::fs::File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(io(path))
}

fn remove_dir(path: &Path) -> Result<()> {
    std::fs::remove_dir_all(path).map_err(io(path))
}

fn remove_path(path: &Path) -> Result<()> {
    if path.is_dir() {
        remove_dir(path)
    } else {
        std::fs::remove_file(path).map_err(io(path))
    }
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::Storage(format!("compaction failed at {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A store with a few trees, ids handed out across reopens, and half its records removed.
    fn fill(dir: &Path) -> u64 {
        let mut last = 0;
        for round in 0..2u8 {
            let db = sled_config(dir).open().unwrap();
            let views = db.open_tree("views").unwrap();
            for i in 0..200u32 {
                let id = db.generate_id().unwrap();
                last = id;
                views
                    .insert(id.to_be_bytes(), vec![round; 4000 + i as usize])
                    .unwrap();
                db.flush().unwrap();
            }
            db.insert(b"default", b"tree").unwrap();
            db.open_tree("meta").unwrap().insert("k", "v").unwrap();
            db.flush().unwrap();
        }
        let db = sled_config(dir).open().unwrap();
        let views = db.open_tree("views").unwrap();
        let keys: Vec<_> = views.iter().keys().step_by(2).map(|k| k.unwrap()).collect();
        for key in keys {
            views.remove(key).unwrap();
            db.flush().unwrap();
        }
        last
    }

    /// Every tree's name and records.
    type Contents = Vec<(Vec<u8>, Vec<(Vec<u8>, Vec<u8>)>)>;

    fn contents(dir: &Path) -> Contents {
        let db = sled_config(dir).open().unwrap();
        let mut names = db.tree_names();
        names.sort();
        names
            .into_iter()
            .map(|name| {
                let tree = db.open_tree(&name).unwrap();
                let records = tree
                    .iter()
                    .map(|e| {
                        let (k, v) = e.unwrap();
                        (k.to_vec(), v.to_vec())
                    })
                    .collect();
                (name.to_vec(), records)
            })
            .collect()
    }

    #[test]
    fn compaction_keeps_every_record_and_the_id_counter_and_frees_space() {
        let dir = tempfile::tempdir().unwrap();
        let last_id = fill(dir.path());
        let before = contents(dir.path());
        let report = compact(dir.path()).unwrap();
        assert!(
            report.swapped && report.after_bytes < report.before_bytes,
            "{report:?}"
        );
        assert_eq!(contents(dir.path()), before);
        assert!(!dir.path().join(TEMP_DIR).exists());
        assert!(!dir.path().join(OLD_DIR).exists());
        for _ in 0..2 {
            let db = sled_config(dir.path()).open().unwrap();
            assert!(db.generate_id().unwrap() > last_id);
        }
    }

    /// A store with nothing to reclaim would grow by sled's fixed overhead; it is left as it was.
    #[test]
    fn a_copy_no_smaller_than_the_store_is_discarded() {
        let dir = tempfile::tempdir().unwrap();
        {
            let db = sled_config(dir.path()).open().unwrap();
            db.insert(b"k", b"v").unwrap();
            db.flush().unwrap();
        }
        let before = contents(dir.path());
        let report = compact(dir.path()).unwrap();
        assert!(!report.swapped, "{report:?}");
        assert_eq!(report.after_bytes, report.before_bytes);
        assert!(!dir.path().join(TEMP_DIR).exists());
        assert_eq!(contents(dir.path()), before);
    }

    #[test]
    fn a_store_held_open_is_refused_and_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        fill(dir.path());
        let before = contents(dir.path());
        let held = sled_config(dir.path()).open().unwrap();
        let err = compact(dir.path()).unwrap_err();
        assert!(
            err.to_string().contains("in use by another process"),
            "{err}"
        );
        assert!(!dir.path().join(TEMP_DIR).exists());
        drop(held);
        assert_eq!(contents(dir.path()), before);
    }

    #[test]
    fn a_crash_before_the_marker_leaves_the_old_store() {
        let dir = tempfile::tempdir().unwrap();
        fill(dir.path());
        let before = contents(dir.path());
        {
            let source = sled_config(dir.path()).open().unwrap();
            copy_into(&source, &dir.path().join(TEMP_DIR)).unwrap();
        }
        recover(dir.path()).unwrap();
        assert!(!dir.path().join(TEMP_DIR).exists());
        assert_eq!(contents(dir.path()), before);
    }

    /// A crash after the copy is complete, and after every rename of the swap, leaves a store that opens with
    /// every record once recovery has run.
    #[test]
    fn a_crash_at_any_step_of_the_swap_recovers_to_a_complete_store() {
        let template = tempfile::tempdir().unwrap();
        fill(template.path());
        let before = contents(template.path());
        let mut moves = 0;
        loop {
            let dir = tempfile::tempdir().unwrap();
            copy_tree(template.path(), dir.path());
            build(dir.path()).unwrap();
            swap_in(dir.path(), Some(moves)).unwrap();
            let finished = !dir.path().join(TEMP_DIR).exists();
            recover(dir.path()).unwrap();
            assert_eq!(contents(dir.path()), before, "crash after {moves} renames");
            assert!(!dir.path().join(TEMP_DIR).exists());
            assert!(!dir.path().join(OLD_DIR).exists());
            if finished {
                break;
            }
            moves += 1;
        }
        assert!(moves >= 4, "the swap took only {moves} renames");
    }

    fn copy_tree(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap() {
            let entry = entry.unwrap();
            let target = to.join(entry.file_name());
            if entry.path().is_dir() {
                copy_tree(&entry.path(), &target);
            } else {
                std::fs::copy(entry.path(), target).unwrap();
            }
        }
    }
}
