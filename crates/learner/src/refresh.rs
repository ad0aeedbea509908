//! A metric refresh in two halves, so a network shared with readers stays readable while the refresh is
//! computed. [`Soinn::prepare_metric_refresh`] only reads the network: it factorises the updated covariance
//! and re-whitens every node row into a new space (hundreds of milliseconds at 1280 dimensions);
//! [`Soinn::install_metric_refresh`] moves the results in. Applied back to back they are exactly an
//! in-place refresh, so a journal replayed with in-place refreshes rebuilds the same network.

use std::sync::Arc;

use super::metric::{CovarianceLevel, WhitenState};
use super::search::AnnIndex;
use super::space::Space;
use super::types::{Label, LearnOutcome, SoinnError};
use super::Soinn;

/// The outcome of a refresh, computed but not yet applied.
pub struct PreparedRefresh {
    whiten: WhitenState,
    /// Node rows in the new space and the index over them; `None` when the matrix was not positive
    /// definite, in which case the old factor and rows stay (only the schedule moves on), as in place.
    space: Option<(Space, Option<AnnIndex>)>,
    /// The input folded into the statistics first, when the refresh is the one its learning step triggers.
    input: Option<(Vec<f32>, Label)>,
}

impl Soinn {
    /// Prepares the refresh [`Soinn::refresh_metric`] would do now; `None` without a whitened metric.
    pub fn prepare_metric_refresh(&self) -> Option<PreparedRefresh> {
        let whiten = self.folded_statistics()?;
        Some(self.factorise(whiten, None))
    }

    /// Prepares the refresh that learning `x` as `label` would trigger, if it triggers one. The learning step
    /// itself is then [`Soinn::learn_prepared`], which finds the refresh done.
    pub fn prepare_learning_refresh(&self, x: &[f32], label: &Label) -> Option<PreparedRefresh> {
        if !self.metric_refresh_due_after(1) {
            return None;
        }
        let mut whiten = self.folded_statistics()?;
        whiten.observe(x, &self.covariance_key(label));
        Some(self.factorise(whiten, Some((x.to_vec(), label.clone()))))
    }

    /// Applies a prepared refresh of [`Soinn::prepare_metric_refresh`], made from this network with nothing
    /// changed since. Returns whether the factor was replaced.
    pub fn install_metric_refresh(&mut self, prepared: PreparedRefresh) -> bool {
        debug_assert!(
            prepared.input.is_none(),
            "a learning refresh goes to learn_prepared"
        );
        self.install(prepared)
    }

    /// Learns `x` as `label`, as [`Soinn::learn`] does, with the refresh this step triggers already prepared
    /// by [`Soinn::prepare_learning_refresh`] from this network (or `None` when it triggers none).
    pub fn learn_prepared(
        &mut self,
        x: &[f32],
        label: &Label,
        prepared: Option<PreparedRefresh>,
    ) -> Result<LearnOutcome, SoinnError> {
        self.check_vector(x)?;
        label.validate()?;
        match prepared {
            Some(p) => {
                let same_input = p
                    .input
                    .as_ref()
                    .is_some_and(|(px, pl)| px.as_slice() == x && pl == label);
                if !same_input {
                    return Err(SoinnError::InvalidConfig(
                        "the prepared refresh was made for another input".into(),
                    ));
                }
                Ok(self.learn_checked_with(x, label, Some(p)))
            }
            None => Ok(self.learn_checked(x, label)),
        }
    }

    /// Builds the whitening's derived state now, so the first query after a load does not pay for it.
    pub fn prepare_metric(&self) {
        if let Some(w) = self.whiten.as_deref() {
            w.prepare();
        }
    }

    /// The key whose running mean a label's inputs update.
    pub(super) fn covariance_key(&self, label: &Label) -> String {
        match self.config.whiten.level {
            CovarianceLevel::Category => label.category.clone(),
            CovarianceLevel::Finest => label.key(),
        }
    }

    /// A private copy of the statistics with a fork's deferred inputs folded in.
    fn folded_statistics(&self) -> Option<WhitenState> {
        let mut whiten = WhitenState::clone(self.whiten.as_deref()?);
        for (x, key) in self.deferred.iter().flatten() {
            whiten.observe(x, key);
        }
        Some(whiten)
    }

    fn factorise(
        &self,
        mut whiten: WhitenState,
        input: Option<(Vec<f32>, Label)>,
    ) -> PreparedRefresh {
        if !whiten.refresh(&self.config.whiten) {
            return PreparedRefresh {
                whiten,
                space: None,
                input,
            };
        }
        let mut space = self.space.clone();
        let mut row = vec![0.0f32; self.dim];
        for (id, node) in &self.graph.nodes {
            whiten.whiten(&node.weight, self.config.whiten.shrinkage, &mut row);
            space.update_row(*id, |r| r.copy_from_slice(&row));
        }
        let index = self
            .index
            .is_some()
            .then(|| AnnIndex::build(&space, &self.config.index));
        PreparedRefresh {
            whiten,
            space: Some((space, index)),
            input,
        }
    }

    /// Moves a prepared refresh in: what the in-place refresh leaves behind, field by field.
    pub(super) fn install(&mut self, prepared: PreparedRefresh) -> bool {
        // Folding a fork's deferred inputs ends its deferring, unless there were none to fold.
        if self.deferred.as_ref().is_some_and(|p| !p.is_empty()) {
            self.deferred = None;
        }
        self.whiten = Some(Arc::new(prepared.whiten));
        self.changes.metric = true;
        let Some((space, index)) = prepared.space else {
            return false;
        };
        self.changes
            .upserted
            .extend(self.graph.nodes.keys().copied());
        self.space = space;
        if self.index.is_some() {
            self.index = index;
        }
        true
    }
}
