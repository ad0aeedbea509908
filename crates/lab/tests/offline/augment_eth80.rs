//! Does augmenting teaching views (Finn, Fu & Siranart: lighting offsets in L*a*b*, background replaced through the
//! mask) make classes learned in one setting hold in another? ETH-80, one held-out instance per category,
//! LB-SOINN and streaming LDA trained with and without two augmented copies of every training view, tested on
//! the held-out views as captured and in a "different setting" (each held-out view on a new background
//! under shifted lighting, drawn with seeds the training copies never use).
//!
//! Features follow `features::eth80_feature_cache()` (whole view resized to 224, EfficientNet-Lite0,
//! L2-normalised); the augmented ones are extracted once per build into `CARGO_TARGET_TMPDIR`.
//! `cargo test --release --test offline augment_eth80 -- --nocapture` prints the table of `docs/evaluation.md`.

use crate::features;
use lore_client::locations;

use std::path::{Path, PathBuf};
use std::time::Instant;

use image::{GrayImage, RgbImage};
use lore_lab::baselines::{LabelLevel, OnlineClassifier, SoinnLearner, StreamingLda};
use lore_lab::eval::feature_rows::{load_feature_cache, split, FeatureRow};
use lore_learner::{Label, SoinnConfig};
use lore_vision::augment::{augment_rgb, copy_seed, replace_background, shift_lab, AugmentOptions};
use rand::{Rng, SeedableRng};

const DIM: usize = 1280;
/// Copies per training view.
const COPIES: usize = 2;
/// Seed domains: training copies and the shifted test views never share a generator stream.
const TRAIN_SEED: u64 = 0x7EAC_0001;
const SHIFT_SEED: u64 = 0x5E77_0002;
const PHOTO_SEED: u64 = 0xF070_0003;

fn train_options() -> AugmentOptions {
    AugmentOptions {
        copies: COPIES,
        ..AugmentOptions::default()
    }
}

/// The other setting: the same kinds of change, one per held-out view.
fn shift_options() -> AugmentOptions {
    AugmentOptions {
        copies: 1,
        ..AugmentOptions::default()
    }
}

fn view_path(meta: &FeatureRow) -> PathBuf {
    locations::shared_data()
        .join("eth80")
        .join(&meta.category)
        .join(&meta.instance)
        .join(&meta.file)
}

/// Features of `copies` augmented versions of every row (row-major: row 0's copies, then row 1's, ...),
/// cached as `name` under the build's scratch directory. Returns them and the extraction time per image.
fn augmented_features(
    name: &str,
    meta: &[FeatureRow],
    copies: usize,
    domain: u64,
    make: &dyn Fn(&RgbImage, &GrayImage, u64) -> RgbImage,
) -> (Vec<f32>, Option<f64>) {
    use lore_features::{l2_normalise, FeatureBackend, FeatureService, OrtBackend, ServiceConfig};
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    if let Ok(bytes) = std::fs::read(&path) {
        if bytes.len() == meta.len() * copies * DIM * 4 {
            let v = bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            return (v, None);
        }
    }
    let backend = OrtBackend::open(&locations::model_dir()).expect("the feature model");
    let size = backend.manifest().input_size;
    let service = FeatureService::start(backend, ServiceConfig::default()).unwrap();
    eprintln!(
        "extracting {} augmented ETH-80 views into {} (once per build)",
        meta.len() * copies,
        path.display()
    );
    let started = Instant::now();
    let mut bytes = Vec::with_capacity(meta.len() * copies * DIM * 4);
    for (chunk_start, chunk) in meta.chunks(4).enumerate().map(|(k, c)| (k * 4, c)) {
        let mut images = Vec::new();
        for (j, m) in chunk.iter().enumerate() {
            let file = view_path(m);
            let rgb = image::open(&file).unwrap().to_rgb8();
            let mask_file = file.with_file_name(m.file.replace(".jpg", "-mask.png"));
            let mask = image::open(&mask_file)
                .unwrap_or_else(|e| panic!("{}: {e}", mask_file.display()))
                .to_luma8();
            for k in 0..copies {
                let seed = copy_seed(domain ^ (chunk_start + j) as u64, k);
                let aug = make(&rgb, &mask, seed);
                images.push(image::imageops::resize(
                    &aug,
                    size,
                    size,
                    image::imageops::FilterType::Triangle,
                ));
            }
        }
        for embedding in service.embed_blocking(images).unwrap() {
            let mut v = embedding.features;
            l2_normalise(&mut v);
            for x in v {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
        }
    }
    service.shutdown();
    let per_image = started.elapsed().as_secs_f64() * 1e3 / (meta.len() * copies) as f64;
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, &bytes).unwrap();
    std::fs::rename(tmp, &path).unwrap();
    let v = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    (v, Some(per_image))
}

