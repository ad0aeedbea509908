//! The robot evaluation's results: every run as measured (JSON) and their aggregates (JSON and
//! Markdown).

use std::collections::BTreeMap;
use std::fmt::Write;

use serde::Serialize;

use super::answer::AnswerChecks;
use super::calibration::{CalibrationRun, VIEW_COUNTS};
use super::cross::CrossRun;
use super::instances::{InstancesRun, SeenViews};
use super::loco::{LocoFold, VIEWS_PER_INSTANCE};
use super::metrics::{auroc, calibration, roc_curve, Calibration, MeanStd, OVERCONFIDENT};
use super::observe::{Group, ObserveRun, MAX_VIEWS};
use super::pooled::{self, Pooled};
use super::stability::StabilityRun;
use super::teach::TeachRun;
use super::RobotProtocol;
use crate::eval::dataset::Summary;
use crate::eval::split::Layout;
use lore_calibration::RELIABILITY_BINS;

/// Points kept of a pooled ROC curve.
const ROC_POINTS: usize = 200;

#[derive(Debug, Clone, Serialize)]
pub struct ServerInfo {
    /// Fresh servers started by the evaluation, or one running server.
    pub spawned: bool,
    pub url: Option<String>,
    /// Classes a running server already knew before the evaluation taught it.
    pub classes_before: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RobotReport {
    pub dataset: String,
    pub citation: Option<String>,
    pub layout: Layout,
    pub summary: Summary,
    pub server: ServerInfo,
    pub seeds: Vec<u64>,
    pub clients: usize,
    pub protocols: Vec<RobotProtocol>,
    /// Protocols that did not run, with the reason.
    pub skipped: Vec<String>,
    pub notes: Vec<String>,
    pub teach: Vec<TeachRun>,
    pub instances: Vec<InstancesRun>,
    pub observe: Vec<ObserveRun>,
    pub loco: Vec<LocoFold>,
    pub calibration: Vec<CalibrationRun>,
    pub cross: Vec<CrossRun>,
    pub stability: Vec<StabilityRun>,
    /// The `calibration` block of `/v1/stats` on each teaching network after its sessions, verbatim
    /// (teaching sessions are what gives the server held-out evidence).
    pub server_calibration: Vec<ServerCalibration>,
    /// ServedAnswer consistency per protocol; `top_k_violations` must be 0 everywhere.
    pub checks: BTreeMap<String, AnswerChecks>,
    pub aggregates: Aggregates,
    pub seconds: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ServerCalibration {
    pub seed: u64,
    pub calibration: Option<serde_json::Value>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Aggregates {
    pub teach: Option<TeachAggregate>,
    pub instances: Option<InstancesAggregate>,
    pub observe: Vec<ObserveAggregate>,
    pub loco: Option<LocoAggregate>,
    pub calibration: Vec<CalibrationAggregate>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TeachAggregate {
    pub runs: usize,
    pub sessions_per_run: f64,
    pub accuracy: MeanStd,
    pub all_views_accuracy: MeanStd,
    pub accuracy_vs_all: MeanStd,
    pub stored_fraction: MeanStd,
    pub captured_fraction: MeanStd,
    /// Views offered, captured and stored per session.
    pub offered_per_session: f64,
    pub captured_per_session: f64,
    pub stored_per_session: f64,
    /// Sessions by the stop reason the server gave (`none`: the views ran out first).
    pub stops: BTreeMap<String, usize>,
    /// Teaching views answered before training (status polled), of all posted.
    pub polled_views: usize,
    pub posted_views: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct InstancesAggregate {
    pub negatives: SeenViews,
    pub auroc: MeanStd,
    /// One AUROC over every run's answers.
    pub pooled_auroc: Option<f64>,
    pub new_instance_rate_new: MeanStd,
    pub new_instance_rate_seen: MeanStd,
    pub unknown_rate_new: MeanStd,
    pub unknown_rate_seen: MeanStd,
    pub instance_accuracy_seen: MeanStd,
    pub roc: Vec<(f64, f64)>,
    /// Every run's answers together, at the server's one threshold.
    pub pooled: Pooled,
}

#[derive(Debug, Clone, Serialize)]
pub struct ObserveAggregate {
    pub group: Group,
    pub sessions_per_run: f64,
    pub accuracy: MeanStd,
    pub first_view_accuracy: MeanStd,
    pub mean_views: MeanStd,
    pub done_rate: MeanStd,
    pub settled_rate: MeanStd,
    pub unknown_rate: MeanStd,
    pub new_instance_rate: MeanStd,
}

#[derive(Debug, Clone, Serialize)]
pub struct LocoRow {
    pub held_out_category: String,
    pub auroc: MeanStd,
    pub tpr: MeanStd,
    pub fpr: MeanStd,
    pub known_accuracy: MeanStd,
}

#[derive(Debug, Clone, Serialize)]
pub struct LocoAggregate {
    /// Per held-out category, over runs.
    pub per_category: Vec<LocoRow>,
    /// Over every fold of every run.
    pub overall: LocoRow,
    pub pooled_auroc: Option<f64>,
    /// The score the AUROC was computed on.
    pub score: String,
    pub roc: Vec<(f64, f64)>,
    /// Every fold's answers together, at the server's one threshold.
    pub pooled: Pooled,
}

#[derive(Debug, Clone, Serialize)]
pub struct CalibrationAggregate {
    pub views_per_instance: usize,
    pub runs: usize,
    pub accuracy: MeanStd,
    /// Pooled over runs.
    pub category: Calibration,
    pub instance: Calibration,
    /// Per run.
    pub category_ece: MeanStd,
    pub instance_ece: MeanStd,
    /// Per run, where the server sent them.
    pub p_unknown_ece: MeanStd,
    pub p_new_instance_ece: MeanStd,
    /// Every run's answers together, at the server's one threshold.
    pub pooled: Pooled,
}

fn teach_aggregate(runs: &[TeachRun]) -> Option<TeachAggregate> {
    if runs.is_empty() {
        return None;
    }
    let sessions: Vec<_> = runs.iter().flat_map(|r| &r.sessions).collect();
    let per_session = |f: &dyn Fn(&super::teach::SessionRecord) -> usize| {
        sessions.iter().map(|s| f(s)).sum::<usize>() as f64 / sessions.len().max(1) as f64
    };
    let mut stops = BTreeMap::new();
    for s in &sessions {
        *stops
            .entry(s.stop.clone().unwrap_or_else(|| "none".into()))
            .or_insert(0) += 1;
    }
    Some(TeachAggregate {
        runs: runs.len(),
        sessions_per_run: sessions.len() as f64 / runs.len() as f64,
        accuracy: MeanStd::of(runs.iter().map(|r| r.accuracy)),
        all_views_accuracy: MeanStd::of(
            runs.iter()
                .map(|r| r.baseline.as_ref().and_then(|b| b.accuracy)),
        ),
        accuracy_vs_all: MeanStd::of(runs.iter().map(|r| r.accuracy_vs_all)),
        stored_fraction: MeanStd::of(runs.iter().map(TeachRun::stored_fraction)),
        captured_fraction: MeanStd::of(runs.iter().map(TeachRun::captured_fraction)),
        offered_per_session: per_session(&|s| s.offered),
        captured_per_session: per_session(&|s| s.captured),
        stored_per_session: per_session(&|s| s.stored.unwrap_or(0)),
        stops,
        polled_views: sessions.iter().map(|s| s.polled_views).sum(),
        posted_views: sessions.iter().map(|s| s.captured).sum(),
    })
}

fn pooled(scores: &[&(Vec<f64>, Vec<f64>)]) -> (Vec<f64>, Vec<f64>) {
    let pos = scores.iter().flat_map(|s| s.0.iter().copied()).collect();
    let neg = scores.iter().flat_map(|s| s.1.iter().copied()).collect();
    (pos, neg)
}

fn instances_aggregate(runs: &[InstancesRun]) -> Option<InstancesAggregate> {
    let first = runs.first()?;
    let (pos, neg) = pooled(&runs.iter().map(|r| &r.scores).collect::<Vec<_>>());
    Some(InstancesAggregate {
        negatives: first.negatives,
        auroc: MeanStd::of(runs.iter().map(|r| r.auroc)),
        pooled_auroc: auroc(&pos, &neg),
        new_instance_rate_new: MeanStd::of(runs.iter().map(|r| r.new_instance_rate_new)),
        new_instance_rate_seen: MeanStd::of(runs.iter().map(|r| r.new_instance_rate_seen)),
        unknown_rate_new: MeanStd::of(runs.iter().map(|r| r.unknown_rate_new)),
        unknown_rate_seen: MeanStd::of(runs.iter().map(|r| r.unknown_rate_seen)),
        instance_accuracy_seen: MeanStd::of(runs.iter().map(|r| r.instance_accuracy_seen)),
        roc: roc_curve(&pos, &neg, ROC_POINTS),
        pooled: pooled::pooled(runs.iter().flat_map(|r| &r.samples)),
    })
}

fn observe_aggregate(runs: &[ObserveRun]) -> Vec<ObserveAggregate> {
    // In first-seen order: every run lists the same groups.
    let mut groups: Vec<Group> = Vec::new();
    for g in runs.iter().flat_map(|r| r.groups.iter().map(|g| g.group)) {
        if !groups.contains(&g) {
            groups.push(g);
        }
    }
    groups
        .into_iter()
        .map(|group| {
            let gs: Vec<_> = runs
                .iter()
                .flat_map(|r| r.groups.iter().filter(|g| g.group == group))
                .collect();
            ObserveAggregate {
                group,
                sessions_per_run: gs.iter().map(|g| g.sessions).sum::<usize>() as f64
                    / gs.len().max(1) as f64,
                accuracy: MeanStd::of(gs.iter().map(|g| g.accuracy)),
                first_view_accuracy: MeanStd::of(gs.iter().map(|g| g.first_view_accuracy)),
                mean_views: MeanStd::of(gs.iter().map(|g| g.mean_views)),
                done_rate: MeanStd::of(gs.iter().map(|g| g.done_rate)),
                settled_rate: MeanStd::of(gs.iter().map(|g| g.settled_rate)),
                unknown_rate: MeanStd::of(gs.iter().map(|g| g.unknown_rate)),
                new_instance_rate: MeanStd::of(gs.iter().map(|g| g.new_instance_rate)),
            }
        })
        .collect()
}

fn loco_row(name: &str, folds: &[&LocoFold]) -> LocoRow {
    LocoRow {
        held_out_category: name.to_string(),
        auroc: MeanStd::of(folds.iter().map(|f| f.auroc)),
        tpr: MeanStd::of(folds.iter().map(|f| f.tpr)),
        fpr: MeanStd::of(folds.iter().map(|f| f.fpr)),
        known_accuracy: MeanStd::of(folds.iter().map(|f| f.known_accuracy)),
    }
}

fn loco_aggregate(folds: &[LocoFold]) -> Option<LocoAggregate> {
    if folds.is_empty() {
        return None;
    }
    let mut names: Vec<&str> = folds.iter().map(|f| f.held_out_category.as_str()).collect();
    names.sort();
    names.dedup();
    let per_category = names
        .iter()
        .map(|n| {
            let fs: Vec<&LocoFold> = folds.iter().filter(|f| f.held_out_category == *n).collect();
            loco_row(n, &fs)
        })
        .collect();
    let all: Vec<&LocoFold> = folds.iter().collect();
    let (pos, neg) = pooled(&folds.iter().map(|f| &f.scores).collect::<Vec<_>>());
    let with_score: usize = folds.iter().map(|f| f.with_unknown_score).sum();
    let answers: usize = folds.iter().map(|f| f.known_views + f.novel_views).sum();
    let score = if with_score == answers {
        "`unknown_score`"
    } else if with_score == 0 {
        "`novelty` (no answer carried `unknown_score`)"
    } else {
        "`unknown_score` where sent, `novelty` elsewhere"
    };
    Some(LocoAggregate {
        per_category,
        overall: loco_row("all", &all),
        pooled_auroc: auroc(&pos, &neg),
        score: score.to_string(),
        roc: roc_curve(&pos, &neg, ROC_POINTS),
        pooled: pooled::pooled(folds.iter().flat_map(|f| &f.samples)),
    })
}

fn calibration_aggregate(runs: &[CalibrationRun]) -> Vec<CalibrationAggregate> {
    VIEW_COUNTS
        .iter()
        .filter_map(|&v| {
            let rs: Vec<&CalibrationRun> =
                runs.iter().filter(|r| r.views_per_instance == v).collect();
            if rs.is_empty() {
                return None;
            }
            let cat: Vec<_> = rs
                .iter()
                .flat_map(|r| r.category_samples.iter().copied())
                .collect();
            let inst: Vec<_> = rs
                .iter()
                .flat_map(|r| r.instance_samples.iter().copied())
                .collect();
            Some(CalibrationAggregate {
                views_per_instance: v,
                runs: rs.len(),
                accuracy: MeanStd::of(rs.iter().map(|r| r.accuracy)),
                category: calibration(&cat),
                instance: calibration(&inst),
                category_ece: MeanStd::of(
                    rs.iter()
                        .map(|r| Some(f64::from(r.category.reliability.ece))),
                ),
                instance_ece: MeanStd::of(
                    rs.iter()
                        .map(|r| Some(f64::from(r.instance.reliability.ece))),
                ),
                p_unknown_ece: MeanStd::of(
                    rs.iter()
                        .map(|r| r.p_unknown.as_ref().map(|c| f64::from(c.reliability.ece))),
                ),
                p_new_instance_ece: MeanStd::of(rs.iter().map(|r| {
                    r.p_new_instance
                        .as_ref()
                        .map(|c| f64::from(c.reliability.ece))
                })),
                pooled: pooled::pooled(rs.iter().flat_map(|r| &r.samples)),
            })
        })
        .collect()
}

impl Aggregates {
    pub fn of(r: &RobotReport) -> Self {
        Self {
            teach: teach_aggregate(&r.teach),
            instances: instances_aggregate(&r.instances),
            observe: observe_aggregate(&r.observe),
            loco: loco_aggregate(&r.loco),
            calibration: calibration_aggregate(&r.calibration),
        }
    }
}

fn opt_pct(x: Option<f64>) -> String {
    x.map_or("–".into(), |x| format!("{:.1}", 100.0 * x))
}

fn opt3(x: Option<f64>) -> String {
    x.map_or("–".into(), |x| format!("{x:.3}"))
}

impl RobotReport {
    pub fn total_checks(&self) -> AnswerChecks {
        let mut all = AnswerChecks::default();
        for c in self.checks.values() {
            all.merge(c);
        }
        all
    }

    fn header(&self, o: &mut String) {
        let s = &self.summary;
        let _ = writeln!(o, "## Robot evaluation of `{}`\n", self.dataset);
        if let Some(c) = &self.citation {
            let _ = writeln!(o, "Dataset: {c}.\n");
        }
        let _ = writeln!(
            o,
            "{} categories, {} instances, {} views ({} with a mask, {} with depth); layout: {}. Every figure comes from HTTP requests to {}: multipart forms, one view per request wherever a robot posts one view; {} client threads classify test views. {} runs (seeds {}).\n",
            s.categories,
            s.instances,
            s.views,
            s.with_mask,
            s.with_depth,
            match self.layout {
                Layout::Instances => "several instances per category",
                Layout::Turntable => "one instance per category, turntable poses",
            },
            if self.server.spawned {
                "a fresh `lore serve` (empty data directory, ephemeral ports) for every network".to_string()
            } else {
                format!(
                    "the running server {}",
                    self.server.url.as_deref().unwrap_or("?")
                )
            },
            self.clients,
            self.seeds.len(),
            self.seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        );
        for sk in &self.skipped {
            let _ = writeln!(o, "- not run: {sk}");
        }
        for n in &self.notes {
            let _ = writeln!(o, "- {n}");
        }
        let _ = writeln!(o, "- total wall time {:.1} s\n", self.seconds);
    }

    fn teach_markdown(&self, o: &mut String) {
        let Some(t) = &self.aggregates.teach else {
            return;
        };
        let how = match self.layout {
            Layout::Instances => "per category 4 random instances, 3 taught and 1 held out; every view of a taught instance is offered, in random order, and the test set is every view of the held-out instances",
            Layout::Turntable => "every object not held out for novelty taught, in random order; its even poses (0°, 10°, ...) offered in random order; the test set is the odd poses of the taught objects",
        };
        let _ = writeln!(
            o,
            "### Teaching sessions (`teach`)\n\n{how}. One session per object: views posted one at a time to `/v1/teach/{{id}}/views?wait=true` until the answer says `capture_more: false` or the views run out, then commit. \"All views\": a fresh server bulk-loaded by a tutor with every offered view through `/v1/examples` (batches), tested on the same views.\n"
        );
        let _ = writeln!(
            o,
            "| sessions/run | accuracy % | all views accuracy % | accuracy, % of all views | stored, % of offered | captured, % of offered |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|");
        let _ = writeln!(
            o,
            "| {:.0} | {} | {} | {} | {} | {} |\n",
            t.sessions_per_run,
            t.accuracy.pct(),
            t.all_views_accuracy.pct(),
            t.accuracy_vs_all.pct(),
            t.stored_fraction.pct(),
            t.captured_fraction.pct()
        );
        let stops: Vec<String> = t.stops.iter().map(|(k, n)| format!("{k} {n}")).collect();
        let _ = writeln!(
            o,
            "Per session: {:.1} views offered, {:.1} captured, {:.1} stored. Stop reasons: {}.\n",
            t.offered_per_session,
            t.captured_per_session,
            t.stored_per_session,
            stops.join(", ")
        );
    }

    fn server_calibration_markdown(&self, o: &mut String) {
        // The block itself is in the JSON verbatim; its headline figures here, read leniently.
        let lines: Vec<String> = self
            .server_calibration
            .iter()
            .filter_map(|r| {
                let c = r.calibration.as_ref()?;
                let num = |k: &str, d: usize| {
                    c[k].as_f64()
                        .map_or("–".to_string(), |x| format!("{x:.d$}"))
                };
                Some(format!(
                    "seed {}: {} held-out samples, temperature {} ({}), ECE {}, MCE {}",
                    r.seed,
                    c["evidence"].as_u64().map_or("–".into(), |n| n.to_string()),
                    num("temperature", 3),
                    c["temperature_source"].as_str().unwrap_or("–"),
                    num("ece", 4),
                    num("mce", 3)
                ))
            })
            .collect();
        if !lines.is_empty() {
            let _ = writeln!(
                o,
                "### The server's own calibration\n\n`calibration` of `/v1/stats` on each teaching network after its sessions (in full in the JSON report):\n"
            );
            for l in lines {
                let _ = writeln!(o, "- {l}");
            }
            let _ = writeln!(o);
        }
    }

    fn instances_markdown(&self, o: &mut String) {
        let Some(i) = &self.aggregates.instances else {
            return;
        };
        let (a, b) = match (self.layout, i.negatives) {
            (Layout::Instances, _) => (
                "every view of the held-out instances",
                "the views of taught instances never posted to their session (not captured)",
            ),
            (Layout::Turntable, _) => (
                "every pose of the objects held out (a tenth, never taught)",
                "the odd (never offered) poses of taught objects",
            ),
        };
        let _ = writeln!(
            o,
            "### Instance-level novelty (`instances`)\n\nOn the teaching network: (a) new = {a}; (b) seen = {b}. AUROC of `new_instance_score` with (a) positive; rates of the answers' flags at the server's threshold.\n"
        );
        let _ = writeln!(
            o,
            "| AUROC (runs) | AUROC (pooled) | `new_instance` on (a) % | `new_instance` on (b) % | `unknown` on (a) % | `unknown` on (b) % | instance accuracy on (b) % |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|---|");
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            i.auroc.fixed(3),
            opt3(i.pooled_auroc),
            i.new_instance_rate_new.pct(),
            i.new_instance_rate_seen.pct(),
            i.unknown_rate_new.pct(),
            i.unknown_rate_seen.pct(),
            i.instance_accuracy_seen.pct()
        );
        pooled::markdown(o, "every run's answers", &i.pooled);
    }

    fn observe_markdown(&self, o: &mut String) {
        if self.aggregates.observe.is_empty() {
            return;
        }
        let _ = writeln!(
            o,
            "### Looking again (`observe`)\n\nOn the teaching network, one observation session per object: its views in random order, posted one at a time to `/v1/observe/{{id}}/views` until the answer says `done` (at most {MAX_VIEWS}), then `DELETE`. Fused figures are the last answer's; \"done before the cap\" counts sessions whose `stop_reason` is not `max_views`.\n"
        );
        let _ = writeln!(
            o,
            "| objects | sessions/run | fused accuracy % | first-view accuracy % | views used | done % | done before the cap % | fused `unknown` % | fused `new_instance` % |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|---|---|---|");
        for g in &self.aggregates.observe {
            let _ = writeln!(
                o,
                "| {} | {:.0} | {} | {} | {} | {} | {} | {} | {} |",
                g.group.label(),
                g.sessions_per_run,
                g.accuracy.pct(),
                g.first_view_accuracy.pct(),
                g.mean_views.fixed(2),
                g.done_rate.pct(),
                g.settled_rate.pct(),
                g.unknown_rate.pct(),
                g.new_instance_rate.pct()
            );
        }
        let _ = writeln!(o);
    }

    fn loco_markdown(&self, o: &mut String) {
        let Some(l) = &self.aggregates.loco else {
            return;
        };
        let _ = writeln!(
            o,
            "### Category-level unknowns (`loco`)\n\nPer run and held-out category, a fresh server learns every other category through `/v1/examples`: all instances but one random held-out instance, {VIEWS_PER_INSTANCE} random views each. Test: every view of the held-out instances (\"known category, new instance\", negatives) and every view of the held-out category (\"new category\", positives). AUROC of the category-level score, {}; TPR and FPR are the rates of `unknown: true` at the server's default threshold; accuracy is the category accuracy on the new-instance views.\n",
            l.score
        );
        let _ = writeln!(
            o,
            "| held-out category | AUROC | TPR % | FPR % | accuracy on new instances % |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|");
        for r in l.per_category.iter().chain(std::iter::once(&l.overall)) {
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {} |",
                if r.held_out_category == "all" {
                    "**all folds**"
                } else {
                    r.held_out_category.as_str()
                },
                r.auroc.fixed(3),
                r.tpr.pct(),
                r.fpr.pct(),
                r.known_accuracy.pct()
            );
        }
        let _ = writeln!(
            o,
            "\nPooled over every fold's answers: AUROC {}.\n",
            opt3(l.pooled_auroc)
        );
        pooled::markdown(o, "every fold's answers", &l.pooled);
    }

    fn calibration_markdown(&self, o: &mut String) {
        if self.aggregates.calibration.is_empty() {
            return;
        }
        let _ = writeln!(
            o,
            "### Calibration (`calibration`)\n\nPer run and view count V, a fresh server learns, for every category, all instances but one random held-out instance, V random views each, through `/v1/examples`. Category level: `confidence` on the held-out instances' views (right = `category` right). Instance level: `instance_confidence` on the held-out instances' views (never right) and on the not-learned views of learned instances (right = `instance` right). {RELIABILITY_BINS} equal-width bins, pooled over runs; \"overconfident\" counts wrong answers with confidence ≥ {OVERCONFIDENT}.\n"
        );
        let _ = writeln!(
            o,
            "| V | level | answers | accuracy % | ECE (pooled) | MCE (pooled) | ECE per run | overconfident wrong |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|---|---|");
        for c in &self.aggregates.calibration {
            let acc = |cal: &Calibration| {
                let right: f64 = cal
                    .reliability
                    .bins
                    .iter()
                    .map(|b| f64::from(b.accuracy) * b.count as f64)
                    .sum();
                opt_pct((cal.reliability.count > 0).then(|| right / cal.reliability.count as f64))
            };
            for (level, cal, ece) in [
                ("category", &c.category, &c.category_ece),
                ("instance", &c.instance, &c.instance_ece),
            ] {
                let _ = writeln!(
                    o,
                    "| {} | {level} | {} | {} | {:.4} | {:.3} | {} | {} |",
                    c.views_per_instance,
                    cal.reliability.count,
                    acc(cal),
                    cal.reliability.ece,
                    cal.reliability.mce,
                    ece.fixed(4),
                    cal.overconfident_wrong
                );
            }
            // The probabilities of newer servers, against the events they are about.
            for (level, cal, ece) in [
                (
                    "`p_unknown` (event: new category; never here)",
                    &c.pooled.category.probability,
                    &c.p_unknown_ece,
                ),
                (
                    "`p_new_instance` (event: held-out instance)",
                    &c.pooled.instance.probability,
                    &c.p_new_instance_ece,
                ),
            ] {
                if let Some(cal) = cal {
                    let _ = writeln!(
                        o,
                        "| {} | {level} | {} | – | {:.4} | {:.3} | {} | {} |",
                        c.views_per_instance,
                        cal.reliability.count,
                        cal.reliability.ece,
                        cal.reliability.mce,
                        ece.fixed(4),
                        cal.overconfident_wrong
                    );
                }
            }
        }
        let _ = writeln!(o);
        for c in &self.aggregates.calibration {
            pooled::markdown(
                o,
                &format!("every run's answers at V = {}", c.views_per_instance),
                &c.pooled,
            );
        }
    }

    fn cross_markdown(&self, o: &mut String) {
        if self.cross.is_empty() {
            return;
        }
        let _ = writeln!(
            o,
            "### Cross-condition recognition (`cross`)\n\nA fresh server per learned condition, bulk-loaded through `/v1/examples`, then asked at once after the last acknowledged learn: every crop in the new condition, and the same objects' unlearned views in the learned condition (\"same\"). RGB-D Object Dataset: {} evenly spaced crops per object learned at the lowest camera height, and again {} (the modality test's count), RGB-D with masks or RGB only; every crop of the other heights asked, and the learned height's other crops in the other modality. ETH-80: per category {} instances learned from {} random views each, one held out; asked its views and the learned instances' other views. COIL-100: {} random objects learned from {} evenly spaced poses, plain; every {}th other pose asked plain, relit (L*a*b* offsets) and on other backgrounds (the foreground, everything brighter than the black backdrop, pasted on a plain colour, gradient or texture), copies made with the server's own `vision::augment` and posted as PNG. \"unknown when right\": share of `unknown: true` among answers whose category is right; \"new instance when right\": `new_instance: true` among those of learned instances.\n",
            super::cross::HEIGHT_LEARNED,
            super::cross::HEIGHT_LEARNED_FEW,
            super::cross::MASK_INSTANCES,
            super::cross::MASK_VIEWS,
            super::cross::LIGHT_OBJECTS,
            super::cross::LIGHT_POSES,
            super::cross::LIGHT_QUERY_STEP,
        );
        let _ = writeln!(
            o,
            "| seed | learned | per object | asked | answers (same) | accuracy % | same-condition accuracy % | ratio | `unknown` when right % (same) | `new_instance` when right % (same) |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|---|---|---|---|");
        for r in &self.cross {
            for c in &r.conditions {
                let _ = writeln!(
                    o,
                    "| {} | {} | {} | {} | {} ({}) | {} | {} | {} | {} ({}) | {} ({}) |",
                    r.seed,
                    c.learned,
                    c.learned_per_object,
                    c.asked,
                    c.asked_views,
                    c.same_views,
                    opt_pct(c.accuracy),
                    opt_pct(c.same_accuracy),
                    opt3(c.ratio),
                    opt_pct(c.unknown_when_right),
                    opt_pct(c.same_unknown_when_right),
                    opt_pct(c.new_instance_when_right),
                    opt_pct(c.same_new_instance_when_right),
                );
            }
        }
        let _ = writeln!(o);
    }

    fn stability_markdown(&self, o: &mut String) {
        if self.stability.is_empty() {
            return;
        }
        let _ = writeln!(
            o,
            "### Answer stability (`stability`)\n\nA fresh server learns {} categories ({} instances, {} random views each) through `/v1/examples`; {} crops (unlearned views of learned categories, {} of an unlearned category) are asked right after the last acknowledged learn, then again and again for {} s. A second fresh server is fed the identical learning sequence and asked the same crops; then the first is killed with SIGKILL, restarted on its data directory and asked again; then a fleet writer is fed the sequence and, once its replica has applied every acknowledged entry, both are asked (when a `nats-server` is installed). Answers are compared as JSON without `timings`; `calibration` of `/v1/stats` without time-like fields (twin: after the first answers on each; restart: just before the kill against just after the restart; replica: against its writer, after both answered; the replica's answers leave out `unknown_id`, because a replica sends its unknowns to the writer's queue, which numbers them). Goal: 0 everywhere.\n",
            super::stability::CATEGORIES,
            super::stability::INSTANCES,
            super::stability::VIEWS,
            super::stability::CROPS,
            super::stability::UNLEARNED_CROPS,
            super::stability::REASK_FOR.as_secs(),
        );
        let _ = writeln!(
            o,
            "| seed | check | answers compared | differing | crops differing | failed | fields that differed | `calibration` paths differing |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|---|---|");
        for r in &self.stability {
            let fields = |d: &super::stability::Differences| {
                if d.fields.is_empty() {
                    "–".to_string()
                } else {
                    d.fields
                        .iter()
                        .map(|(k, n)| format!("{k} {n}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                }
            };
            let cal = |c: &super::stability::CalibrationComparison| {
                if c.compared {
                    c.differing.len().to_string()
                } else {
                    "– (not reported)".into()
                }
            };
            let replica = r.replica.as_ref().map(|d| {
                (
                    "fleet replica against its writer".to_string(),
                    d,
                    r.replica_calibration.as_ref().map_or("–".into(), cal),
                )
            });
            for (check, d, c) in [
                (
                    format!(
                        "re-asked, {} rounds over {:.1} s",
                        r.reask_rounds, r.reask_seconds
                    ),
                    &r.reask,
                    "–".to_string(),
                ),
                ("twin server".to_string(), &r.twin, cal(&r.twin_calibration)),
                (
                    "after SIGKILL and restart".to_string(),
                    &r.restart,
                    cal(&r.restart_calibration),
                ),
            ]
            .into_iter()
            .chain(replica)
            {
                let _ = writeln!(
                    o,
                    "| {} | {check} | {} | {} | {} | {} | {} | {c} |",
                    r.seed,
                    d.compared,
                    d.differing,
                    d.crops_differing,
                    d.failed,
                    fields(d)
                );
            }
        }
        let _ = writeln!(o);
        for r in &self.stability {
            for (check, d) in [
                ("re-ask", &r.reask),
                ("twin", &r.twin),
                ("restart", &r.restart),
            ]
            .into_iter()
            .chain(r.replica.as_ref().map(|d| ("replica", d)))
            {
                for e in &d.examples {
                    let _ = writeln!(o, "- seed {} {check}: {e}", r.seed);
                }
            }
            for (check, c) in [
                ("twin", &r.twin_calibration),
                ("restart", &r.restart_calibration),
            ]
            .into_iter()
            .chain(r.replica_calibration.as_ref().map(|c| ("replica", c)))
            {
                if !c.differing.is_empty() {
                    let shown: Vec<&str> = c.differing.iter().take(8).map(String::as_str).collect();
                    let _ = writeln!(
                        o,
                        "- seed {} {check} `calibration` differs at {}{}",
                        r.seed,
                        shown.join(", "),
                        if c.differing.len() > shown.len() {
                            ", ..."
                        } else {
                            ""
                        }
                    );
                }
            }
        }
        let _ = writeln!(o);
    }

    fn checks_markdown(&self, o: &mut String) {
        let _ = writeln!(
            o,
            "### ServedAnswer checks\n\nEvery answer's `category` must be the top of its ranked list (`top_k`; an observation's `categories`), ties allowed.\n"
        );
        let _ = writeln!(
            o,
            "| protocol | answers | top-k violations | without a ranked list | failed requests | fields never sent |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|");
        let total = self.total_checks();
        for (name, c) in self
            .checks
            .iter()
            .chain(std::iter::once((&"all".to_string(), &total)))
        {
            let never = c.never_sent();
            let _ = writeln!(
                o,
                "| {name} | {} | {} | {} | {} | {} |",
                c.answers,
                c.top_k_violations,
                c.top_k_unchecked,
                c.failed_requests,
                if never.is_empty() {
                    "–".to_string()
                } else {
                    never.join(", ")
                }
            );
        }
        let _ = writeln!(o);
        for e in &total.violation_examples {
            let _ = writeln!(o, "- violation: {e}");
        }
        if !total.violation_examples.is_empty() {
            let _ = writeln!(o);
        }
    }

    pub fn markdown(&self) -> String {
        let mut o = String::new();
        self.header(&mut o);
        self.teach_markdown(&mut o);
        self.instances_markdown(&mut o);
        self.observe_markdown(&mut o);
        self.server_calibration_markdown(&mut o);
        self.loco_markdown(&mut o);
        self.calibration_markdown(&mut o);
        self.cross_markdown(&mut o);
        self.stability_markdown(&mut o);
        self.checks_markdown(&mut o);
        o
    }
}
