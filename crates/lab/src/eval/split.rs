//! The held-out-instance split that every protocol draws, offline (over feature rows) and in the robot loop
//! (over scanned views). Views are grouped by category and instance
//! in name order, so a seed fixes every draw; a draw picks distinct instances of each category at random, and
//! a protocol holds out the first (and, where it needs calibration evidence, the second). Holding out
//! whole instances, not views, is what recognition faces: a new object of a known category.

use std::collections::BTreeMap;

use rand::seq::{IndexedRandom, SliceRandom};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::eval::dataset::View;

/// Row indices grouped by category, then instance, both in name order.
#[derive(Debug, Clone, Default)]
pub struct InstanceGroups<'a> {
    categories: BTreeMap<&'a str, BTreeMap<&'a str, Vec<usize>>>,
}

/// Instances drawn from one category, with their rows.
#[derive(Debug, Clone)]
pub struct DrawnCategory<'a, 'g> {
    pub category: &'a str,
    /// The instances drawn, in the order drawn.
    pub drawn: Vec<(&'a str, &'g [usize])>,
    /// Every instance of the category, in name order.
    pub all: Vec<(&'a str, &'g [usize])>,
}

impl DrawnCategory<'_, '_> {
    /// Rows of every instance but the first `held` drawn, one list per instance, in name order.
    pub fn rows_except(&self, held: usize) -> Vec<Vec<usize>> {
        let held: Vec<&str> = self.drawn.iter().take(held).map(|(n, _)| *n).collect();
        self.all
            .iter()
            .filter(|(n, _)| !held.contains(n))
            .map(|(_, rows)| rows.to_vec())
            .collect()
    }
}

impl<'a> InstanceGroups<'a> {
    /// Groups rows given as `(row, category, instance)`; rows keep their given order within an instance.
    pub fn new(rows: impl IntoIterator<Item = (usize, &'a str, &'a str)>) -> Self {
        let mut categories: BTreeMap<&str, BTreeMap<&str, Vec<usize>>> = BTreeMap::new();
        for (row, category, instance) in rows {
            categories
                .entry(category)
                .or_default()
                .entry(instance)
                .or_default()
                .push(row);
        }
        Self { categories }
    }

    /// Every instance as `(category, instance, rows)`, in name order.
    pub fn instances(&self) -> impl Iterator<Item = (&'a str, &'a str, &[usize])> + '_ {
        self.categories.iter().flat_map(|(&c, instances)| {
            instances
                .iter()
                .map(move |(&i, rows)| (c, i, rows.as_slice()))
        })
    }

    /// Categories in name order with their number of instances.
    pub fn instance_counts(&self) -> impl Iterator<Item = (&'a str, usize)> + '_ {
        self.categories.iter().map(|(&c, i)| (c, i.len()))
    }

    /// `count` distinct instances of `category` drawn from `rng` (fewer when it has fewer).
    pub fn draw_category(
        &self,
        category: &str,
        count: usize,
        rng: &mut ChaCha8Rng,
    ) -> DrawnCategory<'a, '_> {
        let Some((&name, instances)) = self.categories.get_key_value(category) else {
            return DrawnCategory {
                category: "",
                drawn: Vec::new(),
                all: Vec::new(),
            };
        };
        let all: Vec<(&str, &[usize])> = instances
            .iter()
            .map(|(&n, rows)| (n, rows.as_slice()))
            .collect();
        let drawn = if count == 1 {
            all.choose(rng).copied().into_iter().collect()
        } else {
            all.choose_multiple(rng, count).copied().collect()
        };
        DrawnCategory {
            category: name,
            drawn,
            all,
        }
    }

    /// Every category (in name order) with all its instances in an order drawn from `rng`: for protocols
    /// that hold out the first and teach some of the rest.
    pub fn shuffle(&self, rng: &mut ChaCha8Rng) -> Vec<DrawnCategory<'a, '_>> {
        self.categories
            .iter()
            .map(|(&category, instances)| {
                let all: Vec<(&str, &[usize])> = instances
                    .iter()
                    .map(|(&n, rows)| (n, rows.as_slice()))
                    .collect();
                let mut drawn = all.clone();
                drawn.shuffle(rng);
                DrawnCategory {
                    category,
                    drawn,
                    all,
                }
            })
            .collect()
    }

    /// [`Self::draw_category`] for every category, in name order.
    pub fn draw(&self, count: usize, rng: &mut ChaCha8Rng) -> Vec<DrawnCategory<'a, '_>> {
        let names: Vec<&str> = self.categories.keys().copied().collect();
        names
            .into_iter()
            .map(|c| self.draw_category(c, count, rng))
            .collect()
    }
}

