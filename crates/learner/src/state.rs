//! Saving and restoring the network: the whole-state snapshot, its parts for
//! delta storage, the change log that says which parts to write, and the
//! statistics the service reports.

use super::graph::{Node, NodeId};
use super::metric::WhitenState;
use super::search::AnnIndex;
use super::types::{ClassEntry, ClassStats, Counters, SoinnError, SoinnStats};
use super::{Soinn, SoinnConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// Version of the serialised layout.
pub const STATE_FORMAT: u32 = 1;

/// Everything except nodes and the covariance: small, changes on every call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GlobalState {
    pub format: u32,
    pub dim: usize,
    pub config: SoinnConfig,
    pub inputs: u64,
    pub next_id: NodeId,
    pub classes: Vec<ClassEntry>,
    pub counters: Counters,
}

/// One node with its edges and metric-space row: the unit of delta storage.
/// The row is stored rather than recomputed because it is updated
/// incrementally, and recomputing it would not reproduce it bit for bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeRecord {
    pub node: Node,
    pub row: Vec<f32>,
    pub edges: Vec<(NodeId, u32)>,
}

/// The whole state in one value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub global: GlobalState,
    pub metric: Option<WhitenState>,
    pub nodes: Vec<NodeRecord>,
}

/// What changed since the last [`Soinn::take_changes`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Changes {
    /// Created or modified nodes (including edge changes); write their records.
    pub upserted_nodes: Vec<NodeId>,
    /// Deleted nodes; delete their records.
    pub removed_nodes: Vec<NodeId>,
    /// Write [`Soinn::global_state`].
    pub global_changed: bool,
    /// Write [`Soinn::metric_state`] (covariance statistics or factor changed).
    pub metric_changed: bool,
}

#[derive(Debug, Clone, Default)]
pub(super) struct ChangeLog {
    pub upserted: BTreeSet<NodeId>,
    pub removed: BTreeSet<NodeId>,
    pub global: bool,
    pub metric: bool,
}

impl Serialize for Soinn {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.snapshot().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Soinn {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let snap = Snapshot::deserialize(d)?;
        Soinn::from_snapshot(snap).map_err(serde::de::Error::custom)
    }
}

impl Soinn {
    pub fn stats(&self) -> SoinnStats {
        SoinnStats {
            nodes: self.graph.nodes.len(),
            edges: self.graph.edge_count(),
            inputs: self.inputs,
            counters: self.counters.clone(),
            metric_refreshes: self.whiten.as_ref().map_or(0, |w| w.refreshes),
            index_active: self.index.is_some(),
            classes: self
                .class_ids
                .values()
                .map(|&c| ClassStats {
                    label: self.classes[c as usize].label.clone(),
                    nodes: self.members[c as usize].len(),
                    inputs: self.classes[c as usize].inputs,
                })
                .collect(),
        }
    }

    /// What changed since the previous call.
    pub fn take_changes(&mut self) -> Changes {
        let log = std::mem::take(&mut self.changes);
        Changes {
            upserted_nodes: log
                .upserted
                .into_iter()
                .filter(|id| self.graph.nodes.contains_key(id))
                .collect(),
            removed_nodes: log.removed.into_iter().collect(),
            global_changed: log.global,
            metric_changed: log.metric,
        }
    }

    pub fn node_record(&self, id: NodeId) -> Option<NodeRecord> {
        let node = self.graph.nodes.get(&id)?.clone();
        Some(NodeRecord {
            node,
            row: self.space.row_of(id)?.to_vec(),
            edges: self.graph.edges_of(id),
        })
    }

    pub fn global_state(&self) -> GlobalState {
        GlobalState {
            format: STATE_FORMAT,
            dim: self.dim,
            config: self.config.clone(),
            inputs: self.inputs,
            next_id: self.graph.next_id,
            classes: self.classes.clone(),
            counters: self.counters.clone(),
        }
    }

    /// The whitening statistics. Of a [`Soinn::fork`], the covariance and means may lag the inputs learned
    /// since the fork (the factor and refresh count never do); [`Soinn::snapshot`] is always exact.
    pub fn metric_state(&self) -> Option<&WhitenState> {
        self.whiten.as_deref()
    }

    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            global: self.global_state(),
            metric: self.whiten.as_deref().map(|w| {
                let mut w = w.clone();
                for (x, key) in self.deferred.iter().flatten() {
                    w.observe(x, key);
                }
                w
            }),
            nodes: self
                .graph
                .nodes
                .keys()
                .filter_map(|&id| self.node_record(id))
                .collect(),
        }
    }

    pub fn from_snapshot(s: Snapshot) -> Result<Self, SoinnError> {
        Self::from_parts(s.global, s.metric, s.nodes)
    }

    /// Rebuilds a network from its stored parts, checking their consistency.
    pub fn from_parts(
        global: GlobalState,
        metric: Option<WhitenState>,
        nodes: Vec<NodeRecord>,
    ) -> Result<Self, SoinnError> {
        let corrupt = |m: String| Err(SoinnError::CorruptState(m));
        if global.format != STATE_FORMAT {
            return corrupt(format!("format {} not supported", global.format));
        }
        let mut s = Self::new(global.dim, global.config)?;
        match (&s.whiten, &metric) {
            (Some(_), Some(m))
                if m.dim == global.dim && m.sigma.len() == global.dim * (global.dim + 1) / 2 => {}
            (None, None) => {}
            _ => return corrupt("metric state does not match the configured metric".into()),
        }
        s.whiten = metric.map(std::sync::Arc::new);
        s.inputs = global.inputs;
        s.counters = global.counters;
        s.classes = global.classes;
        s.members = vec![BTreeSet::new(); s.classes.len()];
        for (c, e) in s.classes.iter().enumerate() {
            if e.active && s.class_ids.insert(e.label.clone(), c as u32).is_some() {
                return corrupt(format!("label {:?} appears twice", e.label));
            }
        }
        s.graph.next_id = global.next_id;
        let mut edges = Vec::new();
        for rec in nodes {
            let n = &rec.node;
            if n.weight.len() != s.dim || rec.row.len() != s.dim {
                return corrupt(format!("node {} has wrong dimension", n.id));
            }
            if n.id >= global.next_id || s.graph.nodes.contains_key(&n.id) {
                return corrupt(format!("node id {} duplicated or beyond next_id", n.id));
            }
            if !s.classes.get(n.class as usize).is_some_and(|e| e.active) {
                return corrupt(format!("node {} has unknown class {}", n.id, n.class));
            }
            s.members[n.class as usize].insert(n.id);
            s.space.push(n.id, n.class, &rec.row);
            edges.extend(rec.edges.iter().map(|&(b, age)| (n.id, b, age)));
            s.graph.insert(rec.node);
        }
        for (a, b, age) in edges {
            let (Some(na), Some(nb)) = (s.graph.nodes.get(&a), s.graph.nodes.get(&b)) else {
                return corrupt(format!("edge {a}-{b} has a missing endpoint"));
            };
            if na.class != nb.class || a == b {
                return corrupt(format!("edge {a}-{b} joins different labels"));
            }
            s.graph.adj.entry(a).or_default().insert(b, age);
        }
        for (a, m) in &s.graph.adj {
            for (b, age) in m {
                if s.graph.adj.get(b).and_then(|mb| mb.get(a)) != Some(age) {
                    return corrupt(format!("edge {a}-{b} is not symmetric"));
                }
            }
        }
        if s.space.len() >= s.config.index.min_nodes {
            s.index = Some(AnnIndex::build(&s.space, &s.config.index));
        }
        Ok(s)
    }
}
