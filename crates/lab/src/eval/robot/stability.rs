//! Are answers stable? The same crops asked right after the last acknowledged learn, then again and
//! again for a while; on a twin network fed the identical learning sequence; after the first server
//! was killed with SIGKILL and restarted on its data; and on a fleet replica against its writer (when a
//! `nats-server` is installed).
//!
//! A robot that asks twice about one view, or a fleet with two replicas, should get one answer: an
//! answer that drifts while nothing is learned means the server's state moves behind the tutor's
//! back. Answers are compared as JSON, without `timings` (the only part allowed to differ).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use serde::Serialize;
use serde_json::Value;

use super::answer::{AnswerChecks, ServedAnswer};
use super::http::{parallel, Api};
use super::split;
use super::Ctx;
use crate::eval::View;
use lore_client::launcher::{Launcher, Server};
use lore_client::nats::NatsServer;

/// Categories learned (one more is asked, never learned), instances learned per category and views
/// learned per instance.
pub const CATEGORIES: usize = 4;
pub const INSTANCES: usize = 2;
pub const VIEWS: usize = 10;
/// Crops asked, and how many of them are of the unlearned category.
pub const CROPS: usize = 50;
pub const UNLEARNED_CROPS: usize = 10;
/// How long the crops are asked again and again after the first answers.
pub const REASK_FOR: Duration = Duration::from_secs(10);
/// Differences described in full per check.
const EXAMPLES_KEPT: usize = 5;

/// Answers compared with the first answers, and how they differed.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Differences {
    pub compared: usize,
    /// Answers that differ from the first (without `timings`); the goal is 0.
    pub differing: usize,
    /// Crops with at least one differing answer.
    pub crops_differing: usize,
    /// Requests that failed (an unanswered question counts as neither same nor different).
    pub failed: usize,
    /// Top-level fields that differed, with how often.
    pub fields: BTreeMap<String, usize>,
    pub examples: Vec<String>,
}

/// A `calibration` block of `/v1/stats` compared with another, time-like fields left out.
#[derive(Debug, Clone, Default, Serialize)]
pub struct CalibrationComparison {
    /// Whether both servers reported the block.
    pub compared: bool,
    /// JSON paths whose values differ; the goal is none.
    pub differing: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct StabilityRun {
    pub seed: u64,
    pub learned: usize,
    pub crops: usize,
    /// (1) The first server, asked again over `reask_seconds` after its first answers.
    pub reask_rounds: usize,
    pub reask_seconds: f64,
    pub reask: Differences,
    /// (2) A second fresh server fed the identical learning sequence, asked the same crops.
    pub twin: Differences,
    pub twin_calibration: CalibrationComparison,
    /// (3) The first server after SIGKILL and a restart on its data directory.
    pub restart: Differences,
    /// Its `calibration` just before the kill against just after the restart.
    pub restart_calibration: CalibrationComparison,
    /// (4) A fleet replica against its writer, both fed through the writer; `None` without a `nats-server`.
    pub replica: Option<Differences>,
    pub replica_calibration: Option<CalibrationComparison>,
    pub seconds: f64,
}

impl StabilityRun {
    /// Differing answers over every check.
    pub fn differing(&self) -> usize {
        self.reask.differing
            + self.twin.differing
            + self.restart.differing
            + self.replica.as_ref().map_or(0, |d| d.differing)
    }
}

/// The answer without its `timings`.
fn comparable(mut v: Value) -> Value {
    if let Some(o) = v.as_object_mut() {
        o.remove("timings");
    }
    v
}

/// Whether a `/v1/stats` key names a time or duration, which may differ between equal states.
fn time_like(key: &str) -> bool {
    let k = key.to_ascii_lowercase();
    k.contains("time")
        || k.contains("elapsed")
        || k.contains("uptime")
        || k.contains("second")
        || k.ends_with("_at")
        || k.ends_with("_ms")
        || k.ends_with("_us")
        || k == "age"
}

fn without_time(v: &Value) -> Value {
    match v {
        Value::Object(o) => Value::Object(
            o.iter()
                .filter(|(k, _)| !time_like(k))
                .map(|(k, v)| (k.clone(), without_time(v)))
                .collect(),
        ),
        Value::Array(a) => Value::Array(a.iter().map(without_time).collect()),
        other => other.clone(),
    }
}

/// Paths (`a.b[2].c`) at which two JSON values differ.
fn diff_paths(a: &Value, b: &Value, path: &str, out: &mut Vec<String>) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            for k in keys {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match (x.get(k), y.get(k)) {
                    (Some(u), Some(v)) => diff_paths(u, v, &p, out),
                    _ => out.push(p),
                }
            }
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                diff_paths(u, v, &format!("{path}[{i}]"), out);
            }
        }
        _ if a != b => out.push(if path.is_empty() {
            ".".into()
        } else {
            path.into()
        }),
        _ => {}
    }
}

