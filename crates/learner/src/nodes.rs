//! Edits of the node table that keep its views in step: the graph, the row
//! matrix with its codes, the approximate index, the label table and the
//! change log; re-whitening every row after a factor refresh; forgetting
//! labels.

use super::graph::{Node, NodeId};
use super::metric::{CovarianceLevel, Metric};
use super::search::AnnIndex;
use super::types::{ClassEntry, Label, SoinnError};
use super::Soinn;
use std::collections::BTreeSet;

impl Soinn {
    pub(super) fn class_for(&mut self, label: &Label) -> (u32, bool) {
        if let Some(&c) = self.class_ids.get(label) {
            return (c, false);
        }
        let c = self.classes.len() as u32;
        self.classes.push(ClassEntry {
            label: label.clone(),
            inputs: 0,
            active: true,
        });
        self.members.push(BTreeSet::new());
        self.class_ids.insert(label.clone(), c);
        (c, true)
    }

    pub(super) fn add_node(
        &mut self,
        class: u32,
        weight: Vec<f32>,
        row: Vec<f32>,
        wins: f64,
        density_sum: f64,
        periods: u32,
    ) -> NodeId {
        let id = self.graph.alloc_id();
        self.graph.insert(Node {
            id,
            class,
            weight,
            wins,
            density_sum,
            periods,
            got_points: false,
            subclass: -1,
            born_at: self.classes[class as usize].inputs,
            last_win: self.inputs,
        });
        self.space.push(id, class, &row);
        self.members[class as usize].insert(id);
        if let Some(ix) = &mut self.index {
            ix.mark_new(id);
        }
        self.changes.upserted.insert(id);
        id
    }

    pub(super) fn remove_node(&mut self, id: NodeId) {
        let Some(class) = self.graph.nodes.get(&id).map(|n| n.class) else {
            return;
        };
        let nbrs = self.graph.remove(id);
        self.space.remove(id);
        self.members[class as usize].remove(&id);
        if let Some(ix) = &mut self.index {
            ix.mark_removed(id);
        }
        self.changes.upserted.remove(&id);
        self.changes.removed.insert(id);
        self.changes.upserted.extend(nbrs);
    }

    /// Moves a node by `rate` towards raw `x` / metric row `q`.
    pub(super) fn move_node(&mut self, id: NodeId, rate: f32, x: &[f32], q: &[f32]) {
        let Some(node) = self.graph.nodes.get_mut(&id) else {
            return;
        };
        for (w, &xi) in node.weight.iter_mut().zip(x) {
            *w += rate * (xi - *w);
        }
        let new_row = match self.config.metric {
            // Cosine rows are the unit direction of the raw weight.
            Metric::Cosine => {
                let n = node.weight.iter().map(|v| v * v).sum::<f32>().sqrt();
                (n > 0.0).then(|| node.weight.iter().map(|v| v / n).collect::<Vec<f32>>())
            }
            Metric::Whitened => None,
        };
        if let (Some(ix), Some(old)) = (&mut self.index, self.space.row_of(id)) {
            ix.mark_moved(id, old);
        }
        let metric = self.config.metric;
        self.space.update_row(id, |row| match new_row {
            Some(nr) => row.copy_from_slice(&nr),
            None if metric == Metric::Whitened => {
                // The whitening map is linear, so the same step applies.
                for (r, &qi) in row.iter_mut().zip(q) {
                    *r += rate * (qi - *r);
                }
            }
            None => {}
        });
        self.changes.upserted.insert(id);
    }

    /// Removes a category (all its labels) or one instance label. Returns the
    /// number of nodes removed.
    pub fn forget(&mut self, category: &str, instance: Option<&str>) -> Result<usize, SoinnError> {
        let targets: Vec<u32> = self
            .class_ids
            .iter()
            .filter(|(l, _)| {
                l.category == category && (instance.is_none() || l.instance.as_deref() == instance)
            })
            .map(|(_, &c)| c)
            .collect();
        if targets.is_empty() {
            return Err(SoinnError::UnknownClass {
                category: category.to_string(),
                instance: instance.map(str::to_string),
            });
        }
        let mut removed = 0;
        for c in targets {
            let ids: Vec<NodeId> = self.members[c as usize].iter().copied().collect();
            removed += ids.len();
            for id in ids {
                self.remove_node(id);
            }
            let entry = &mut self.classes[c as usize];
            entry.active = false;
            let label = entry.label.clone();
            self.class_ids.remove(&label);
            self.fold_deferred();
            if let Some(w) = self.whiten.as_mut().map(std::sync::Arc::make_mut) {
                match self.config.whiten.level {
                    CovarianceLevel::Finest => w.forget_key(&label.key()),
                    CovarianceLevel::Category if instance.is_none() => {
                        w.forget_key(&label.category)
                    }
                    CovarianceLevel::Category => {}
                }
                self.changes.metric = true;
            }
        }
        self.changes.global = true;
        let n = self.space.len();
        if self
            .index
            .as_ref()
            .is_some_and(|ix| ix.needs_rebuild(n, &self.config.index))
        {
            self.index = None;
            self.maintain_index(false);
        }
        Ok(removed)
    }

    pub(super) fn maintain_index(&mut self, period_end: bool) {
        let n = self.space.len();
        let cfg = &self.config.index;
        if n < cfg.min_nodes / 2 || n < 2 {
            self.index = None;
            return;
        }
        let rebuild = match &self.index {
            None => n >= cfg.min_nodes,
            Some(ix) => ix.needs_rebuild(n, cfg),
        };
        if rebuild {
            self.index = Some(AnnIndex::build(&self.space, cfg));
            return;
        }
        let scale = match self.config.metric {
            Metric::Cosine => 1.0,
            Metric::Whitened => 2.0 * self.dim as f32,
        };
        let tol = cfg.drift_tolerance;
        if let Some(ix) = &mut self.index {
            ix.flush(&self.space, scale, tol, period_end);
        }
    }

    /// Recomputes the whitening factor now (on demand; learning also does it on
    /// its growth schedule). Returns whether a new factor was installed.
    pub fn refresh_metric(&mut self) -> bool {
        if self.whiten.is_none() {
            return false;
        }
        self.refresh_metric_now()
    }

    pub(super) fn refresh_metric_now(&mut self) -> bool {
        // One implementation for shared and private networks: prepared and installed back to back.
        match self.prepare_metric_refresh() {
            Some(prepared) => self.install(prepared),
            None => false,
        }
    }
}
