//! `lore-lab bench`: the classify path measured against its floor, the bare feature model, in one run.
//!
//! The bare model is timed in this process (before and after the server phases, pooled), then a real
//! `lore serve` of the same build is started on an empty store and loopback ports, taught a few
//! views of each instance, and driven as robots drive it: one crop per request, over HTTP multipart and
//! gRPC, alone, four at once, and while a tutor teaches through sessions flat out; RGB-D crops and the
//! same crops without depth. Every goal is printed as a ratio to the bare model of the same run, so the
//! figures compare like with like on whatever machine runs it.

pub mod bare;
pub mod fleet;
pub mod frames;
pub mod load;
pub mod report;
pub mod stats;
pub mod watch;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

use crate::eval::dataset::{self, Subset};
use load::{Example, GrpcRobot, HttpRobot};
use lore_client::launcher::{Launcher, Server};
use lore_client::{Client, ClientArgs};
use lore_features::RuntimeOptions;
use lore_vision::{ImageInput, PrepareOptions};
use report::{BenchReport, Machine, Phase, ServerStages};
use stats::{median, Percentiles};

/// Views of each instance taught before the classify phases.
const TAUGHT_PER_INSTANCE: usize = 3;
/// Classify requests before timing starts (connections, allocator, runtime caches).
const WARM_UP_REQUESTS: usize = 20;

#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// RGB-D crops in `<category>/<instance>/<name>_crop.png` (+ `_depthcrop.png`, `_maskcrop.png`), e.g.
    /// the Washington RGB-D Object Dataset.
    #[arg(
        long,
        env = "LORE_BENCH_DATASET",
        default_value = "../shared/data/rgbd-washington"
    )]
    pub dataset: PathBuf,
    #[arg(long, env = "LORE_MODEL_DIR", default_value = "./models")]
    pub model_dir: PathBuf,
    /// Intra-op threads, for the bare model and the server alike.
    #[arg(long, env = "LORE_INFERENCE_THREADS", default_value_t = 2)]
    pub inference_threads: usize,
    /// Idle inference threads spin, for the bare model and the server alike.
    #[arg(long, env = "LORE_INFERENCE_SPINNING", default_value_t = true, action = clap::ArgAction::Set)]
    pub inference_spinning: bool,
    /// Timed requests of each single-client phase (and bare-model runs per batch size and round).
    #[arg(long, default_value_t = 300)]
    pub requests: usize,
    /// Objects per frame of the whole-frame phases (query crops pasted into one 640×480 frame).
    #[arg(long, default_value_t = 5)]
    pub frame_objects: usize,
    /// Concurrent clients of the throughput phases.
    #[arg(long, default_value_t = 4)]
    pub clients: usize,
    /// Seconds of each throughput phase.
    #[arg(long, default_value_t = 15.0)]
    pub seconds: f64,
    /// Only the phases whose names contain one of these words (e.g. `grpc`, `teaching`, `rgb`); all by default.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Also write the report as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// The `lore` executable to start as the server (default: this one), e.g. an older build to compare with.
    #[arg(long)]
    pub server_exe: Option<PathBuf>,
    /// Browser consoles watching throughout: event streams (`GET /v1/events`) held open and read, to measure
    /// what watching costs classify. With keys, the command's `--api-key` needs the operator role for the
    /// streams to carry statistics too, as an operator's console does.
    #[arg(long, default_value_t = 0)]
    pub consoles: usize,
    /// More `lore serve` flags for the server under test (repeatable), e.g. `--serve-arg=--max-batch=4`.
    #[arg(long = "serve-arg", allow_hyphen_values = true)]
    pub serve_args: Vec<String>,
    /// Measure a fleet instead of one server: a NATS JetStream server, a writer and replicas on loopback;
    /// replica lag under steady learning, then classify throughput on the writer alone and spread over all.
    #[arg(long, help_heading = "Fleet")]
    pub fleet: bool,
    /// The nats-server executable the fleet replicates through.
    #[arg(long, default_value = "nats-server", help_heading = "Fleet")]
    pub fleet_nats_server: PathBuf,
    /// Replicas beside the writer.
    #[arg(long, default_value_t = 2, help_heading = "Fleet")]
    pub fleet_replicas: usize,
    /// The writer's `--fleet-ack` (`fleet` or `local`).
    #[arg(long, default_value = "fleet", help_heading = "Fleet")]
    pub fleet_ack: String,
    /// Labelled views learnt during the lag phase, `<category>/<instance>/<views>` (e.g. ETH-80).
    #[arg(long, default_value = "../shared/data/eth80", help_heading = "Fleet")]
    pub fleet_learn_dataset: PathBuf,
    /// Learn requests per second of the lag phase, sent on a fixed schedule.
    #[arg(long, default_value_t = 50.0, help_heading = "Fleet")]
    pub fleet_learn_rate: f64,
    /// Seconds of the lag phase.
    #[arg(long, default_value_t = 20.0, help_heading = "Fleet")]
    pub fleet_learn_seconds: f64,
}

