//! Shared helpers for end-to-end tests: the real `lore` binary on ephemeral ports over a temporary data dir.
#![allow(dead_code)]

pub mod pki;

use std::io::{BufRead, BufReader};

use image::imageops::FilterType;
use image::RgbImage;
use lore_client::launcher::{listening_addr, lore_binary};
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

pub use lore_client::locations::{model_dir, shared_data};

/// A multipart body with one `rgb` part per file.
pub fn rgb_form(files: &[PathBuf]) -> reqwest::blocking::multipart::Form {
    files
        .iter()
        .fold(reqwest::blocking::multipart::Form::new(), |form, f| {
            form.part(
                "rgb",
                reqwest::blocking::multipart::Part::bytes(std::fs::read(f).unwrap()),
            )
        })
}

/// Whether ETH-80 is there; a test that needs it says why it skips when not.
pub fn eth80_present() -> bool {
    let present = shared_data().join("eth80").is_dir();
    if !present {
        eprintln!(
            "skipping: ETH-80 not found under {} (set LORE_SHARED_DATA)",
            shared_data().display()
        );
    }
    present
}

impl LoreProcess {
    pub fn start(data_dir: &Path, extra_args: &[&str]) -> Self {
        Self::start_with_env(data_dir, extra_args, &[])
    }

