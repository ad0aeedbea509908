//! The seam between the engine and the learner it serves.
//!
//! The served learner is LB-SOINN, [`lore_learner::Soinn`], and [`Served`] names it. The engine's facets
//! reach it through [`Learner::read`](super::Learner::read) and call only what [`ServedLearner`] declares:
//! the open-set model ([`super::heldout`]) and the writer's checks and journal steps ([`super::learner`]) are
//! written over the trait itself; the others (teaching sessions' base network in [`super::teach`], answers,
//! calibration evidence, statistics) call `Served`'s methods of the same names and signatures. The trait
//! forwards to the learner's own methods, so serving through it changes no answer, and it is resolved at
//! compile time, so the per-view and per-node loops gain no dispatch.
//!
//! A second learner is served by implementing [`ServedLearner`] for it and pointing [`Served`] at it (or,
//! to choose between learners at start-up, at an enum of the two whose methods dispatch once per call with a
//! `match`); the facets that call `Served`'s methods by name then take them from the trait once they import
//! it. Its values cross the seam in the learner crate's exchange types (labels, hits, statistics,
//! held-out sets) and its durable state in the crate's state format ([`Snapshot`] and the checkpoint
//! records), which the store persists. Two things stay LB-SOINN's own: the teaching session
//! ([`crate::teach::TeachSession`]) trains and measures a private fork on the metric's rows, so a second
//! learner needs its own session or a session written over this trait; and the learner's errors are
//! [`SoinnError`], mapped to the service's in [`crate::error`].

use std::collections::BTreeSet;

use lore_learner::{
    Changes, GlobalState, HeldOutSet, Label, LabelHit, LearnOutcome, NodeId, NodeRecord,
    PreparedRefresh, Snapshot, Soinn, SoinnConfig, SoinnError, SoinnStats, WhitenState,
};

/// The learner the engine serves.
pub type Served = Soinn;

/// What a checkpoint writes: the global state, the metric, and the node records changed (or all of them).
pub struct CheckpointDelta {
    pub global: GlobalState,
    pub metric: Option<WhitenState>,
    pub upserts: Vec<NodeRecord>,
    pub removed: Vec<NodeId>,
}

/// Everything the engine asks of the learner it serves.
pub trait ServedLearner: Send + Sync + Sized + 'static {
    /// An empty learner of `dim`-dimensional vectors.
    fn create(dim: usize, config: SoinnConfig) -> Result<Self, SoinnError>;
    /// The learner a checkpoint saved.
    fn restore(snapshot: Snapshot) -> Result<Self, SoinnError>;
    /// The whole state, for checkpoints handed to a fleet and for the network hash.
    fn snapshot(&self) -> Snapshot;
    /// What a checkpoint must write since the last one; with `stored` (the node ids the store holds, after a
    /// failed checkpoint) every live node and every stored one gone.
    fn checkpoint_delta(&mut self, stored: Option<Vec<NodeId>>) -> CheckpointDelta;

    fn dim(&self) -> usize;
    fn node_count(&self) -> usize;
    fn classes(&self) -> Vec<Label>;
    fn stats(&self) -> SoinnStats;

    /// One learning step.
    fn learn(&mut self, vector: &[f32], label: &Label) -> Result<LearnOutcome, SoinnError>;
    /// Removes a category (or one of its instances); the nodes removed.
    fn forget(&mut self, category: &str, instance: Option<&str>) -> Result<usize, SoinnError>;
    /// Brings the metric up to date with what was learned.
    fn refresh_metric(&mut self);
    /// Readies the metric for queries after recovery.
    fn prepare_metric(&self);
    /// The metric refresh learning `vector` would trigger, computed without changing anything (under a
    /// shared lock); `None` when the step triggers none.
    fn prepare_learning_refresh(&self, vector: &[f32], label: &Label) -> Option<PreparedRefresh>;
    /// A due metric refresh, computed without changing anything.
    fn prepare_metric_refresh(&self) -> Option<PreparedRefresh>;
    /// [`learn`](Self::learn) with the refresh it triggers computed beforehand.
    fn learn_prepared(
        &mut self,
        vector: &[f32],
        label: &Label,
        prepared: Option<PreparedRefresh>,
    ) -> Result<LearnOutcome, SoinnError>;
    fn install_metric_refresh(&mut self, prepared: PreparedRefresh);

    /// Distance to every label's nearest node.
    fn label_hits(&self, query: &[f32]) -> Result<Vec<LabelHit>, SoinnError>;
    /// [`label_hits`](Self::label_hits) with the distance to the background row, when there is one.
    fn label_hits_with_background(
        &self,
        query: &[f32],
    ) -> Result<(Vec<LabelHit>, Option<f32>), SoinnError>;
    /// The learner's own novelty radius of `node`.
    fn similarity_threshold(&self, node: NodeId) -> f32;
    /// Distance to every class.
    fn class_distances(&self, query: &[f32]) -> Result<Vec<(Label, f32)>, SoinnError>;
    /// The row every label's distance is compared with, for a model that uses a background.
    fn background_row(&self) -> Option<Vec<f32>>;
    /// Leave-one-view-out distances of stored views, for the open-set model.
    fn held_out(
        &self,
        views: &[(&[f32], &Label)],
        candidates: usize,
        background: Option<&[f32]>,
    ) -> Result<HeldOutSet, SoinnError>;

    /// A private copy sharing what it can with `self`, for a teaching session.
    fn fork(&self) -> Self;
    /// Refreshes the metric and keeps it fixed, so forks share it.
    fn hold_metric(&mut self);
    /// Bytes a fork adds over the learner it was made from.
    fn fork_bytes(&self) -> u64;
}

