//! The process's Prometheus registry. The engine reports what it does (model in use, unknown queue, evictions)
//! and the front-ends report requests into it; only the front-ends know the wire, so request figures arrive
//! here already labelled with plain strings, and `/metrics` renders it.
//!
//! Speed is reported the way an inference server reports it: a request's stages (decode, preprocessing,
//! feature extraction, search), the inference queue (depth, wait, batch size, backend call), the learner's
//! steps and the store's flushes. docs/metrics.md describes every family. The per-request recorders hold
//! their label children resolved at start, so recording is an atomic add, without a lookup or allocation.

use std::sync::OnceLock;
use std::time::Duration;

use prometheus::{
    Encoder, Histogram, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge,
    IntGaugeVec, Opts, Registry, TextEncoder,
};

/// The stages of perceiving one crop, as `Timings` reports them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Decode,
    Preprocess,
    Features,
    Search,
}

impl Stage {
    pub const ALL: [Stage; 4] = [
        Stage::Decode,
        Stage::Preprocess,
        Stage::Features,
        Stage::Search,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Decode => "decode",
            Stage::Preprocess => "preprocess",
            Stage::Features => "features",
            Stage::Search => "search",
        }
    }
}

/// What an answer said about a crop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// A learned instance (or, without instances, a learned category).
    Known,
    /// A learned category, but none of its learned instances.
    NewInstance,
    /// No learned category.
    Unknown,
}

impl Outcome {
    pub const ALL: [Outcome; 3] = [Outcome::Known, Outcome::NewInstance, Outcome::Unknown];

    /// The outcome of an answer's two novelty flags; `unknown` implies a new instance too.
    pub fn of(unknown: bool, new_instance: bool) -> Self {
        match (unknown, new_instance) {
            (true, _) => Outcome::Unknown,
            (false, true) => Outcome::NewInstance,
            (false, false) => Outcome::Known,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Outcome::Known => "known",
            Outcome::NewInstance => "new_instance",
            Outcome::Unknown => "unknown",
        }
    }
}

/// Which request an answer was given to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AnswerSource {
    Classify,
    /// One view of an observation session.
    Observation,
}

impl AnswerSource {
    pub const ALL: [AnswerSource; 2] = [AnswerSource::Classify, AnswerSource::Observation];

    pub fn name(self) -> &'static str {
        match self {
            AnswerSource::Classify => "classify",
            AnswerSource::Observation => "observation",
        }
    }
}

/// What the learner thread did in one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LearnerStep {
    Learn,
    Forget,
    Checkpoint,
    /// Refitting the open-set model after a batch, before the batch is acknowledged.
    OpenSet,
}

impl LearnerStep {
    pub const ALL: [LearnerStep; 4] = [
        LearnerStep::Learn,
        LearnerStep::Forget,
        LearnerStep::Checkpoint,
        LearnerStep::OpenSet,
    ];

    pub fn name(self) -> &'static str {
        match self {
            LearnerStep::Learn => "learn",
            LearnerStep::Forget => "forget",
            LearnerStep::Checkpoint => "checkpoint",
            LearnerStep::OpenSet => "open_set",
        }
    }
}

/// Figures kept as running totals by the store and learner, read at scrape time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Gauges {
    pub bytes_on_disk: u64,
    pub store_live_bytes: u64,
    pub store_reclaimable_bytes: u64,
    pub nodes: u64,
    pub stored_views: u64,
    pub unknowns_queued: u64,
    pub calibration_evidence: u64,
    /// Bytes open sessions hold, against `--session-memory-bytes`.
    pub session_memory_bytes: u64,
    pub session_memory_budget_bytes: u64,
    pub teaching_sessions: u64,
    pub observation_sessions: u64,
    /// Requests and images waiting for the inference thread, and how many requests may wait.
    pub inference_queue_requests: u64,
    pub inference_queue_images: u64,
    pub inference_queue_capacity: u64,
}

