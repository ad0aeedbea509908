//! The converted EfficientNet-Lite0 through lore's public feature API: ImageNet predictions on sample
//! photos (is the model loaded and fed correctly?), feature geometry on ETH-80 views, batching, and the
//! service's queue behaviour.
//!
//! The model must be installed (`cargo run --release -- setup-model`); its absence is a failure, not a
//! skip. The datasets are read from `../shared/data` (or `LORE_SHARED_DATA`) and tests skip without them.

use crate::common;

use common::{argmax, cosine, data_set, load_square, model_dir, softmax};

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Duration;

use image::RgbImage;
use lore_features::{
    setup_model, Embedding, FeatureBackend, FeatureError, FeatureService, ModelManifest,
    Normalisation, OrtBackend, ServiceConfig,
};

fn backend() -> OrtBackend {
    let dir = model_dir();
    OrtBackend::open(&dir).unwrap_or_else(|e| {
        panic!(
            "cannot load the feature model from {}: {e}\n\
             install it with `cargo run --release -- setup-model` (or point LORE_MODEL_DIR at one)",
            dir.display()
        )
    })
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
fn views_of_one_instance_are_closer_than_other_categories() {
    let mut model = backend();
    let Some(eth80) = data_set("eth80") else {
        return;
    };
    let size = model.manifest().input_size;
    let instances = [
        "apple/apple1",
        "car/car1",
        "cow/cow1",
        "cup/cup1",
        "dog/dog1",
        "horse/horse1",
        "pear/pear1",
        "tomato/tomato1",
    ];
    let mut views: Vec<(usize, Vec<f32>)> = Vec::new();
    for (k, inst) in instances.iter().enumerate() {
        let dir = eth80.join(inst);
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "jpg"))
            .collect();
        files.sort();
        // Every fifth viewpoint spans the whole viewing sphere at a ninth of the cost.
        let imgs: Vec<RgbImage> = files
            .iter()
            .step_by(5)
            .map(|p| load_square(p, size))
            .collect();
        assert!(imgs.len() >= 5, "{}: too few views", dir.display());
        for chunk in imgs.chunks(4) {
            for e in model.embed(chunk).unwrap() {
                views.push((k, e.features));
            }
        }
    }
    for (k, inst) in instances.iter().enumerate() {
        let (mut same, mut n_same, mut other, mut n_other) = (0.0, 0, 0.0, 0);
        for (i, (ki, a)) in views.iter().enumerate() {
            if *ki != k {
                continue;
            }
            for (j, (kj, b)) in views.iter().enumerate() {
                if i == j {
                    continue;
                }
                if *kj == k {
                    same += cosine(a, b);
                    n_same += 1;
                } else {
                    other += cosine(a, b);
                    n_other += 1;
                }
            }
        }
        let (same, other) = (same / n_same as f32, other / n_other as f32);
        eprintln!("{inst}: mean cosine same instance {same:.3}, other categories {other:.3}");
        assert!(
            same > other + 0.1,
            "{inst}: same-instance views ({same:.3}) not clearly closer than other categories ({other:.3})"
        );
    }
}

