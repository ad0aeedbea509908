//! A real `lore serve` started for a test, a benchmark or one network of the evaluation, or a running
//! one given by address.
//!
//! A spawned server listens on ephemeral ports; its addresses are read from its log, as an operator
//! would, because port 0 is only resolved once the socket is bound. It runs on a data directory it is
//! given, or on a fresh one of its own that is removed with it, so protocols that need a new network per
//! run or fold never see each other's classes.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

use crate::http::Client;
use crate::ClientArgs;

/// How long a fresh server may take to bind and load its model.
const START_TIMEOUT: Duration = Duration::from_secs(120);
/// Log lines shown to explain a server that failed.
const LOG_TAIL: usize = 40;

/// How servers are started, and how their clients reach them.
#[derive(Debug, Clone)]
pub struct Launcher {
    pub exe: PathBuf,
    pub model_dir: PathBuf,
    /// The TLS files and key of the clients of the servers started.
    pub client: ClientArgs,
    /// Environment set for the servers on top of this process's.
    pub envs: Vec<(String, String)>,
    /// Variables of this process's environment the servers do not inherit.
    pub envs_removed: Vec<String>,
    /// Log lines kept per server; `None` keeps them all, for tests that read the whole log.
    pub log_lines: Option<usize>,
}

impl Launcher {
    /// Servers of the `lore` binary of this build (see [`lore_binary`]), so the client and the server
    /// under test are one build; their clients use `client`'s files and key. Only the last lines of
    /// each log are kept: a long evaluation's server logs a lot.
    pub fn of_this_build(model_dir: &Path, client: &ClientArgs) -> anyhow::Result<Self> {
        Ok(Self {
            exe: lore_binary()?,
            model_dir: model_dir.to_path_buf(),
            client: client.clone(),
            envs: Vec::new(),
            envs_removed: Vec::new(),
            log_lines: Some(LOG_TAIL),
        })
    }

    /// Servers of this build on the repository's model (see [`crate::locations`]), keeping their whole
    /// logs and reached without TLS or key. A configuration file named by the environment would change
    /// the server under test, so they do not see one.
    pub fn for_tests() -> anyhow::Result<Self> {
        Ok(Self {
            log_lines: None,
            envs_removed: vec!["LORE_CONFIG".into()],
            ..Self::of_this_build(&crate::locations::model_dir(), &ClientArgs::default())?
        })
    }
}

/// The `lore` server binary: `LORE_BIN` if set, else the one Cargo built beside the running program
/// (`target/<profile>/lore`; a test binary runs from `target/<profile>/deps/`).
pub fn lore_binary() -> anyhow::Result<PathBuf> {
    if let Some(path) = std::env::var_os("LORE_BIN") {
        return Ok(PathBuf::from(path));
    }
    let exe = std::env::current_exe().context("locating the running program")?;
    let mut dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    if dir.file_name().is_some_and(|n| n == "deps") {
        dir.pop();
    }
    let lore = dir.join(format!("lore{}", std::env::consts::EXE_SUFFIX));
    if !lore.is_file() {
        bail!(
            "no lore server binary at {} (build it with `cargo build --release`, or set LORE_BIN)",
            lore.display()
        );
    }
    Ok(lore)
}

/// A spawned server's data directory.
#[derive(Debug, Clone)]
enum DataDir {
    /// Given by the caller, who may start another server on it afterwards.
    Given(PathBuf),
    /// Made for this server, removed when it stops.
    Own(PathBuf),
}

impl DataDir {
    fn path(&self) -> &Path {
        match self {
            DataDir::Given(p) | DataDir::Own(p) => p,
        }
    }
}

/// What a spawned server needs to be started again on the same data.
struct Spawned {
    launcher: Launcher,
    args: Vec<String>,
    data_dir: DataDir,
    /// Whether starting waits for `/readyz`; a server that must not get ready (a fleet member without
    /// its fleet, HTTPS the probe cannot reach) is only waited for until it names its addresses.
    wait_ready: bool,
}

pub struct Server {
    client: Client,
    http: Option<SocketAddr>,
    grpc: Option<SocketAddr>,
    child: Option<Child>,
    log: Arc<Mutex<VecDeque<String>>>,
    spawned: Option<Spawned>,
}

impl Server {
    /// `lore serve` on a fresh data directory, once ready; `seed` is the server's `--seed`, so a run's
    /// randomised server steps are reproducible too.
    pub fn spawn(launcher: &Launcher, seed: u64) -> anyhow::Result<Self> {
        Self::spawn_with(launcher, seed, &[])
    }

    /// As [`spawn`](Self::spawn), with more `lore serve` flags.
    pub fn spawn_with(launcher: &Launcher, seed: u64, extra: &[String]) -> anyhow::Result<Self> {
        let data_dir = std::env::temp_dir().join(format!("lore-robot-{}", uuid::Uuid::new_v4()));
        std::fs::create_dir(&data_dir)
            .with_context(|| format!("creating {}", data_dir.display()))?;
        let mut args = vec![
            "--seed".to_string(),
            seed.to_string(),
            "--log-format".into(),
            "text".into(),
        ];
        args.extend_from_slice(extra);
        Self::launch(launcher, DataDir::Own(data_dir), args, true)
    }

