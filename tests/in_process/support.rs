//! Fixtures of the in-process tests: generated object views and engines on the synthetic feature backend
//! over temporary stores.

use std::ops::Deref;

use lore::config::Config;
use lore::engine::{CropInput, Engine};
use lore_features::synthetic_service;
use lore_learner::Label;
use lore_vision::ImageInput;

pub const SIDE: u32 = 64;
/// Side of the PNGs served for stored and queued crops (square crops are scaled to it).
pub const THUMBNAIL_SIDE: u32 = 96;
const FEATURE_DIM: usize = 64;

/// The categories [`taught`] teaches; [`NOVEL`] is not taught by it.
pub const TAUGHT: [&str; 2] = ["ball", "stripes"];
pub const NOVEL: &str = "checker";

/// RGB pixels of view `view` of a generated object: `ball` is a red disc on blue, `stripes` green and
/// yellow bands, `checker` a magenta and black checkerboard. Each view shifts the pattern and the
/// brightness a little, as a robot's views of one object would.
pub fn pixels(category: &str, view: u32) -> Vec<u8> {
    let shift = i64::from(view % 4) * 2 - 3;
    let brightness = (view % 3) as u8 * 4;
    let side = i64::from(SIDE);
    let mut data = Vec::with_capacity((SIDE * SIDE * 3) as usize);
    for y in 0..side {
        for x in 0..side {
            let px: [u8; 3] = match category {
                "ball" => {
                    let (dx, dy) = (x - 32 - shift, y - 32 + shift);
                    if dx * dx + dy * dy < 18 * 18 {
                        [220, 30, 40]
                    } else {
                        [20, 40, 200]
                    }
                }
                "stripes" => {
                    if (y + shift).rem_euclid(16) < 8 {
                        [30, 180, 50]
                    } else {
                        [230, 220, 40]
                    }
                }
                "checker" => {
                    if ((x + shift) / 8 + y / 8) % 2 == 0 {
                        [240, 20, 240]
                    } else {
                        [10, 10, 10]
                    }
                }
                other => panic!("no generator for category {other}"),
            };
            data.extend(px.map(|v| v.saturating_add(brightness)));
        }
    }
    data
}

/// A view as raw pixels.
pub fn crop(category: &str, view: u32) -> CropInput {
    CropInput {
        rgb: ImageInput::Raw {
            width: SIDE,
            height: SIDE,
            channels: 3,
            data: pixels(category, view),
        },
        depth: None,
        mask: None,
    }
}

/// A view as a PNG file's bytes.
pub fn png(category: &str, view: u32) -> Vec<u8> {
    let image = image::RgbImage::from_raw(SIDE, SIDE, pixels(category, view))
        .expect("the generated pixels fill the image");
    let mut bytes = Vec::new();
    image
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .expect("PNG encoding of a generated view");
    bytes
}

/// Bytes that decode as no image format.
pub fn garbage_crop() -> CropInput {
    CropInput {
        rgb: ImageInput::encoded(b"this is not an image".to_vec()),
        depth: None,
        mask: None,
    }
}

pub fn label(category: &str) -> Label {
    Label {
        category: category.to_owned(),
        instance: None,
    }
}

pub fn instance_label(category: &str, instance: &str) -> Label {
    Label {
        category: category.to_owned(),
        instance: Some(instance.to_owned()),
    }
}

/// An engine over its own temporary store; the store lives as long as this value.
pub struct TestEngine {
    engine: Engine,
    dir: tempfile::TempDir,
}

impl Deref for TestEngine {
    type Target = Engine;

    fn deref(&self) -> &Engine {
        &self.engine
    }
}

impl TestEngine {
    pub fn engine(&self) -> Engine {
        self.engine.clone()
    }

    /// Stops the engine's threads and flushes the store, then hands the store's directory back, so a
    /// test can reopen it.
    pub async fn shutdown(self) -> tempfile::TempDir {
        let engine = self.engine;
        tokio::task::spawn_blocking(move || engine.shutdown())
            .await
            .expect("shutdown task")
            .expect("shutdown");
        self.dir
    }
}

pub fn config(dir: &std::path::Path, tweak: impl FnOnce(&mut Config)) -> Config {
    let mut config = Config::with_data_dir(dir);
    tweak(&mut config);
    config
}

/// A fresh engine with an empty store, its configuration changed by `tweak`.
pub fn open_with(tweak: impl FnOnce(&mut Config)) -> TestEngine {
    let dir = tempfile::tempdir().expect("temporary directory");
    let engine = reopen(&dir, tweak);
    TestEngine { engine, dir }
}

/// An engine over an existing store directory.
pub fn reopen(dir: &tempfile::TempDir, tweak: impl FnOnce(&mut Config)) -> Engine {
    let features = synthetic_service(FEATURE_DIM).expect("synthetic feature service");
    Engine::open_with_features(config(dir.path(), tweak), features).expect("engine opens")
}

pub fn wrap(engine: Engine, dir: tempfile::TempDir) -> TestEngine {
    TestEngine { engine, dir }
}

pub fn open() -> TestEngine {
    open_with(|_| {})
}

/// Views taught as examples of each taught category.
pub const TAUGHT_VIEWS: [u32; 4] = [0, 2, 4, 6];

/// An engine that learned [`TAUGHT_VIEWS`] of each of [`TAUGHT`].
pub async fn taught_with(tweak: impl FnOnce(&mut Config)) -> TestEngine {
    let engine = open_with(tweak);
    let examples = TAUGHT
        .into_iter()
        .flat_map(|c| TAUGHT_VIEWS.map(|view| (crop(c, view), label(c))))
        .collect();
    engine
        .learn_examples(examples)
        .await
        .expect("examples learned");
    engine
}

pub async fn taught() -> TestEngine {
    taught_with(|_| {}).await
}
