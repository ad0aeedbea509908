//! The core every front-end shares. `Engine` knows nothing about HTTP or gRPC: the front-ends translate wire
//! types into these calls and [`crate::error::Error`] back into wire errors.

pub mod answer;
pub mod audit;
pub mod calibration;
pub mod changes;
pub mod fleet;
pub mod frames;
pub mod heldout;
pub mod history;
pub mod knowledge;
pub mod labels;
pub mod learner;
pub mod observe;
pub mod perceive;
pub mod priority;
pub mod rebuild;
pub mod recognition;
pub mod served;
pub mod sessions;
pub mod speed;
pub mod stats;
pub mod teach;
pub mod unknowns;
pub mod views;

use std::sync::Arc;
use std::time::Instant;

use crate::config::{Backend, Config};
use crate::error::{Error, Result};
use crate::store::counters::ServiceCounters;
use crate::store::learner::LearnerStore;
use crate::store::Store;
use lore_features::{
    fused_dim, FeatureService, Lane, ModelManifest, OrtBackend, RuntimeOptions, ServiceConfig,
};
use lore_vision::Limits;
use observe::ObservationEntry;
use sessions::{SessionMemory, Sessions};

pub use answer::{Classification, LearnResult, ScoredClass};
pub use learner::{Forgotten, Learner};
pub use perceive::{CropInput, Perceived, Perceiver, Timings};
pub use recognition::{existing_label, make_label};
pub use stats::{ClassInfo, InstanceInfo, StatsReport};

/// Cheap to clone; all state lives behind one `Arc`. A handle also says on whose behalf it acts
/// ([`Engine::acting_as`]): mutations record that actor in logs and the audit trail.
#[derive(Clone)]
pub struct Engine {
    inner: Arc<Inner>,
    actor: Actor,
}

/// Who a handle acts for.
#[derive(Clone)]
struct Actor {
    name: Arc<str>,
    /// Whether sessions other actors opened are visible (tutors and operators, and everyone while no keys are
    /// configured).
    sees_all: bool,
}

struct Inner {
    config: Config,
    gate: crate::access::Gate,
    store: Store,
    started: Instant,
    perceiver: Perceiver,
    model_id: String,
    learner: Learner,
    counters: ServiceCounters,
    history: crate::store::history::HistoryStore,
    observations: Sessions<ObservationEntry>,
    teaching: Sessions<teach::TeachEntry>,
    session_base: teach::SessionBase,
    /// What open sessions of both kinds hold, against `--session-memory-bytes`.
    session_memory: Arc<SessionMemory>,
    /// Softmax temperature of per-view probabilities (f32 bits): `--temperature` until a fit is applied.
    temperature: std::sync::atomic::AtomicU32,
    temperature_fitted: std::sync::atomic::AtomicBool,
    /// The last calibration report with the evidence version and temperature it was computed for.
    calibration_cache: parking_lot::Mutex<Option<(u64, u32, calibration::CalibrationReport)>>,
    /// Session steps since start, a change mark for live front-ends ([`changes::ChangeMarks`]).
    session_views: std::sync::atomic::AtomicU64,
    /// This server's place in a fleet; `None` when it stands alone.
    fleet: Option<Arc<crate::fleet::Member>>,
}

/// Starts the configured inference backend on its own thread.
pub fn start_features(config: &Config) -> Result<FeatureService> {
    let manifest_path = config.model_dir.join(&config.model_manifest);
    let text = std::fs::read_to_string(&manifest_path).map_err(|_| {
        Error::from(lore_features::FeatureError::ModelMissing {
            path: manifest_path.clone(),
        })
    })?;
    let manifest = ModelManifest::from_json(&text).map_err(|source| {
        Error::from(lore_features::FeatureError::Manifest {
            path: manifest_path.clone(),
            source,
        })
    })?;
    let service_config = ServiceConfig {
        queue_capacity: config.inference_queue.max(1),
        max_batch: config.max_batch.max(1),
    };
    let service = match config.backend {
        Backend::Onnx => {
            let options = RuntimeOptions {
                intra_threads: config.inference_threads,
                spinning: config.inference_spinning,
            };
            let backend =
                OrtBackend::load(manifest, &config.model_dir, options).map_err(Error::from)?;
            FeatureService::start(backend, service_config)
        }
        Backend::Candle => {
            let backend = lore_features::candle::CandleBackend::load(manifest, &config.model_dir)
                .map_err(Error::from)?;
            FeatureService::start(backend, service_config)
        }
    }
    .map_err(Error::from)?;
    Ok(service)
}

