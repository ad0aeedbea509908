//! Margins of captured views and probe accuracy under a session's network,
//! cheap enough to recompute after every addition.
//!
//! Learning one label moves and creates nodes of that label only, so the
//! nearest node of every other label, for every captured view and probe item,
//! stays fixed while a session trains, until the whitening factor is
//! refreshed. Those distances are computed once per factor (one whitening and
//! one exact scan of the other labels' rows per vector); each step then only
//! scans the taught label's own nodes, which are few.

use lore_learner::{Label, Metric, Soinn, SoinnError};

/// Nearest-node distances of one vector to everything except the taught label.
#[derive(Debug, Clone)]
struct Fixed {
    /// The vector in the network's metric space.
    row: Vec<f32>,
    /// Nearest node of the vector's own category.
    same: f32,
    /// Nearest node of any other category.
    other: f32,
}

#[derive(Debug, Clone, Default)]
pub(crate) struct Measure {
    /// Factor generation the cached rows belong to; `None` forces a rebuild.
    generation: Option<u64>,
    others: Others,
    views: Vec<Fixed>,
    probe: Vec<Fixed>,
    /// Whether each probe item shares the taught category (the taught label
    /// then helps it instead of competing with it).
    probe_same: Vec<bool>,
}

/// Changes whenever the rows of existing nodes are recomputed.
fn generation(net: &Soinn) -> u64 {
    net.metric_state().map_or(0, |w| w.refreshes)
}

/// `(d_other − d_own)/(d_other + d_own)`: the network's confidence formula,
/// but signed, so a misclassified view has a negative margin.
pub(crate) fn margin(own: f32, other: f32) -> f32 {
    match (own.is_finite(), other.is_finite()) {
        (false, _) => -1.0,
        (true, false) => 1.0,
        (true, true) if own + other > 0.0 => (other - own) / (own + other),
        // Both zero: the view sits on nodes of both sides.
        (true, true) => 0.0,
    }
}

/// Rows of every node outside the taught label, with their categories.
#[derive(Debug, Clone, Default)]
struct Others {
    rows: Vec<f32>,
    category: Vec<u32>,
    categories: Vec<String>,
}

impl Others {
    fn collect(net: &Soinn, taught: &Label) -> Self {
        let mut o = Others::default();
        for id in net.node_ids() {
            let Some(label) = net.node_label(id) else {
                continue;
            };
            if label == taught {
                continue;
            }
            let Some(record) = net.node_record(id) else {
                continue;
            };
            let c = match o.categories.iter().position(|c| c == &label.category) {
                Some(c) => c,
                None => {
                    o.categories.push(label.category.clone());
                    o.categories.len() - 1
                }
            };
            o.rows.extend_from_slice(&record.row);
            o.category.push(c as u32);
        }
        o
    }

    fn fixed(&self, net: &Soinn, x: &[f32], category: &str) -> Result<Fixed, SoinnError> {
        let row = net.metric_row(x)?;
        let metric = net.config().metric;
        let own = self.categories.iter().position(|c| c == category);
        let (mut same, mut other) = (f32::INFINITY, f32::INFINITY);
        for (d, &c) in metric.distances(&row, &self.rows).zip(&self.category) {
            if Some(c as usize) == own {
                same = same.min(d);
            } else {
                other = other.min(d);
            }
        }
        Ok(Fixed { row, same, other })
    }
}

impl Measure {
    pub fn invalidate(&mut self) {
        self.generation = None;
    }

    /// Brings the cache up to date with `net`: everything after a factor
    /// refresh, otherwise only views and probe items not seen before.
    pub fn sync(
        &mut self,
        net: &Soinn,
        taught: &Label,
        views: &[Vec<f32>],
        probe: &[(Vec<f32>, Label)],
    ) -> Result<(), SoinnError> {
        let g = generation(net);
        if self.generation != Some(g) {
            self.views.clear();
            self.probe.clear();
            self.probe_same.clear();
            self.others = Others::collect(net, taught);
        }
        for x in &views[self.views.len()..] {
            let f = self.others.fixed(net, x, &taught.category)?;
            self.views.push(f);
        }
        if self.probe.len() > probe.len() {
            self.probe.clear();
            self.probe_same.clear();
        }
        for (x, label) in &probe[self.probe.len()..] {
            let f = self.others.fixed(net, x, &label.category)?;
            self.probe.push(f);
            self.probe_same.push(label.category == taught.category);
        }
        self.generation = Some(g);
        Ok(())
    }

