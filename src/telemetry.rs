//! The process's Prometheus registry. The engine reports what it does (model in use, unknown queue, evictions)
//! and the front-ends report requests into it; only the front-ends know the wire, so request figures arrive
//! here already labelled with plain strings, and `/metrics` renders it.

use std::sync::OnceLock;
use std::time::Duration;

use prometheus::{
    Encoder, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge, IntGaugeVec, Opts,
    Registry, TextEncoder,
};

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
}

const LATENCY_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28, 2.56, 5.12,
];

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
        ] {
            registry
                .register(collector)
                .expect("each metric is registered once");
        }
        Self {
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
        }
    }

    /// `reason`: `missing_key`, `malformed`, `unknown_key`, `unknown_client`, `forbidden`, `rate_limited`.
    pub fn count_auth_refusal(&self, reason: &str) {
        self.auth_refusals.with_label_values(&[reason]).inc();
    }

    pub fn count_rate_limited(&self, role: &str) {
        self.rate_limited.with_label_values(&[role]).inc();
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
