//! `lore-lab eval --robot`: the service measured the way robots and tutors use it, through a real
//! server over HTTP.
//!
//! Where `lore-lab eval` runs the learners in-process on cached features, this mode starts `lore serve`
//! (or uses a running one) and makes every request a robot or tutor would make: teaching sessions
//! fed one view at a time ([`teach`]), classification of views the server never saw, observation
//! sessions ([`observe`]), and bulk learning where a tutor would bulk-load. Novelty is measured at
//! both levels, new categories ([`loco`]) and new instances ([`instances`]), and the answers'
//! confidences are checked for calibration ([`calibration`]), per fold and pooled over folds
//! ([`pooled`]). Objects learned in one condition are asked in another ([`cross`]), and the same
//! questions are asked again, of a twin server and after a crash ([`stability`]). Every question is
//! asked right after the last acknowledged learn, as a robot asks.

pub mod answer;
pub mod calibration;
pub mod cross;
pub mod http;
pub mod instances;
pub mod loco;
pub mod metrics;
pub mod observe;
pub mod plot;
pub mod pooled;
pub mod report;
pub mod stability;
pub mod teach;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::dataset::{self, Subset, View};
use super::EvalArgs;
use crate::eval::split::{self, Layout, Object};
use answer::AnswerChecks;
use lore_client::launcher::{Launcher, Server};
use lore_client::ClientArgs;
use report::{Aggregates, RobotReport, ServerInfo};

/// The robot protocols, in the order they run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum RobotProtocol {
    /// Teaching sessions fed one view at a time, against learning every view.
    Teach,
    /// Instance-level novelty on the teaching network.
    Instances,
    /// Observation sessions on the teaching network.
    Observe,
    /// Leave one category out: category-level unknowns.
    Loco,
    /// Reliability of the answers' confidences, learning few views per instance.
    Calibration,
    /// Recognition in a condition other than the learned one (camera height, modality, mask,
    /// lighting, background).
    Cross,
    /// The same question asked again, on a twin network and after a crash: are answers stable?
    Stability,
}

impl RobotProtocol {
    pub const ALL: [RobotProtocol; 7] = [
        RobotProtocol::Teach,
        RobotProtocol::Instances,
        RobotProtocol::Observe,
        RobotProtocol::Loco,
        RobotProtocol::Calibration,
        RobotProtocol::Cross,
        RobotProtocol::Stability,
    ];

    pub fn name(self) -> &'static str {
        match self {
            RobotProtocol::Teach => "teach",
            RobotProtocol::Instances => "instances",
            RobotProtocol::Observe => "observe",
            RobotProtocol::Loco => "loco",
            RobotProtocol::Calibration => "calibration",
            RobotProtocol::Cross => "cross",
            RobotProtocol::Stability => "stability",
        }
    }

    /// Whether it tests on the network the teaching sessions built.
    fn on_teaching_network(self) -> bool {
        matches!(
            self,
            RobotProtocol::Teach | RobotProtocol::Instances | RobotProtocol::Observe
        )
    }

    /// Why it cannot run on a dataset of this layout, if it cannot.
    fn not_applicable(self, layout: Layout, objects: &[Object], views: &[View]) -> Option<String> {
        let cats = split::by_category(objects);
        let fewest = cats.values().map(Vec::len).min().unwrap_or(0);
        match self {
            _ if cats.len() < 2 => Some("needs two or more categories".into()),
            RobotProtocol::Loco | RobotProtocol::Calibration if layout == Layout::Turntable => {
                Some(
                    "needs several instances per category (this dataset has one per category)"
                        .into(),
                )
            }
            RobotProtocol::Loco | RobotProtocol::Calibration if fewest < 2 => {
                Some("needs two or more instances in every category".into())
            }
            RobotProtocol::Cross => cross::not_applicable(views, layout),
            _ => None,
        }
    }
}

/// Where networks come from.
pub enum Networks {
    /// A fresh server per network.
    Spawn(Launcher),
    /// One running server, for every network asked for, and how to reach it.
    External(String, ClientArgs),
}