    /// `lore serve` of this build with `args` on `data_dir`, which outlives it; returns once the server
    /// has named its addresses, ready or not.
    pub fn start(data_dir: &Path, args: &[&str]) -> anyhow::Result<Self> {
        Self::start_with_env(data_dir, args, &[])
    }

    /// As [`start`](Self::start), with more environment for the server.
    pub fn start_with_env(
        data_dir: &Path,
        args: &[&str],
        envs: &[(&str, &str)],
    ) -> anyhow::Result<Self> {
        let mut launcher = Launcher::for_tests()?;
        launcher
            .envs
            .extend(envs.iter().map(|(k, v)| (k.to_string(), v.to_string())));
        Self::launch(
            &launcher,
            DataDir::Given(data_dir.to_path_buf()),
            args.iter().map(|a| a.to_string()).collect(),
            false,
        )
    }

    fn launch(
        launcher: &Launcher,
        data_dir: DataDir,
        args: Vec<String>,
        wait_ready: bool,
    ) -> anyhow::Result<Self> {
        let mut server = Self {
            client: launcher.client.client("http://127.0.0.1")?,
            http: None,
            grpc: None,
            child: None,
            log: Arc::default(),
            spawned: Some(Spawned {
                launcher: launcher.clone(),
                args,
                data_dir,
                wait_ready,
            }),
        };
        server.run()?;
        Ok(server)
    }

    /// A running server, reached with `client`'s files and key; it must be ready.
    pub fn external(url: &str, client: &ClientArgs) -> anyhow::Result<Self> {
        let server = Self {
            client: client.client(url)?,
            http: None,
            grpc: None,
            child: None,
            log: Arc::default(),
            spawned: None,
        };
        if !server.client.ready() {
            bail!("{} does not answer /readyz with 200", server.base_url());
        }
        Ok(server)
    }

