//! Service configuration: one clap struct. Every flag can also be set by its `LORE_*` environment variable and
//! by a key of the same name (snake_case) in an optional `lore.toml`. Precedence: flag > environment > file >
//! built-in default.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use serde::Serialize;

use crate::error::{Error, Result};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    Text,
    Json,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// ONNX Runtime (the default; needs the library that `lore setup-model` installs).
    Onnx,
    /// Pure-Rust candle backend, for machines without the ONNX Runtime library.
    Candle,
}

/// What a member of a fleet does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FleetRole {
    /// The one member that learns: it publishes every change to the fleet's stream.
    Writer,
    /// Follows the writer's stream and serves recognition read-only.
    Replica,
}

/// When a writer answers a write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FleetAck {
    /// Once the change is durable on the writer's disk; it is published right after, in order.
    Local,
    /// Once the fleet's stream has acknowledged it too.
    Fleet,
}

/// Replication of the learner over NATS JetStream; all of it off unless `--fleet` is given.
#[derive(Debug, Clone, Args, Serialize)]
pub struct FleetConfig {
    /// NATS server of a fleet sharing one knowledge base (`nats://host:port`, several comma-separated);
    /// without it the service stands alone and nothing of NATS is used.
    #[arg(id = "fleet_url", long = "fleet", env = "LORE_FLEET")]
    pub url: Option<String>,

    /// This member's part in the fleet; required with `--fleet`.
    #[arg(id = "fleet_role", long = "role", env = "LORE_ROLE", value_enum)]
    pub role: Option<FleetRole>,

    /// The fleet's name: its stream is `LORE_<name>`, its object store `LORE_<name>_FILES`.
    #[arg(
        id = "fleet_name",
        long = "fleet-name",
        env = "LORE_FLEET_NAME",
        default_value = "lore"
    )]
    pub name: String,

    /// This member's name in fleet statistics; `<host>:<http port>` when not given.
    #[arg(id = "fleet_node", long = "fleet-node", env = "LORE_FLEET_NODE")]
    pub node: Option<String>,

    /// The HTTP base URL other members and clients reach this one at (a replica names its writer's in
    /// errors); `http://<http addr>` when not given.
    #[arg(
        id = "fleet_advertise",
        long = "fleet-advertise",
        env = "LORE_FLEET_ADVERTISE"
    )]
    pub advertise: Option<String>,

    /// When a writer answers a write: `local` (durable here) or `fleet` (acknowledged by the stream too).
    #[arg(
        id = "fleet_ack",
        long = "fleet-ack",
        env = "LORE_FLEET_ACK",
        value_enum,
        default_value = "fleet"
    )]
    pub ack: FleetAck,

    /// How long a write waits for the stream with `--fleet-ack fleet` before it answers
    /// `fleet_unconfirmed` (the change is durable here and will still be published).
    #[arg(
        id = "fleet_ack_timeout_ms",
        long = "fleet-ack-timeout-ms",
        env = "LORE_FLEET_ACK_TIMEOUT_MS",
        default_value_t = 5000
    )]
    pub ack_timeout_ms: u64,

    /// Journal entries between two start-up checkpoints a writer puts in the object store for new replicas.
    #[arg(
        id = "fleet_checkpoint_every",
        long = "fleet-checkpoint-every",
        env = "LORE_FLEET_CHECKPOINT_EVERY",
        default_value_t = 500
    )]
    pub checkpoint_every: usize,

    /// Journal entries between two network hashes a writer publishes for replicas to compare.
    #[arg(
        id = "fleet_hash_every",
        long = "fleet-hash-every",
        env = "LORE_FLEET_HASH_EVERY",
        default_value_t = 100
    )]
    pub hash_every: usize,
}

