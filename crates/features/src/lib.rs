//! CNN features for object crops.
//!
//! A [`FeatureBackend`] turns square RGB images into an [`Embedding`] (pooled features plus ImageNet
//! logits). Inference is CPU-bound and not reentrant, so a [`FeatureService`] owns the backend on one
//! dedicated thread: callers queue requests on a bounded channel, the thread batches whatever is waiting
//! and answers each request on its own oneshot channel. A full queue is reported at once as
//! [`FeatureError::Overloaded`] instead of letting latency grow without bound.

pub mod candle;
pub mod manifest;
pub mod onnx;
pub mod setup;
pub mod synthetic;
mod worker;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::TrySendError;
use image::RgbImage;
use parking_lot::{Mutex, RwLock};
use serde::{Deserialize, Serialize};
use tokio::sync::oneshot;

pub use manifest::{ManifestError, ModelManifest, Normalisation, MANIFEST_FILE};
pub use onnx::{OrtBackend, RuntimeOptions};
pub use setup::{find_onnxruntime_library, setup_model};
pub use synthetic::{synthetic_service, SyntheticBackend};
pub use worker::Lane;
use worker::{Request, Senders, Worker};

#[derive(Debug, Clone, thiserror::Error)]
pub enum FeatureError {
    #[error("feature extraction is overloaded: the request queue is full")]
    Overloaded,
    #[error("feature model missing ({}): run `lore setup-model` (in a checkout: `cargo run --release -- setup-model`)", path.display())]
    ModelMissing { path: PathBuf },
    #[error("invalid model manifest {}: {source}", path.display())]
    Manifest {
        path: PathBuf,
        #[source]
        source: ManifestError,
    },
    #[error("model file {} does not match its manifest (sha256 {actual}, expected {expected}): run `lore setup-model` again", path.display())]
    Corrupt {
        path: PathBuf,
        expected: String,
        actual: String,
    },
    #[error("invalid input: {0}")]
    InvalidInput(String),
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
    #[error("inference runtime: {0}")]
    Runtime(String),
    #[error("model setup failed: {0}")]
    Setup(String),
    #[error("feature service is shut down")]
    Shutdown,
}

impl FeatureError {
    pub(crate) fn io(path: &Path, err: &std::io::Error) -> Self {
        Self::Io {
            path: path.to_owned(),
            message: err.to_string(),
        }
    }
}

/// One image's network outputs, as the model produced them (not normalised).
#[derive(Debug, Clone, PartialEq)]
pub struct Embedding {
    /// Global-average-pooled head activations, `feature_dim` long.
    pub features: Vec<f32>,
    /// Pre-softmax ImageNet class scores.
    pub logits: Vec<f32>,
}

/// A feature extractor. Images arrive already resized to `input_size × input_size`; the backend applies
/// the manifest's normalisation itself so every backend sees the same pixels.
pub trait FeatureBackend: Send + 'static {
    fn embed(&mut self, batch: &[RgbImage]) -> Result<Vec<Embedding>, FeatureError>;
    fn manifest(&self) -> &ModelManifest;
}

pub(crate) fn check_input_sizes(
    batch: &[RgbImage],
    manifest: &ModelManifest,
) -> Result<(), FeatureError> {
    let size = manifest.input_size;
    match batch
        .iter()
        .position(|img| img.width() != size || img.height() != size)
    {
        None => Ok(()),
        Some(i) => Err(FeatureError::InvalidInput(format!(
            "image {i} is {}x{}, the model takes {size}x{size}",
            batch[i].width(),
            batch[i].height()
        ))),
    }
}

/// Packs a batch into one NCHW float tensor with the manifest's normalisation.
pub fn normalise_batch(
    batch: &[RgbImage],
    manifest: &ModelManifest,
) -> Result<Vec<f32>, FeatureError> {
    check_input_sizes(batch, manifest)?;
    let plane = (manifest.input_size as usize).pow(2);
    let norm = manifest.normalisation;
    let mut out = vec![0f32; batch.len() * 3 * plane];
    for (img, chw) in batch.iter().zip(out.chunks_exact_mut(3 * plane)) {
        let (r, rest) = chw.split_at_mut(plane);
        let (g, b) = rest.split_at_mut(plane);
        for (i, px) in img.pixels().enumerate() {
            r[i] = norm.apply(px[0]);
            g[i] = norm.apply(px[1]);
            b[i] = norm.apply(px[2]);
        }
    }
    Ok(out)
}

