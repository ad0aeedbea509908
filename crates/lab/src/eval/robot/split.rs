//! Which views a protocol teaches, offers and tests, drawn per run from the scanned dataset.
//!
//! Two layouts are understood. With several instances per category (ETH-80, Leibe & Schiele 2003)
//! instances are held out whole, so a test view is always of an object the server never saw. With
//! one instance per category photographed around a turntable (COIL-100, Nene, Nayar & Murase 1996)
//! the poses alternate: even poses are offered for teaching and odd ones tested, and whole objects
//! are held out for novelty.

use std::collections::BTreeMap;

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::eval::dataset::View;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// Several instances per category.
    Instances,
    /// One instance per category, views around a turntable.
    Turntable,
}

/// One object instance and its views (indices into the scanned views).
#[derive(Debug, Clone)]
pub struct Object {
    pub category: String,
    pub instance: String,
    pub views: Vec<usize>,
}

/// Objects in scan order (categories and instances alphabetical).
pub fn objects(views: &[View]) -> Vec<Object> {
    let mut out: Vec<Object> = Vec::new();
    for (i, v) in views.iter().enumerate() {
        match out.last_mut() {
            Some(o) if o.category == v.category && o.instance == v.instance => o.views.push(i),
            _ => out.push(Object {
                category: v.category.clone(),
                instance: v.instance.clone(),
                views: vec![i],
            }),
        }
    }
    out
}

/// Object indices per category, in scan order.
pub fn by_category(objects: &[Object]) -> BTreeMap<&str, Vec<usize>> {
    let mut m: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, o) in objects.iter().enumerate() {
        m.entry(o.category.as_str()).or_default().push(i);
    }
    m
}

pub fn layout(objects: &[Object]) -> Layout {
    let cats = by_category(objects);
    if cats.values().all(|o| o.len() == 1) {
        Layout::Turntable
    } else {
        Layout::Instances
    }
}

/// The turntable angle of a view named `<object>-<angle>.<ext>` (COIL-100's naming).
pub fn pose_deg(view: &View) -> Option<u32> {
    let stem = view.rgb.file_stem()?.to_str()?;
    let (_, angle) = stem.rsplit_once('-')?;
    angle.parse().ok()
}

/// Even poses are offered, odd ones tested: with the 5° steps of COIL-100 that is every 10°, so the
/// nearest taught pose of a test view is always 5° away. Names without an angle use the frame order.
pub fn even_pose(view: &View) -> bool {
    match pose_deg(view) {
        Some(a) => (a / 5) % 2 == 0,
        None => view.frame % 2 == 0,
    }
}

/// Objects held out of a turntable run: a tenth, at least one, never all.
pub fn turntable_held_out(n: usize) -> usize {
    if n < 2 {
        0
    } else {
        (n as f64 / 10.0).round().clamp(1.0, (n - 1) as f64) as usize
    }
}

/// `objects` shuffled.
pub fn shuffled<T: Clone>(items: &[T], rng: &mut ChaCha8Rng) -> Vec<T> {
    let mut v = items.to_vec();
    v.shuffle(rng);
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn view(category: &str, instance: &str, file: &str, frame: u64) -> View {
        View {
            category: category.into(),
            instance: instance.into(),
            sequence: None,
            frame,
            rgb: PathBuf::from(file),
            mask: None,
            depth: None,
        }
    }

    #[test]
    fn layouts_and_poses() {
        let eth = vec![
            view("cup", "cup1", "cup1-000-000.jpg", 0),
            view("cup", "cup1", "cup1-022-090.jpg", 1),
            view("cup", "cup2", "cup2-000-000.jpg", 0),
        ];
        let o = objects(&eth);
        assert_eq!(o.len(), 2);
        assert_eq!(o[0].views, vec![0, 1]);
        assert_eq!(layout(&o), Layout::Instances);
        let coil = vec![
            view("obj002", "obj002", "obj002-000.jpg", 0),
            view("obj002", "obj002", "obj002-005.jpg", 1),
            view("obj002", "obj002", "obj002-010.jpg", 2),
            view("obj003", "obj003", "obj003-355.jpg", 0),
        ];
        assert_eq!(layout(&objects(&coil)), Layout::Turntable);
        let even: Vec<bool> = coil.iter().map(even_pose).collect();
        assert_eq!(even, vec![true, false, true, false]);
        assert_eq!(pose_deg(&coil[3]), Some(355));
        assert_eq!(turntable_held_out(99), 10);
        assert_eq!(turntable_held_out(4), 1);
        assert_eq!(turntable_held_out(1), 0);
    }
}
