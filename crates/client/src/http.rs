//! The command-line client: talks to a running lore over HTTP or HTTPS, as a robot or tutor would.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use anyhow::{bail, Context};
use reqwest::blocking::{multipart, Client, ClientBuilder};
use serde_json::Value;

/// Files for talking to a server over HTTPS: the CA that signed its certificate (no built-in roots are
/// trusted) and, for mutual TLS, this client's certificate and key.
#[derive(Debug, Clone, Default)]
pub struct TlsFiles {
    pub ca_cert: Option<PathBuf>,
    pub client_cert: Option<PathBuf>,
    pub client_key: Option<PathBuf>,
}

/// Set once from the command line before the first request; every request of a command goes to one server.
static TLS: OnceLock<TlsFiles> = OnceLock::new();

/// Uses `files` for every later request, after checking that they can be read.
pub fn use_tls(files: TlsFiles) -> anyhow::Result<()> {
    if files.ca_cert.is_some() || files.client_cert.is_some() || files.client_key.is_some() {
        // Building a client reads and parses every file, so a bad one fails before any request.
        with_tls(Client::builder(), &files)?.build()?;
    }
    TLS.set(files)
        .map_err(|_| anyhow::anyhow!("TLS files are already set"))
}

fn with_tls(mut builder: ClientBuilder, files: &TlsFiles) -> anyhow::Result<ClientBuilder> {
    let read = |path: &Path| {
        std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
    };
    if let Some(ca) = &files.ca_cert {
        for root in reqwest::Certificate::from_pem_bundle(&read(ca)?)
            .with_context(|| format!("{} is not a PEM certificate bundle", ca.display()))?
        {
            builder = builder.add_root_certificate(root);
        }
    }
    match (&files.client_cert, &files.client_key) {
        (Some(cert), Some(key)) => {
            let mut pem = read(cert)?;
            pem.push(b'\n');
            pem.extend(read(key)?);
            let identity = reqwest::Identity::from_pem(&pem).with_context(|| {
                format!(
                    "{} and {} are not a PEM certificate and key",
                    cert.display(),
                    key.display()
                )
            })?;
            builder = builder.identity(identity);
        }
        (None, None) => {}
        _ => bail!("--client-cert and --client-key go together"),
    }
    Ok(builder)
}

fn builder() -> anyhow::Result<ClientBuilder> {
    match TLS.get() {
        Some(files) => with_tls(Client::builder(), files),
        None => Ok(Client::builder()),
    }
}

static API_KEY: std::sync::OnceLock<String> = std::sync::OnceLock::new();

/// The key every later request sends as `authorization: Bearer <key>` (`--api-key`, `LORE_API_KEY`).
pub fn set_api_key(key: String) {
    let _ = API_KEY.set(key);
}

/// The key set by [`set_api_key`], if any.
pub fn api_key() -> Option<&'static str> {
    API_KEY.get().map(String::as_str)
}

pub fn client() -> anyhow::Result<Client> {
    let mut headers = reqwest::header::HeaderMap::new();
    if let Some(key) = API_KEY.get() {
        let mut value = reqwest::header::HeaderValue::from_str(&format!("Bearer {key}"))
            .context("the API key is not a valid header value")?;
        // Kept out of debug output.
        value.set_sensitive(true);
        headers.insert(reqwest::header::AUTHORIZATION, value);
    }
    Ok(builder()?
        .timeout(Duration::from_secs(300))
        .default_headers(headers)
        .build()?)
}

fn file_part(path: &Path) -> anyhow::Result<multipart::Part> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok(multipart::Part::bytes(bytes).file_name(name))
}

/// Adds one crop's parts in the order the server pairs them.
pub fn add_crop(
    mut form: multipart::Form,
    rgb: &Path,
    depth: Option<&Path>,
    mask: Option<&Path>,
) -> anyhow::Result<multipart::Form> {
    form = form.part("rgb", file_part(rgb)?);
    if let Some(depth) = depth {
        form = form.part("depth", file_part(depth)?);
    }
    if let Some(mask) = mask {
        form = form.part("mask", file_part(mask)?);
    }
    Ok(form)
}