impl Engine {
    /// Opens the store (running migrations), loads the feature model and recovers the learner.
    pub fn open(config: Config) -> Result<Self> {
        let features = start_features(&config)?;
        Self::open_with_features(config, features)
    }

    /// As [`Engine::open`], with an already running feature service (shared by tools that open several engines).
    pub fn open_with_features(config: Config, features: FeatureService) -> Result<Self> {
        Self::open_member(config, features, None)
    }

    /// As [`Engine::open_with_features`], as a member of a fleet (see [`crate::fleet`]) when `fleet` is given:
    /// the replication tasks start once the engine is open.
    pub fn open_member(
        config: Config,
        features: FeatureService,
        fleet: Option<Arc<crate::fleet::Member>>,
    ) -> Result<Self> {
        let gate = crate::access::Gate::from_config(&config.access, std::env::vars())?;
        let store = Store::open(&config.data_dir)?;
        tracing::info!(
            data_dir = %config.data_dir.display(),
            schema_version = store.schema_version(),
            "store open"
        );
        let manifest = features.manifest().clone();
        // The fusion rule is part of what the stored vectors mean, so it is bound with the model.
        let model_id = format!("{}/{}", manifest.id, fusion_name(config.fusion));
        store.bind_model(&model_id)?;
        let dim = fused_dim(manifest.feature_dim, config.fusion);
        let learner = Learner::open_in_fleet(
            LearnerStore::open_with(&store, config.calibration_capacity)?,
            dim,
            config.soinn_config()?,
            config.checkpoint_every,
            Some(heldout::OpenSetSettings {
                config: config.open_set()?,
                views_per_label: config.held_out_views_per_label,
            }),
            fleet.clone(),
        )?;
        let counters = ServiceCounters::open(&store)?;
        let config_sessions = (
            config.max_sessions,
            std::time::Duration::from_secs(config.session_idle_secs),
        );
        // A service shared by several engines keeps the first observer: they all report into one registry.
        features.observe_with(Arc::new(speed::InferenceMetrics));
        let perceiver = Perceiver::new(features, config.fusion, config.seed, limits(&config))?;
        teach::default_augment(&config)?;
        crate::telemetry::metrics().set_model(&model_id, backend_name(config.backend));
        crate::telemetry::metrics().set_unknowns_queued(learner.store().unknowns().len() as i64);
        let fitted = calibration::stored_temperature(&store)?;
        if let Some(t) = fitted {
            tracing::info!(
                temperature = t,
                configured = config.temperature,
                "using the fitted calibration temperature"
            );
        }
        let temperature = fitted.unwrap_or(config.temperature);
        let observations = {
            let queue = match &fleet {
                Some(member) if member.is_replica() => {
                    unknowns::UnknownSink::Writer(member.clone())
                }
                _ => unknowns::UnknownSink::Local(learner.store().unknowns().clone()),
            };
            let capacity = config.unknown_capacity;
            let model_id = model_id.clone();
            Sessions::new("observation", config_sessions.0, config_sessions.1).with_on_expire(
                Box::new(
                    move |id, entry: &std::sync::Arc<parking_lot::Mutex<ObservationEntry>>| {
                        observe::end_session(&queue, capacity, &model_id, id, &mut entry.lock());
                    },
                ),
            )
        };
        tracing::info!(model = %model_id, backend = backend_name(config.backend), "feature model loaded");
        let session_memory = SessionMemory::new(config.session_memory_bytes);
        let history = crate::store::history::HistoryStore::open(&store)?;
        let engine = Self {
            actor: Actor {
                name: Arc::from(crate::access::ANONYMOUS),
                sees_all: true,
            },
            inner: Arc::new(Inner {
                config,
                gate,
                store,
                started: Instant::now(),
                perceiver,
                model_id,
                learner,
                counters,
                history,
                observations,
                teaching: Sessions::new("teaching", config_sessions.0, config_sessions.1),
                session_base: teach::SessionBase::default(),
                session_memory,
                temperature: std::sync::atomic::AtomicU32::new(temperature.to_bits()),
                temperature_fitted: std::sync::atomic::AtomicBool::new(fitted.is_some()),
                calibration_cache: parking_lot::Mutex::new(None),
                session_views: std::sync::atomic::AtomicU64::new(0),
                fleet,
            }),
        };
        if let Some(member) = &engine.inner.fleet {
            member.start(
                engine.learner().store().clone(),
                fleet::Replay(engine.clone()),
            );
        }
        Ok(engine)
    }

