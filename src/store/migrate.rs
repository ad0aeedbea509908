//! Schema migrations. `migrations/NNNN_*.toml` (embedded at build time) each describe one schema version as a
//! list of idempotent steps. Opening a store applies every version above the stored one, in order, bumping the
//! version key after each so a crash mid-upgrade resumes where it stopped.

use serde::Deserialize;
use std::path::Path;

use crate::error::{Error, Result};

/// Key in the `meta` tree holding the schema version as a big-endian u32.
pub const SCHEMA_VERSION_KEY: &[u8] = b"schema_version";
pub const META_TREE: &str = "meta";

const MIGRATION_FILES: &[(&str, &str)] = &[
    (
        "0001_initial.toml",
        include_str!("../../migrations/0001_initial.toml"),
    ),
    (
        "0002_learner.toml",
        include_str!("../../migrations/0002_learner.toml"),
    ),
    (
        "0003_unknowns.toml",
        include_str!("../../migrations/0003_unknowns.toml"),
    ),
    (
        "0004_view_modality.toml",
        include_str!("../../migrations/0004_view_modality.toml"),
    ),
    (
        "0005_view_crops_in_files.toml",
        include_str!("../../migrations/0005_view_crops_in_files.toml"),
    ),
];

/// Set in the `meta` tree in the same transaction that rewrites the view records without their crops, so a
/// rerun after a crash before the version bump knows the records are already in the new layout.
const VIEW_CROPS_MOVED_KEY: &[u8] = b"view_crops_in_files";

#[derive(Debug, Deserialize)]
pub struct Migration {
    pub version: u32,
    pub description: String,
    #[serde(default, rename = "step")]
    pub steps: Vec<Step>,
}

#[derive(Debug, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Step {
    CreateTree {
        tree: String,
    },
    DropTree {
        tree: String,
    },
    RenameTree {
        from: String,
        to: String,
    },
    SetMetaIfAbsent {
        key: String,
        value: String,
    },
    /// Rewrites every view's metadata record from the view itself (whose layout is unchanged), in the
    /// current layout.
    RewriteViewMeta,
    /// Writes every view's crops to its file under the data dir (synced), then rewrites every view record
    /// without them in one transaction.
    MoveViewCropsToFiles,
}