/// Queue and batching limits of a [`FeatureService`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceConfig {
    /// Requests (not images) that may wait; one more is refused with [`FeatureError::Overloaded`].
    pub queue_capacity: usize,
    /// Most images handed to the backend in one call.
    pub max_batch: usize,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            queue_capacity: 64,
            max_batch: 8,
        }
    }
}

/// What the inference thread reports of its work. This module keeps no metrics registry of its own, so
/// whoever does installs one with [`FeatureService::observe_with`]; it is called on the inference thread
/// between backend calls and must be cheap (atomics, no locks that a request could be holding).
pub trait InferenceObserver: Send + Sync + 'static {
    /// A request's batch is starting, `waited` after the request was queued.
    fn batch_started(&self, waited: Duration);
    /// One backend call embedded `images` images in `took`; `ok` is false when it failed or panicked.
    fn backend_call(&self, images: usize, took: Duration, ok: bool);
}

/// What the submitting side and the worker share besides the channels.
#[derive(Default)]
pub(crate) struct Shared {
    /// Images of the requests waiting in the channel (the channel counts requests only).
    pub(crate) queued_images: AtomicUsize,
    pub(crate) observer: OnceLock<Arc<dyn InferenceObserver>>,
}

struct Inner {
    sender: RwLock<Option<Senders>>,
    worker: Mutex<Option<JoinHandle<()>>>,
    manifest: ModelManifest,
    config: ServiceConfig,
    shared: Arc<Shared>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        // Dropping the sender lets the worker drain what is queued and exit; it is not joined here
        // because the last handle may be dropped on an async runtime thread.
        self.sender.get_mut().take();
    }
}

/// Runs a [`FeatureBackend`] on a dedicated thread behind a bounded queue. Cheap to clone.
#[derive(Clone)]
pub struct FeatureService {
    inner: Arc<Inner>,
}

impl FeatureService {
    pub fn start<B: FeatureBackend>(
        backend: B,
        config: ServiceConfig,
    ) -> Result<Self, FeatureError> {
        if config.queue_capacity == 0 || config.max_batch == 0 {
            return Err(FeatureError::InvalidInput(format!(
                "queue capacity and max batch must be positive (got {} and {})",
                config.queue_capacity, config.max_batch
            )));
        }
        let manifest = backend.manifest().clone();
        let (senders, receivers) = worker::lanes(config.queue_capacity);
        let shared = Arc::new(Shared::default());
        let worker_shared = shared.clone();
        let worker = std::thread::Builder::new()
            .name("lore-features".to_owned())
            .spawn(move || Worker::new(backend, receivers, config.max_batch, &worker_shared).run())
            .map_err(|e| FeatureError::Runtime(format!("cannot start feature thread: {e}")))?;
        Ok(Self {
            inner: Arc::new(Inner {
                sender: RwLock::new(Some(senders)),
                worker: Mutex::new(Some(worker)),
                manifest,
                config,
                shared,
            }),
        })
    }

    /// Installs the observer the inference thread reports to; the first one installed stays (a service
    /// shared by several engines reports once). Returns whether this one was installed.
    pub fn observe_with(&self, observer: Arc<dyn InferenceObserver>) -> bool {
        self.inner.shared.observer.set(observer).is_ok()
    }

    pub fn manifest(&self) -> &ModelManifest {
        &self.inner.manifest
    }

    pub fn config(&self) -> ServiceConfig {
        self.inner.config
    }

    /// Why the service cannot embed anything now, if it cannot: shut down, or its thread has stopped (a
    /// panic in the backend).
    pub fn health(&self) -> Result<(), String> {
        if self.inner.sender.read().is_none() {
            return Err("the feature model is shut down".into());
        }
        match self.inner.worker.lock().as_ref() {
            Some(worker) if !worker.is_finished() => Ok(()),
            _ => Err("the feature-extraction thread has stopped".into()),
        }
    }

