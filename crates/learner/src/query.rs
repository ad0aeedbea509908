//! How an input meets the network: validation, the map into metric space, and
//! the nearest-node queries (exact, or through the index) that learning and
//! classification share, with the similarity threshold built on them.

use super::distance::true_distance;
use super::graph::NodeId;
use super::metric::Metric;
use super::types::SoinnError;
use super::Soinn;

/// Classes at most this large are scanned exactly even when the index is on:
/// a label-filtered HNSW query degrades when few points pass the filter.
const EXACT_CLASS_LIMIT: usize = 4096;

impl Soinn {
    fn check_dim(&self, x: &[f32]) -> Result<(), SoinnError> {
        if x.len() != self.dim {
            return Err(SoinnError::DimensionMismatch {
                expected: self.dim,
                got: x.len(),
            });
        }
        Ok(())
    }

    pub(super) fn check_vector(&self, x: &[f32]) -> Result<(), SoinnError> {
        self.check_dim(x)?;
        if let Some(index) = x.iter().position(|v| !v.is_finite()) {
            return Err(SoinnError::NonFinite { index });
        }
        if self.config.metric == Metric::Cosine && x.iter().all(|&v| v == 0.0) {
            return Err(SoinnError::ZeroVector);
        }
        Ok(())
    }

    /// Maps a raw vector into the metric space the node rows live in (the
    /// rows of [`Soinn::node_record`]): the unit vector for cosine, the
    /// whitened vector under the current factor for [`Metric::Whitened`].
    /// [`Metric::distance`] between such rows is the network's distance. Only
    /// the dimension is checked: any vector of the right length has a row.
    pub fn metric_row(&self, x: &[f32]) -> Result<Vec<f32>, SoinnError> {
        self.check_dim(x)?;
        Ok(self.to_row(x))
    }

    /// [`Soinn::metric_row`] for a vector already checked.
    pub(super) fn to_row(&self, x: &[f32]) -> Vec<f32> {
        match self.config.metric {
            Metric::Cosine => {
                let n = x.iter().map(|v| v * v).sum::<f32>().sqrt();
                let inv = if n > 0.0 { 1.0 / n } else { 0.0 };
                x.iter().map(|v| v * inv).collect()
            }
            Metric::Whitened => {
                let mut out = vec![0.0; self.dim];
                if let Some(w) = &self.whiten {
                    w.whiten(x, self.config.whiten.shrinkage, &mut out);
                }
                out
            }
        }
    }

    pub(super) fn dist_ids(&self, a: NodeId, b: NodeId) -> f32 {
        match (self.space.row_of(a), self.space.row_of(b)) {
            (Some(ra), Some(rb)) => self.config.metric.distance(ra, rb),
            _ => f32::INFINITY,
        }
    }

    pub(super) fn use_index(&self) -> bool {
        self.index.is_some()
    }

    /// Exact raw distances from `q` to the given ids, sorted (distance, id).
    pub(super) fn rescore(
        &self,
        q: &[f32],
        ids: impl IntoIterator<Item = NodeId>,
        k: usize,
    ) -> Vec<(f32, NodeId)> {
        let mut v: Vec<(f32, NodeId)> = ids
            .into_iter()
            .filter_map(|id| self.space.distance_to(q, id).map(|d| (d, id)))
            .collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        v.dedup_by_key(|e| e.1);
        v.truncate(k);
        v
    }

    /// The `k` nearest nodes accepted by `keep` (by id), exact or via the index.
    pub(super) fn nearest(
        &self,
        q: &[f32],
        k: usize,
        class_only: Option<u32>,
        exclude_class: Option<u32>,
        exclude_id: Option<NodeId>,
    ) -> Vec<(f32, NodeId)> {
        let keep_class =
            |c: u32| class_only.is_none_or(|o| o == c) && exclude_class.is_none_or(|e| e != c);
        if let Some(c) = class_only {
            let m = &self.members[c as usize];
            if m.len() <= EXACT_CLASS_LIMIT || !self.use_index() {
                return self.rescore(q, m.iter().copied().filter(|&id| Some(id) != exclude_id), k);
            }
        }
        match &self.index {
            Some(index) => {
                let keep = |id: NodeId| {
                    Some(id) != exclude_id
                        && self
                            .graph
                            .nodes
                            .get(&id)
                            .is_some_and(|n| keep_class(n.class))
                };
                let kk = self.config.index.candidates.max(k);
                let cands = index.candidates(q, kk, self.config.index.ef_search, &keep);
                self.rescore(q, cands, k)
            }
            None => self.space.probe(q).nearest(
                k,
                |s| keep_class(self.space.classes[s]) && Some(self.space.ids[s]) != exclude_id,
                None,
            ),
        }
    }

    /// Similarity threshold: the longest edge, or for an isolated node the
    /// distance to the nearest other node of its label (of any label if it is
    /// its label's only node).
    pub(super) fn threshold(&self, id: NodeId) -> f32 {
        if self.graph.degree(id) > 0 {
            return self
                .graph
                .neighbours(id)
                .map(|n| self.dist_ids(id, n))
                .fold(0.0, f32::max);
        }
        let Some(node) = self.graph.nodes.get(&id) else {
            return f32::INFINITY;
        };
        let Some(row) = self.space.row_of(id) else {
            return f32::INFINITY;
        };
        let row = row.to_vec();
        let own = self.nearest(&row, 1, Some(node.class), None, Some(id));
        let best = match own.first() {
            Some(&hit) => Some(hit),
            None => self.nearest(&row, 1, None, None, Some(id)).first().copied(),
        };
        best.map_or(f32::INFINITY, |(d, _)| true_distance(self.config.metric, d))
    }

    /// A node's similarity threshold: its longest edge, or for an isolated
    /// node the distance to the nearest other node of its label (LB-SOINN's
    /// novelty test during learning).
    pub fn similarity_threshold(&self, id: NodeId) -> f32 {
        self.threshold(id)
    }

    /// The `k` nearest nodes of the whole network, exact.
    pub fn nearest_exact(&self, x: &[f32], k: usize) -> Result<Vec<(NodeId, f32)>, SoinnError> {
        self.check_vector(x)?;
        let q = self.to_row(x);
        let dists = self.space.scan(&q);
        Ok(self
            .space
            .nearest_filtered(&dists, k, |_| true)
            .into_iter()
            .map(|(d, id)| (id, true_distance(self.config.metric, d)))
            .collect())
    }

    /// The `k` nearest nodes as the learner finds them (index-backed when active).
    pub fn nearest_nodes(&self, x: &[f32], k: usize) -> Result<Vec<(NodeId, f32)>, SoinnError> {
        self.check_vector(x)?;
        let q = self.to_row(x);
        Ok(self
            .nearest(&q, k, None, None, None)
            .into_iter()
            .map(|(d, id)| (id, true_distance(self.config.metric, d)))
            .collect())
    }
}
