//! Streaming LDA (Hayes & Kanan 2020): running class means, one streaming
//! shared covariance, prediction by the class linear scores of
//! `P = (Σ + shrinkage·I)⁻¹`.
//!
//! The covariance update of every input is Hayes & Kanan's (`Σ ← a Σ + b δ δᵀ`
//! with `a = n/(n+1)`, `b = n/(n+1)²`, `n` the inputs so far and `δ` the
//! deviation from the class mean before it moves; lore's own learner weights
//! `δ` by the class count instead, see [`WhitenState::observe`]), but the
//! rank-one updates are applied [`BLOCK`] at a time: their composition
//! is `Σ ← (Π a) Σ + Σⱼ βⱼ δⱼ δⱼᵀ` with `βⱼ = bⱼ Πᵢ₍ᵢ₎₌ⱼ₊₁ aᵢ`, so the large
//! triangle is streamed through once per block instead of once per input.

use super::kernels::wide;
use super::{check, OnlineClassifier};
use lore_learner::kernels::cholesky_solve;
use lore_learner::metric::{WhitenConfig, WhitenState};
use lore_learner::{Label, SoinnError};
use std::cell::RefCell;

struct Scores {
    /// Per category: name, `P μ`, `−½ μᵀ P μ`.
    classes: Vec<(String, Vec<f64>, f64)>,
}

/// Rank-one covariance updates folded together.
const BLOCK: usize = 32;

pub struct StreamingLda {
    dim: usize,
    cfg: WhitenConfig,
    stats: WhitenState,
    /// Deviations not yet folded into `stats.sigma`, row-major, with each input's `(a, b)`.
    pending: Vec<f64>,
    coefficients: Vec<(f64, f64)>,
    /// Linear scores are recomputed only when the statistics changed since.
    cache: RefCell<Option<Scores>>,
}

impl StreamingLda {
    pub fn new(dim: usize, shrinkage: f64) -> Self {
        let cfg = WhitenConfig {
            shrinkage,
            ..WhitenConfig::default()
        };
        Self {
            dim,
            stats: WhitenState::new(dim, &cfg),
            pending: Vec::new(),
            coefficients: Vec::new(),
            cfg,
            cache: RefCell::new(None),
        }
    }

    /// Folds the pending updates into `sigma` (a packed lower triangle).
    fn fold(dim: usize, sigma: &mut [f64], pending: &[f64], coefficients: &[(f64, f64)]) {
        if coefficients.is_empty() {
            return;
        }
        let mut beta = vec![0.0f64; coefficients.len()];
        let mut suffix = 1.0f64;
        for (bj, &(a, b)) in beta.iter_mut().zip(coefficients).rev() {
            *bj = b * suffix;
            suffix *= a;
        }
        let devs: Vec<&[f64]> = pending.chunks_exact(dim).collect();
        wide(|| {
            let mut start = 0;
            for i in 0..dim {
                let row = &mut sigma[start..start + i + 1];
                start += i + 1;
                row.iter_mut().for_each(|s| *s *= suffix);
                // Four deviations per sweep over the row.
                for (ds, bs) in devs.chunks(4).zip(beta.chunks(4)) {
                    let mut c = [0.0f64; 4];
                    for ((ck, d), b) in c.iter_mut().zip(ds).zip(bs) {
                        *ck = b * d[i];
                    }
                    if let [d0, d1, d2, d3] = ds {
                        let n = row.len();
                        let lanes = row
                            .iter_mut()
                            .zip(&d0[..n])
                            .zip(&d1[..n])
                            .zip(&d2[..n])
                            .zip(&d3[..n]);
                        for ((((s, a0), a1), a2), a3) in lanes {
                            *s += c[0] * a0 + c[1] * a1 + c[2] * a2 + c[3] * a3;
                        }
                    } else {
                        for (d, ck) in ds.iter().zip(c) {
                            for (s, &dj) in row.iter_mut().zip(d.iter()) {
                                *s += ck * dj;
                            }
                        }
                    }
                }
            }
        });
    }

    fn flush(&mut self) {
        Self::fold(
            self.dim,
            &mut self.stats.sigma,
            &self.pending,
            &self.coefficients,
        );
        self.pending.clear();
        self.coefficients.clear();
    }