pub struct Metrics {
    registry: Registry,
    http_requests: IntCounterVec,
    http_latency: HistogramVec,
    grpc_requests: IntCounterVec,
    grpc_latency: HistogramVec,
    store_bytes: IntGauge,
    store_live_bytes: IntGauge,
    store_reclaimable_bytes: IntGauge,
    nodes: IntGauge,
    stored_views: IntGauge,
    model_info: IntGaugeVec,
    unknowns_queued: IntGauge,
    unknown_evictions: IntCounter,
    calibration_evidence: IntGauge,
    session_memory: IntGauge,
    session_memory_budget: IntGauge,
    sessions_open: IntGaugeVec,
    auth_refusals: IntCounterVec,
    rate_limited: IntCounterVec,
    /// By [`Stage`], in [`Stage::ALL`] order.
    stages: [Histogram; 4],
    inference_queue_requests: IntGauge,
    inference_queue_images: IntGauge,
    inference_queue_capacity: IntGauge,
    inference_queue_wait: Histogram,
    inference_batch_size: Histogram,
    inference_duration: Histogram,
    inference_failures: IntCounter,
    /// By [`LearnerStep`], in [`LearnerStep::ALL`] order.
    learner_steps: [Histogram; 4],
    store_flush: Histogram,
    frame_objects: Histogram,
    /// By [`AnswerSource`] then [`Outcome`], in their `ALL` orders.
    outcomes: [[IntCounter; 3]; 2],
    fleet: FleetMetrics,
}

/// Replication, all zero on a server without `--fleet`.
struct FleetMetrics {
    position: IntGauge,
    stream_last_seq: IntGauge,
    pending: IntGauge,
    lag: Histogram,
    diverged: IntGauge,
    /// `match`, `mismatch`.
    hash_checks: [IntCounter; 2],
    publish: Histogram,
    peers: IntGauge,
}

/// Replica lag runs from a millisecond on loopback to minutes behind an outage.
const LAG_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
    60.0,
];

impl FleetMetrics {
    fn new(registry: &Registry) -> Self {
        let gauge = |name: &str, help: &str| {
            let g = IntGauge::new(name, help).expect("static metric definition");
            registry
                .register(Box::new(g.clone()))
                .expect("each metric is registered once");
            g
        };
        let position = gauge(
            "fleet_position",
            "Writer: last stream sequence acknowledged; replica: last one applied",
        );
        let stream_last_seq = gauge(
            "fleet_stream_last_seq",
            "Newest sequence of the fleet's journal stream this member knows of",
        );
        let pending = gauge(
            "fleet_pending_entries",
            "Writer: committed batches not yet acknowledged by the stream; replica: stream messages not yet applied",
        );
        let diverged = gauge(
            "fleet_diverged",
            "1 once this member's network differs from the writer's (or a writer was fenced), else 0",
        );
        let peers = gauge(
            "fleet_peers",
            "Other fleet members heard from in the last five minutes",
        );
        let lag = histogram(
            "fleet_lag_seconds",
            "Replica: time from the writer's commit of a batch to its application here",
            LAG_BUCKETS,
        );
        let publish = histogram(
            "fleet_publish_seconds",
            "Writer: time to put a batch's crops in the object store and have the stream acknowledge it",
            LATENCY_BUCKETS,
        );
        let checks = IntCounterVec::new(
            Opts::new(
                "fleet_hash_checks_total",
                "Replica: network hashes compared with the writer's, by result",
            ),
            &["result"],
        )
        .expect("static metric definition");
        for collector in [
            Box::new(lag.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(publish.clone()),
            Box::new(checks.clone()),
        ] {
            registry
                .register(collector)
                .expect("each metric is registered once");
        }
        Self {
            position,
            stream_last_seq,
            pending,
            lag,
            diverged,
            hash_checks: ["match", "mismatch"].map(|r| checks.with_label_values(&[r])),
            publish,
            peers,
        }
    }
}

const LATENCY_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28, 2.56, 5.12,
];

/// Durations of parts of a request: a search over a small network takes a tenth of a millisecond, a
/// batch of CNN passes on a loaded CPU up to a second.
const STAGE_BUCKETS: &[f64] = &[
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5,
];

/// Images per backend call: `--max-batch` bounds it, 8 by default.
const BATCH_BUCKETS: &[f64] = &[1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 64.0];

fn histogram(name: &str, help: &str, buckets: &[f64]) -> Histogram {
    Histogram::with_opts(HistogramOpts::new(name, help).buckets(buckets.to_vec()))
        .expect("static metric definition")
}

fn histogram_vec(name: &str, help: &str, label: &str, buckets: &[f64]) -> HistogramVec {
    HistogramVec::new(
        HistogramOpts::new(name, help).buckets(buckets.to_vec()),
        &[label],
    )
    .expect("static metric definition")
}

