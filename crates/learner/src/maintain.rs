//! The per-label period, run every `lambda` inputs of a label: LB-SOINN's load
//! balancing, the close of the density period, E-SOINN's subclass separation
//! and noise removal, with the supervised protections that keep every label
//! alive.

use super::graph::NodeId;
use super::metric::Metric;
use super::Soinn;
use std::collections::BTreeMap;

impl Soinn {
    /// Per-label maintenance every `lambda` inputs of the label.
    pub(super) fn period(&mut self, c: u32) {
        if self.config.load_balancing {
            self.balance_load(c);
        }
        let ids: Vec<NodeId> = self.members[c as usize].iter().copied().collect();
        for id in &ids {
            if let Some(n) = self.graph.nodes.get_mut(id) {
                if n.got_points {
                    n.periods += 1;
                    n.got_points = false;
                    self.changes.upserted.insert(*id);
                }
            }
        }
        if self.config.subclass_separation {
            self.separate_subclasses(c);
        }
        if self.config.noise_removal {
            self.remove_noise(c);
        }
    }

    fn balance_load(&mut self, c: u32) {
        let shrink = self
            .config
            .load_shrink
            .unwrap_or(1.0 - 1.0 / (2.0 * self.dim as f64));
        for _ in 0..self.config.max_splits {
            let members = &self.members[c as usize];
            if members.len() < 2 {
                return;
            }
            let mut q: Option<(f64, NodeId)> = None;
            let mut total = 0.0;
            for &id in members {
                let m = self.graph.nodes[&id].wins;
                total += m;
                if q.is_none_or(|(bm, _)| m > bm) {
                    q = Some((m, id));
                }
            }
            let Some((mq, q)) = q else { return };
            let mean = total / members.len() as f64;
            if mq <= self.config.load_factor * mean {
                return;
            }
            let mut f: Option<(f64, NodeId)> = None;
            for n in self.graph.neighbours(q) {
                let m = self.graph.nodes[&n].wins;
                if f.is_none_or(|(bm, _)| m > bm) {
                    f = Some((m, n));
                }
            }
            let Some((_, f)) = f else { return };
            let (nq, nf) = (&self.graph.nodes[&q], &self.graph.nodes[&f]);
            let weight: Vec<f32> = nq
                .weight
                .iter()
                .zip(&nf.weight)
                .map(|(a, b)| 0.5 * (a + b))
                .collect();
            let h = 0.5 * (nq.density() + nf.density());
            let (wq, wf) = (nq.wins * shrink, nf.wins * shrink);
            let row: Vec<f32> = match self.config.metric {
                Metric::Cosine => self.to_row(&weight),
                Metric::Whitened => {
                    let (rq, rf) = (self.space.row_of(q), self.space.row_of(f));
                    match (rq, rf) {
                        (Some(rq), Some(rf)) => {
                            rq.iter().zip(rf).map(|(a, b)| 0.5 * (a + b)).collect()
                        }
                        _ => return,
                    }
                }
            };
            if let Some(n) = self.graph.nodes.get_mut(&q) {
                n.wins = wq;
            }
            if let Some(n) = self.graph.nodes.get_mut(&f) {
                n.wins = wf;
            }
            // One closed period holding the mean density makes h_r = (h_q + h_f)/2.
            let r = self.add_node(c, weight, row, 0.5 * (wq + wf), h, 1);
            self.graph.disconnect(q, f);
            self.graph.connect(r, q);
            self.graph.connect(r, f);
            self.changes.upserted.extend([q, f, r]);
            self.counters.splits += 1;
        }
    }

    /// E-SOINN subclass separation inside one label: assign nodes to density
    /// apexes, then cut edges between subclasses whose bridge is not dense
    /// enough relative to their peaks.
    fn separate_subclasses(&mut self, c: u32) {
        let ids: Vec<NodeId> = self.members[c as usize].iter().copied().collect();
        let dens: BTreeMap<NodeId, f64> = ids
            .iter()
            .map(|&i| (i, self.graph.nodes[&i].density()))
            .collect();
        let mut order = ids.clone();
        order.sort_by(|a, b| dens[b].total_cmp(&dens[a]).then(a.cmp(b)));
        let mut sub: BTreeMap<NodeId, i64> = BTreeMap::new();
        let mut next = 0i64;
        for &start in &order {
            if sub.contains_key(&start) {
                continue;
            }
            sub.insert(start, next);
            let mut stack = vec![start];
            while let Some(cur) = stack.pop() {
                for n in self.graph.neighbours(cur) {
                    if !sub.contains_key(&n) && dens[&n] <= dens[&cur] {
                        sub.insert(n, next);
                        stack.push(n);
                    }
                }
            }
            next += 1;
        }
        for (&id, &s) in &sub {
            if let Some(n) = self.graph.nodes.get_mut(&id) {
                if n.subclass != s {
                    n.subclass = s;
                    self.changes.upserted.insert(id);
                }
            }
        }
        let mut cut = Vec::new();
        for &a in &ids {
            for b in self.graph.neighbours(a) {
                if a < b && sub[&a] != sub[&b] && !self.may_connect(a, b) {
                    cut.push((a, b));
                }
            }
        }
        for (a, b) in cut {
            self.graph.disconnect(a, b);
            self.changes.upserted.extend([a, b]);
        }
    }