impl ServedLearner for Soinn {
    fn create(dim: usize, config: SoinnConfig) -> Result<Self, SoinnError> {
        Soinn::new(dim, config)
    }

    fn restore(snapshot: Snapshot) -> Result<Self, SoinnError> {
        Soinn::from_snapshot(snapshot)
    }

    fn snapshot(&self) -> Snapshot {
        Soinn::snapshot(self)
    }

    fn checkpoint_delta(&mut self, stored: Option<Vec<NodeId>>) -> CheckpointDelta {
        let changes: Changes = self.take_changes();
        let (upserted, removed) = match stored {
            // After a failed checkpoint the delta since the last good one is unknown: write everything.
            Some(stored) => {
                let live: BTreeSet<_> = self.node_ids().into_iter().collect();
                let gone = stored.into_iter().filter(|id| !live.contains(id)).collect();
                (live.into_iter().collect::<Vec<_>>(), gone)
            }
            None => (changes.upserted_nodes, changes.removed_nodes),
        };
        let upserts = upserted
            .iter()
            .filter_map(|id| self.node_record(*id))
            .collect();
        CheckpointDelta {
            global: self.global_state(),
            metric: self.metric_state().cloned(),
            upserts,
            removed,
        }
    }

    fn dim(&self) -> usize {
        Soinn::dim(self)
    }

    fn node_count(&self) -> usize {
        Soinn::node_count(self)
    }

    fn classes(&self) -> Vec<Label> {
        Soinn::classes(self)
    }

    fn stats(&self) -> SoinnStats {
        Soinn::stats(self)
    }

    fn learn(&mut self, vector: &[f32], label: &Label) -> Result<LearnOutcome, SoinnError> {
        Soinn::learn(self, vector, label)
    }

    fn forget(&mut self, category: &str, instance: Option<&str>) -> Result<usize, SoinnError> {
        Soinn::forget(self, category, instance)
    }

    fn refresh_metric(&mut self) {
        Soinn::refresh_metric(self);
    }

    fn prepare_metric(&self) {
        Soinn::prepare_metric(self);
    }

    fn prepare_learning_refresh(&self, vector: &[f32], label: &Label) -> Option<PreparedRefresh> {
        Soinn::prepare_learning_refresh(self, vector, label)
    }

    fn prepare_metric_refresh(&self) -> Option<PreparedRefresh> {
        Soinn::prepare_metric_refresh(self)
    }

    fn learn_prepared(
        &mut self,
        vector: &[f32],
        label: &Label,
        prepared: Option<PreparedRefresh>,
    ) -> Result<LearnOutcome, SoinnError> {
        Soinn::learn_prepared(self, vector, label, prepared)
    }

    fn install_metric_refresh(&mut self, prepared: PreparedRefresh) {
        Soinn::install_metric_refresh(self, prepared);
    }

    fn label_hits(&self, query: &[f32]) -> Result<Vec<LabelHit>, SoinnError> {
        Soinn::label_hits(self, query)
    }

    fn label_hits_with_background(
        &self,
        query: &[f32],
    ) -> Result<(Vec<LabelHit>, Option<f32>), SoinnError> {
        Soinn::label_hits_with_background(self, query)
    }

    fn similarity_threshold(&self, node: NodeId) -> f32 {
        Soinn::similarity_threshold(self, node)
    }

    fn class_distances(&self, query: &[f32]) -> Result<Vec<(Label, f32)>, SoinnError> {
        Soinn::class_distances(self, query)
    }

    fn background_row(&self) -> Option<Vec<f32>> {
        Soinn::background_row(self)
    }

    fn held_out(
        &self,
        views: &[(&[f32], &Label)],
        candidates: usize,
        background: Option<&[f32]>,
    ) -> Result<HeldOutSet, SoinnError> {
        Soinn::held_out(self, views, candidates, background)
    }

    fn fork(&self) -> Self {
        Soinn::fork(self)
    }

    fn hold_metric(&mut self) {
        Soinn::hold_metric(self);
    }

    /// A fork's own part: each node's weight, its row and the row's int8 code (the whitening statistics are
    /// shared).
    fn fork_bytes(&self) -> u64 {
        (Soinn::node_count(self) * (2 * std::mem::size_of::<f32>() + 1) * Soinn::dim(self)) as u64
    }
}