impl Metrics {
    fn new() -> Self {
        let registry = Registry::new_custom(Some("lore".into()), None)
            .expect("a static prefix is a valid registry prefix");
        let http_requests = IntCounterVec::new(
            Opts::new(
                "http_requests_total",
                "HTTP requests by route, method and status",
            ),
            &["route", "method", "status"],
        )
        .expect("static metric definition");
        let http_latency = HistogramVec::new(
            HistogramOpts::new(
                "http_request_duration_seconds",
                "HTTP request latency by route",
            )
            .buckets(LATENCY_BUCKETS.to_vec()),
            &["route", "method"],
        )
        .expect("static metric definition");
        let grpc_requests = IntCounterVec::new(
            Opts::new(
                "grpc_requests_total",
                "gRPC calls by method and status code",
            ),
            &["rpc", "code"],
        )
        .expect("static metric definition");
        let grpc_latency = HistogramVec::new(
            HistogramOpts::new(
                "grpc_request_duration_seconds",
                "gRPC call latency by method",
            )
            .buckets(LATENCY_BUCKETS.to_vec()),
            &["rpc"],
        )
        .expect("static metric definition");
        let store_bytes = IntGauge::new("store_bytes_on_disk", "Bytes the sled store occupies")
            .expect("static metric definition");
        let store_live_bytes = IntGauge::new(
            "store_live_bytes",
            "Key and value bytes of the store's live records",
        )
        .expect("static metric definition");
        let store_reclaimable_bytes = IntGauge::new(
            "store_reclaimable_bytes",
            "Bytes on disk beyond the live records (freed by `lore compact`)",
        )
        .expect("static metric definition");
        let nodes = IntGauge::new("learner_nodes", "Nodes in the learner's topology")
            .expect("static metric definition");
        let stored_views = IntGauge::new("stored_views", "Representative views kept")
            .expect("static metric definition");
        let unknowns_queued = IntGauge::new(
            "unknowns_queued",
            "Crops waiting in the unknown queue for a tutor",
        )
        .expect("static metric definition");
        let unknown_evictions = IntCounter::new(
            "unknown_evictions_total",
            "Queued unknowns dropped (oldest first) because the queue was full",
        )
        .expect("static metric definition");
        let calibration_evidence = IntGauge::new(
            "calibration_evidence",
            "Held-out samples the calibration report is computed on",
        )
        .expect("static metric definition");
        let session_memory = IntGauge::new(
            "session_memory_bytes",
            "Bytes open teaching and observation sessions hold (crops, features, private networks)",
        )
        .expect("static metric definition");
        let session_memory_budget = IntGauge::new(
            "session_memory_budget_bytes",
            "Bytes open sessions may hold together (--session-memory-bytes)",
        )
        .expect("static metric definition");
        let sessions_open = IntGaugeVec::new(
            Opts::new("sessions_open", "Open sessions by kind"),
            &["kind"],
        )
        .expect("static metric definition");
        let auth_refusals = IntCounterVec::new(
            Opts::new(
                "auth_refusals_total",
                "Requests refused by access control, by reason",
            ),
            &["reason"],
        )
        .expect("static metric definition");
        let rate_limited = IntCounterVec::new(
            Opts::new(
                "rate_limited_total",
                "Requests refused because the key's rate limit was reached, by role",
            ),
            &["role"],
        )
        .expect("static metric definition");
        let build_info =
            IntGaugeVec::new(Opts::new("build_info", "Build information"), &["version"])
                .expect("static metric definition");
        build_info
            .with_label_values(&[env!("CARGO_PKG_VERSION")])
            .set(1);
        let model_info = IntGaugeVec::new(
            Opts::new("model_info", "The feature model in use"),
            &["model_id", "backend"],
        )
        .expect("static metric definition");
        let stage_duration = histogram_vec(
            "stage_duration_seconds",
            "Time a request that perceives a crop spent in each stage",
            "stage",
            STAGE_BUCKETS,
        );
        let stages = Stage::ALL.map(|s| stage_duration.with_label_values(&[s.name()]));
        let inference_queue_requests = IntGauge::new(
            "inference_queue_requests",
            "Requests waiting for the inference thread",
        )
        .expect("static metric definition");
        let inference_queue_images = IntGauge::new(
            "inference_queue_images",
            "Images of the requests waiting for the inference thread",
        )
        .expect("static metric definition");
        let inference_queue_capacity = IntGauge::new(
            "inference_queue_capacity",
            "Requests that may wait for the inference thread before one is refused (--inference-queue)",
        )
        .expect("static metric definition");
        let inference_queue_wait = histogram(
            "inference_queue_wait_seconds",
            "Time a request waited in the inference queue before its batch started",
            STAGE_BUCKETS,
        );
        let inference_batch_size = histogram(
            "inference_batch_size",
            "Images per feature-backend call",
            BATCH_BUCKETS,
        );
        let inference_duration = histogram(
            "inference_duration_seconds",
            "Duration of one feature-backend call (one batch)",
            STAGE_BUCKETS,
        );
        let inference_failures = IntCounter::new(
            "inference_failures_total",
            "Feature-backend calls that failed or panicked",
        )
        .expect("static metric definition");
        let learner_step_duration = histogram_vec(
            "learner_step_duration_seconds",
            "Time the learner thread took for one step (journal write, flush and update), by kind",
            "kind",
            STAGE_BUCKETS,
        );
        let learner_steps =
            LearnerStep::ALL.map(|k| learner_step_duration.with_label_values(&[k.name()]));
        let store_flush = histogram(
            "store_flush_duration_seconds",
            "Time one flush of the store to disk took",
            STAGE_BUCKETS,
        );
        let frame_objects = histogram(
            "frame_objects",
            "Objects asked about per whole-frame request",
            &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0],
        );
        let outcomes_vec = IntCounterVec::new(
            Opts::new(
                "classify_outcomes_total",
                "Answers about a crop by request and outcome (known, new instance, unknown)",
            ),
            &["source", "outcome"],
        )
        .expect("static metric definition");
        let outcomes = AnswerSource::ALL.map(|source| {
            Outcome::ALL.map(|o| outcomes_vec.with_label_values(&[source.name(), o.name()]))
        });
        for collector in [
            Box::new(http_requests.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(http_latency.clone()),
            Box::new(grpc_requests.clone()),
            Box::new(grpc_latency.clone()),
            Box::new(store_bytes.clone()),
            Box::new(store_live_bytes.clone()),
            Box::new(store_reclaimable_bytes.clone()),
            Box::new(nodes.clone()),
            Box::new(stored_views.clone()),
            Box::new(build_info),
            Box::new(model_info.clone()),
            Box::new(unknowns_queued.clone()),
            Box::new(unknown_evictions.clone()),
            Box::new(calibration_evidence.clone()),
            Box::new(session_memory.clone()),
            Box::new(session_memory_budget.clone()),
            Box::new(sessions_open.clone()),
            Box::new(auth_refusals.clone()),
            Box::new(rate_limited.clone()),
            Box::new(stage_duration),
            Box::new(inference_queue_requests.clone()),
            Box::new(inference_queue_images.clone()),
            Box::new(inference_queue_capacity.clone()),
            Box::new(inference_queue_wait.clone()),
            Box::new(inference_batch_size.clone()),
            Box::new(inference_duration.clone()),
            Box::new(inference_failures.clone()),
            Box::new(learner_step_duration),
            Box::new(store_flush.clone()),
            Box::new(frame_objects.clone()),
            Box::new(outcomes_vec),
        ] {
            registry
                .register(collector)
                .expect("each metric is registered once");
        }
        let fleet = FleetMetrics::new(&registry);
        Self {
            fleet,
            registry,
            http_requests,
            http_latency,
            grpc_requests,
            grpc_latency,
            store_bytes,
            store_live_bytes,
            store_reclaimable_bytes,
            nodes,
            stored_views,
            model_info,
            unknowns_queued,
            unknown_evictions,
            calibration_evidence,
            session_memory,
            session_memory_budget,
            sessions_open,
            auth_refusals,
            rate_limited,
            stages,
            inference_queue_requests,
            inference_queue_images,
            inference_queue_capacity,
            inference_queue_wait,
            inference_batch_size,
            inference_duration,
            inference_failures,
            learner_steps,
            store_flush,
            frame_objects,
            outcomes,
        }
    }