/// The teaching stream of `instances`: one instance after another in a random order, each instance's views
/// reshuffled on every one of `passes` passes, as a robot shown one object at a time would see them.
pub fn teaching_order<R: AsRef<[usize]>>(
    mut instances: Vec<R>,
    passes: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<usize> {
    instances.shuffle(rng);
    let mut order = Vec::new();
    for rows in &instances {
        let mut rows = rows.as_ref().to_vec();
        for _ in 0..passes {
            rows.shuffle(rng);
            order.extend(&rows);
        }
    }
    order
}

// --- the robot loop's draws: objects of scanned views, and the turntable layout ---------------------------
//
// Two layouts are understood. With several instances per category (ETH-80, Leibe & Schiele 2003) instances
// are held out whole, so a test view is always of an object the server never saw. With one instance per
// category photographed around a turntable (COIL-100, Nene, Nayar & Murase 1996) the poses alternate: even
// poses are offered for teaching and odd ones tested, and whole objects are held out for novelty.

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

/// Every object of the scanned views, in name order (categories, then instances), with its views in scan
/// order: the grouping of [`InstanceGroups`], over views instead of feature rows.
pub fn objects(views: &[View]) -> Vec<Object> {
    let groups = InstanceGroups::new(
        views
            .iter()
            .enumerate()
            .map(|(i, v)| (i, v.category.as_str(), v.instance.as_str())),
    );
    groups
        .instances()
        .map(|(category, instance, rows)| Object {
            category: category.to_owned(),
            instance: instance.to_owned(),
            views: rows.to_vec(),
        })
        .collect()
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
    use rand::SeedableRng;

    fn groups() -> InstanceGroups<'static> {
        let labels = [
            ("cup", "a"),
            ("cup", "b"),
            ("cup", "a"),
            ("pear", "x"),
            ("pear", "y"),
            ("pear", "z"),
            ("cup", "c"),
        ];
        InstanceGroups::new(labels.iter().enumerate().map(|(i, (c, n))| (i, *c, *n)))
    }

    #[test]
    fn a_draw_holds_out_distinct_instances_fixed_by_the_seed() {
        let g = groups();
        let a = g.draw(2, &mut ChaCha8Rng::seed_from_u64(3));
        let b = g.draw(2, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(a.len(), 2);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.drawn, y.drawn);
            assert_eq!(x.drawn.len(), 2);
            assert_ne!(x.drawn[0].0, x.drawn[1].0);
            let rest = x.rows_except(1);
            assert_eq!(rest.len(), 2);
            assert!(!rest.contains(&x.drawn[0].1.to_vec()));
        }
        let cup = &a[0];
        assert_eq!(cup.category, "cup");
        assert_eq!(cup.all[0], ("a", &[0, 2][..]));
    }

    #[test]
    fn every_instance_is_held_out_under_some_seed() {
        let g = groups();
        let mut held: Vec<&str> = (0..64)
            .map(|s| g.draw(1, &mut ChaCha8Rng::seed_from_u64(s))[0].drawn[0].0)
            .collect();
        held.sort_unstable();
        held.dedup();
        assert_eq!(held, ["a", "b", "c"]);
    }

    #[test]
    fn a_shuffle_orders_every_instance_of_each_category() {
        let g = groups();
        for drawn in g.shuffle(&mut ChaCha8Rng::seed_from_u64(5)) {
            let mut names: Vec<&str> = drawn.drawn.iter().map(|(n, _)| *n).collect();
            names.sort_unstable();
            let all: Vec<&str> = drawn.all.iter().map(|(n, _)| *n).collect();
            assert_eq!(names, all);
        }
    }

    #[test]
    fn teaching_order_keeps_instances_together_and_repeats_passes() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let order = teaching_order(vec![vec![0, 1, 2], vec![10, 11]], 2, &mut rng);
        assert_eq!(order.len(), 10);
        let first_is_small = order[0] < 10;
        let (head, tail) = order.split_at(if first_is_small { 6 } else { 4 });
        assert!(head.iter().all(|&i| (i < 10) == first_is_small));
        assert!(tail.iter().all(|&i| (i < 10) != first_is_small));
    }
}

#[cfg(test)]
mod robot_tests {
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
