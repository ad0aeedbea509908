//! Stores written at every schema version, pinned under `tests/fixtures/store/vN`, opened by today's code:
//! the upgrade path is tested on bytes an earlier lore wrote, not on bytes today's encoder writes for the
//! test. Each fixture holds what that version could hold (the learner's checkpoint, stored views, counters,
//! the unknown queue, calibration evidence) and `expected.json` beside it says what opening it must show.
//!
//! The fixtures are built on the synthetic feature backend, so opening them needs no model files. When a
//! schema version is added, `cargo test --release --test in_process -- --ignored regenerate` writes
//! its fixture with the code of that version and leaves the older ones as they are. Versions 1 to 3 predate
//! the synthetic backend (their binaries bound a real feature model), so their fixtures were written from
//! the version-4 store by undoing each later migration: the schema-3 view records without the depth flag,
//! schema 2 without the unknown queue and evidence trees, schema 1 with only the metadata tree.

use std::path::{Path, PathBuf};

use lore::config::Config;
use lore::engine::{CropInput, Engine};

use crate::support::crop as view;
use lore::store::migrate::{latest_version, META_TREE, SCHEMA_VERSION_KEY};
use lore_features::synthetic_service;
use lore_learner::Label;
use serde::{Deserialize, Serialize};

const FEATURE_DIM: usize = 64;

/// What opening a fixture must show.
#[derive(Debug, Serialize, Deserialize, PartialEq)]
struct Expected {
    schema_version: u32,
    nodes: u64,
    stored_views: u64,
    /// `category/instance` of every learned class, sorted.
    classes: Vec<String>,
    /// Category answered for a fresh view of each taught object.
    answers: Vec<(String, String)>,
    unknowns_queued: u64,
    corrections: u64,
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/store")
}

fn open(dir: &Path) -> Engine {
    let config = Config::with_data_dir(dir);
    Engine::open_with_features(config, synthetic_service(FEATURE_DIM).expect("synthetic"))
        .expect("engine on the fixture")
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("fixture copy");
    for entry in std::fs::read_dir(from).expect("fixture folder") {
        let entry = entry.expect("entry");
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).expect("fixture file");
        }
    }
}

fn observe(engine: &Engine, rt: &tokio::runtime::Runtime) -> Expected {
    let stats = engine.stats().expect("stats");
    let mut classes: Vec<String> = engine
        .classes()
        .expect("classes")
        .into_iter()
        .flat_map(|c| {
            let category = c.category.clone();
            c.instances
                .into_iter()
                .map(move |i| format!("{category}/{}", i.instance))
        })
        .collect();
    classes.sort();
    let answers = ["ball", "stripes"]
        .iter()
        .map(|o| {
            let answer = rt
                .block_on(engine.classify(&view(o, 7), None))
                .expect("classify");
            (o.to_string(), answer.category)
        })
        .collect();
    Expected {
        schema_version: engine.store().schema_version(),
        nodes: stats.nodes,
        stored_views: stats.stored_views,
        classes,
        answers,
        unknowns_queued: stats.unknowns.queued,
        corrections: stats.accuracy.corrections,
    }
}

#[test]
fn every_pinned_schema_version_opens_with_its_contents() {
    let rt = runtime();
    let mut seen = 0;
    for version in 1..=latest_version() {
        let pinned = fixtures().join(format!("v{version}"));
        assert!(
            pinned.join("expected.json").is_file(),
            "no fixture for schema version {version} under {}: run the ignored `regenerate` test",
            pinned.display()
        );
        let expected: Expected = serde_json::from_slice(
            &std::fs::read(pinned.join("expected.json")).expect("expected.json"),
        )
        .expect("expected.json parses");
        // Opening upgrades in place; the pinned bytes stay as they are.
        let dir = tempfile::tempdir().expect("tempdir");
        copy_dir(&pinned.join("store"), dir.path());
        let engine = open(dir.path());
        // Read before `observe` classifies, which may queue its views.
        let queued = engine.stats().expect("stats").unknowns.queued;
        let found = Expected {
            unknowns_queued: queued,
            ..observe(&engine, &rt)
        };
        assert_eq!(found.schema_version, latest_version());
        assert_eq!(
            Expected {
                schema_version: expected.schema_version,
                ..found
            },
            expected,
            "schema {version} fixture"
        );
        engine.shutdown().expect("shutdown");
        seen += 1;
    }
    assert_eq!(seen, latest_version());
}