fn calibration_of(api: &Api) -> Option<Value> {
    api.stats()
        .ok()
        .and_then(|s| s.get("calibration").map(without_time))
}

fn compare_calibration(a: Option<&Value>, b: Option<&Value>) -> CalibrationComparison {
    match (a, b) {
        (Some(a), Some(b)) => {
            let mut differing = Vec::new();
            diff_paths(a, b, "", &mut differing);
            CalibrationComparison {
                compared: true,
                differing,
            }
        }
        _ => CalibrationComparison::default(),
    }
}

impl Differences {
    /// Counts `got` (answers to `crops`, in order) against `first`.
    fn add(&mut self, crops: &[&View], first: &[Option<Value>], got: &[Option<Value>]) {
        for ((view, f), g) in crops.iter().zip(first).zip(got) {
            let (Some(f), Some(g)) = (f, g) else {
                self.failed += 1;
                continue;
            };
            self.compared += 1;
            if f == g {
                continue;
            }
            self.differing += 1;
            let mut paths = Vec::new();
            diff_paths(f, g, "", &mut paths);
            let mut top: Vec<String> = paths
                .iter()
                .map(|p| p.split(['.', '[']).next().unwrap_or_default().to_string())
                .collect();
            top.dedup();
            for t in &top {
                *self.fields.entry(t.clone()).or_insert(0) += 1;
            }
            if self.examples.len() < EXAMPLES_KEPT {
                let name = view
                    .rgb
                    .file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
                self.examples.push(format!("{name}: {}", paths.join(", ")));
            }
        }
    }
}

/// One object's category, instance and learned views (indices), in learning order.
type Lesson = (String, String, Vec<usize>);

/// The learning sequence and the crops to ask.
fn plan(ctx: &Ctx, seed: u64) -> (Vec<Lesson>, Vec<usize>) {
    let mut rng = super::rng(seed, super::Stream::Stability);
    let cats = split::by_category(ctx.objects);
    let names: Vec<&str> = cats.keys().copied().collect();
    let names = split::shuffled(&names, &mut rng);
    let learned_cats = CATEGORIES.min(names.len().saturating_sub(1));
    let (mut learn, mut known_pool, mut novel_pool) = (Vec::new(), Vec::new(), Vec::new());
    for (k, name) in names.iter().enumerate() {
        let objects = split::shuffled(&cats[name], &mut rng);
        if k >= learned_cats {
            if k == learned_cats {
                novel_pool.extend(objects.iter().flat_map(|&o| ctx.objects[o].views.clone()));
            }
            continue;
        }
        for (i, &o) in objects.iter().enumerate() {
            let views = split::shuffled(&ctx.objects[o].views, &mut rng);
            if i < INSTANCES {
                let (taught, rest) = views.split_at(VIEWS.min(views.len()));
                let object = &ctx.objects[o];
                learn.push((
                    object.category.clone(),
                    object.instance.clone(),
                    taught.to_vec(),
                ));
                known_pool.extend_from_slice(rest);
            } else {
                known_pool.extend(views);
            }
        }
    }
    let mut crops = split::shuffled(&known_pool, &mut rng);
    crops.truncate(CROPS - UNLEARNED_CROPS.min(novel_pool.len()));
    let mut novel = split::shuffled(&novel_pool, &mut rng);
    novel.truncate(CROPS - crops.len());
    crops.extend(novel);
    (learn, crops)
}

/// The learning sequence posted to `api`, one request per instance; the views it acknowledged.
fn feed(ctx: &Ctx, api: &Api, learn: &[Lesson]) -> anyhow::Result<usize> {
    let mut learned = 0;
    for (category, instance, views) in learn {
        let refs: Vec<&View> = views.iter().map(|&v| &ctx.views[v]).collect();
        learned += api.learn(category, Some(instance), &refs)?;
    }
    Ok(learned)
}

/// A fresh server fed the learning sequence; the views it acknowledged.
fn fed(
    ctx: &Ctx,
    launcher: &Launcher,
    seed: u64,
    learn: &[Lesson],
) -> anyhow::Result<(Server, Api, usize)> {
    let server = Server::spawn(launcher, seed)?;
    let api = Api::new(server.client());
    let learned = feed(ctx, &api, learn)?;
    Ok((server, api, learned))
}

