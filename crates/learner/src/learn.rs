//! One learning step: the winners of the input's own label and the nearest
//! node of another, the novelty and mismatch tests that decide between a new
//! node and an update, and the update of the winner, its edges, density and
//! neighbours inside one label.

use super::config::InsertionRule;
use super::distance::true_distance;
use super::graph::NodeId;
use super::refresh::PreparedRefresh;
use super::types::{Label, LearnAction, LearnOutcome, SoinnError};
use super::{MismatchLevel, Soinn};

/// Nearest nodes found for one query.
struct Hits {
    /// Two nearest nodes of the query's label, (raw distance, id).
    own: Vec<(f32, NodeId)>,
    /// Nearest node of any other label.
    other: Option<(f32, NodeId)>,
}

impl Soinn {
    /// Learns one labelled example.
    pub fn learn(&mut self, x: &[f32], label: &Label) -> Result<LearnOutcome, SoinnError> {
        self.check_vector(x)?;
        label.validate()?;
        Ok(self.learn_checked(x, label))
    }

    /// Learns a batch in order; every item is validated first, so a bad item
    /// leaves the network unchanged.
    pub fn learn_batch(
        &mut self,
        items: &[(&[f32], &Label)],
    ) -> Result<Vec<LearnOutcome>, SoinnError> {
        for (x, l) in items {
            self.check_vector(x)?;
            l.validate()?;
        }
        Ok(items
            .iter()
            .map(|(x, l)| self.learn_checked(x, l))
            .collect())
    }

    pub(super) fn learn_checked(&mut self, x: &[f32], label: &Label) -> LearnOutcome {
        self.learn_checked_with(x, label, None)
    }

    /// One step; `prepared` is the refresh this input triggers, computed beforehand from this network.
    pub(super) fn learn_checked_with(
        &mut self,
        x: &[f32],
        label: &Label,
        prepared: Option<PreparedRefresh>,
    ) -> LearnOutcome {
        self.inputs += 1;
        self.changes.global = true;
        let (c, new_class) = self.class_for(label);
        self.classes[c as usize].inputs += 1;
        if self.whiten.is_some() {
            match prepared {
                // Its statistics already hold this input.
                Some(prepared) => {
                    self.install(prepared);
                }
                None => {
                    let key = self.covariance_key(label);
                    self.observe_metric(x, key);
                    self.changes.metric = true;
                    if self.metric_refresh_due() {
                        self.refresh_metric_now();
                    }
                }
            }
        }
        let q = self.to_row(x);
        let outcome = self.step(x, &q, c, new_class);
        let period_end = self.classes[c as usize].inputs % self.config.lambda == 0;
        if period_end {
            self.period(c);
        }
        self.maintain_index(period_end);
        outcome
    }

    fn step(&mut self, x: &[f32], q: &[f32], c: u32, new_class: bool) -> LearnOutcome {
        let metric = self.config.metric;
        if self.members[c as usize].len() < self.config.bootstrap_nodes {
            let id = self.insert_input(c, x, q);
            return LearnOutcome {
                action: LearnAction::Inserted,
                node: id,
                new_class,
            };
        }
        let hits = self.hits(q, c);
        let Some(&(d1raw, a1)) = hits.own.first() else {
            let id = self.insert_input(c, x, q);
            return LearnOutcome {
                action: LearnAction::Inserted,
                node: id,
                new_class,
            };
        };
        let d1 = true_distance(metric, d1raw);
        let mut mismatch = false;
        if let Some((doraw, g)) = hits.other {
            let d_o = true_distance(metric, doraw);
            if d_o < d1 {
                mismatch = true;
                if d_o <= self.config.conflict_fraction * self.threshold(g) {
                    self.counters.conflicts += 1;
                    return LearnOutcome {
                        action: LearnAction::Conflict,
                        node: g,
                        new_class,
                    };
                }
            }
        }
        let a2 = hits
            .own
            .get(1)
            .map(|&(d, id)| (true_distance(metric, d), id));
        let scale = self.config.threshold_scale;
        let outside = |s: &Self| {
            d1 > scale * s.threshold(a1)
                || a2.is_some_and(|(d2, id2)| d2 > scale * s.threshold(id2))
        };
        let insert = match self.config.insertion {
            InsertionRule::NoveltyOrMismatch => mismatch || outside(self),
            InsertionRule::NoveltyAndMismatch => mismatch && outside(self),
            InsertionRule::MismatchOnly => mismatch,
        };
        if insert {
            let id = self.insert_input(c, x, q);
            return LearnOutcome {
                action: LearnAction::Inserted,
                node: id,
                new_class,
            };
        }
        self.update(a1, a2.map(|a| a.1), x, q);
        self.counters.updated += 1;
        LearnOutcome {
            action: LearnAction::Updated,
            node: a1,
            new_class,
        }
    }

    /// Whether a node of class `other` counts as a mismatch for class `c`.
    fn conflicting(&self, c: u32, other: u32) -> bool {
        match self.config.mismatch_level {
            MismatchLevel::Finest => c != other,
            MismatchLevel::Category => {
                self.classes[c as usize].label.category
                    != self.classes[other as usize].label.category
            }
        }
    }

