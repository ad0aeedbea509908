//! `lore-lab eval`: how accurate lore is next to what one could do otherwise on the same features, and
//! what each option costs.
//!
//! A dataset folder is scanned ([`dataset`]), every view's RGB and surface-normals feature vectors
//! are extracted once with the service's model and preprocessing and cached on disk ([`cache`]),
//! and the protocols of the RGB-D Object Dataset literature ([`protocols`]) run lore's LB-SOINN and
//! the reference learners of [`crate::baselines`] on identical splits and teaching orders. The
//! result is a Markdown report or JSON ([`report`]) and SVG plots ([`plot`]).
//!
//! `--robot` measures the running service instead, through HTTP as robots use it ([`robot`]).

pub mod cache;
pub mod calibration;
pub mod dataset;
pub mod feature_rows;
mod output;
pub mod plot;
pub mod protocols;
pub mod report;
pub mod robot;
pub mod sessions;
pub mod split;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;

pub use cache::{FeatureCache, Preprocess, ViewFeatures};
pub use dataset::{scan, Subset, View};
pub use protocols::{LearnerKind, LearnerParams, Modality, Protocol};
pub use report::Report;

/// Arguments of `lore-lab eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Dataset folder: `<root>/<category>/<instance>/<view files>`.
    pub dataset: PathBuf,

    /// Directory with the feature model and its manifest.
    #[arg(long, env = "LORE_MODEL_DIR", default_value = "./models")]
    pub model_dir: PathBuf,

    /// Where extracted feature vectors are cached.
    #[arg(long, default_value = "./lore-cache")]
    pub cache_dir: PathBuf,

    /// Preprocessing before the CNN (several: comma-separated, each evaluated).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "full")]
    pub preprocess: Vec<Preprocess>,

    /// Protocols, `<split>[-ss][-<n>it]` with split loo, percent, lso or incremental; those
    /// that do not apply to the dataset are skipped. Default: all of Part & Lemon's (2017) section IV.
    #[arg(long, value_delimiter = ',')]
    pub protocols: Vec<Protocol>,

    /// Modalities; those needing depth are skipped when views lack it. Default: all.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub modalities: Vec<Modality>,

    /// Learners. Default: all.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub learners: Vec<LearnerKind>,

    /// Runs (seeds) per protocol.
    #[arg(long, default_value_t = 10)]
    pub runs: u64,

    /// First seed; run r uses seed + r.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,

    /// `-ss` protocols keep every n-th view of each instance and sequence.
    #[arg(long, default_value_t = 5)]
    pub subsample: usize,

    /// Use only the first n categories (alphabetically), for quick runs.
    #[arg(long)]
    pub max_categories: Option<usize>,

    /// Use only the first n instances of each category, for quick runs.
    #[arg(long)]
    pub max_instances: Option<usize>,

    /// Neighbours voting in the LB-SOINN's classification (the service's default top-k).
    #[arg(long, default_value_t = lore::engine::answer::DEFAULT_TOP_K)]
    pub soinn_k: usize,

    /// Optional TOML file with LB-SOINN parameters (as the service's `--learner-config`).
    #[arg(long, env = "LORE_LEARNER_CONFIG")]
    pub learner_config: Option<PathBuf>,

    /// Shrinkage of streaming LDA's covariance.
    #[arg(long, default_value_t = 1e-4)]
    pub slda_shrinkage: f64,

    /// Threads preparing images during feature extraction.
    #[arg(long, default_value_t = 2)]
    pub extract_workers: usize,

    /// Threads running learner runs in parallel, 0 for one per core. Each run is timed on its own
    /// thread; results do not depend on the number of threads.
    #[arg(long, default_value_t = 0)]
    pub jobs: usize,

    /// Print JSON instead of Markdown on stdout.
    #[arg(long)]
    pub json: bool,

    /// Folder for the SVG plots and copies of the report (`report.md`, `report.json`).
    #[arg(long, default_value = "./lore-eval")]
    pub out: PathBuf,

    /// Robot mode: measure a real server over HTTP, as robots and tutors use it (teaching sessions,
    /// classification, observation), instead of the in-process learners. Starts a fresh
    /// `lore serve` for every network unless `--server` is given. A few runs (`--runs 3`) are
    /// usually enough: each one teaches and tests real servers.
    #[arg(long)]
    pub robot: bool,

    /// Robot mode: use this running server (e.g. http://127.0.0.1:8080) instead of starting fresh
    /// ones. It holds one network, so only the protocols on the teaching network run, for one seed.
    #[arg(long, requires = "robot")]
    pub server: Option<String>,

    /// Robot mode: protocols (teach, instances, observe, loco, calibration). Default: all that apply
    /// to the dataset.
    #[arg(long, value_enum, value_delimiter = ',', requires = "robot")]
    pub robot_protocols: Vec<robot::RobotProtocol>,

    /// Robot mode: client threads posting test views for classification at once (teaching and
    /// observation sessions are always sequential).
    #[arg(long, default_value_t = 2)]
    pub robot_clients: usize,

    /// Robot mode: post crops without their masks (RGB, and depth where there is), as a robot without a
    /// segmentation would; ETH-80's masks are only roughly aligned with its images.
    #[arg(long, requires = "robot")]
    pub robot_no_masks: bool,

    /// Session mode: run the offline protocols of the session algorithms (teach, observe) on cached
    /// features instead of the learner protocols.
    #[arg(long, value_enum, value_delimiter = ',', conflicts_with = "robot")]
    pub sessions: Vec<sessions::SessionProtocol>,
}