/// `client` reaches the servers started: the command's key for a server started with keys, its TLS files
/// for one started with TLS.
pub fn run(args: &BenchArgs, client: &ClientArgs) -> anyhow::Result<()> {
    if args.fleet {
        return fleet::run(args, client);
    }
    let report = measure(args, client)?;
    print!("{}", report.render());
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn measure(args: &BenchArgs, client: &ClientArgs) -> anyhow::Result<BenchReport> {
    let mut machine = Machine::read();
    let (taught, queries) = crops(&args.dataset)?;
    let rgb_queries: Vec<Example> = queries.iter().map(Example::rgb_only).collect();
    eprintln!(
        "{} taught views, {} query crops from {}",
        taught.len(),
        queries.len(),
        args.dataset.display()
    );

    let runtime = RuntimeOptions {
        intra_threads: args.inference_threads,
        spinning: args.inference_spinning,
    };
    let mut bare = bare::Bare::load(&args.model_dir, runtime, network_inputs(&queries)?)?;
    eprintln!("bare model, first round");
    let mut rounds = vec![bare.measure(args.requests)?];

    let mut serve_args = vec![format!("--inference-threads={}", args.inference_threads)];
    // Another build may predate the flag; it then runs with the runtime's default (spinning).
    if args.server_exe.is_none() {
        serve_args.push(format!("--inference-spinning={}", args.inference_spinning));
    }
    serve_args.extend(args.serve_args.iter().cloned());
    let mut launcher = Launcher::of_this_build(&args.model_dir, client)?;
    if let Some(exe) = &args.server_exe {
        launcher.exe = exe.clone();
    }
    let server = Server::spawn_with(&launcher, 1, &serve_args)?;
    let grpc = server
        .grpc_url()
        .context("the server did not log its gRPC address")?;
    // Every client sends the command's `--api-key`, for a server started with keys
    // (`--serve-arg=--api-keys=FILE`; the key needs the tutor role): beside a run without keys, it shows what
    // authentication costs.
    load::teach_examples(server.client(), &taught)?;
    let consoles = match args.consoles {
        0 => None,
        n => Some(watch::Watchers::start(server.client(), n)?),
    };

    let http = HttpRobot::new(server.client())?;
    let mut grpc_robot = GrpcRobot::new(&grpc, client)?;
    for crop in queries.iter().cycle().take(WARM_UP_REQUESTS) {
        http.classify(crop)?;
        grpc_robot.classify(crop)?;
    }

    let wanted =
        |name: &str| args.only.is_empty() || args.only.iter().any(|w| name.contains(w.as_str()));
    let mut phases = Vec::new();
    let mut stages = Vec::new();
    if wanted("http rgbd 1 client") {
        eprintln!("http rgbd 1 client");
        phases.push(sequential("http rgbd 1 client", args.requests, |i| {
            let (took, s) = http.classify(&queries[i % queries.len()])?;
            stages.push(s);
            Ok(took)
        })?);
    }
    if wanted("grpc rgbd 1 client") {
        eprintln!("grpc rgbd 1 client");
        phases.push(sequential("grpc rgbd 1 client", args.requests, |i| {
            grpc_robot.classify(&queries[i % queries.len()])
        })?);
    }
    let frame_phases = [
        format!("http rgbd frame {} objects", args.frame_objects),
        format!("grpc rgbd frame {} objects", args.frame_objects),
    ];
    if frame_phases.iter().any(|p| wanted(p)) {
        let loads = frames::frames(&queries, args.frame_objects, 40)?;
        for frame in loads.iter().take(WARM_UP_REQUESTS / 4) {
            frames::classify_http(&http, frame)?;
            frames::classify_grpc(&mut grpc_robot, frame)?;
        }
        if wanted(&frame_phases[0]) {
            eprintln!("{}", frame_phases[0]);
            phases.push(sequential(&frame_phases[0], args.requests, |i| {
                frames::classify_http(&http, &loads[i % loads.len()])
            })?);
        }
        if wanted(&frame_phases[1]) {
            eprintln!("{}", frame_phases[1]);
            phases.push(sequential(&frame_phases[1], args.requests, |i| {
                frames::classify_grpc(&mut grpc_robot, &loads[i % loads.len()])
            })?);
        }
    }
    if wanted("http rgb 1 client") {
        eprintln!("http rgb 1 client");
        phases.push(sequential("http rgb 1 client", args.requests, |i| {
            Ok(http.classify(&rgb_queries[i % rgb_queries.len()])?.0)
        })?);
    }
    if wanted("grpc rgb 1 client") {
        eprintln!("grpc rgb 1 client");
        phases.push(sequential("grpc rgb 1 client", args.requests, |i| {
            grpc_robot.classify(&rgb_queries[i % rgb_queries.len()])
        })?);
    }
    for (name, set) in [("http rgbd", &queries), ("http rgb", &rgb_queries)] {
        let name = format!("{name} {} clients", args.clients);
        if !wanted(&name) {
            continue;
        }
        eprintln!("{name}");
        let (latencies, elapsed) =
            load::concurrent(server.client(), set, args.clients, args.seconds)?;
        phases.push(Phase {
            name,
            latency: Percentiles::of(&latencies).context("no requests")?,
            frames_per_s: latencies.len() as f64 / elapsed.as_secs_f64(),
        });
    }
    if wanted("http rgbd while teaching") {
        eprintln!("http rgbd while teaching");
        phases.push(while_teaching(
            server.client(),
            &http,
            &queries,
            args.requests,
        )?);
    }
    drop(grpc_robot);
    if let Some(consoles) = &consoles {
        consoles.stop();
    }
    server.stop()?;
    let console_events = match consoles {
        Some(consoles) => consoles.finish()?,
        None => 0,
    };

    eprintln!("bare model, second round");
    rounds.push(bare.measure(args.requests)?);
    machine.load_after = report::load_average();
    let pick = |f: fn(&load::Stages) -> f64| median(&mut stages.iter().map(f).collect::<Vec<_>>());
    let stages = ServerStages {
        decode_ms: pick(|s| s.decode_ms),
        preprocess_ms: pick(|s| s.preprocess_ms),
        features_ms: pick(|s| s.features_ms),
        search_ms: pick(|s| s.search_ms),
        total_ms: pick(|s| s.total_ms),
    };
    let mut report = BenchReport {
        machine,
        clients: args.clients,
        consoles: args.consoles,
        console_events,
        frame_objects: args.frame_objects,
        taught_views: taught.len(),
        query_crops: queries.len(),
        bare: bare::BareModel::pooled(&rounds, runtime)?,
        phases,
        stages,
        goals: Vec::new(),
    };
    report.evaluate_goals();
    Ok(report)
}

/// `n` requests one after another, the way one robot sends them.
fn sequential(
    name: &str,
    n: usize,
    mut request: impl FnMut(usize) -> anyhow::Result<Duration>,
) -> anyhow::Result<Phase> {
    let started = Instant::now();
    let latencies = (0..n)
        .map(&mut request)
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(Phase {
        name: name.into(),
        latency: Percentiles::of(&latencies).context("no requests")?,
        frames_per_s: n as f64 / started.elapsed().as_secs_f64(),
    })
}

/// One robot classifying while a tutor teaches objects through sessions as fast as the server answers.
fn while_teaching(
    client: &Client,
    http: &HttpRobot,
    queries: &[Example],
    n: usize,
) -> anyhow::Result<Phase> {
    let mut objects: Vec<Vec<Example>> = Vec::new();
    for crop in queries {
        match objects.last_mut() {
            Some(views)
                if views[0].instance == crop.instance && views[0].category == crop.category =>
            {
                views.push(crop.clone())
            }
            _ => objects.push(vec![crop.clone()]),
        }
    }
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let tutor = scope.spawn(|| load::tutor(client, &objects, &stop));
        // The tutor's first session must be under way before timing starts.
        std::thread::sleep(Duration::from_millis(200));
        let phase = sequential("http rgbd while teaching", n, |i| {
            Ok(http.classify(&queries[(i * 5) % queries.len()])?.0)
        });
        stop.store(true, Ordering::Relaxed);
        let offered = tutor
            .join()
            .unwrap_or_else(|_| bail!("the tutor panicked"))?;
        eprintln!("  the tutor offered {offered} views meanwhile");
        anyhow::ensure!(offered > 0, "the tutor taught nothing during the phase");
        phase
    })
}

