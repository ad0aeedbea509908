//! Per-view feature vectors, extracted once and kept on disk.
//!
//! Each view is stored un-fused, as the RGB feature vector and (when the view has depth) the
//! surface-normals feature vector, so one extraction serves every modality. Records are keyed by
//! the SHA-256 of the preprocessing mode and the bytes of the view's RGB, depth and mask files;
//! the files are named after the model id, so another model or changed files never reuse a stale
//! vector. Each process appends to a segment file of its own, so evaluations may run side by side,
//! and an interrupted extraction keeps what it finished.

use std::collections::HashMap;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context;
use serde::Serialize;
use sha2::{Digest, Sha256};

use super::dataset::View;
use lore::engine::{CropInput, Perceiver};
use lore_vision::ImageInput;

/// Preprocessing of a view before the CNN.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Preprocess {
    /// The service pipeline: hole filling, normals, squaring, resizing, background fading.
    Full,
    /// The same without background fading (resize only for square RGB views).
    Plain,
}

impl Preprocess {
    pub fn name(self) -> &'static str {
        match self {
            Self::Full => "full",
            Self::Plain => "plain",
        }
    }
}

/// The un-fused feature vectors of one view.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewFeatures {
    pub rgb: Vec<f32>,
    pub normals: Option<Vec<f32>>,
}

type Key = [u8; 32];

/// Vectors of one model, loaded from the segments `<dir>/<model id>*.features` and appended to a
/// segment of this process's own, so concurrent evaluations never write into one file.
pub struct FeatureCache {
    path: PathBuf,
    entries: HashMap<Key, ViewFeatures>,
}

fn file_stem(model_id: &str) -> String {
    model_id
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    bytes
        .get(at..at + 4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

fn read_f32s(bytes: &[u8], at: usize, n: usize) -> Option<Vec<f32>> {
    let slice = bytes.get(at..at + 4 * n)?;
    Some(
        slice
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
    )
}

/// Largest feature vector a record may hold; anything else is a torn or foreign record.
const MAX_DIM: usize = 1 << 16;

/// Reads the records of one segment up to the first incomplete or implausible one (a segment
/// whose writer was interrupted ends in a partial record).
fn read_segment(bytes: &[u8], entries: &mut HashMap<Key, ViewFeatures>) {
    let mut at = 0usize;
    while let (Some(key), Some(n_rgb), Some(n_norm)) = (
        bytes.get(at..at + 32),
        read_u32(bytes, at + 32),
        read_u32(bytes, at + 36),
    ) {
        let (n_rgb, n_norm) = (n_rgb as usize, n_norm as usize);
        if n_rgb == 0 || n_rgb > MAX_DIM || (n_norm != 0 && n_norm != n_rgb) {
            break;
        }
        let start = at + 40;
        let Some(rgb) = read_f32s(bytes, start, n_rgb) else {
            break;
        };
        let normals = if n_norm == 0 {
            None
        } else {
            match read_f32s(bytes, start + 4 * n_rgb, n_norm) {
                Some(v) => Some(v),
                None => break,
            }
        };
        let mut k = [0u8; 32];
        k.copy_from_slice(key);
        entries.insert(k, ViewFeatures { rgb, normals });
        at = start + 4 * (n_rgb + n_norm);
    }
}

impl FeatureCache {
    /// Opens the cache of `model_id` in `dir`, reading every segment of that model.
    pub fn open(dir: &Path, model_id: &str) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let stem = file_stem(model_id);
        let mut entries = HashMap::new();
        let mut segments: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("reading {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                    n.ends_with(".features")
                        && n.strip_prefix(stem.as_str())
                            .is_some_and(|r| r.starts_with('.'))
                })
            })
            .collect();
        segments.sort();
        for seg in &segments {
            let mut bytes = Vec::new();
            std::fs::File::open(seg)
                .and_then(|mut f| f.read_to_end(&mut bytes))
                .with_context(|| format!("reading {}", seg.display()))?;
            read_segment(&bytes, &mut entries);
        }
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let path = dir.join(format!("{stem}.{}-{nanos}.features", std::process::id()));
        Ok(Self { path, entries })
    }

    /// The segment this process appends to (created on the first extraction).
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn get(&self, key: &Key) -> Option<&ViewFeatures> {
        self.entries.get(key)
    }

    fn append(&mut self, out: &mut impl Write, key: Key, f: ViewFeatures) -> std::io::Result<()> {
        out.write_all(&key)?;
        let n_norm = f.normals.as_ref().map_or(0, Vec::len);
        out.write_all(&(f.rgb.len() as u32).to_le_bytes())?;
        out.write_all(&(n_norm as u32).to_le_bytes())?;
        for v in f.rgb.iter().chain(f.normals.iter().flatten()) {
            out.write_all(&v.to_le_bytes())?;
        }
        self.entries.insert(key, f);
        Ok(())
    }
}