    pub fn observe_stage(&self, stage: Stage, elapsed: Duration) {
        self.stages[stage as usize].observe(elapsed.as_secs_f64());
    }

    /// A request's wait in the inference queue, up to the start of its batch.
    pub fn observe_queue_wait(&self, waited: Duration) {
        self.inference_queue_wait.observe(waited.as_secs_f64());
    }

    /// One feature-backend call of `images` images.
    pub fn observe_inference(&self, images: usize, took: Duration, ok: bool) {
        self.inference_batch_size.observe(images as f64);
        self.inference_duration.observe(took.as_secs_f64());
        if !ok {
            self.inference_failures.inc();
        }
    }

    pub fn observe_learner_step(&self, step: LearnerStep, took: Duration) {
        self.learner_steps[step as usize].observe(took.as_secs_f64());
    }

    pub fn observe_store_flush(&self, took: Duration) {
        self.store_flush.observe(took.as_secs_f64());
    }

    /// One whole-frame request and how many objects it asked about (each is also counted as a
    /// classification under `classify_outcomes_total`).
    pub fn count_frame(&self, objects: usize) {
        self.frame_objects.observe(objects as f64);
    }

    pub fn count_outcome(&self, source: AnswerSource, outcome: Outcome) {
        self.outcomes[source as usize][outcome as usize].inc();
    }