impl FleetConfig {
    /// The role, when a fleet is configured; a fleet without a role is refused.
    pub fn role(&self) -> Result<Option<FleetRole>> {
        match (&self.url, self.role) {
            (None, None) => Ok(None),
            (Some(_), Some(role)) => Ok(Some(role)),
            (Some(_), None) => Err(Error::Config(
                "--fleet needs --role writer or --role replica".into(),
            )),
            (None, Some(_)) => Err(Error::Config("--role needs --fleet".into())),
        }
    }
}

/// Whether a server with a client CA insists on a client certificate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ClientAuth {
    /// A connection without a certificate verified against the client CA is refused.
    Required,
    /// A certificate is verified when one is presented; connections without one are served anonymously.
    Optional,
}

/// The certificate files of a TLS-serving configuration, checked for completeness.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
    /// CA bundle client certificates are verified against, and whether one is required.
    pub client_ca: Option<(PathBuf, ClientAuth)>,
}

#[derive(Debug, Clone, Args, Serialize)]
pub struct Config {
    /// Directory holding the sled store.
    #[arg(long, env = "LORE_DATA_DIR", default_value = "./lore-data")]
    pub data_dir: PathBuf,

    /// HTTP listen address; port 0 picks a free port (the chosen one is logged).
    #[arg(long, env = "LORE_HTTP_ADDR", default_value = "127.0.0.1:8080")]
    pub http_addr: SocketAddr,

    /// gRPC listen address; port 0 picks a free port (the chosen one is logged).
    #[arg(long, env = "LORE_GRPC_ADDR", default_value = "127.0.0.1:50051")]
    pub grpc_addr: SocketAddr,

    /// Directory with the feature model, its manifest and the ONNX Runtime library (`lore setup-model` fills it).
    #[arg(long, env = "LORE_MODEL_DIR", default_value = "./models")]
    pub model_dir: PathBuf,

