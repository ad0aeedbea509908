//! A feature backend for tests and tools that must run without model files.
//!
//! [`SyntheticBackend`] describes an image by plain pixel statistics instead of a network: the mean
//! colour of each cell of a coarse grid plus soft per-channel colour histograms, mapped to
//! `feature_dim` values by a fixed random projection. That keeps enough signal to learn and classify
//! generated images (different colours or layouts land far apart, a slightly perturbed copy lands
//! close) while needing no model, no runtime library and next to no time.
//!
//! Its vectors mean nothing outside such tests and tools: they are not comparable with any real
//! model's, and their manifest id differs from every real one, so a store never mixes the two.
//!
//! Output is reproducible bit for bit on any machine and thread count: pixel statistics are summed in
//! integers, the projection comes from a fixed ChaCha8 stream, and the floating-point work is basic
//! arithmetic and square roots (correctly rounded everywhere) in a fixed order, never a libm function
//! whose last bits vary by platform.

use image::RgbImage;
use rand_chacha::rand_core::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{
    check_input_sizes, Embedding, FeatureBackend, FeatureError, FeatureService, ModelManifest,
    Normalisation, ServiceConfig,
};

/// Name in the manifest. Stores bind their vectors to the manifest id, so any change to what
/// [`SyntheticBackend`] outputs must come with a new name.
pub const SYNTHETIC_MODEL_NAME: &str = "synthetic-v1";

/// The input size and normalisation of the real model, so preprocessing runs exactly as in
/// production and only the network is replaced.
const INPUT_SIZE: u32 = 224;
const NORMALISATION: Normalisation = Normalisation {
    scale: 0.007_812_5,
    offset: -0.992_187_5,
};

/// Cells per side of the mean-colour grid.
const GRID: usize = 4;
/// Histogram bins per channel.
const BINS: usize = 8;
const RAW_DIM: usize = GRID * GRID * 3 + 3 * BINS;
/// The grid has `GRID²` cells but the histogram is one global summary; weighting it by `GRID` gives
/// both about the same share of the distance between two solid colours.
const HISTOGRAM_WEIGHT: f64 = GRID as f64;
const PROJECTION_SEED: [u8; 32] = *b"lore synthetic features, v1\0\0\0\0\0";

/// A deterministic stand-in for the CNN; see the [module documentation](self).
pub struct SyntheticBackend {
    manifest: ModelManifest,
    /// `feature_dim × RAW_DIM`, row-major.
    projection: Vec<f64>,
}

impl SyntheticBackend {
    /// A backend producing `feature_dim`-long vectors.
    pub fn new(feature_dim: usize) -> Result<Self, FeatureError> {
        if feature_dim == 0 {
            return Err(FeatureError::InvalidInput(
                "synthetic feature dimension must be positive".to_owned(),
            ));
        }
        let manifest = synthetic_manifest(feature_dim);
        manifest
            .validate()
            .map_err(|e| FeatureError::Runtime(format!("synthetic manifest: {e}")))?;
        Ok(Self {
            manifest,
            projection: projection(feature_dim),
        })
    }

    /// The pixel statistics of one `input_size × input_size` image, centred on zero.
    fn describe(&self, img: &RgbImage) -> [f64; RAW_DIM] {
        let size = self.manifest.input_size as usize;
        let mut cell_sums = [[0u64; 3]; GRID * GRID];
        let mut cell_pixels = [0u64; GRID * GRID];
        let mut histogram = [[0u64; BINS]; 3];
        for (x, y, px) in img.enumerate_pixels() {
            let cell = (y as usize * GRID / size) * GRID + x as usize * GRID / size;
            cell_pixels[cell] += 1;
            for (c, &value) in px.0.iter().enumerate() {
                let value = u64::from(value);
                cell_sums[cell][c] += value;
                // Each value is split between its two nearest bin centres, so a small change of
                // colour moves the histogram a little instead of jumping a whole bin.
                let position = value * (BINS as u64 - 1);
                let (bin, share) = ((position / 255) as usize, position % 255);
                histogram[c][bin] += 255 - share;
                if share > 0 {
                    histogram[c][bin + 1] += share;
                }
            }
        }

        let mut raw = [0f64; RAW_DIM];
        let (scale, offset) = (
            f64::from(self.manifest.normalisation.scale),
            f64::from(self.manifest.normalisation.offset),
        );
        let means = cell_sums
            .iter()
            .zip(cell_pixels)
            .flat_map(|(sums, n)| sums.map(|s| s as f64 / n.max(1) as f64));
        for (out, mean) in raw.iter_mut().zip(means) {
            *out = mean * scale + offset;
        }
        // Centring on the uniform histogram keeps every image from sharing one large common
        // component, which would squeeze all vectors together once normalised.
        let total = (255 * img.width() as u64 * img.height() as u64).max(1) as f64;
        let uniform = 1.0 / BINS as f64;
        for (out, &weight) in raw[GRID * GRID * 3..]
            .iter_mut()
            .zip(histogram.iter().flatten())
        {
            *out = HISTOGRAM_WEIGHT * (weight as f64 / total - uniform);
        }
        raw
    }

