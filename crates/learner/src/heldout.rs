//! Honest held-out distances from the views a network was trained on.
//!
//! Open-set thresholds and calibrated confidences need samples of the two situations a robot meets: a new
//! view of a learned object, and an object (or a whole label) never learned. The service has only the views
//! it learned, and their distances to the network are in-sample: each view pulled its own node towards
//! itself, and in the whitened metric it also shaped the covariance that scales every direction. With a
//! 1280-dimensional covariance estimated from a few hundred views the second effect dominates: on ETH-80
//! (Leibe & Schiele 2003), 9 instances × 10 views per category, a trained view lies at median distance 19
//! from the nearest node of another instance of its category, while a view of an unseen instance lies at 30.
//!
//! So each view is scored as if it had not been learned, in closed form rather than by retraining:
//! - *without the view*: its share `1/M` is taken out of its own node (a node is the running mean of the `M`
//!   inputs it won, so the node without it is `(M·w − x)/(M − 1)`), and its deviation out of the covariance;
//! - *without its label*: the label's nodes are left out, and all of its inputs' deviations (with the shift
//!   of the group mean they leave behind) out of the covariance.
//!
//! Taking `r` deviation vectors out of the covariance is a rank-`r` downdate, `S' = S − DDᵀ/n`, and by the
//! Woodbury identity the squared Mahalanobis length of a difference `v` becomes
//! `|z|² + (Aᵀz)ᵀ(nI − AᵀA)⁻¹(Aᵀz)`, with `z` and `A` the whitened `v` and `D`: a small `r × r` system per
//! label, no new factorisation. On the ETH-80 split above the corrected distances have median 30, matching
//! unseen instances. The covariance part is approximate in that the streaming estimate weights early inputs
//! slightly differently and the factor may predate the latest inputs.

use std::collections::{BTreeMap, HashMap};

use super::distance::{raw_distance, true_distance};
use super::metric::{CovarianceLevel, Metric};
use super::{Label, NodeId, Soinn, SoinnError};

/// One trained view scored as if it had not been learned.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldOut {
    /// Index of the view in the slice given to [`Soinn::held_out`] (samples come grouped by label).
    pub view: usize,
    /// Index into [`HeldOutSet::labels`] of the view's own label.
    pub label: usize,
    /// Distance to the nearest node of every label with this view's share taken out of the network; `None`
    /// when nothing of its label would remain (the view alone made the label's only node).
    pub without_view: Option<Vec<f32>>,
    /// The same with the view's whole label taken out: its own entry is infinite.
    pub without_label: Vec<f32>,
    /// The view's distance to the network's background (see `background.rs`) with its share taken out, as
    /// for `without_view`.
    pub background_without_view: Option<f32>,
    /// The same with its whole label taken out (the background then lacks the label's inputs too).
    pub background_without_label: Option<f32>,
}

/// Held-out samples of many views, with the labels their distance vectors are indexed by.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeldOutSet {
    pub labels: Vec<Label>,
    pub samples: Vec<HeldOut>,
}

/// Removal of `r` deviation vectors from the covariance behind the whitened rows.
struct Downdate {
    /// Whitened deviation vectors (the columns of `A`).
    columns: Vec<Vec<f32>>,
    /// `(nI − AᵀA)⁻¹`, row-major `r × r`.
    inverse: Vec<f64>,
}

impl Downdate {
    /// `None` when the system is not positive definite (a covariance estimated from almost nothing but the
    /// removed inputs); the uncorrected distance is used then.
    fn new(columns: Vec<Vec<f32>>, count: f64) -> Option<Self> {
        let r = columns.len();
        if r == 0 {
            return None;
        }
        let mut m = vec![0.0f64; r * r];
        for i in 0..r {
            for j in 0..=i {
                let g = dot64(&columns[i], &columns[j]);
                let v = if i == j { count - g } else { -g };
                m[i * r + j] = v;
                m[j * r + i] = v;
            }
        }
        let inverse = invert_spd(&m, r)?;
        Some(Self { columns, inverse })
    }

    /// `Aᵀz` for a whitened vector.
    fn project(&self, z: &[f32]) -> Vec<f64> {
        self.columns.iter().map(|c| dot64(c, z)).collect()
    }

