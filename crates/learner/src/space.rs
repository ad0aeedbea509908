//! The exact nearest-node search: node rows in one contiguous matrix, the
//! f32 scan over them (the oracle), and the probe that answers the same
//! queries from the rows' int8 codes, re-scoring only the rows the codes
//! cannot rule out.

use super::codes::RowCodes;
use super::distance::{raw_distance, raw_distances};
use super::graph::NodeId;
use super::metric::Metric;
use std::collections::HashMap;

/// Rows of all live nodes in one contiguous matrix, with the node id and class
/// of every slot, and the rows' int8 codes that searches scan first. Deletion
/// swaps the last row into the hole, so ids, not slots, are the stable handles.
#[derive(Debug, Clone, Default)]
pub(crate) struct Space {
    pub dim: usize,
    pub metric: Metric,
    rows: Vec<f32>,
    codes: RowCodes,
    pub ids: Vec<NodeId>,
    pub classes: Vec<u32>,
    pub slot_of: HashMap<NodeId, usize>,
}

/// Below this many rows a single thread scans faster than two.
const PARALLEL_SCAN_MIN_ROWS: usize = 4096;

impl Space {
    pub fn new(dim: usize, metric: Metric) -> Self {
        Self {
            dim,
            metric,
            ..Self::default()
        }
    }

    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn row(&self, slot: usize) -> &[f32] {
        &self.rows[slot * self.dim..(slot + 1) * self.dim]
    }

    pub fn row_of(&self, id: NodeId) -> Option<&[f32]> {
        self.slot_of.get(&id).map(|&s| self.row(s))
    }

    /// Changes `id`'s row in place (and its code with it).
    pub fn update_row(&mut self, id: NodeId, change: impl FnOnce(&mut [f32])) {
        let d = self.dim;
        if let Some(&s) = self.slot_of.get(&id) {
            let row = &mut self.rows[s * d..(s + 1) * d];
            change(row);
            self.codes.set(s, row);
        }
    }

    pub fn push(&mut self, id: NodeId, class: u32, row: &[f32]) {
        self.slot_of.insert(id, self.ids.len());
        self.ids.push(id);
        self.classes.push(class);
        self.rows.extend_from_slice(row);
        self.codes.push(row);
    }

    pub fn remove(&mut self, id: NodeId) {
        let Some(slot) = self.slot_of.remove(&id) else {
            return;
        };
        let last = self.ids.len() - 1;
        if slot != last {
            let d = self.dim;
            let (head, tail) = self.rows.split_at_mut(last * d);
            head[slot * d..(slot + 1) * d].copy_from_slice(&tail[..d]);
            self.ids[slot] = self.ids[last];
            self.classes[slot] = self.classes[last];
            self.slot_of.insert(self.ids[slot], slot);
        }
        self.codes.swap_remove(slot, self.dim);
        self.ids.pop();
        self.classes.pop();
        self.rows.truncate(last * self.dim);
    }

    pub fn distance_to(&self, q: &[f32], id: NodeId) -> Option<f32> {
        self.row_of(id).map(|r| raw_distance(self.metric, q, r))
    }

    /// Distance bounds from `q` to every slot, from which exact nearest-row
    /// queries re-score only the rows that could qualify.
    pub fn probe<'a>(&'a self, q: &'a [f32]) -> Probe<'a> {
        Probe::new(self, q)
    }

    /// Raw f32 distances from `q` to every slot, in slot order: the oracle the
    /// probe's answers equal.
    pub fn scan(&self, q: &[f32]) -> Vec<f32> {
        let n = self.len();
        let mut out = vec![0.0f32; n];
        let d = self.dim;
        let metric = self.metric;
        let fill = |rows: &[f32], out: &mut [f32]| {
            for (o, r) in out.iter_mut().zip(raw_distances(metric, q, rows)) {
                *o = r;
            }
        };
        if n >= PARALLEL_SCAN_MIN_ROWS {
            let half = n / 2;
            let (o1, o2) = out.split_at_mut(half);
            let (r1, r2) = self.rows.split_at(half * d);
            std::thread::scope(|s| {
                s.spawn(|| fill(r1, o1));
                fill(r2, o2);
            });
        } else {
            fill(&self.rows, &mut out);
        }
        out
    }