fn sample_images(size: u32) -> Option<Vec<RgbImage>> {
    let photos = data_set("photos")?;
    Some(
        [
            "coffee.png",
            "chelsea.png",
            "rocket.jpg",
            "motorcycle_left.png",
        ]
        .iter()
        .map(|f| load_square(&photos.join(f), size))
        .collect(),
    )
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
            assert!(worst < 1e-4, "outputs differ by {worst}");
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
fn the_service_answers_concurrent_requests_in_order() {
    let mut model = backend();
    let Some(images) = sample_images(model.manifest().input_size) else {
        return;
    };
    let expected = model.embed(&images).unwrap();
    let service = FeatureService::start(
        model,
        ServiceConfig {
            queue_capacity: 16,
            max_batch: 3,
        },
    )
    .unwrap();

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .build()
        .unwrap();
    let answers = runtime.block_on(async {
        let tasks: Vec<_> = (0..images.len())
            .map(|i| {
                let service = service.clone();
                let img = images[i].clone();
                tokio::spawn(async move { service.embed(vec![img]).await })
            })
            .collect();
        let mut answers = Vec::new();
        for t in tasks {
            answers.extend(t.await.unwrap().unwrap());
        }
        answers
    });
    assert_close(&answers, &expected);

    // A request larger than the batch limit is split and reassembled.
    let all = service.embed_blocking(images.clone()).unwrap();
    assert_close(&all, &expected);
    assert!(service.embed_blocking(Vec::new()).unwrap().is_empty());

    let wrong = RgbImage::new(10, 10);
    assert!(matches!(
        service.embed_blocking(vec![wrong]),
        Err(FeatureError::InvalidInput(_))
    ));

    service.shutdown();
    assert!(matches!(
        service.embed_blocking(vec![images[0].clone()]),
        Err(FeatureError::Shutdown)
    ));
}

#[test]
fn setup_keeps_an_installed_model() {
    let dir = model_dir();
    let before = ModelManifest::load(&dir).unwrap_or_else(|e| {
        panic!("{e}\ninstall the model with `cargo run --release -- setup-model`")
    });
    let onnx = before.onnx_path(&dir);
    let mtime = std::fs::metadata(&onnx).unwrap().modified().unwrap();
    let after = setup_model(&dir).unwrap();
    assert_eq!(after, before);
    assert_eq!(std::fs::metadata(&onnx).unwrap().modified().unwrap(), mtime);
    assert!(before.id.starts_with("efficientnet-lite0@"));
    assert!(before.id.ends_with(&before.onnx_sha256[..12]));
}

#[test]
fn a_missing_model_says_how_to_install_it() {
    let empty = tempfile::tempdir().unwrap();
    let err = OrtBackend::open(empty.path()).err().unwrap();
    assert!(matches!(err, FeatureError::ModelMissing { .. }), "{err}");
    assert!(err.to_string().contains("setup-model"), "{err}");
}

/// Test double for the queue: blocks inside `embed` until released, so the queue state is known.
struct GatedBackend {
    manifest: ModelManifest,
    started: mpsc::Sender<usize>,
    release: mpsc::Receiver<()>,
}

impl FeatureBackend for GatedBackend {
    fn embed(&mut self, batch: &[RgbImage]) -> Result<Vec<Embedding>, FeatureError> {
        self.started.send(batch.len()).unwrap();
        self.release
            .recv_timeout(Duration::from_secs(30))
            .map_err(|_| FeatureError::Runtime("never released".into()))?;
        Ok(batch
            .iter()
            .map(|img| Embedding {
                features: vec![f32::from(img.get_pixel(0, 0)[0])],
                logits: vec![0.0],
            })
            .collect())
    }

    fn manifest(&self) -> &ModelManifest {
        &self.manifest
    }
}

fn tiny_manifest() -> ModelManifest {
    ModelManifest {
        id: "gated@000000000000".into(),
        name: "gated".into(),
        source_package: "none".into(),
        source_version: "0".into(),
        source_file_sha256: "0".repeat(64),
        onnx_file: "none.onnx".into(),
        onnx_sha256: "0".repeat(64),
        safetensors_file: "none.safetensors".into(),
        safetensors_sha256: None,
        input_name: "input".into(),
        input_size: 4,
        normalisation: Normalisation {
            scale: 1.0,
            offset: 0.0,
        },
        feature_dim: 1,
        num_classes: Some(1),
        feature_output: "features".into(),
        logits_output: "logits".into(),
        channels: "rgb".into(),
        layout: "nchw".into(),
    }
}

fn pixel_image(value: u8) -> RgbImage {
    RgbImage::from_pixel(4, 4, image::Rgb([value, 0, 0]))
}

#[test]
fn a_full_queue_is_refused_at_once_and_queued_work_is_batched() {
    let (started_tx, started) = mpsc::channel();
    let (release, release_rx) = mpsc::channel();
    let service = FeatureService::start(
        GatedBackend {
            manifest: tiny_manifest(),
            started: started_tx,
            release: release_rx,
        },
        ServiceConfig {
            queue_capacity: 2,
            max_batch: 8,
        },
    )
    .unwrap();

    let spawn = |v: u8| {
        let service = service.clone();
        std::thread::spawn(move || service.embed_blocking(vec![pixel_image(v)]))
    };
    let first = spawn(1);
    // The worker now holds request 1 inside the backend, so the queue itself is empty.
    assert_eq!(started.recv_timeout(Duration::from_secs(10)).unwrap(), 1);
    let second = spawn(2);
    let third = spawn(3);
    while service.queue_len() < 2 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let refused_at = std::time::Instant::now();
    assert!(matches!(
        service.embed_blocking(vec![pixel_image(4)]),
        Err(FeatureError::Overloaded)
    ));
    assert!(refused_at.elapsed() < Duration::from_secs(1));

    release.send(()).unwrap();
    // Requests 2 and 3 waited together and go to the backend as one batch.
    assert_eq!(started.recv_timeout(Duration::from_secs(10)).unwrap(), 2);
    release.send(()).unwrap();
    for (handle, v) in [(first, 1.0), (second, 2.0), (third, 3.0)] {
        let out = handle.join().unwrap().unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].features, vec![v]);
    }
    service.shutdown();
}