    /// Requests waiting for the worker (for metrics).
    pub fn queue_len(&self) -> usize {
        self.inner.sender.read().as_ref().map_or(0, Senders::len)
    }

    /// Images of the requests waiting for the worker (for metrics).
    pub fn queued_images(&self) -> usize {
        self.inner.shared.queued_images.load(Ordering::Relaxed)
    }

    fn submit(
        &self,
        lane: Lane,
        images: Vec<RgbImage>,
    ) -> Result<oneshot::Receiver<Result<Vec<Embedding>, FeatureError>>, FeatureError> {
        check_input_sizes(&images, &self.inner.manifest)?;
        let (reply, rx) = oneshot::channel();
        let guard = self.inner.sender.read();
        let sender = guard.as_ref().ok_or(FeatureError::Shutdown)?.lane(lane);
        let count = images.len();
        // Counted before sending, so the worker never takes away images that were not added yet.
        let queued = &self.inner.shared.queued_images;
        queued.fetch_add(count, Ordering::Relaxed);
        let request = Request {
            images,
            reply,
            queued_at: Instant::now(),
        };
        match sender.try_send(request) {
            Ok(()) => Ok(rx),
            Err(e) => {
                queued.fetch_sub(count, Ordering::Relaxed);
                Err(match e {
                    TrySendError::Full(_) => FeatureError::Overloaded,
                    TrySendError::Disconnected(_) => FeatureError::Shutdown,
                })
            }
        }
    }

    /// Embeds `images` (each `input_size × input_size`), in order, in the recognition lane.
    pub async fn embed(&self, images: Vec<RgbImage>) -> Result<Vec<Embedding>, FeatureError> {
        self.embed_in(Lane::Recognition, images).await
    }

    /// Embeds `images` in the given lane: learning work yields to recognition (see [`Lane`]).
    pub async fn embed_in(
        &self,
        lane: Lane,
        images: Vec<RgbImage>,
    ) -> Result<Vec<Embedding>, FeatureError> {
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let rx = self.submit(lane, images)?;
        rx.await.unwrap_or(Err(FeatureError::Shutdown))
    }

    /// Blocking form of [`embed`](Self::embed) for the CLI and tests; must not be called from
    /// inside an async runtime.
    pub fn embed_blocking(&self, images: Vec<RgbImage>) -> Result<Vec<Embedding>, FeatureError> {
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let rx = self.submit(Lane::Recognition, images)?;
        rx.blocking_recv().unwrap_or(Err(FeatureError::Shutdown))
    }

    /// Refuses new requests, lets the worker finish those already queued, and waits for it. Blocks, so
    /// call it from a blocking context.
    pub fn shutdown(&self) {
        self.inner.sender.write().take();
        if let Some(worker) = self.inner.worker.lock().take() {
            if worker.join().is_err() {
                tracing::error!("feature worker thread panicked");
            }
        }
    }
}

/// How the RGB and surface-normal feature vectors of one crop become one vector.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Fusion {
    /// Element-wise mean: keeps the dimension, mixes the modalities.
    #[default]
    Average,
    /// Side by side: twice the dimension, keeps the modalities apart.
    Concat,
}

/// Length of a fused vector built from `feature_dim`-long modality vectors.
pub fn fused_dim(feature_dim: usize, fusion: Fusion) -> usize {
    match fusion {
        Fusion::Average => feature_dim,
        Fusion::Concat => 2 * feature_dim,
    }
}

/// Scales `v` to unit L2 norm; an all-zero vector stays zero rather than becoming NaN.
pub fn l2_normalise(v: &mut [f32]) {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm > 0.0 && norm.is_finite() {
        v.iter_mut().for_each(|x| *x /= norm);
    }
}

