//! The pure-Rust candle backend against the same expectations as the ONNX Runtime one: ImageNet classes
//! on sample photos, features that agree with ONNX Runtime's on photos and ETH-80 views, batching, and
//! refusing missing or altered weights.
//!
//! The model must be installed (`cargo run --release -- setup-model`); its absence is a failure, not a
//! skip. The datasets are read from `../shared/data` (or `LORE_SHARED_DATA`) and tests skip without them;
//! the comparison with ONNX Runtime also skips where that runtime is not installed.

use crate::common;

use common::{argmax, cosine, data_set, load_square, model_dir, softmax};

use image::RgbImage;
use lore_features::candle::CandleBackend;
use lore_features::{
    find_onnxruntime_library, Embedding, FeatureBackend, FeatureError, FeatureService,
    ModelManifest, OrtBackend, ServiceConfig,
};

fn backend() -> CandleBackend {
    let dir = model_dir();
    CandleBackend::open(&dir).unwrap_or_else(|e| {
        panic!(
            "cannot load the feature model from {}: {e}\n\
             install it with `cargo run --release -- setup-model` (or point LORE_MODEL_DIR at one)",
            dir.display()
        )
    })
}

const PHOTOS: [&str; 4] = [
    "coffee.png",
    "chelsea.png",
    "rocket.jpg",
    "motorcycle_left.png",
];

fn sample_images(size: u32) -> Option<Vec<RgbImage>> {
    let photos = data_set("photos")?;
    Some(
        PHOTOS
            .iter()
            .map(|f| load_square(&photos.join(f), size))
            .collect(),
    )
}

#[test]
fn sample_photos_get_their_imagenet_classes() {
    let mut model = backend();
    let Some(photos) = data_set("photos") else {
        return;
    };
    let size = model.manifest().input_size;
    // Accepted top-1 classes (neighbouring classes where the photo fits several) and the least
    // probability demanded of the winner.
    let cases: [(&str, &[usize], f32); 4] = [
        ("coffee.png", &[967], 0.9),
        ("chelsea.png", &[281, 282, 285], 0.0),
        ("rocket.jpg", &[657, 744], 0.0),
        ("motorcycle_left.png", &[665, 670], 0.0),
    ];
    for (file, classes, min_p) in cases {
        let img = load_square(&photos.join(file), size);
        let out = model.embed(&[img]).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].features.len(), model.manifest().feature_dim);
        assert_eq!(Some(out[0].logits.len()), model.manifest().num_classes);
        let p = softmax(&out[0].logits);
        let top = argmax(&p);
        eprintln!("{file}: top-1 {top} p={:.3}", p[top]);
        assert!(
            classes.contains(&top) && p[top] >= min_p,
            "{file}: top-1 {top} (p={:.3}), expected one of {classes:?} with p >= {min_p}",
            p[top]
        );
    }
}

#[test]
fn features_agree_with_onnx_runtime() {
    let dir = model_dir();
    if find_onnxruntime_library(&dir).is_none() {
        eprintln!(
            "skipped: ONNX Runtime is not installed in {}, nothing to compare with",
            dir.display()
        );
        return;
    }
    let mut candle = backend();
    let mut ort = OrtBackend::open(&dir)
        .unwrap_or_else(|e| panic!("cannot load the ONNX model from {}: {e}", dir.display()));
    let (Some(photos), Some(eth80)) = (data_set("photos"), data_set("eth80")) else {
        return;
    };
    let size = candle.manifest().input_size;
    let mut images: Vec<(String, RgbImage)> = PHOTOS
        .iter()
        .map(|f| (f.to_string(), load_square(&photos.join(f), size)))
        .collect();
    for view in [
        "apple/apple1/apple1-000-000.jpg",
        "car/car1/car1-066-063.jpg",
        "cow/cow1/cow1-090-000.jpg",
        "cup/cup1/cup1-022-180.jpg",
        "dog/dog1/dog1-045-270.jpg",
        "horse/horse1/horse1-035-135.jpg",
    ] {
        let path = eth80.join(view);
        images.push((view.to_owned(), load_square(&path, size)));
    }
    let batch: Vec<RgbImage> = images.iter().map(|(_, img)| img.clone()).collect();
    let ours = candle.embed(&batch).unwrap();
    let theirs = ort.embed(&batch).unwrap();
    assert_eq!(ours.len(), theirs.len());
    for ((name, _), (a, b)) in images.iter().zip(ours.iter().zip(&theirs)) {
        let features = cosine(&a.features, &b.features);
        let logits = cosine(&a.logits, &b.logits);
        eprintln!(
            "{name}: 1 - cosine: features {:.1e}, logits {:.1e}",
            1.0 - features,
            1.0 - logits
        );
        assert!(
            features >= 0.9999,
            "{name}: features differ from ONNX Runtime's (cosine {features})"
        );
        assert!(
            logits >= 0.9999,
            "{name}: logits differ from ONNX Runtime's (cosine {logits})"
        );
        assert_eq!(
            argmax(&a.logits),
            argmax(&b.logits),
            "{name}: top-1 class differs from ONNX Runtime's"
        );
    }
}

