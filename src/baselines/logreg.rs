//! Offline multinomial logistic regression with L2 penalty, fitted by
//! full-batch gradient descent with Nesterov momentum once the stream ends.

use super::{check, Learner};
use crate::soinn::{Label, SoinnError};
use std::collections::BTreeMap;

pub struct LogisticRegression {
    dim: usize,
    /// Penalty on the weights, per sample (`½ λ ‖W‖²` added to the mean loss).
    pub l2: f32,
    pub epochs: usize,
    pub learning_rate: f32,
    xs: Vec<f32>,
    ys: Vec<usize>,
    classes: BTreeMap<String, usize>,
    names: Vec<String>,
    /// Row per class: `dim` weights then the bias.
    weights: Vec<f32>,
}

impl LogisticRegression {
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            l2: 1e-4,
            epochs: 300,
            learning_rate: 2.0,
            xs: Vec::new(),
            ys: Vec::new(),
            classes: BTreeMap::new(),
            names: Vec::new(),
            weights: Vec::new(),
        }
    }

    fn logits(&self, w: &[f32], x: &[f32], out: &mut [f32]) {
        let d = self.dim;
        for (c, o) in out.iter_mut().enumerate() {
            let row = &w[c * (d + 1)..(c + 1) * (d + 1)];
            *o = row[..d].iter().zip(x).map(|(a, b)| a * b).sum::<f32>() + row[d];
        }
    }

    /// Gradient of the mean cross-entropy plus penalty at `w`.
    fn gradient(&self, w: &[f32], grad: &mut [f32]) {
        let (d, k, n) = (self.dim, self.names.len(), self.ys.len());
        grad.iter_mut().for_each(|g| *g = 0.0);
        let mut z = vec![0.0f32; k];
        for (x, &y) in self.xs.chunks_exact(d).zip(&self.ys) {
            self.logits(w, x, &mut z);
            let m = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut s = 0.0;
            for v in z.iter_mut() {
                *v = (*v - m).exp();
                s += *v;
            }
            for (c, &zc) in z.iter().enumerate() {
                let e = zc / s - if c == y { 1.0 } else { 0.0 };
                let row = &mut grad[c * (d + 1)..(c + 1) * (d + 1)];
                for (g, &xi) in row[..d].iter_mut().zip(x) {
                    *g += e * xi;
                }
                row[d] += e;
            }
        }
        let inv = 1.0 / n as f32;
        for c in 0..k {
            let row = c * (d + 1);
            for j in 0..=d {
                grad[row + j] *= inv;
                if j < d {
                    grad[row + j] += self.l2 * w[row + j];
                }
            }
        }
    }
}

impl Learner for LogisticRegression {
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
        self.xs.extend_from_slice(x);
        self.ys.push(c);
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SoinnError> {
        if self.ys.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        let size = self.names.len() * (self.dim + 1);
        let mut w = vec![0.0f32; size];
        let mut v = vec![0.0f32; size];
        let mut g = vec![0.0f32; size];
        let mu = 0.9f32;
        for _ in 0..self.epochs {
            let look: Vec<f32> = w.iter().zip(&v).map(|(a, b)| a + mu * b).collect();
            self.gradient(&look, &mut g);
            for ((wi, vi), gi) in w.iter_mut().zip(v.iter_mut()).zip(&g) {
                *vi = mu * *vi - self.learning_rate * gi;
                *wi += *vi;
            }
        }
        self.weights = w;
        Ok(())
    }

    fn predict(&self, x: &[f32]) -> Result<String, SoinnError> {
        check(x, self.dim)?;
        if self.weights.is_empty() {
            return Err(SoinnError::EmptyNetwork);
        }
        let mut z = vec![0.0f32; self.names.len()];
        self.logits(&self.weights, x, &mut z);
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