/// Fuses an RGB feature vector with an optional normals feature vector into one unit vector.
///
/// Each modality is normalised first: raw CNN activations of a normals image and of a photo have
/// different magnitudes, and without this the larger one would dominate the fused vector. Without
/// normals, `Average` gives the normalised RGB vector and `Concat` leaves the normals half zero, so the
/// length is always [`fused_dim`] and RGB-only vectors can share an index with RGB-D ones.
///
/// # Panics
/// If `normals` is given with a different length than `rgb`.
pub fn fuse(rgb: &[f32], normals: Option<&[f32]>, fusion: Fusion) -> Vec<f32> {
    let mut a = rgb.to_vec();
    l2_normalise(&mut a);
    let b = normals.map(|n| {
        assert_eq!(
            n.len(),
            rgb.len(),
            "normals and RGB feature vectors differ in length"
        );
        let mut b = n.to_vec();
        l2_normalise(&mut b);
        b
    });
    let mut out = match (fusion, b) {
        (Fusion::Average, None) => a,
        (Fusion::Average, Some(b)) => a.iter().zip(&b).map(|(x, y)| 0.5 * (x + y)).collect(),
        (Fusion::Concat, b) => {
            let dim = a.len();
            let mut v = a;
            match b {
                Some(b) => v.extend(b),
                None => v.resize(2 * dim, 0.0),
            }
            v
        }
    };
    l2_normalise(&mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn norm(v: &[f32]) -> f32 {
        v.iter().map(|x| x * x).sum::<f32>().sqrt()
    }

    #[test]
    fn rgb_only_is_normalised() {
        let v = fuse(&[3.0, 4.0], None, Fusion::Average);
        assert_eq!(v, vec![0.6, 0.8]);
        let c = fuse(&[3.0, 4.0], None, Fusion::Concat);
        assert_eq!(c, vec![0.6, 0.8, 0.0, 0.0]);
        assert_eq!(c.len(), fused_dim(2, Fusion::Concat));
    }

    #[test]
    fn modalities_weigh_equally_whatever_their_scale() {
        let v = fuse(&[100.0, 0.0], Some(&[0.0, 0.01]), Fusion::Average);
        assert!((v[0] - v[1]).abs() < 1e-6);
        assert!((norm(&v) - 1.0).abs() < 1e-6);
        let c = fuse(&[100.0, 0.0], Some(&[0.0, 0.01]), Fusion::Concat);
        assert_eq!(c.len(), 4);
        assert!((c[0] - c[3]).abs() < 1e-6);
        assert!((norm(&c) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn zero_vector_stays_finite() {
        let v = fuse(&[0.0; 4], Some(&[0.0; 4]), Fusion::Average);
        assert!(v.iter().all(|x| *x == 0.0));
    }

    #[test]
    #[should_panic(expected = "differ in length")]
    fn mismatched_lengths_are_a_bug() {
        fuse(&[1.0; 3], Some(&[1.0; 2]), Fusion::Average);
    }

    #[derive(Default)]
    struct Counting {
        started: AtomicUsize,
        calls: AtomicUsize,
        images: AtomicUsize,
    }

    impl InferenceObserver for Counting {
        fn batch_started(&self, _waited: Duration) {
            self.started.fetch_add(1, Ordering::Relaxed);
        }
        fn backend_call(&self, images: usize, _took: Duration, ok: bool) {
            assert!(ok);
            self.calls.fetch_add(1, Ordering::Relaxed);
            self.images.fetch_add(images, Ordering::Relaxed);
        }
    }

    #[test]
    fn the_observer_sees_every_request_and_backend_call() {
        let service = FeatureService::start(
            SyntheticBackend::new(8).unwrap(),
            ServiceConfig {
                queue_capacity: 4,
                max_batch: 2,
            },
        )
        .unwrap();
        let observer = Arc::new(Counting::default());
        assert!(service.observe_with(observer.clone()));
        assert!(!service.observe_with(Arc::new(Counting::default())));
        let size = service.manifest().input_size;
        let images = vec![RgbImage::new(size, size); 3];
        assert_eq!(service.embed_blocking(images).unwrap().len(), 3);
        assert_eq!(observer.started.load(Ordering::Relaxed), 1);
        // Three images at most two per call.
        assert_eq!(observer.calls.load(Ordering::Relaxed), 2);
        assert_eq!(observer.images.load(Ordering::Relaxed), 3);
        assert_eq!(service.queued_images(), 0);
        service.shutdown();
    }

    #[test]
    fn fusion_names_match_config_spelling() {
        assert_eq!(
            serde_json::to_string(&Fusion::Concat).unwrap(),
            "\"concat\""
        );
        use clap::ValueEnum;
        assert_eq!(Fusion::from_str("average", true).unwrap(), Fusion::Average);
    }
}
