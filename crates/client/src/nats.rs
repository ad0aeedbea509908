//! A `nats-server` with JetStream for the runs that need a fleet (the `stability` protocol's replica check,
//! `lore-lab bench --fleet`): its own store directory and a free loopback port, stopped and removed when dropped.

use std::io::Read;
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

/// How long nats-server may take to accept connections.
const START_TIMEOUT: Duration = Duration::from_secs(20);

pub struct NatsServer {
    child: Child,
    store: PathBuf,
    url: String,
    version: String,
}

/// `LORE_NATS_SERVER`, else the first `nats-server` on `PATH` or in the Debian package's directories.
pub fn installed() -> Option<PathBuf> {
    if let Some(path) = std::env::var_os("LORE_NATS_SERVER") {
        return Some(PathBuf::from(path)).filter(|p| p.is_file());
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin".into(), "/usr/bin".into()])
        .map(|dir| dir.join("nats-server"))
        .find(|candidate| candidate.is_file())
}

impl NatsServer {
    /// The installed server ([`installed`]) running, or `None` when there is none.
    pub fn start_installed() -> anyhow::Result<Option<Self>> {
        installed().map(|exe| Self::start(&exe)).transpose()
    }

    /// `exe` running with JetStream, once it greets connections.
    pub fn start(exe: &Path) -> anyhow::Result<Self> {
        let version = Command::new(exe)
            .arg("--version")
            .output()
            .with_context(|| {
                format!(
                    "running {} (is nats-server installed at that path?)",
                    exe.display()
                )
            })?;
        let version = String::from_utf8_lossy(&version.stdout).trim().to_string();
        // The port is free when asked; nats-server binds it a moment later, a race lost only to another
        // process binding ports at that very moment.
        let port = TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let store = std::env::temp_dir().join(format!("lore-nats-{}", uuid::Uuid::new_v4()));
        std::fs::create_dir(&store).with_context(|| format!("creating {}", store.display()))?;
        let child = Command::new(exe)
            .args(["-js", "-a", "127.0.0.1", "-p", &port.to_string(), "-sd"])
            .arg(&store)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))?;
        let mut nats = Self {
            child,
            store,
            url: format!("nats://127.0.0.1:{port}"),
            version,
        };
        let started = Instant::now();
        loop {
            // A NATS server greets every connection with its INFO line.
            let greeted = TcpStream::connect(("127.0.0.1", port)).is_ok_and(|mut s| {
                let mut first = [0u8; 4];
                let _ = s.set_read_timeout(Some(Duration::from_secs(1)));
                s.read_exact(&mut first).is_ok() && &first == b"INFO"
            });
            if greeted {
                return Ok(nats);
            }
            if let Ok(Some(status)) = nats.child.try_wait() {
                let mut log = String::new();
                if let Some(mut err) = nats.child.stderr.take() {
                    let _ = err.read_to_string(&mut log);
                }
                bail!("nats-server exited ({status}):\n{log}");
            }
            if started.elapsed() > START_TIMEOUT {
                bail!(
                    "nats-server did not accept connections on port {port} within {} s",
                    START_TIMEOUT.as_secs()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn url(&self) -> &str {
        &self.url
    }

    /// What `nats-server --version` printed.
    pub fn version(&self) -> &str {
        &self.version
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The `lore serve` flags that join fleet `name` on this server as `role` under the member name `node`.
    pub fn member_args(&self, name: &str, role: &str, node: &str) -> Vec<String> {
        member_args(&self.url, name, role, node)
    }
}

/// The `lore serve` flags that join fleet `name` on the NATS server at `url` as `role` under the member name
/// `node`.
pub fn member_args(url: &str, name: &str, role: &str, node: &str) -> Vec<String> {
    [
        "--fleet",
        url,
        "--role",
        role,
        "--fleet-name",
        name,
        "--fleet-node",
        node,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

impl Drop for NatsServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.store);
    }
}