    fn hits(&self, q: &[f32], c: u32) -> Hits {
        if let Some(index) = &self.index {
            let keep = |id: NodeId| {
                self.graph
                    .nodes
                    .get(&id)
                    .is_some_and(|n| self.conflicting(c, n.class))
            };
            let cands = index.candidates(
                q,
                self.config.index.candidates,
                self.config.index.ef_search,
                &keep,
            );
            Hits {
                own: self.nearest(q, 2, Some(c), None, None),
                other: self.rescore(q, cands, 1).first().copied(),
            }
        } else {
            // One scan serves both questions.
            let probe = self.space.probe(q);
            let own = probe.nearest(2, |s| self.space.classes[s] == c, None);
            let other = probe
                .nearest(1, |s| self.conflicting(c, self.space.classes[s]), None)
                .first()
                .copied();
            Hits { own, other }
        }
    }

    fn insert_input(&mut self, c: u32, x: &[f32], q: &[f32]) -> NodeId {
        self.counters.inserted += 1;
        self.add_node(c, x.to_vec(), q.to_vec(), 1.0, 0.0, 0)
    }

    /// Steps 5–10 of the reference algorithm, inside one label.
    fn update(&mut self, a1: NodeId, a2: Option<NodeId>, x: &[f32], q: &[f32]) {
        self.graph.age_edges(a1);
        let nbrs: Vec<NodeId> = self.graph.neighbours(a1).collect();
        self.changes.upserted.extend(nbrs.iter().copied());
        if let Some(a2) = a2 {
            if self.may_connect(a1, a2) {
                self.graph.connect(a1, a2);
            } else {
                self.graph.disconnect(a1, a2);
            }
            self.changes.upserted.insert(a2);
        }
        let nbrs: Vec<NodeId> = self.graph.neighbours(a1).collect();
        if !nbrs.is_empty() {
            let dbar = nbrs
                .iter()
                .map(|&n| f64::from(self.dist_ids(a1, n)))
                .sum::<f64>()
                / nbrs.len() as f64;
            if let Some(node) = self.graph.nodes.get_mut(&a1) {
                node.density_sum += 1.0 / ((1.0 + dbar) * (1.0 + dbar));
                node.got_points = true;
            }
        }
        let wins = {
            let Some(node) = self.graph.nodes.get_mut(&a1) else {
                return;
            };
            node.wins += 1.0;
            if let Some(cap) = self.config.max_wins {
                node.wins = node.wins.min(cap);
            }
            node.last_win = self.inputs;
            node.wins
        };
        self.move_node(a1, (1.0 / wins) as f32, x, q);
        let rate = (self.config.neighbour_rate / wins) as f32;
        if rate > 0.0 {
            for &n in &nbrs {
                self.move_node(n, rate, x, q);
            }
        }
        let pruned = self.graph.prune_edges(a1, self.config.age_max);
        self.changes.upserted.extend(pruned);
    }
}

/// Covariance updates a fork defers, sharing the statistics instead of copying them.
impl Soinn {
    /// A copy to learn into privately (a teaching session's): it shares the whitening statistics with
    /// `self` and defers its own covariance updates until a refresh needs them, so it costs the nodes, not
    /// the two d×d triangles. Learning into it gives exactly the network a clone would become.
    pub fn fork(&self) -> Self {
        let mut fork = self.clone();
        fork.fold_deferred();
        fork.deferred = fork.whiten.is_some().then(Vec::new);
        fork
    }

    /// Makes a private copy one to measure on (a teaching session's): its metric takes in every input
    /// learned so far (the live one may be up to a quarter behind them) and is then held, with no scheduled
    /// refresh, so margins measured at different times are measured in one metric. Forks of it share the
    /// refreshed statistics and hold the metric too; their covariance updates are still kept.
    pub fn hold_metric(&mut self) {
        self.refresh_metric();
        self.config.whiten.freeze_after = 0;
    }

    /// Folds one input into the covariance statistics, or, in a fork, notes it for later. A fork that
    /// deferred as many bytes as half the covariance holds takes its own copy instead.
    pub(super) fn observe_metric(&mut self, x: &[f32], key: String) {
        if let Some(pending) = &mut self.deferred {
            if pending.len() < self.dim / 2 {
                pending.push((x.to_vec(), key));
                return;
            }
            self.fold_deferred();
        }
        if let Some(w) = self.whiten.as_mut() {
            std::sync::Arc::make_mut(w).observe(x, &key);
        }
    }

    /// The refresh schedule, counting deferred inputs.
    pub(super) fn metric_refresh_due(&self) -> bool {
        self.metric_refresh_due_after(0)
    }

    /// Whether the schedule asks for a refresh once `more` further inputs are observed.
    pub(super) fn metric_refresh_due_after(&self, more: u64) -> bool {
        let deferred = self.deferred.as_ref().map_or(0, Vec::len) as u64;
        self.whiten.as_ref().is_some_and(|w| {
            w.count + deferred + more >= w.next_refresh
                && w.next_refresh <= self.config.whiten.freeze_after
        })
    }

    /// Applies the deferred covariance updates, in order, to a copy of the statistics this network owns
    /// from then on (a fork stops deferring).
    pub(super) fn fold_deferred(&mut self) {
        let Some(pending) = self.deferred.take() else {
            return;
        };
        if pending.is_empty() {
            self.deferred = Some(pending);
            return;
        }
        if let Some(w) = self.whiten.as_mut() {
            let w = std::sync::Arc::make_mut(w);
            for (x, key) in &pending {
                w.observe(x, key);
            }
        }
    }
}