    /// Manifest of the feature model inside the model dir.
    #[arg(
        long,
        env = "LORE_MODEL_MANIFEST",
        default_value = "efficientnet-lite0.json"
    )]
    pub model_manifest: String,

    /// Inference backend.
    #[arg(long, env = "LORE_BACKEND", value_enum, default_value = "onnx")]
    pub backend: Backend,

    /// Intra-op threads of one inference run.
    #[arg(long, env = "LORE_INFERENCE_THREADS", default_value_t = 2)]
    pub inference_threads: usize,

    /// Idle inference threads spin waiting for work (ONNX Runtime's default, the faster choice on a machine
    /// lore has to itself); `false` leaves their cores to other processes between runs on a shared machine.
    #[arg(long, env = "LORE_INFERENCE_SPINNING", default_value_t = true, action = clap::ArgAction::Set)]
    pub inference_spinning: bool,

    /// Requests waiting for inference before new ones are refused with `overloaded`.
    #[arg(long, env = "LORE_INFERENCE_QUEUE", default_value_t = 64)]
    pub inference_queue: usize,

    /// Most images run through the network in one batch.
    #[arg(long, env = "LORE_MAX_BATCH", default_value_t = 8)]
    pub max_batch: usize,

    /// Largest accepted request body in bytes.
    #[arg(long, env = "LORE_MAX_BODY_BYTES", default_value_t = 32 * 1024 * 1024)]
    pub max_body_bytes: usize,

    /// Most objects one whole-frame request may ask about (each is one RGB-D crop's pass of the network).
    #[arg(long, env = "LORE_MAX_FRAME_OBJECTS", default_value_t = 32)]
    pub max_frame_objects: usize,

    /// Largest accepted image side in pixels.
    #[arg(long, env = "LORE_MAX_IMAGE_SIDE", default_value_t = 4096)]
    pub max_image_side: u32,

    /// Largest accepted image area in pixels, checked before decoding (guards against decompression bombs).
    #[arg(long, env = "LORE_MAX_IMAGE_PIXELS", default_value_t = 4096 * 4096)]
    pub max_image_pixels: u64,

    /// Log line format.
    #[arg(long, env = "LORE_LOG_FORMAT", value_enum, default_value = "text")]
    pub log_format: LogFormat,

    /// Log filter in `RUST_LOG` syntax (RUST_LOG itself wins when set).
    #[arg(long, env = "LORE_LOG", default_value = "info")]
    pub log: String,

    /// Seconds a request may take before it is answered with a timeout.
    #[arg(long, env = "LORE_REQUEST_TIMEOUT_SECS", default_value_t = 60)]
    pub request_timeout_secs: u64,

    /// Seconds in-flight requests get to finish after a shutdown signal.
    #[arg(long, env = "LORE_SHUTDOWN_GRACE_SECS", default_value_t = 20)]
    pub shutdown_grace_secs: u64,

    /// How the RGB and surface-normals feature vectors of a crop are combined.
    #[arg(long, env = "LORE_FUSION", value_enum, default_value = "average")]
    pub fusion: lore_features::Fusion,

    /// Temperature of the softmax that turns the learner's distances into class probabilities.
    #[arg(long, env = "LORE_TEMPERATURE", default_value_t = DEFAULT_TEMPERATURE)]
    pub temperature: f32,

    /// Optional TOML file with learner (LB-SOINN) parameters; used when a new network is created.
    #[arg(long, env = "LORE_LEARNER_CONFIG")]
    pub learner_config: Option<PathBuf>,

    /// Journal entries between two learner checkpoints (bounds the replay on restart).
    #[arg(long, env = "LORE_CHECKPOINT_EVERY", default_value_t = 256)]
    pub checkpoint_every: usize,

    /// Most labelled crops accepted in one learning request.
    #[arg(long, env = "LORE_MAX_EXAMPLES_PER_REQUEST", default_value_t = 64)]
    pub max_examples_per_request: usize,

    /// Most open sessions of each kind (teaching, observation).
    #[arg(long, env = "LORE_MAX_SESSIONS", default_value_t = 64)]
    pub max_sessions: usize,

    /// Serve the browser console's files from this folder instead of the copy built into the binary, so the
    /// console can be worked on without rebuilding.
    #[arg(long, env = "LORE_CONSOLE_DIR")]
    pub console_dir: Option<PathBuf>,

    /// Seconds between two points of the growth history the console charts (a point is kept only when
    /// something changed, or after an hour); 0 keeps no history.
    #[arg(long, env = "LORE_HISTORY_INTERVAL_SECS", default_value_t = 60)]
    pub history_interval_secs: u64,

    /// Seconds after which an untouched session is dropped.
    #[arg(long, env = "LORE_SESSION_IDLE_SECS", default_value_t = 900)]
    pub session_idle_secs: u64,

    /// Bytes all open sessions together may hold (teaching captures and probes, observation views: crops and
    /// their features); a view beyond it is refused until a session closes.
    #[arg(long, env = "LORE_SESSION_MEMORY_BYTES", default_value_t = 512 * 1024 * 1024)]
    pub session_memory_bytes: u64,

    /// Augmented copies (lighting and background) learned with each view a teaching session keeps, unless the
    /// session asks otherwise; 0 is off, at most 8.
    #[arg(long, env = "LORE_TEACH_AUGMENT_COPIES", default_value_t = 0)]
    pub teach_augment_copies: usize,

    /// Most crops kept in the unknown queue a tutor answers; the oldest is evicted when it is full (0: no queue).
    #[arg(long, env = "LORE_UNKNOWN_CAPACITY", default_value_t = 256)]
    pub unknown_capacity: usize,

    /// Share of held-out new instances (category level) and new views (instance level) that must stay below
    /// the novelty thresholds: the false-alarm rate of `unknown` and `new_instance` the service aims at is one
    /// minus this.
    #[arg(long, env = "LORE_NOVELTY_COVERAGE", default_value_t = 0.9)]
    pub novelty_coverage: f32,

    /// Learned views per label the held-out model is fitted on (a deterministic sample of each label's views).
    #[arg(long, env = "LORE_HELD_OUT_VIEWS_PER_LABEL", default_value_t = 16)]
    pub held_out_views_per_label: usize,

    /// Novelty relative to the background: the part of a query's distance to the learned inputs' mean beyond
    /// what new views of learned objects reach is taken for a change of scene and left out of `unknown` and
    /// `new_instance`. Helps where robots meet learned objects on other backgrounds; costs where every
    /// category has a single instance (docs/unknowns.md).
    #[arg(long, env = "LORE_NOVELTY_BACKGROUND", default_value_t = false, action = clap::ArgAction::Set)]
    pub novelty_background: bool,

    /// Also queue crops whose category is known but whose instance is new (by default only crops of no
    /// learned category are queued).
    #[arg(long, env = "LORE_QUEUE_NEW_INSTANCES", default_value_t = false)]
    pub queue_new_instances: bool,

    /// Most held-out views kept as calibration evidence (corrections, labelled unknowns, teaching captures).
    #[arg(long, env = "LORE_CALIBRATION_CAPACITY", default_value_t = 2048)]
    pub calibration_capacity: usize,

    /// PEM certificate chain (leaf first) to serve HTTPS and gRPC over TLS with; needs `--tls-key`.
    #[arg(long, env = "LORE_TLS_CERT")]
    pub tls_cert: Option<PathBuf>,

    /// PEM private key of `--tls-cert`.
    #[arg(long, env = "LORE_TLS_KEY")]
    pub tls_key: Option<PathBuf>,

    /// PEM bundle of the CAs client certificates are verified against (mutual TLS); needs `--tls-cert`.
    #[arg(long, env = "LORE_TLS_CLIENT_CA")]
    pub tls_client_ca: Option<PathBuf>,

    /// Whether a client certificate is required once `--tls-client-ca` is given (default: required).
    #[arg(long, env = "LORE_TLS_CLIENT_AUTH", value_enum)]
    pub tls_client_auth: Option<ClientAuth>,

    /// Seed for every randomised step (hole-filling order, learner), so runs are reproducible.
    #[arg(long, env = "LORE_SEED", default_value_t = 0)]
    pub seed: u64,

    #[command(flatten)]
    pub access: AccessConfig,

    #[command(flatten)]
    pub fleet: FleetConfig,
}