/// All migrations, sorted and checked for a gapless 1..=N sequence.
pub fn migrations() -> Result<Vec<Migration>> {
    let mut parsed = MIGRATION_FILES
        .iter()
        .map(|(name, text)| {
            toml::from_str::<Migration>(text)
                .map_err(|e| Error::Internal(format!("migration {name} is malformed: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    parsed.sort_by_key(|m| m.version);
    for (i, m) in parsed.iter().enumerate() {
        if m.version as usize != i + 1 {
            return Err(Error::Internal(format!(
                "migrations must number 1..=N without gaps; found version {} at position {}",
                m.version,
                i + 1
            )));
        }
    }
    Ok(parsed)
}

/// The schema version this build writes.
pub fn latest_version() -> u32 {
    MIGRATION_FILES.len() as u32
}

pub fn stored_version(db: &sled::Db) -> Result<u32> {
    let meta = db.open_tree(META_TREE)?;
    match meta.get(SCHEMA_VERSION_KEY)? {
        None => Ok(0),
        Some(raw) => {
            let bytes: [u8; 4] = raw.as_ref().try_into().map_err(|_| {
                Error::Storage("schema version key is corrupt (expected 4 bytes)".into())
            })?;
            Ok(u32::from_be_bytes(bytes))
        }
    }
}

/// Brings the store up to `target` (normally [`latest_version`]). Refuses stores written by a newer lore.
pub fn migrate_to(db: &sled::Db, path: &Path, target: u32) -> Result<u32> {
    let found = stored_version(db)?;
    let supported = latest_version();
    if found > supported {
        return Err(Error::StoreTooNew {
            path: path.to_path_buf(),
            found,
            supported,
        });
    }
    for migration in migrations()?
        .into_iter()
        .filter(|m| m.version > found && m.version <= target)
    {
        tracing::info!(
            version = migration.version,
            description = %migration.description,
            "applying storage migration"
        );
        apply(db, path, &migration)?;
        db.open_tree(META_TREE)?
            .insert(SCHEMA_VERSION_KEY, &migration.version.to_be_bytes())?;
        db.flush()?;
    }
    stored_version(db)
}

fn apply(db: &sled::Db, path: &Path, migration: &Migration) -> Result<()> {
    for step in &migration.steps {
        match step {
            Step::CreateTree { tree } => {
                db.open_tree(tree)?;
            }
            Step::DropTree { tree } => {
                db.drop_tree(tree)?;
            }
            Step::RenameTree { from, to } => {
                // sled cannot rename; copy then drop. Both halves are idempotent, so a rerun after a crash is safe.
                let source = db.open_tree(from)?;
                let dest = db.open_tree(to)?;
                for entry in source.iter() {
                    let (k, v) = entry?;
                    dest.insert(k, v)?;
                }
                db.drop_tree(from)?;
            }
            Step::RewriteViewMeta => {
                let views = db.open_tree(super::views::VIEWS_TREE)?;
                let metas = db.open_tree(super::views::VIEW_META_TREE)?;
                let mut batch = sled::Batch::default();
                for entry in views.iter() {
                    let (key, raw) = entry?;
                    let view: super::views::StoredView = super::views::decode(&raw)?;
                    batch.insert(key, super::views::encode(&view.meta())?);
                }
                metas.apply_batch(batch)?;
            }
            Step::MoveViewCropsToFiles => move_view_crops_to_files(db, path)?,
            Step::SetMetaIfAbsent { key, value } => {
                let meta = db.open_tree(META_TREE)?;
                let value = if value == "$now" {
                    super::unix_seconds().to_string()
                } else {
                    value.clone()
                };
                let _ =
                    meta.compare_and_swap(key.as_bytes(), None::<&[u8]>, Some(value.as_bytes()))?;
            }
        }
    }
    Ok(())
}

/// Idempotent: the files are rewritten from the old records until the transaction that replaces those records
/// (and sets [`VIEW_CROPS_MOVED_KEY`]) commits; after it, nothing is done.
fn move_view_crops_to_files(db: &sled::Db, path: &Path) -> Result<()> {
    use sled::transaction::{ConflictableTransactionError, TransactionError, Transactional};
    let meta = db.open_tree(META_TREE)?;
    if meta.get(VIEW_CROPS_MOVED_KEY)?.is_some() {
        return Ok(());
    }
    let views = db.open_tree(super::views::VIEWS_TREE)?;
    let files = super::view_files::ViewFiles::open(path)?;
    let mut records = Vec::with_capacity(views.len());
    for entry in views.iter() {
        let (key, raw) = entry?;
        let id = super::views::key_id(&key)?;
        let view: super::views::StoredView = super::views::decode(&raw)?;
        let (record, crops) = view.split();
        files.write(id, &crops)?;
        records.push((key, super::views::encode(&record)?));
    }
    files.sync()?;
    (&views, &meta)
        .transaction(|(views_tx, meta_tx)| {
            for (key, record) in &records {
                views_tx.insert(key.as_ref(), record.as_slice())?;
            }
            meta_tx.insert(VIEW_CROPS_MOVED_KEY, &[1u8])?;
            Ok::<_, ConflictableTransactionError<Error>>(())
        })
        .map_err(|e| match e {
            TransactionError::Abort(e) => e,
            TransactionError::Storage(e) => Error::Storage(e.to_string()),
        })?;
    db.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn migrations_are_gapless_and_parse() {
        let all = migrations().unwrap();
        assert_eq!(all.len() as u32, latest_version());
        assert!(all.iter().all(|m| !m.steps.is_empty()));
    }

    /// A store of schema 3 holds views whose metadata predates the modality flag; opening it records the
    /// flag from each view, and the learner's view totals then count the views without depth.
    #[test]
    fn upgrades_view_metadata_with_the_crops_modality() {
        use crate::store::views::{encode, view_key, StoredImage, StoredView, ViewSource};
        #[derive(serde::Serialize)]
        struct MetaOfSchema3 {
            label: lore_learner::Label,
            source: ViewSource,
            bytes: u64,
            created_at: u64,
        }
        let dir = tempfile::tempdir().unwrap();
        {
            let db = sled::open(dir.path()).unwrap();
            assert_eq!(migrate_to(&db, dir.path(), 3).unwrap(), 3);
            let views = db.open_tree(super::super::views::VIEWS_TREE).unwrap();
            let metas = db.open_tree(super::super::views::VIEW_META_TREE).unwrap();
            for (id, depth) in [(1u64, true), (2, false)] {
                let view = StoredView {
                    label: lore_learner::Label::instance("cup", "a"),
                    source: ViewSource::Example,
                    rgb: StoredImage::Encoded(vec![1, 2, 3]),
                    depth: depth.then(|| StoredImage::Encoded(vec![4, 5])),
                    mask: None,
                    features: vec![0.5; 4],
                    model_id: "m".into(),
                    created_at: 9,
                };
                let old = MetaOfSchema3 {
                    label: view.label.clone(),
                    source: view.source.clone(),
                    bytes: view.crop_bytes() + 16,
                    created_at: 9,
                };
                views.insert(view_key(id), encode(&view).unwrap()).unwrap();
                metas.insert(view_key(id), encode(&old).unwrap()).unwrap();
            }
            db.flush().unwrap();
        }
        let store = crate::store::Store::open(dir.path()).unwrap();
        assert_eq!(store.schema_version(), latest_version());
        let learner = crate::store::learner::LearnerStore::open(&store).unwrap();
        let metas = learner.view_metas().unwrap();
        assert_eq!(
            metas
                .iter()
                .map(|(id, m)| (*id, m.depth))
                .collect::<Vec<_>>(),
            vec![(1, true), (2, false)]
        );
        let totals = learner.view_totals();
        assert_eq!((totals.views, totals.rgb_only), (2, 1));
        assert!(!learner.all_views_have_depth());
    }

    #[test]
    fn upgrades_a_first_version_store_in_place() {
        let dir = tempfile::tempdir().unwrap();
        {
            let db = sled::open(dir.path()).unwrap();
            assert_eq!(migrate_to(&db, dir.path(), 1).unwrap(), 1);
            db.open_tree(META_TREE)
                .unwrap()
                .insert("probe", "kept")
                .unwrap();
            db.flush().unwrap();
            assert!(!db
                .tree_names()
                .iter()
                .any(|n| n.as_ref() == b"learner_nodes"));
        }
        let db = sled::open(dir.path()).unwrap();
        assert_eq!(stored_version(&db).unwrap(), 1);
        assert_eq!(
            migrate_to(&db, dir.path(), latest_version()).unwrap(),
            latest_version()
        );
        assert!(db
            .tree_names()
            .iter()
            .any(|n| n.as_ref() == b"learner_nodes"));
        let meta = db.open_tree(META_TREE).unwrap();
        assert_eq!(meta.get("probe").unwrap().unwrap().as_ref(), b"kept");
        assert!(meta.get("created_at").unwrap().is_some());
    }

    #[test]
    fn refuses_a_store_from_a_newer_lore() {
        let dir = tempfile::tempdir().unwrap();
        let db = sled::open(dir.path()).unwrap();
        db.open_tree(META_TREE)
            .unwrap()
            .insert(SCHEMA_VERSION_KEY, &(latest_version() + 1).to_be_bytes())
            .unwrap();
        let err = migrate_to(&db, dir.path(), latest_version()).unwrap_err();
        assert_eq!(err.code(), "store_too_new");
        assert!(err.to_string().contains("upgrade lore"));
    }
}
