//! Dataset folders: `<root>/<category>/<instance>/<view files>`.
//!
//! A view is an RGB image (`.png`, `.jpg`, `.jpeg`) with an optional foreground mask beside it
//! (`<stem>-mask.png` or `<stem>_maskcrop.png`) and optional depth (`<stem>_depthcrop.png` or
//! `<stem>-depth.png`). The RGB-D Object Dataset's names are understood as well:
//! `<instance>_<sequence>_<frame>_crop.png` with `_depthcrop.png` and `_maskcrop.png`, where the
//! sequence is the camera height of a turntable recording.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::Serialize;

/// One view of one object instance.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct View {
    pub category: String,
    pub instance: String,
    /// Recording sequence (camera height) when the file names carry one.
    pub sequence: Option<String>,
    /// Position of the view within its instance and sequence, in file order.
    pub frame: u64,
    pub rgb: PathBuf,
    pub mask: Option<PathBuf>,
    pub depth: Option<PathBuf>,
}

/// Limits for quick runs on part of a dataset.
#[derive(Debug, Clone, Copy, Default)]
pub struct Subset {
    /// Keep the first categories (alphabetically).
    pub categories: Option<usize>,
    /// Keep the first instances (alphabetically) of each category.
    pub instances: Option<usize>,
}

const MASK_SUFFIXES: [&str; 2] = ["-mask", "_maskcrop"];
const DEPTH_SUFFIXES: [&str; 2] = ["_depthcrop", "-depth"];

fn is_image(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    lower.ends_with(".png") || lower.ends_with(".jpg") || lower.ends_with(".jpeg")
}

fn stem(name: &str) -> &str {
    name.rsplit_once('.').map_or(name, |(s, _)| s)
}

fn sorted_dirs(dir: &Path) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let entry = entry?;
        if entry.file_type()?.is_dir() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if !name.starts_with('.') {
                out.push((name, entry.path()));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Sequence and frame from an RGB-D Object Dataset stem `<instance>_<seq>_<frame>` (the `_crop`
/// suffix already removed).
fn parse_sequence(instance: &str, base: &str) -> Option<(String, u64)> {
    let rest = base.strip_prefix(instance)?.strip_prefix('_')?;
    let (seq, frame) = rest.split_once('_')?;
    if seq.is_empty() || !seq.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((seq.to_string(), frame.parse().ok()?))
}

/// Lists the views of one instance folder.
fn instance_views(category: &str, instance: &str, dir: &Path) -> anyhow::Result<Vec<View>> {
    let mut names: Vec<String> = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let entry = entry?;
        if entry.file_type()?.is_file() {
            names.push(entry.file_name().to_string_lossy().into_owned());
        }
    }
    names.sort();
    let present: std::collections::BTreeSet<&str> = names.iter().map(String::as_str).collect();
    let mut views = Vec::new();
    for name in &names {
        if !is_image(name) {
            continue;
        }
        let s = stem(name);
        if MASK_SUFFIXES
            .iter()
            .chain(&DEPTH_SUFFIXES)
            .any(|suf| s.ends_with(suf))
        {
            continue;
        }
        let base = s.strip_suffix("_crop").unwrap_or(s);
        let find = |suffixes: &[&str]| {
            suffixes
                .iter()
                .map(|suf| format!("{base}{suf}.png"))
                .find(|f| present.contains(f.as_str()))
                .map(|f| dir.join(f))
        };
        let (sequence, frame) = match parse_sequence(instance, base) {
            Some((seq, frame)) => (Some(seq), frame),
            None => (None, 0),
        };
        views.push(View {
            category: category.to_string(),
            instance: instance.to_string(),
            sequence,
            frame,
            rgb: dir.join(name),
            mask: find(&MASK_SUFFIXES),
            depth: find(&DEPTH_SUFFIXES),
        });
    }
    // Turntable frames in recording order; other views keep the sorted file order.
    views.sort_by(|a, b| {
        (a.sequence.as_ref().map(|s| s.parse::<u64>().ok()), a.frame)
            .cmp(&(b.sequence.as_ref().map(|s| s.parse::<u64>().ok()), b.frame))
            .then_with(|| a.rgb.cmp(&b.rgb))
    });
    let mut counters: BTreeMap<Option<String>, u64> = BTreeMap::new();
    for v in &mut views {
        let c = counters.entry(v.sequence.clone()).or_insert(0);
        v.frame = *c;
        *c += 1;
    }
    Ok(views)
}

/// Reads a dataset folder.
pub fn scan(root: &Path, selection: Subset) -> anyhow::Result<Vec<View>> {
    let mut views = Vec::new();
    let categories = sorted_dirs(root)?;
    if categories.is_empty() {
        bail!(
            "{} has no category folders (expected <root>/<category>/<instance>/<views>)",
            root.display()
        );
    }
    for (category, cdir) in categories
        .into_iter()
        .take(selection.categories.unwrap_or(usize::MAX))
    {
        for (instance, idir) in sorted_dirs(&cdir)?
            .into_iter()
            .take(selection.instances.unwrap_or(usize::MAX))
        {
            views.extend(instance_views(&category, &instance, &idir)?);
        }
    }
    if views.is_empty() {
        bail!("no views found under {}", root.display());
    }
    Ok(views)
}

/// Every `step`-th view of each instance and sequence, in recording order.
pub fn subsample(views: &[usize], all: &[View], step: usize) -> Vec<usize> {
    let step = step.max(1);
    views
        .iter()
        .copied()
        .filter(|&i| all[i].frame % step as u64 == 0)
        .collect()
}

/// Counts for the report.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub categories: usize,
    pub instances: usize,
    pub views: usize,
    pub with_depth: usize,
    pub with_mask: usize,
    pub sequences: Vec<String>,
}