/// Access control: API keys, and how fast each role's keys may call. See docs/security.md.
#[derive(Debug, Clone, Args, Serialize)]
pub struct AccessConfig {
    /// TOML file of accepted API keys (`[[key]] name, role, sha256`) and client certificate subjects
    /// (`[[client]] subject, role`); reloaded on SIGHUP and when it changes. Without it (and without
    /// `LORE_API_KEY_<NAME>` variables) every caller is `anonymous` and only loopback addresses may be bound.
    #[arg(long, env = "LORE_API_KEYS")]
    pub api_keys: Option<PathBuf>,

    /// Serve without keys on a non-loopback address (anyone who reaches the port may do anything).
    #[arg(long, env = "LORE_ALLOW_UNAUTHENTICATED", default_value_t = false)]
    pub allow_unauthenticated: bool,

    /// Requests per second each robot key may make (burst: two seconds' worth); 0 is unlimited.
    #[arg(long, env = "LORE_RATE_LIMIT_ROBOT", default_value_t = 200.0)]
    pub rate_limit_robot: f64,

    /// Requests per second each tutor key may make; 0 is unlimited.
    #[arg(long, env = "LORE_RATE_LIMIT_TUTOR", default_value_t = 200.0)]
    pub rate_limit_tutor: f64,

    /// Requests per second each operator key may make; 0 is unlimited.
    #[arg(long, env = "LORE_RATE_LIMIT_OPERATOR", default_value_t = 100.0)]
    pub rate_limit_operator: f64,

    /// Requests per second each monitor (metrics scrape) key may make; 0 is unlimited.
    #[arg(long, env = "LORE_RATE_LIMIT_MONITOR", default_value_t = 10.0)]
    pub rate_limit_monitor: f64,
}

