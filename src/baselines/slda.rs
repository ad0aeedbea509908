//! Streaming LDA (Hayes & Kanan 2020): running class means, one streaming
//! shared covariance, prediction by the class linear scores of
//! `P = (Σ + shrinkage·I)⁻¹`.

use super::{check, Learner};
use crate::soinn::metric::{cholesky_solve, WhitenConfig, WhitenState};
use crate::soinn::{Label, SoinnError};
use std::cell::RefCell;

struct Scores {
    /// Per category: name, `P μ`, `−½ μᵀ P μ`.
    classes: Vec<(String, Vec<f64>, f64)>,
}

pub struct StreamingLda {
    dim: usize,
    cfg: WhitenConfig,
    stats: WhitenState,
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
            cfg,
            cache: RefCell::new(None),
        }
    }

    fn scores(&self) -> Result<Scores, SoinnError> {
        let mut st = self.stats.clone();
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

impl Learner for StreamingLda {
    fn name(&self) -> String {
        "streaming-lda".into()
    }

    fn learn(&mut self, x: &[f32], label: &Label) -> Result<(), SoinnError> {
        check(x, self.dim)?;
        self.stats.observe(x, &label.category);
        self.cache.replace(None);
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
