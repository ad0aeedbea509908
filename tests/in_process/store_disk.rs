//! Disk use of the sled store: what learning views one request at a time, forgetting half of them and
//! compacting leave on disk.

use lore::engine::{CropInput, Engine};
use lore_vision::ImageInput;

use crate::support::{self, crop, label};

/// Real ETH-80 crops when the shared data set is present, so byte sizes are realistic.
fn eth80_crops(limit: usize) -> Option<Vec<(CropInput, String)>> {
    // `../shared/data` beside the repository, unless `LORE_SHARED_DATA` says otherwise.
    let root = std::env::var_os("LORE_SHARED_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"))
        .join("eth80");
    let mut categories: Vec<_> = std::fs::read_dir(&root)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .collect();
    categories.sort();
    let per_category = limit / categories.len().max(1);
    let mut out = Vec::new();
    for category in &categories {
        let name = category.file_name()?.to_string_lossy().into_owned();
        let mut files: Vec<_> = walk(category);
        files.retain(|p| p.extension().is_some_and(|e| e == "jpg"));
        files.sort();
        for rgb in files.into_iter().take(per_category) {
            let mask =
                rgb.with_file_name(format!("{}-mask.png", rgb.file_stem()?.to_string_lossy()));
            out.push((
                CropInput {
                    rgb: ImageInput::encoded(std::fs::read(&rgb).ok()?),
                    depth: None,
                    mask: std::fs::read(&mask).ok().map(ImageInput::encoded),
                },
                name.clone(),
            ));
        }
    }
    Some(out)
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.is_dir() {
            out.extend(walk(&path));
        } else {
            out.push(path);
        }
    }
    out
}

fn du(dir: &std::path::Path) -> u64 {
    walk(dir)
        .iter()
        .filter_map(|p| p.metadata().ok())
        .map(|m| m.len())
        .sum()
}

async fn learn_one_by_one(engine: &Engine, crops: Vec<(CropInput, String)>) {
    for (crop, category) in crops {
        engine
            .learn_examples(vec![(crop, label(&category))])
            .await
            .expect("learned");
    }
}

/// `cargo test --release --test in_process disk_use_report -- --ignored --nocapture`
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "measurement for docs/benchmarks.md; takes a minute"]
async fn disk_use_report() {
    let crops =
        eth80_crops(1600).expect("ETH-80 under ../shared/data/eth80 (or $LORE_SHARED_DATA)");
    let categories: std::collections::BTreeSet<String> =
        crops.iter().map(|(_, c)| c.clone()).collect();
    let engine = support::open();
    let views = crops.len();
    learn_one_by_one(&engine, crops).await;
    let show = |stage: &str, engine: &Engine| {
        let stats = engine.stats().expect("stats");
        eprintln!(
            "{stage}: views {} view_bytes {} nodes {} bytes_on_disk {} du {}",
            stats.stored_views,
            stats.view_bytes,
            stats.nodes,
            stats.bytes_on_disk,
            du(engine.store().path()),
        );
    };
    eprintln!("learned {views} views");
    show("after learning", &engine);
    for category in categories.iter().take(categories.len() / 2) {
        engine.forget(category, None).await.expect("forgot");
    }
    show("after forgetting half", &engine);
    eprintln!(
        "journal entries kept: {}",
        engine.learner().store().journal_len()
    );
    let dir = engine.shutdown().await;
    eprintln!("after shutdown: du {}", du(dir.path()));
    let report = lore::store::compact::compact(dir.path()).expect("compacted");
    eprintln!("compaction: {report:?}");
    let engine = support::wrap(support::reopen(&dir, |_| {}), dir);
    show("after compaction", &engine);
    eprintln!("storage {:?}", engine.stats().expect("stats").storage);
}