    /// `reason`: `missing_key`, `malformed`, `unknown_key`, `unknown_client`, `forbidden`, `rate_limited`.
    pub fn count_auth_refusal(&self, reason: &str) {
        self.auth_refusals.with_label_values(&[reason]).inc();
    }

    pub fn count_rate_limited(&self, role: &str) {
        self.rate_limited.with_label_values(&[role]).inc();
    }

    pub fn set_fleet_position(&self, position: u64, stream_last_seq: u64, pending: u64) {
        self.fleet.position.set(position as i64);
        self.fleet.stream_last_seq.set(stream_last_seq as i64);
        self.fleet.pending.set(pending as i64);
    }

    pub fn observe_fleet_lag(&self, seconds: f64) {
        self.fleet.lag.observe(seconds);
    }

    pub fn set_fleet_diverged(&self, diverged: bool) {
        self.fleet.diverged.set(i64::from(diverged));
    }

    pub fn count_fleet_hash_check(&self, matched: bool) {
        self.fleet.hash_checks[usize::from(!matched)].inc();
    }

    pub fn observe_fleet_publish(&self, took: Duration) {
        self.fleet.publish.observe(took.as_secs_f64());
    }

    pub fn set_fleet_peers(&self, peers: usize) {
        self.fleet.peers.set(peers as i64);
    }

    pub fn set_unknowns_queued(&self, queued: i64) {
        self.unknowns_queued.set(queued);
    }

    pub fn add_unknown_evictions(&self, evicted: u64) {
        self.unknown_evictions.inc_by(evicted);
    }

    pub fn observe_http(&self, route: &str, method: &str, status: u16, elapsed: Duration) {
        self.http_requests
            .with_label_values(&[route, method, &status.to_string()])
            .inc();
        self.http_latency
            .with_label_values(&[route, method])
            .observe(elapsed.as_secs_f64());
    }

    /// `code` is the gRPC status code's name (`Ok`, `InvalidArgument`, ...).
    pub fn observe_grpc(&self, rpc: &str, code: &str, elapsed: Duration) {
        self.grpc_requests.with_label_values(&[rpc, code]).inc();
        self.grpc_latency
            .with_label_values(&[rpc])
            .observe(elapsed.as_secs_f64());
    }

    pub fn set_model(&self, model_id: &str, backend: &str) {
        self.model_info.reset();
        self.model_info
            .with_label_values(&[model_id, backend])
            .set(1);
    }

    /// Prometheus text exposition, with the gauges read at scrape time.
    pub fn render(&self, gauges: &Gauges) -> String {
        self.store_bytes.set(gauges.bytes_on_disk as i64);
        self.store_live_bytes.set(gauges.store_live_bytes as i64);
        self.store_reclaimable_bytes
            .set(gauges.store_reclaimable_bytes as i64);
        self.nodes.set(gauges.nodes as i64);
        self.stored_views.set(gauges.stored_views as i64);
        self.unknowns_queued.set(gauges.unknowns_queued as i64);
        self.calibration_evidence
            .set(gauges.calibration_evidence as i64);
        self.session_memory.set(gauges.session_memory_bytes as i64);
        self.session_memory_budget
            .set(gauges.session_memory_budget_bytes as i64);
        self.sessions_open
            .with_label_values(&["teaching"])
            .set(gauges.teaching_sessions as i64);
        self.sessions_open
            .with_label_values(&["observation"])
            .set(gauges.observation_sessions as i64);
        self.inference_queue_requests
            .set(gauges.inference_queue_requests as i64);
        self.inference_queue_images
            .set(gauges.inference_queue_images as i64);
        self.inference_queue_capacity
            .set(gauges.inference_queue_capacity as i64);
        let mut out = Vec::new();
        let encoder = TextEncoder::new();
        if let Err(e) = encoder.encode(&self.registry.gather(), &mut out) {
            tracing::warn!(error = %e, "metrics encoding failed");
        }
        String::from_utf8(out).unwrap_or_default()
    }
}

