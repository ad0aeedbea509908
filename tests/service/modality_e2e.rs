//! Answers that do not depend on whether depth came along, through the real server: objects of the RGB-D
//! Object Dataset (Lai, Bo, Ren & Fox 2011) learned from RGB crops and asked with RGB + depth + mask, and
//! the reverse, against asking in the modality they were learned in. Every answer's category is the top of
//! its own ranking.

use crate::common;

use std::path::PathBuf;

use common::{shared_data, Server};
use reqwest::blocking::Client;
use serde_json::Value;

/// Learned crops per object, as a tutor teaching from a few photos would.
const LEARNED: usize = 3;

struct Crop {
    category: String,
    rgb: PathBuf,
    depth: PathBuf,
    mask: Option<PathBuf>,
}

fn crops() -> Option<Vec<Crop>> {
    let root = shared_data().join("rgbd-washington");
    if !root.is_dir() {
        eprintln!(
            "skipping: the RGB-D Object Dataset subset is not under {}",
            root.display()
        );
        return None;
    }
    let mut out = Vec::new();
    let mut objects: Vec<PathBuf> = std::fs::read_dir(&root)
        .unwrap()
        .flat_map(|c| std::fs::read_dir(c.unwrap().path()).unwrap())
        .map(|i| i.unwrap().path())
        .collect();
    objects.sort();
    for dir in objects {
        let category = dir
            .parent()
            .unwrap()
            .file_name()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.to_string_lossy().ends_with("_crop.png"))
            .collect();
        files.sort();
        for rgb in files {
            let stem = rgb
                .to_string_lossy()
                .trim_end_matches("_crop.png")
                .to_string();
            let depth = PathBuf::from(format!("{stem}_depthcrop.png"));
            let mask = PathBuf::from(format!("{stem}_maskcrop.png"));
            out.push(Crop {
                category: category.clone(),
                rgb,
                depth,
                mask: mask.is_file().then_some(mask),
            });
        }
    }
    Some(out)
}

/// One crop's files, with or without its depth (the mask comes along either way: it is not depth).
fn files(crop: &Crop, depth: bool) -> lore_client::Crop {
    lore_client::Crop::read(
        &crop.rgb,
        depth.then_some(crop.depth.as_path()),
        crop.mask.as_deref(),
    )
    .unwrap()
}

/// Learns `LEARNED` crops per object (evenly spread over its sequence) in one modality; returns the rest.
fn learn<'a>(server: &Server, crops: &'a [Crop], depth: bool) -> Vec<&'a Crop> {
    let mut by_category: std::collections::BTreeMap<&str, Vec<&Crop>> = Default::default();
    for c in crops {
        by_category.entry(&c.category).or_default().push(c);
    }
    let mut rest = Vec::new();
    for (category, list) in by_category {
        let step = list.len() / LEARNED;
        for (k, c) in list.iter().enumerate() {
            if k % step == 0 && k / step < LEARNED {
                server
                    .client()
                    .learn(category, None, &[files(c, depth)])
                    .expect("the server learns");
            } else {
                rest.push(*c);
            }
        }
    }
    server.client().settle().unwrap();
    rest
}

/// Category accuracy over the crops asked with or without depth, checking every answer's consistency:
/// the query is compared with depth exactly when it came with depth and everything learned did too.
fn accuracy(
    http: &Client,
    server: &Server,
    crops: &[&Crop],
    depth: bool,
    learned_with_depth: bool,
) -> f64 {
    let mut right = 0;
    for c in crops {
        let answer: Value = http
            .post(server.url("/v1/classify"))
            .multipart(lore_client::http::crop_form(&[files(c, depth)]))
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_eq!(
            answer["category"], answer["top_k"][0]["category"],
            "an answer's category is the top of its ranking: {answer}"
        );
        let expected = if depth && learned_with_depth {
            "rgb_depth"
        } else {
            "rgb"
        };
        assert_eq!(answer["compared_on"], expected, "{answer}");
        right += usize::from(answer["category"] == c.category.as_str());
    }
    right as f64 / crops.len() as f64
}

#[test]
fn answers_hold_with_and_without_depth() {
    let Some(crops) = crops() else {
        return;
    };
    let http = Client::new();
    for learned_with_depth in [false, true] {
        let data = tempfile::tempdir().unwrap();
        let server = Server::start(data.path(), &[]).expect("lore starts");
        let rest = learn(&server, &crops, learned_with_depth);
        let same = accuracy(
            &http,
            &server,
            &rest,
            learned_with_depth,
            learned_with_depth,
        );
        let other = accuracy(
            &http,
            &server,
            &rest,
            !learned_with_depth,
            learned_with_depth,
        );
        let learned = if learned_with_depth { "RGB-D" } else { "RGB" };
        let asked = if learned_with_depth { "RGB" } else { "RGB-D" };
        eprintln!(
            "learned {learned}: asked {learned} {same:.4}, asked {asked} {other:.4} ({} crops)",
            rest.len()
        );
        // The goal: at least 98 % of the same-modality accuracy. Measured: 1.0000 and 1.0000 learned from
        // RGB, 1.0000 and 0.9973 learned from RGB-D. (On this subset comparing the fused vectors regardless
        // also measured 1.0000 now that the whitening is estimated exactly; the `compared_on` checks above
        // are what pins the rule.)
        assert!(
            other >= 0.98 * same,
            "learned {learned}, asked {asked}: {other:.4} against {same:.4}"
        );
        assert!(same >= 0.97, "learned and asked {learned}: {same:.4}");
        assert!(server.terminate());
    }
}
