//! `lore-lab bench --fleet`: a writer and its replicas replicating through a real NATS JetStream server, measured as
//! a deployment sees them.
//!
//! A `nats-server` with JetStream is started on a fresh store directory and a free loopback port, then a writer
//! and the replicas as `lore serve` children of the same build (each on an empty data directory and
//! loopback ports). Two things are measured:
//!
//! - replica lag while learning goes on at a steady rate: one labelled view per `POST /v1/examples`, sent
//!   open-loop on a fixed schedule, as the replicas report it (`GET /v1/fleet` `lag_ms`) and as this process
//!   sees it: from the writer's answer to the first poll at which a replica's position reached the writer's
//!   position read right after that answer;
//! - classify throughput of concurrent robots against the writer alone, then spread over every node, with the
//!   CPU time each process used, so a run on one small machine shows the processes sharing its cores.

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use serde::Serialize;
use serde_json::Value;

use super::load::{Example, HttpRobot};
use super::report::{load_average, Machine};
use super::stats::Percentiles;
use super::BenchArgs;
use crate::eval::dataset::{self, Subset};
use lore_client::launcher::{Launcher, Server};
use lore_client::nats::NatsServer;
use lore_client::{Client, ClientArgs};

/// The fleet's name: stream `LORE_BENCH` on a NATS server of its own.
const FLEET_NAME: &str = "bench";
/// How often the poller threads read each replica's position.
const POLL_EVERY: Duration = Duration::from_millis(2);
/// Senders of the open-loop learning schedule: enough that one slow answer does not delay the next request.
const LEARN_SENDERS: usize = 4;
/// How long the replicas may take to reach the writer's last position after a phase.
const CATCH_UP_TIMEOUT: Duration = Duration::from_secs(60);
/// Classify requests per node before timing starts (connections, allocator, runtime caches).
const WARM_UP_REQUESTS: usize = 10;

