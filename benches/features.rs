//! Bare model time of the ONNX Runtime backend (no queue, no image decoding), at batch 1 and batch 4.
//! Throughput is counted in images, so criterion reports time per image directly.
//!
//! Needs the installed model (`cargo run --release -- setup-model`, or `LORE_MODEL_DIR`).

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use image::RgbImage;
use lore_features::{FeatureBackend, OrtBackend};

fn model_dir() -> PathBuf {
    std::env::var_os("LORE_MODEL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

/// Inference cost does not depend on pixel values, so a synthetic pattern stands in for crops.
fn pattern(size: u32, seed: u32) -> RgbImage {
    RgbImage::from_fn(size, size, |x, y| {
        image::Rgb([
            ((x * 3 + seed * 17) % 256) as u8,
            ((y * 5 + seed * 29) % 256) as u8,
            ((x ^ y).wrapping_add(seed) % 256) as u8,
        ])
    })
}

fn bench_ort(c: &mut Criterion) {
    let dir = model_dir();
    let mut backend = match OrtBackend::open(&dir) {
        Ok(b) => b,
        Err(e) => {
            eprintln!(
                "features bench skipped: {e} (install with `cargo run --release -- setup-model`)"
            );
            return;
        }
    };
    let size = backend.manifest().input_size;
    let mut group = c.benchmark_group("ort_efficientnet_lite0");
    for batch in [1usize, 4] {
        let images: Vec<RgbImage> = (0..batch as u32).map(|i| pattern(size, i)).collect();
        group.throughput(Throughput::Elements(batch as u64));
        group.bench_with_input(BenchmarkId::new("batch", batch), &images, |b, images| {
            b.iter(|| black_box(backend.embed(black_box(images)).unwrap()))
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench_ort
}
criterion_main!(benches);
