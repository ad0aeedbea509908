//! Offline protocols for the two session algorithms, run on cached features without a server: teaching
//! ([`teach`]: how many views a session needs and what it reaches) and observation ([`observe`]: how
//! accuracy grows with fused views, and where the stopping rule stops). They compare policies quickly;
//! the figures that describe the service come from `lore-lab eval --robot` through the running server.
//! `lore-lab eval DATASET --sessions teach,observe` runs them ([`run`]).

pub mod observe;
pub mod teach;

use std::fmt::Write as _;

use anyhow::Context;
use serde::Serialize;

use super::cache::{FeatureCache, Preprocess};
use super::dataset::{self, Subset, View};
use super::protocols::{vectors, Modality};
use super::{output, EvalArgs, Extractor};
use lore::observe::Viewpoint;
use lore::teach::TeachPolicy;

/// A session protocol `lore-lab eval --sessions` can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SessionProtocol {
    /// Teaching sessions against teaching every view ([`teach::eth80_teach_protocol`]).
    Teach,
    /// Observation sessions: view policies, calibration, stopping ([`observe::run_protocol`]); needs ETH-80's
    /// viewpoint file names.
    Observe,
}

/// One teacher's outcome in the teaching protocol.
#[derive(Debug, Clone, Serialize)]
pub struct TeacherRow {
    pub teacher: String,
    pub outcome: teach::ProtocolOutcome,
}

#[derive(Debug, Clone, Serialize)]
pub struct SessionsReport {
    pub dataset: String,
    pub model: String,
    pub modality: String,
    pub runs: usize,
    pub teach: Vec<TeacherRow>,
    pub observe: Option<observe::ProtocolReport>,
    /// Protocols that did not apply, with why.
    pub skipped: Vec<String>,
}

/// Runs the session protocols `args.sessions` names and publishes the report like `lore-lab eval` does.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let report = evaluate(args)?;
    let json = serde_json::to_string_pretty(&report)?;
    output::publish(&args.out, &report.markdown(), &json, args.json, |_| {
        Ok(Vec::new())
    })
}

pub fn evaluate(args: &EvalArgs) -> anyhow::Result<SessionsReport> {
    let views = dataset::scan(
        &args.dataset,
        Subset {
            categories: args.max_categories,
            instances: args.max_instances,
        },
    )?;
    let mut config = lore::config::Config::with_data_dir(&args.cache_dir);
    config.model_dir = args.model_dir.clone();
    config.learner_config = args.learner_config.clone();
    let manifest = lore_features::ModelManifest::from_json(
        &std::fs::read_to_string(config.model_dir.join(&config.model_manifest))
            .context("feature model manifest missing: run `lore setup-model`")?,
    )?;
    let mut cache = FeatureCache::open(&args.cache_dir, &manifest.id)?;
    let pre = args.preprocess.first().copied().unwrap_or(Preprocess::Full);
    let mut extractor = Extractor::new(&config, &mut cache, args.extract_workers, true);
    let (features, _) = extractor.features(&views, pre)?;
    extractor.finish();
    // The service's own vectors: RGB and normals fused where every view has depth.
    let modality = match args.modalities.first() {
        Some(&m) => m,
        None if views.iter().all(|v| v.depth.is_some()) => Modality::Average,
        None => Modality::Rgb,
    };
    let vectors = vectors(&features, modality)?;
    let soinn = config.soinn_config()?;
    let seeds: Vec<u64> = (0..args.runs.max(1)).map(|r| args.seed + r).collect();
    let mut report = SessionsReport {
        dataset: args.dataset.display().to_string(),
        model: manifest.id.clone(),
        modality: modality.name().to_string(),
        runs: seeds.len(),
        teach: Vec::new(),
        observe: None,
        skipped: Vec::new(),
    };
    let wanted = |p: SessionProtocol| args.sessions.contains(&p);
    if wanted(SessionProtocol::Teach) {
        let labels: Vec<(String, String)> = views
            .iter()
            .map(|v| (v.category.clone(), v.instance.clone()))
            .collect();
        let data = teach::LabelledViews {
            dim: vectors.dim,
            features: &vectors.data,
            labels: &labels,
        };
        let cfg = teach::TeachProtocolConfig {
            seeds: seeds.clone(),
            soinn: soinn.clone(),
            ..teach::TeachProtocolConfig::default()
        };
        for (name, teacher) in [
            ("every view", teach::Teacher::AllViews),
            (
                "session (default policy)",
                teach::Teacher::Session(TeachPolicy::default()),
            ),
            (
                "session (stop on captured views)",
                teach::Teacher::Session(TeachPolicy::paper()),
            ),
        ] {
            eprintln!("teaching protocol: {name}");
            let outcome = teach::eth80_teach_protocol(data, &teacher, &cfg)?;
            report.teach.push(TeacherRow {
                teacher: name.to_string(),
                outcome,
            });
        }
    }
    if wanted(SessionProtocol::Observe) {
        match observation_rows(&views) {
            Some(rows) => {
                eprintln!("observation protocol");
                let cfg = observe::ObserveProtocolConfig {
                    seeds,
                    soinn,
                    ..observe::ObserveProtocolConfig::default()
                };
                report.observe = Some(observe::run_protocol(
                    &vectors.data,
                    &rows,
                    vectors.dim,
                    &cfg,
                )?);
            }
            None => report.skipped.push(
                "observe: the file names carry no ETH-80 viewpoint (`<instance>-<elevation>-<azimuth>`)"
                    .into(),
            ),
        }
    }
    Ok(report)
}