    /// Starts `lore serve` on this server's data directory and waits until it has named both addresses
    /// (and is ready, if it should be).
    fn run(&mut self) -> anyhow::Result<()> {
        let Some(spawned) = &self.spawned else {
            bail!("a running server given by address cannot be started");
        };
        let launcher = &spawned.launcher;
        let mut command = Command::new(&launcher.exe);
        command
            .arg("serve")
            .arg("--data-dir")
            .arg(spawned.data_dir.path())
            .args(["--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0"])
            .arg("--model-dir")
            .arg(&launcher.model_dir)
            .args(&spawned.args)
            // The address lines are logged at info; a stricter inherited filter would hide them.
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        // Removed before the launcher's own are set, which may name the same variables.
        for name in &launcher.envs_removed {
            command.env_remove(name);
        }
        command.envs(launcher.envs.iter().map(|(k, v)| (k, v)));
        let mut child = command
            .spawn()
            .with_context(|| format!("starting {} serve", launcher.exe.display()))?;
        let stderr = child.stderr.take().context("the server's stderr")?;
        self.child = Some(child);
        // A fresh log: the old reader thread may still hold the old one.
        self.log = Arc::default();
        let (tx, rx) = mpsc::channel();
        let sink = self.log.clone();
        let limit = launcher.log_lines;
        // Drains the log for the server's whole life: a full pipe would block its logging.
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                for which in ["http", "grpc"] {
                    if let Some(addr) = listening_addr(&line, which) {
                        let _ = tx.send((which, addr));
                    }
                }
                if let Ok(mut log) = sink.lock() {
                    if limit.is_some_and(|n| log.len() >= n) {
                        log.pop_front();
                    }
                    log.push_back(line);
                }
            }
        });
        let wait_ready = spawned.wait_ready;
        (self.http, self.grpc) = (None, None);
        let deadline = Instant::now() + START_TIMEOUT;
        while self.http.is_none() || self.grpc.is_none() {
            match rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(("http", addr)) => self.http = Some(addr),
                Ok((_, addr)) => self.grpc = Some(addr),
                Err(_) => {
                    let log = self.log();
                    self.stop_process();
                    bail!(
                        "the server did not report its addresses within {} s; log:\n{log}",
                        START_TIMEOUT.as_secs()
                    );
                }
            }
        }
        self.client = self.client.at(&format!("http://{}", self.http_addr()));
        if wait_ready {
            self.wait_ready()?;
        }
        Ok(())
    }

    fn wait_ready(&mut self) -> anyhow::Result<()> {
        let started = Instant::now();
        while !self.client.ready() {
            if let Some(status) = self
                .child
                .as_mut()
                .and_then(|c| c.try_wait().ok().flatten())
            {
                bail!("the server exited ({status}); log:\n{}", self.log_tail());
            }
            if started.elapsed() > START_TIMEOUT {
                bail!(
                    "{} not ready within {} s; log:\n{}",
                    self.base_url(),
                    START_TIMEOUT.as_secs(),
                    self.log_tail()
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Ok(())
    }

    /// The client of this server, with its launcher's files and key.
    pub fn client(&self) -> &Client {
        &self.client
    }

    /// `http://ADDR` of this server.
    pub fn base_url(&self) -> &str {
        self.client.base()
    }

    /// `path` on this server.
    pub fn url(&self, path: &str) -> String {
        self.client.url(path)
    }

    /// The HTTP address of a spawned server.
    pub fn http_addr(&self) -> SocketAddr {
        self.http
            .expect("a spawned server has named its HTTP address")
    }

    /// The gRPC address of a spawned server.
    pub fn grpc_addr(&self) -> SocketAddr {
        self.grpc
            .expect("a spawned server has named its gRPC address")
    }

    /// The gRPC endpoint (`http://ADDR`) of a spawned server; a running server given by address does not
    /// say where its gRPC listens.
    pub fn grpc_url(&self) -> Option<String> {
        self.grpc.map(|addr| format!("http://{addr}"))
    }

    pub fn spawned(&self) -> bool {
        self.spawned.is_some()
    }

    /// The process id of a spawned server (0 once it stopped).
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// Every log line kept (see [`Launcher::log_lines`]).
    pub fn log(&self) -> String {
        self.log
            .lock()
            .map(|l| l.iter().cloned().collect::<Vec<_>>().join("\n"))
            .unwrap_or_default()
    }

    /// The last lines the server logged, for error messages.
    pub fn log_tail(&self) -> String {
        self.log
            .lock()
            .map(|l| {
                let skip = l.len().saturating_sub(LOG_TAIL);
                l.iter().skip(skip).cloned().collect::<Vec<_>>().join("\n")
            })
            .unwrap_or_default()
    }

    /// The server's resident memory (`VmRSS` of `/proc/<pid>/status`), in bytes.
    pub fn resident_bytes(&self) -> anyhow::Result<u64> {
        let pid = self.pid();
        let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
            .with_context(|| format!("reading /proc/{pid}/status"))?;
        let kib: u64 = status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .context("no VmRSS in /proc/<pid>/status")?;
        Ok(kib * 1024)
    }

    /// Kills the spawned server with SIGKILL, as a power cut or the OOM killer would (no graceful
    /// shutdown, nothing flushed on the way out), and starts it again on the same data directory.
    /// Its ports are ephemeral, so its addresses change.
    pub fn kill_and_restart(&mut self) -> anyhow::Result<()> {
        let Some(mut child) = self.child.take() else {
            bail!("only a spawned server can be killed and restarted");
        };
        // `Child::kill` is SIGKILL on Unix.
        child.kill().context("killing the server")?;
        child.wait().context("waiting for the killed server")?;
        self.run()
    }

    /// A graceful stop (SIGTERM), waited for; whether the server exited successfully. Its data stays.
    pub fn terminate(mut self) -> bool {
        let Some(mut child) = self.child.take() else {
            return false;
        };
        let _ = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status();
        child.wait().is_ok_and(|s| s.success())
    }

    /// A crash: SIGKILL, no chance to flush. Its data stays.
    pub fn kill(mut self) {
        self.stop_process();
    }

    fn stop_process(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// Stops a spawned server and removes a data directory of its own; a running server is left alone.
    pub fn stop(mut self) -> anyhow::Result<()> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> anyhow::Result<()> {
        // Nothing it holds is needed afterwards, so there is no point in a graceful stop.
        self.stop_process();
        if let Some(Spawned {
            data_dir: DataDir::Own(dir),
            ..
        }) = self.spawned.take()
        {
            std::fs::remove_dir_all(&dir).with_context(|| format!("removing {}", dir.display()))?;
        }
        Ok(())
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// The address in a "lore http listening on ADDR" line (`which`: `http` or `grpc`), text or JSON: the
/// address runs until the first character that cannot be part of it.
pub fn listening_addr(line: &str, which: &str) -> Option<SocketAddr> {
    let marker = format!("lore {which} listening on ");
    let start = line.find(&marker)? + marker.len();
    let rest = &line[start..];
    let end = rest
        .find(|c: char| !(c.is_ascii_hexdigit() || matches!(c, '.' | ':' | '[' | ']')))
        .unwrap_or(rest.len());
    rest[..end].parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_are_read_from_text_and_json_logs() {
        let text = "2026-01-01T00:00:00Z  INFO lore::api::server: lore http listening on 127.0.0.1:46291 addr=127.0.0.1:46291";
        assert_eq!(
            listening_addr(text, "http"),
            Some("127.0.0.1:46291".parse().unwrap())
        );
        let json = r#"{"message":"lore http listening on [::1]:8080","addr":"[::1]:8080"}"#;
        assert_eq!(
            listening_addr(json, "http"),
            Some("[::1]:8080".parse().unwrap())
        );
        assert_eq!(listening_addr(text, "grpc"), None);
    }
}