    fn scores(&self) -> Result<Scores, SoinnError> {
        let mut st = self.stats.clone();
        Self::fold(self.dim, &mut st.sigma, &self.pending, &self.coefficients);
        if !st.refresh(&self.cfg) {
            return Err(SoinnError::InvalidConfig(
                "covariance is not positive definite".into(),
            ));
        }
        let Some(c) = &st.factor else {
            return Err(SoinnError::EmptyNetwork);
        };
        let classes = st
            .means
            .iter()
            .map(|(name, (m, _))| {
                let pm = cholesky_solve(c, self.dim, m);
                let b = -0.5 * pm.iter().zip(m).map(|(a, b)| a * b).sum::<f64>();
                (name.clone(), pm, b)
            })
            .collect();
        Ok(Scores { classes })
    }
}

impl OnlineClassifier for StreamingLda {
    fn name(&self) -> String {
        "streaming-lda".into()
    }

    fn learn(&mut self, x: &[f32], label: &Label) -> Result<(), SoinnError> {
        check(x, self.dim)?;
        // Hayes & Kanan's update, deferred.
        let st = &mut self.stats;
        let (mean, n_c) = st
            .means
            .entry(label.category.clone())
            .or_insert_with(|| (vec![0.0; x.len()], 0));
        self.pending.extend(
            x.iter()
                .zip(mean.iter())
                .map(|(&xi, &mi)| f64::from(xi) - mi),
        );
        let n = st.count as f64;
        self.coefficients
            .push((n / (n + 1.0), n / ((n + 1.0) * (n + 1.0))));
        let nc = *n_c as f64;
        for (m, &xi) in mean.iter_mut().zip(x) {
            *m = (*m * nc + f64::from(xi)) / (nc + 1.0);
        }
        *n_c += 1;
        st.count += 1;
        if self.coefficients.len() == BLOCK {
            self.flush();
        }
        self.cache.replace(None);
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SoinnError> {
        self.flush();
        Ok(())
    }

    fn predict(&self, x: &[f32]) -> Result<String, SoinnError> {
        check(x, self.dim)?;
        if self.stats.means.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        if self.cache.borrow().is_none() {
            let s = self.scores()?;
            self.cache.replace(Some(s));
        }
        let cache = self.cache.borrow();
        let Some(s) = cache.as_ref() else {
            return Err(SoinnError::EmptyNetwork);
        };
        s.classes
            .iter()
            .map(|(name, w, b)| {
                (
                    w.iter().zip(x).map(|(a, &v)| a * f64::from(v)).sum::<f64>() + b,
                    name,
                )
            })
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, n)| n.clone())
            .ok_or(SoinnError::EmptyNetwork)
    }

    fn stored_vectors(&self) -> usize {
        self.stats.means.len()
    }

    fn memory_bytes(&self) -> usize {
        (self.stats.sigma.len() + self.stats.means.len() * self.dim) * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocked_updates_match_the_streaming_statistics() {
        let dim = 7;
        let cfg = WhitenConfig::default();
        let mut lda = StreamingLda::new(dim, cfg.shrinkage);
        // One rank-one update per input, in the published form.
        let mut sigma = vec![0.0f64; dim * (dim + 1) / 2];
        let mut means: std::collections::BTreeMap<String, (Vec<f64>, u64)> = Default::default();
        let mut count = 0u64;
        let mut state = 7u64;
        for k in 0..(2 * BLOCK + 5) {
            let x: Vec<f32> = (0..dim)
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (state >> 40) as f32 / (1u64 << 24) as f32
                })
                .collect();
            let label = Label::category(format!("c{}", k % 3));
            let (mean, n_c) = means
                .entry(label.category.clone())
                .or_insert_with(|| (vec![0.0; dim], 0));
            let dev: Vec<f64> = x
                .iter()
                .zip(mean.iter())
                .map(|(&a, &m)| f64::from(a) - m)
                .collect();
            let n = count as f64;
            let (a, b) = (n / (n + 1.0), n / ((n + 1.0) * (n + 1.0)));
            for i in 0..dim {
                for j in 0..=i {
                    let t = lore_learner::kernels::tri(i, j);
                    sigma[t] = a * sigma[t] + b * dev[i] * dev[j];
                }
            }
            let nc = *n_c as f64;
            for (m, &xi) in mean.iter_mut().zip(&x) {
                *m = (*m * nc + f64::from(xi)) / (nc + 1.0);
            }
            *n_c += 1;
            count += 1;
            lda.learn(&x, &label).unwrap();
        }
        lda.finish().unwrap();
        assert_eq!(lda.stats.count, count);
        assert_eq!(lda.stats.means, means);
        for (a, b) in lda.stats.sigma.iter().zip(&sigma) {
            assert!((a - b).abs() <= 1e-12 * b.abs().max(1e-3), "{a} {b}");
        }
    }
}
