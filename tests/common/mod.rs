//! Shared helpers for end-to-end tests: the real `lore` binary on ephemeral ports over a temporary data dir.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

pub struct LoreProcess {
    child: Option<Child>,
    pub http: SocketAddr,
    pub grpc: SocketAddr,
    pub log: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

/// The repository's model directory (filled by `lore setup-model`), unless `LORE_MODEL_DIR` says otherwise.
pub fn model_dir() -> PathBuf {
    std::env::var_os("LORE_MODEL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

/// `../shared/data` beside the repository, unless `LORE_SHARED_DATA` says otherwise.
pub fn shared_data() -> PathBuf {
    std::env::var_os("LORE_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"))
}

impl LoreProcess {
    pub fn start(data_dir: &Path, extra_args: &[&str]) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_lore"));
        command
            .arg("serve")
            .arg("--data-dir")
            .arg(data_dir)
            .args(["--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0"])
            .arg("--model-dir")
            .arg(model_dir())
            .args(extra_args)
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .env_remove("LORE_CONFIG")
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = command.spawn().expect("the lore binary starts");
        let stderr = child.stderr.take().expect("stderr is piped");
        let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let (tx, rx) = mpsc::channel();
        let sink = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(addr) = listening_addr(&line, "http") {
                    let _ = tx.send(("http", addr));
                }
                if let Some(addr) = listening_addr(&line, "grpc") {
                    let _ = tx.send(("grpc", addr));
                }
                sink.lock().unwrap().push(line);
            }
        });
        let (mut http, mut grpc) = (None, None);
        while http.is_none() || grpc.is_none() {
            match rx.recv_timeout(Duration::from_secs(120)) {
                Ok(("http", addr)) => http = Some(addr),
                Ok((_, addr)) => grpc = Some(addr),
                Err(_) => {
                    let _ = child.kill();
                    panic!(
                        "lore did not report its addresses; log:\n{}",
                        log.lock().unwrap().join("\n")
                    );
                }
            }
        }
        Self {
            child: Some(child),
            http: http.unwrap(),
            grpc: grpc.unwrap(),
            log,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.http, path)
    }

    pub fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    /// Graceful stop (SIGTERM) and wait; returns whether the process exited successfully.
    pub fn terminate(mut self) -> bool {
        let mut child = self.child.take().unwrap();
        let pid = child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        child.wait().map(|s| s.success()).unwrap_or(false)
    }

    /// A crash: SIGKILL, no chance to flush.
    pub fn kill(mut self) {
        let mut child = self.child.take().unwrap();
        let _ = child.kill();
        let _ = child.wait();
    }
}

impl Drop for LoreProcess {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn listening_addr(line: &str, which: &str) -> Option<SocketAddr> {
    let marker = format!("lore {which} listening on ");
    let start = line.find(&marker)? + marker.len();
    line[start..].split_whitespace().next()?.parse().ok()
}