    /// The downdated squared length of `v = a − b`, given `|v|²` and the projections of `a` and `b`.
    fn corrected(&self, squared: f64, pa: &[f64], pb: &[f64]) -> f64 {
        let r = self.columns.len();
        let b: Vec<f64> = pa.iter().zip(pb).map(|(x, y)| x - y).collect();
        let mut q = 0.0;
        for i in 0..r {
            let row = &self.inverse[i * r..(i + 1) * r];
            q += b[i] * row.iter().zip(&b).map(|(m, bj)| m * bj).sum::<f64>();
        }
        squared + q.max(0.0)
    }
}

fn dot64(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum()
}

fn sq_dist(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = f64::from(*x) - f64::from(*y);
            d * d
        })
        .sum()
}

/// Inverse of a small symmetric positive definite matrix by Cholesky; `None` if it is not positive definite.
fn invert_spd(m: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0f64; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
            if i == j {
                let v = m[i * n + i] - s;
                if !(v > 0.0 && v.is_finite()) {
                    return None;
                }
                l[i * n + i] = v.sqrt();
            } else {
                l[i * n + j] = (m[i * n + j] - s) / l[j * n + j];
            }
        }
    }
    // Columns of L⁻¹ by forward substitution, then M⁻¹ = L⁻ᵀL⁻¹.
    let mut linv = vec![0.0f64; n * n];
    for c in 0..n {
        for i in c..n {
            let s: f64 = (c..i).map(|k| l[i * n + k] * linv[k * n + c]).sum();
            let rhs = if i == c { 1.0 } else { 0.0 };
            linv[i * n + c] = (rhs - s) / l[i * n + i];
        }
    }
    let mut inv = vec![0.0f64; n * n];
    for i in 0..n {
        for j in 0..n {
            inv[i * n + j] = (i.max(j)..n)
                .map(|k| linv[k * n + i] * linv[k * n + j])
                .sum();
        }
    }
    Some(inv)
}

/// Writes the corrected distances into `d`, and scales every other finite entry by the median ratio of
/// corrected to uncorrected distance among them: labels outside the corrected few must not keep their
/// in-sample distance, which would make them look nearer than the corrected ones.
fn extrapolate(d: &mut [f32], corrected: &[(usize, f32)]) {
    let mut ratios: Vec<f32> = corrected
        .iter()
        .filter(|(p, _)| d[*p].is_finite() && d[*p] > 0.0)
        .map(|&(p, v)| v / d[p])
        .collect();
    if ratios.is_empty() {
        return;
    }
    ratios.sort_by(f32::total_cmp);
    let ratio = ratios[ratios.len() / 2];
    let mut done = vec![false; d.len()];
    for &(p, v) in corrected {
        d[p] = v;
        done[p] = true;
    }
    for (v, done) in d.iter_mut().zip(done) {
        if !done && v.is_finite() {
            *v *= ratio;
        }
    }
}

fn scaled(v: &[f32], by: f64) -> Vec<f32> {
    v.iter().map(|x| (f64::from(*x) * by) as f32).collect()
}

fn minus(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().zip(b).map(|(x, y)| x - y).collect()
}

/// What the covariance knows about one label's group (its category, or the label itself, by the level).
struct Group {
    /// Whitened running mean of the group.
    mean: Vec<f32>,
    /// Inputs in the group.
    size: f64,
    /// Inputs in the whole covariance.
    count: f64,
}

impl Soinn {
    fn covariance_group(&self, label: &Label) -> Option<Group> {
        let w = self.whiten.as_ref()?;
        w.factor.as_ref()?;
        let key = match self.config.whiten.level {
            CovarianceLevel::Category => label.category.clone(),
            CovarianceLevel::Finest => label.key(),
        };
        let (mean, size) = w.means.get(&key)?;
        let mean: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
        Some(Group {
            mean: self.to_row(&mean),
            size: *size as f64,
            count: w.count as f64,
        })
    }

    /// A class's node rows summed with their wins as weights, and the wins.
    pub(super) fn class_row_sum(&self, class: u32) -> (Vec<f64>, f64) {
        let mut sum = vec![0.0f64; self.dim];
        let mut total = 0.0;
        for id in &self.members[class as usize] {
            let (Some(node), Some(row)) = (self.graph.nodes.get(id), self.space.row_of(*id)) else {
                continue;
            };
            for (s, r) in sum.iter_mut().zip(row) {
                *s += node.wins * f64::from(*r);
            }
            total += node.wins;
        }
        (sum, total)
    }

