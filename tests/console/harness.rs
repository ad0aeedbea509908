//! The console's test harness: the real `lore serve` with a robot, a tutor, an operator and a monitor key, and a
//! headless Chromium driven over WebDriver. Test code stays synchronous: the browser owns a small runtime
//! and blocks on each WebDriver command, so blocking HTTP calls to the API never run inside it.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use fantoccini::{Client, ClientBuilder, Locator};
use hyper_util::client::legacy::connect::HttpConnector;
use lore::access::keys::toml_entry;
use lore::access::Role;
use reqwest::blocking::multipart;
use serde_json::{json, Value};

use crate::common::{self, Server};

pub const ROBOT: (&str, &str) = (
    "arm-7",
    "lore_consolerobot00000000000000000000000000000000000000000000000001",
);
pub const TUTOR: (&str, &str) = (
    "tim",
    "lore_consoletutor00000000000000000000000000000000000000000000000002",
);
pub const OPERATOR: (&str, &str) = (
    "alice",
    "lore_consoleoperator00000000000000000000000000000000000000000000003",
);

pub const MONITOR: (&str, &str) = (
    "scraper",
    "lore_consolemonitor000000000000000000000000000000000000000000000004",
);

/// How long the page may take for what needs no model call.
pub const UI: Duration = Duration::from_secs(20);
/// How long anything that runs the feature model may take on a busy machine.
pub const MODEL: Duration = Duration::from_secs(90);

/// One browser test at a time: each runs a server and a Chromium, and two cores shared with parallel
/// tests of other targets make timing-dependent waits flaky when several run at once.
pub fn exclusive() -> MutexGuard<'static, ()> {
    static ONE: Mutex<()> = Mutex::new(());
    ONE.lock().unwrap_or_else(PoisonError::into_inner)
}

fn chromium() -> PathBuf {
    std::env::var_os("LORE_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| "/usr/bin/chromium".into())
}

fn chromedriver() -> PathBuf {
    std::env::var_os("LORE_CHROMEDRIVER")
        .map(PathBuf::from)
        .unwrap_or_else(|| "/usr/bin/chromedriver".into())
}

/// Whether Chromium and chromedriver are installed; says why the test skips when not.
pub fn browser_present() -> bool {
    for (what, path) in [("chromium", chromium()), ("chromedriver", chromedriver())] {
        if !path.is_file() {
            eprintln!(
                "skipping: {what} not found at {} (install Debian's chromium and chromium-driver, or set \
                 LORE_CHROMIUM / LORE_CHROMEDRIVER)",
                path.display()
            );
            return false;
        }
    }
    true
}

/// Whether ETH-80 is there; says why the test skips when not.
pub fn eth80_present() -> bool {
    common::eth80_present()
}

/// One ETH-80 view by file name.
pub fn eth80(category: &str, instance: &str, file: &str) -> PathBuf {
    common::shared_data()
        .join("eth80")
        .join(category)
        .join(instance)
        .join(file)
}

/// Where the screenshots go: `LORE_CONSOLE_SCREENSHOTS` when set, else the build's scratch directory.
pub fn screenshot_dir() -> PathBuf {
    let dir = std::env::var_os("LORE_CONSOLE_SCREENSHOTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_TARGET_TMPDIR")).join("console-screenshots"));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn failure_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("console-failures");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The real server with a key for each role, and a blocking client for the API.
pub struct Console {
    pub server: Server,
    pub http: reqwest::blocking::Client,
    _data: tempfile::TempDir,
}

impl Console {
    pub fn start(extra: &[&str]) -> Self {
        let data = tempfile::tempdir().unwrap();
        let keys = data.path().join("keys.toml");
        let text: String = [
            (ROBOT, Role::Robot),
            (TUTOR, Role::Tutor),
            (OPERATOR, Role::Operator),
            (MONITOR, Role::Monitor),
        ]
        .iter()
        .map(|((name, key), role)| toml_entry(name, *role, key))
        .collect();
        std::fs::write(&keys, text).unwrap();
        let mut args = vec!["--api-keys", keys.to_str().unwrap()];
        args.extend_from_slice(extra);
        let server = Server::start(&data.path().join("store"), &args).expect("lore starts");
        Self {
            server,
            http: reqwest::blocking::Client::new(),
            _data: data,
        }
    }

    pub fn url(&self, path: &str) -> String {
        self.server.url(path)
    }