#[derive(Default, Clone)]
struct Cell {
    accuracy: Vec<f64>,
}

impl Cell {
    fn mean(&self) -> f64 {
        mean(&self.accuracy)
    }
    fn std(&self) -> f64 {
        let n = self.accuracy.len();
        if n < 2 {
            return 0.0;
        }
        let m = self.mean();
        (self.accuracy.iter().map(|a| (a - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    }
}

/// Accuracy cells of one learner: `cells[augmented][test set]`.
struct Outcome {
    cells: [Vec<Cell>; 2],
    /// For the last test set, when grouped: (correct, total) per group over all seeds.
    groups: [Vec<(usize, usize)>; 2],
    train_ms: [f64; 2],
    stored: [f64; 2],
}

/// Trains without and with the copies (`copies[i * COPIES + k]` is copy k of row i) and tests every run on
/// each of `tests` (one feature row per view row).
fn run(
    make: &dyn Fn() -> Box<dyn OnlineClassifier>,
    meta: &[FeatureRow],
    original: &[f32],
    copies: &[f32],
    tests: &[&[f32]],
    groups: Option<&[usize]>,
    seeds: &[u64],
) -> Outcome {
    let n_groups = groups.map_or(0, |g| g.iter().max().map_or(0, |m| m + 1));
    let row = |m: &[f32], i: usize| m[i * DIM..(i + 1) * DIM].to_vec();
    let mut out = Outcome {
        cells: [
            vec![Cell::default(); tests.len()],
            vec![Cell::default(); tests.len()],
        ],
        groups: [vec![(0, 0); n_groups], vec![(0, 0); n_groups]],
        train_ms: [0.0; 2],
        stored: [0.0; 2],
    };
    for &seed in seeds {
        let sp = split(meta, seed).unwrap();
        for aug in [false, true] {
            let mut learner = make();
            let started = Instant::now();
            for &i in &sp.train {
                let label = Label::instance(meta[i].category.clone(), meta[i].instance.clone());
                learner.learn(&row(original, i), &label).unwrap();
                if aug {
                    // As the service does: the copies follow their original.
                    for k in 0..COPIES {
                        learner.learn(&row(copies, i * COPIES + k), &label).unwrap();
                    }
                }
            }
            learner.finish().unwrap();
            out.train_ms[aug as usize] += started.elapsed().as_secs_f64() * 1e3;
            out.stored[aug as usize] += learner.stored_vectors() as f64;
            for (t, test) in tests.iter().enumerate() {
                let correct = sp
                    .test
                    .iter()
                    .filter(|&&i| learner.predict(&row(test, i)).unwrap() == meta[i].category)
                    .count();
                out.cells[aug as usize][t]
                    .accuracy
                    .push(correct as f64 / sp.test.len() as f64);
            }
            if let (Some(groups), Some(test)) = (groups, tests.last()) {
                for &i in &sp.test {
                    let hit = learner.predict(&row(test, i)).unwrap() == meta[i].category;
                    let g = &mut out.groups[aug as usize][groups[i]];
                    g.0 += hit as usize;
                    g.1 += 1;
                }
            }
        }
    }
    for k in 0..2 {
        out.train_ms[k] /= seeds.len() as f64;
        out.stored[k] /= seeds.len() as f64;
    }
    out
}

/// Per seed, accuracy with augmentation minus without, on test set `t`.
fn gains(o: &Outcome, t: usize) -> Vec<f64> {
    o.cells[1][t]
        .accuracy
        .iter()
        .zip(&o.cells[0][t].accuracy)
        .map(|(a, b)| a - b)
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn show(name: &str, o: &Outcome, tests: &[&str]) {
    eprintln!("{name}");
    eprintln!("  train \\ test       {}", tests.join(" | "));
    for (aug, label) in [(0, "no augmentation"), (1, "2 copies/view  ")] {
        let cells: Vec<String> = o.cells[aug]
            .iter()
            .map(|c| format!("{:.4} ± {:.4}", c.mean(), c.std()))
            .collect();
        eprintln!(
            "  {label}   {}   train {:.0} ms, {:.0} stored vectors",
            cells.join(" | "),
            o.train_ms[aug],
            o.stored[aug]
        );
    }
    for (t, label) in tests.iter().enumerate() {
        let g = gains(o, t);
        let min = g.iter().copied().fold(f64::INFINITY, f64::min);
        let max = g.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        eprintln!(
            "  gain on {label}: {:+.2} points (per seed {:+.2} .. {:+.2})",
            100.0 * mean(&g),
            100.0 * min,
            100.0 * max
        );
    }
}

/// Which photo `photo_background` puts behind the view seeded `seed` (its first draw).
fn photo_index(n: usize, seed: u64) -> usize {
    rand_chacha::ChaCha8Rng::seed_from_u64(seed).random_range(0..n)
}

/// Photographs as backgrounds (`../shared/data/photos`): real scenes, which the procedural training
/// backgrounds never imitate. A random 256 × 256 window of a randomly scaled photo, then a lighting shift.
fn photo_background(photos: &[RgbImage], rgb: &RgbImage, mask: &GrayImage, seed: u64) -> RgbImage {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let photo = &photos[rng.random_range(0..photos.len())];
    debug_assert!(std::ptr::eq(
        photo,
        &photos[photo_index(photos.len(), seed)]
    ));
    let (w, h) = rgb.dimensions();
    let fit = (w as f32 / photo.width() as f32).max(h as f32 / photo.height() as f32);
    let scale = fit * rng.random_range(1.0..2.0f32);
    let (sw, sh) = (
        ((photo.width() as f32 * scale).ceil() as u32).max(w),
        ((photo.height() as f32 * scale).ceil() as u32).max(h),
    );
    let scaled = image::imageops::resize(photo, sw, sh, image::imageops::FilterType::Triangle);
    let (x, y) = (rng.random_range(0..=sw - w), rng.random_range(0..=sh - h));
    let bg = image::imageops::crop_imm(&scaled, x, y, w, h).to_image();
    let opts = AugmentOptions::default();
    let mut out = replace_background(rgb, mask, &bg, opts.feather_px);
    let mut draw = |r: f32| rng.random_range(-r..=r);
    let offset = [
        draw(opts.lightness_range),
        draw(opts.colour_range),
        draw(opts.colour_range),
    ];
    shift_lab(&mut out, offset);
    out
}

/// An offline comparison, not part of the suite: on a clean build it first extracts 13,120 augmented views
/// (most of the suite's time on a 2-core machine). `cargo test --release --test offline augment_eth80 --
/// --ignored --nocapture`.
#[test]
#[ignore = "offline comparison that extracts 13,120 augmented views first; run it with --ignored"]
fn augmentation_helps_in_another_setting() {
    let Some(cache) = features::eth80_feature_cache() else {
        return;
    };
    let (original, meta) = load_feature_cache(&cache, &cache.with_extension("json")).unwrap();
    assert_eq!(original.len(), meta.len() * DIM);
    let (copies, copy_ms) = augmented_features(
        "eth80-aug-v1-train2.f32",
        &meta,
        COPIES,
        TRAIN_SEED,
        &|rgb, mask, seed| augment_rgb(rgb, Some(mask), &train_options(), seed),
    );
    let (shifted, shift_ms) = augmented_features(
        "eth80-aug-v1-shift1.f32",
        &meta,
        1,
        SHIFT_SEED,
        &|rgb, mask, seed| augment_rgb(rgb, Some(mask), &shift_options(), seed),
    );
    let mut photo_files: Vec<PathBuf> = locations::data_set("photos")
        .map(|dir| {
            std::fs::read_dir(dir)
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect()
        })
        .unwrap_or_default();
    photo_files.sort();
    let photos: Vec<RgbImage> = photo_files
        .iter()
        .map(|f| image::open(f).unwrap().to_rgb8())
        .collect();
    // The same seeds as the extraction below.
    let photo_of_row: Vec<usize> = (0..meta.len())
        .map(|i| photo_index(photos.len().max(1), copy_seed(PHOTO_SEED ^ i as u64, 0)))
        .collect();
    let photo = (!photos.is_empty()).then(|| {
        augmented_features(
            "eth80-aug-v1-photo1.f32",
            &meta,
            1,
            PHOTO_SEED,
            &|rgb, mask, seed| photo_background(&photos, rgb, mask, seed),
        )
        .0
    });
    if let Some(ms) = copy_ms.or(shift_ms) {
        eprintln!("augmentation + feature extraction: {ms:.1} ms per image");
    }
    // The augmentation alone, without the network: what a copy costs on top of a feature extraction.
    let sample: Vec<&FeatureRow> = meta.iter().step_by(meta.len() / 40).collect();
    let loaded: Vec<_> = sample
        .iter()
        .map(|m| {
            let file = view_path(m);
            let mask = file.with_file_name(m.file.replace(".jpg", "-mask.png"));
            (
                image::open(&file).unwrap().to_rgb8(),
                image::open(mask).unwrap().to_luma8(),
            )
        })
        .collect();
    let started = Instant::now();
    for (k, (rgb, mask)) in loaded.iter().enumerate() {
        std::hint::black_box(augment_rgb(rgb, Some(mask), &train_options(), k as u64));
    }
    eprintln!(
        "augmentation alone (256 x 256, background + lighting): {:.1} ms per copy",
        started.elapsed().as_secs_f64() * 1e3 / loaded.len() as f64
    );
    let runs: u64 = std::env::var("LORE_AUGMENT_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(if cfg!(debug_assertions) { 1 } else { 5 });
    let seeds: Vec<u64> = (0..runs).collect();
    let mut tests: Vec<&[f32]> = vec![&original, &shifted];
    let mut names = vec!["captured", "other setting"];
    if let Some(p) = &photo {
        tests.push(p);
        names.push("photo backgrounds");
    }
    let soinn = run(
        &|| {
            Box::new(
                SoinnLearner::new(DIM, SoinnConfig::default(), LabelLevel::Category, 1).unwrap(),
            )
        },
        &meta,
        &original,
        &copies,
        &tests,
        photo.as_ref().map(|_| photo_of_row.as_slice()),
        &seeds,
    );
    show("lb-soinn (whitened, k = 1)", &soinn, &names);
    let slda = run(
        &|| Box::new(StreamingLda::new(DIM, 1e-4)),
        &meta,
        &original,
        &copies,
        &tests,
        photo.as_ref().map(|_| photo_of_row.as_slice()),
        &seeds,
    );
    show("streaming lda", &slda, &names);
    for (name, o) in [("lb-soinn", &soinn), ("streaming lda", &slda)] {
        for (g, file) in photo_files.iter().enumerate().take(o.groups[0].len()) {
            let acc = |a: usize| {
                let (c, n) = o.groups[a][g];
                c as f64 / n.max(1) as f64
            };
            eprintln!(
                "  {name}, background {}: {:.4} -> {:.4} ({} test views)",
                file.file_name().unwrap().to_string_lossy(),
                acc(0),
                acc(1),
                o.groups[0][g].1
            );
        }
    }

    // Measured over seeds 0..5: in the other setting augmentation adds 2.4 points to LB-SOINN (94.9 → 97.4 %)
    // and 1.6 to streaming LDA (95.4 → 97.0 %); on photo backgrounds 7.8 and 7.9 points (53 → 61 %); on the
    // views as captured it changes LB-SOINN by +0.06 and costs streaming LDA 0.55 points. The floors leave
    // about half of each gain, and allow at most one point of loss on captured views.
    if runs >= 5 {
        for (name, o, floor) in [("lb-soinn", &soinn, 0.012), ("streaming lda", &slda, 0.008)] {
            let shifted = mean(&gains(o, 1));
            assert!(
                shifted >= floor,
                "{name}: augmentation gains {shifted:.4} in the other setting, under {floor}"
            );
            if photo.is_some() {
                let photos = mean(&gains(o, 2));
                assert!(
                    photos >= 0.04,
                    "{name}: augmentation gains {photos:.4} on photo backgrounds, under 0.04"
                );
            }
            let clean = mean(&gains(o, 0));
            assert!(
                clean >= -0.01,
                "{name}: augmentation costs {:.4} on captured views",
                -clean
            );
        }
    }
}

/// `docs/images/augment_eth80.png`: one ETH-80 view, its mask, two training copies, three "other setting"
/// versions and one photo-background version of the same view, as the measurement above draws them.
/// `cargo test --release --test offline augment_eth80 -- --ignored regenerate_doc_image`.
#[test]
#[ignore = "writes a documentation image"]
fn regenerate_doc_image() {
    let Some(dir) = locations::data_set("eth80") else {
        return;
    };
    let file = dir.join("cow/cow1/cow1-045-090.jpg");
    let rgb = image::open(&file).unwrap().to_rgb8();
    let mask = image::open(file.with_file_name("cow1-045-090-mask.png"))
        .unwrap()
        .to_luma8();
    let mut tiles = vec![
        rgb.clone(),
        image::DynamicImage::ImageLuma8(mask.clone()).to_rgb8(),
    ];
    for k in 0..COPIES {
        tiles.push(augment_rgb(
            &rgb,
            Some(&mask),
            &train_options(),
            copy_seed(TRAIN_SEED, k),
        ));
    }
    for k in 0..3 {
        tiles.push(augment_rgb(
            &rgb,
            Some(&mask),
            &shift_options(),
            copy_seed(SHIFT_SEED ^ (k + 1), 0),
        ));
    }
    if let Some(photos) = locations::data_set("photos") {
        let rocket = image::open(photos.join("rocket.jpg")).unwrap().to_rgb8();
        tiles.push(photo_background(&[rocket], &rgb, &mask, PHOTO_SEED));
    }
    let side = 160;
    let mut sheet = image::RgbImage::new(side * tiles.len() as u32, side);
    for (i, tile) in tiles.iter().enumerate() {
        let small =
            image::imageops::resize(tile, side, side, image::imageops::FilterType::Triangle);
        image::imageops::replace(&mut sheet, &small, (i as u32 * side) as i64, 0);
    }
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/images/augment_eth80.png");
    sheet.save(&out).unwrap();
    eprintln!("wrote {}", out.display());
}