impl Networks {
    pub fn fresh(&self, seed: u64) -> anyhow::Result<Server> {
        match self {
            Networks::Spawn(l) => Server::spawn(l, seed),
            Networks::External(url, client) => Server::external(url, client),
        }
    }
}

/// What every protocol reads.
pub struct Ctx<'a> {
    pub views: &'a [View],
    /// The views as scanned, masks kept even under `--robot-no-masks`: for protocols whose
    /// conditions are the masks themselves (`cross`). Same order as `views`.
    pub scanned: &'a [View],
    pub objects: &'a [Object],
    pub layout: Layout,
    pub clients: usize,
    pub networks: &'a Networks,
}

impl Ctx<'_> {
    /// A fresh network that a tutor has bulk-loaded through `/v1/examples` with each object's views, in
    /// the order given; with the number of views it learned.
    pub fn bulk_loaded(
        &self,
        seed: u64,
        learn: &[(usize, Vec<usize>)],
    ) -> anyhow::Result<(Server, http::Api, usize)> {
        let server = self.networks.fresh(seed)?;
        let api = http::Api::new(server.client());
        let mut learned = 0;
        for (o, views) in learn {
            let object = &self.objects[*o];
            let refs: Vec<&View> = views.iter().map(|&v| &self.views[v]).collect();
            learned += api.learn(&object.category, Some(&object.instance), &refs)?;
        }
        // No waiting: a robot asks right after the tutor's last acknowledged learn, and every answer
        // computed after an acknowledgement already reflects it.
        Ok((server, api, learned))
    }
}

/// Independent random streams per protocol, so adding one protocol does not change another's draws.
pub enum Stream {
    Teach,
    Observe,
    Loco(usize),
    Calibration(usize),
    Cross,
    Stability,
}

pub fn rng(seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(match stream {
        Stream::Teach => 1,
        Stream::Observe => 2,
        Stream::Loco(k) => 0x100 + k as u64,
        Stream::Calibration(v) => 0x200 + v as u64,
        Stream::Cross => 3,
        Stream::Stability => 4,
    });
    r
}

/// How the dataset should be cited in a report, by its folder name.
fn citation(root: &Path) -> Option<String> {
    let name = root.file_name()?.to_string_lossy().to_ascii_lowercase();
    let c = if name.contains("eth80") || name.contains("eth-80") {
        "ETH-80 (Leibe & Schiele, CVPR 2003)"
    } else if name.contains("coil") {
        "COIL-100 (Nene, Nayar & Murase, Columbia University, 1996)"
    } else if name.contains("washington") || name.contains("rgbd") {
        "RGB-D Object Dataset (Lai, Bo, Ren & Fox, ICRA 2011)"
    } else {
        return None;
    };
    Some(c.to_string())
}

/// Runs the robot evaluation and writes the report (stdout, `report.md`, `report.json`, plots).
pub fn run(args: &EvalArgs, client: &ClientArgs) -> anyhow::Result<()> {
    let report = evaluate(args, client)?;
    let json = serde_json::to_string_pretty(&report)?;
    super::output::publish(&args.out, &report.markdown(), &json, args.json, |dir| {
        plot::write_all(&report, dir)
    })
}

