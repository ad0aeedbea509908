//! ETH-80 features for the offline protocols, extracted once per build with the real model.

use std::path::{Path, PathBuf};

use lore_client::locations::{model_dir, shared_data};

/// ETH-80 features (whole 256×256 view resized to 224, EfficientNet-Lite0, L2-normalised) as a row-major
/// float32 file with a `.json` row list beside it. `LORE_FEATURE_CACHE` names an existing one; otherwise they
/// are extracted once with the real model into the build's scratch directory and reused by later tests.
/// `None` (with a message) when ETH-80 is absent.
pub fn eth80_feature_cache() -> Option<PathBuf> {
    if let Some(path) = std::env::var_os("LORE_FEATURE_CACHE") {
        return Some(PathBuf::from(path));
    }
    let root = shared_data().join("eth80");
    if !root.is_dir() {
        eprintln!(
            "skipping: ETH-80 not found under {} (set LORE_SHARED_DATA)",
            root.display()
        );
        return None;
    }
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join("eth80-lite0.f32");
    // Tests of one binary run on parallel threads: one extracts while the others wait for its file
    // instead of writing the same file at the same time.
    static EXTRACTION: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _extracting = EXTRACTION
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if path.is_file() && path.with_extension("json").is_file() {
        return Some(path);
    }
    extract_eth80(&root, &path);
    Some(path)
}

fn extract_eth80(root: &Path, out: &Path) {
    use lore_features::{l2_normalise, FeatureBackend, FeatureService, OrtBackend, ServiceConfig};
    let model_dir = model_dir();
    let backend = OrtBackend::open(&model_dir).unwrap_or_else(|e| {
        panic!(
            "{e} (model dir {}); run `cargo run --release -- setup-model`",
            model_dir.display()
        )
    });
    let size = backend.manifest().input_size;
    let service = FeatureService::start(backend, ServiceConfig::default()).unwrap();
    let mut files = Vec::new();
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    dirs.sort();
    for category in dirs.iter().filter(|d| d.is_dir()) {
        let mut instances: Vec<PathBuf> = std::fs::read_dir(category)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        instances.sort();
        for instance in instances.iter().filter(|d| d.is_dir()) {
            let mut views: Vec<PathBuf> = std::fs::read_dir(instance)
                .unwrap()
                .map(|e| e.unwrap().path())
                .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
                .collect();
            views.sort();
            for view in views {
                files.push((
                    category.file_name().unwrap().to_string_lossy().into_owned(),
                    instance.file_name().unwrap().to_string_lossy().into_owned(),
                    view,
                ));
            }
        }
    }
    eprintln!(
        "extracting features of {} ETH-80 views (once per build)",
        files.len()
    );
    let mut bytes = Vec::with_capacity(files.len() * 1280 * 4);
    let mut rows = Vec::with_capacity(files.len());
    for chunk in files.chunks(8) {
        let images = chunk
            .iter()
            .map(|(_, _, file)| {
                let rgb = image::open(file).unwrap().to_rgb8();
                image::imageops::resize(&rgb, size, size, image::imageops::FilterType::Triangle)
            })
            .collect();
        for ((category, instance, file), embedding) in
            chunk.iter().zip(service.embed_blocking(images).unwrap())
        {
            let mut v = embedding.features;
            l2_normalise(&mut v);
            for x in v {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
            rows.push(serde_json::json!({
                "category": category,
                "instance": instance,
                "file": file.file_name().unwrap().to_string_lossy(),
            }));
        }
    }
    service.shutdown();
    let tmp = out.with_extension("f32.partial");
    std::fs::write(&tmp, bytes).unwrap();
    std::fs::write(
        out.with_extension("json"),
        serde_json::to_vec(&rows).unwrap(),
    )
    .unwrap();
    std::fs::rename(tmp, out).unwrap();
}
