//! Distance spaces for the learner.
//!
//! Node weights always live in the raw feature space. What the search scans is a
//! "row" per node in metric space: the unit vector for cosine distance, or the
//! vector whitened by a streaming shared within-class covariance for the
//! Mahalanobis metric. The whitened map `z = C⁻¹ x` (with `Σ + sI = C Cᵀ`) is
//! linear, so the learning rule applied to raw weights applies unchanged to rows.

#[cfg(test)]
use super::packed::dot_f64;
pub(crate) use super::packed::{cholesky_packed, tri};
use super::packed::{invert_lower_packed, scatter_update};
use super::triangle::lower_mat_vec;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::{Arc, OnceLock};

/// Which distance the learner uses for winner search, thresholds, density and
/// classification.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// `1 − cos(x, w)` on raw vectors.
    Cosine,
    /// Mahalanobis distance under `P = (Σ + shrinkage·I)⁻¹`, Σ the streaming
    /// within-class covariance. With one node per class this is streaming LDA.
    #[default]
    Whitened,
}

/// Which label level defines the "class" whose running mean the covariance
/// deviations are taken from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CovarianceLevel {
    /// Deviations from the category mean: the covariance then includes the spread
    /// between instances, which is what recognising unseen instances must ignore.
    #[default]
    Category,
    /// Deviations from the mean of the finest label given.
    Finest,
}

/// Settings of the whitened metric.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct WhitenConfig {
    /// Ridge added to the covariance before inversion.
    pub shrinkage: f64,
    /// First refresh of the factor after this many inputs; later refreshes each
    /// time the count has grown by a quarter ([`REFRESH_GROWTH`]), which keeps the
    /// amortised cost of refreshing low.
    pub refresh_base: u64,
    /// No scheduled refresh once this many inputs were seen (the estimate is
    /// stable by then); `refresh_metric` still works on demand.
    pub freeze_after: u64,
    /// Label level of the running means.
    pub level: CovarianceLevel,
}

impl Default for WhitenConfig {
    fn default() -> Self {
        Self {
            shrinkage: 1e-4,
            refresh_base: 32,
            freeze_after: 1 << 16,
            level: CovarianceLevel::Category,
        }
    }
}

/// Growth of the input count between two scheduled refreshes, as a fraction `num/den`. The schedule is the
/// only thing that refreshes the factor while the service runs: it depends on the inputs alone, never on
/// timing, so the same learning sequence always gives the same metric (and the same answers). A quarter keeps
/// the factor within 25 % of the inputs learned at about three refreshes per doubling of the inputs.
pub const REFRESH_GROWTH: (u64, u64) = (5, 4);

/// The next scheduled refresh count after `at`.
fn grown(at: u64) -> u64 {
    let (num, den) = REFRESH_GROWTH;
    (at.saturating_mul(num) / den).max(at.saturating_add(1))
}

/// Streaming covariance statistics plus the Cholesky factor currently used to
/// whiten. Serialisable on its own because it is large (two packed d×d
/// triangles) and the store may want to write it less often than nodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WhitenState {
    pub dim: usize,
    /// Inputs folded into the covariance.
    pub count: u64,
    /// Packed lower triangle of the shared covariance.
    pub sigma: Vec<f64>,
    /// Running mean and count per class key.
    pub means: BTreeMap<String, (Vec<f64>, u64)>,
    /// Packed lower Cholesky factor of `Σ + sI` at the last refresh; `None`
    /// before the first one (the metric is then Euclidean scaled by `1/√s`).
    pub factor: Option<Vec<f64>>,
    /// Input count at which the next scheduled refresh happens.
    pub next_refresh: u64,
    /// Number of refreshes so far.
    pub refreshes: u64,
    /// `C⁻¹` of `factor`, derived from it, so not stored.
    #[serde(skip)]
    inverse: InverseFactor,
}