    fn remove_noise(&mut self, c: u32) {
        let ids: Vec<NodeId> = self.members[c as usize].iter().copied().collect();
        if ids.len() <= self.config.protect_min_nodes {
            return;
        }
        let hbar = ids
            .iter()
            .map(|i| self.graph.nodes[i].density())
            .sum::<f64>()
            / ids.len() as f64;
        let class_inputs = self.classes[c as usize].inputs;
        // Degrees are snapshotted so the outcome does not depend on visiting order.
        let victims: Vec<NodeId> = ids
            .iter()
            .copied()
            .filter(|id| {
                let n = &self.graph.nodes[id];
                if class_inputs.saturating_sub(n.born_at) < self.config.protect_young {
                    return false;
                }
                let h = n.density();
                match self.graph.degree(*id) {
                    0 => {
                        self.config.delete_isolated
                            && !(self.config.protect_border && self.is_border(*id))
                    }
                    1 => h < self.config.c2 * hbar,
                    2 => h < self.config.c1 * hbar,
                    _ => false,
                }
            })
            .collect();
        // Least useful first, so the protection floor keeps the best nodes.
        let mut victims = victims;
        victims.sort_by(|a, b| {
            let (na, nb) = (&self.graph.nodes[a], &self.graph.nodes[b]);
            na.density()
                .total_cmp(&nb.density())
                .then(na.wins.total_cmp(&nb.wins))
                .then(a.cmp(b))
        });
        for id in victims {
            if self.members[c as usize].len() <= self.config.protect_min_nodes {
                break;
            }
            self.remove_node(id);
            self.counters.noise_removed += 1;
        }
    }

    fn is_border(&self, id: NodeId) -> bool {
        let Some(row) = self.space.row_of(id) else {
            return false;
        };
        let row = row.to_vec();
        let class = self.graph.nodes[&id].class;
        self.nearest(&row, 1, None, None, Some(id))
            .first()
            .is_some_and(|&(_, g)| self.graph.nodes.get(&g).is_some_and(|n| n.class != class))
    }

    /// Same label always; with subclasses on, also E-SOINN's connection rule.
    pub(super) fn may_connect(&self, a: NodeId, b: NodeId) -> bool {
        let (Some(na), Some(nb)) = (self.graph.nodes.get(&a), self.graph.nodes.get(&b)) else {
            return false;
        };
        if na.class != nb.class {
            return false;
        }
        if !self.config.subclass_separation
            || na.subclass < 0
            || nb.subclass < 0
            || na.subclass == nb.subclass
        {
            return true;
        }
        let hmin = na.density().min(nb.density());
        let alpha_ok = |sub: i64| {
            let (mean, max) = self.subclass_density(na.class, sub);
            hmin > alpha(mean, max) * max
        };
        alpha_ok(na.subclass) && alpha_ok(nb.subclass)
    }

    fn subclass_density(&self, class: u32, sub: i64) -> (f64, f64) {
        let (mut sum, mut max, mut n) = (0.0, 0.0f64, 0usize);
        for id in &self.members[class as usize] {
            if let Some(node) = self.graph.nodes.get(id) {
                if node.subclass == sub {
                    let h = node.density();
                    sum += h;
                    max = max.max(h);
                    n += 1;
                }
            }
        }
        (if n > 0 { sum / n as f64 } else { 0.0 }, max)
    }
}

/// E-SOINN's overlap factor from a subclass's mean and peak density.
fn alpha(mean: f64, max: f64) -> f64 {
    if max <= 2.0 * mean {
        0.0
    } else if max <= 3.0 * mean {
        0.5
    } else {
        1.0
    }
}