    /// Wins-weighted mean of a class's node rows: where its inputs were on average.
    fn class_centre(&self, class: u32) -> Option<Vec<f32>> {
        let (sum, total) = self.class_row_sum(class);
        (total > 0.0).then(|| sum.iter().map(|s| (s / total) as f32).collect())
    }

    /// Scores every view (a vector the network learned, with its label) as if it, and as if its whole label,
    /// had not been learned. Only the `candidates` labels nearest to a view get the covariance correction;
    /// farther labels keep their uncorrected distance, which matters to no score or probability. Views of
    /// labels the network no longer has are skipped.
    ///
    /// With `background` (the network's [`Soinn::background_row`], computed once by a caller that scores
    /// many groups), each sample also gets its distance to it, corrected like the others.
    pub fn held_out(
        &self,
        views: &[(&[f32], &Label)],
        candidates: usize,
        background: Option<&[f32]>,
    ) -> Result<HeldOutSet, SoinnError> {
        for (x, _) in views {
            self.check_vector(x)?;
        }
        let mut active: Vec<(u32, Label)> = self
            .class_ids
            .iter()
            .map(|(l, &c)| (c, l.clone()))
            .collect();
        active.sort_by_key(|(c, _)| *c);
        let mut position = vec![usize::MAX; self.classes.len()];
        for (p, (c, _)) in active.iter().enumerate() {
            position[*c as usize] = p;
        }
        let labels: Vec<Label> = active.into_iter().map(|(_, l)| l).collect();
        let mut groups: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for (i, (_, label)) in views.iter().enumerate() {
            if let Some(&c) = self.class_ids.get(*label) {
                groups.entry(c).or_default().push(i);
            }
        }
        let mut samples = Vec::with_capacity(views.len());
        for (c, members) in groups {
            samples
                .extend(self.held_out_group(c, &members, views, &position, candidates, background));
        }
        Ok(HeldOutSet { labels, samples })
    }

    fn held_out_group(
        &self,
        class: u32,
        members: &[usize],
        views: &[(&[f32], &Label)],
        position: &[usize],
        candidates: usize,
        background: Option<&[f32]>,
    ) -> Vec<HeldOut> {
        let metric = self.config.metric;
        let label = &self.classes[class as usize].label;
        let rows: Vec<Vec<f32>> = members.iter().map(|&i| self.to_row(views[i].0)).collect();
        let group = self.covariance_group(label);
        let inputs = self.classes[class as usize].inputs.max(1) as f64;
        // The label's removal: every input's deviation (the sampled views stand for all of its inputs), and
        // the shift its inputs leave in the group mean.
        let label_down = group.as_ref().and_then(|g| {
            let weight = (inputs / members.len() as f64).max(1.0).sqrt();
            let mut columns: Vec<Vec<f32>> = rows
                .iter()
                .map(|z| scaled(&minus(z, &g.mean), weight))
                .collect();
            if g.size > inputs + 0.5 {
                if let Some(centre) = self.class_centre(class) {
                    let shift = inputs / (g.size - inputs);
                    columns.push(scaled(
                        &minus(&g.mean, &centre),
                        shift * (g.size - inputs).sqrt(),
                    ));
                }
            }
            Downdate::new(columns, g.count)
        });
        let mut projected: HashMap<NodeId, Vec<f64>> = HashMap::new();
        // The background without the label's inputs, and its projection for the label's downdate.
        let background_label = background.map(|b| self.background_without_class(class, b));
        let background_label_projected = match (&label_down, &background_label) {
            (Some(down), Some(b)) => Some(down.project(b)),
            _ => None,
        };
        let mut out = Vec::with_capacity(members.len());
        for (row, &view) in rows.iter().zip(members) {
            let hits = self.space.probe(row).nearest_per_class(self.classes.len());
            let mut order: Vec<usize> = (0..hits.len())
                .filter(|&k| hits[k].0.is_finite() && position[k] != usize::MAX)
                .collect();
            order.sort_by(|&a, &b| hits[a].0.total_cmp(&hits[b].0).then(a.cmp(&b)));
            let near: Vec<usize> = order
                .iter()
                .copied()
                .filter(|&k| k != class as usize)
                .take(candidates)
                .collect();
            let mut base =
                vec![f32::INFINITY; position.iter().filter(|&&p| p != usize::MAX).count()];
            for &k in &order {
                base[position[k]] = true_distance(metric, hits[k].0);
            }
            // Without the label.
            let mut without_label = base.clone();
            without_label[position[class as usize]] = f32::INFINITY;
            let pa = label_down.as_ref().map(|down| down.project(row));
            let background_without_label = background_label.as_ref().map(|b| {
                match (&label_down, &pa, &background_label_projected) {
                    (Some(down), Some(pa), Some(pb)) => {
                        down.corrected(sq_dist(row, b), pa, pb).sqrt() as f32
                    }
                    _ => self.background_distance_row(row, b),
                }
            });
            if let (Some(down), Some(pa)) = (&label_down, &pa) {
                let mut corrected = Vec::with_capacity(near.len());
                for &k in &near {
                    let node = hits[k].1;
                    let Some(node_row) = self.space.row_of(node) else {
                        continue;
                    };
                    let pb = projected
                        .entry(node)
                        .or_insert_with(|| down.project(node_row));
                    let d2 = down.corrected(sq_dist(row, node_row), pa, pb);
                    corrected.push((position[k], d2.sqrt() as f32));
                }
                extrapolate(&mut without_label, &corrected);
            }
            // Without the view.
            let without_view = self.without_view(
                class,
                views[view].0,
                row,
                &hits,
                &near,
                group.as_ref(),
                background,
            );
            let background_without_view = without_view.as_ref().and_then(|own| own.background);
            let without_view = without_view.map(|own| {
                let mut d = base.clone();
                let corrected: Vec<(usize, f32)> =
                    own.others.iter().map(|&(k, v)| (position[k], v)).collect();
                extrapolate(&mut d, &corrected);
                d[position[class as usize]] = own.own;
                d
            });
            out.push(HeldOut {
                view,
                label: position[class as usize],
                without_view,
                without_label,
                background_without_view,
                background_without_label,
            });
        }
        out
    }

