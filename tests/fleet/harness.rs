//! The fleet's test harness: a real `nats-server` with JetStream on a free loopback port and its own store,
//! `lore serve` processes joined to it as a writer or replicas, and polling of `GET /v1/fleet` with the last
//! answer shown when a wait runs out.

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use reqwest::blocking::Client;
use serde_json::{json, Value};

use crate::common::{self, Server};

/// How long a replica may take to apply what the writer acknowledged (two cores shared with other builds).
pub const CONVERGE: Duration = Duration::from_secs(90);

/// One fleet test at a time: each runs a NATS server and several servers with the feature model, and
/// waits measured in seconds turn flaky when two cores run all of them at once.
pub fn exclusive() -> MutexGuard<'static, ()> {
    static ONE: Mutex<()> = Mutex::new(());
    ONE.lock().unwrap_or_else(PoisonError::into_inner)
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A real `nats-server` with JetStream. It keeps its port and store directory across `kill` and
/// `restart`, as a server restarted by its supervisor would.
pub struct Nats {
    binary: PathBuf,
    child: Option<Child>,
    pub port: u16,
    store: tempfile::TempDir,
    log: Arc<Mutex<Vec<String>>>,
}

impl Nats {
    /// A running server, or `None` (with the reason printed) when `nats-server` is not installed; with
    /// `LORE_REQUIRE_NATS=1` a missing server fails the test instead.
    pub fn start() -> Option<Self> {
        let Some(binary) = lore_client::nats::installed() else {
            let message = format!(
                "skipping: nats-server not found ({}; install Debian's nats-server or set \
                 LORE_NATS_SERVER to its path)",
                std::env::var("LORE_NATS_SERVER")
                    .map(|p| format!("LORE_NATS_SERVER={p} is no file"))
                    .unwrap_or_else(|_| "not on PATH".into())
            );
            assert!(
                std::env::var("LORE_REQUIRE_NATS").as_deref() != Ok("1"),
                "LORE_REQUIRE_NATS=1 but {}",
                message.trim_start_matches("skipping: ")
            );
            eprintln!("{message}");
            return None;
        };
        let mut nats = Self {
            binary,
            child: None,
            port: free_port(),
            store: tempfile::tempdir().unwrap(),
            log: Arc::new(Mutex::new(Vec::new())),
        };
        nats.spawn();
        Some(nats)
    }

    pub fn url(&self) -> String {
        format!("nats://127.0.0.1:{}", self.port)
    }

    fn spawn(&mut self) {
        let mut child = Command::new(&self.binary)
            .args(["-js", "-a", "127.0.0.1", "-p", &self.port.to_string()])
            .arg("-sd")
            .arg(self.store.path())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{} does not start: {e}", self.binary.display()));
        let stderr = child.stderr.take().unwrap();
        let sink = self.log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                sink.lock().unwrap().push(line);
            }
        });
        let addr: SocketAddr = ([127, 0, 0, 1], self.port).into();
        let deadline = Instant::now() + Duration::from_secs(20);
        while TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err() {
            if let Some(status) = child.try_wait().unwrap() {
                panic!(
                    "nats-server exited ({status}) before accepting connections on {addr}:\n{}",
                    self.log.lock().unwrap().join("\n")
                );
            }
            assert!(
                Instant::now() < deadline,
                "nats-server does not accept connections on {addr}:\n{}",
                self.log.lock().unwrap().join("\n")
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        self.child = Some(child);
    }

    /// A crash: SIGKILL, no chance to flush or say goodbye to clients.
    pub fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// Starts again on the same port over the same store.
    pub fn restart(&mut self) {
        assert!(self.child.is_none(), "restart follows kill");
        self.spawn();
    }
}