/// The files of one view, read once for hashing and extraction.
struct ViewBytes {
    rgb: Vec<u8>,
    depth: Option<Vec<u8>>,
    mask: Option<Vec<u8>>,
}

fn read_view(v: &View) -> anyhow::Result<ViewBytes> {
    let read = |p: &Path| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
    Ok(ViewBytes {
        rgb: read(&v.rgb)?,
        depth: v.depth.as_deref().map(read).transpose()?,
        mask: v.mask.as_deref().map(read).transpose()?,
    })
}

fn key_of(b: &ViewBytes, preprocess: Preprocess) -> Key {
    let mut h = Sha256::new();
    h.update(b"lore-eval-view-v1\0");
    h.update(preprocess.name().as_bytes());
    for part in [Some(&b.rgb), b.depth.as_ref(), b.mask.as_ref()] {
        match part {
            Some(bytes) => {
                h.update([1u8]);
                h.update((bytes.len() as u64).to_le_bytes());
                h.update(bytes);
            }
            None => h.update([0u8]),
        }
    }
    h.finalize().into()
}

fn extract(perceiver: &Perceiver, b: ViewBytes) -> anyhow::Result<ViewFeatures> {
    let crop = CropInput {
        rgb: ImageInput::encoded(b.rgb),
        depth: b.depth.map(ImageInput::encoded),
        mask: b.mask.map(ImageInput::encoded),
    };
    let (prepared, _, _) = perceiver.prepare(&crop)?;
    let mut images = vec![prepared.rgb];
    let has_normals = prepared.normals.is_some();
    if let Some(n) = prepared.normals {
        images.push(n);
    }
    let mut out = perceiver
        .features
        .embed_blocking(images)
        .map_err(lore::error::Error::from)?
        .into_iter();
    let rgb = out.next().context("the model returned no output")?.features;
    let normals = if has_normals {
        Some(
            out.next()
                .context("the model returned no normals output")?
                .features,
        )
    } else {
        None
    };
    Ok(ViewFeatures { rgb, normals })
}

/// What extraction did, for the report.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ExtractionStats {
    pub preprocess: String,
    pub views: usize,
    pub from_cache: usize,
    pub extracted: usize,
    pub seconds: f64,
    /// Mean wall time per extracted view (both modalities), in milliseconds.
    pub ms_per_view: f64,
}