/// Softmax temperature over the learner's distances; see docs/evaluation.md for how it was chosen.
pub const DEFAULT_TEMPERATURE: f32 = 0.33;

impl Config {
    /// Learner parameters: the file named by `learner_config`, or the defaults.
    pub fn soinn_config(&self) -> Result<lore_learner::SoinnConfig> {
        match &self.learner_config {
            None => Ok(lore_learner::SoinnConfig::default()),
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| Error::Config(format!("cannot read {}: {e}", path.display())))?;
                toml::from_str(&text).map_err(|e| Error::Config(format!("{}: {e}", path.display())))
            }
        }
    }

    /// Settings of the held-out (open-set and calibration) model.
    pub fn open_set(&self) -> Result<crate::openset::OpenSetConfig> {
        if !(self.novelty_coverage > 0.5 && self.novelty_coverage < 1.0) {
            return Err(Error::Config(format!(
                "novelty_coverage must lie in (0.5, 1), got {}",
                self.novelty_coverage
            )));
        }
        if self.held_out_views_per_label < 2 {
            return Err(Error::Config(
                "held_out_views_per_label must be at least 2".into(),
            ));
        }
        Ok(crate::openset::OpenSetConfig {
            coverage: self.novelty_coverage,
            fallback_temperature: self.temperature,
            background: self.novelty_background,
            ..crate::openset::OpenSetConfig::default()
        })
    }

    /// The TLS files to serve with, or `None` for plain TCP; a partial set is refused rather than guessed at.
    pub fn tls(&self) -> Result<Option<TlsFiles>> {
        let client_ca = match (&self.tls_client_ca, self.tls_client_auth) {
            (Some(ca), auth) => Some((ca.clone(), auth.unwrap_or(ClientAuth::Required))),
            (None, None) => None,
            (None, Some(_)) => {
                return Err(Error::Config(
                    "--tls-client-auth needs --tls-client-ca (the CA client certificates are verified against)"
                        .into(),
                ))
            }
        };
        match (&self.tls_cert, &self.tls_key) {
            (Some(cert), Some(key)) => Ok(Some(TlsFiles {
                cert: cert.clone(),
                key: key.clone(),
                client_ca,
            })),
            (None, None) if client_ca.is_none() => Ok(None),
            (None, None) => Err(Error::Config(
                "--tls-client-ca needs --tls-cert and --tls-key (client certificates are only asked for over TLS)"
                    .into(),
            )),
            (Some(cert), None) => Err(Error::Config(format!(
                "--tls-cert {} given without --tls-key: TLS needs both",
                cert.display()
            ))),
            (None, Some(key)) => Err(Error::Config(format!(
                "--tls-key {} given without --tls-cert: TLS needs both",
                key.display()
            ))),
        }
    }

    /// A configuration with every default, rooted at `data_dir`; for tools and tests.
    pub fn with_data_dir(data_dir: &Path) -> Self {
        #[derive(clap::Parser)]
        struct Wrapper {
            #[command(flatten)]
            config: Config,
        }
        let mut config = <Wrapper as clap::Parser>::parse_from(["lore"]).config;
        config.data_dir = data_dir.to_path_buf();
        config
    }
}

/// Path of the optional configuration file, taken before clap parses so its values can sit below env and flags.
pub const CONFIG_FILE_ENV: &str = "LORE_CONFIG";
pub const DEFAULT_CONFIG_FILE: &str = "lore.toml";

