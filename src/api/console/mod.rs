//! The browser console: a single page served by lore itself, for operators and tutors. Its files are embedded
//! in the binary at build time (see `build.rs`), so a running service needs nothing else and fetches nothing
//! from elsewhere; `--console-dir` serves them from a folder instead, for working on the console.
//!
//! The files hold no data and are served to anyone; the page signs in with an access key and then makes the
//! same authenticated API calls any client makes, so the console can do exactly what its key's role may.

use std::path::Path;

use axum::extract::{Path as UrlPath, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::get;
use axum::Router;
use sha2::{Digest, Sha256};

use super::error::ApiError;
use crate::engine::Engine;
use crate::error::Error;

/// Every console file: (name, bytes).
const EMBEDDED: &[(&str, &[u8])] = include!(concat!(env!("OUT_DIR"), "/console_assets.rs"));

/// Where the console lives.
pub const PATH: &str = "/console/";

/// The page may load only its own files and talk only to this server: no inline script or style, no framing.
const CONTENT_SECURITY_POLICY: &str = "default-src 'self'; img-src 'self' blob: data:; style-src 'self'; \
     script-src 'self'; connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'none'; \
     frame-ancestors 'none'";

pub fn routes() -> Router<Engine> {
    Router::new()
        .route("/", get(|| async { Redirect::permanent(PATH) }))
        .route("/console", get(|| async { Redirect::permanent(PATH) }))
        .route("/console/", get(index))
        .route("/console/{file}", get(file))
}

async fn index(State(engine): State<Engine>, headers: HeaderMap) -> Response {
    serve(&engine, "index.html", &headers)
}

async fn file(
    State(engine): State<Engine>,
    UrlPath(name): UrlPath<String>,
    headers: HeaderMap,
) -> Response {
    serve(&engine, &name, &headers)
}

fn serve(engine: &Engine, name: &str, headers: &HeaderMap) -> Response {
    let bytes = match engine.config().console_dir.as_deref() {
        Some(dir) => from_folder(dir, name),
        None => EMBEDDED
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, b)| Ok(b.to_vec()))
            .unwrap_or_else(|| Err(missing(name))),
    };
    let bytes = match bytes {
        Ok(bytes) => bytes,
        Err(e) => return ApiError(e).into_response(),
    };
    // Revalidated on every load (`no-cache`), answered with 304 while unchanged: a new release's console is
    // picked up at once, an unchanged one costs a round trip and no bytes.
    let etag = format!("\"{}\"", hex(&Sha256::digest(&bytes)[..12]));
    let unchanged = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(',').any(|tag| tag.trim() == etag));
    let mut response = if unchanged {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        ([(header::CONTENT_TYPE, content_type(name))], bytes).into_response()
    };
    let h = response.headers_mut();
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CONTENT_SECURITY_POLICY),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    if let Ok(value) = HeaderValue::from_str(&etag) {
        h.insert(header::ETAG, value);
    }
    response
}

/// Reads one file of the folder; a name that could leave it is simply not one of its files.
fn from_folder(dir: &Path, name: &str) -> Result<Vec<u8>, Error> {
    if name.is_empty() || name.starts_with('.') || name.contains(['/', '\\']) {
        return Err(missing(name));
    }
    std::fs::read(dir.join(name)).map_err(|_| missing(name))
}

fn missing(name: &str) -> Error {
    let shown: String = name.chars().take(64).collect();
    Error::NotFound(format!("the console has no file {shown:?}"))
}

fn content_type(name: &str) -> &'static str {
    match name.rsplit_once('.').map(|(_, ext)| ext) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("svg") => "image/svg+xml",
        Some("png") => "image/png",
        Some("ico") => "image/x-icon",
        Some("json") => "application/json",
        _ => "application/octet-stream",
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_serves_only_its_own_files() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("main.js"), b"1").unwrap();
        assert_eq!(from_folder(dir.path(), "main.js").unwrap(), b"1");
        for escape in ["../Cargo.toml", "..", ".hidden", "a/b", "a\\b", ""] {
            assert!(
                matches!(from_folder(dir.path(), escape), Err(Error::NotFound(_))),
                "{escape}"
            );
        }
    }

    #[test]
    fn the_page_and_its_modules_are_built_in_with_their_types() {
        for name in ["index.html", "main.js", "api.js", "dom.js", "console.css"] {
            assert!(
                EMBEDDED.iter().any(|(n, b)| *n == name && !b.is_empty()),
                "{name} is not embedded"
            );
        }
        // A module importing one that is not built in would fail only in a browser.
        for (name, bytes) in EMBEDDED.iter().filter(|(n, _)| n.ends_with(".js")) {
            let text = std::str::from_utf8(bytes).unwrap();
            for import in text.lines().filter(|l| l.starts_with("import ")) {
                let target = import
                    .rsplit_once(" from './")
                    .and_then(|(_, rest)| rest.strip_suffix("';"))
                    .unwrap_or_else(|| panic!("{name}: {import:?} is not a flat relative import"));
                assert!(
                    EMBEDDED.iter().any(|(n, _)| *n == target),
                    "{name} imports {target}, which is not embedded"
                );
            }
        }
        assert_eq!(content_type("index.html"), "text/html; charset=utf-8");
        assert_eq!(content_type("main.js"), "text/javascript; charset=utf-8");
    }
}