/// What a reopened store must answer as before: the network's shape, the views by id, the answers.
async fn network_state(engine: &Engine) -> (u64, u64, u64, Vec<u64>, Vec<String>) {
    let stats = engine.stats().expect("stats");
    let ids = engine
        .list_views("stripes", None)
        .expect("views")
        .into_iter()
        .map(|v| v.id)
        .collect();
    let mut answers = Vec::new();
    for view in 0..8 {
        for category in ["ball", "stripes", "checker"] {
            let answer = engine
                .classify(&crop(category, 100 + view), Some(3))
                .await
                .expect("classified");
            answers.push(format!("{}/{:?}", answer.category, answer.instance));
        }
    }
    (stats.nodes, stats.edges, stats.inputs_learned, ids, answers)
}

/// Views learned one request at a time, half of them forgotten: forgetting leaves the space on disk (sled
/// reuses a segment only once it is nearly empty), `/v1/stats` reports it as reclaimable, and compaction
/// frees it, keeping the network, the view ids and the answers as they were.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn compaction_frees_what_forgetting_left_and_keeps_the_network() {
    let engine = support::open_with(|c| c.checkpoint_every = 32);
    for view in 0..120 {
        for category in ["ball", "stripes"] {
            engine
                .learn_examples(vec![(crop(category, view), label(category))])
                .await
                .expect("learned");
        }
    }
    engine.forget("ball", None).await.expect("forgot");
    let stats = engine.stats().expect("stats");
    assert_eq!(stats.stored_views, 120);
    let storage = stats.storage;
    assert_eq!(storage.on_disk_bytes, stats.bytes_on_disk);
    assert_eq!(
        storage.reclaimable_bytes,
        storage.on_disk_bytes - storage.live_bytes
    );
    assert!(storage.live_bytes >= stats.view_bytes, "{storage:?}");
    // The journal a checkpoint covers is dropped, so at most one interval of entries is kept.
    assert!(engine.learner().store().journal_len() <= 32);
    let before = network_state(&engine).await;

    // A server holding the store refuses compaction and keeps serving.
    let err = lore::store::compact::compact(engine.store().path()).unwrap_err();
    assert!(
        err.to_string().contains("in use by another process"),
        "{err}"
    );
    assert_eq!(network_state(&engine).await, before);

    let dir = engine.shutdown().await;
    let report = lore::store::compact::compact(dir.path()).expect("compacted");
    assert!(
        report.swapped && report.after_bytes < report.before_bytes,
        "compaction did not shrink the store: {report:?}"
    );
    let engine = support::wrap(support::reopen(&dir, |c| c.checkpoint_every = 32), dir);
    let after = engine.stats().expect("stats").storage;
    // The live figure before shutdown may be up to 30 s old (it is cached), so only the garbage is compared.
    assert!(
        after.reclaimable_bytes < storage.reclaimable_bytes,
        "before {storage:?}, after {after:?}"
    );
    assert_eq!(network_state(&engine).await, before);
    // Ids handed out after compaction stay above the stored ones, so new learning is kept too.
    engine
        .learn_examples(vec![(crop("checker", 0), label("checker"))])
        .await
        .expect("learned after compaction");
    let dir = engine.shutdown().await;
    let engine = support::reopen(&dir, |c| c.checkpoint_every = 32);
    let stats = engine.stats().expect("stats");
    assert_eq!(stats.stored_views, 121);
    assert_eq!(stats.inputs_learned, before.2 + 1);
    assert_eq!(engine.list_views("checker", None).expect("views").len(), 1);
}

/// Bytes of the learner's checkpoint (its global state and node records): what the bound allows on top of
/// the live bytes, since a checkpoint is rewritten whole and sled keeps the previous one until it reclaims it.
fn checkpoint_bytes(engine: &Engine) -> u64 {
    ["learner_global", "learner_nodes"]
        .iter()
        .map(|name| {
            engine
                .store()
                .tree(name)
                .expect("tree")
                .iter()
                .map(|e| {
                    let (k, v) = e.expect("record");
                    (k.len() + v.len()) as u64
                })
                .sum::<u64>()
        })
        .sum()
}