/// The crops under `root`, split into the taught views (the first few of each instance) and the queries.
fn crops(root: &Path) -> anyhow::Result<(Vec<Example>, Vec<Example>)> {
    if !root.is_dir() {
        bail!(
            "no RGB-D dataset at {} (give --dataset or LORE_BENCH_DATASET)",
            root.display()
        );
    }
    let views = dataset::scan(root, Subset::default())?;
    let (mut taught, mut queries) = (Vec::new(), Vec::new());
    let mut per_instance = std::collections::BTreeMap::<(String, String), usize>::new();
    for view in views.iter().filter(|v| v.depth.is_some()) {
        let crop = Example {
            category: view.category.clone(),
            instance: view.instance.clone(),
            crop: lore_client::Crop::read(&view.rgb, view.depth.as_deref(), view.mask.as_deref())?,
        };
        let seen = per_instance
            .entry((view.category.clone(), view.instance.clone()))
            .or_default();
        *seen += 1;
        if *seen <= TAUGHT_PER_INSTANCE {
            taught.push(crop);
        } else {
            queries.push(crop);
        }
    }
    if queries.is_empty() {
        bail!(
            "{} has no RGB-D crops beyond the {TAUGHT_PER_INSTANCE} taught per instance",
            root.display()
        );
    }
    Ok((taught, queries))
}

/// Network inputs (RGB and normals images) prepared from the first queries, for the bare model.
fn network_inputs(queries: &[Example]) -> anyhow::Result<Vec<image::RgbImage>> {
    let options = PrepareOptions::default();
    let mut inputs = Vec::new();
    for crop in queries.iter().take(16).map(|e| &e.crop) {
        let image = |b: &Vec<u8>| ImageInput::Encoded(b.clone().into());
        let decoded = lore_vision::decode_crop(
            &image(&crop.rgb),
            crop.depth.as_ref().map(image).as_ref(),
            crop.mask.as_ref().map(image).as_ref(),
            &options.limits,
        )?;
        let prepared = lore_vision::prepare(&decoded, &options)?;
        inputs.push(prepared.rgb);
        inputs.extend(prepared.normals);
    }
    Ok(inputs)
}