/// Sends the request and returns the JSON body, turning an API error into a readable failure.
pub fn send(request: reqwest::blocking::RequestBuilder) -> anyhow::Result<Value> {
    let response = request.send().context("the server did not answer")?;
    let status = response.status();
    let body: Value = response
        .json()
        .with_context(|| format!("the server answered {status} without JSON"))?;
    if !status.is_success() {
        let code = body["error"]["code"].as_str().unwrap_or("unknown");
        let message = body["error"]["message"].as_str().unwrap_or("");
        bail!("{status}: {code}: {message}");
    }
    Ok(body)
}

/// `path` on `server`, whether or not the server address ends in a slash.
pub fn url(server: &str, path: &str) -> String {
    format!("{}{}", server.trim_end_matches('/'), path)
}

pub fn classify(
    server: &str,
    rgb: &Path,
    depth: Option<&Path>,
    mask: Option<&Path>,
    top_k: usize,
) -> anyhow::Result<Value> {
    let form = add_crop(multipart::Form::new(), rgb, depth, mask)?.text("top_k", top_k.to_string());
    send(client()?.post(url(server, "/v1/classify")).multipart(form))
}

/// The crops of a list of files: RGB files, each with its depth and mask found beside it by name
/// (`*_crop.png` → `*_depthcrop.png`, `*_maskcrop.png`; `x.jpg` → `x-mask.png`).
pub fn crops_from_files(files: &[PathBuf]) -> Vec<(PathBuf, Option<PathBuf>, Option<PathBuf>)> {
    files
        .iter()
        .filter(|f| !is_companion(f))
        .map(|rgb| {
            let (depth, mask) = companions(rgb);
            (rgb.clone(), depth, mask)
        })
        .collect()
}

fn is_companion(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    name.ends_with("_depthcrop.png")
        || name.ends_with("_maskcrop.png")
        || name.ends_with("-mask.png")
        || name.ends_with("_loc.txt")
}

pub fn companions(rgb: &Path) -> (Option<PathBuf>, Option<PathBuf>) {
    let name = rgb
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let sibling = |n: String| {
        let p = rgb.with_file_name(n);
        p.is_file().then_some(p)
    };
    if let Some(stem) = name.strip_suffix("_crop.png") {
        return (
            sibling(format!("{stem}_depthcrop.png")),
            sibling(format!("{stem}_maskcrop.png")),
        );
    }
    let stem = rgb
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    (None, sibling(format!("{stem}-mask.png")))
}

pub fn learn(
    server: &str,
    category: &str,
    instance: Option<&str>,
    files: &[PathBuf],
    batch: usize,
) -> anyhow::Result<Vec<Value>> {
    let crops = crops_from_files(files);
    if crops.is_empty() {
        bail!("no RGB files among the {} given", files.len());
    }
    let client = client()?;
    let mut results = Vec::new();
    for chunk in crops.chunks(batch.max(1)) {
        let mut form = multipart::Form::new().text("category", category.to_string());
        if let Some(instance) = instance {
            form = form.text("instance", instance.to_string());
        }
        for (rgb, depth, mask) in chunk {
            form = add_crop(form, rgb, depth.as_deref(), mask.as_deref())?;
        }
        let body = send(client.post(url(server, "/v1/examples")).multipart(form))?;
        if let Some(r) = body["results"].as_array() {
            results.extend(r.iter().cloned());
        }
    }
    Ok(results)
}

pub fn stats(server: &str) -> anyhow::Result<Value> {
    send(client()?.get(url(server, "/v1/stats")))
}

pub fn list_unknowns(server: &str, limit: usize, before: Option<u64>) -> anyhow::Result<Value> {
    let mut path = format!("/v1/unknowns?limit={limit}");
    if let Some(before) = before {
        path.push_str(&format!("&before={before}"));
    }
    send(client()?.get(url(server, &path)))
}