/// Every crop asked once from `clients` threads, verbatim answers without `timings`, counted in
/// `checks`.
fn ask(
    clients: usize,
    api: &Api,
    crops: &[&View],
    checks: Option<&mut AnswerChecks>,
) -> Vec<Option<Value>> {
    let got: Vec<Option<Value>> = parallel(crops, clients, |v| api.classify_raw(v).ok())
        .into_iter()
        .map(Option::flatten)
        .collect();
    if let Some(checks) = checks {
        for (a, v) in got.iter().zip(crops) {
            match a {
                Some(a) => checks.add(&ServedAnswer::classification(a), &v.rgb),
                None => checks.failed_requests += 1,
            }
        }
    }
    got.into_iter().map(|a| a.map(comparable)).collect()
}

pub fn run(
    ctx: &Ctx,
    launcher: &Launcher,
    seed: u64,
    checks: &mut AnswerChecks,
) -> anyhow::Result<StabilityRun> {
    let started = Instant::now();
    let (learn, crop_ids) = plan(ctx, seed);
    let crops: Vec<&View> = crop_ids.iter().map(|&v| &ctx.views[v]).collect();

    // (1) Asked right after the last acknowledged learn, then again until REASK_FOR has passed.
    let (mut first_server, api, learned) = fed(ctx, launcher, seed, &learn)?;
    // The rounds compared across servers are asked from one client, in one order: a question that
    // queues an unknown takes the queue's next id, so two orders would number the queue apart.
    let first = ask(1, &api, &crops, Some(checks));
    let first_calibration = calibration_of(&api);
    let mut reask = Differences::default();
    let mut per_crop = vec![false; crops.len()];
    let (mut rounds, reask_started) = (0, Instant::now());
    while reask_started.elapsed() < REASK_FOR {
        let got = ask(ctx.clients, &api, &crops, None);
        for (k, (f, g)) in first.iter().zip(&got).enumerate() {
            per_crop[k] |= f.is_some() && g.is_some() && f != g;
        }
        reask.add(&crops, &first, &got);
        rounds += 1;
    }
    reask.crops_differing = per_crop.iter().filter(|d| **d).count();
    let reask_seconds = reask_started.elapsed().as_secs_f64();

    // (2) The twin: identical learning sequence on a second fresh server.
    let (twin_server, twin_api, twin_learned) = fed(ctx, launcher, seed, &learn)?;
    let mut twin = Differences::default();
    let twin_answers = ask(1, &twin_api, &crops, Some(checks));
    twin.add(&crops, &first, &twin_answers);
    twin.crops_differing = twin.differing;
    let twin_calibration = compare_calibration(
        first_calibration.as_ref(),
        calibration_of(&twin_api).as_ref(),
    );
    twin_server.stop()?;
    if twin_learned != learned {
        eprintln!(
            "warning: the twin acknowledged {twin_learned} views, the first server {learned}"
        );
    }

    // (3) SIGKILL and restart on the same data directory.
    let before_kill = calibration_of(&api);
    first_server.kill_and_restart()?;
    let api = Api::new(first_server.client());
    let after_restart = calibration_of(&api);
    let restart_calibration = compare_calibration(before_kill.as_ref(), after_restart.as_ref());
    let mut restart = Differences::default();
    let restarted = ask(1, &api, &crops, Some(checks));
    restart.add(&crops, &first, &restarted);
    restart.crops_differing = restart.differing;
    first_server.stop()?;

    // (4) A fleet replica against its writer.
    let (replica, replica_calibration) = match NatsServer::start_installed()? {
        Some(nats) => {
            let (d, c) =
                replica_against_writer(ctx, launcher, seed, &learn, &crops, &nats, checks)?;
            (Some(d), Some(c))
        }
        None => {
            eprintln!(
                "[stability seed {seed}] no nats-server installed (or LORE_NATS_SERVER): the fleet replica check is skipped"
            );
            (None, None)
        }
    };

    let out = StabilityRun {
        seed,
        learned,
        crops: crops.len(),
        reask_rounds: rounds,
        reask_seconds,
        reask,
        twin,
        twin_calibration,
        restart,
        restart_calibration,
        replica,
        replica_calibration,
        seconds: started.elapsed().as_secs_f64(),
    };
    eprintln!(
        "[stability seed {seed}] {learned} learned, {} crops: {} of {} re-asks differ, {} twin answers, {} after restart, {} on the replica; calibration paths differing: twin {}, restart {}, replica {}",
        out.crops,
        out.reask.differing,
        out.reask.compared,
        out.twin.differing,
        out.restart.differing,
        out.replica.as_ref().map_or("–".into(), |d| d.differing.to_string()),
        out.twin_calibration.differing.len(),
        out.restart_calibration.differing.len(),
        out.replica_calibration.as_ref().map_or("–".into(), |c| c.differing.len().to_string()),
    );
    Ok(out)
}

