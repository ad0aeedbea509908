//! Synthetic feature vectors shaped like pooled CNN features, shared by the
//! learner benchmarks.
//!
//! Class centres are a shared non-negative mean plus a family offset plus a
//! class offset, so distances have the hierarchy real embeddings have (centres
//! scattered uniformly on the sphere are all mutually orthogonal, which no
//! real feature extractor produces and which leaves a graph index nothing to
//! navigate by).

#![allow(dead_code)]

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

/// `--name number` pairs of a custom-harness benchmark's command line; other
/// arguments (cargo bench passes `--bench`) are ignored.
pub fn numeric_flags() -> BTreeMap<String, f64> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut flags = BTreeMap::new();
    let mut it = args.iter().peekable();
    while let Some(a) = it.next() {
        let Some(name) = a.strip_prefix("--") else {
            continue;
        };
        if let Some(v) = it.peek().and_then(|v| v.parse::<f64>().ok()) {
            flags.insert(name.to_string(), v);
            it.next();
        }
    }
    flags
}

pub const DIM: usize = 1280;

/// Per-component spread of nodes and queries around their class centre (the
/// centres have unit norm, so a node sits about 0.36 from its centre).
pub const NODE_SPREAD: f32 = 0.01;

const CLASSES_PER_FAMILY: usize = 50;

pub fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    let u: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
    let v: f32 = rng.random();
    (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
}

pub fn normalised(mut v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.iter_mut().for_each(|x| *x /= n);
    v
}

/// `around + spread · N(0, I)`, normalised.
pub fn unit(rng: &mut ChaCha8Rng, around: &[f32], spread: f32) -> Vec<f32> {
    normalised(around.iter().map(|c| c + spread * gaussian(rng)).collect())
}

/// Class centres: a shared mean, a family offset and a class offset, or with
/// `scattered` independent uniform directions.
pub fn centres(rng: &mut ChaCha8Rng, classes: usize, scattered: bool) -> Vec<Vec<f32>> {
    let origin = vec![0.0f32; DIM];
    if scattered {
        return (0..classes).map(|_| unit(rng, &origin, 1.0)).collect();
    }
    let mean: Vec<f32> = (0..DIM).map(|_| gaussian(rng).abs()).collect();
    let families: Vec<Vec<f32>> = (0..classes.div_ceil(CLASSES_PER_FAMILY))
        .map(|_| (0..DIM).map(|_| 0.8 * gaussian(rng)).collect())
        .collect();
    (0..classes)
        .map(|c| {
            let f = &families[c / CLASSES_PER_FAMILY];
            let around: Vec<f32> = mean.iter().zip(f).map(|(m, o)| m + o).collect();
            unit(rng, &around, 0.5)
        })
        .collect()
}