/// One registry per process: both front-ends and every engine instance report into it.
pub fn metrics() -> &'static Metrics {
    static METRICS: OnceLock<Metrics> = OnceLock::new();
    METRICS.get_or_init(Metrics::new)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A registry with every family holding at least one series, so all of them are gathered.
    fn exercised() -> Metrics {
        let m = Metrics::new();
        m.observe_http("/v1/classify", "POST", 200, Duration::from_millis(3));
        m.observe_grpc("Classify", "Ok", Duration::from_millis(3));
        m.set_model("synthetic/average", "onnx");
        m.count_auth_refusal("missing_key");
        m.count_rate_limited("robot");
        m.add_unknown_evictions(1);
        for stage in Stage::ALL {
            m.observe_stage(stage, Duration::from_micros(200));
        }
        m.observe_queue_wait(Duration::from_micros(50));
        m.observe_inference(2, Duration::from_millis(20), false);
        for step in LearnerStep::ALL {
            m.observe_learner_step(step, Duration::from_millis(1));
        }
        m.observe_store_flush(Duration::from_millis(1));
        m.count_outcome(AnswerSource::Classify, Outcome::Known);
        m.render(&Gauges::default());
        m
    }

    /// Prometheus naming: one prefix, snake case, base units named as a suffix, `_total` on counters only.
    #[test]
    fn every_metric_name_follows_the_conventions() {
        use prometheus::proto::MetricType;
        let families = exercised().registry.gather();
        assert!(families.len() >= 30, "{} families", families.len());
        for family in &families {
            let name = family.name();
            assert!(name.starts_with("lore_"), "{name}: no lore_ prefix");
            assert!(
                name.chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
                    && !name.contains("__")
                    && !name.ends_with('_'),
                "{name}: not snake case"
            );
            assert!(!family.help().is_empty(), "{name}: no help");
            let counter = family.get_field_type() == MetricType::COUNTER;
            assert_eq!(
                name.ends_with("_total"),
                counter,
                "{name}: `_total` is for counters, and every counter has it"
            );
            for word in ["duration", "latency", "wait", "time"] {
                if name.contains(word) {
                    assert!(
                        name.ends_with("_seconds"),
                        "{name}: durations are in seconds"
                    );
                }
            }
            if name.contains("bytes") {
                assert!(
                    name.ends_with("_bytes") || name.ends_with("_bytes_on_disk"),
                    "{name}: sizes are in bytes"
                );
            }
            for unit in [
                "_ms", "_millis", "_micros", "_kb", "_mb", "_minutes", "_percent",
            ] {
                assert!(!name.contains(unit), "{name}: {unit} is not a base unit");
            }
            if family.get_field_type() == MetricType::HISTOGRAM && name.ends_with("_seconds") {
                let buckets = family.get_metric()[0].get_histogram().get_bucket();
                let bounds: Vec<f64> = buckets.iter().map(|b| b.upper_bound()).collect();
                assert!(
                    bounds.first().is_some_and(|b| *b <= 0.0005),
                    "{name}: {bounds:?}"
                );
                assert!(
                    bounds.last().is_some_and(|b| *b >= 1.0),
                    "{name}: {bounds:?}"
                );
            }
        }
    }

    #[test]
    fn stage_and_outcome_series_exist_before_any_request() {
        let text = Metrics::new().render(&Gauges::default());
        for stage in Stage::ALL {
            let series = format!(
                "lore_stage_duration_seconds_count{{stage=\"{}\"}} 0",
                stage.name()
            );
            assert!(text.contains(&series), "{series} missing:\n{text}");
        }
        assert!(text.contains(
            "lore_classify_outcomes_total{outcome=\"new_instance\",source=\"classify\"} 0"
        ));
    }

    #[test]
    fn outcomes_follow_the_novelty_flags() {
        assert_eq!(Outcome::of(false, false), Outcome::Known);
        assert_eq!(Outcome::of(false, true), Outcome::NewInstance);
        assert_eq!(Outcome::of(true, true), Outcome::Unknown);
        assert_eq!(Outcome::of(true, false), Outcome::Unknown);
    }
}
