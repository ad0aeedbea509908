//! The HTTP client of a lore server: one [`Client`] per server, with its TLS files and API key, and a
//! typed method for every call a robot, a tutor or an operator makes.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use reqwest::blocking::{multipart, ClientBuilder, RequestBuilder};
use serde_json::{json, Value};

/// Long enough for a batch of examples on a busy server, which answers once it has learned them.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(300);
/// A readiness probe is a question about now: a server that cannot answer quickly is not ready.
const PROBE_TIMEOUT: Duration = Duration::from_secs(3);
/// How long a held-out model may take to catch up with what was learned (a replica applying a backlog).
const SETTLE_TIMEOUT: Duration = Duration::from_secs(120);

/// Files for talking to a server over HTTPS: the CA that signed its certificate (no built-in roots are
/// trusted) and, for mutual TLS, this client's certificate and key.
#[derive(Debug, Clone, Default)]
pub struct TlsFiles {
    pub ca_cert: Option<PathBuf>,
    pub client_cert: Option<PathBuf>,
    pub client_key: Option<PathBuf>,
}

pub(crate) fn read(path: &Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

impl TlsFiles {
    /// The CA bundle's PEM, if one is given.
    pub(crate) fn ca_pem(&self) -> anyhow::Result<Option<Vec<u8>>> {
        self.ca_cert.as_deref().map(read).transpose()
    }

    /// This client's certificate and key PEMs, for mutual TLS; the two come together or not at all.
    pub(crate) fn identity_pem(&self) -> anyhow::Result<Option<(Vec<u8>, Vec<u8>)>> {
        match (&self.client_cert, &self.client_key) {
            (Some(cert), Some(key)) => Ok(Some((read(cert)?, read(key)?))),
            (None, None) => Ok(None),
            _ => bail!("--client-cert and --client-key go together"),
        }
    }
}

/// A file of the command line, for messages.
fn shown(path: &Option<PathBuf>) -> String {
    path.as_deref()
        .map(|p| p.display().to_string())
        .unwrap_or_default()
}

fn with_tls(mut builder: ClientBuilder, files: &TlsFiles) -> anyhow::Result<ClientBuilder> {
    if let Some(pem) = files.ca_pem()? {
        for root in reqwest::Certificate::from_pem_bundle(&pem)
            .with_context(|| format!("{} is not a PEM certificate bundle", shown(&files.ca_cert)))?
        {
            builder = builder.add_root_certificate(root);
        }
    }
    if let Some((mut pem, key)) = files.identity_pem()? {
        pem.push(b'\n');
        pem.extend(key);
        let identity = reqwest::Identity::from_pem(&pem).with_context(|| {
            format!(
                "{} and {} are not a PEM certificate and key",
                shown(&files.client_cert),
                shown(&files.client_key)
            )
        })?;
        builder = builder.identity(identity);
    }
    Ok(builder)
}

/// One crop as a robot posts it: encoded image files (PNG or JPEG), depth and mask optional.
#[derive(Debug, Clone, Default)]
pub struct Crop {
    pub rgb: Vec<u8>,
    pub depth: Option<Vec<u8>>,
    pub mask: Option<Vec<u8>>,
}

impl Crop {
    /// A colour image alone.
    pub fn rgb(rgb: Vec<u8>) -> Self {
        Self {
            rgb,
            ..Self::default()
        }
    }

    /// The colour file alone, whatever lies beside it.
    pub fn read_rgb(rgb: &Path) -> anyhow::Result<Self> {
        Ok(Self::rgb(read(rgb)?))
    }

    /// Each colour file alone, whatever lies beside it.
    pub fn read_rgb_files(files: &[PathBuf]) -> anyhow::Result<Vec<Self>> {
        files.iter().map(|f| Self::read_rgb(f)).collect()
    }

    /// The given files.
    pub fn read(rgb: &Path, depth: Option<&Path>, mask: Option<&Path>) -> anyhow::Result<Self> {
        Ok(Self {
            rgb: read(rgb)?,
            depth: depth.map(read).transpose()?,
            mask: mask.map(read).transpose()?,
        })
    }

    /// A colour file with the depth and mask found beside it by name (see [`companions`]).
    pub fn read_with_companions(rgb: &Path) -> anyhow::Result<Self> {
        let (depth, mask) = companions(rgb);
        Self::read(rgb, depth.as_deref(), mask.as_deref())
    }

    /// The same crop without depth and mask: what an RGB-only camera sends.
    pub fn rgb_only(&self) -> Self {
        Self::rgb(self.rgb.clone())
    }
}

/// The form of a request carrying `crops`, their parts in the order the server pairs them.
pub fn crop_form(crops: &[Crop]) -> multipart::Form {
    let part = |bytes: &[u8], name: &str| {
        multipart::Part::bytes(bytes.to_vec()).file_name(name.to_string())
    };
    crops.iter().fold(multipart::Form::new(), |mut form, crop| {
        form = form.part("rgb", part(&crop.rgb, "rgb.png"));
        if let Some(depth) = &crop.depth {
            form = form.part("depth", part(depth, "depth.png"));
        }
        if let Some(mask) = &crop.mask {
            form = form.part("mask", part(mask, "mask.png"));
        }
        form
    })
}

/// The form of `crops` labelled `category` (and `instance`), as `POST /v1/examples` takes them.
fn labelled_form(category: &str, instance: Option<&str>, crops: &[Crop]) -> multipart::Form {
    let form = crop_form(crops).text("category", category.to_string());
    match instance {
        Some(instance) => form.text("instance", instance.to_string()),
        None => form,
    }
}

/// The colour files of a list: those that are not the depth, mask or location companions of another.
pub fn rgb_files(files: &[PathBuf]) -> Vec<PathBuf> {
    files.iter().filter(|f| !is_companion(f)).cloned().collect()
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

/// The depth and mask files beside a colour file, by the datasets' naming (`*_crop.png` →
/// `*_depthcrop.png`, `*_maskcrop.png`; `x.jpg` → `x-mask.png`), where they exist.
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

/// An API error as a readable failure: its status, code and message.
fn refusal(status: reqwest::StatusCode, body: &Value) -> anyhow::Error {
    let code = body["error"]["code"].as_str().unwrap_or("unknown");
    let message = body["error"]["message"].as_str().unwrap_or("");
    anyhow::anyhow!("{status}: {code}: {message}")
}

/// Sends the request and returns the JSON body, which must be a success.
fn send(request: RequestBuilder) -> anyhow::Result<Value> {
    let response = request.send().context("the server did not answer")?;
    let status = response.status();
    let body: Value = response
        .json()
        .with_context(|| format!("the server answered {status} without JSON"))?;
    if !status.is_success() {
        return Err(refusal(status, &body));
    }
    Ok(body)
}

/// The `id` of a session the server opened.
fn session_id(opened: &Value) -> anyhow::Result<String> {
    opened["id"]
        .as_str()
        .map(str::to_string)
        .context("the server gave no session id")
}

/// One lore server over HTTP or HTTPS. Cloning shares the connections.
#[derive(Clone)]
pub struct Client {
    http: reqwest::blocking::Client,
    /// The same TLS files without the key (readiness is public) or a request timeout of minutes, for
    /// [`ready`](Self::ready).
    probe: reqwest::blocking::Client,
    base: String,
    tls: TlsFiles,
    api_key: Option<String>,
}

impl Client {
    /// The server at `base` (`http://HOST:PORT` or `https://…`), reached with `tls` and sending `api_key`
    /// as `authorization: Bearer <key>`. Every file is read here, so a bad one fails before any request.
    pub fn new(base: &str, tls: &TlsFiles, api_key: Option<&str>) -> anyhow::Result<Self> {
        let mut headers = reqwest::header::HeaderMap::new();
        if let Some(key) = api_key {
            let mut value = reqwest::header::HeaderValue::from_str(&format!("Bearer {key}"))
                .context("the API key is not a valid header value")?;
            // Kept out of debug output.
            value.set_sensitive(true);
            headers.insert(reqwest::header::AUTHORIZATION, value);
        }
        let builder = || with_tls(reqwest::blocking::Client::builder(), tls);
        Ok(Self {
            http: builder()?
                .timeout(REQUEST_TIMEOUT)
                .default_headers(headers)
                .build()?,
            probe: builder()?.timeout(PROBE_TIMEOUT).build()?,
            base: base.trim_end_matches('/').to_string(),
            tls: tls.clone(),
            api_key: api_key.map(str::to_string),
        })
    }

    /// The same server with connections of its own, as a second robot would have.
    pub fn separate(&self) -> anyhow::Result<Self> {
        Self::new(&self.base, &self.tls, self.api_key.as_deref())
    }

    /// A server at `base` reached with this client's files and key, over the same connection pool.
    pub fn at(&self, base: &str) -> Self {
        Self {
            base: base.trim_end_matches('/').to_string(),
            ..self.clone()
        }
    }

    pub fn base(&self) -> &str {
        &self.base
    }

    /// `path` on this server.
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// The underlying HTTP client, for requests whose refusal is the point (status codes, raw bodies).
    pub fn inner(&self) -> &reqwest::blocking::Client {
        &self.http
    }

    fn get(&self, path: &str) -> anyhow::Result<Value> {
        send(self.http.get(self.url(path)))
    }

    fn post(&self, path: &str) -> anyhow::Result<Value> {
        send(self.http.post(self.url(path)))
    }

    fn post_form(&self, path: &str, form: multipart::Form) -> anyhow::Result<Value> {
        send(self.http.post(self.url(path)).multipart(form))
    }

    fn delete(&self, path: &str) -> anyhow::Result<Value> {
        send(self.http.delete(self.url(path)))
    }

    /// True when the server answers `/readyz` with 200.
    pub fn ready(&self) -> bool {
        self.probe
            .get(self.url("/readyz"))
            .send()
            .is_ok_and(|r| r.status().is_success())
    }

    /// Waits until answers describe everything learned: the learner brings its held-out model up to date
    /// before it acknowledges a batch, so after an acknowledged learn this returns at once (a fleet replica
    /// is current once it has applied the writer's batches).
    pub fn settle(&self) -> anyhow::Result<()> {
        let deadline = std::time::Instant::now() + SETTLE_TIMEOUT;
        while self.stats()?["calibration"]["held_out"]["current"] != true {
            if std::time::Instant::now() > deadline {
                bail!(
                    "the held-out model did not catch up within {} s",
                    SETTLE_TIMEOUT.as_secs()
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    }

    /// `POST /v1/classify` of one crop; `top_k` answers, or the server's default.
    pub fn classify(&self, crop: &Crop, top_k: Option<usize>) -> anyhow::Result<Value> {
        let mut form = crop_form(std::slice::from_ref(crop));
        if let Some(k) = top_k {
            form = form.text("top_k", k.to_string());
        }
        self.post_form("/v1/classify", form)
    }

    /// `POST /v1/classify` of one colour file alone, whatever lies beside it.
    pub fn classify_file(&self, rgb: &Path) -> anyhow::Result<Value> {
        self.classify(&Crop::read_rgb(rgb)?, None)
    }

    /// `POST /v1/frames`: a whole frame (encoded colour and depth) with its boxes as the JSON the
    /// server takes.
    pub fn classify_frame(&self, rgb: &[u8], depth: &[u8], boxes: &str) -> anyhow::Result<Value> {
        let part = |bytes: &[u8], name: &str| {
            multipart::Part::bytes(bytes.to_vec()).file_name(name.to_string())
        };
        let form = multipart::Form::new()
            .part("rgb", part(rgb, "rgb.png"))
            .part("depth", part(depth, "depth.png"))
            .text("boxes", boxes.to_string());
        self.post_form("/v1/frames", form)
    }

    /// `POST /v1/examples` of `crops` in one request, all labelled `category` (and `instance`).
    pub fn learn(
        &self,
        category: &str,
        instance: Option<&str>,
        crops: &[Crop],
    ) -> anyhow::Result<Value> {
        self.post_form("/v1/examples", labelled_form(category, instance, crops))
    }

    /// The colour files among `files` (with their companions) learned in requests of `batch` crops;
    /// every result the server gave.
    pub fn learn_files(
        &self,
        category: &str,
        instance: Option<&str>,
        files: &[PathBuf],
        batch: usize,
    ) -> anyhow::Result<Vec<Value>> {
        let rgb = rgb_files(files);
        if rgb.is_empty() {
            bail!("no RGB files among the {} given", files.len());
        }
        let mut results = Vec::new();
        for chunk in rgb.chunks(batch.max(1)) {
            let crops = chunk
                .iter()
                .map(|f| Crop::read_with_companions(f))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let body = self.learn(category, instance, &crops)?;
            if let Some(r) = body["results"].as_array() {
                results.extend(r.iter().cloned());
            }
        }
        Ok(results)
    }

    /// `POST /v1/teach`; the session id.
    pub fn teach_open(&self, category: &str, instance: Option<&str>) -> anyhow::Result<String> {
        session_id(&send(self.http.post(self.url("/v1/teach")).json(&json!({
            "label": {"category": category, "instance": instance}
        })))?)
    }

    /// `POST /v1/teach/{id}/views` of `crops`; with `wait`, answered once the session has processed them.
    pub fn teach_views(&self, id: &str, crops: &[Crop], wait: bool) -> anyhow::Result<Value> {
        let query = if wait { "?wait=true" } else { "" };
        self.post_form(&format!("/v1/teach/{id}/views{query}"), crop_form(crops))
    }

    /// `GET /v1/teach/{id}`.
    pub fn teach_status(&self, id: &str) -> anyhow::Result<Value> {
        self.get(&format!("/v1/teach/{id}"))
    }

    /// `POST /v1/teach/{id}/commit`.
    pub fn teach_commit(&self, id: &str) -> anyhow::Result<Value> {
        self.post(&format!("/v1/teach/{id}/commit"))
    }

    /// `DELETE /v1/teach/{id}`: the session ends with nothing learned.
    pub fn teach_abort(&self, id: &str) -> anyhow::Result<Value> {
        self.delete(&format!("/v1/teach/{id}"))
    }

    /// `POST /v1/observe`; the session id.
    pub fn observe_open(&self) -> anyhow::Result<String> {
        session_id(&self.post("/v1/observe")?)
    }

    /// `POST /v1/observe/{id}/views` of one crop; the belief after it.
    pub fn observe_view(&self, id: &str, crop: &Crop) -> anyhow::Result<Value> {
        self.post_form(
            &format!("/v1/observe/{id}/views"),
            crop_form(std::slice::from_ref(crop)),
        )
    }

    /// `DELETE /v1/observe/{id}`; the final belief.
    pub fn observe_close(&self, id: &str) -> anyhow::Result<Value> {
        self.delete(&format!("/v1/observe/{id}"))
    }

    /// `GET /v1/stats`.
    pub fn stats(&self) -> anyhow::Result<Value> {
        self.get("/v1/stats")
    }

    /// `GET /v1/fleet`: this server's place in its fleet; without `with_hash` the server skips hashing
    /// its whole network, so frequent polls do not load the node they measure.
    pub fn fleet(&self, with_hash: bool) -> anyhow::Result<Value> {
        self.get(if with_hash {
            "/v1/fleet"
        } else {
            "/v1/fleet?hash=false"
        })
    }

    /// `GET /v1/classes`.
    pub fn classes(&self) -> anyhow::Result<Value> {
        self.get("/v1/classes")
    }

    /// `GET /v1/unknowns`: up to `limit` queued crops, older than `before` if given.
    pub fn unknowns(&self, limit: usize, before: Option<u64>) -> anyhow::Result<Value> {
        let mut path = format!("/v1/unknowns?limit={limit}");
        if let Some(before) = before {
            path.push_str(&format!("&before={before}"));
        }
        self.get(&path)
    }

    /// `POST /v1/unknowns/{id}/label`.
    pub fn label_unknown(
        &self,
        id: u64,
        category: &str,
        instance: Option<&str>,
    ) -> anyhow::Result<Value> {
        send(
            self.http
                .post(self.url(&format!("/v1/unknowns/{id}/label")))
                .json(&json!({"category": category, "instance": instance})),
        )
    }

    /// `DELETE /v1/unknowns/{id}`.
    pub fn dismiss_unknown(&self, id: u64) -> anyhow::Result<Value> {
        self.delete(&format!("/v1/unknowns/{id}"))
    }

    /// The PNG thumbnail of a queued crop.
    pub fn unknown_crop(&self, id: u64) -> anyhow::Result<Vec<u8>> {
        let response = self
            .http
            .get(self.url(&format!("/v1/unknowns/{id}/crop")))
            .send()
            .context("the server did not answer")?;
        let status = response.status();
        if !status.is_success() {
            return Err(refusal(status, &response.json().unwrap_or(Value::Null)));
        }
        Ok(response.bytes()?.to_vec())
    }

    /// `POST /v1/calibration/fit`.
    pub fn fit_calibration(&self) -> anyhow::Result<Value> {
        self.post("/v1/calibration/fit")
    }

    /// Drives a teaching session from a folder of views: posts them in batches, prints each new point of
    /// the curve as training proceeds, stops posting once the server says enough was captured, then
    /// commits.
    pub fn teach_folder(
        &self,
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
        let views = rgb_files(&files);
        if views.is_empty() {
            bail!("no RGB views in {}", dir.display());
        }
        let id = self.teach_open(category, instance)?;
        println!("session {id}: {} views to offer", views.len());
        // A robot's loop: one batch per request, each answered once the session has processed it, until
        // the session says it has seen enough.
        let mut printed = 0;
        for chunk in views.chunks(batch.max(1)) {
            let crops = chunk
                .iter()
                .map(|f| Crop::read_with_companions(f))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let status = self.teach_views(&id, &crops, true)?;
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
        let committed = self.teach_commit(&id)?;
        println!(
            "committed: {} of {} captured views stored, {} discarded",
            committed["stored"], committed["captured"], committed["discarded"]
        );
        Ok(committed)
    }
}
