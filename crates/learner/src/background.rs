//! The class-agnostic background: where the network's inputs lie on average, in metric space. A query's
//! distance to it is the reference of a relative novelty score (relative Mahalanobis distance, Ren et al.
//! 2021): a change of scene moves a query away from every node and from the background alike.

use super::distance::{raw_distance, true_distance};
use super::{LabelHit, Soinn, SoinnError};

impl Soinn {
    /// Wins-weighted mean of every node row: the inputs' mean, mapped by the current metric. `None` on an
    /// empty network.
    pub fn background_row(&self) -> Option<Vec<f32>> {
        let mut sum = vec![0.0f64; self.dim];
        let mut total = 0.0f64;
        for (slot, id) in self.space.ids.iter().enumerate() {
            let Some(node) = self.graph.nodes.get(id) else {
                continue;
            };
            for (s, r) in sum.iter_mut().zip(self.space.row(slot)) {
                *s += node.wins * f64::from(*r);
            }
            total += node.wins;
        }
        (total > 0.0).then(|| sum.iter().map(|s| (s / total) as f32).collect())
    }

    /// The background row without one class's inputs: its wins' share taken out of the mean.
    pub(crate) fn background_without_class(&self, class: u32, background: &[f32]) -> Vec<f32> {
        let total: f64 = self.graph.nodes.values().map(|n| n.wins).sum();
        let (own, own_wins) = self.class_row_sum(class);
        let rest = total - own_wins;
        if own_wins <= 0.0 || rest <= 0.0 {
            return background.to_vec();
        }
        background
            .iter()
            .zip(&own)
            .map(|(&b, &o)| ((f64::from(b) * total - o) / rest) as f32)
            .collect()
    }

    /// Distance from a metric row to the background row.
    pub(crate) fn background_distance_row(&self, row: &[f32], background: &[f32]) -> f32 {
        true_distance(
            self.config.metric,
            raw_distance(self.config.metric, row, background),
        )
    }

    /// The label hits of a raw query ([`Soinn::label_hits`]) with its distance to the background, from one
    /// mapping of the query into metric space. `None` for the background on an empty network.
    pub fn label_hits_with_background(
        &self,
        x: &[f32],
    ) -> Result<(Vec<LabelHit>, Option<f32>), SoinnError> {
        self.check_vector(x)?;
        let q = self.to_row(x);
        let hits = self.hits_from(&self.space.probe(&q));
        let background = self
            .background_row()
            .map(|b| self.background_distance_row(&q, &b));
        Ok((hits, background))
    }
}