    /// Distances with one view's share taken out of its node and the covariance; `x` is the raw vector.
    #[allow(clippy::too_many_arguments)]
    fn without_view(
        &self,
        class: u32,
        x: &[f32],
        row: &[f32],
        hits: &[(f32, NodeId)],
        near: &[usize],
        group: Option<&Group>,
        background: Option<&[f32]>,
    ) -> Option<WithoutView> {
        let plain_background = background.map(|b| self.background_distance_row(row, b));
        let metric = self.config.metric;
        let own_node = hits[class as usize].1;
        let node = self.graph.nodes.get(&own_node)?;
        let own_row = self.space.row_of(own_node)?;
        let alone = node.wins <= 1.0 + 1e-9;
        // If the view alone made its node, the label without it is its next node.
        let next_row = if alone {
            let next = self.space.probe(row).nearest(
                1,
                |s| self.space.classes[s] == class && self.space.ids[s] != own_node,
                None,
            );
            let &(_, id) = next.first()?;
            Some(self.space.row_of(id)?)
        } else {
            None
        };
        if metric == Metric::Cosine {
            // Cosine rows are unit vectors of the raw weight, so the node is corrected there; no covariance.
            let own = match next_row {
                Some(r) => raw_distance(metric, row, r),
                None => {
                    let m = node.wins as f32;
                    let w: Vec<f32> = node
                        .weight
                        .iter()
                        .zip(x)
                        .map(|(w, xi)| (m * w - xi) / (m - 1.0))
                        .collect();
                    raw_distance(metric, row, &self.to_row(&w))
                }
            };
            return Some(WithoutView {
                own: true_distance(metric, own),
                others: Vec::new(),
                background: plain_background,
            });
        }
        let own_diff: Vec<f32> = match next_row {
            Some(r) => minus(row, r),
            None => {
                let k = (node.wins / (node.wins - 1.0)) as f32;
                minus(row, own_row).iter().map(|v| v * k).collect()
            }
        };
        let own_sq: f64 = own_diff.iter().map(|v| f64::from(*v) * f64::from(*v)).sum();
        let uncorrected = || WithoutView {
            own: own_sq.sqrt() as f32,
            others: Vec::new(),
            background: plain_background,
        };
        let Some(g) = group.filter(|g| g.size > 1.5) else {
            return Some(uncorrected());
        };
        // The view's deviation, and the shift of the group mean it leaves behind.
        let deviation = minus(row, &g.mean);
        let shift = scaled(&minus(&g.mean, row), 1.0 / (g.size - 1.0).sqrt());
        let Some(down) = Downdate::new(vec![deviation, shift], g.count) else {
            return Some(uncorrected());
        };
        let zero = vec![0.0f64; 2];
        let own = down
            .corrected(own_sq, &down.project(&own_diff), &zero)
            .sqrt() as f32;
        let pa = down.project(row);
        let others = near
            .iter()
            .filter_map(|&k| {
                let node_row = self.space.row_of(hits[k].1)?;
                let d2 = down.corrected(sq_dist(row, node_row), &pa, &down.project(node_row));
                Some((k, d2.sqrt() as f32))
            })
            .collect();
        let background = background.map(|b| {
            down.corrected(sq_dist(row, b), &pa, &down.project(b))
                .sqrt() as f32
        });
        Some(WithoutView {
            own,
            others,
            background,
        })
    }
}