impl Drop for Nats {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The flags that join a server to the fleet `name` on `nats` as `node`.
pub fn fleet_args(nats: &Nats, name: &str, role: &str, node: &str) -> Vec<String> {
    lore_client::nats::member_args(&nats.url(), name, role, node)
}

/// A fleet name of its own per test, so no two tests could share a stream even on one server.
pub fn fleet_name(test: &str) -> String {
    format!("{test}{}", std::process::id())
}

/// `lore serve` over `data_dir` joined to the fleet, with `extra` flags after the fleet's.
pub fn start_node(
    nats: &Nats,
    name: &str,
    role: &str,
    node: &str,
    data_dir: &Path,
    extra: &[&str],
) -> Server {
    let mut args = fleet_args(nats, name, role, node);
    args.extend(extra.iter().map(|s| s.to_string()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    Server::start(data_dir, &args).expect("lore starts")
}

pub fn client() -> Client {
    Client::builder()
        .timeout(Duration::from_secs(120))
        .build()
        .unwrap()
}

/// `GET path`: status and body (JSON, or the text as a string when it is not JSON).
pub fn get(http: &Client, node: &Server, path: &str) -> (u16, Value) {
    let response = http
        .get(node.url(path))
        .send()
        .unwrap_or_else(|e| panic!("GET {path}: {e}"));
    let status = response.status().as_u16();
    let text = response.text().unwrap_or_default();
    (
        status,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

/// `GET /v1/fleet`, which must answer 200.
pub fn fleet(http: &Client, node: &Server) -> Value {
    let (status, body) = get(http, node, "/v1/fleet");
    assert_eq!(status, 200, "GET /v1/fleet: {body}");
    body
}

/// `GET /v1/fleet?hash=false`: the same without the network hash, which costs a pass over the network; for
/// polling.
pub fn fleet_brief(http: &Client, node: &Server) -> Value {
    let (status, body) = get(http, node, "/v1/fleet?hash=false");
    assert_eq!(status, 200, "GET /v1/fleet?hash=false: {body}");
    body
}

/// Polls `probe` until it returns `Ok`; past `timeout` panics with `what` and the last state `probe` saw.
pub fn wait_until<T>(
    what: &str,
    timeout: Duration,
    mut probe: impl FnMut() -> Result<T, Value>,
) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        match probe() {
            Ok(value) => return value,
            Err(last) => assert!(
                Instant::now() < deadline,
                "timed out after {} s waiting for {what}; last seen:\n{}",
                timeout.as_secs(),
                serde_json::to_string_pretty(&last).unwrap()
            ),
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Polls `GET /v1/fleet?hash=false` of `node` until `predicate` holds, and returns that answer.
pub fn wait_fleet(
    http: &Client,
    node: &Server,
    what: &str,
    timeout: Duration,
    predicate: impl Fn(&Value) -> bool,
) -> Value {
    wait_until(what, timeout, || {
        let state = fleet_brief(http, node);
        if predicate(&state) {
            Ok(state)
        } else {
            Err(state)
        }
    })
}

/// Waits until the writer has nothing unacknowledged and every replica applied exactly what the writer
/// acknowledged, with the same network; returns the writer's `/v1/fleet` at that point.
pub fn converge(http: &Client, writer: &Server, replicas: &[&Server]) -> Value {
    wait_until(
        "the replicas to reach the writer's position and state hash",
        CONVERGE,
        || {
            let lead = fleet_brief(http, writer);
            let followers: Vec<Value> = replicas.iter().map(|r| fleet_brief(http, r)).collect();
            let caught_up = lead["pending"] == 0
                && lead["position"].is_u64()
                && followers
                    .iter()
                    .all(|f| f["position"] == lead["position"] && f["pending"] == 0);
            if !caught_up {
                return Err(json!({ "writer": lead, "replicas": followers }));
            }
            // Positions agree: compare the networks. A write between the reads makes them disagree for a
            // moment, so the writer is read again last.
            let followers: Vec<Value> = replicas.iter().map(|r| fleet(http, r)).collect();
            let lead = fleet(http, writer);
            if lead["state_hash"].is_string()
                && followers.iter().all(|f| {
                    f["position"] == lead["position"] && f["state_hash"] == lead["state_hash"]
                })
            {
                Ok(lead)
            } else {
                Err(json!({ "writer": lead, "replicas": followers }))
            }
        },
    )
}

/// Settles every node's held-out model, then waits for convergence again in case settling wrote anything.
pub fn settle_all(http: &Client, writer: &Server, replicas: &[&Server]) -> Value {
    writer.client().settle().unwrap();
    converge(http, writer, replicas);
    for replica in replicas {
        replica.client().settle().unwrap();
    }
    converge(http, writer, replicas)
}

/// `POST /v1/examples` of RGB files under one label: status and body.
pub fn post_examples(
    http: &Client,
    node: &Server,
    category: &str,
    instance: &str,
    files: &[PathBuf],
) -> (u16, Value) {
    let form = common::rgb_form(files)
        .text("category", category.to_string())
        .text("instance", instance.to_string());
    let response = http
        .post(node.url("/v1/examples"))
        .multipart(form)
        .send()
        .unwrap();
    let status = response.status().as_u16();
    let text = response.text().unwrap_or_default();
    (
        status,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    )
}

/// `POST /v1/examples` that must be taken: one learned vector (journal entry) per file.
pub fn learn(node: &Server, category: &str, instance: &str, files: &[PathBuf]) {
    let body = node
        .client()
        .learn(category, Some(instance), &common::rgb_crops(files))
        .unwrap_or_else(|e| panic!("POST /v1/examples ({category}/{instance}): {e:#}"));
    assert_eq!(
        body["results"].as_array().map(Vec::len),
        Some(files.len()),
        "{body}"
    );
}

/// What a classification says about the crop, without what differs from call to call (timings, the steps
/// taken, the id of a queue entry).
pub fn answer(classification: &Value) -> Value {
    let mut kept = serde_json::Map::new();
    for field in [
        "category",
        "instance",
        "confidence",
        "instance_confidence",
        "unknown",
        "unknown_score",
        "new_instance",
        "new_instance_score",
        "top_k",
        "top_k_instances",
        "compared_on",
    ] {
        kept.insert(
            field.to_string(),
            classification.get(field).cloned().unwrap_or(Value::Null),
        );
    }
    Value::Object(kept)
}

/// The answers of `node` to `files`, each reduced by `answer`.
pub fn classify_all(node: &Server, files: &[PathBuf]) -> Vec<Value> {
    files
        .iter()
        .map(|f| answer(&node.client().classify_file(f).unwrap()))
        .collect()
}

/// The learner's figures that the network's state determines.
pub fn learned_figures(stats: &Value) -> Value {
    json!({
        "classes": stats["classes"],
        "labels": stats["labels"],
        "nodes": stats["nodes"],
        "edges": stats["edges"],
        "stored_views": stats["stored_views"],
        "inputs_learned": stats["inputs_learned"],
    })
}

/// Views to learn under one label: category, instance, files.
pub type Lesson = (String, String, Vec<PathBuf>);

/// A training set: for each `(category, instance)`, the views at `train` positions; plus the held-back
/// views at `test` positions. ETH-80 has 41 views per instance, in name order.
pub fn eth80_split(
    objects: &[(&str, &str)],
    train: impl Fn(usize) -> bool,
    test: impl Fn(usize) -> bool,
) -> (Vec<Lesson>, Vec<PathBuf>) {
    let mut taught = Vec::new();
    let mut held_back = Vec::new();
    for (category, instance) in objects {
        let views = common::eth80_views(category, instance);
        assert!(
            !views.is_empty(),
            "no views of {category}/{instance} in ETH-80"
        );
        let picked: Vec<PathBuf> = views
            .iter()
            .enumerate()
            .filter(|(i, _)| train(*i))
            .map(|(_, v)| v.clone())
            .collect();
        held_back.extend(
            views
                .iter()
                .enumerate()
                .filter(|(i, _)| test(*i))
                .map(|(_, v)| v.clone()),
        );
        taught.push((category.to_string(), instance.to_string(), picked));
    }
    (taught, held_back)
}

/// `lore serve` as a plain child process, for a server expected to refuse to start: its exit status and
/// everything it wrote to stderr, once it exits (killed and failed past `timeout`).
pub fn run_to_exit(
    data_dir: &Path,
    extra_args: &[String],
    timeout: Duration,
) -> (ExitStatus, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lore"))
        .arg("serve")
        .arg("--data-dir")
        .arg(data_dir)
        .args(["--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0"])
        .arg("--model-dir")
        .arg(common::model_dir())
        .args(extra_args)
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .env_remove("LORE_CONFIG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the lore binary starts");
    let output = Arc::new(Mutex::new(String::new()));
    let readers: Vec<_> = [
        Box::new(child.stderr.take().unwrap()) as Box<dyn std::io::Read + Send>,
        Box::new(child.stdout.take().unwrap()),
    ]
    .into_iter()
    .map(|stream| {
        let sink = output.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stream).lines().map_while(Result::ok) {
                let mut text = sink.lock().unwrap();
                text.push_str(&line);
                text.push('\n');
            }
        })
    })
    .collect();
    let deadline = Instant::now() + timeout;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "lore serve still runs after {} s; output:\n{}",
                timeout.as_secs(),
                output.lock().unwrap()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    for reader in readers {
        let _ = reader.join();
    }
    let text = output.lock().unwrap().clone();
    (status, text)
}