/// The features of every view, extracting (with `workers` threads preparing images while the
/// inference thread batches) what the cache lacks.
pub fn features_for(
    views: &[View],
    preprocess: Preprocess,
    cache: &mut FeatureCache,
    perceiver: Option<&Perceiver>,
    workers: usize,
    progress: bool,
) -> anyhow::Result<(Vec<ViewFeatures>, ExtractionStats)> {
    let started = Instant::now();
    let mut perceiver = perceiver.cloned();
    if let Some(p) = perceiver.as_mut() {
        p.options.fade = preprocess == Preprocess::Full;
    }
    // Hash everything first: cheap next to the CNN, and it tells what is missing.
    let mut keys = Vec::with_capacity(views.len());
    let mut missing = Vec::new();
    for (i, v) in views.iter().enumerate() {
        let b = read_view(v)?;
        let k = key_of(&b, preprocess);
        if cache.get(&k).is_none() {
            missing.push(i);
        }
        keys.push(k);
    }
    let from_cache = views.len() - missing.len();
    if !missing.is_empty() {
        let perceiver = perceiver
            .context("features are missing from the cache and no feature model is loaded")?;
        if progress {
            eprintln!(
                "extracting features of {} views ({} cached, preprocessing {})",
                missing.len(),
                from_cache,
                preprocess.name()
            );
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(cache.path())
            .with_context(|| format!("opening {}", cache.path().display()))?;
        let mut out = BufWriter::new(file);
        let next = AtomicUsize::new(0);
        let (tx, rx) = crossbeam_channel::bounded::<(usize, anyhow::Result<ViewFeatures>)>(64);
        let result: anyhow::Result<()> = std::thread::scope(|s| {
            for _ in 0..workers.max(1) {
                let tx = tx.clone();
                let (next, missing, perceiver) = (&next, &missing, &perceiver);
                s.spawn(move || loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = missing.get(j) else { break };
                    let r = read_view(&views[i]).and_then(|b| {
                        extract(perceiver, b)
                            .with_context(|| format!("extracting {}", views[i].rgb.display()))
                    });
                    if tx.send((i, r)).is_err() {
                        break;
                    }
                });
            }
            drop(tx);
            let mut done = 0usize;
            for (i, r) in rx {
                match r {
                    Ok(f) => {
                        cache.append(&mut out, keys[i], f)?;
                        done += 1;
                        if progress && done % 200 == 0 {
                            out.flush()?;
                            eprintln!(
                                "  {done}/{} views, {:.1} s",
                                missing.len(),
                                started.elapsed().as_secs_f64()
                            );
                        }
                    }
                    Err(e) => {
                        // Stop the workers quickly; what finished stays cached.
                        next.store(usize::MAX / 2, Ordering::Relaxed);
                        out.flush()?;
                        return Err(e);
                    }
                }
            }
            out.flush()?;
            Ok(())
        });
        result?;
    }
    let seconds = started.elapsed().as_secs_f64();
    let extracted = missing.len();
    let features = keys
        .iter()
        .map(|k| {
            cache
                .get(k)
                .cloned()
                .context("feature vector missing after extraction")
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((
        features,
        ExtractionStats {
            preprocess: preprocess.name().into(),
            views: views.len(),
            from_cache,
            extracted,
            seconds,
            ms_per_view: if extracted > 0 {
                seconds * 1000.0 / extracted as f64
            } else {
                0.0
            },
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_survive_reopening_and_truncation() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = FeatureCache::open(dir.path(), "m@1/avg").unwrap();
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(c.path())
            .unwrap();
        let mut out = BufWriter::new(file);
        let a = ViewFeatures {
            rgb: vec![1.0, 2.0],
            normals: Some(vec![3.0, 4.0]),
        };
        let b = ViewFeatures {
            rgb: vec![5.0, 6.0],
            normals: None,
        };
        c.append(&mut out, [1; 32], a.clone()).unwrap();
        c.append(&mut out, [2; 32], b.clone()).unwrap();
        out.flush().unwrap();
        drop(out);
        let path = c.path().to_path_buf();
        let len = std::fs::metadata(&path).unwrap().len();
        // A torn final record is dropped, the earlier one kept; another process's segment is read.
        let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        f.set_len(len - 3).unwrap();
        let other = FeatureCache::open(dir.path(), "m@1/avg").unwrap();
        assert_ne!(other.path(), path);
        assert_eq!(other.len(), 1);
        assert_eq!(other.get(&[1; 32]), Some(&a));
        assert_eq!(other.get(&[2; 32]), None);
        assert!(FeatureCache::open(dir.path(), "m@2/avg")
            .unwrap()
            .is_empty());
    }
}