pub fn label_unknown(
    server: &str,
    id: u64,
    category: &str,
    instance: Option<&str>,
) -> anyhow::Result<Value> {
    send(
        client()?
            .post(url(server, &format!("/v1/unknowns/{id}/label")))
            .json(&serde_json::json!({"category": category, "instance": instance})),
    )
}

pub fn dismiss_unknown(server: &str, id: u64) -> anyhow::Result<Value> {
    send(client()?.delete(url(server, &format!("/v1/unknowns/{id}"))))
}

/// The PNG thumbnail of a queued crop.
pub fn unknown_crop(server: &str, id: u64) -> anyhow::Result<Vec<u8>> {
    let response = client()?
        .get(url(server, &format!("/v1/unknowns/{id}/crop")))
        .send()
        .context("the server did not answer")?;
    if !response.status().is_success() {
        let status = response.status();
        let body: Value = response.json().unwrap_or(Value::Null);
        bail!(
            "{status}: {}: {}",
            body["error"]["code"].as_str().unwrap_or("unknown"),
            body["error"]["message"].as_str().unwrap_or("")
        );
    }
    Ok(response.bytes()?.to_vec())
}

pub fn fit_calibration(server: &str) -> anyhow::Result<Value> {
    send(client()?.post(url(server, "/v1/calibration/fit")))
}

/// True when the server answers `/readyz` with 200.
pub fn probe(server: &str) -> bool {
    builder()
        .ok()
        .and_then(|b| b.timeout(Duration::from_secs(3)).build().ok())
        .and_then(|c| c.get(url(server, "/readyz")).send().ok())
        .is_some_and(|r| r.status().is_success())
}

/// Drives a teaching session from a folder of views: posts them in batches, prints each new point of the
/// curve as training proceeds, stops posting once the server says enough was captured, then commits.
pub fn teach(
    server: &str,
    category: &str,
    instance: Option<&str>,
    dir: &Path,
    batch: usize,
) -> anyhow::Result<Value> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("png") || e.eq_ignore_ascii_case("jpg"))
        })
        .collect();
    files.sort();
    let crops = crops_from_files(&files);
    if crops.is_empty() {
        bail!("no RGB views in {}", dir.display());
    }
    let client = client()?;
    let opened = send(
        client
            .post(url(server, "/v1/teach"))
            .json(&serde_json::json!({
                "label": {"category": category, "instance": instance}
            })),
    )?;
    let id = opened["id"]
        .as_str()
        .context("the server gave no session id")?
        .to_string();
    println!("session {id}: {} views to offer", crops.len());
    // A robot's loop: one view per request, each answered once the session has processed it, until the
    // session says it has seen enough.
    let mut printed = 0;
    for chunk in crops.chunks(batch.max(1)) {
        let mut form = multipart::Form::new();
        for (rgb, depth, mask) in chunk {
            form = add_crop(form, rgb, depth.as_deref(), mask.as_deref())?;
        }
        let status = send(
            client
                .post(url(server, &format!("/v1/teach/{id}/views?wait=true")))
                .multipart(form),
        )?;
        if let Some(curve) = status["curve"].as_array() {
            for point in &curve[printed.min(curve.len())..] {
                println!(
                    "  captured {:>3}  learned {:>3}  arrival margin {:+.3}{}",
                    point["captured"],
                    point["selected"],
                    point["arrival_margin"].as_f64().unwrap_or(0.0),
                    if point["recognised"] == true {
                        "  recognised"
                    } else {
                        ""
                    }
                );
            }
            printed = curve.len();
        }
        if status["capture_more"] == false {
            break;
        }
    }
    let committed = send(client.post(url(server, &format!("/v1/teach/{id}/commit"))))?;
    println!(
        "committed: {} of {} captured views stored, {} discarded",
        committed["stored"], committed["captured"], committed["discarded"]
    );
    Ok(committed)
}
