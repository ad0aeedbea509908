//! Offline multinomial logistic regression with L2 penalty, fitted by L-BFGS on the full batch once
//! the stream ends.
//!
//! The objective is the mean cross-entropy over the taught views plus `½ λ ‖W‖²` (biases not
//! penalised). A view taught several times counts as often as it was taught, but is stored once with
//! its count, so repeated passes cost no extra work. Every `finish` refits, starting from the last
//! fit's weights (new classes from zero), and stops when the gradient's largest component falls
//! below `tolerance`.

use super::kernels::{affine, axpy, dot, wide};
use super::{check, OnlineClassifier};
use lore_learner::{Label, SoinnError};
use std::collections::hash_map::DefaultHasher;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::hash::{Hash, Hasher};

pub struct LogisticRegression {
    dim: usize,
    /// Penalty on the weights, per sample (`½ λ ‖W‖²` added to the mean loss).
    pub l2: f32,
    /// Most L-BFGS iterations of one fit.
    pub max_iterations: usize,
    /// A fit ends once no gradient component exceeds this.
    pub tolerance: f64,
    /// Correction pairs L-BFGS keeps.
    pub memory: usize,
    /// Distinct taught (view, class) pairs, row-major, with how often each was taught.
    xs: Vec<f32>,
    ys: Vec<usize>,
    counts: Vec<f32>,
    /// Rows by a hash of their bits and class, to count repeats.
    seen: HashMap<u64, Vec<usize>>,
    classes: BTreeMap<String, usize>,
    names: Vec<String>,
    /// Row per class: `dim` weights then the bias.
    weights: Vec<f32>,
    /// Iterations and final objective of the last fit.
    pub last_fit: Option<FitStats>,
}

/// How a fit ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitStats {
    pub iterations: usize,
    pub evaluations: usize,
    pub objective: f64,
    /// Largest gradient component at the end.
    pub gradient: f64,
}

