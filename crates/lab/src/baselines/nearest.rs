//! Nearest class mean and 1-NN over every training view.

use super::kernels::{dot, nearest};
use super::{check, OnlineClassifier};
use lore_learner::{Label, SoinnError};
use std::collections::BTreeMap;

/// Running mean per category; predicts the nearest mean (Euclidean).
pub struct NearestClassMean {
    dim: usize,
    means: BTreeMap<String, (Vec<f64>, u64)>,
}

impl NearestClassMean {
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            means: BTreeMap::new(),
        }
    }
}

impl OnlineClassifier for NearestClassMean {
    fn name(&self) -> String {
        "nearest-class-mean".into()
    }

    fn learn(&mut self, x: &[f32], label: &Label) -> Result<(), SoinnError> {
        check(x, self.dim)?;
        let (m, n) = self
            .means
            .entry(label.category.clone())
            .or_insert_with(|| (vec![0.0; x.len()], 0));
        let nf = *n as f64;
        for (mi, &xi) in m.iter_mut().zip(x) {
            *mi = (*mi * nf + f64::from(xi)) / (nf + 1.0);
        }
        *n += 1;
        Ok(())
    }

    fn predict(&self, x: &[f32]) -> Result<String, SoinnError> {
        check(x, self.dim)?;
        self.means
            .iter()
            .map(|(c, (m, _))| {
                let d: f64 = m
                    .iter()
                    .zip(x)
                    .map(|(a, &b)| (a - f64::from(b)).powi(2))
                    .sum();
                (d, c)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, c)| c.clone())
            .ok_or(SoinnError::EmptyNetwork)
    }

    fn stored_vectors(&self) -> usize {
        self.means.len()
    }

    fn memory_bytes(&self) -> usize {
        self.means.len() * self.dim * 8
    }
}

/// Keeps every training view (one contiguous row-major matrix, with each row's squared norm);
/// predicts the category of the nearest one.
pub struct NearestNeighbour {
    dim: usize,
    rows: Vec<f32>,
    norms: Vec<f32>,
    labels: Vec<String>,
}

impl NearestNeighbour {
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            rows: Vec::new(),
            norms: Vec::new(),
            labels: Vec::new(),
        }
    }
}

impl OnlineClassifier for NearestNeighbour {
    fn name(&self) -> String {
        "1-nn".into()
    }

    fn learn(&mut self, x: &[f32], label: &Label) -> Result<(), SoinnError> {
        check(x, self.dim)?;
        self.rows.extend_from_slice(x);
        self.norms.push(dot(x, x));
        self.labels.push(label.category.clone());
        Ok(())
    }

    fn predict(&self, x: &[f32]) -> Result<String, SoinnError> {
        check(x, self.dim)?;
        nearest(&self.rows, &self.norms, x)
            .map(|i| self.labels[i].clone())
            .ok_or(SoinnError::EmptyNetwork)
    }

    fn stored_vectors(&self) -> usize {
        self.labels.len()
    }

    fn memory_bytes(&self) -> usize {
        self.rows.len() * 4
    }
}