struct WithoutView {
    own: f32,
    /// (class, distance) for the corrected nearby classes.
    others: Vec<(usize, f32)>,
    /// Distance to the background, corrected like the others.
    background: Option<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SoinnConfig;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn small_inverse_is_exact() {
        let m = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0];
        let inv = invert_spd(&m, 3).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| m[i * 3 + k] * inv[k * 3 + j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!(invert_spd(&[1.0, 2.0, 2.0, 1.0], 2).is_none());
    }

    /// Views of several labels around separate centres in a space where few samples set the covariance:
    /// held-out distances must exceed in-sample ones, as distances of genuinely new views do.
    #[test]
    fn held_out_distances_exceed_in_sample_ones() {
        let dim = 24;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let centres: Vec<Vec<f32>> = (0..4)
            .map(|_| (0..dim).map(|_| rng.random::<f32>() - 0.5).collect())
            .collect();
        let sample = |c: usize, rng: &mut ChaCha8Rng| -> Vec<f32> {
            centres[c]
                .iter()
                .map(|m| m + 0.3 * (rng.random::<f32>() - 0.5))
                .collect()
        };
        let mut net = Soinn::new(dim, SoinnConfig::default()).unwrap();
        let mut views = Vec::new();
        for _ in 0..12 {
            for c in 0..4 {
                let x = sample(c, &mut rng);
                let label = Label::instance(format!("cat{}", c / 2), format!("i{c}"));
                net.learn(&x, &label).unwrap();
                views.push((x, label));
            }
        }
        net.refresh_metric();
        let refs: Vec<(&[f32], &Label)> = views.iter().map(|(x, l)| (x.as_slice(), l)).collect();
        let set = net
            .held_out(&refs, 8, net.background_row().as_deref())
            .unwrap();
        assert_eq!(set.samples.len(), views.len());
        let fresh: Vec<f32> = (0..40)
            .map(|i| {
                let x = sample(i % 4, &mut rng);
                let label = Label::instance(format!("cat{}", (i % 4) / 2), format!("i{}", i % 4));
                net.class_distances(&x)
                    .unwrap()
                    .into_iter()
                    .find(|(l, _)| *l == label)
                    .unwrap()
                    .1
            })
            .collect();
        let mut in_sample = Vec::new();
        let mut held = Vec::new();
        for s in &set.samples {
            let (x, l) = &views[s.view];
            let own = net
                .class_distances(x)
                .unwrap()
                .into_iter()
                .find(|(m, _)| m == l)
                .unwrap()
                .1;
            in_sample.push(own);
            held.push(s.without_view.as_ref().unwrap()[s.label]);
            assert!(s.without_label[s.label].is_infinite());
        }
        let median = |v: &mut Vec<f32>| {
            v.sort_by(f32::total_cmp);
            v[v.len() / 2]
        };
        let (a, b, f) = (
            median(&mut in_sample),
            median(&mut held),
            median(&mut fresh.clone()),
        );
        assert!(b > a, "held out {b} vs in sample {a}");
        assert!(
            (b - f).abs() < 0.5 * (f - a).abs(),
            "held out {b} should be nearer fresh views {f} than in-sample {a} is"
        );
        // The distance to the background is corrected the same way: a held-out view lies about as far from
        // it as a fresh view does, farther than the view itself in sample.
        let mut in_sample: Vec<f32> = views
            .iter()
            .map(|(x, _)| net.label_hits_with_background(x).unwrap().1.unwrap())
            .collect();
        let mut held: Vec<f32> = set
            .samples
            .iter()
            .map(|s| s.background_without_view.unwrap())
            .collect();
        let mut fresh: Vec<f32> = (0..40)
            .map(|i| {
                net.label_hits_with_background(&sample(i % 4, &mut rng))
                    .unwrap()
                    .1
                    .unwrap()
            })
            .collect();
        let (a, b, f) = (
            median(&mut in_sample),
            median(&mut held),
            median(&mut fresh),
        );
        assert!(b > a, "held out {b} vs in sample {a} from the background");
        assert!(
            (b - f).abs() < 0.5 * (f - a).abs(),
            "held out {b} should lie nearer fresh views {f} than in-sample {a} from the background"
        );
    }
}

