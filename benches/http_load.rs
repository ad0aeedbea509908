//! End-to-end HTTP classification load: the real `lore` binary, real RGB-D
//! crops from the Washington RGB-D subset (`../shared/data/rgbd-washington`),
//! multipart uploads of RGB, 16-bit depth and mask PNGs as a robot posts them.
//!
//! The server is taught three views of each instance, then classified with the
//! other views: first by one client back to back (latency percentiles), then by
//! several concurrent clients (throughput). Latencies are wall time at the
//! client, so they include HTTP, decoding, preprocessing, both CNN passes and
//! the learner.
//!
//! `cargo bench --bench http_load -- [--requests N] [--clients C] [--seconds S]`

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use reqwest::blocking::{multipart, Client};
use serde_json::Value;

mod common;
use common::numeric_flags;

#[path = "../tests/common/mod.rs"]
mod service;
use service::{shared_data, LoreProcess};

struct Options {
    requests: usize,
    clients: usize,
    seconds: f64,
}

fn options() -> Options {
    let f = numeric_flags();
    let get = |name: &str, default: f64| f.get(name).copied().unwrap_or(default);
    Options {
        requests: get("requests", 300.0) as usize,
        clients: get("clients", 4.0).max(1.0) as usize,
        seconds: get("seconds", 20.0),
    }
}

/// One RGB-D crop as files: `<name>_crop.png`, `_depthcrop.png`, `_maskcrop.png`.
#[derive(Clone)]
struct Crop {
    category: String,
    instance: String,
    rgb: Vec<u8>,
    depth: Vec<u8>,
    mask: Option<Vec<u8>>,
}

fn crops(root: &Path) -> Vec<Crop> {
    let mut files: Vec<PathBuf> = Vec::new();
    for category in std::fs::read_dir(root).into_iter().flatten().flatten() {
        for instance in std::fs::read_dir(category.path())
            .into_iter()
            .flatten()
            .flatten()
        {
            for f in std::fs::read_dir(instance.path())
                .into_iter()
                .flatten()
                .flatten()
            {
                if f.file_name().to_string_lossy().ends_with("_crop.png") {
                    files.push(f.path());
                }
            }
        }
    }
    files.sort();
    files
        .into_iter()
        .filter_map(|rgb| {
            let stem = rgb
                .to_string_lossy()
                .trim_end_matches("_crop.png")
                .to_string();
            let depth = std::fs::read(format!("{stem}_depthcrop.png")).ok()?;
            let instance_dir = rgb.parent()?;
            Some(Crop {
                category: instance_dir.parent()?.file_name()?.to_string_lossy().into(),
                instance: instance_dir.file_name()?.to_string_lossy().into(),
                rgb: std::fs::read(&rgb).ok()?,
                depth,
                mask: std::fs::read(format!("{stem}_maskcrop.png")).ok(),
            })
        })
        .collect()
}

fn crop_form(crop: &Crop) -> multipart::Form {
    let png = |bytes: &[u8], name: &str| {
        multipart::Part::bytes(bytes.to_vec())
            .file_name(format!("{name}.png"))
            .mime_str("image/png")
            .expect("mime type")
    };
    let mut form = multipart::Form::new()
        .part("rgb", png(&crop.rgb, "rgb"))
        .part("depth", png(&crop.depth, "depth"));
    if let Some(mask) = &crop.mask {
        form = form.part("mask", png(mask, "mask"));
    }
    form
}

fn teach(http: &Client, server: &LoreProcess, examples: &[&Crop]) {
    for crop in examples {
        let form = crop_form(crop)
            .text("category", crop.category.clone())
            .text("instance", crop.instance.clone());
        let response = http
            .post(server.url("/v1/examples"))
            .multipart(form)
            .send()
            .expect("examples request");
        assert!(response.status().is_success(), "{:?}", response.text());
    }
}

/// Classifies one crop; returns the client-side latency and whether the
/// category was right.
fn classify(http: &Client, server: &LoreProcess, crop: &Crop) -> (Duration, bool) {
    let t = Instant::now();
    let response = http
        .post(server.url("/v1/classify"))
        .multipart(crop_form(crop))
        .send()
        .expect("classify request");
    let status = response.status();
    let body: Value = response.json().expect("JSON answer");
    let elapsed = t.elapsed();
    assert!(status.is_success(), "{body}");
    (elapsed, body["category"] == crop.category.as_str())
}

fn report(name: &str, mut lat: Vec<Duration>, elapsed: Duration, right: usize) {
    lat.sort();
    let at = |p: f64| {
        let i = ((lat.len() as f64 - 1.0) * p).round() as usize;
        lat[i].as_secs_f64() * 1e3
    };
    println!(
        "{name:<22} n={:>5}  {:>6.1} frames/s  p50 {:>6.1} ms  p90 {:>6.1} ms  p99 {:>6.1} ms  max {:>6.1} ms  right {:.3}",
        lat.len(),
        lat.len() as f64 / elapsed.as_secs_f64(),
        at(0.5),
        at(0.9),
        at(0.99),
        lat.last().unwrap().as_secs_f64() * 1e3,
        right as f64 / lat.len() as f64,
    );
}

fn main() {
    let o = options();
    let root = shared_data().join("rgbd-washington");
    let all = crops(&root);
    if all.is_empty() {
        println!(
            "skipping: no RGB-D crops under {} (set LORE_SHARED_DATA)",
            root.display()
        );
        return;
    }
    // Three views of each instance are taught; the rest are queries.
    let mut taught = std::collections::BTreeMap::<(String, String), usize>::new();
    let (mut train, mut queries) = (Vec::new(), Vec::new());
    for c in &all {
        let n = taught
            .entry((c.category.clone(), c.instance.clone()))
            .or_default();
        if *n < 3 {
            *n += 1;
            train.push(c);
        } else {
            queries.push(c.clone());
        }
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let server = LoreProcess::start(dir.path(), &[]);
    let http = Client::new();
    teach(&http, &server, &train);
    println!(
        "server: {} taught views of {} instances, {} query crops (mean {:.0} KiB of PNG per request)",
        train.len(),
        taught.len(),
        queries.len(),
        queries
            .iter()
            .map(|c| c.rgb.len() + c.depth.len() + c.mask.as_ref().map_or(0, Vec::len))
            .sum::<usize>() as f64
            / queries.len() as f64
            / 1024.0
    );
    for crop in queries.iter().take(10) {
        classify(&http, &server, crop);
    }

    let start = Instant::now();
    let (mut lat, mut right) = (Vec::new(), 0);
    for i in 0..o.requests {
        let (d, ok) = classify(&http, &server, &queries[i % queries.len()]);
        lat.push(d);
        right += usize::from(ok);
    }
    report("1 client", lat, start.elapsed(), right);

    let start = Instant::now();
    let results: Vec<(Vec<Duration>, usize)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..o.clients)
            .map(|c| {
                let (server, queries) = (&server, &queries);
                s.spawn(move || {
                    let http = Client::new();
                    let (mut lat, mut right) = (Vec::new(), 0);
                    let mut i = c * 7;
                    while start.elapsed().as_secs_f64() < o.seconds {
                        let (d, ok) = classify(&http, server, &queries[i % queries.len()]);
                        lat.push(d);
                        right += usize::from(ok);
                        i += 1;
                    }
                    (lat, right)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("client"))
            .collect()
    });
    let elapsed = start.elapsed();
    let right = results.iter().map(|r| r.1).sum();
    let lat = results.into_iter().flat_map(|r| r.0).collect();
    report(&format!("{} clients", o.clients), lat, elapsed, right);
    server.terminate();
}