    fn embed_one(&self, img: &RgbImage) -> Embedding {
        let raw = self.describe(img);
        let features = self
            .projection
            .chunks_exact(RAW_DIM)
            .map(|row| row.iter().zip(&raw).map(|(w, x)| w * x).sum::<f64>() as f32)
            .collect();
        Embedding {
            features,
            logits: Vec::new(),
        }
    }
}

impl FeatureBackend for SyntheticBackend {
    fn embed(&mut self, batch: &[RgbImage]) -> Result<Vec<Embedding>, FeatureError> {
        check_input_sizes(batch, &self.manifest)?;
        Ok(batch.iter().map(|img| self.embed_one(img)).collect())
    }

    fn manifest(&self) -> &ModelManifest {
        &self.manifest
    }
}

/// A running [`FeatureService`] over a [`SyntheticBackend`] of `feature_dim`, with the default queue
/// limits; what tests hand to [`Engine::open_with_features`](crate::engine::Engine::open_with_features).
pub fn synthetic_service(feature_dim: usize) -> Result<FeatureService, FeatureError> {
    FeatureService::start(
        SyntheticBackend::new(feature_dim)?,
        ServiceConfig::default(),
    )
}

fn synthetic_manifest(feature_dim: usize) -> ModelManifest {
    // There are no model files: the file names and digests only satisfy the manifest format, and
    // `verify_files` reports the files missing. The dimension is part of the id because vectors of
    // different lengths must not share a store.
    let placeholder_digest = "0".repeat(64);
    ModelManifest {
        id: format!("{SYNTHETIC_MODEL_NAME}@d{feature_dim}"),
        name: SYNTHETIC_MODEL_NAME.to_owned(),
        source_package: "lore".to_owned(),
        source_version: "1".to_owned(),
        source_file_sha256: placeholder_digest.clone(),
        onnx_file: format!("{SYNTHETIC_MODEL_NAME}.onnx"),
        onnx_sha256: placeholder_digest,
        safetensors_file: format!("{SYNTHETIC_MODEL_NAME}.safetensors"),
        safetensors_sha256: None,
        input_name: "input".to_owned(),
        input_size: INPUT_SIZE,
        normalisation: NORMALISATION,
        feature_dim,
        num_classes: None,
        feature_output: "features".to_owned(),
        logits_output: "logits".to_owned(),
        channels: "rgb".to_owned(),
        layout: "nchw".to_owned(),
    }
}

