//! Answers from a trained network: distance-weighted k-NN votes over nodes
//! with confidence and novelty, the exact nearest node of every label, and
//! softmax class probabilities for calibration.

use super::distance::true_distance;
use super::graph::NodeId;
use super::metric::Metric;
use super::space::Probe;
use super::types::{
    CategoryScore, ClassProbabilities, Label, LabelHit, LabelScore, Prediction, SoinnError,
};
use super::Soinn;
use std::collections::BTreeMap;

impl Soinn {
    /// Distance-weighted k-NN over nodes; categories sum their labels' votes.
    pub fn classify(&self, x: &[f32], k: usize) -> Result<Prediction, SoinnError> {
        self.check_vector(x)?;
        if self.graph.nodes.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        let q = self.to_row(x);
        // Exact mode probes once and answers both the k-NN and the margin query.
        let probe = self.index.is_none().then(|| self.space.probe(&q));
        self.classify_row(&q, probe.as_ref(), k)
    }

    /// [`Self::classify`] and [`Self::class_probabilities`] from one pass over
    /// the nodes.
    pub fn classify_with_probabilities(
        &self,
        x: &[f32],
        k: usize,
        temperature: f32,
    ) -> Result<(Prediction, ClassProbabilities), SoinnError> {
        check_temperature(temperature)?;
        self.check_vector(x)?;
        if self.graph.nodes.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        let q = self.to_row(x);
        // The class distances are exact minima, so the probe is needed even
        // when the index answers the k-NN query.
        let probe = self.space.probe(&q);
        let prediction = self.classify_row(&q, self.index.is_none().then_some(&probe), k)?;
        let distances = self.distances_from(&probe);
        Ok((prediction, probabilities_from(distances, temperature)?))
    }