    /// A request with `key` as its bearer token; `(status, body as JSON or Null)`.
    pub fn call(
        &self,
        key: &str,
        method: reqwest::Method,
        path: &str,
        body: Option<Value>,
    ) -> (u16, Value) {
        let mut request = self
            .http
            .request(method, self.url(path))
            .bearer_auth(key)
            .timeout(Duration::from_secs(120));
        if let Some(body) = body {
            request = request.json(&body);
        }
        let response = request.send().unwrap();
        let status = response.status().as_u16();
        let text = response.text().unwrap_or_default();
        (status, serde_json::from_str(&text).unwrap_or(Value::Null))
    }

    /// `GET path` that must answer 200.
    pub fn get(&self, key: &str, path: &str) -> Value {
        let (status, body) = self.call(key, reqwest::Method::GET, path, None);
        assert_eq!(status, 200, "GET {path}: {body}");
        body
    }

    /// The status of `GET path` alone (for streams and refusals: the body is not read).
    pub fn get_status(&self, key: &str, path: &str) -> u16 {
        let response = self
            .http
            .get(self.url(path))
            .bearer_auth(key)
            .send()
            .unwrap();
        response.status().as_u16()
    }

    /// A multipart call that must answer 200.
    pub fn post_form(&self, key: &str, path: &str, form: multipart::Form) -> Value {
        let response = self
            .http
            .post(self.url(path))
            .bearer_auth(key)
            .timeout(Duration::from_secs(120))
            .multipart(form)
            .send()
            .unwrap();
        let status = response.status().as_u16();
        let text = response.text().unwrap_or_default();
        assert_eq!(status, 200, "POST {path}: {text}");
        serde_json::from_str(&text).unwrap()
    }

    /// The server's client sending `key`.
    pub fn client(&self, key: &str) -> lore_client::Client {
        lore_client::Client::new(self.server.base_url(), &Default::default(), Some(key)).unwrap()
    }

    /// `POST /v1/examples` of RGB files as one labelled batch, with the tutor's key.
    pub fn learn(&self, category: &str, instance: &str, files: &[PathBuf]) -> Value {
        self.client(TUTOR.1)
            .learn(category, Some(instance), &common::rgb_crops(files))
            .expect("the server learns")
    }

    /// `POST /v1/classify` of one RGB file with the robot's key.
    pub fn classify(&self, file: &Path) -> Value {
        self.client(ROBOT.1)
            .classify_file(file)
            .expect("the server classifies")
    }

    pub fn stats(&self) -> Value {
        self.get(OPERATOR.1, "/v1/stats")
    }

    /// Checks that the held-out model describes everything learned (true once learning is acknowledged).
    pub fn settle(&self) {
        wait_for("the held-out model to catch up", MODEL, || {
            (self.stats()["calibration"]["held_out"]["current"] == true).then_some(())
        });
    }

