//! The floor: the feature model alone, in this process, with the server's own ONNX file, runtime library,
//! optimisation level and thread count, fed network inputs prepared from the benchmark's own crops. No queue,
//! no decoding, no preprocessing, no learner.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use image::RgbImage;
use serde::Serialize;

use super::stats::Percentiles;
use lore_features::{FeatureBackend, OrtBackend, RuntimeOptions};

/// Runs timed per batch size; the first few are warm-up and not counted.
const WARM_UP: usize = 5;

/// Timings of the bare model at the batch sizes the goals compare with.
#[derive(Debug, Clone, Serialize)]
pub struct BareModel {
    pub intra_threads: usize,
    pub spinning: bool,
    /// One image: the floor of an RGB-only crop.
    pub batch1: Percentiles,
    /// Two images in one run: the floor of an RGB-D crop (RGB and normals).
    pub batch2: Percentiles,
    /// Eight images in one run: the most the service batches.
    pub batch8: Percentiles,
}

impl BareModel {
    /// RGB-D frames (two images each) per second at batch 8.
    pub fn rgbd_frames_per_s(&self) -> f64 {
        4.0 / (self.batch8.p50_ms / 1e3)
    }

    /// RGB-only frames (one image each) per second at batch 8.
    pub fn rgb_frames_per_s(&self) -> f64 {
        8.0 / (self.batch8.p50_ms / 1e3)
    }

    /// Pools two measurements (taken before and after the server phases, so slow drift of the machine
    /// affects both sides of every ratio alike).
    pub fn pooled(samples: &[BareSamples], options: RuntimeOptions) -> anyhow::Result<Self> {
        let gather = |pick: fn(&BareSamples) -> &Vec<Duration>| {
            let all: Vec<Duration> = samples.iter().flat_map(|s| pick(s).clone()).collect();
            Percentiles::of(&all).context("no bare-model samples")
        };
        Ok(Self {
            intra_threads: options.intra_threads,
            spinning: options.spinning,
            batch1: gather(|s| &s.batch1)?,
            batch2: gather(|s| &s.batch2)?,
            batch8: gather(|s| &s.batch8)?,
        })
    }
}

/// Raw durations of one measurement round.
#[derive(Debug, Default)]
pub struct BareSamples {
    pub batch1: Vec<Duration>,
    pub batch2: Vec<Duration>,
    pub batch8: Vec<Duration>,
}

/// The model loaded as the server loads it.
pub struct Bare {
    backend: OrtBackend,
    inputs: Vec<RgbImage>,
}

impl Bare {
    /// `inputs` are network-sized images (at least one; they are cycled to fill a batch).
    pub fn load(
        model_dir: &Path,
        options: RuntimeOptions,
        inputs: Vec<RgbImage>,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(!inputs.is_empty(), "no network inputs for the bare model");
        let manifest = lore_features::ModelManifest::load(model_dir)?;
        let backend = OrtBackend::load(manifest, model_dir, options)?;
        Ok(Self { backend, inputs })
    }

    fn batch(&self, size: usize, offset: usize) -> Vec<RgbImage> {
        (0..size)
            .map(|i| self.inputs[(offset + i) % self.inputs.len()].clone())
            .collect()
    }

    fn time(&mut self, size: usize, runs: usize) -> anyhow::Result<Vec<Duration>> {
        let mut samples = Vec::with_capacity(runs);
        for run in 0..WARM_UP + runs {
            let batch = self.batch(size, run * size);
            let started = Instant::now();
            let out = self.backend.embed(&batch)?;
            let took = started.elapsed();
            anyhow::ensure!(
                out.len() == size,
                "the model answered {} of {size}",
                out.len()
            );
            if run >= WARM_UP {
                samples.push(took);
            }
        }
        Ok(samples)
    }

    /// One round: `runs` passes at batch 1 and 2, a quarter as many at batch 8.
    pub fn measure(&mut self, runs: usize) -> anyhow::Result<BareSamples> {
        Ok(BareSamples {
            batch1: self.time(1, runs)?,
            batch2: self.time(2, runs)?,
            batch8: self.time(8, (runs / 4).max(8))?,
        })
    }
}