pub fn summary(views: &[View]) -> Summary {
    let cats: std::collections::BTreeSet<&str> =
        views.iter().map(|v| v.category.as_str()).collect();
    let insts: std::collections::BTreeSet<(&str, &str)> = views
        .iter()
        .map(|v| (v.category.as_str(), v.instance.as_str()))
        .collect();
    let seqs: std::collections::BTreeSet<&str> =
        views.iter().filter_map(|v| v.sequence.as_deref()).collect();
    Summary {
        categories: cats.len(),
        instances: insts.len(),
        views: views.len(),
        with_depth: views.iter().filter(|v| v.depth.is_some()).count(),
        with_mask: views.iter().filter(|v| v.mask.is_some()).count(),
        sequences: seqs.into_iter().map(str::to_string).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn washington_names_carry_sequence_and_frame() {
        assert_eq!(
            parse_sequence("apple_1", "apple_1_4_101"),
            Some(("4".into(), 101))
        );
        assert_eq!(parse_sequence("apple1", "apple1-022-090"), None);
    }

    #[test]
    fn layouts_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let inst = dir.path().join("cup").join("cup_1");
        std::fs::create_dir_all(&inst).unwrap();
        for f in [
            "cup_1_1_1_crop.png",
            "cup_1_1_1_depthcrop.png",
            "cup_1_1_1_maskcrop.png",
            "cup_1_1_6_crop.png",
            "cup_1_2_1_crop.png",
            "cup_1_1_1_loc.txt",
        ] {
            std::fs::write(inst.join(f), b"x").unwrap();
        }
        let g = dir.path().join("pear").join("pear1");
        std::fs::create_dir_all(&g).unwrap();
        for f in [
            "pear1-000-000.jpg",
            "pear1-000-000-mask.png",
            "pear1-022-090.jpg",
        ] {
            std::fs::write(g.join(f), b"x").unwrap();
        }
        let views = scan(dir.path(), Subset::default()).unwrap();
        assert_eq!(views.len(), 5);
        let w: Vec<_> = views.iter().filter(|v| v.category == "cup").collect();
        assert_eq!(w[0].sequence.as_deref(), Some("1"));
        assert!(w[0].depth.is_some() && w[0].mask.is_some());
        assert_eq!((w[1].frame, w[1].depth.is_none()), (1, true));
        assert_eq!(w[2].sequence.as_deref(), Some("2"));
        let p: Vec<_> = views.iter().filter(|v| v.category == "pear").collect();
        assert!(p[0].mask.is_some() && p[0].sequence.is_none());
        assert_eq!(p[1].frame, 1);
        let all: Vec<usize> = (0..views.len()).collect();
        assert_eq!(subsample(&all, &views, 2).len(), 3);
    }
}
