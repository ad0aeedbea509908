//! Preprocessing cost on real RGB-D crops from the shared Washington subset.
//!
//! * `crop_150`: the frame whose size is nearest 150×150 (the size the performance goal names);
//! * `crop_median`: the frame of median size in the subset (these crops are small, ~78×76);
//! * `frame_640x480`: a synthetic full Kinect frame built by mirror-tiling the 150×150-class crop's
//!   RGB, depth (with its real holes) and mask to 640×480, so hole statistics and image content
//!   stay those of real data.
//!
//! Each is measured as `prepare` on an already decoded crop and as decode + prepare from the PNG
//! files; the frame has a no-mask variant, where the foreground is derived from depth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion};
use image::{GrayImage, ImageBuffer, Pixel, RgbImage};
use lore_vision::{
    decode_crop, depth, prepare, Crop, DepthImage, ImageInput, Limits, PrepareOptions,
};

fn data_root() -> PathBuf {
    std::env::var_os("LORE_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")))
        .join("rgbd-washington")
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(&p, out);
        } else if p.to_string_lossy().ends_with("_crop.png") {
            out.push(p);
        }
    }
}

struct Files {
    name: String,
    rgb: ImageInput,
    depth: ImageInput,
    mask: ImageInput,
}

fn load(rgb: &Path) -> Option<Files> {
    let s = rgb.to_string_lossy();
    let base = &s[..s.len() - "_crop.png".len()];
    let read = |p: &str| std::fs::read(p).ok().map(ImageInput::encoded);
    Some(Files {
        name: rgb.file_name()?.to_string_lossy().into_owned(),
        rgb: read(&s)?,
        depth: read(&format!("{base}_depthcrop.png"))?,
        mask: read(&format!("{base}_maskcrop.png"))?,
    })
}

fn decode(f: &Files) -> Crop {
    decode_crop(&f.rgb, Some(&f.depth), Some(&f.mask), &Limits::default()).expect("valid crop")
}

/// Mirror-tiles an image to `w`×`h`: reflection keeps edges continuous, unlike plain tiling.
fn mirror_tile<P: Pixel>(
    src: &ImageBuffer<P, Vec<P::Subpixel>>,
    w: u32,
    h: u32,
) -> ImageBuffer<P, Vec<P::Subpixel>> {
    let (sw, sh) = src.dimensions();
    let reflect = |i: u32, n: u32| {
        let period = 2 * n;
        let k = i % period;
        if k < n {
            k
        } else {
            period - 1 - k
        }
    };
    ImageBuffer::from_fn(w, h, |x, y| *src.get_pixel(reflect(x, sw), reflect(y, sh)))
}

/// Fastest of `n` runs, printed beside criterion's estimate: on a shared machine the mean
/// includes time the thread spent descheduled, the minimum approximates the cost on an idle core.
fn best_of<R>(label: &str, n: usize, mut f: impl FnMut() -> R) {
    let mut best = f64::MAX;
    for _ in 0..n {
        let t = Instant::now();
        std::hint::black_box(f());
        best = best.min(t.elapsed().as_secs_f64());
    }
    eprintln!("{label}: best of {n} runs {:.3} ms", best * 1e3);
}

fn benches(c: &mut Criterion) {
    let mut paths = Vec::new();
    walk(&data_root(), &mut paths);
    paths.sort();
    let mut sized: Vec<(u32, PathBuf)> = paths
        .into_iter()
        .filter_map(|p| {
            let (w, h) = image::image_dimensions(&p).ok()?;
            Some((w * h, p))
        })
        .collect();
    if sized.is_empty() {
        eprintln!(
            "skipping preprocess benches: no RGB-D crops under {}",
            data_root().display()
        );
        return;
    }
    sized.sort();
    let median = load(&sized[sized.len() / 2].1).expect("median crop files");
    let near150 = sized
        .iter()
        .min_by_key(|(a, _)| a.abs_diff(150 * 150))
        .and_then(|(_, p)| load(p))
        .expect("150x150-class crop files");
    let opts = PrepareOptions::default();

    let mut g = c.benchmark_group("preprocess");
    g.sample_size(40);
    g.measurement_time(std::time::Duration::from_secs(4));
    for (label, files) in [("crop_150", &near150), ("crop_median", &median)] {
        let crop = decode(files);
        eprintln!(
            "{label}: {} ({}x{})",
            files.name,
            crop.width(),
            crop.height()
        );
        best_of(&format!("{label}/prepare"), 200, || {
            prepare(&crop, &opts).unwrap()
        });
        best_of(&format!("{label}/decode_prepare"), 200, || {
            prepare(&decode(files), &opts).unwrap()
        });
        g.bench_function(format!("{label}/prepare"), |b| {
            b.iter(|| prepare(&crop, &opts).unwrap())
        });
        g.bench_function(format!("{label}/decode_prepare"), |b| {
            b.iter(|| prepare(&decode(files), &opts).unwrap())
        });
    }

    let crop = decode(&near150);
    let rgb: RgbImage = mirror_tile(crop.rgb(), 640, 480);
    let dep: DepthImage = mirror_tile(crop.depth().expect("depth"), 640, 480);
    let mask: GrayImage = mirror_tile(crop.mask().expect("mask"), 640, 480);
    let holes = dep.as_raw().iter().filter(|&&v| v == 0).count();
    eprintln!(
        "frame_640x480: {holes} missing depth pixels ({:.1} %)",
        100.0 * holes as f64 / (640.0 * 480.0)
    );
    let limits = Limits::default();
    let frame = Crop::new(rgb.clone(), Some(dep.clone()), Some(mask), &limits).expect("frame");
    let frame_nomask = Crop::new(rgb, Some(dep.clone()), None, &limits).expect("frame");
    best_of("frame_640x480/prepare", 50, || {
        prepare(&frame, &opts).unwrap()
    });
    best_of("frame_640x480/prepare_derived_mask", 50, || {
        prepare(&frame_nomask, &opts).unwrap()
    });
    g.bench_function("frame_640x480/prepare", |b| {
        b.iter(|| prepare(&frame, &opts).unwrap())
    });
    g.bench_function("frame_640x480/prepare_derived_mask", |b| {
        b.iter(|| prepare(&frame_nomask, &opts).unwrap())
    });
    g.bench_function("frame_640x480/fill_holes", |b| {
        b.iter(|| {
            let mut d = dep.clone();
            depth::fill_holes(&mut d, 0)
        })
    });
    let mut filled = dep.clone();
    depth::fill_holes(&mut filled, 0);
    g.bench_function("frame_640x480/normals", |b| {
        b.iter(|| depth::normals(&filled))
    });
    g.finish();
}

criterion_group!(preprocess, benches);
criterion_main!(preprocess);