    /// The `k` nearest slots among those accepted by `keep`, as (raw distance,
    /// id) sorted by distance then id, so ties never depend on slot order.
    pub fn nearest_filtered(
        &self,
        dists: &[f32],
        k: usize,
        keep: impl Fn(usize) -> bool,
    ) -> Vec<(f32, NodeId)> {
        let mut best: Vec<(f32, NodeId)> = Vec::with_capacity(k + 1);
        for (slot, &dv) in dists.iter().enumerate() {
            if !keep(slot) {
                continue;
            }
            let id = self.ids[slot];
            if best.len() == k {
                let worst = best[k - 1];
                if (dv, id) >= worst {
                    continue;
                }
            }
            let pos = best.partition_point(|&(bd, bid)| (bd, bid) < (dv, id));
            best.insert(pos, (dv, id));
            best.truncate(k);
        }
        best
    }
}

/// Distance intervals from one query to every row, and exact selections from
/// them.
pub(crate) struct Probe<'a> {
    space: &'a Space,
    q: &'a [f32],
    /// Lower and upper bound of each slot's raw distance.
    lo: Vec<f32>,
    hi: Vec<f32>,
}

impl<'a> Probe<'a> {
    pub fn new(space: &'a Space, q: &'a [f32]) -> Self {
        let (lo, hi) = space.codes.intervals(space.metric, q);
        Self { space, q, lo, hi }
    }

    /// The `k` nearest slots accepted by `keep`, ranked by raw distance plus
    /// `bias(slot)`, as (ranking value, id) sorted by value then id: exactly
    /// what ranking the f32 distances of every slot gives.
    pub fn nearest(
        &self,
        k: usize,
        keep: impl Fn(usize) -> bool,
        bias: Option<&dyn Fn(usize) -> f32>,
    ) -> Vec<(f32, NodeId)> {
        if k == 0 {
            return Vec::new();
        }
        let b = |slot: usize| bias.map_or(0.0, |f| f(slot));
        // The k-th smallest upper bound: no row whose lower bound exceeds it can
        // be among the k nearest.
        let mut uppers: Vec<f32> = Vec::with_capacity(k + 1);
        for slot in 0..self.hi.len() {
            if !keep(slot) {
                continue;
            }
            let h = self.hi[slot] + b(slot);
            if uppers.len() == k && h >= uppers[k - 1] {
                continue;
            }
            let pos = uppers.partition_point(|&u| u <= h);
            uppers.insert(pos, h);
            uppers.truncate(k);
        }
        let Some(&cut) = uppers.last() else {
            return Vec::new();
        };
        let cut = if uppers.len() < k { f32::INFINITY } else { cut };
        let mut best: Vec<(f32, NodeId)> = Vec::with_capacity(k + 1);
        for slot in 0..self.lo.len() {
            if self.lo[slot] + b(slot) > cut || !keep(slot) {
                continue;
            }
            let v = raw_distance(self.space.metric, self.q, self.space.row(slot)) + b(slot);
            let id = self.space.ids[slot];
            if best.len() == k && (v, id) >= best[k - 1] {
                continue;
            }
            let pos = best.partition_point(|&e| e < (v, id));
            best.insert(pos, (v, id));
            best.truncate(k);
        }
        best
    }

    /// The raw distance to the nearest row of every class present and that
    /// row's node, indexed by class (infinite distance for classes without
    /// rows); ties go to the smaller id, as in [`Probe::nearest`].
    pub fn nearest_per_class(&self, classes: usize) -> Vec<(f32, NodeId)> {
        let mut cut = vec![f32::INFINITY; classes];
        for (slot, &h) in self.hi.iter().enumerate() {
            let c = self.space.classes[slot] as usize;
            cut[c] = cut[c].min(h);
        }
        let mut best = vec![(f32::INFINITY, NodeId::MAX); classes];
        for (slot, &l) in self.lo.iter().enumerate() {
            let c = self.space.classes[slot] as usize;
            if l > cut[c] {
                continue;
            }
            let v = raw_distance(self.space.metric, self.q, self.space.row(slot));
            let id = self.space.ids[slot];
            if (v, id) < best[c] {
                best[c] = (v, id);
            }
        }
        best
    }