/// Rows with their camera direction, when every file name carries one.
fn observation_rows(views: &[View]) -> Option<Vec<observe::ViewRow>> {
    views
        .iter()
        .map(|v| {
            let file = v.rgb.file_name()?.to_string_lossy();
            Some(observe::ViewRow {
                category: v.category.clone(),
                instance: v.instance.clone(),
                viewpoint: Viewpoint::from_eth80_file(&file)?,
            })
        })
        .collect()
}

impl SessionsReport {
    pub fn markdown(&self) -> String {
        let mut md = String::new();
        let _ = writeln!(
            md,
            "# Session protocols on {}\n\nOffline, in-process, on cached {} features ({}), {} runs; one random \
             instance per category held out per run. These compare policies; the service's figures come from \
             `lore-lab eval --robot`.\n",
            self.dataset, self.model, self.modality, self.runs
        );
        if !self.teach.is_empty() {
            md.push_str(
                "## Teaching\n\n| teacher | accuracy | stored views | captured views | interference | ms per session |\n|---|---|---|---|---|---|\n",
            );
            for row in &self.teach {
                let o = &row.outcome;
                let _ = writeln!(
                    md,
                    "| {} | {:.2} ± {:.2} % | {:.1} % | {:.1} % | {:.3} | {:.1} |",
                    row.teacher,
                    100.0 * o.accuracy_mean,
                    100.0 * o.accuracy_std,
                    100.0 * o.stored_fraction,
                    100.0 * o.captured_fraction,
                    o.interference,
                    o.session_ms
                );
            }
            md.push('\n');
        }
        if let Some(o) = &self.observe {
            md.push_str(&observation_markdown(o));
        }
        for s in &self.skipped {
            let _ = writeln!(md, "Skipped: {s}");
        }
        md
    }
}

/// The observation protocol's tables: fused accuracy by view policy and views, and the stopping rules.
pub fn observation_markdown(o: &observe::ProtocolReport) -> String {
    let mut md = String::new();
    let _ = writeln!(
            md,
            "## Observation\n\n{} sessions per policy; {:.1} % of held-out views unknown; fusing every view: \
             {:.2} %.\n",
            o.sessions_per_policy,
            100.0 * o.unknown_rate,
            100.0 * o.all_views_accuracy
        );
    if let Some(first) = o.policies.first() {
        md.push_str("| view policy |");
        for (views, _) in &first.accuracy {
            let _ = write!(md, " {views} views |");
        }
        md.push_str("\n|---|");
        md.push_str(&"---|".repeat(first.accuracy.len()));
        md.push('\n');
        for p in &o.policies {
            let _ = write!(md, "| {:?} |", p.policy);
            for (_, a) in &p.accuracy {
                let _ = write!(md, " {:.2} % |", 100.0 * a);
            }
            md.push('\n');
        }
    }
    for w in &o.unknown_weights {
        let row: Vec<String> = w
            .accuracy
            .iter()
            .map(|(k, a)| format!("{k} views {:.2} %", 100.0 * a))
            .collect();
        let _ = writeln!(
            md,
            "\nUnknown views weighted {}: {}.",
            w.unknown_weight,
            row.join(", ")
        );
    }
    md.push_str(
        "\n| stopping rule | mean views | accuracy | at the view limit |\n|---|---|---|---|\n",
    );
    for s in &o.stopping {
        let _ = writeln!(
            md,
            "| {:?}, confidence {} / entropy {} / {} views | {:.2} | {:.2} % | {:.1} % |",
            s.policy.step_rule,
            s.policy.confidence_threshold,
            s.policy.entropy_threshold,
            s.policy.max_views,
            s.mean_views,
            100.0 * s.accuracy,
            100.0 * s.hit_max_views
        );
    }
    md.push('\n');
    md
}