    pub fn config(&self) -> &Config {
        &self.inner.config
    }

    /// Who may call, as configured; the front-ends ask it about every request.
    pub fn gate(&self) -> &crate::access::Gate {
        &self.inner.gate
    }

    /// A handle acting for `caller`.
    pub fn acting_as(&self, caller: &crate::access::Caller) -> Engine {
        Engine {
            inner: self.inner.clone(),
            actor: Actor {
                name: Arc::from(caller.actor.as_str()),
                sees_all: caller.role.sees_all_sessions(),
            },
        }
    }

    /// The actor this handle acts for (`anonymous` unless [`Engine::acting_as`] said otherwise).
    pub fn actor(&self) -> &str {
        &self.actor.name
    }

    /// Whether this handle may see a session `opener` opened.
    fn may_see(&self, opener: &str) -> bool {
        self.actor.sees_all || *self.actor.name == *opener
    }

    pub fn store(&self) -> &Store {
        &self.inner.store
    }

    pub fn perceiver(&self) -> &Perceiver {
        &self.inner.perceiver
    }

    /// Every request that perceives a crop comes through here or [`perceive_to_learn`](Self::perceive_to_learn),
    /// so its stages are recorded here and its inference lane is decided here, and only here: a crop a caller
    /// waits to act on goes in the recognition lane.
    pub async fn perceive(&self, crop: &CropInput) -> Result<Perceived> {
        self.perceive_in(crop, Lane::Recognition).await
    }

    /// [`perceive`](Self::perceive) for a crop that is only to be learned: its inference yields to crops a
    /// robot is waiting to act on.
    pub async fn perceive_to_learn(&self, crop: &CropInput) -> Result<Perceived> {
        self.perceive_in(crop, Lane::Learning).await
    }

    async fn perceive_in(&self, crop: &CropInput, lane: Lane) -> Result<Perceived> {
        let perceived = self.inner.perceiver.perceive_in(crop, lane).await?;
        speed::record_perception(&perceived.timings);
        Ok(perceived)
    }

    pub fn model_id(&self) -> &str {
        &self.inner.model_id
    }

    pub fn learner(&self) -> &Learner {
        &self.inner.learner
    }

    /// The open-set and calibration model of the knowledge as it stands (refitted with every batch).
    pub fn held_out(&self) -> Arc<heldout::Fitted> {
        self.inner.learner.open_set().0
    }

    pub fn observations(&self) -> &Sessions<ObservationEntry> {
        &self.inner.observations
    }

    pub fn teaching(&self) -> &Sessions<teach::TeachEntry> {
        &self.inner.teaching
    }

    fn session_base(&self) -> &teach::SessionBase {
        &self.inner.session_base
    }

    pub fn session_memory(&self) -> &Arc<SessionMemory> {
        &self.inner.session_memory
    }