/// Entries uniform in [-1, 1), scaled so the projection keeps distances on average (the variance of
/// an entry is 1/3). Built from raw ChaCha8 words rather than a `rand` distribution, whose sampling
/// may change between crate versions.
fn projection(feature_dim: usize) -> Vec<f64> {
    let mut rng = ChaCha8Rng::from_seed(PROJECTION_SEED);
    let scale = (3.0 / feature_dim as f64).sqrt();
    (0..feature_dim * RAW_DIM)
        .map(|_| {
            let unit = f64::from(rng.next_u32() >> 8) / f64::from(1u32 << 24);
            (2.0 * unit - 1.0) * scale
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::l2_normalise;

    fn backend(dim: usize) -> SyntheticBackend {
        SyntheticBackend::new(dim).unwrap()
    }

    /// A red disc on a blue background, its centre shifted by `shift` pixels.
    fn disc(shift: i64) -> RgbImage {
        RgbImage::from_fn(INPUT_SIZE, INPUT_SIZE, |x, y| {
            let (dx, dy) = (i64::from(x) - 112 - shift, i64::from(y) - 112);
            if dx * dx + dy * dy < 60 * 60 {
                image::Rgb([220, 30, 40])
            } else {
                image::Rgb([20, 40, 200])
            }
        })
    }

    /// Green and yellow horizontal stripes.
    fn stripes() -> RgbImage {
        RgbImage::from_fn(INPUT_SIZE, INPUT_SIZE, |_, y| {
            if (y / 28) % 2 == 0 {
                image::Rgb([30, 180, 50])
            } else {
                image::Rgb([230, 220, 40])
            }
        })
    }

    /// `img` with a fixed pattern of small brightness changes, up to ±`amplitude`.
    fn perturbed(img: &RgbImage, amplitude: i32) -> RgbImage {
        let mut out = img.clone();
        for (i, px) in out.pixels_mut().enumerate() {
            let delta = (i as i32 * 7919 % (2 * amplitude + 1)) - amplitude;
            for v in px.0.iter_mut() {
                *v = (i32::from(*v) + delta).clamp(0, 255) as u8;
            }
        }
        out
    }

    fn unit(img: &RgbImage, b: &mut SyntheticBackend) -> Vec<f32> {
        let mut v = b
            .embed(std::slice::from_ref(img))
            .unwrap()
            .remove(0)
            .features;
        l2_normalise(&mut v);
        v
    }

    fn distance(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f32>()
            .sqrt()
    }

    #[test]
    fn manifest_is_valid_and_names_the_dimension() {
        let b = backend(64);
        let m = b.manifest();
        m.validate().unwrap();
        assert_eq!(m.feature_dim, 64);
        assert_eq!(m.input_size, 224);
        assert_eq!(m.id, "synthetic-v1@d64");
        assert_ne!(backend(32).manifest().id, m.id);
        assert!(SyntheticBackend::new(0).is_err());
    }

    #[test]
    fn same_image_same_bits() {
        let img = disc(0);
        let first = backend(64).embed(std::slice::from_ref(&img)).unwrap();
        let second = backend(64).embed(&[img]).unwrap();
        let bits =
            |e: &[Embedding]| -> Vec<u32> { e[0].features.iter().map(|x| x.to_bits()).collect() };
        assert_eq!(bits(&first), bits(&second));
    }

    #[test]
    fn output_is_pinned() {
        // Guards the promise that vectors never change under one model name: if this fails on
        // purpose, bump `SYNTHETIC_MODEL_NAME` and update the expected bits.
        let e = backend(64).embed(&[disc(0)]).unwrap();
        let head: Vec<u32> = e[0].features[..4].iter().map(|x| x.to_bits()).collect();
        assert_eq!(head, PINNED_HEAD);
    }

    const PINNED_HEAD: [u32; 4] = [3_205_565_202, 3_191_372_844, 3_214_950_375, 1_058_070_574];

    #[test]
    fn output_length_is_the_dimension() {
        for dim in [1, 16, 64, 300] {
            let e = backend(dim).embed(&[stripes()]).unwrap();
            assert_eq!(e[0].features.len(), dim);
            assert!(e[0].features.iter().all(|x| x.is_finite()));
        }
    }

    #[test]
    fn different_images_are_farther_apart_than_perturbed_copies() {
        let mut b = backend(64);
        let base = unit(&disc(0), &mut b);
        let noisy = unit(&perturbed(&disc(0), 4), &mut b);
        let shifted = unit(&disc(3), &mut b);
        let other = unit(&stripes(), &mut b);
        let moved = unit(&disc(50), &mut b);
        let near = distance(&base, &noisy).max(distance(&base, &shifted));
        assert!(near < 0.1, "perturbed copy at {near}");
        assert!(distance(&base, &other) > 5.0 * near);
        assert!(distance(&base, &moved) > 2.0 * near);
    }

    #[test]
    fn a_batch_embeds_each_image_as_alone() {
        let mut b = backend(64);
        let images = vec![disc(0), stripes(), perturbed(&stripes(), 10), disc(-20)];
        let batch = b.embed(&images).unwrap();
        assert_eq!(batch.len(), images.len());
        for (img, e) in images.iter().zip(&batch) {
            assert_eq!(&b.embed(std::slice::from_ref(img)).unwrap()[0], e);
        }
        assert!(b.embed(&[]).unwrap().is_empty());
    }

    #[test]
    fn wrong_size_is_refused() {
        let small = RgbImage::new(100, 100);
        assert!(matches!(
            backend(8).embed(&[small]),
            Err(FeatureError::InvalidInput(_))
        ));
    }

    #[test]
    fn service_runs_the_backend() {
        let service = synthetic_service(48).unwrap();
        assert_eq!(service.manifest().feature_dim, 48);
        let out = service.embed_blocking(vec![disc(0), stripes()]).unwrap();
        assert_eq!(out[0], backend(48).embed(&[disc(0)]).unwrap()[0]);
        assert_eq!(out[1].features.len(), 48);
        service.shutdown();
    }
}
