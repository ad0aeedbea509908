//! From a crop as it arrived to one fused feature vector: decode and validate, preprocess (depth filling,
//! normals, squaring, resizing, fading), two CNN passes batched on the inference thread, fusion.

use std::time::Instant;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::store::views::StoredImage;
use lore_features::{fuse, FeatureService, Fusion, Lane};
use lore_vision::{
    augment_copies, AugmentOptions, ImageInput, Limits, PrepareOptions, PrepareReport, Prepared,
};

/// One RGB-D crop as a client sent it.
#[derive(Debug, Clone)]
pub struct CropInput {
    pub rgb: ImageInput,
    pub depth: Option<ImageInput>,
    pub mask: Option<ImageInput>,
}

impl CropInput {
    /// A decoded crop (one cut from a frame) as lossless PNG files, as a client would have posted it.
    pub fn png(crop: &lore_vision::Crop) -> Result<Self> {
        fn encode(image: image::DynamicImage) -> Result<ImageInput> {
            let mut out = Vec::new();
            image
                .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
                .map_err(|e| Error::Internal(format!("cannot encode a cut crop: {e}")))?;
            Ok(ImageInput::encoded(out))
        }
        Ok(CropInput {
            rgb: encode(image::DynamicImage::ImageRgb8(crop.rgb().clone()))?,
            depth: crop
                .depth()
                .map(|d| encode(image::DynamicImage::ImageLuma16(d.clone())))
                .transpose()?,
            mask: crop
                .mask()
                .map(|m| encode(image::DynamicImage::ImageLuma8(m.clone())))
                .transpose()?,
        })
    }

    pub fn stored(&self) -> (StoredImage, Option<StoredImage>, Option<StoredImage>) {
        (
            StoredImage::from(&self.rgb),
            self.depth.as_ref().map(StoredImage::from),
            self.mask.as_ref().map(StoredImage::from),
        )
    }
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Timings {
    pub decode_ms: f64,
    pub preprocess_ms: f64,
    pub features_ms: f64,
    pub search_ms: f64,
    pub total_ms: f64,
}

pub struct Perceived {
    /// The fused vector the learner works on.
    pub vector: Vec<f32>,
    /// The RGB-only vector, when depth came along (otherwise `vector` is RGB-only already): what a query is
    /// compared by when the labels it is compared with were learned without depth.
    pub rgb_vector: Option<Vec<f32>>,
    pub report: PrepareReport,
    pub timings: Timings,
}

impl Perceived {
    /// The vector to compare with a network: the fused one when every learned view had depth too, the
    /// RGB-only one otherwise, so a query is compared on the modalities both sides have.
    pub fn query(&self, all_depth: bool) -> &[f32] {
        match &self.rgb_vector {
            Some(rgb) if !all_depth => rgb,
            _ => &self.vector,
        }
    }
}

/// Names of the preprocessing steps that ran, for responses.
pub fn step_names(report: &PrepareReport) -> Vec<String> {
    let s = report.steps;
    let mut names: Vec<String> = [
        ("fill_holes", s.fill_holes),
        ("normals", s.normals),
        ("derive_mask", s.derive_mask),
        ("square", s.square),
        ("resize", s.resize),
        ("fade", s.fade),
    ]
    .into_iter()
    .filter(|(_, ran)| *ran)
    .map(|(name, _)| name.to_string())
    .collect();
    if !report.depth_used {
        names.push("rgb_only".into());
    }
    names
}

/// Everything needed to turn crops into vectors: preprocessing options, the feature service, the fusion rule.
#[derive(Clone)]
pub struct Perceiver {
    pub features: FeatureService,
    pub options: PrepareOptions,
    pub fusion: Fusion,
}

impl Perceiver {
    /// Preprocessing options matching the model's input size, with the given limits and seed.
    pub fn new(
        features: FeatureService,
        fusion: Fusion,
        seed: u64,
        limits: Limits,
    ) -> Result<Self> {
        let options = PrepareOptions {
            input_size: features.manifest().input_size,
            seed,
            limits,
            ..PrepareOptions::default()
        };
        options
            .validate()
            .map_err(|e| Error::Config(format!("preprocessing options: {e}")))?;
        Ok(Self {
            features,
            options,
            fusion,
        })
    }