impl EvalArgs {
    /// Defaults for `dataset`, as the command line would give them.
    pub fn new(dataset: impl Into<PathBuf>) -> Self {
        #[derive(clap::Parser)]
        struct Wrapper {
            #[command(flatten)]
            args: EvalArgs,
        }
        let mut args = <Wrapper as clap::Parser>::parse_from(["lore", "."]).args;
        args.dataset = dataset.into();
        args
    }
}

/// Runs the evaluation and prints the report; see [`evaluate`]. `client` reaches the servers of `--robot`.
pub fn run(args: &EvalArgs, client: &lore_client::ClientArgs) -> anyhow::Result<()> {
    if args.robot {
        return robot::run(args, client);
    }
    if !args.sessions.is_empty() {
        return sessions::run(args);
    }
    let report = evaluate(args, true)?;
    let json = serde_json::to_string_pretty(&report)?;
    output::publish(&args.out, &report.markdown(), &json, args.json, |dir| {
        plot::write_all(&report, dir)
    })
}

/// Extracts (or loads) features and runs every applicable protocol; progress goes to stderr when
/// `progress` is set.
pub fn evaluate(args: &EvalArgs, progress: bool) -> anyhow::Result<Report> {
    let started = Instant::now();
    let selection = Subset {
        categories: args.max_categories,
        instances: args.max_instances,
    };
    let views = scan(&args.dataset, selection)?;
    let summary = dataset::summary(&views);
    let mut config = lore::config::Config::with_data_dir(&args.cache_dir);
    config.model_dir = args.model_dir.clone();
    config.learner_config = args.learner_config.clone();
    let manifest_path = config.model_dir.join(&config.model_manifest);
    let manifest_text = std::fs::read_to_string(&manifest_path).with_context(|| {
        format!(
            "feature model manifest {} missing: run `lore setup-model` (in a checkout: `cargo run --release -- setup-model`)",
            manifest_path.display()
        )
    })?;
    let manifest = lore_features::ModelManifest::from_json(&manifest_text)
        .with_context(|| format!("reading {}", manifest_path.display()))?;
    let mut cache = FeatureCache::open(&args.cache_dir, &manifest.id)?;
    let params = LearnerParams {
        soinn: config.soinn_config()?,
        soinn_k: args.soinn_k.max(1),
        slda_shrinkage: args.slda_shrinkage,
    };
    let protocols: Vec<Protocol> = if args.protocols.is_empty() {
        protocols::DEFAULT_PROTOCOLS
            .iter()
            .map(|p| p.parse().map_err(anyhow::Error::msg))
            .collect::<anyhow::Result<_>>()?
    } else {
        args.protocols.clone()
    };
    let learners: Vec<LearnerKind> = if args.learners.is_empty() {
        LearnerKind::ALL.to_vec()
    } else {
        args.learners.clone()
    };
    let all_depth = views.iter().all(|v| v.depth.is_some());
    let modalities: Vec<Modality> = if args.modalities.is_empty() {
        [
            Modality::Rgb,
            Modality::Depth,
            Modality::Average,
            Modality::Concat,
        ]
        .into_iter()
        .filter(|m| all_depth || !m.needs_depth())
        .collect()
    } else {
        args.modalities.clone()
    };
    if !all_depth {
        if let Some(m) = modalities.iter().find(|m| m.needs_depth()) {
            anyhow::bail!(
                "modality {} needs depth, but {} of {} views have none",
                m.name(),
                views.len() - summary.with_depth,
                views.len()
            );
        }
    }
    let seeds: Vec<u64> = (0..args.runs.max(1)).map(|r| args.seed + r).collect();
    let all: Vec<usize> = (0..views.len()).collect();

    let mut report = Report {
        dataset: args.dataset.display().to_string(),
        summary,
        model: manifest.id.clone(),
        runs: seeds.len(),
        soinn_k: params.soinn_k,
        slda_shrinkage: params.slda_shrinkage,
        extraction: Vec::new(),
        skipped: Vec::new(),
        sections: Vec::new(),
        calibration: Vec::new(),
        seconds: 0.0,
    };
    let mut extractor = Extractor::new(&config, &mut cache, args.extract_workers, progress);
    let mut features_by_pre = Vec::new();
    for &pre in &args.preprocess {
        let (features, stats) = extractor.features(&views, pre)?;
        report.extraction.push(stats);
        let vecs: Vec<(Modality, protocols::Vectors)> = modalities
            .iter()
            .map(|&m| protocols::vectors(&features, m).map(|v| (m, v)))
            .collect::<anyhow::Result<_>>()?;
        features_by_pre.push((pre, vecs));
    }
    extractor.finish();

    // Every run of every protocol, preprocessing, modality and learner is an independent task; all
    // of them share one pool of threads, the longest first.
    struct Planned<'a> {
        preprocess: Preprocess,
        protocol: Protocol,
        held_out_sequence: Option<String>,
        plans: Vec<protocols::Plan>,
        vectors: Vec<(Modality, &'a protocols::Vectors)>,
        calibrate: bool,
    }
    let mut planned = Vec::new();
    for (pre, vecs) in &features_by_pre {
        for &protocol in &protocols {
            let pool = if protocol.subsampled {
                dataset::subsample(&all, &views, args.subsample)
            } else {
                all.clone()
            };
            if let Some(why) = protocols::not_applicable(protocol.split, &views, &pool) {
                let entry = format!("{}: {why}", protocol.name());
                if !report.skipped.contains(&entry) {
                    report.skipped.push(entry);
                }
                continue;
            }
            let plans = seeds
                .iter()
                .map(|&s| protocols::plan(protocol, &views, &all, args.subsample, s))
                .collect::<anyhow::Result<Vec<_>>>()?;
            planned.push(Planned {
                preprocess: *pre,
                protocol,
                held_out_sequence: (protocol.split == protocols::SplitKind::Lso)
                    .then(|| protocols::held_out_sequence(&views, &pool))
                    .flatten(),
                plans,
                vectors: vecs.iter().map(|(m, v)| (*m, v)).collect(),
                // The reliability diagram of `loo` only: its repeated and subsampled variants would
                // cost as much again and test the same networks.
                calibrate: protocol.split == protocols::SplitKind::Loo
                    && !protocol.subsampled
                    && protocol.passes == 1
                    && learners.contains(&LearnerKind::LbSoinn),
            });
        }
    }
    let mut tasks = Vec::new();
    for p in &planned {
        tasks.extend(protocols::protocol_tasks(
            &p.plans,
            &seeds,
            &p.vectors,
            &learners,
            p.calibrate,
        ));
        if p.calibrate {
            for &(_, vectors) in &p.vectors {
                for (plan, &seed) in p.plans.iter().zip(&seeds) {
                    tasks.push(protocols::Task {
                        job: protocols::Job::Temperature,
                        plan,
                        vectors,
                        seed,
                        calibrate: false,
                    });
                }
            }
        }
    }
    let jobs = match args.jobs {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    let t = Instant::now();
    let total = tasks.len();
    let tenth = total.div_ceil(10).max(1);
    let report_progress = |done: usize| {
        if progress && (done % tenth == 0 || done == total) {
            eprintln!(
                "{done}/{total} learner runs in {:.1} s",
                t.elapsed().as_secs_f64()
            );
        }
    };
    if progress {
        eprintln!("{total} learner runs on {jobs} threads");
    }
    let mut outcomes =
        protocols::run_tasks(&tasks, &views, &params, jobs, &report_progress)?.into_iter();
    drop(tasks);
    for p in planned {
        let modalities: Vec<Modality> = p.vectors.iter().map(|v| v.0).collect();
        let n_runs = modalities.len() * learners.len() * seeds.len();
        let mut seconds = 0.0;
        let mut runs = Vec::with_capacity(n_runs);
        for (outcome, s) in outcomes.by_ref().take(n_runs) {
            seconds += s;
            if let protocols::Outcome::Run(r) = outcome {
                runs.push(r);
            }
        }
        let cells = protocols::collect_cells(p.protocol, &modalities, &learners, seeds.len(), runs);
        if p.calibrate {
            for (mi, &m) in modalities.iter().enumerate() {
                let mut fits = Vec::new();
                for (outcome, s) in outcomes.by_ref().take(seeds.len()) {
                    seconds += s;
                    if let protocols::Outcome::Temperature(f) = outcome {
                        fits.push(f);
                    }
                }
                let li = learners
                    .iter()
                    .position(|&l| l == LearnerKind::LbSoinn)
                    .unwrap_or(0);
                let cell = &cells[mi * learners.len() + li];
                report.calibration.push(calibration::calibrate(
                    p.preprocess,
                    p.protocol.name(),
                    m,
                    cell.runs
                        .iter()
                        .zip(&fits)
                        .map(|(r, f)| (r.distances.as_slice(), f.as_slice())),
                ));
            }
        }
        if progress {
            eprintln!(
                "{} / {}: {} runs, {:.1} s of thread time",
                p.preprocess.name(),
                p.protocol.name(),
                seeds.len(),
                seconds
            );
        }
        report.sections.push(report::Section {
            preprocess: p.preprocess,
            protocol: p.protocol,
            held_out_sequence: p.held_out_sequence,
            seconds,
            cells,
        });
    }
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Features of a dataset's views from the cache, loading the model only when something is missing.
pub struct Extractor<'a> {
    config: &'a lore::config::Config,
    cache: &'a mut FeatureCache,
    perceiver: Option<lore::engine::Perceiver>,
    workers: usize,
    progress: bool,
}

impl<'a> Extractor<'a> {
    pub fn new(
        config: &'a lore::config::Config,
        cache: &'a mut FeatureCache,
        workers: usize,
        progress: bool,
    ) -> Self {
        Self {
            config,
            cache,
            perceiver: None,
            workers,
            progress,
        }
    }

    pub fn features(
        &mut self,
        views: &[View],
        pre: Preprocess,
    ) -> anyhow::Result<(Vec<ViewFeatures>, cache::ExtractionStats)> {
        let (features, stats) = match cache::features_for(views, pre, self.cache, None, 1, false) {
            Ok(r) => r,
            Err(_) => {
                if self.perceiver.is_none() {
                    let service = lore::engine::start_features(self.config)?;
                    self.perceiver = Some(lore::engine::Perceiver::new(
                        service,
                        self.config.fusion,
                        self.config.seed,
                        lore::engine::limits(self.config),
                    )?);
                }
                cache::features_for(
                    views,
                    pre,
                    self.cache,
                    self.perceiver.as_ref(),
                    self.workers,
                    self.progress,
                )?
            }
        };
        if self.progress {
            eprintln!(
                "{} views ({} cached, {} extracted in {:.1} s), preprocessing {}",
                stats.views,
                stats.from_cache,
                stats.extracted,
                stats.seconds,
                pre.name()
            );
        }
        Ok((features, stats))
    }

    /// Stops the feature model's thread, if it was started.
    pub fn finish(self) {
        if let Some(p) = self.perceiver {
            p.features.shutdown();
        }
    }
}