    /// The category names `GET /v1/classes` lists.
    pub fn class_names(&self) -> Vec<String> {
        self.get(TUTOR.1, "/v1/classes")["classes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["category"].as_str().unwrap().to_string())
            .collect()
    }

    /// The category names `GET /v1/knowledge` lists.
    pub fn knowledge_names(&self) -> Vec<String> {
        self.knowledge()["categories"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["category"].as_str().unwrap().to_string())
            .collect()
    }

    pub fn knowledge(&self) -> Value {
        self.get(TUTOR.1, "/v1/knowledge")
    }
}

pub fn part(file: &Path) -> multipart::Part {
    multipart::Part::bytes(
        std::fs::read(file).unwrap_or_else(|e| panic!("{}: {e}", file.display())),
    )
    .file_name(file.file_name().unwrap().to_string_lossy().into_owned())
}

/// Polls `probe` until it answers, panicking with `what` after `timeout`.
pub fn wait_for<T>(what: &str, timeout: Duration, mut probe: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(value) = probe() {
            return value;
        }
        assert!(
            Instant::now() < deadline,
            "timed out after {} s waiting for {what}",
            timeout.as_secs()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A headless Chromium session, its chromedriver a child process killed on drop.
pub struct Browser {
    runtime: tokio::runtime::Runtime,
    client: Option<Client>,
    driver: Child,
    base: String,
    _profile: tempfile::TempDir,
}

impl Browser {
    /// A fresh browser (its own profile, so nothing is remembered) pointed at `console`'s server.
    pub fn start(console: &Console) -> Self {
        let port = TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let driver = Command::new(chromedriver())
            .arg(format!("--port={port}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver starts");
        let driver_url = format!("http://127.0.0.1:{port}");
        let status = reqwest::blocking::Client::new();
        wait_for("chromedriver to answer", Duration::from_secs(30), || {
            let body: Value = status
                .get(format!("{driver_url}/status"))
                .send()
                .ok()?
                .json()
                .ok()?;
            (body["value"]["ready"] == true).then_some(())
        });
        let profile = tempfile::tempdir().unwrap();
        let capabilities = json!({
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": chromium(),
                "args": [
                    "--headless=new",
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-dev-shm-usage",
                    "--disable-quic",
                    "--no-first-run",
                    "--disable-background-networking",
                    "--disable-component-update",
                    "--disable-sync",
                    format!("--user-data-dir={}", profile.path().display()),
                    "--window-size=1280,800",
                ],
            },
        });
        let Value::Object(capabilities) = capabilities else {
            unreachable!()
        };
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let client = runtime
            .block_on(
                ClientBuilder::new(HttpConnector::new())
                    .capabilities(capabilities)
                    .connect(&driver_url),
            )
            .expect("chromedriver opens a Chromium session");
        let browser = Self {
            runtime,
            client: Some(client),
            driver,
            base: console.url(""),
            _profile: profile,
        };
        browser.viewport(1280, 800);
        browser
    }

    fn client(&self) -> &Client {
        self.client.as_ref().unwrap()
    }

    fn block<T, E: std::fmt::Debug>(
        &self,
        what: &str,
        future: impl std::future::Future<Output = Result<T, E>>,
    ) -> T {
        self.runtime
            .block_on(future)
            .unwrap_or_else(|e| self.fail(&format!("{what}: {e:?}")))
    }

    /// Panics with what the page showed, keeping a screenshot of it beside the build.
    pub fn fail(&self, message: &str) -> ! {
        let shot = failure_dir().join(format!(
            "{}.png",
            std::thread::current()
                .name()
                .unwrap_or("test")
                .replace("::", "-")
        ));
        if let Ok(png) = self.runtime.block_on(self.client().screenshot()) {
            let _ = std::fs::write(&shot, png);
        }
        let state = self
            .runtime
            .block_on(self.client().execute(
                "const t = s => { const e = document.querySelector(s); return e ? e.textContent.trim() : null; };
                 const p = document.getElementById('page');
                 return JSON.stringify({url: location.href, error: t('#error'), status: t('#status'),
                   login_error: t('#login-error'), whoami: t('#whoami'),
                   page: p ? p.outerHTML.slice(0, 3000) : null});",
                vec![],
            ))
            .map(|v| v.to_string())
            .unwrap_or_else(|e| format!("(no page state: {e})"));
        panic!("{message}\npage: {state}\nscreenshot: {}", shot.display());
    }

    /// Sets the viewport (not the window) to `width`×`height` CSS pixels.
    pub fn viewport(&self, width: u32, height: u32) {
        let client = self.client();
        self.block("resize", client.set_window_size(width, height));
        let inner = self.js("return [window.innerWidth, window.innerHeight];", vec![]);
        let (iw, ih) = (inner[0].as_u64().unwrap(), inner[1].as_u64().unwrap());
        let w = (2 * width as u64).saturating_sub(iw) as u32;
        let h = (2 * height as u64).saturating_sub(ih) as u32;
        if (w, h) != (width, height) {
            self.block("resize", client.set_window_size(w, h));
        }
    }

    pub fn goto(&self, path: &str) {
        let url = format!("{}{path}", self.base);
        self.block(&format!("goto {url}"), self.client().goto(&url));
    }

    /// Runs `script` (a function body; its arguments in `arguments`) in the page.
    pub fn js(&self, script: &str, args: Vec<Value>) -> Value {
        self.block("script", self.client().execute(script, args))
    }

    /// Polls `probe` until it answers; on timeout the failure shows the page.
    pub fn wait<T>(
        &self,
        what: &str,
        timeout: Duration,
        mut probe: impl FnMut(&Self) -> Option<T>,
    ) -> T {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(value) = probe(self) {
                return value;
            }
            if Instant::now() >= deadline {
                self.fail(&format!(
                    "timed out after {} s waiting for {what}",
                    timeout.as_secs()
                ));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The trimmed text of the first element `css` matches, if any.
    pub fn text(&self, css: &str) -> Option<String> {
        self.js(
            "const e = document.querySelector(arguments[0]); return e ? e.textContent.trim() : null;",
            vec![json!(css)],
        )
        .as_str()
        .map(str::to_string)
    }

    /// The trimmed texts of every element `css` matches.
    pub fn texts(&self, css: &str) -> Vec<String> {
        self.js(
            "return [...document.querySelectorAll(arguments[0])].map(e => e.textContent.trim());",
            vec![json!(css)],
        )
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap().to_string())
        .collect()
    }

    pub fn count(&self, css: &str) -> usize {
        self.js(
            "return document.querySelectorAll(arguments[0]).length;",
            vec![json!(css)],
        )
        .as_u64()
        .unwrap() as usize
    }

    /// How many elements `css` matches that are rendered (take up space on the page).
    pub fn count_visible(&self, css: &str) -> usize {
        self.js(
            "return [...document.querySelectorAll(arguments[0])]
                .filter(e => e.getClientRects().length > 0 && getComputedStyle(e).visibility !== 'hidden')
                .length;",
            vec![json!(css)],
        )
        .as_u64()
        .unwrap() as usize
    }

    pub fn attr(&self, css: &str, name: &str) -> Option<String> {
        self.js(
            "const e = document.querySelector(arguments[0]); return e ? e.getAttribute(arguments[1]) : null;",
            vec![json!(css), json!(name)],
        )
        .as_str()
        .map(str::to_string)
    }

    /// The current value of an input.
    pub fn value(&self, css: &str) -> String {
        self.js(
            "const e = document.querySelector(arguments[0]); return e ? e.value : null;",
            vec![json!(css)],
        )
        .as_str()
        .unwrap_or_else(|| self.fail(&format!("no input {css}")))
        .to_string()
    }

    /// A real click (the driver moves the pointer there), waiting for the element to appear first.
    pub fn click(&self, css: &str) {
        let element = self.find(css);
        self.block(&format!("click {css}"), element.click());
    }

    /// Types into the element as a user would (`\u{e007}` is Enter).
    pub fn type_into(&self, css: &str, text: &str) {
        let element = self.find(css);
        self.block(&format!("type into {css}"), element.send_keys(text));
    }

    pub fn clear(&self, css: &str) {
        let element = self.find(css);
        self.block(&format!("clear {css}"), element.clear());
    }

    fn find(&self, css: &str) -> fantoccini::elements::Element {
        self.wait(&format!("{css} to appear"), UI, |b| {
            b.runtime.block_on(b.client().find(Locator::Css(css))).ok()
        })
    }

    /// The console's start page, and its login form once it decided a key is needed.
    pub fn open_login(&self) {
        self.goto("/console");
        self.wait("the login form", UI, |b| {
            (b.count_visible("form#login input#login-key") == 1).then_some(())
        });
        assert_eq!(
            self.attr("input#login-key", "type").as_deref(),
            Some("password")
        );
        assert_eq!(
            self.text("label[for=login-key]").as_deref(),
            Some("Access key")
        );
    }

    /// Records, from now until the next full load, what the page's policy refused and every uncaught
    /// script error: the console renders every page without reloading, so this covers all it draws.
    pub fn watch_for_faults(&self) {
        self.js(
            "if (!window.loreFaults) {
               window.loreFaults = [];
               document.addEventListener('securitypolicyviolation',
                 e => window.loreFaults.push('policy refused ' + e.violatedDirective + ': ' + e.blockedURI + ' ' +
                   (e.sample || '')));
               window.addEventListener('error', e => window.loreFaults.push('error: ' + e.message));
               window.addEventListener('unhandledrejection',
                 e => window.loreFaults.push('unhandled rejection: ' + (e.reason && e.reason.stack || e.reason)));
             }",
            vec![],
        );
    }

    /// Asserts that nothing [`watch_for_faults`](Self::watch_for_faults) records happened.
    pub fn assert_no_faults(&self) {
        let faults = self.js("return window.loreFaults || [];", vec![]);
        if faults.as_array().is_some_and(|f| !f.is_empty()) {
            self.fail(&format!("the page had faults: {faults}"));
        }
    }

    /// Reloads the document, as the browser's reload button.
    pub fn reload(&self) {
        self.block("reload", self.client().refresh());
    }

    /// Types `key` into the login form and presses "Sign in".
    pub fn submit_key(&self, key: &str) {
        self.clear("input#login-key");
        self.type_into("input#login-key", key);
        let button = self.wait("the Sign in button", UI, |b| {
            b.runtime
                .block_on(b.client().find(Locator::XPath(
                    "//form[@id='login']//button[normalize-space()='Sign in']",
                )))
                .ok()
        });
        self.block("click Sign in", button.click());
    }

    /// Signs in as `(actor, key)` of role `role` and waits for the role's first page.
    pub fn sign_in(&self, (actor, key): (&str, &str), role: &str) {
        self.open_login();
        self.watch_for_faults();
        self.submit_key(key);
        let expected = format!("{actor} · {role}");
        self.wait(&format!("#whoami to say {expected}"), UI, |b| {
            (b.text("#whoami").as_deref() == Some(expected.as_str())).then_some(())
        });
        self.wait_loaded();
    }

    /// Signs out through the header button, back to the login form.
    pub fn sign_out(&self) {
        self.assert_no_faults();
        self.click("#sign-out");
        self.wait("the login form after signing out", UI, |b| {
            (b.count_visible("input#login-key") == 1).then_some(())
        });
        assert_eq!(
            self.js("return sessionStorage.getItem('lore.key');", vec![]),
            Value::Null,
            "signing out forgets the key"
        );
    }

    /// Waits until the current page has fetched and drawn its data.
    pub fn wait_loaded(&self) -> String {
        self.wait("#page[data-loaded=true]", UI, |b| {
            b.attr("#page[data-loaded=true]", "data-page")
        })
    }

    /// Goes to a page through its nav link, as a user would, and waits until it has loaded.
    pub fn page(&self, name: &str) {
        let link = format!("nav[aria-label=Pages] a[href='#/{name}']");
        let already = self.attr("#page", "data-page").as_deref() == Some(name);
        if !already {
            self.click(&link);
        }
        self.wait(&format!("page {name} to load"), UI, |b| {
            (b.attr("#page[data-loaded=true]", "data-page").as_deref() == Some(name)).then_some(())
        });
        assert_eq!(
            self.attr(&link, "aria-current").as_deref(),
            Some("page"),
            "the nav marks the current page"
        );
        assert_eq!(self.error(), None, "page {name} shows an error");
    }

    /// The error area's text, when it shows one.
    pub fn error(&self) -> Option<String> {
        self.js(
            "const e = document.getElementById('error');
             return e && e.getClientRects().length > 0 && e.textContent.trim() ? e.textContent.trim() : null;",
            vec![],
        )
        .as_str()
        .map(str::to_string)
    }

    /// The nav links' texts in order.
    pub fn nav(&self) -> Vec<String> {
        self.js(
            "return [...document.querySelectorAll('nav[aria-label=Pages] a')]
                .filter(e => e.getClientRects().length > 0).map(e => e.textContent.trim());",
            vec![],
        )
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap().to_string())
        .collect()
    }

    /// Waits until `#status` contains `needle`; returns the whole text.
    pub fn wait_status(&self, needle: &str, timeout: Duration) -> String {
        self.wait(&format!("#status to say {needle:?}"), timeout, |b| {
            b.text("#status").filter(|t| t.contains(needle))
        })
    }

    /// Whether every image `css` matches has loaded with real pixels.
    pub fn images_loaded(&self, css: &str) -> bool {
        self.js(
            "const all = [...document.querySelectorAll(arguments[0])];
             return all.length > 0 && all.every(i => i.complete && i.naturalWidth > 0);",
            vec![json!(css)],
        ) == true
    }

    /// Saves the viewport as `<name>.png` into the screenshot directory.
    pub fn screenshot(&self, name: &str) -> PathBuf {
        // Screenshots show the page at rest: no focus ring from the last click, fonts and images laid out.
        self.js(
            "document.activeElement && document.activeElement.blur && document.activeElement.blur();",
            vec![],
        );
        let png = self.block("screenshot", self.client().screenshot());
        let path = screenshot_dir().join(format!("{name}.png"));
        std::fs::write(&path, png).unwrap();
        path
    }

    /// Sends absolute paths to a file input, as a user choosing several files at once.
    pub fn choose_files(&self, css: &str, files: &[PathBuf]) {
        let paths: Vec<String> = files
            .iter()
            .map(|f| std::fs::canonicalize(f).unwrap().display().to_string())
            .collect();
        self.type_into(css, &paths.join("\n"));
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if let Some(client) = self.client.take() {
            let _ = self.runtime.block_on(client.close());
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// The numbers in a text, in order ("3 / 256" -> [3, 256]).
pub fn numbers(text: &str) -> Vec<u64> {
    text.split(|c: char| !c.is_ascii_digit())
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect()
}
