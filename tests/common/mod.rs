//! Shared helpers for the service's end-to-end tests (the server itself is `lore_client::launcher::Server`):
//! data sets, the ETH-80 feature cache, images and vector arithmetic.
// Each test binary uses its own part of these.
#![allow(dead_code, unused_imports)]

pub mod pki;

use image::imageops::FilterType;
use image::RgbImage;
use std::path::{Path, PathBuf};

pub use lore_client::launcher::Server;
pub use lore_client::locations::{data_set, model_dir, shared_data};
pub use lore_client::Crop;

/// A multipart body with one `rgb` part per file, nothing beside them.
pub fn rgb_form(files: &[PathBuf]) -> reqwest::blocking::multipart::Form {
    lore_client::http::crop_form(&rgb_crops(files))
}

/// Each file as a crop of its colour alone.
pub fn rgb_crops(files: &[PathBuf]) -> Vec<Crop> {
    Crop::read_rgb_files(files).unwrap()
}

/// Whether ETH-80 is there; a test that needs it says why it skips when not.
pub fn eth80_present() -> bool {
    data_set("eth80").is_some()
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