/// `C⁻¹` as a packed row-major f32 lower triangle, built from the factor at
/// its refresh or, after a load, at the first whitening.
///
/// With it `z = C⁻¹ x` is a triangular matrix-vector product whose rows are
/// independent contiguous dot products on the vector units, several times
/// faster than the forward substitution, whose every component waits for the
/// previous ones (and whose f64 factor, 6.5 MB, does not stay in L2). Both compute the same map; the inverse is computed in f64 and
/// only its entries are rounded to f32, which moves whitened distances by
/// about 1e-6 relative (see the tests).
///
/// The `Arc` lets clones of the state (a fork's copy-on-write, a snapshot)
/// share the 3 MB triangle instead of copying it.
#[derive(Clone, Default)]
struct InverseFactor(OnceLock<Arc<Vec<f32>>>);

impl InverseFactor {
    fn of(factor: &[f64], n: usize) -> Self {
        let cell = OnceLock::new();
        let _ = cell.set(Arc::new(invert_lower_packed(factor, n)));
        Self(cell)
    }
}

impl PartialEq for InverseFactor {
    /// A function of the factor, which the state's equality already compares.
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl std::fmt::Debug for InverseFactor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0.get() {
            Some(m) => write!(f, "InverseFactor({} entries)", m.len()),
            None => f.write_str("InverseFactor(not built)"),
        }
    }
}

impl WhitenState {
    pub fn new(dim: usize, cfg: &WhitenConfig) -> Self {
        Self {
            dim,
            count: 0,
            sigma: vec![0.0; dim * (dim + 1) / 2],
            means: BTreeMap::new(),
            factor: None,
            next_refresh: cfg.refresh_base.max(1),
            refreshes: 0,
            inverse: InverseFactor::default(),
        }
    }

    /// Hayes & Kanan's streaming update: the deviation from the class running
    /// mean (taken before the mean moves) updates the shared covariance.
    pub fn observe(&mut self, x: &[f32], key: &str) {
        let d = self.dim;
        let entry = self
            .means
            .entry(key.to_string())
            .or_insert_with(|| (vec![0.0; d], 0));
        let (mean, n_c) = entry;
        let dev: Vec<f64> = x
            .iter()
            .zip(mean.iter())
            .map(|(&xi, &mi)| f64::from(xi) - mi)
            .collect();
        // Welford's update of the pooled within-class scatter, divided by the total count: a class's first
        // input adds nothing (it has no deviation yet), so the estimate equals the batch within-class
        // covariance exactly, whatever the order. (Streaming LDA weights each deviation by the global count
        // instead, which adds `x·xᵀ` for the first input of every class.)
        let n = self.count as f64;
        let nc = *n_c as f64;
        let a = n / (n + 1.0);
        let b = nc / ((nc + 1.0) * (n + 1.0));
        scatter_update(&mut self.sigma, &dev, a, b);
        for (m, &xi) in mean.iter_mut().zip(x) {
            *m = (*m * nc + f64::from(xi)) / (nc + 1.0);
        }
        *n_c += 1;
        self.count += 1;
    }

    /// Drops a class's running mean (its past contribution to Σ stays: it is a
    /// statistic of the feature distribution, not of the class).
    pub fn forget_key(&mut self, key: &str) {
        self.means.remove(key);
    }

    /// Whether the schedule asks for a refresh now.
    pub fn refresh_due(&self, cfg: &WhitenConfig) -> bool {
        self.count >= self.next_refresh && self.next_refresh <= cfg.freeze_after
    }

    /// Recomputes the factor from the current statistics. Returns false (and
    /// keeps the old factor) if the matrix is not numerically positive definite.
    pub fn refresh(&mut self, cfg: &WhitenConfig) -> bool {
        let mut a = self.sigma.clone();
        for i in 0..self.dim {
            a[tri(i, i)] += cfg.shrinkage;
        }
        while self.next_refresh <= self.count {
            self.next_refresh = grown(self.next_refresh);
        }
        match cholesky_packed(&mut a, self.dim) {
            true => {
                self.inverse = InverseFactor::of(&a, self.dim);
                self.factor = Some(a);
                self.refreshes += 1;
                true
            }
            false => false,
        }
    }