#[cfg(test)]
mod exact {
    use super::*;
    use crate::metric::{cholesky_packed, tri};
    use crate::packed::cholesky_solve;
    use crate::SoinnConfig;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The closed form against the covariance rebuilt without the label, with the same nodes.
    #[test]
    fn label_removal_matches_the_rebuilt_covariance() {
        let dim = 6;
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut net = Soinn::new(dim, SoinnConfig::default()).unwrap();
        let mut views: Vec<(Vec<f32>, Label)> = Vec::new();
        for k in 0..30 {
            let c = k % 3;
            let inst = (k / 3) % 2;
            let x: Vec<f32> = (0..dim)
                .map(|j| {
                    (if j == c { 1.0 } else { 0.0 })
                        + 0.2 * inst as f32
                        + 0.3 * (rng.random::<f32>() - 0.5)
                })
                .collect();
            let label = Label::instance(format!("c{c}"), format!("i{inst}"));
            net.learn(&x, &label).unwrap();
            views.push((x, label));
        }
        net.refresh_metric();
        let target = Label::instance("c0", "i0");
        let refs: Vec<(&[f32], &Label)> = views.iter().map(|(x, l)| (x.as_slice(), l)).collect();
        let set = net.held_out(&refs, 16, None).unwrap();
        // Rebuild S' = (scatter of everything but the target, about the remaining category means)/n + sI.
        let n = views.len() as f64;
        let keep: Vec<&(Vec<f32>, Label)> = views.iter().filter(|v| v.1 != target).collect();
        let mut means: BTreeMap<String, (Vec<f64>, f64)> = BTreeMap::new();
        for (x, l) in &keep {
            let e = means
                .entry(l.category.clone())
                .or_insert((vec![0.0; dim], 0.0));
            for (m, xi) in e.0.iter_mut().zip(x) {
                *m += f64::from(*xi);
            }
            e.1 += 1.0;
        }
        let mut s = vec![0.0f64; dim * (dim + 1) / 2];
        for (x, l) in &keep {
            let (m, c) = &means[&l.category];
            let d: Vec<f64> = x
                .iter()
                .zip(m)
                .map(|(xi, mi)| f64::from(*xi) - mi / c)
                .collect();
            for i in 0..dim {
                for j in 0..=i {
                    s[tri(i, j)] += d[i] * d[j] / n;
                }
            }
        }
        for i in 0..dim {
            s[tri(i, i)] += net.config().whiten.shrinkage;
        }
        assert!(cholesky_packed(&mut s, dim));
        let labels = &set.labels;
        for sample in &set.samples {
            let (x, l) = &views[sample.view];
            if *l != target {
                continue;
            }
            for (k, other) in labels.iter().enumerate() {
                if *other == target {
                    continue;
                }
                let id = *net.members[net.class_ids[other] as usize]
                    .iter()
                    .next()
                    .unwrap();
                let w = &net.graph.nodes[&id].weight;
                let v: Vec<f64> = x.iter().zip(w).map(|(a, b)| f64::from(a - b)).collect();
                let y = cholesky_solve(&s, dim, &v);
                let exact: f64 = v.iter().zip(&y).map(|(a, b)| a * b).sum::<f64>().sqrt();
                let got = f64::from(sample.without_label[k]);
                assert!(
                    (got - exact).abs() < 0.02 * exact,
                    "label {other:?}: closed form {got}, rebuilt {exact}"
                );
            }
        }
    }
}
