//! What `lore-lab bench` found: the bare model, each phase through the server, and every goal as a ratio to
//! the bare model measured in the same run.

use std::fmt::Write;

use serde::Serialize;

use super::bare::BareModel;
use super::stats::Percentiles;

/// Where the run happened, so figures from different machines are not compared by mistake.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub cpu: String,
    pub cores: usize,
    /// One-minute load average before and after the run: a busy machine shows here.
    pub load_before: f64,
    pub load_after: f64,
}

impl Machine {
    /// The report's first line: which machine, and how busy it was.
    pub fn summary(&self) -> String {
        format!(
            "machine: {} ({} cores), load average {:.2} before, {:.2} after",
            self.cpu, self.cores, self.load_before, self.load_after
        )
    }

    pub fn read() -> Self {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|m| m.trim().to_string())
            })
            .unwrap_or_else(|| std::env::consts::ARCH.to_string());
        Self {
            cpu,
            cores: std::thread::available_parallelism().map_or(1, usize::from),
            load_before: load_average(),
            load_after: 0.0,
        }
    }
}

pub fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0.0)
}

/// One phase of requests through the running server.
#[derive(Debug, Clone, Serialize)]
pub struct Phase {
    pub name: String,
    pub latency: Percentiles,
    pub frames_per_s: f64,
}

/// Medians of the stage times the server reported in its answers (single HTTP client, RGB-D).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct ServerStages {
    pub decode_ms: f64,
    pub preprocess_ms: f64,
    pub features_ms: f64,
    pub search_ms: f64,
    pub total_ms: f64,
}

/// A goal: `value` compared with `limit` (`at_most` or at least).
#[derive(Debug, Clone, Serialize)]
pub struct Goal {
    pub name: String,
    pub value: f64,
    pub limit: f64,
    pub at_most: bool,
    pub met: bool,
}

impl Goal {
    pub fn at_most(name: &str, value: f64, limit: f64) -> Self {
        Self {
            name: name.into(),
            value,
            limit,
            at_most: true,
            met: value <= limit,
        }
    }