/// Loads `lore.toml` (or `$LORE_CONFIG`) and exports each key as its `LORE_*` variable unless that variable is
/// already set, so clap's own env handling gives the file a precedence between the environment and defaults.
/// Must run before any thread starts (it writes the process environment).
pub fn apply_config_file(env_names: &[(String, String)]) -> Result<Option<PathBuf>> {
    let explicit = std::env::var_os(CONFIG_FILE_ENV).map(PathBuf::from);
    let path = explicit
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_CONFIG_FILE));
    if !path.exists() {
        return match explicit {
            Some(p) => Err(Error::Config(format!(
                "config file {} does not exist",
                p.display()
            ))),
            None => Ok(None),
        };
    }
    let table = read_table(&path)?;
    for (key, value) in table {
        let Some((_, env)) = env_names.iter().find(|(k, _)| *k == key) else {
            let known: Vec<&str> = env_names.iter().map(|(k, _)| k.as_str()).collect();
            return Err(Error::Config(format!(
                "{}: unknown key `{key}`; known keys: {}",
                path.display(),
                known.join(", ")
            )));
        };
        let text = match value {
            toml::Value::String(s) => s,
            toml::Value::Integer(i) => i.to_string(),
            toml::Value::Float(f) => f.to_string(),
            toml::Value::Boolean(b) => b.to_string(),
            other => {
                return Err(Error::Config(format!(
                    "{}: key `{key}` must be a string, number or boolean, not {}",
                    path.display(),
                    other.type_str()
                )))
            }
        };
        if std::env::var_os(env).is_none() {
            // Writing the environment is only sound while single-threaded, which the caller guarantees.
            std::env::set_var(env, text);
        }
    }
    Ok(Some(path))
}

fn read_table(path: &Path) -> Result<toml::Table> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::Config(format!("cannot read {}: {e}", path.display())))?;
    toml::from_str(&text).map_err(|e| Error::Config(format!("{}: {e}", path.display())))
}

/// (toml key, env var) for every flag of a clap command that has an env var.
pub fn env_names(command: &clap::Command) -> Vec<(String, String)> {
    let mut names = Vec::new();
    collect_env_names(command, &mut names);
    names
}

fn collect_env_names(command: &clap::Command, out: &mut Vec<(String, String)>) {
    for arg in command.get_arguments() {
        if let Some(env) = arg.get_env() {
            let key = arg.get_id().as_str().to_string();
            let env = env.to_string_lossy().into_owned();
            if !out.iter().any(|(k, _)| *k == key) {
                out.push((key, env));
            }
        }
    }
    for sub in command.get_subcommands() {
        collect_env_names(sub, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_tls(
        cert: Option<&str>,
        key: Option<&str>,
        ca: Option<&str>,
        auth: Option<ClientAuth>,
    ) -> Result<Option<TlsFiles>> {
        let mut config = Config::with_data_dir(Path::new("unused"));
        config.tls_cert = cert.map(PathBuf::from);
        config.tls_key = key.map(PathBuf::from);
        config.tls_client_ca = ca.map(PathBuf::from);
        config.tls_client_auth = auth;
        config.tls()
    }

    #[test]
    fn tls_needs_both_certificate_and_key_and_a_client_ca_needs_tls() {
        assert_eq!(with_tls(None, None, None, None).unwrap(), None);
        let message = |r: Result<Option<TlsFiles>>| r.unwrap_err().to_string();
        assert!(message(with_tls(Some("c.pem"), None, None, None)).contains("without --tls-key"));
        assert!(message(with_tls(None, Some("k.pem"), None, None)).contains("without --tls-cert"));
        assert!(
            message(with_tls(None, None, Some("ca.pem"), None)).contains("--tls-client-ca needs")
        );
        assert!(message(with_tls(
            Some("c"),
            Some("k"),
            None,
            Some(ClientAuth::Optional)
        ))
        .contains("--tls-client-auth needs"));
    }

    #[test]
    fn a_client_ca_requires_client_certificates_unless_told_otherwise() {
        let files = with_tls(Some("c"), Some("k"), Some("ca"), None)
            .unwrap()
            .unwrap();
        assert_eq!(
            files.client_ca,
            Some((PathBuf::from("ca"), ClientAuth::Required))
        );
        let files = with_tls(Some("c"), Some("k"), Some("ca"), Some(ClientAuth::Optional))
            .unwrap()
            .unwrap();
        assert_eq!(
            files.client_ca,
            Some((PathBuf::from("ca"), ClientAuth::Optional))
        );
    }
}