    pub fn history(&self) -> &crate::store::history::HistoryStore {
        &self.inner.history
    }

    pub fn counters(&self) -> &ServiceCounters {
        &self.inner.counters
    }

    pub fn temperature(&self) -> f32 {
        f32::from_bits(
            self.inner
                .temperature
                .load(std::sync::atomic::Ordering::Relaxed),
        )
    }

    /// Whether the temperature in use was fitted on held-out evidence rather than configured.
    pub fn temperature_fitted(&self) -> bool {
        self.inner
            .temperature_fitted
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    fn set_temperature(&self, temperature: f32, fitted: bool) {
        self.inner
            .temperature
            .store(temperature.to_bits(), std::sync::atomic::Ordering::Relaxed);
        self.inner
            .temperature_fitted
            .store(fitted, std::sync::atomic::Ordering::Relaxed);
    }

    /// Drops idle sessions now (an observation that ends unsure queues its view); the server calls this
    /// periodically so sessions expire even when no request touches the registries.
    pub fn sweep_sessions(&self) {
        self.inner.observations.expire();
        self.inner.teaching.expire();
    }

    /// Counts a step of a teaching or observation session, for [`changes::ChangeMarks`].
    pub(crate) fn note_session_view(&self) {
        self.inner
            .session_views
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    pub(crate) fn session_views(&self) -> u64 {
        self.inner
            .session_views
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    pub fn uptime_seconds(&self) -> f64 {
        self.inner.started.elapsed().as_secs_f64()
    }

    /// Whether every part needed to answer requests is up; the reason when not.
    /// Why the engine cannot serve now, if it cannot: the feature model, the learner or the store is
    /// unusable. Blocks for the store's write probe.
    pub fn readiness(&self) -> std::result::Result<(), String> {
        self.inner.perceiver.features.health()?;
        self.inner.learner.health()?;
        if let Some(member) = &self.inner.fleet {
            member.readiness()?;
        }
        self.inner.store.probe_write()
    }

    pub fn stats(&self) -> Result<StatsReport> {
        stats::collect(self)
    }

    pub fn gauges(&self) -> crate::telemetry::Gauges {
        stats::gauges(self)
    }

    pub fn classes(&self) -> Result<Vec<ClassInfo>> {
        stats::classes(self)
    }

    /// Finishes queued learning, writes a final checkpoint and flushes; called once the front-ends stopped.
    pub fn shutdown(&self) -> Result<()> {
        self.inner.learner.shutdown();
        self.inner.perceiver.features.shutdown();
        self.inner.store.flush()?;
        tracing::info!("store flushed");
        Ok(())
    }
}

/// Image limits from the configuration.
pub fn limits(config: &Config) -> Limits {
    Limits {
        max_width: config.max_image_side,
        max_height: config.max_image_side,
        max_pixels: config.max_image_pixels,
        ..Limits::default()
    }
}

/// The fused vector of one crop without a store or server (`lore embed`).
pub fn embed_offline(
    model_dir: &std::path::Path,
    fusion: lore_features::Fusion,
    crop: &CropInput,
) -> Result<Vec<f32>> {
    let mut config = Config::with_data_dir(std::path::Path::new("."));
    config.model_dir = model_dir.to_path_buf();
    config.fusion = fusion;
    let features = start_features(&config)?;
    let perceiver = Perceiver::new(features.clone(), fusion, config.seed, limits(&config))?;
    let vector = perceiver.perceive_blocking(crop)?.vector;
    features.shutdown();
    Ok(vector)
}

pub fn fusion_name(fusion: lore_features::Fusion) -> &'static str {
    match fusion {
        lore_features::Fusion::Average => "average",
        lore_features::Fusion::Concat => "concat",
    }
}

pub fn backend_name(backend: Backend) -> &'static str {
    match backend {
        Backend::Onnx => "onnx",
        Backend::Candle => "candle",
    }
}