/// Writes the fixture of the newest schema version when it is missing, and derives any missing older one
/// from the version above it; existing fixtures are never rewritten.
#[test]
#[ignore = "writes tests/fixtures; run by hand when a schema version is added"]
fn regenerate() {
    let latest = latest_version();
    let folder = |v: u32| fixtures().join(format!("v{v}"));
    if !folder(latest).exists() {
        write_latest(&folder(latest));
    }
    for version in (1..latest).rev() {
        if !folder(version).exists() {
            downgrade(&folder(version + 1), &folder(version), version);
        }
    }
}

fn write_latest(target: &Path) {
    let rt = runtime();
    let dir = tempfile::tempdir().expect("tempdir");
    let engine = open(dir.path());
    let taught: Vec<(CropInput, Label)> = [
        ("ball", "b1", 0),
        ("stripes", "s1", 0),
        ("stripes", "s2", 1),
    ]
    .iter()
    .flat_map(|&(c, i, offset)| (0..4).map(move |n| (view(c, n + offset), Label::instance(c, i))))
    .collect();
    // A learner that knows nothing calls every crop unknown: the queue gets an entry. A correction leaves
    // calibration evidence.
    rt.block_on(engine.classify(&view(crate::support::NOVEL, 1), None))
        .expect("classify");
    rt.block_on(engine.learn_examples(taught)).expect("learn");
    rt.block_on(engine.correct(view("ball", 9), Label::instance("ball", "b1"), None))
        .expect("correct");
    let queued = engine.stats().expect("stats").unknowns.queued;
    let expected = Expected {
        unknowns_queued: queued,
        ..observe(&engine, &rt)
    };
    engine.shutdown().expect("shutdown");
    drop(engine);
    copy_dir(dir.path(), &target.join("store"));
    write_expected(target, &expected);
}

fn write_expected(target: &Path, expected: &Expected) {
    std::fs::write(
        target.join("expected.json"),
        serde_json::to_vec_pretty(expected).expect("json"),
    )
    .expect("expected.json");
}

/// The store of `from` as schema `version` wrote it: the later migration undone.
fn downgrade(from: &Path, to: &Path, version: u32) {
    copy_dir(&from.join("store"), &to.join("store"));
    let mut expected: Expected =
        serde_json::from_slice(&std::fs::read(from.join("expected.json")).expect("expected.json"))
            .expect("expected.json parses");
    let db = sled::open(to.join("store")).expect("sled");
    match version {
        3 => {
            // Schema 4 added the depth flag to each view's record.
            #[derive(Serialize, Deserialize)]
            struct MetaOfSchema3 {
                label: Label,
                source: lore::store::views::ViewSource,
                bytes: u64,
                created_at: u64,
            }
            let metas = db
                .open_tree(lore::store::views::VIEW_META_TREE)
                .expect("view meta");
            for entry in metas.iter() {
                let (key, value) = entry.expect("record");
                let meta: lore::store::views::ViewMeta =
                    lore::store::views::decode(&value).expect("meta");
                let old = MetaOfSchema3 {
                    label: meta.label,
                    source: meta.source,
                    bytes: meta.bytes,
                    created_at: meta.created_at,
                };
                metas
                    .insert(key, lore::store::views::encode(&old).expect("encode"))
                    .expect("rewrite");
            }
        }
        2 => {
            for tree in [
                lore::store::unknowns::UNKNOWN_META_TREE,
                lore::store::unknowns::UNKNOWN_CROPS_TREE,
                lore::store::evidence::EVIDENCE_TREE,
            ] {
                db.drop_tree(tree).expect("drop");
            }
            expected.unknowns_queued = 0;
        }
        1 => {
            for tree in db.tree_names() {
                if tree.as_ref() != META_TREE.as_bytes() && tree.as_ref() != b"__sled__default" {
                    db.drop_tree(tree).expect("drop");
                }
            }
            expected = Expected {
                schema_version: 1,
                nodes: 0,
                stored_views: 0,
                classes: Vec::new(),
                answers: expected
                    .answers
                    .into_iter()
                    .map(|(o, _)| (o, String::new()))
                    .collect(),
                unknowns_queued: 0,
                corrections: 0,
            };
        }
        _ => panic!("no downgrade to schema {version} is written"),
    }
    db.open_tree(META_TREE)
        .expect("meta")
        .insert(SCHEMA_VERSION_KEY, &version.to_be_bytes())
        .expect("version");
    db.flush().expect("flush");
    drop(db);
    expected.schema_version = version;
    write_expected(to, &expected);
    let db = sled::open(to.join("store")).expect("reopen");
    assert_eq!(
        lore::store::migrate::stored_version(&db).expect("version"),
        version
    );
}
