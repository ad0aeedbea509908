//! Nodes and undirected aged edges, keyed by stable ids that are never reused.
//! Ordered maps keep every iteration, and so every learning decision,
//! independent of hashing.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Stable node identifier; never reused after deletion.
pub type NodeId = u64;

/// One prototype of the network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Node {
    pub id: NodeId,
    /// Index into the learner's class table (finest label given).
    pub class: u32,
    /// Prototype in raw feature space.
    pub weight: Vec<f32>,
    /// Win count `M` (the node's load). Fractional because load balancing
    /// shrinks it.
    pub wins: f64,
    /// Accumulated density points `s`.
    pub density_sum: f64,
    /// Closed periods in which the node received points (`N`).
    pub periods: u32,
    /// Whether the node received points in the current period.
    pub got_points: bool,
    /// E-SOINN subclass within its class, −1 when unassigned.
    pub subclass: i64,
    /// Class input count when the node was created (age protection).
    pub born_at: u64,
    /// Global input count of the last win.
    pub last_win: u64,
}

impl Node {
    /// Density `h = s / N`, counting the open period if it has points.
    pub fn density(&self) -> f64 {
        let n = f64::from(self.periods) + if self.got_points { 1.0 } else { 0.0 };
        self.density_sum / n.max(1.0)
    }
}

/// Node table plus symmetric adjacency with edge ages.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Graph {
    pub nodes: BTreeMap<NodeId, Node>,
    pub adj: BTreeMap<NodeId, BTreeMap<NodeId, u32>>,
    pub next_id: NodeId,
}

impl Graph {
    pub fn alloc_id(&mut self) -> NodeId {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    pub fn insert(&mut self, node: Node) {
        self.adj.entry(node.id).or_default();
        self.nodes.insert(node.id, node);
    }

    /// Removes a node and its edges; returns the former neighbours.
    pub fn remove(&mut self, id: NodeId) -> Vec<NodeId> {
        self.nodes.remove(&id);
        let nbrs: Vec<NodeId> = self
            .adj
            .remove(&id)
            .map(|m| m.into_keys().collect())
            .unwrap_or_default();
        for n in &nbrs {
            if let Some(m) = self.adj.get_mut(n) {
                m.remove(&id);
            }
        }
        nbrs
    }

    pub fn neighbours(&self, id: NodeId) -> impl Iterator<Item = NodeId> + '_ {
        self.adj
            .get(&id)
            .into_iter()
            .flat_map(|m| m.keys().copied())
    }

    pub fn degree(&self, id: NodeId) -> usize {
        self.adj.get(&id).map_or(0, BTreeMap::len)
    }

    /// Creates the edge with age 0, or resets an existing one.
    pub fn connect(&mut self, a: NodeId, b: NodeId) {
        if a == b {
            return;
        }
        self.adj.entry(a).or_default().insert(b, 0);
        self.adj.entry(b).or_default().insert(a, 0);
    }

    pub fn disconnect(&mut self, a: NodeId, b: NodeId) -> bool {
        let had = self.adj.get_mut(&a).is_some_and(|m| m.remove(&b).is_some());
        if let Some(m) = self.adj.get_mut(&b) {
            m.remove(&a);
        }
        had
    }

    /// Ages every edge of `a` by one.
    pub fn age_edges(&mut self, a: NodeId) {
        let nbrs: Vec<NodeId> = self.neighbours(a).collect();
        for n in nbrs {
            if let Some(age) = self.adj.get_mut(&a).and_then(|m| m.get_mut(&n)) {
                *age += 1;
            }
            if let Some(age) = self.adj.get_mut(&n).and_then(|m| m.get_mut(&a)) {
                *age += 1;
            }
        }
    }

    /// Deletes `a`'s edges older than `age_max`; returns the other endpoints.
    pub fn prune_edges(&mut self, a: NodeId, age_max: u32) -> Vec<NodeId> {
        let old: Vec<NodeId> = self
            .adj
            .get(&a)
            .map(|m| {
                m.iter()
                    .filter(|(_, &age)| age > age_max)
                    .map(|(&n, _)| n)
                    .collect()
            })
            .unwrap_or_default();
        for &n in &old {
            self.disconnect(a, n);
        }
        old
    }

    pub fn edge_count(&self) -> usize {
        self.adj.values().map(BTreeMap::len).sum::<usize>() / 2
    }

    /// Edges of one node as (neighbour, age), ordered by neighbour id.
    pub fn edges_of(&self, id: NodeId) -> Vec<(NodeId, u32)> {
        self.adj
            .get(&id)
            .map(|m| m.iter().map(|(&n, &a)| (n, a)).collect())
            .unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node(id: NodeId) -> Node {
        Node {
            id,
            class: 0,
            weight: vec![0.0],
            wins: 1.0,
            density_sum: 0.0,
            periods: 0,
            got_points: false,
            subclass: -1,
            born_at: 0,
            last_win: 0,
        }
    }

    #[test]
    fn edges_age_and_expire_symmetrically() {
        let mut g = Graph::default();
        for _ in 0..3 {
            let id = g.alloc_id();
            g.insert(node(id));
        }
        g.connect(0, 1);
        g.connect(0, 2);
        g.age_edges(0);
        g.age_edges(0);
        g.connect(0, 2);
        assert_eq!(g.prune_edges(0, 1), vec![1]);
        assert_eq!(g.edges_of(0), vec![(2, 0)]);
        assert_eq!(g.edges_of(2), vec![(0, 0)]);
        assert_eq!(g.edge_count(), 1);
        assert_eq!(g.remove(0), vec![2]);
        assert_eq!(g.degree(2), 0);
        assert_eq!(g.alloc_id(), 3, "ids are never reused");
    }
}
