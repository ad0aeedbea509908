//! The server under test: a fresh `lore serve` started for one network, or a running one given by
//! address.
//!
//! A fresh server gets its own empty data directory and ephemeral ports, so protocols that need a new
//! network per run or fold never see each other's classes. Its HTTP address is read from its log, as
//! an operator would, because port 0 is only resolved once the socket is bound.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

/// How long a fresh server may take to bind and load its model.
const START_TIMEOUT: Duration = Duration::from_secs(120);
/// Log lines kept to explain a server that failed.
const LOG_TAIL: usize = 40;

/// How fresh servers are started.
#[derive(Debug, Clone)]
pub struct Launcher {
    pub exe: PathBuf,
    pub model_dir: PathBuf,
}

impl Launcher {
    /// Servers of the `lore` binary of this build (see [`lore_binary`]), so the client and the server
    /// under test are one build.
    pub fn of_this_build(model_dir: &Path) -> anyhow::Result<Self> {
        Ok(Self {
            exe: lore_binary()?,
            model_dir: model_dir.to_path_buf(),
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

pub struct Server {
    url: String,
    grpc: Arc<Mutex<Option<SocketAddr>>>,
    child: Option<Child>,
    data_dir: Option<PathBuf>,
    log: Arc<Mutex<VecDeque<String>>>,
    /// How a spawned server was started, to start it again on the same data.
    relaunch: Option<(Launcher, u64, Vec<String>)>,
}

impl Server {
    /// Starts `lore serve` on an empty data directory; `seed` is the server's `--seed`, so a run's
    /// randomised server steps are reproducible too.
    pub fn spawn(launcher: &Launcher, seed: u64) -> anyhow::Result<Self> {
        Self::spawn_with(launcher, seed, &[])
    }

    /// As [`spawn`](Self::spawn), with more `lore serve` flags.
    pub fn spawn_with(launcher: &Launcher, seed: u64, extra: &[String]) -> anyhow::Result<Self> {
        let data_dir = std::env::temp_dir().join(format!("lore-robot-{}", uuid::Uuid::new_v4()));
        std::fs::create_dir(&data_dir)
            .with_context(|| format!("creating {}", data_dir.display()))?;
        let mut server = Self {
            url: String::new(),
            grpc: Arc::new(Mutex::new(None)),
            child: None,
            data_dir: Some(data_dir),
            log: Arc::new(Mutex::new(VecDeque::with_capacity(LOG_TAIL))),
            relaunch: Some((launcher.clone(), seed, extra.to_vec())),
        };
        server.start()?;
        Ok(server)
    }

    /// Kills the spawned server with SIGKILL, as a power cut or the OOM killer would (no graceful
    /// shutdown, nothing flushed on the way out), and starts it again on the same data directory.
    /// Its ports are ephemeral, so [`url`](Self::url) changes.
    pub fn kill_and_restart(&mut self) -> anyhow::Result<()> {
        let Some(mut child) = self.child.take() else {
            bail!("only a spawned server can be killed and restarted");
        };
        // `Child::kill` is SIGKILL on Unix.
        child.kill().context("killing the server")?;
        child.wait().context("waiting for the killed server")?;
        self.start()
    }

    /// Starts `lore serve` on this server's data directory and waits until it is ready.
    fn start(&mut self) -> anyhow::Result<()> {
        let (Some((launcher, seed, extra)), Some(data_dir)) =
            (self.relaunch.clone(), self.data_dir.clone())
        else {
            bail!("a running server given by address cannot be started");
        };
        // A fresh log and gRPC slot: the old reader thread may still hold the old ones.
        self.grpc = Arc::new(Mutex::new(None));
        self.log = Arc::new(Mutex::new(VecDeque::with_capacity(LOG_TAIL)));
        let mut command = Command::new(&launcher.exe);
        command
            .arg("serve")
            .arg("--data-dir")
            .arg(&data_dir)
            .args(["--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0"])
            .arg("--model-dir")
            .arg(&launcher.model_dir)
            .args(["--seed", &seed.to_string(), "--log-format", "text"])
            .args(&extra)
            // The address line is logged at info; a stricter inherited filter would hide it.
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let server = self;
        let mut child = command
            .spawn()
            .with_context(|| format!("starting {} serve", launcher.exe.display()))?;
        let stderr = child.stderr.take().context("the server's stderr")?;
        server.child = Some(child);
        let (tx, rx) = mpsc::channel();
        let sink = server.log.clone();
        let grpc = server.grpc.clone();
        // Drains the log for the server's whole life: a full pipe would block its logging.
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(addr) = listening_addr(&line, "http") {
                    let _ = tx.send(addr);
                }
                if let Some(addr) = listening_addr(&line, "grpc") {
                    if let Ok(mut slot) = grpc.lock() {
                        *slot = Some(addr);
                    }
                }
                if let Ok(mut tail) = sink.lock() {
                    if tail.len() == LOG_TAIL {
                        tail.pop_front();
                    }
                    tail.push_back(line);
                }
            }
        });
        let addr = match rx.recv_timeout(START_TIMEOUT) {
            Ok(addr) => addr,
            Err(_) => bail!(
                "the server did not report its HTTP address within {} s; log:\n{}",
                START_TIMEOUT.as_secs(),
                server.log_tail()
            ),
        };
        server.url = format!("http://{addr}");
        server.wait_ready()
    }

    /// A running server; it must be ready.
    pub fn external(url: &str) -> anyhow::Result<Self> {
        let server = Self {
            url: url.trim_end_matches('/').to_string(),
            grpc: Arc::new(Mutex::new(None)),
            child: None,
            data_dir: None,
            log: Arc::new(Mutex::new(VecDeque::new())),
            relaunch: None,
        };
        if !crate::http::probe(&server.url) {
            bail!("{} does not answer /readyz with 200", server.url);
        }
        Ok(server)
    }

    pub fn url(&self) -> &str {
        &self.url
    }

    /// The gRPC endpoint of a spawned server (`http://ADDR`), once its log has named it.
    pub fn grpc_url(&self) -> Option<String> {
        let addr = (*self.grpc.lock().ok()?)?;
        Some(format!("http://{addr}"))
    }

    pub fn spawned(&self) -> bool {
        self.data_dir.is_some()
    }

    fn wait_ready(&mut self) -> anyhow::Result<()> {
        let started = Instant::now();
        while !crate::http::probe(&self.url) {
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
                    self.url,
                    START_TIMEOUT.as_secs(),
                    self.log_tail()
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Ok(())
    }

    /// The last lines the server logged, for error messages.
    pub fn log_tail(&self) -> String {
        self.log
            .lock()
            .map(|t| t.iter().cloned().collect::<Vec<_>>().join("\n"))
            .unwrap_or_default()
    }

    /// Stops a spawned server and removes its data; a running server is left alone.
    pub fn stop(mut self) -> anyhow::Result<()> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> anyhow::Result<()> {
        if let Some(mut child) = self.child.take() {
            // Nothing it holds is needed afterwards, so there is no point in a graceful stop.
            let _ = child.kill();
            child.wait().context("waiting for the server to exit")?;
        }
        if let Some(dir) = self.data_dir.take() {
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
