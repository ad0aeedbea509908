//! ONNX Runtime backend. The runtime library is loaded at run time (`ort` with `load-dynamic`), from the
//! onnxruntime wheel that `lore setup-model` installs next to the model, so building lore downloads nothing.

use std::path::Path;

use image::RgbImage;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::Tensor;
use parking_lot::Mutex;

use super::{normalise_batch, setup, Embedding, FeatureBackend, FeatureError, ModelManifest};

/// Intra-op threads per session unless told otherwise: on the small machines lore targets this leaves a
/// core for the servers, and a batch-1 EfficientNet gains little beyond two threads.
pub const DEFAULT_INTRA_THREADS: usize = 2;

/// How the runtime runs the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RuntimeOptions {
    /// Intra-op threads of one run; 0 lets ONNX Runtime pick.
    pub intra_threads: usize,
    /// Whether idle intra-op threads spin waiting for work (ONNX Runtime's default). Spinning saves a wake-up
    /// per parallel section and, measured on a quiet 2-core machine, gave both lower classify latency and more
    /// throughput; off leaves the cores to other processes when the machine is shared (see
    /// docs/benchmarks.md).
    pub spinning: bool,
}

impl Default for RuntimeOptions {
    fn default() -> Self {
        Self {
            intra_threads: DEFAULT_INTRA_THREADS,
            spinning: true,
        }
    }
}

// ONNX Runtime allows one environment per process, and `ort` binds the process to the first library it
// loads. A failed attempt is not remembered, so a later load can succeed once the library is installed.
static ENVIRONMENT: Mutex<Option<ort::environment::Environment>> = Mutex::new(None);

fn environment(lib: &Path) -> Result<ort::environment::Environment, FeatureError> {
    let mut env = ENVIRONMENT.lock();
    if let Some(env) = env.as_ref() {
        return Ok(env.clone());
    }
    let built = ort::init_from(lib)
        .map_err(|e| {
            FeatureError::Runtime(format!(
                "cannot load ONNX Runtime from {}: {e}",
                lib.display()
            ))
        })?
        .with_name("lore")
        .with_telemetry(false)
        .build()
        .map_err(|e| {
            FeatureError::Runtime(format!("cannot create ONNX Runtime environment: {e}"))
        })?;
    *env = Some(built.clone());
    Ok(built)
}

fn runtime<E: std::fmt::Display>(context: &str) -> impl FnOnce(E) -> FeatureError + '_ {
    move |e| FeatureError::Runtime(format!("{context}: {e}"))
}

pub struct OrtBackend {
    session: Session,
    manifest: ModelManifest,
}

impl OrtBackend {
    /// Loads the ONNX model described by `manifest` from `model_dir`, checking its digest first.
    pub fn load(
        manifest: ModelManifest,
        model_dir: &Path,
        options: RuntimeOptions,
    ) -> Result<Self, FeatureError> {
        manifest
            .validate()
            .map_err(|source| FeatureError::Manifest {
                path: model_dir.join(super::MANIFEST_FILE),
                source,
            })?;
        manifest.verify_files(model_dir)?;
        let lib = setup::find_onnxruntime_library(model_dir).ok_or_else(|| {
            FeatureError::ModelMissing {
                path: model_dir.join(setup::PYDEPS_DIR).join("onnxruntime"),
            }
        })?;
        let env = environment(&lib)?;
        let mut builder = Session::builder(&env)
            .map_err(runtime("cannot create session builder"))?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(runtime("cannot set optimisation level"))?;
        if options.intra_threads > 0 {
            builder = builder
                .with_intra_threads(options.intra_threads)
                .map_err(runtime("cannot set intra-op threads"))?;
        }
        builder = builder
            .with_intra_op_spinning(options.spinning)
            .map_err(runtime("cannot set intra-op spinning"))?;
        let onnx_path = manifest.onnx_path(model_dir);
        let session = builder.commit_from_file(&onnx_path).map_err(|e| {
            FeatureError::Runtime(format!("cannot load {}: {e}", onnx_path.display()))
        })?;

        if !session
            .inputs()
            .iter()
            .any(|i| i.name() == manifest.input_name)
        {
            return Err(FeatureError::Runtime(format!(
                "{} has no input `{}`",
                onnx_path.display(),
                manifest.input_name
            )));
        }
        for wanted in [&manifest.feature_output, &manifest.logits_output] {
            if !session.outputs().iter().any(|o| o.name() == wanted) {
                return Err(FeatureError::Runtime(format!(
                    "{} has no output `{wanted}`",
                    onnx_path.display()
                )));
            }
        }
        Ok(Self { session, manifest })
    }

    /// Reads the manifest from `model_dir` and loads the model with the default runtime options.
    pub fn open(model_dir: &Path) -> Result<Self, FeatureError> {
        let manifest = ModelManifest::load(model_dir)?;
        Self::load(manifest, model_dir, RuntimeOptions::default())
    }
}

impl FeatureBackend for OrtBackend {
    fn embed(&mut self, batch: &[RgbImage]) -> Result<Vec<Embedding>, FeatureError> {
        if batch.is_empty() {
            return Ok(Vec::new());
        }
        let n = batch.len();
        let size = self.manifest.input_size as usize;
        let data = normalise_batch(batch, &self.manifest)?;
        let input = Tensor::from_array(([n, 3, size, size], data))
            .map_err(runtime("cannot build input tensor"))?;
        let outputs = self
            .session
            .run(ort::inputs![self.manifest.input_name.as_str() => input])
            .map_err(runtime("inference failed"))?;

        let rows = |name: &str| -> Result<Vec<Vec<f32>>, FeatureError> {
            let value = outputs
                .get(name)
                .ok_or_else(|| FeatureError::Runtime(format!("model produced no `{name}`")))?;
            let (shape, data) = value
                .try_extract_tensor::<f32>()
                .map_err(runtime("unexpected output type"))?;
            let width = match shape[..] {
                [rows, width] if rows as usize == n && width > 0 => width as usize,
                _ => {
                    return Err(FeatureError::Runtime(format!(
                        "output `{name}` has shape {:?}, expected [{n}, _]",
                        &shape[..]
                    )))
                }
            };
            Ok(data.chunks_exact(width).map(<[f32]>::to_vec).collect())
        };
        let features = rows(&self.manifest.feature_output)?;
        let logits = rows(&self.manifest.logits_output)?;
        if features[0].len() != self.manifest.feature_dim {
            return Err(FeatureError::Runtime(format!(
                "model gives {}-d features, the manifest says {}",
                features[0].len(),
                self.manifest.feature_dim
            )));
        }
        Ok(features
            .into_iter()
            .zip(logits)
            .map(|(features, logits)| Embedding { features, logits })
            .collect())
    }

    fn manifest(&self) -> &ModelManifest {
        &self.manifest
    }
}