    /// Rows of the taught label's nodes in `net`.
    pub fn own_rows(net: &Soinn, taught: &Label) -> Vec<Vec<f32>> {
        net.node_ids()
            .into_iter()
            .filter(|&id| net.node_label(id) == Some(taught))
            .filter_map(|id| net.node_record(id).map(|r| r.row))
            .collect()
    }

    fn nearest_own(metric: Metric, own: &[Vec<f32>], q: &[f32]) -> f32 {
        own.iter()
            .map(|r| metric.distance(q, r))
            .fold(f32::INFINITY, f32::min)
    }

    /// Signed margin of every captured view (call [`Measure::sync`] first), against other categories. At
    /// the finest level (a session teaching an instance) the view must also be nearer its own instance
    /// than any other instance of the category, with no margin asked: the margin is `min(m_other,
    /// m_sibling + required)`, so it reaches `required` exactly when both hold. Instances of one category
    /// are close by nature, and asking a margin between them stores many views without helping anyone
    /// recognise the category.
    pub fn margins(
        &self,
        metric: Metric,
        own: &[Vec<f32>],
        finest: bool,
        required: f32,
    ) -> Vec<f32> {
        self.views
            .iter()
            .map(|f| {
                let d_label = Self::nearest_own(metric, own, &f.row);
                if finest {
                    margin(d_label, f.other).min(margin(d_label, f.same) + required)
                } else {
                    margin(f.same.min(d_label), f.other)
                }
            })
            .collect()
    }

    /// Category accuracy over the captured views.
    pub fn category_accuracy(&self, metric: Metric, own: &[Vec<f32>]) -> f32 {
        let margins = self.margins(metric, own, false, 0.0);
        let right = margins.iter().filter(|&&m| m > 0.0).count();
        right as f32 / margins.len().max(1) as f32
    }

    /// Category accuracy over the probe items, `None` without a probe.
    pub fn probe_accuracy(&self, metric: Metric, own: &[Vec<f32>]) -> Option<f32> {
        if self.probe.is_empty() {
            return None;
        }
        let correct = self
            .probe
            .iter()
            .zip(&self.probe_same)
            .filter(|(f, &same)| {
                let d = Self::nearest_own(metric, own, &f.row);
                let (right, wrong) = if same {
                    (f.same.min(d), f.other)
                } else {
                    (f.same, f.other.min(d))
                };
                right < wrong
            })
            .count();
        Some(correct as f32 / self.probe.len() as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn margin_is_signed_and_bounded() {
        assert_eq!(margin(1.0, 3.0), 0.5);
        assert_eq!(margin(3.0, 1.0), -0.5);
        assert_eq!(margin(f32::INFINITY, 1.0), -1.0);
        assert_eq!(margin(1.0, f32::INFINITY), 1.0);
        assert_eq!(margin(0.0, 0.0), 0.0);
    }

    /// The cached distances are the network's own, to the bit: a view's
    /// nearest node of its category and of any other equal the network's
    /// exact per-label distances.
    #[test]
    fn fixed_distances_are_the_networks() {
        use lore_learner::SoinnConfig;
        let dim = 37;
        let vector = |seed: usize| -> Vec<f32> {
            (0..dim)
                .map(|i| ((seed * 31 + i * 7) as f32 * 0.37).sin() + (seed % 3) as f32)
                .collect()
        };
        for metric in [Metric::Cosine, Metric::Whitened] {
            let cfg = SoinnConfig {
                metric,
                ..SoinnConfig::default()
            };
            let mut net = Soinn::new(dim, cfg).unwrap();
            for k in 0..60 {
                let label = Label::instance(format!("c{}", k % 3), format!("i{}", k % 6));
                net.learn(&vector(k), &label).unwrap();
            }
            net.refresh_metric();
            let taught = Label::instance("c0", "i0");
            let views: Vec<Vec<f32>> = (100..110).map(vector).collect();
            let mut m = Measure::default();
            m.sync(&net, &taught, &views, &[]).unwrap();
            for (x, f) in views.iter().zip(&m.views) {
                let (mut same, mut other) = (f32::INFINITY, f32::INFINITY);
                for (label, d) in net.class_distances(x).unwrap() {
                    if label == taught {
                        continue;
                    }
                    if label.category == taught.category {
                        same = same.min(d);
                    } else {
                        other = other.min(d);
                    }
                }
                assert_eq!(f.same.to_bits(), same.to_bits(), "{metric:?}");
                assert_eq!(f.other.to_bits(), other.to_bits(), "{metric:?}");
            }
            let wrong = [vec![0.0; dim + 1]];
            assert!(Measure::default().sync(&net, &taught, &wrong, &[]).is_err());
        }
    }
}