    pub fn start_with_env(data_dir: &Path, extra_args: &[&str], envs: &[(&str, &str)]) -> Self {
        let mut command = Command::new(lore_binary().expect("the lore binary"));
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
            .envs(envs.iter().copied())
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

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, |c| c.id())
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.http, path)
    }

    pub fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    /// `POST /v1/examples` with a multipart body; the server must take it. Its answer.
    pub fn learn(
        &self,
        http: &reqwest::blocking::Client,
        form: reqwest::blocking::multipart::Form,
    ) -> serde_json::Value {
        let response = http
            .post(self.url("/v1/examples"))
            .multipart(form)
            .send()
            .unwrap();
        assert!(response.status().is_success(), "{:?}", response.text());
        response.json().unwrap()
    }

    /// `POST /v1/classify` of one RGB file; the answer must be 200.
    pub fn classify_file(
        &self,
        http: &reqwest::blocking::Client,
        file: &Path,
    ) -> serde_json::Value {
        let response = http
            .post(self.url("/v1/classify"))
            .multipart(rgb_form(&[file.to_path_buf()]))
            .send()
            .unwrap();
        assert_eq!(response.status().as_u16(), 200);
        response.json().unwrap()
    }

    /// `GET /v1/stats` as JSON.
    pub fn stats(&self, http: &reqwest::blocking::Client) -> serde_json::Value {
        http.get(self.url("/v1/stats"))
            .send()
            .unwrap()
            .json()
            .unwrap()
    }

    /// Checks that answers describe everything learned: the learner brings its held-out model up to date
    /// before it acknowledges a batch, so after an acknowledged learn this returns at once (a fleet replica
    /// is current once it has applied the writer's batches).
    pub fn settle(&self, http: &reqwest::blocking::Client) {
        let deadline = std::time::Instant::now() + Duration::from_secs(120);
        while self.stats(http)["calibration"]["held_out"]["current"] != true {
            assert!(
                std::time::Instant::now() < deadline,
                "the held-out model never caught up"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The server's resident memory (`VmRSS` of `/proc/<pid>/status`), in bytes.
    pub fn resident_bytes(&self) -> u64 {
        let pid = self.child.as_ref().expect("the server runs").id();
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
        let kib: u64 = status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .expect("VmRSS in /proc/<pid>/status");
        kib * 1024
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

/// ETH-80 features (whole 256×256 view resized to 224, EfficientNet-Lite0, L2-normalised) as a row-major
/// float32 file with a `.json` row list beside it. `LORE_FEATURE_CACHE` names an existing one; otherwise they
/// are extracted once with the real model into the build's scratch directory and reused by later tests.
/// `None` (with a message) when ETH-80 is absent.
pub fn eth80_feature_cache() -> Option<PathBuf> {
    if let Some(path) = std::env::var_os("LORE_FEATURE_CACHE") {
        return Some(PathBuf::from(path));
    }
    let root = shared_data().join("eth80");
    if !root.is_dir() {
        eprintln!(
            "skipping: ETH-80 not found under {} (set LORE_SHARED_DATA)",
            root.display()
        );
        return None;
    }
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join("eth80-lite0.f32");
    // Tests of one binary run on parallel threads: one extracts while the others wait for its file
    // instead of writing the same file at the same time.
    static EXTRACTION: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _extracting = EXTRACTION
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if path.is_file() && path.with_extension("json").is_file() {
        return Some(path);
    }
    extract_eth80(&root, &path);
    Some(path)
}

fn extract_eth80(root: &Path, out: &Path) {
    use lore_features::{l2_normalise, FeatureBackend, FeatureService, OrtBackend, ServiceConfig};
    let model_dir = model_dir();
    let backend = OrtBackend::open(&model_dir).unwrap_or_else(|e| {
        panic!(
            "{e} (model dir {}); run `cargo run --release -- setup-model`",
            model_dir.display()
        )
    });
    let size = backend.manifest().input_size;
    let service = FeatureService::start(backend, ServiceConfig::default()).unwrap();
    let mut files = Vec::new();
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    dirs.sort();
    for category in dirs.iter().filter(|d| d.is_dir()) {
        let mut instances: Vec<PathBuf> = std::fs::read_dir(category)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        instances.sort();
        for instance in instances.iter().filter(|d| d.is_dir()) {
            let mut views: Vec<PathBuf> = std::fs::read_dir(instance)
                .unwrap()
                .map(|e| e.unwrap().path())
                .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
                .collect();
            views.sort();
            for view in views {
                files.push((
                    category.file_name().unwrap().to_string_lossy().into_owned(),
                    instance.file_name().unwrap().to_string_lossy().into_owned(),
                    view,
                ));
            }
        }
    }
    eprintln!(
        "extracting features of {} ETH-80 views (once per build)",
        files.len()
    );
    let mut bytes = Vec::with_capacity(files.len() * 1280 * 4);
    let mut rows = Vec::with_capacity(files.len());
    for chunk in files.chunks(8) {
        let images = chunk
            .iter()
            .map(|(_, _, file)| {
                let rgb = image::open(file).unwrap().to_rgb8();
                image::imageops::resize(&rgb, size, size, image::imageops::FilterType::Triangle)
            })
            .collect();
        for ((category, instance, file), embedding) in
            chunk.iter().zip(service.embed_blocking(images).unwrap())
        {
            let mut v = embedding.features;
            l2_normalise(&mut v);
            for x in v {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
            rows.push(serde_json::json!({
                "category": category,
                "instance": instance,
                "file": file.file_name().unwrap().to_string_lossy(),
            }));
        }
    }
    service.shutdown();
    let tmp = out.with_extension("f32.partial");
    std::fs::write(&tmp, bytes).unwrap();
    std::fs::write(
        out.with_extension("json"),
        serde_json::to_vec(&rows).unwrap(),
    )
    .unwrap();
    std::fs::rename(tmp, out).unwrap();
}

pub fn data(sub: &str) -> Option<PathBuf> {
    let dir = shared_data().join(sub);
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipped: test data {} not found", dir.display());
        None
    }
}

/// Loads a photo the way the vision pipeline hands crops over: square, then resized with a triangle
/// filter. The centre square keeps the photo's proportions (lore's crops are square already).
pub fn load_square(path: &Path, size: u32) -> RgbImage {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    let side = img.width().min(img.height());
    let square = image::imageops::crop_imm(
        &img,
        (img.width() - side) / 2,
        (img.height() - side) / 2,
        side,
        side,
    )
    .to_image();
    image::imageops::resize(&square, size, size, FilterType::Triangle)
}

pub fn softmax(logits: &[f32]) -> Vec<f32> {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let exp: Vec<f32> = logits.iter().map(|l| (l - max).exp()).collect();
    let sum: f32 = exp.iter().sum();
    exp.into_iter().map(|e| e / sum).collect()
}

pub fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .unwrap()
}

pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
    let nb: f32 = b.iter().map(|x| x * x).sum::<f32>().sqrt();
    dot / (na * nb)
}

/// The RGB views of one ETH-80 instance, in name order.
pub fn eth80_views(category: &str, instance: &str) -> Vec<PathBuf> {
    let dir = shared_data().join("eth80").join(category).join(instance);
    let mut views: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    views.sort();
    views
}