#[derive(Debug, Clone, Serialize)]
pub struct FleetReport {
    pub machine: Machine,
    pub nats_server: String,
    /// The writer's `--fleet-ack`.
    pub ack: String,
    pub replicas: usize,
    /// Washington RGB-D views taught to the writer before the phases (the classify phases' known classes).
    pub taught_views: usize,
    pub learning: LearningPhase,
    pub classify: Vec<ClassifyPhase>,
    /// The fleet as each node reported it at the end of the run.
    pub nodes: Vec<NodeState>,
    /// Every node at the same position reported the same network hash.
    pub hashes_agree: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct LearningPhase {
    pub dataset: String,
    /// The schedule: requests per second and its length.
    pub offered_per_s: f64,
    pub seconds: f64,
    /// Requests answered 200 and the rate they were answered at over the phase.
    pub answered: usize,
    pub answered_per_s: f64,
    /// Requests answered otherwise (e.g. 503 `fleet_unconfirmed`) or failed in transport.
    pub failed: usize,
    /// `POST /v1/examples` wall time at the client.
    pub latency: Percentiles,
    /// How far behind its schedule the worst request was sent (the senders could not keep up if large).
    pub max_send_delay_ms: f64,
    pub replicas: Vec<ReplicaLag>,
    /// CPU seconds each process used over the phase.
    pub cpu: Vec<CpuUse>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ReplicaLag {
    pub node: String,
    /// The replica's own figures (`GET /v1/fleet` `lag_ms`: writer commit to applied here, its recent window).
    pub reported_p50_ms: Option<f64>,
    pub reported_p99_ms: Option<f64>,
    pub reported_samples: Option<u64>,
    /// Measured here: the writer's 200 to the first poll that saw the replica at the writer's position.
    pub measured: Option<Percentiles>,
    /// Answered learn requests the replica never reached within the catch-up timeout.
    pub unreached: usize,
    /// Position polls made during the phase.
    pub polls: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct ClassifyPhase {
    pub name: String,
    pub clients: usize,
    pub seconds: f64,
    pub requests_per_s: f64,
    pub latency: Percentiles,
    pub per_node: Vec<NodeThroughput>,
    pub cpu: Vec<CpuUse>,
}

#[derive(Debug, Clone, Serialize)]
pub struct NodeThroughput {
    pub node: String,
    pub requests_per_s: f64,
    pub latency: Percentiles,
}

#[derive(Debug, Clone, Serialize)]
pub struct CpuUse {
    pub process: String,
    pub cpu_s: f64,
    /// CPU seconds per wall second: 1.0 is one core busy throughout.
    pub cores: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct NodeState {
    pub node: String,
    pub role: String,
    pub position: u64,
    pub pending: u64,
    pub bootstraps: u64,
    pub hash_matched: u64,
    pub hash_mismatched: u64,
    pub diverged: bool,
    pub state_hash: Option<String>,
}

pub fn run(args: &BenchArgs, client: &ClientArgs) -> anyhow::Result<()> {
    let report = measure(args, client)?;
    print!("{}", report.render());
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// A node of the fleet under test.
struct Node {
    name: String,
    server: Server,
    pid: u32,
}

impl Node {
    fn client(&self) -> &Client {
        self.server.client()
    }
}

fn measure(args: &BenchArgs, client: &ClientArgs) -> anyhow::Result<FleetReport> {
    let mut machine = Machine::read();
    let (taught, queries) = super::crops(&args.dataset)?;
    let offered = (args.fleet_learn_rate * args.fleet_learn_seconds).round() as usize;
    anyhow::ensure!(
        offered > 0 && args.fleet_learn_rate > 0.0,
        "--fleet-learn-rate and --fleet-learn-seconds must be positive"
    );
    let examples = learn_crops(&args.fleet_learn_dataset, offered)?;
    eprintln!(
        "{} taught views and {} query crops from {}, {} learning views from {}",
        taught.len(),
        queries.len(),
        args.dataset.display(),
        examples.len(),
        args.fleet_learn_dataset.display()
    );

    let nats = NatsServer::start(&args.fleet_nats_server)?;
    eprintln!("{} on {}", nats.version(), nats.url());
    let mut launcher = Launcher::of_this_build(&args.model_dir, client)?;
    if let Some(exe) = &args.server_exe {
        launcher.exe = exe.clone();
    }
    let mut common = vec![
        format!("--inference-threads={}", args.inference_threads),
        format!("--inference-spinning={}", args.inference_spinning),
        format!("--fleet={}", nats.url()),
        format!("--fleet-name={FLEET_NAME}"),
    ];
    common.extend(args.serve_args.iter().cloned());
    let run_id = uuid::Uuid::new_v4().simple().to_string();
    let start = |role: &str, name: String| -> anyhow::Result<Node> {
        let mut extra = common.clone();
        extra.push(format!("--role={role}"));
        // The node's name doubles as the mark that finds its process among this one's children.
        let mark = format!("--fleet-node={name}");
        extra.push(mark.clone());
        if role == "writer" {
            extra.push(format!("--fleet-ack={}", args.fleet_ack));
        }
        eprintln!("starting {name} ({role})");
        // One seed for every node: whatever a replica replays draws the same numbers as the writer did.
        let server = Server::spawn_with(&launcher, 1, &extra)?;
        let pid = child_pid(&mark)
            .with_context(|| format!("finding the process of {name} among this one's children"))?;
        Ok(Node { name, server, pid })
    };
    let writer = start("writer", format!("writer-{}", &run_id[..8]))?;
    let mut replicas = Vec::new();
    for r in 1..=args.fleet_replicas {
        replicas.push(start("replica", format!("replica-{r}-{}", &run_id[..8]))?);
    }
    super::load::teach_examples(writer.client(), &taught)?;
    let target = position(writer.client())?;
    catch_up(&replicas, target)?;

    let mut processes: Vec<(String, u32)> = std::iter::once(&writer)
        .chain(&replicas)
        .map(|n| (n.name.clone(), n.pid))
        .collect();
    processes.push(("nats-server".into(), nats.pid()));
    processes.push(("bench (clients)".into(), std::process::id()));

    eprintln!(
        "learning: {offered} examples at {} /s",
        args.fleet_learn_rate
    );
    let learning = learning_phase(
        &writer,
        &replicas,
        &examples,
        args,
        &processes,
        &args.fleet_learn_dataset,
    )?;

    let everyone: Vec<&Node> = std::iter::once(&writer).chain(&replicas).collect();
    for node in &everyone {
        let robot = HttpRobot::new(node.client())?;
        for crop in queries.iter().take(WARM_UP_REQUESTS) {
            robot.classify(crop)?;
        }
    }
    let mut classify = Vec::new();
    for (name, targets) in [
        ("writer alone", vec![&writer]),
        ("writer + replicas", everyone.clone()),
    ] {
        let name = format!("http rgbd {} clients, {name}", args.clients);
        eprintln!("{name}");
        classify.push(classify_phase(
            &name,
            &targets,
            &queries,
            args.clients,
            args.seconds,
            &processes,
        )?);
    }

    let target = position(writer.client())?;
    catch_up(&replicas, target)?;
    let mut nodes = Vec::new();
    for node in &everyone {
        nodes.push(node_state(&fleet_state(node.client(), true)?, &node.name));
    }
    drop(everyone);
    let hashes_agree = nodes.windows(2).all(|w| {
        w[0].position == w[1].position
            && w[0].state_hash.is_some()
            && w[0].state_hash == w[1].state_hash
    });
    for node in replicas {
        node.server.stop()?;
    }
    writer.server.stop()?;
    drop(nats);
    machine.load_after = load_average();
    Ok(FleetReport {
        machine,
        nats_server: args.fleet_nats_server.display().to_string(),
        ack: args.fleet_ack.clone(),
        replicas: args.fleet_replicas,
        taught_views: taught.len(),
        learning,
        classify,
        nodes,
        hashes_agree,
    })
}

/// One answered learn request: when the writer answered and its position read right after.
struct Answered {
    at: Instant,
    position: u64,
}

/// Positions one replica was seen at, each with the first poll that saw it (ascending in both).
type Timeline = Vec<(Instant, u64)>;

fn learning_phase(
    writer: &Node,
    replicas: &[Node],
    examples: &[Example],
    args: &BenchArgs,
    processes: &[(String, u32)],
    dataset: &Path,
) -> anyhow::Result<LearningPhase> {
    let interval = Duration::from_secs_f64(1.0 / args.fleet_learn_rate);
    let total = examples.len();
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let answered = Mutex::new(Vec::<Answered>::with_capacity(total));
    let latencies = Mutex::new(Vec::<Duration>::with_capacity(total));
    let failed = AtomicUsize::new(0);
    let worst_delay = Mutex::new(Duration::ZERO);
    let cpu_before = cpu_snapshot(processes);
    let started = Instant::now();
    let (timelines, polls, elapsed) = std::thread::scope(|scope| -> anyhow::Result<_> {
        let pollers: Vec<_> = replicas
            .iter()
            .map(|r| {
                let (client, stop) = (r.client(), &stop);
                scope.spawn(move || poll_positions(client, stop))
            })
            .collect();
        let senders: Vec<_> = (0..LEARN_SENDERS)
            .map(|_| {
                let (next, answered, latencies, failed, worst_delay) =
                    (&next, &answered, &latencies, &failed, &worst_delay);
                scope.spawn(move || -> anyhow::Result<()> {
                    let client = writer.client().separate()?;
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        if k >= total {
                            return Ok(());
                        }
                        let due = started + interval * k as u32;
                        let now = Instant::now();
                        if due > now {
                            std::thread::sleep(due - now);
                        } else if let Ok(mut worst) = worst_delay.lock() {
                            *worst = (*worst).max(now - due);
                        }
                        let example = &examples[k];
                        let sent = Instant::now();
                        let learned = client.learn(
                            &example.category,
                            Some(&example.instance),
                            std::slice::from_ref(&example.crop),
                        );
                        if learned.is_err() {
                            failed.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                        let at = Instant::now();
                        // The writer's position as soon as it answered: this entry's stream sequence or a
                        // later one. Its publisher updates the figure after each run of records it sends,
                        // so while records queue up it may still show the one before; the lag measured for
                        // such an entry is then short by one record's replication.
                        let position = position(&client)?;
                        if let Ok(mut l) = latencies.lock() {
                            l.push(at - sent);
                        }
                        if let Ok(mut a) = answered.lock() {
                            a.push(Answered { at, position });
                        }
                    }
                })
            })
            .collect();
        let mut outcome = Ok(());
        for s in senders {
            let r = s
                .join()
                .unwrap_or_else(|_| bail!("a learn sender panicked"));
            if outcome.is_ok() {
                outcome = r;
            }
        }
        let elapsed = started.elapsed();
        // The replicas get to catch up with the last answer before the pollers stop.
        if outcome.is_ok() {
            outcome = position(writer.client()).and_then(|target| catch_up(replicas, target));
        }
        stop.store(true, Ordering::Relaxed);
        let mut timelines = Vec::new();
        let mut polls = Vec::new();
        for p in pollers {
            let (timeline, n) = p
                .join()
                .unwrap_or_else(|_| bail!("a position poller panicked"))?;
            timelines.push(timeline);
            polls.push(n);
        }
        outcome?;
        Ok((timelines, polls, elapsed))
    })?;
    let cpu = cpu_use(processes, &cpu_before, cpu_snapshot(processes), elapsed);
    let answered = answered
        .into_inner()
        .map_err(|_| anyhow::anyhow!("poisoned"))?;
    let latencies = latencies
        .into_inner()
        .map_err(|_| anyhow::anyhow!("poisoned"))?;
    let mut lags = Vec::new();
    for ((replica, timeline), polls) in replicas.iter().zip(&timelines).zip(polls) {
        let mut measured = Vec::with_capacity(answered.len());
        let mut unreached = 0;
        for a in &answered {
            let first = timeline.partition_point(|&(_, p)| p < a.position);
            match timeline.get(first) {
                Some(&(seen, _)) => measured.push(seen.saturating_duration_since(a.at)),
                None => unreached += 1,
            }
        }
        let state = fleet_state(replica.client(), false)?;
        let lag = &state["lag_ms"];
        lags.push(ReplicaLag {
            node: replica.name.clone(),
            reported_p50_ms: lag["p50"].as_f64(),
            reported_p99_ms: lag["p99"].as_f64(),
            reported_samples: lag["samples"].as_u64(),
            measured: Percentiles::of(&measured),
            unreached,
            polls,
        });
    }
    let worst = *worst_delay
        .lock()
        .map_err(|_| anyhow::anyhow!("poisoned"))?;
    Ok(LearningPhase {
        dataset: dataset.display().to_string(),
        offered_per_s: args.fleet_learn_rate,
        seconds: args.fleet_learn_seconds,
        answered: answered.len(),
        answered_per_s: answered.len() as f64 / elapsed.as_secs_f64(),
        failed: failed.into_inner(),
        latency: Percentiles::of(&latencies).context("no learn request was answered 200")?,
        max_send_delay_ms: worst.as_secs_f64() * 1e3,
        replicas: lags,
        cpu,
    })
}

/// Reads a replica's position every [`POLL_EVERY`] until `stop`; keeps the first poll of each new position.
fn poll_positions(client: &Client, stop: &AtomicBool) -> anyhow::Result<(Timeline, usize)> {
    let client = client.separate()?;
    let mut timeline: Timeline = Vec::new();
    let mut polls = 0;
    let mut due = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let seen = position(&client)?;
        let at = Instant::now();
        polls += 1;
        if timeline.last().is_none_or(|&(_, p)| seen > p) {
            timeline.push((at, seen));
        }
        due += POLL_EVERY;
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        } else {
            // A slow answer does not cause a burst of polls to make up for it.
            due = now;
        }
    }
    Ok((timeline, polls))
}

/// `clients` robots classifying for `seconds`, each sending its requests round-robin over `targets`.
fn classify_phase(
    name: &str,
    targets: &[&Node],
    queries: &[Example],
    clients: usize,
    seconds: f64,
    processes: &[(String, u32)],
) -> anyhow::Result<ClassifyPhase> {
    let cpu_before = cpu_snapshot(processes);
    let started = Instant::now();
    let results: Vec<anyhow::Result<Vec<(usize, Duration)>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..clients)
            .map(|c| {
                scope.spawn(move || -> anyhow::Result<Vec<(usize, Duration)>> {
                    let robots = targets
                        .iter()
                        .map(|t| HttpRobot::new(t.client()))
                        .collect::<anyhow::Result<Vec<_>>>()?;
                    let mut took = Vec::new();
                    let (mut i, mut t) = (c * 7, c);
                    while started.elapsed().as_secs_f64() < seconds {
                        let target = t % robots.len();
                        took.push((
                            target,
                            robots[target].classify(&queries[i % queries.len()])?.0,
                        ));
                        i += 1;
                        t += 1;
                    }
                    Ok(took)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| bail!("a client panicked")))
            .collect()
    });
    let elapsed = started.elapsed();
    let cpu = cpu_use(processes, &cpu_before, cpu_snapshot(processes), elapsed);
    let mut all = Vec::new();
    for r in results {
        all.extend(r?);
    }
    let wall = elapsed.as_secs_f64();
    let per_node = targets
        .iter()
        .enumerate()
        .map(|(n, node)| {
            let mine: Vec<Duration> = all
                .iter()
                .filter(|(t, _)| *t == n)
                .map(|&(_, d)| d)
                .collect();
            Ok(NodeThroughput {
                node: node.name.clone(),
                requests_per_s: mine.len() as f64 / wall,
                latency: Percentiles::of(&mine)
                    .with_context(|| format!("no request reached {}", node.name))?,
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let latencies: Vec<Duration> = all.iter().map(|&(_, d)| d).collect();
    Ok(ClassifyPhase {
        name: name.into(),
        clients,
        seconds: wall,
        requests_per_s: latencies.len() as f64 / wall,
        latency: Percentiles::of(&latencies).context("no requests")?,
        per_node,
        cpu,
    })
}

/// `GET /v1/fleet` of one node; `with_hash` adds the network's hash, a pass over the whole network the
/// position polls leave out so as not to load the node they measure.
fn fleet_state(client: &Client, with_hash: bool) -> anyhow::Result<Value> {
    let server = client.base();
    let body = client
        .fleet(with_hash)
        .with_context(|| format!("GET {server}/v1/fleet"))?;
    if body["enabled"] != true {
        bail!("{server} runs without --fleet: {body}");
    }
    Ok(body)
}

fn position(client: &Client) -> anyhow::Result<u64> {
    fleet_state(client, false)?["position"]
        .as_u64()
        .with_context(|| format!("{}/v1/fleet has no position", client.base()))
}

/// Waits until every replica's position reached `target`.
fn catch_up(replicas: &[Node], target: u64) -> anyhow::Result<()> {
    let started = Instant::now();
    for replica in replicas {
        loop {
            let at = position(replica.client())?;
            if at >= target {
                break;
            }
            if started.elapsed() > CATCH_UP_TIMEOUT {
                bail!(
                    "{} is at position {at} after {} s, the writer at {target}; log:\n{}",
                    replica.name,
                    CATCH_UP_TIMEOUT.as_secs(),
                    replica.server.log_tail()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    Ok(())
}

fn node_state(state: &Value, name: &str) -> NodeState {
    let n = |v: &Value| v.as_u64().unwrap_or(0);
    NodeState {
        node: name.into(),
        role: state["role"].as_str().unwrap_or("?").into(),
        position: n(&state["position"]),
        pending: n(&state["pending"]),
        bootstraps: n(&state["bootstraps"]),
        hash_matched: n(&state["hash_checks"]["matched"]),
        hash_mismatched: n(&state["hash_checks"]["mismatched"]),
        diverged: state["diverged"] == true,
        state_hash: state["state_hash"].as_str().map(str::to_string),
    }
}

/// `n` labelled views spread evenly over the dataset (every category and instance in turn), repeated if it
/// holds fewer.
fn learn_crops(root: &Path, n: usize) -> anyhow::Result<Vec<Example>> {
    if !root.is_dir() {
        bail!(
            "no dataset to learn from at {} (give --fleet-learn-dataset)",
            root.display()
        );
    }
    let views = dataset::scan(root, Subset::default())?;
    // A stride coprime with the number of views visits them all before repeating one.
    let stride = (1..)
        .map(|k| views.len() / 3 + k)
        .find(|&s| gcd(s, views.len()) == 1)
        .unwrap_or(1);
    (0..n)
        .map(|k| {
            let view = &views[(k * stride) % views.len()];
            Ok(Example {
                category: view.category.clone(),
                instance: view.instance.clone(),
                crop: lore_client::Crop::read(
                    &view.rgb,
                    view.depth.as_deref(),
                    view.mask.as_deref(),
                )?,
            })
        })
        .collect()
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// The child of this process whose command line holds the argument `mark`.
fn child_pid(mark: &str) -> Option<u32> {
    let me = std::process::id();
    std::fs::read_dir("/proc")
        .ok()?
        .flatten()
        .find_map(|entry| {
            let pid: u32 = entry.file_name().to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(entry.path().join("stat")).ok()?;
            // The command name in parentheses may hold spaces; the fields after its closing one do not.
            let ppid: u32 = stat
                .rsplit_once(')')?
                .1
                .split_whitespace()
                .nth(1)?
                .parse()
                .ok()?;
            let cmdline = std::fs::read(entry.path().join("cmdline")).ok()?;
            (ppid == me && cmdline.split(|&b| b == 0).any(|a| a == mark.as_bytes())).then_some(pid)
        })
}

/// User plus system CPU seconds a process has used so far.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // After the command name: state is field 3 of stat(5), utime 14 and stime 15.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf only reads a configuration value.
    let per_second = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    Some(
        ticks
            / if per_second > 0 {
                per_second as f64
            } else {
                100.0
            },
    )
}

fn cpu_snapshot(processes: &[(String, u32)]) -> Vec<Option<f64>> {
    processes.iter().map(|(_, pid)| cpu_seconds(*pid)).collect()
}

fn cpu_use(
    processes: &[(String, u32)],
    before: &[Option<f64>],
    after: Vec<Option<f64>>,
    wall: Duration,
) -> Vec<CpuUse> {
    processes
        .iter()
        .zip(before.iter().zip(after))
        .filter_map(|((name, _), (b, a))| {
            let used = a? - (*b)?;
            Some(CpuUse {
                process: name.clone(),
                cpu_s: used,
                cores: used / wall.as_secs_f64(),
            })
        })
        .collect()
}

impl FleetReport {
    /// The report as text, in the style of the classify benchmark's.
    pub fn render(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        let _ = writeln!(out, "{}", self.machine.summary());
        let _ = writeln!(
            out,
            "fleet: {} on loopback, one writer (ack {}), {} replicas, {} taught views\n",
            self.nats_server, self.ack, self.replicas, self.taught_views
        );
        let l = &self.learning;
        let _ = writeln!(
            out,
            "learning at {:.0} examples/s for {:.0} s (one view per POST /v1/examples, open loop, {})",
            l.offered_per_s, l.seconds, l.dataset
        );
        let _ = writeln!(
            out,
            "  answered {} ({:.1}/s), failed {}, worst send delay {:.1} ms",
            l.answered, l.answered_per_s, l.failed, l.max_send_delay_ms
        );
        let _ = writeln!(
            out,
            "  {:<30} {}",
            "learn request",
            latency_line(&l.latency)
        );
        for r in &l.replicas {
            let _ = writeln!(
                out,
                "  {:<30} reported by the replica: p50 {} ms  p99 {} ms  ({} samples)",
                r.node,
                opt(r.reported_p50_ms),
                opt(r.reported_p99_ms),
                r.reported_samples.map_or("-".into(), |s| s.to_string())
            );
            match &r.measured {
                Some(p) => {
                    let _ = writeln!(
                        out,
                        "  {:<30} measured here ({} polls): {}",
                        "",
                        r.polls,
                        latency_line(p)
                    );
                }
                None => {
                    let _ = writeln!(out, "  {:<30} measured here: no samples", "");
                }
            }
            if r.unreached > 0 {
                let _ = writeln!(
                    out,
                    "  {:<30} {} answered requests never reached",
                    "", r.unreached
                );
            }
        }
        cpu_lines(&mut out, &l.cpu);
        for p in &self.classify {
            let _ = writeln!(out, "\n{} ({:.1} s)", p.name, p.seconds);
            let _ = writeln!(
                out,
                "  {:<30} {}  {:>6.1} requests/s",
                "all",
                latency_line(&p.latency),
                p.requests_per_s
            );
            for n in &p.per_node {
                let _ = writeln!(
                    out,
                    "  {:<30} {}  {:>6.1} requests/s",
                    n.node,
                    latency_line(&n.latency),
                    n.requests_per_s
                );
            }
            cpu_lines(&mut out, &p.cpu);
        }
        let _ = writeln!(
            out,
            "\nnodes at the end (network hashes {})",
            if self.hashes_agree {
                "agree"
            } else {
                "DIFFER or positions differ"
            }
        );
        for n in &self.nodes {
            let _ = writeln!(
                out,
                "  {:<30} {:<8} position {:>6}  pending {:>4}  bootstraps {}  hash checks {} matched, {} mismatched{}",
                n.node,
                n.role,
                n.position,
                n.pending,
                n.bootstraps,
                n.hash_matched,
                n.hash_mismatched,
                if n.diverged { "  DIVERGED" } else { "" }
            );
        }
        out
    }
}

fn cpu_lines(out: &mut String, cpu: &[CpuUse]) {
    use std::fmt::Write;
    let total: f64 = cpu.iter().map(|c| c.cores).sum();
    let _ = writeln!(
        out,
        "  CPU (cores busy on average; {} available, {:.2} used in all):",
        std::thread::available_parallelism().map_or(1, usize::from),
        total
    );
    for c in cpu {
        let _ = writeln!(
            out,
            "    {:<28} {:>7.2} s  {:>5.2} cores",
            c.process, c.cpu_s, c.cores
        );
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

fn latency_line(p: &Percentiles) -> String {
    format!(
        "n {:>5}  p50 {:>6.2} ms  p90 {:>6.2} ms  p99 {:>6.2} ms  max {:>7.2} ms",
        p.n, p.p50_ms, p.p90_ms, p.p99_ms, p.max_ms
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_of_this_process_is_read() {
        let me = cpu_seconds(std::process::id()).unwrap();
        assert!(me >= 0.0);
    }

    #[test]
    fn a_coprime_stride_visits_every_view() {
        let len = 12;
        let stride = (1..)
            .map(|k| len / 3 + k)
            .find(|&s| gcd(s, len) == 1)
            .unwrap();
        let seen: std::collections::BTreeSet<usize> =
            (0..len).map(|k| (k * stride) % len).collect();
        assert_eq!(seen.len(), len);
    }
}