/// Runs every selected protocol that applies; progress goes to stderr.
pub fn evaluate(args: &EvalArgs, client: &ClientArgs) -> anyhow::Result<RobotReport> {
    let started = Instant::now();
    let scanned = dataset::scan(
        &args.dataset,
        Subset {
            categories: args.max_categories,
            instances: args.max_instances,
        },
    )?;
    let mut views = scanned.clone();
    if args.robot_no_masks {
        for v in &mut views {
            v.mask = None;
        }
    }
    let objects = split::objects(&views);
    let layout = split::layout(&objects);
    let requested: Vec<RobotProtocol> = if args.robot_protocols.is_empty() {
        RobotProtocol::ALL.to_vec()
    } else {
        let mut p = args.robot_protocols.clone();
        p.sort();
        p.dedup();
        p
    };
    let networks = match &args.server {
        Some(url) => Networks::External(url.clone(), client.clone()),
        None => Networks::Spawn(Launcher::of_this_build(&args.model_dir, client)?),
    };
    let (protocols, skipped) = select(
        &requested,
        layout,
        &objects,
        &scanned,
        args.server.is_some(),
    );
    let mut notes = Vec::new();
    if args.robot_no_masks {
        notes.push("crops were posted without their masks (`--robot-no-masks`)".into());
        if protocols.contains(&RobotProtocol::Cross) {
            notes.push(
                "`cross` posts the dataset's masks where its conditions are with and without masks, whatever `--robot-no-masks` says".into(),
            );
        }
    }
    let mut seeds: Vec<u64> = (0..args.runs.max(1)).map(|r| args.seed + r).collect();
    let mut server_info = ServerInfo {
        spawned: args.server.is_none(),
        url: args.server.clone(),
        classes_before: None,
    };
    if let Some(url) = &args.server {
        if seeds.len() > 1 {
            notes.push(format!(
                "a running server holds one network, so only seed {} ran (of {} asked for)",
                seeds[0],
                seeds.len()
            ));
            seeds.truncate(1);
        }
        let before = http::Api::new(Server::external(url, client)?.client()).class_count()?;
        server_info.classes_before = Some(before);
        if protocols.contains(&RobotProtocol::Teach) {
            notes.push(
                "the all-views reference needs a second, fresh network and was not run on the running server".into(),
            );
        }
        if before > 0 {
            notes.push(format!(
                "the running server already knew {before} classes before teaching; its figures include them"
            ));
        }
    }
    if layout == Layout::Turntable && protocols.iter().any(|p| p.on_teaching_network()) {
        notes.push(format!(
            "{} of {} objects are held out of each teaching run (never taught) for the novelty and observation protocols",
            split::turntable_held_out(objects.len()),
            objects.len()
        ));
    }
    let ctx = Ctx {
        views: &views,
        scanned: &scanned,
        objects: &objects,
        layout,
        clients: args.robot_clients.max(1),
        networks: &networks,
    };
    eprintln!(
        "robot evaluation of {}: {} views, {} objects, protocols {}, {} runs",
        args.dataset.display(),
        views.len(),
        objects.len(),
        protocols
            .iter()
            .map(|p| p.name())
            .collect::<Vec<_>>()
            .join(","),
        seeds.len()
    );

    let mut report = RobotReport {
        dataset: args.dataset.display().to_string(),
        citation: citation(&args.dataset),
        layout,
        summary: dataset::summary(&views),
        server: server_info,
        seeds: seeds.clone(),
        clients: ctx.clients,
        protocols: protocols.clone(),
        skipped,
        notes,
        teach: Vec::new(),
        instances: Vec::new(),
        observe: Vec::new(),
        loco: Vec::new(),
        calibration: Vec::new(),
        cross: Vec::new(),
        stability: Vec::new(),
        server_calibration: Vec::new(),
        checks: BTreeMap::new(),
        aggregates: Aggregates::default(),
        seconds: 0.0,
    };
    let has = |p: RobotProtocol| protocols.contains(&p);
    let mut checks: BTreeMap<&'static str, AnswerChecks> = BTreeMap::new();
    for (run, &seed) in seeds.iter().enumerate() {
        let run = run + 1;
        if protocols.iter().any(|p| p.on_teaching_network()) {
            let (mut taught, mut record) = teach::teach(&ctx, seed, run)?;
            report.server_calibration.push(report::ServerCalibration {
                seed,
                calibration: taught.api.stats()?.get("calibration").cloned(),
            });
            if has(RobotProtocol::Instances) {
                report
                    .instances
                    .push(instances::instances(&ctx, &mut taught, run));
            }
            if has(RobotProtocol::Observe) {
                report.observe.push(observe::observe(
                    &ctx,
                    &taught,
                    run,
                    checks.entry("observe").or_default(),
                )?);
            }
            checks
                .entry("teaching network")
                .or_default()
                .merge(&taught.checks);
            taught.server.stop()?;
            if has(RobotProtocol::Teach) && args.server.is_none() {
                let baseline = teach::all_views(
                    &ctx,
                    &taught.plan,
                    seed,
                    run,
                    checks.entry("teach: all views").or_default(),
                )?;
                record.accuracy_vs_all = record
                    .accuracy
                    .zip(baseline.accuracy)
                    .and_then(|(a, b)| (b > 0.0).then(|| a / b));
                record.baseline = Some(baseline);
            }
            // The sessions are run for the other protocols too, but reported only when asked for.
            if has(RobotProtocol::Teach) {
                report.teach.push(record);
            }
        }
        if has(RobotProtocol::Loco) {
            let categories: Vec<String> = split::by_category(&objects)
                .keys()
                .map(|c| c.to_string())
                .collect();
            for (k, c) in categories.iter().enumerate() {
                report.loco.push(loco::fold(
                    &ctx,
                    seed,
                    k,
                    c,
                    checks.entry("loco").or_default(),
                )?);
            }
        }
        if has(RobotProtocol::Calibration) {
            for v in calibration::VIEW_COUNTS {
                report.calibration.push(calibration::run(
                    &ctx,
                    seed,
                    v,
                    checks.entry("calibration").or_default(),
                )?);
            }
        }
        if has(RobotProtocol::Cross) {
            report
                .cross
                .push(cross::run(&ctx, seed, checks.entry("cross").or_default())?);
        }
        if has(RobotProtocol::Stability) {
            if let Networks::Spawn(launcher) = &networks {
                report.stability.push(stability::run(
                    &ctx,
                    launcher,
                    seed,
                    checks.entry("stability").or_default(),
                )?);
            }
        }
        eprintln!(
            "run {run}/{} done after {:.0} s",
            seeds.len(),
            started.elapsed().as_secs_f64()
        );
    }
    report.checks = checks
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    report.aggregates = Aggregates::of(&report);
    closing_notes(&mut report);
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// The protocols that run, and why the others do not.
fn select(
    requested: &[RobotProtocol],
    layout: Layout,
    objects: &[Object],
    views: &[View],
    running_server: bool,
) -> (Vec<RobotProtocol>, Vec<String>) {
    let (mut run, mut skipped) = (Vec::new(), Vec::new());
    for &p in requested {
        if let Some(why) = p.not_applicable(layout, objects, views) {
            skipped.push(format!("{}: {why}", p.name()));
        } else if running_server && !p.on_teaching_network() {
            skipped.push(format!(
                "{}: needs a fresh network per fold; run without --server to let the evaluation start its own servers",
                p.name()
            ));
        } else {
            run.push(p);
        }
    }
    (run, skipped)
}

/// Notes on how the server behaved, known only once everything ran.
fn closing_notes(report: &mut RobotReport) {
    let waits: Vec<Option<bool>> = report.teach.iter().map(|r| r.wait_honoured).collect();
    if let Some(t) = report.aggregates.teach.as_ref() {
        if waits.contains(&Some(false)) {
            report.notes.push(format!(
                "`?wait=true` was not honoured (the session status moved on after the answer): {} of {} teaching views were answered before the session trained on them; the status was then polled until training ended, so `capture_more` was read after training either way",
                t.polled_views, t.posted_views
            ));
        } else if waits.contains(&Some(true)) {
            report.notes.push(
                "`?wait=true` was honoured: each teaching view's answer was the session's status after processing it".into(),
            );
        }
    }
    // Per protocol, since each expects its own fields (observation steps have no `unknown_score`).
    let mut never: Vec<String> = report
        .checks
        .values()
        .flat_map(|c| c.never_sent().into_iter().map(str::to_string))
        .collect();
    never.sort();
    never.dedup();
    if !never.is_empty() {
        report.notes.push(format!(
            "fields no answer carried (their figures show –): {}",
            never.join(", ")
        ));
    }
    report.notes.push(
        "every question is asked immediately after the last acknowledged learn (no waiting for background work), as a robot asks right after its tutor".into(),
    );
}