/// How long a replica may take to apply what its writer acknowledged.
const REPLICA_CATCH_UP: Duration = Duration::from_secs(120);

/// A writer and a replica on one fleet; the writer is fed the learning sequence and asked the crops once the
/// replica has applied every entry the writer acknowledged (a replica follows its writer's stream, so that is
/// when a robot on it sees what was learned), then the replica is asked them.
fn replica_against_writer(
    ctx: &Ctx,
    launcher: &Launcher,
    seed: u64,
    learn: &[Lesson],
    crops: &[&View],
    nats: &NatsServer,
    checks: &mut AnswerChecks,
) -> anyhow::Result<(Differences, CalibrationComparison)> {
    let fleet = format!("stability{}", uuid::Uuid::new_v4().simple());
    // Each member is named after its role.
    let member = |role: &str| -> anyhow::Result<(Server, Api)> {
        let server = Server::spawn_with(launcher, seed, &nats.member_args(&fleet, role, role))?;
        let api = Api::new(server.client());
        Ok((server, api))
    };
    let (writer, writer_api) = member("writer")?;
    let (replica, replica_api) = member("replica")?;
    feed(ctx, &writer_api, learn)?;
    let caught_up = |lead: &Value| -> anyhow::Result<bool> {
        let follower = replica_api.fleet()?;
        Ok(lead["position"].is_u64()
            && follower["position"] == lead["position"]
            && follower["pending"] == 0)
    };
    let wait = |what: &str| -> anyhow::Result<()> {
        let deadline = Instant::now() + REPLICA_CATCH_UP;
        loop {
            let lead = writer_api.fleet()?;
            if caught_up(&lead)? {
                return Ok(());
            }
            if Instant::now() > deadline {
                anyhow::bail!(
                    "the replica did not reach the writer's position {what} within {} s: writer {lead}, replica {}",
                    REPLICA_CATCH_UP.as_secs(),
                    replica_api.fleet()?
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    wait("after the learning sequence")?;
    let expected = ask(1, &writer_api, crops, Some(checks));
    // Asking the writer may have queued unknowns, which the replica follows too.
    wait("after the writer's answers")?;
    let got = ask(1, &replica_api, crops, Some(checks));
    // A replica sends its unknowns to the writer's queue, which numbers them: only the writer's answer can
    // name the entry.
    let without_queue_id = |answers: Vec<Option<Value>>| -> Vec<Option<Value>> {
        answers
            .into_iter()
            .map(|a| {
                a.map(|mut v| {
                    if let Some(o) = v.as_object_mut() {
                        o.remove("unknown_id");
                    }
                    v
                })
            })
            .collect()
    };
    let mut differences = Differences::default();
    differences.add(crops, &without_queue_id(expected), &without_queue_id(got));
    differences.crops_differing = differences.differing;
    let calibration = compare_calibration(
        calibration_of(&writer_api).as_ref(),
        calibration_of(&replica_api).as_ref(),
    );
    replica.stop()?;
    writer.stop()?;
    Ok((differences, calibration))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn timings_and_time_like_fields_are_left_out() {
        let a = comparable(json!({"category": "cup", "timings": {"total_ms": 3}}));
        assert_eq!(a, json!({"category": "cup"}));
        let s = without_time(
            &json!({"ece": 0.1, "held_out": {"seconds": 2.0, "generation": 4,
            "fitted_at": "x"}, "temperature": 1.0}),
        );
        assert_eq!(
            s,
            json!({"ece": 0.1, "held_out": {"generation": 4}, "temperature": 1.0})
        );
    }

    #[test]
    fn differences_name_their_fields() {
        let mut paths = Vec::new();
        diff_paths(
            &json!({"a": 1, "b": {"c": [1, 2]}, "d": 0}),
            &json!({"a": 1, "b": {"c": [1, 3]}}),
            "",
            &mut paths,
        );
        assert_eq!(paths, vec!["b.c[1]", "d"]);
        let view = View {
            category: "cup".into(),
            instance: "cup1".into(),
            sequence: None,
            frame: 0,
            rgb: "cup1.jpg".into(),
            mask: None,
            depth: None,
        };
        let mut d = Differences::default();
        let first = vec![Some(json!({"category": "cup", "confidence": 0.9}))];
        d.add(
            &[&view],
            &first,
            &[Some(json!({"category": "cup", "confidence": 0.8}))],
        );
        d.add(&[&view], &first, &[None]);
        assert_eq!((d.compared, d.differing, d.failed), (1, 1, 1));
        assert_eq!(d.fields["confidence"], 1);
    }
}