fn assert_close(a: &[Embedding], b: &[Embedding]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        for (u, v) in [(&x.features, &y.features), (&x.logits, &y.logits)] {
            assert_eq!(u.len(), v.len());
            let worst = u
                .iter()
                .zip(v.iter())
                .map(|(p, q)| (p - q).abs() / (1.0 + q.abs()))
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "outputs differ by {worst}");
        }
    }
}

#[test]
fn a_batch_gives_the_same_outputs_as_one_by_one() {
    let mut model = backend();
    let Some(images) = sample_images(model.manifest().input_size) else {
        return;
    };
    let batched = model.embed(&images).unwrap();
    let single: Vec<Embedding> = images
        .iter()
        .flat_map(|img| model.embed(std::slice::from_ref(img)).unwrap())
        .collect();
    assert_close(&batched, &single);
    let distinct = cosine(&batched[0].features, &batched[1].features);
    assert!(distinct < 0.9, "different photos look alike ({distinct})");
}

#[test]
fn the_service_runs_the_candle_backend() {
    let mut model = backend();
    let Some(images) = sample_images(model.manifest().input_size) else {
        return;
    };
    let expected = model.embed(&images[..2]).unwrap();
    let service = FeatureService::start(model, ServiceConfig::default()).unwrap();
    let answers = service.embed_blocking(images[..2].to_vec()).unwrap();
    assert_close(&answers, &expected);
    service.shutdown();
}

#[test]
fn inputs_of_the_wrong_size_are_refused() {
    let mut model = backend();
    assert!(model.embed(&[]).unwrap().is_empty());
    let size = model.manifest().input_size;
    let err = model
        .embed(&[RgbImage::new(size, size), RgbImage::new(size - 1, size)])
        .unwrap_err();
    assert!(matches!(err, FeatureError::InvalidInput(_)), "{err}");
}

#[test]
fn a_missing_model_says_how_to_install_it() {
    let empty = tempfile::tempdir().unwrap();
    let err = CandleBackend::open(empty.path()).err().unwrap();
    assert!(matches!(err, FeatureError::ModelMissing { .. }), "{err}");
    assert!(err.to_string().contains("setup-model"), "{err}");
}

/// A model directory holding the installed manifest and a copy of the weights changed by `edit`.
fn altered_model(edit: impl FnOnce(&mut Vec<u8>)) -> (tempfile::TempDir, ModelManifest) {
    let src = model_dir();
    let manifest = ModelManifest::load(&src).unwrap_or_else(|e| {
        panic!("{e}\ninstall the model with `cargo run --release -- setup-model`")
    });
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = std::fs::read(manifest.safetensors_path(&src)).unwrap();
    edit(&mut bytes);
    std::fs::write(manifest.safetensors_path(dir.path()), bytes).unwrap();
    (dir, manifest)
}

#[test]
fn weights_that_do_not_match_the_manifest_are_refused() {
    let (dir, manifest) = altered_model(|bytes| {
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
    });
    let err = CandleBackend::load(manifest.clone(), dir.path())
        .err()
        .unwrap();
    assert!(matches!(err, FeatureError::Corrupt { .. }), "{err}");

    // A manifest without a weights digest cannot vouch for them either.
    let (dir, mut manifest) = altered_model(|_| {});
    manifest.safetensors_sha256 = None;
    let err = CandleBackend::load(manifest, dir.path()).err().unwrap();
    assert!(matches!(err, FeatureError::Manifest { .. }), "{err}");
}

#[test]
fn the_onnx_file_is_not_needed() {
    let (dir, manifest) = altered_model(|_| {});
    let mut model = CandleBackend::load(manifest, dir.path()).unwrap();
    let size = model.manifest().input_size;
    let out = model.embed(&[RgbImage::new(size, size)]).unwrap();
    assert!(out[0].features.iter().all(|v| v.is_finite()));
}