    /// `z = C⁻¹ x` (or `x/√s` before the first refresh): the one map of
    /// queries and node rows alike into whitened space.
    pub fn whiten(&self, x: &[f32], shrinkage: f64, out: &mut [f32]) {
        match self.inverse() {
            None => {
                let s = (1.0 / shrinkage.sqrt()) as f32;
                for (o, &xi) in out.iter_mut().zip(x) {
                    *o = xi * s;
                }
            }
            Some(m) => lower_mat_vec(m, &x[..self.dim], &mut out[..self.dim]),
        }
    }

    /// Builds what whitening needs now rather than at the first query (after a load the inverse factor is
    /// not stored but derived, a cubic-time step a query should not wait for).
    pub fn prepare(&self) {
        let _ = self.inverse();
    }

    /// The packed `C⁻¹` of the current factor, built on first use after a load.
    fn inverse(&self) -> Option<&[f32]> {
        let c = self.factor.as_ref()?;
        let m = self
            .inverse
            .0
            .get_or_init(|| Arc::new(invert_lower_packed(c, self.dim)));
        Some(m.as_slice())
    }

    /// `z = C⁻¹ x` by forward substitution in f64: the reference the fast
    /// map is tested against.
    #[cfg(test)]
    fn whiten_exact(&self, x: &[f32]) -> Option<Vec<f64>> {
        let c = self.factor.as_ref()?;
        let mut z = vec![0.0f64; self.dim];
        for i in 0..self.dim {
            let acc = dot_f64(&c[tri(i, 0)..tri(i, i)], &z[..i]);
            z[i] = (f64::from(x[i]) - acc) / c[tri(i, i)];
        }
        Some(z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::packed::cholesky_solve;

    #[test]
    fn cholesky_solves_spd_system() {
        let n = 5;
        let mut a = vec![0.0; n * (n + 1) / 2];
        for i in 0..n {
            for j in 0..=i {
                a[tri(i, j)] = if i == j {
                    4.0 + i as f64
                } else {
                    0.3 / (1 + i + j) as f64
                };
            }
        }
        let orig = a.clone();
        assert!(cholesky_packed(&mut a, n));
        let b: Vec<f64> = (0..n).map(|i| i as f64 - 1.5).collect();
        let y = cholesky_solve(&a, n, &b);
        for (i, bi) in b.iter().enumerate() {
            let mut s = 0.0;
            for (j, yj) in y.iter().enumerate() {
                let (p, q) = if j <= i { (i, j) } else { (j, i) };
                s += orig[tri(p, q)] * yj;
            }
            assert!((s - bi).abs() < 1e-9);
        }
    }

    #[test]
    fn a_loaded_state_derives_its_inverse_when_prepared() {
        let cfg = WhitenConfig {
            shrinkage: 1e-3,
            ..WhitenConfig::default()
        };
        let mut st = WhitenState::new(3, &cfg);
        for p in [[1.0f32, 0.0, 0.2], [0.0, 1.0, -0.1], [0.5, 0.5, 0.3]] {
            st.observe(&p, "a");
        }
        assert!(st.refresh(&cfg));
        let loaded: WhitenState =
            serde_json::from_str(&serde_json::to_string(&st).unwrap()).unwrap();
        assert!(format!("{loaded:?}").contains("not built"));
        loaded.prepare();
        assert!(format!("{loaded:?}").contains("InverseFactor(6 entries)"));
        let (mut a, mut b) = ([0.0f32; 3], [0.0f32; 3]);
        st.whiten(&[0.3, 0.1, 0.5], cfg.shrinkage, &mut a);
        loaded.whiten(&[0.3, 0.1, 0.5], cfg.shrinkage, &mut b);
        assert_eq!(a, b);
    }

    #[test]
    fn whitening_gives_mahalanobis_distance() {
        let cfg = WhitenConfig {
            shrinkage: 1e-3,
            ..WhitenConfig::default()
        };
        let mut st = WhitenState::new(3, &cfg);
        let pts = [
            [1.0f32, 0.0, 0.2],
            [0.0, 1.0, -0.1],
            [0.5, 0.5, 0.3],
            [0.9, 0.1, 0.0],
        ];
        for p in &pts {
            st.observe(p, "a");
        }
        assert!(st.refresh(&cfg));
        let (x, w) = ([0.3f32, 0.1, 0.5], [0.0f32, 0.4, 0.1]);
        let (mut zx, mut zw) = ([0.0f32; 3], [0.0f32; 3]);
        st.whiten(&x, cfg.shrinkage, &mut zx);
        st.whiten(&w, cfg.shrinkage, &mut zw);
        let d2: f64 = zx
            .iter()
            .zip(&zw)
            .map(|(a, b)| f64::from(a - b).powi(2))
            .sum();
        let diff: Vec<f64> = x.iter().zip(&w).map(|(a, b)| f64::from(a - b)).collect();
        let py = cholesky_solve(st.factor.as_ref().unwrap(), 3, &diff);
        let m: f64 = diff.iter().zip(&py).map(|(a, b)| a * b).sum();
        assert!((d2 - m).abs() / m < 1e-4, "{d2} vs {m}");
    }

    /// Unit vectors in a few labels, each label's noise scaled differently per
    /// dimension, as pooled CNN features are: the covariance is then far from
    /// a multiple of the identity.
    fn clustered(dim: usize, n: usize, seed: u64) -> Vec<(Vec<f32>, String)> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut gauss = move || {
            let u: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
            let v: f32 = rng.random();
            (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
        };
        let scale: Vec<f32> = (0..dim).map(|_| 0.01 * (0.8 * gauss()).exp()).collect();
        let mean: Vec<f32> = (0..dim).map(|_| gauss().abs()).collect();
        let centres: Vec<Vec<f32>> = (0..8)
            .map(|_| mean.iter().map(|m| m + 0.5 * gauss()).collect())
            .collect();
        (0..n)
            .map(|i| {
                let c = &centres[i % centres.len()];
                let mut v: Vec<f32> = c
                    .iter()
                    .zip(&scale)
                    .map(|(c, s)| c / (dim as f32).sqrt() + s * gauss())
                    .collect();
                let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
                v.iter_mut().for_each(|x| *x /= norm);
                (v, format!("c{}", i % centres.len()))
            })
            .collect()
    }

    /// The fast whitening (f32 inverse factor) against forward substitution in
    /// f64, on the distances between near vectors that searches rank by.
    #[test]
    fn inverse_factor_whitens_as_forward_substitution() {
        let dim = 1280;
        let cfg = WhitenConfig::default();
        let data = clustered(dim, 1600, 4);
        let mut st = WhitenState::new(dim, &cfg);
        for (x, key) in &data {
            st.observe(x, key);
        }
        assert!(st.refresh(&cfg));
        // A loaded state builds its inverse lazily; it must be the same map.
        let loaded: WhitenState =
            serde_json::from_str(&serde_json::to_string(&st).unwrap()).unwrap();
        assert!(loaded.inverse.0.get().is_none());
        let mut worst = 0.0f64;
        for pair in data.chunks_exact(16).take(40) {
            // Same label (index 0 and 8 of the chunk): the closest pairs.
            let (a, b) = (&pair[0].0, &pair[8].0);
            let (mut za, mut zb) = (vec![0.0f32; dim], vec![0.0f32; dim]);
            st.whiten(a, cfg.shrinkage, &mut za);
            loaded.whiten(b, cfg.shrinkage, &mut zb);
            let fast: f64 = za
                .iter()
                .zip(&zb)
                .map(|(p, q)| f64::from(p - q).powi(2))
                .sum();
            let (ea, eb) = (st.whiten_exact(a).unwrap(), st.whiten_exact(b).unwrap());
            let exact: f64 = ea.iter().zip(&eb).map(|(p, q)| (p - q).powi(2)).sum();
            worst = worst.max((fast.sqrt() - exact.sqrt()).abs() / exact.sqrt());
            let norm_fast: f64 = za.iter().map(|v| f64::from(*v).powi(2)).sum();
            let norm_exact: f64 = ea.iter().map(|v| v * v).sum();
            worst = worst.max((norm_fast.sqrt() - norm_exact.sqrt()).abs() / norm_exact.sqrt());
        }
        eprintln!("largest relative difference of whitened distances: {worst:e}");
        assert!(worst <= 1e-4, "{worst}");
    }
}