fn crop_files(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut files = walk(&dir.join(lore::store::view_files::VIEWS_DIR));
    files.sort();
    files
}

/// The crops live in files beside sled, so forgetting frees them at once and a compacted store stays within
/// 1.5 times its live bytes plus one checkpoint (sled alone kept about 2.3 times).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_compacted_store_stays_within_one_and_a_half_times_its_live_data() {
    let engine = support::open_with(|c| c.checkpoint_every = 64);
    for view in 0..150 {
        for category in ["ball", "stripes"] {
            engine
                .learn_examples(vec![(crop(category, view), label(category))])
                .await
                .expect("learned");
        }
    }
    assert_eq!(crop_files(engine.store().path()).len(), 300);
    engine.forget("ball", None).await.expect("forgot");
    // Forgetting deletes the forgotten views' files once the removal is durable.
    assert_eq!(crop_files(engine.store().path()).len(), 150);
    let before = network_state(&engine).await;
    let dir = engine.shutdown().await;
    lore::store::compact::compact(dir.path()).expect("compacted");
    let engine = support::wrap(support::reopen(&dir, |c| c.checkpoint_every = 64), dir);
    assert_eq!(crop_files(engine.store().path()).len(), 150);
    let storage = engine.store().measure_usage().expect("usage");
    let checkpoint = checkpoint_bytes(&engine);
    assert!(
        storage.on_disk_bytes as f64 <= 1.5 * (storage.live_bytes + checkpoint) as f64,
        "{storage:?}, checkpoint {checkpoint} bytes"
    );
    let stats = engine.stats().expect("stats");
    assert!(storage.live_bytes >= stats.view_bytes, "{storage:?}");
    assert_eq!(network_state(&engine).await, before);
}

/// A crash after a view's crop file was written but before its record committed leaves a file no record
/// names (and maybe a temporary file); opening removes both and keeps every stored view readable.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn crop_files_left_by_a_crash_are_swept_on_open() {
    let engine = support::open();
    for view in 0..3 {
        engine
            .learn_examples(vec![(crop("ball", view), label("ball"))])
            .await
            .expect("learned");
    }
    let dir = engine.shutdown().await;
    let kept = crop_files(dir.path());
    assert_eq!(kept.len(), 3);
    let views = dir.path().join(lore::store::view_files::VIEWS_DIR);
    let orphan = views.join(format!("{:016x}.bin", u64::MAX - 1));
    std::fs::copy(&kept[0], &orphan).expect("orphan");
    std::fs::write(views.join(format!("{:016x}.tmp", u64::MAX - 2)), b"partial").expect("temp");
    let engine = support::wrap(support::reopen(&dir, |_| {}), dir);
    assert_eq!(crop_files(engine.store().path()), kept);
    for view in engine.list_views("ball", None).expect("views") {
        engine.view_thumbnail(view.id).expect("thumbnail");
    }
}

/// A view record whose crop file is gone is corruption, not a view to skip: opening the store (which samples
/// the stored views for the held-out model) is refused with a storage error naming the view.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_missing_crop_file_is_a_storage_error_naming_the_view() {
    let engine = support::open();
    engine
        .learn_examples(vec![(crop("ball", 0), label("ball"))])
        .await
        .expect("learned");
    let id = engine.list_views("ball", None).expect("views")[0].id;
    let dir = engine.shutdown().await;
    std::fs::remove_file(
        dir.path()
            .join(lore::store::view_files::VIEWS_DIR)
            .join(format!("{id:016x}.bin")),
    )
    .expect("removed");
    let features = lore_features::synthetic_service(64).expect("synthetic");
    let err = match Engine::open_with_features(support::config(dir.path(), |_| {}), features) {
        Ok(engine) => engine
            .view_thumbnail(id)
            .expect_err("a view without its crops"),
        Err(e) => e,
    };
    assert_eq!(err.code(), "storage_error", "{err}");
    assert!(
        err.to_string()
            .contains(&format!("stored view {id} is corrupt")),
        "{err}"
    );
}
