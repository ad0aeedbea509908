//! The approximate nearest-node index: HNSW over the node rows, used only as
//! a candidate generator whose answers are always re-scored exactly against
//! the rows of `space`.

use super::distance::{dot, raw_distance, sq_l2};
use super::graph::NodeId;
use super::metric::Metric;
use super::space::Space;
use anndists::dist::Distance;
use hnsw_rs::hnsw::Hnsw;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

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