    /// Preprocessing of crops already decoded (cut out of a frame), the CPU-bound half: call off the async
    /// workers. Returns each crop's network inputs and preprocessing time.
    pub fn prepare_decoded(&self, crops: &[&lore_vision::Crop]) -> Result<Vec<(Prepared, f64)>> {
        let prepare = |crops: &[&lore_vision::Crop]| -> Result<Vec<(Prepared, f64)>> {
            crops
                .iter()
                .map(|crop| {
                    let t = Instant::now();
                    let prepared =
                        lore_vision::prepare(crop, &self.options).map_err(Error::from)?;
                    Ok((prepared, ms(t)))
                })
                .collect()
        };
        if crops.len() < 2 {
            return prepare(crops);
        }
        // The network waits for every crop of the frame, so the crops are prepared on two threads (the
        // machines lore targets have two cores or more).
        let (first, second) = crops.split_at(crops.len().div_ceil(2));
        std::thread::scope(|scope| {
            let other = scope.spawn(|| prepare(second));
            let mut prepared = prepare(first)?;
            prepared.extend(
                other
                    .join()
                    .map_err(|_| Error::Internal("crop preprocessing panicked".into()))??,
            );
            Ok(prepared)
        })
    }

    /// The vectors of several prepared crops from ONE request to the inference queue, so their images are
    /// batched together. Timings are per crop: its own preprocessing, the shared pass's feature time.
    pub async fn perceive_prepared(
        &self,
        prepared: Vec<(Prepared, f64)>,
        lane: Lane,
    ) -> Result<(Vec<Perceived>, f64)> {
        let started = Instant::now();
        let mut counts = Vec::with_capacity(prepared.len());
        let mut reports = Vec::with_capacity(prepared.len());
        let mut images = Vec::new();
        for (p, preprocess_ms) in prepared {
            let (inputs, report) = network_inputs(p);
            counts.push(inputs.len());
            reports.push((report, preprocess_ms));
            images.extend(inputs);
        }
        let embeddings = self
            .features
            .embed_in(lane, images)
            .await
            .map_err(Error::from)?;
        let features_ms = ms(started);
        let mut rest = embeddings.as_slice();
        let mut perceived = Vec::with_capacity(counts.len());
        for (count, (report, preprocess_ms)) in counts.into_iter().zip(reports) {
            if rest.len() < count {
                return Err(Error::Model("the model returned too few outputs".into()));
            }
            let (own, tail) = rest.split_at(count);
            rest = tail;
            perceived.push(self.finish(own, report, [0.0, preprocess_ms, features_ms], started)?);
        }
        Ok((perceived, features_ms))
    }

    /// Decoding and preprocessing, the CPU-bound half (call off the async workers).
    pub fn prepare(&self, crop: &CropInput) -> Result<(Prepared, f64, f64)> {
        let t0 = Instant::now();
        let decoded = lore_vision::decode_crop(
            &crop.rgb,
            crop.depth.as_ref(),
            crop.mask.as_ref(),
            &self.options.limits,
        )
        .map_err(Error::from)?;
        let decode_ms = ms(t0);
        let t1 = Instant::now();
        let prepared = lore_vision::prepare(&decoded, &self.options).map_err(Error::from)?;
        Ok((prepared, decode_ms, ms(t1)))
    }

    fn fuse(&self, embeddings: &[lore_features::Embedding]) -> Result<Vec<f32>> {
        let rgb = embeddings
            .first()
            .ok_or_else(|| Error::Model("the model returned no output".into()))?;
        let normals = embeddings.get(1).map(|e| e.features.as_slice());
        Ok(fuse(&rgb.features, normals, self.fusion))
    }

    /// Turns a crop into the fused, L2-normalised feature vector the learner works on, in the given lane of
    /// the inference queue. The caller names the lane ([`super::Engine::perceive`] and
    /// [`super::Engine::perceive_to_learn`] decide it), so crops only being learned yield to crops a caller
    /// waits to act on.
    pub async fn perceive_in(&self, crop: &CropInput, lane: Lane) -> Result<Perceived> {
        let started = Instant::now();
        let this = self.clone();
        let crop = crop.clone();
        let (prepared, decode_ms, preprocess_ms) =
            tokio::task::spawn_blocking(move || this.prepare(&crop))
                .await
                .map_err(|e| Error::Internal(format!("preprocessing task failed: {e}")))??;
        let t2 = Instant::now();
        let (images, report) = network_inputs(prepared);
        let embeddings = self
            .features
            .embed_in(lane, images)
            .await
            .map_err(Error::from)?;
        self.finish(
            &embeddings,
            report,
            [decode_ms, preprocess_ms, ms(t2)],
            started,
        )
    }