    fn classify_row(
        &self,
        q: &[f32],
        probe: Option<&Probe<'_>>,
        k: usize,
    ) -> Result<Prediction, SoinnError> {
        let metric = self.config.metric;
        let temp = self.config.vote_temperature.unwrap_or(match metric {
            Metric::Whitened => 2.0,
            Metric::Cosine => 0.02,
        });
        let kk = k.max(1);
        // With the index, one wide search serves the votes and, usually, the
        // nearest node of another category too.
        let pool = match probe {
            Some(_) => Vec::new(),
            None => self.nearest(q, self.config.index.candidates.max(kk), None, None, None),
        };
        let mut raw_hits = match probe {
            Some(p) if self.config.win_prior > 0.0 => {
                let bias = self.win_prior_bias(temp);
                let by_slot = |s: usize| bias.get(&self.space.ids[s]).copied().unwrap_or(0.0);
                p.nearest(kk, |_| true, Some(&by_slot))
            }
            Some(p) => p.nearest(kk, |_| true, None),
            None if self.config.win_prior > 0.0 => {
                let bias = self.win_prior_bias(temp);
                let mut v: Vec<(f32, NodeId)> = pool
                    .iter()
                    .map(|&(r, id)| (r + bias.get(&id).copied().unwrap_or(0.0), id))
                    .collect();
                v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                v.truncate(kk);
                v
            }
            None => pool.iter().take(kk).copied().collect(),
        };
        if raw_hits.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        // Votes use the (possibly biased) ranking values; distances reported
        // and used for thresholds are the unbiased ones.
        let ranking: Vec<f32> = raw_hits.iter().map(|h| h.0).collect();
        for h in raw_hits.iter_mut() {
            h.0 = self.space.distance_to(q, h.1).unwrap_or(f32::INFINITY);
        }
        let (r1, winner) = raw_hits[0];
        let rank1 = ranking[0];
        let d1 = true_distance(metric, r1);
        let mut by_class: BTreeMap<u32, (f32, f32)> = BTreeMap::new();
        for (&(r, id), &rank) in raw_hits.iter().zip(&ranking) {
            let c = self.graph.nodes[&id].class;
            let e = by_class.entry(c).or_insert((0.0, f32::INFINITY));
            e.0 += (-(rank - rank1) / temp).exp();
            e.1 = e.1.min(true_distance(metric, r));
        }
        let total: f32 = by_class.values().map(|v| v.0).sum();
        let mut labels: Vec<LabelScore> = by_class
            .iter()
            .map(|(&c, &(v, d))| LabelScore {
                label: self.classes[c as usize].label.clone(),
                score: v / total,
                distance: d,
            })
            .collect();
        labels.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then(a.distance.total_cmp(&b.distance))
        });
        let mut cats: BTreeMap<&str, (f32, f32)> = BTreeMap::new();
        for l in &labels {
            let e = cats
                .entry(l.label.category.as_str())
                .or_insert((0.0, f32::INFINITY));
            e.0 += l.score;
            e.1 = e.1.min(l.distance);
        }
        let mut categories: Vec<CategoryScore> = cats
            .into_iter()
            .map(|(c, (s, d))| CategoryScore {
                category: c.to_string(),
                score: s,
                distance: d,
            })
            .collect();
        categories.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then(a.distance.total_cmp(&b.distance))
        });
        let best = categories[0].clone();
        let in_pool = pool
            .iter()
            .find(|&&(_, id)| {
                let c = self.graph.nodes[&id].class;
                self.classes[c as usize].label.category != best.category
            })
            .map(|&(r, _)| true_distance(metric, r));
        let d_other = match in_pool {
            Some(d) => Some(d),
            None => self.nearest_other_category(q, probe, &best.category),
        };
        let confidence = match d_other {
            None => 1.0,
            Some(d_o) if d_o + best.distance > 0.0 => {
                ((d_o - best.distance) / (d_o + best.distance)).clamp(0.0, 1.0)
            }
            Some(_) => 0.0,
        };
        let threshold = self.threshold(winner);
        let label = labels
            .iter()
            .find(|l| l.label.category == best.category)
            .map(|l| l.label.clone())
            .unwrap_or_else(|| Label::category(best.category.clone()));
        Ok(Prediction {
            category: best.category,
            label,
            confidence,
            // The same test as training-time novelty, widened by the slack.
            unknown: d1
                > self.config.threshold_scale * threshold * (1.0 + self.config.unknown_slack),
            nearest_node: winner,
            distance: d1,
            threshold,
            categories,
            labels,
        })
    }

    /// Ranking penalty `−temperature · win_prior · ln(M_i / ΣM_class)`: with
    /// the whitened metric and temperature 2 this is the log mixing weight of a
    /// Gaussian mixture with the shared covariance, so prototypes that rarely
    /// win count less than a label's main prototypes.
    fn win_prior_bias(&self, temp: f32) -> BTreeMap<NodeId, f32> {
        let mut totals = vec![0.0f64; self.classes.len()];
        for n in self.graph.nodes.values() {
            totals[n.class as usize] += n.wins;
        }
        let beta = f64::from(self.config.win_prior) * f64::from(temp);
        self.graph
            .nodes
            .values()
            .map(|n| {
                let share = (n.wins / totals[n.class as usize].max(f64::MIN_POSITIVE)).max(1e-12);
                (n.id, (-beta * share.ln()) as f32)
            })
            .collect()
    }

    fn nearest_other_category(
        &self,
        q: &[f32],
        probe: Option<&Probe<'_>>,
        category: &str,
    ) -> Option<f32> {
        let metric = self.config.metric;
        // One string comparison per class, not per node.
        let other_class: Vec<bool> = self
            .classes
            .iter()
            .map(|e| e.label.category != category)
            .collect();
        let other = |c: u32| other_class[c as usize];
        if let Some(p) = probe {
            return p
                .nearest(1, |s| other(self.space.classes[s]), None)
                .first()
                .map(|&(d, _)| true_distance(metric, d));
        }
        match &self.index {
            Some(ix) => {
                let keep = |id: NodeId| self.graph.nodes.get(&id).is_some_and(|n| other(n.class));
                let cands = ix.candidates(
                    q,
                    self.config.index.candidates,
                    self.config.index.ef_search,
                    &keep,
                );
                self.rescore(q, cands, 1)
                    .first()
                    .map(|&(d, _)| true_distance(metric, d))
            }
            None => self
                .space
                .probe(q)
                .nearest(1, |s| other(self.space.classes[s]), None)
                .first()
                .map(|&(d, _)| true_distance(metric, d)),
        }
    }

    /// Distance from `x` to the nearest node of every label (exact).
    pub fn class_distances(&self, x: &[f32]) -> Result<Vec<(Label, f32)>, SoinnError> {
        Ok(self
            .label_hits(x)?
            .into_iter()
            .map(|h| (h.label, h.distance))
            .collect())
    }

    /// The nearest node of every label with its distance (exact), in class
    /// table order: everything an open-set or calibrated answer is computed
    /// from.
    pub fn label_hits(&self, x: &[f32]) -> Result<Vec<LabelHit>, SoinnError> {
        self.check_vector(x)?;
        let q = self.to_row(x);
        Ok(self.hits_from(&self.space.probe(&q)))
    }

    pub(super) fn hits_from(&self, probe: &Probe<'_>) -> Vec<LabelHit> {
        probe
            .nearest_per_class(self.classes.len())
            .into_iter()
            .enumerate()
            .filter(|(_, (d, _))| d.is_finite())
            .map(|(c, (d, node))| LabelHit {
                label: self.classes[c].label.clone(),
                distance: true_distance(self.config.metric, d),
                node,
            })
            .collect()
    }

    fn distances_from(&self, probe: &Probe<'_>) -> Vec<(Label, f32)> {
        self.hits_from(probe)
            .into_iter()
            .map(|h| (h.label, h.distance))
            .collect()
    }

    /// Softmax of `−distance / temperature` over labels; category probabilities
    /// are sums over their labels.
    pub fn class_probabilities(
        &self,
        x: &[f32],
        temperature: f32,
    ) -> Result<ClassProbabilities, SoinnError> {
        check_temperature(temperature)?;
        probabilities_from(self.class_distances(x)?, temperature)
    }
}

pub(super) fn check_temperature(temperature: f32) -> Result<(), SoinnError> {
    if temperature > 0.0 && temperature.is_finite() {
        Ok(())
    } else {
        Err(SoinnError::InvalidConfig(
            "temperature must be positive".into(),
        ))
    }
}

/// Softmax of `−distance / temperature` over labels; category probabilities
/// are sums over their labels.
fn probabilities_from(
    dists: Vec<(Label, f32)>,
    temperature: f32,
) -> Result<ClassProbabilities, SoinnError> {
    if dists.is_empty() {
        return Err(SoinnError::EmptyNetwork);
    }
    let dmin = dists.iter().map(|d| d.1).fold(f32::INFINITY, f32::min);
    let exps: Vec<f32> = dists
        .iter()
        .map(|(_, d)| (-(d - dmin) / temperature).exp())
        .collect();
    let z: f32 = exps.iter().sum();
    let mut labels: Vec<(Label, f32)> = dists
        .into_iter()
        .zip(exps)
        .map(|((l, _), e)| (l, e / z))
        .collect();
    labels.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut cats: BTreeMap<String, f32> = BTreeMap::new();
    for (l, p) in &labels {
        *cats.entry(l.category.clone()).or_insert(0.0) += p;
    }
    let mut categories: Vec<(String, f32)> = cats.into_iter().collect();
    categories.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    Ok(ClassProbabilities { labels, categories })
}