    /// Rows an unfiltered `nearest(k)` re-scores: how tight the bounds are.
    #[cfg(test)]
    pub fn rescored(&self, k: usize) -> usize {
        let mut his = self.hi.clone();
        if his.is_empty() {
            return 0;
        }
        let k = k.min(his.len()).max(1);
        let (_, &mut cut, _) = his.select_nth_unstable_by(k - 1, f32::total_cmp);
        self.lo.iter().filter(|&&l| l <= cut).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Rows in a few tight clusters, so that near-ties and wide bound bands
    /// both occur.
    fn space(metric: Metric, n: usize, dim: usize, seed: u64) -> Space {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let centres: Vec<Vec<f32>> = (0..6)
            .map(|_| (0..dim).map(|_| rng.random::<f32>() - 0.5).collect())
            .collect();
        let mut s = Space::new(dim, metric);
        for i in 0..n {
            let c = &centres[i % centres.len()];
            let mut row: Vec<f32> = c
                .iter()
                .map(|v| v + 0.02 * (rng.random::<f32>() - 0.5))
                .collect();
            match metric {
                Metric::Cosine => {
                    let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
                    row.iter_mut().for_each(|v| *v /= norm);
                }
                Metric::Whitened => row.iter_mut().for_each(|v| *v *= 40.0),
            }
            // A few exact duplicates tie on distance and must rank by id.
            if i % 17 == 5 {
                let prev = s.row(s.len() - 1).to_vec();
                row = prev;
            }
            s.push(i as NodeId * 3 + 1, (i % 5) as u32, &row);
        }
        s
    }

    fn query(s: &Space, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let base = s.row(rng.random_range(0..s.len())).to_vec();
        let mut q: Vec<f32> = base
            .iter()
            .map(|v| v + 0.01 * v.abs().max(0.01) * (rng.random::<f32>() - 0.5))
            .collect();
        if s.metric == Metric::Cosine {
            let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            q.iter_mut().for_each(|v| *v /= norm);
        }
        q
    }

    #[test]
    fn probe_answers_equal_the_f32_scan() {
        for metric in [Metric::Cosine, Metric::Whitened] {
            for dim in [1280, 77] {
                let mut s = space(metric, 600, dim, 3);
                // Removal and in-place updates must keep the codes in step.
                for id in [1, 31, 601] {
                    s.remove(id);
                }
                let moved = s.ids[10];
                s.update_row(moved, |r| r.iter_mut().for_each(|v| *v *= 0.9));
                let mut rng = ChaCha8Rng::seed_from_u64(9);
                for _ in 0..40 {
                    let q = query(&s, &mut rng);
                    let exact = s.scan(&q);
                    let probe = s.probe(&q);
                    for k in [1, 2, 5, 32] {
                        assert_eq!(
                            probe.nearest(k, |_| true, None),
                            s.nearest_filtered(&exact, k, |_| true),
                            "{metric:?} d={dim} k={k}"
                        );
                        let keep = |slot: usize| s.classes[slot] != 2;
                        assert_eq!(
                            probe.nearest(k, keep, None),
                            s.nearest_filtered(&exact, k, keep)
                        );
                        let bias = |slot: usize| (s.ids[slot] % 7) as f32 * 1e-3;
                        let biased: Vec<f32> = exact
                            .iter()
                            .enumerate()
                            .map(|(slot, d)| d + bias(slot))
                            .collect();
                        assert_eq!(
                            probe.nearest(k, |_| true, Some(&bias)),
                            s.nearest_filtered(&biased, k, |_| true)
                        );
                    }
                    let mut per_class = vec![(f32::INFINITY, NodeId::MAX); 5];
                    for (slot, &d) in exact.iter().enumerate() {
                        let c = s.classes[slot] as usize;
                        if (d, s.ids[slot]) < per_class[c] {
                            per_class[c] = (d, s.ids[slot]);
                        }
                    }
                    assert_eq!(probe.nearest_per_class(5), per_class);
                }
            }
        }
    }

    #[test]
    fn bounds_prune_most_rows() {
        let s = space(Metric::Cosine, 3000, 1280, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let q = query(&s, &mut rng);
        // Six clusters: the band around the winner should hold about one.
        let rescored = s.probe(&q).rescored(5);
        assert!(rescored < 3000 / 3, "{rescored} of 3000 rows re-scored");
    }
}
