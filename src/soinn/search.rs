//! Nearest-node search: an exact scan over a contiguous row matrix (the oracle)
//! and an HNSW candidate index whose answers are always re-scored exactly.

use super::codes::{Probe, RowCodes};
use super::graph::NodeId;
use super::metric::Metric;
use anndists::dist::Distance;
use hnsw_rs::hnsw::Hnsw;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// Comparable distance value as the scan computes it: `1 − cos` for cosine,
/// squared Euclidean in whitened space. [`true_distance`] maps it to the
/// distance used by thresholds and density.
#[inline]
pub(crate) fn true_distance(metric: Metric, raw: f32) -> f32 {
    match metric {
        Metric::Cosine => raw.max(0.0),
        Metric::Whitened => raw.max(0.0).sqrt(),
    }
}

#[inline(always)]
fn dot_lanes(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let ca = a.chunks_exact(16);
    let cb = b.chunks_exact(16);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..16 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

#[inline(always)]
fn sq_l2_lanes(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let ca = a.chunks_exact(16);
    let cb = b.chunks_exact(16);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..16 {
            let d = x[k] - y[k];
            acc[k] += d * d;
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        let d = x - y;
        s += d * d;
    }
    s
}

// The same lane-wise sums compiled for AVX2: twice the width, and bit for bit
// the same result, since every lane adds in the same order and nothing is fused.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_lanes(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sq_l2_avx2(a: &[f32], b: &[f32]) -> f32 {
    sq_l2_lanes(a, b)
}

#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has just been checked for the feature the function is compiled with.
        return unsafe { dot_avx2(a, b) };
    }
    dot_lanes(a, b)
}

#[inline]
fn sq_l2(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: as in `dot`.
        return unsafe { sq_l2_avx2(a, b) };
    }
    sq_l2_lanes(a, b)
}