impl LogisticRegression {
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            l2: 1e-4,
            max_iterations: 500,
            tolerance: 1e-4,
            memory: 10,
            xs: Vec::new(),
            ys: Vec::new(),
            counts: Vec::new(),
            seen: HashMap::new(),
            classes: BTreeMap::new(),
            names: Vec::new(),
            weights: Vec::new(),
            last_fit: None,
        }
    }

    /// Objective at `w` (row per class, `dim` weights then the bias), its gradient into `grad`.
    fn objective(&self, w: &[f32], grad: &mut [f32]) -> f64 {
        let (d, k) = (self.dim, self.names.len());
        let stride = d + 1;
        grad.iter_mut().for_each(|g| *g = 0.0);
        let total: f64 = self.counts.iter().map(|&c| f64::from(c)).sum();
        let mut loss = wide(|| {
            let mut z = vec![0.0f32; k];
            let mut loss = 0.0f64;
            for ((x, &y), &count) in self.xs.chunks_exact(d).zip(&self.ys).zip(&self.counts) {
                for (zc, row) in z.iter_mut().zip(w.chunks_exact(stride)) {
                    *zc = dot(&row[..d], x) + row[d];
                }
                let m = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let zy = z[y];
                let mut s = 0.0f32;
                for v in z.iter_mut() {
                    *v = (*v - m).exp();
                    s += *v;
                }
                loss += f64::from(count) * (f64::from(m) + f64::from(s).ln() - f64::from(zy));
                for (c, (&zc, row)) in z.iter().zip(grad.chunks_exact_mut(stride)).enumerate() {
                    let e = count * (zc / s - if c == y { 1.0 } else { 0.0 });
                    axpy(e, x, &mut row[..d]);
                    row[d] += e;
                }
            }
            loss
        }) / total;
        let inv = (1.0 / total) as f32;
        for (grow, wrow) in grad.chunks_exact_mut(stride).zip(w.chunks_exact(stride)) {
            for (j, (g, &wj)) in grow.iter_mut().zip(wrow).enumerate() {
                *g *= inv;
                if j < d {
                    *g += self.l2 * wj;
                    loss += 0.5 * f64::from(self.l2) * f64::from(wj) * f64::from(wj);
                }
            }
        }
        loss
    }

    /// Minimises the objective from `w` by L-BFGS with a backtracking (Armijo) line search.
    fn fit(&self, w: &mut [f32]) -> FitStats {
        let n = w.len();
        let mut g32 = vec![0.0f32; n];
        let mut f = self.objective(w, &mut g32);
        let mut evaluations = 1;
        let to64 = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<f64>>();
        let mut g = to64(&g32);
        let max_abs = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let dot64 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let mut pairs: VecDeque<(Vec<f64>, Vec<f64>, f64)> = VecDeque::new();
        let mut trial = vec![0.0f32; n];
        let mut iterations = 0;
        while iterations < self.max_iterations && max_abs(&g) > self.tolerance {
            iterations += 1;
            // Two-loop recursion: the direction −H g.
            let mut q = g.clone();
            let mut alphas = Vec::with_capacity(pairs.len());
            for (s, y, rho) in pairs.iter().rev() {
                let a = rho * dot64(s, &q);
                q.iter_mut().zip(y).for_each(|(qi, yi)| *qi -= a * yi);
                alphas.push(a);
            }
            let gamma = pairs
                .back()
                .map_or(1.0 / dot64(&g, &g).sqrt(), |(s, y, _)| {
                    dot64(s, y) / dot64(y, y)
                });
            q.iter_mut().for_each(|qi| *qi *= gamma);
            for ((s, y, rho), a) in pairs.iter().zip(alphas.iter().rev()) {
                let b = rho * dot64(y, &q);
                q.iter_mut().zip(s).for_each(|(qi, si)| *qi += (a - b) * si);
            }
            let mut slope = -dot64(&g, &q);
            if slope >= 0.0 {
                // Not a descent direction (rounding): restart from steepest descent.
                pairs.clear();
                let scale = 1.0 / dot64(&g, &g).sqrt();
                q.iter_mut().zip(&g).for_each(|(qi, gi)| *qi = gi * scale);
                slope = -dot64(&g, &q);
            }
            let mut step = 1.0f64;
            let mut accepted = None;
            for _ in 0..40 {
                trial
                    .iter_mut()
                    .zip(w.iter())
                    .zip(&q)
                    .for_each(|((t, &wi), qi)| *t = (f64::from(wi) - step * qi) as f32);
                let ft = self.objective(&trial, &mut g32);
                evaluations += 1;
                if ft <= f + 1e-4 * step * slope {
                    accepted = Some(ft);
                    break;
                }
                step *= 0.5;
            }
            let Some(ft) = accepted else { break };
            let g_new = to64(&g32);
            let s: Vec<f64> = trial
                .iter()
                .zip(w.iter())
                .map(|(&t, &wi)| f64::from(t) - f64::from(wi))
                .collect();
            let y: Vec<f64> = g_new.iter().zip(&g).map(|(a, b)| a - b).collect();
            let sy = dot64(&s, &y);
            if sy > 1e-12 * dot64(&y, &y) {
                if pairs.len() == self.memory {
                    pairs.pop_front();
                }
                pairs.push_back((s, y, 1.0 / sy));
            }
            w.copy_from_slice(&trial);
            g = g_new;
            f = ft;
        }
        FitStats {
            iterations,
            evaluations,
            objective: f,
            gradient: max_abs(&g),
        }
    }
}

impl OnlineClassifier for LogisticRegression {
    fn name(&self) -> String {
        "logistic-regression".into()
    }

    fn learn(&mut self, x: &[f32], label: &Label) -> Result<(), SoinnError> {
        check(x, self.dim)?;
        let next = self.classes.len();
        let c = *self.classes.entry(label.category.clone()).or_insert(next);
        if c == self.names.len() {
            self.names.push(label.category.clone());
        }
        let mut h = DefaultHasher::new();
        c.hash(&mut h);
        x.iter().for_each(|v| v.to_bits().hash(&mut h));
        let d = self.dim;
        let same = self.seen.entry(h.finish()).or_default();
        let xs = &self.xs;
        if let Some(&r) = same
            .iter()
            .find(|&&r| self.ys[r] == c && &xs[r * d..(r + 1) * d] == x)
        {
            self.counts[r] += 1.0;
        } else {
            same.push(self.ys.len());
            self.xs.extend_from_slice(x);
            self.ys.push(c);
            self.counts.push(1.0);
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SoinnError> {
        if self.ys.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        let mut w = std::mem::take(&mut self.weights);
        w.resize(self.names.len() * (self.dim + 1), 0.0);
        self.last_fit = Some(self.fit(&mut w));
        self.weights = w;
        Ok(())
    }

    fn predict(&self, x: &[f32]) -> Result<String, SoinnError> {
        check(x, self.dim)?;
        if self.weights.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        let mut z = vec![0.0f32; self.names.len()];
        affine(&self.weights, self.dim + 1, x, &mut z);
        z.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(c, _)| self.names[c].clone())
            .ok_or(SoinnError::EmptyNetwork)
    }

    fn stored_vectors(&self) -> usize {
        self.names.len()
    }

    fn memory_bytes(&self) -> usize {
        self.weights.len() * 4
    }
}
