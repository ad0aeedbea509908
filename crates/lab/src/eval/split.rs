//! The held-out-instance split that every offline protocol draws. Views are grouped by category and instance
//! in name order, so a seed fixes every draw; a draw picks distinct instances of each category at random, and
//! a protocol holds out the first (and, where it needs calibration evidence, the second). Holding out
//! whole instances, not views, is what recognition faces: a new object of a known category.

use std::collections::BTreeMap;

use rand::seq::{IndexedRandom, SliceRandom};
use rand_chacha::ChaCha8Rng;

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