/// Raw comparable distance between a query row and a stored row.
#[inline]
pub(crate) fn raw_distance(metric: Metric, q: &[f32], r: &[f32]) -> f32 {
    match metric {
        Metric::Cosine => 1.0 - dot(q, r),
        Metric::Whitened => sq_l2(q, r),
    }
}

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

    pub(crate) fn codes(&self) -> &RowCodes {
        &self.codes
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
            for (o, r) in out.iter_mut().zip(rows.chunks_exact(d)) {
                *o = raw_distance(metric, q, r);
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

/// Settings of the approximate index.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct IndexConfig {
    /// Use the index once the network has at least this many nodes.
    pub min_nodes: usize,
    /// Candidates asked from the index per query before exact re-scoring.
    pub candidates: usize,
    /// HNSW search breadth.
    pub ef_search: usize,
    /// HNSW construction breadth.
    pub ef_construction: usize,
    /// HNSW links per node.
    pub max_connections: usize,
    /// A moved node is re-inserted once its raw distance to its indexed row
    /// exceeds this fraction of the typical node spacing.
    pub drift_tolerance: f32,
    /// Rebuild when stale or deleted entries exceed this fraction of live ones.
    pub rebuild_garbage_ratio: f32,
    /// Build with several threads (faster, but the graph then depends on
    /// scheduling, so candidate sets are no longer reproducible).
    pub parallel_build: bool,
}

impl Default for IndexConfig {
    fn default() -> Self {
        Self {
            min_nodes: 20_000,
            candidates: 32,
            ef_search: 40,
            ef_construction: 100,
            max_connections: 16,
            drift_tolerance: 0.01,
            rebuild_garbage_ratio: 0.25,
            parallel_build: false,
        }
    }
}

/// The index's distances: the scan's own kernels, which vectorise, where
/// anndists' default build evaluates a sequential scalar sum.
struct SquaredL2;
struct CosineGap;

impl Distance<f32> for SquaredL2 {
    fn eval(&self, a: &[f32], b: &[f32]) -> f32 {
        sq_l2(a, b)
    }
}

impl Distance<f32> for CosineGap {
    fn eval(&self, a: &[f32], b: &[f32]) -> f32 {
        (1.0 - dot(a, b)).max(0.0)
    }
}

enum Graph {
    L2(Hnsw<'static, f32, SquaredL2>),
    Dot(Hnsw<'static, f32, CosineGap>),
}

/// HNSW over node rows, used only as a candidate generator. hnsw_rs cannot
/// delete or update points, so removed and moved nodes leave stale entries that
/// are filtered out; nodes moved since indexing form a dirty set that every query
/// scores exactly.
pub(crate) struct AnnIndex {
    graph: Graph,
    /// Entries in the HNSW graph, live or stale.
    entries: usize,
    /// Rows as indexed, kept only for nodes that moved since, to measure drift.
    indexed_row: BTreeMap<NodeId, Vec<f32>>,
    pub dirty: BTreeSet<NodeId>,
    /// Ids whose current row equals an entry in the graph.
    live: BTreeSet<NodeId>,
}

impl std::fmt::Debug for AnnIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AnnIndex")
            .field("entries", &self.entries)
            .field("dirty", &self.dirty.len())
            .finish()
    }
}

impl AnnIndex {
    pub fn build(space: &Space, cfg: &IndexConfig) -> Self {
        let n = space.len().max(1);
        let layers = 16;
        let graph = match space.metric {
            Metric::Whitened => Graph::L2(Hnsw::new(
                cfg.max_connections,
                n,
                layers,
                cfg.ef_construction,
                SquaredL2,
            )),
            Metric::Cosine => Graph::Dot(Hnsw::new(
                cfg.max_connections,
                n,
                layers,
                cfg.ef_construction,
                CosineGap,
            )),
        };
        let mut order: Vec<usize> = (0..space.len()).collect();
        order.sort_by_key(|&s| space.ids[s]);
        let mut idx = Self {
            graph,
            entries: 0,
            indexed_row: BTreeMap::new(),
            dirty: BTreeSet::new(),
            live: BTreeSet::new(),
        };
        if cfg.parallel_build {
            let data: Vec<(&[f32], usize)> = order
                .iter()
                .map(|&s| (space.row(s), space.ids[s] as usize))
                .collect();
            match &idx.graph {
                Graph::L2(h) => h.parallel_insert_slice(&data),
                Graph::Dot(h) => h.parallel_insert_slice(&data),
            }
            idx.entries = data.len();
            idx.live.extend(order.iter().map(|&s| space.ids[s]));
        } else {
            for &s in &order {
                idx.insert(space.ids[s], space.row(s));
            }
        }
        idx
    }

    fn insert(&mut self, id: NodeId, row: &[f32]) {
        match &self.graph {
            Graph::L2(h) => h.insert_slice((row, id as usize)),
            Graph::Dot(h) => h.insert_slice((row, id as usize)),
        }
        self.entries += 1;
        self.live.insert(id);
    }

    /// Records that `id`'s row is about to change from `old_row`.
    pub fn mark_moved(&mut self, id: NodeId, old_row: &[f32]) {
        if self.live.remove(&id) {
            self.indexed_row.insert(id, old_row.to_vec());
        }
        self.dirty.insert(id);
    }

    /// A new node: scored exactly through the dirty set until the next flush.
    pub fn mark_new(&mut self, id: NodeId) {
        self.dirty.insert(id);
    }

    pub fn mark_removed(&mut self, id: NodeId) {
        self.live.remove(&id);
        self.dirty.remove(&id);
        self.indexed_row.remove(&id);
    }

    /// Re-inserts dirty nodes that drifted past tolerance (`all` re-inserts every
    /// dirty node, as done at period boundaries).
    pub fn flush(&mut self, space: &Space, scale: f32, tol: f32, all: bool) {
        let ids: Vec<NodeId> = self.dirty.iter().copied().collect();
        for id in ids {
            let Some(row) = space.row_of(id) else {
                self.dirty.remove(&id);
                continue;
            };
            let drifted = match self.indexed_row.get(&id) {
                None => true,
                Some(old) => raw_distance(space.metric, row, old) > tol * scale,
            };
            if all || drifted {
                let row = row.to_vec();
                self.insert(id, &row);
                self.dirty.remove(&id);
                self.indexed_row.remove(&id);
            }
        }
    }

    /// Entries that no longer describe a live node's current row.
    pub fn garbage(&self) -> usize {
        self.entries.saturating_sub(self.live.len())
    }

    pub fn needs_rebuild(&self, live_nodes: usize, cfg: &IndexConfig) -> bool {
        self.garbage() as f32 > cfg.rebuild_garbage_ratio * live_nodes.max(1) as f32
    }

    /// Candidate ids near `q` accepted by `keep` (plus all dirty ones accepted by
    /// `keep`); the caller re-scores them exactly.
    pub fn candidates(
        &self,
        q: &[f32],
        k: usize,
        ef: usize,
        keep: &dyn Fn(NodeId) -> bool,
    ) -> Vec<NodeId> {
        let filter = |id: &usize| {
            let id = *id as NodeId;
            self.live.contains(&id) && keep(id)
        };
        let found = match &self.graph {
            Graph::L2(h) => h.search_filter(q, k, ef.max(k), Some(&filter)),
            Graph::Dot(h) => h.search_filter(q, k, ef.max(k), Some(&filter)),
        };
        let mut out: Vec<NodeId> = found.iter().map(|n| n.get_origin_id() as NodeId).collect();
        out.extend(self.dirty.iter().copied().filter(|&id| keep(id)));
        out.sort_unstable();
        out.dedup();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn wide_kernels_give_the_portable_bits() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for d in [1, 16, 31, 1280, 2560] {
            let a: Vec<f32> = (0..d).map(|_| rng.random::<f32>() - 0.5).collect();
            let b: Vec<f32> = (0..d).map(|_| rng.random::<f32>() * 40.0).collect();
            assert_eq!(dot(&a, &b).to_bits(), dot_lanes(&a, &b).to_bits(), "d={d}");
            assert_eq!(
                sq_l2(&a, &b).to_bits(),
                sq_l2_lanes(&a, &b).to_bits(),
                "d={d}"
            );
        }
    }
}