    /// The same, for callers without an async runtime (CLI tools, evaluation).
    pub fn perceive_blocking(&self, crop: &CropInput) -> Result<Perceived> {
        let started = Instant::now();
        let (prepared, decode_ms, preprocess_ms) = self.prepare(crop)?;
        let t2 = Instant::now();
        let (images, report) = network_inputs(prepared);
        let embeddings = self.features.embed_blocking(images).map_err(Error::from)?;
        self.finish(
            &embeddings,
            report,
            [decode_ms, preprocess_ms, ms(t2)],
            started,
        )
    }

    /// Network inputs of the augmented copies of a crop (CPU-bound: call off the async workers).
    fn augmented_inputs(
        &self,
        crop: &CropInput,
        augment: &AugmentOptions,
        seed: u64,
    ) -> Result<Vec<Vec<image::RgbImage>>> {
        let decoded = lore_vision::decode_crop(
            &crop.rgb,
            crop.depth.as_ref(),
            crop.mask.as_ref(),
            &self.options.limits,
        )
        .map_err(Error::from)?;
        let copies = augment_copies(&decoded, augment, &self.options, seed).map_err(Error::from)?;
        copies
            .iter()
            .map(|c| {
                let prepared = lore_vision::prepare(c, &self.options).map_err(Error::from)?;
                Ok(network_inputs(prepared).0)
            })
            .collect()
    }

    /// Feature vectors of the augmented copies of a crop, through the same preprocessing and fusion as the
    /// crop itself; the same crop, options and seed always give the same vectors.
    pub async fn perceive_augmented(
        &self,
        crop: &CropInput,
        augment: &AugmentOptions,
        seed: u64,
    ) -> Result<Vec<Vec<f32>>> {
        let this = self.clone();
        let (crop, options) = (crop.clone(), augment.clone());
        let inputs =
            tokio::task::spawn_blocking(move || this.augmented_inputs(&crop, &options, seed))
                .await
                .map_err(|e| Error::Internal(format!("augmentation task failed: {e}")))??;
        let mut vectors = Vec::with_capacity(inputs.len());
        for images in inputs {
            let embeddings = self
                .features
                .embed_in(Lane::Learning, images)
                .await
                .map_err(Error::from)?;
            vectors.push(self.fuse(&embeddings)?);
        }
        Ok(vectors)
    }

    /// The same, for callers without an async runtime (`lore rebuild`).
    pub fn perceive_augmented_blocking(
        &self,
        crop: &CropInput,
        augment: &AugmentOptions,
        seed: u64,
    ) -> Result<Vec<Vec<f32>>> {
        self.augmented_inputs(crop, augment, seed)?
            .into_iter()
            .map(|images| {
                let embeddings = self.features.embed_blocking(images).map_err(Error::from)?;
                self.fuse(&embeddings)
            })
            .collect()
    }

    /// Fuses the network outputs; `stage_ms` is decode, preprocess and feature time.
    fn finish(
        &self,
        embeddings: &[lore_features::Embedding],
        report: PrepareReport,
        stage_ms: [f64; 3],
        started: Instant,
    ) -> Result<Perceived> {
        let rgb_vector = (embeddings.len() > 1)
            .then(|| {
                embeddings
                    .first()
                    .map(|e| fuse(&e.features, None, self.fusion))
            })
            .flatten();
        Ok(Perceived {
            vector: self.fuse(embeddings)?,
            rgb_vector,
            report,
            timings: Timings {
                decode_ms: stage_ms[0],
                preprocess_ms: stage_ms[1],
                features_ms: stage_ms[2],
                search_ms: 0.0,
                total_ms: ms(started),
            },
        })
    }
}

/// The images one crop sends through the network: RGB, then normals when there is depth.
fn network_inputs(prepared: Prepared) -> (Vec<image::RgbImage>, PrepareReport) {
    let mut images = vec![prepared.rgb];
    if let Some(normals) = prepared.normals {
        images.push(normals);
    }
    (images, prepared.report)
}

pub fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1000.0
}
