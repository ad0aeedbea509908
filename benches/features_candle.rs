//! One input image through the pure-Rust candle backend, end to end (normalisation, network, logits).
//!
//! Needs the installed model (`cargo run --release -- setup-model`, or `LORE_MODEL_DIR`).

use std::path::{Path, PathBuf};

use criterion::{criterion_group, criterion_main, Criterion};
use image::RgbImage;
use lore_features::candle::CandleBackend;
use lore_features::FeatureBackend;

fn model_dir() -> PathBuf {
    std::env::var_os("LORE_MODEL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

fn bench(c: &mut Criterion) {
    let dir = model_dir();
    let mut model = CandleBackend::open(&dir).unwrap_or_else(|e| {
        panic!(
            "cannot load the feature model from {}: {e}\n\
             install it with `cargo run --release -- setup-model` (or point LORE_MODEL_DIR at one)",
            dir.display()
        )
    });
    let size = model.manifest().input_size;
    // The network does the same work whatever the pixels; a varied pattern merely keeps the activations
    // away from the all-zero special case.
    let image = RgbImage::from_fn(size, size, |x, y| {
        image::Rgb([(x * 7 + y) as u8, (y * 5) as u8, ((x ^ y) * 3) as u8])
    });
    let batch = [image];
    c.bench_function("candle_efficientnet_lite0_1x224", |b| {
        b.iter(|| model.embed(&batch).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