    pub fn at_least(name: &str, value: f64, limit: f64) -> Self {
        Self {
            name: name.into(),
            value,
            limit,
            at_most: false,
            met: value >= limit,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub machine: Machine,
    /// Concurrent clients of the throughput phases.
    pub clients: usize,
    /// Consoles watching throughout (event streams held open), and the events they read.
    pub consoles: usize,
    pub console_events: u64,
    /// Objects per frame of the whole-frame phases.
    pub frame_objects: usize,
    pub taught_views: usize,
    pub query_crops: usize,
    pub bare: BareModel,
    pub phases: Vec<Phase>,
    pub stages: ServerStages,
    pub goals: Vec<Goal>,
}

impl BenchReport {
    pub fn phase(&self, name: &str) -> Option<&Phase> {
        self.phases.iter().find(|p| p.name == name)
    }

    /// Every goal of the classify path, from the phases measured.
    pub fn evaluate_goals(&mut self) {
        let bare = &self.bare;
        let (b1, b2) = (bare.batch1.p50_ms, bare.batch2.p50_ms);
        let mut goals = Vec::new();
        let mut single = |phase: &str, floor: f64, what: &str| {
            if let Some(p) = self.phases.iter().find(|p| p.name == phase) {
                goals.push(Goal::at_most(
                    &format!("{phase} p50 / {what}"),
                    p.latency.p50_ms / floor,
                    if phase.starts_with("grpc") { 1.2 } else { 1.25 },
                ));
                if phase.starts_with("http") {
                    goals.push(Goal::at_most(
                        &format!("{phase} p99 / {what}"),
                        p.latency.p99_ms / floor,
                        2.0,
                    ));
                }
            }
        };
        single("http rgbd 1 client", b2, "bare batch-2 p50");
        single("grpc rgbd 1 client", b2, "bare batch-2 p50");
        single("http rgb 1 client", b1, "bare batch-1 p50");
        single("grpc rgb 1 client", b1, "bare batch-1 p50");
        for (kind, floor, what) in [
            (
                "rgbd",
                bare.rgbd_frames_per_s(),
                "bare batch-8 RGB-D frames/s",
            ),
            ("rgb", bare.rgb_frames_per_s(), "bare batch-8 RGB frames/s"),
        ] {
            let phase = format!("http {kind} {} clients", self.clients);
            if let Some(p) = self.phase(&phase) {
                goals.push(Goal::at_least(
                    &format!("{phase} frames/s / {what}"),
                    p.frames_per_s / floor,
                    0.8,
                ));
            }
        }
        // A frame's objects go through the network as one request: the goal is what batching saves a robot
        // over posting its crops one by one.
        for transport in ["http", "grpc"] {
            let frame = format!("{transport} rgbd frame {} objects", self.frame_objects);
            if let (Some(frame), Some(crop)) = (
                self.phase(&frame),
                self.phase(&format!("{transport} rgbd 1 client")),
            ) {
                goals.push(Goal::at_most(
                    &format!("{} p50 / {} p50", frame.name, crop.name),
                    frame.latency.p50_ms / crop.latency.p50_ms,
                    1.6,
                ));
            }
        }
        if let (Some(busy), Some(idle)) = (
            self.phase("http rgbd while teaching"),
            self.phase("http rgbd 1 client"),
        ) {
            goals.push(Goal::at_most(
                "http rgbd while teaching p99 / idle p99",
                busy.latency.p99_ms / idle.latency.p99_ms,
                1.5,
            ));
        }
        self.goals = goals;
    }

    /// The report as a text table.
    pub fn render(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "{}", self.machine.summary());
        let _ = writeln!(
            out,
            "server: {} taught views, {} query crops, {} consoles watching ({} events read)\n",
            self.taught_views, self.query_crops, self.consoles, self.console_events
        );
        let b = &self.bare;
        let _ = writeln!(
            out,
            "bare model (this process, ONNX Runtime, {} intra-op threads, spinning {})",
            b.intra_threads,
            if b.spinning { "on" } else { "off" }
        );
        for (name, p) in [
            ("batch 1", &b.batch1),
            ("batch 2", &b.batch2),
            ("batch 8", &b.batch8),
        ] {
            let _ = writeln!(out, "  {name:<30} {}", latency_line(p));
        }
        let _ = writeln!(
            out,
            "  batch 8 sustains {:.1} RGB-D frames/s, {:.1} RGB frames/s\n",
            b.rgbd_frames_per_s(),
            b.rgb_frames_per_s()
        );
        let _ = writeln!(out, "through the server");
        for p in &self.phases {
            let _ = writeln!(
                out,
                "  {:<30} {}  {:>6.1} frames/s",
                p.name,
                latency_line(&p.latency),
                p.frames_per_s
            );
        }
        let s = &self.stages;
        let _ = writeln!(
            out,
            "  server-side stages (median, http rgbd 1 client): decode {:.2} ms, preprocess {:.2} ms, features {:.2} ms, search {:.3} ms, total {:.2} ms\n",
            s.decode_ms, s.preprocess_ms, s.features_ms, s.search_ms, s.total_ms
        );
        let _ = writeln!(out, "goals");
        for g in &self.goals {
            let _ = writeln!(
                out,
                "  {:<62} {:>6.3}  {} {:<5} {}",
                g.name,
                g.value,
                if g.at_most { "≤" } else { "≥" },
                g.limit,
                if g.met { "met" } else { "MISSED" }
            );
        }
        out
    }
}

fn latency_line(p: &Percentiles) -> String {
    format!(
        "n {:>5}  p50 {:>6.2} ms  p90 {:>6.2} ms  p99 {:>6.2} ms  max {:>7.2} ms",
        p.n, p.p50_ms, p.p90_ms, p.p99_ms, p.max_ms
    )
}
