//! Reference learners on the same features as the SOINN, behind one
//! [`OnlineClassifier`] interface so that an evaluator can run all of them through
//! the same protocol.

mod kernels;
pub mod logreg;
pub mod nearest;
pub mod slda;

pub use logreg::LogisticRegression;
pub use nearest::{NearestClassMean, NearestNeighbour};
pub use slda::StreamingLda;

use lore_learner::{Label, Soinn, SoinnConfig, SoinnError};

/// A classifier taught one labelled vector at a time, answering categories.
pub trait OnlineClassifier {
    fn name(&self) -> String;
    fn learn(&mut self, x: &[f32], label: &Label) -> Result<(), SoinnError>;
    /// Called once after the training stream; offline learners fit here.
    fn finish(&mut self) -> Result<(), SoinnError> {
        Ok(())
    }
    /// Predicted category.
    fn predict(&self, x: &[f32]) -> Result<String, SoinnError>;
    /// Vectors kept in memory (prototypes, means or training views).
    fn stored_vectors(&self) -> usize;
    /// Approximate model memory in bytes.
    fn memory_bytes(&self) -> usize;
    /// For learners that score by distance: the distance of `x` to each class's nearest stored
    /// vector, by class (category, or `category/instance` when taught instances). `None` for the
    /// others.
    fn class_distances(&self, _x: &[f32]) -> Option<Result<Vec<(String, f32)>, SoinnError>> {
        None
    }
}

pub(crate) fn check(x: &[f32], dim: usize) -> Result<(), SoinnError> {
    if x.len() != dim {
        return Err(SoinnError::DimensionMismatch {
            expected: dim,
            got: x.len(),
        });
    }
    match x.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(SoinnError::NonFinite { index }),
        None => Ok(()),
    }
}

/// Which label level the SOINN is taught.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LabelLevel {
    Category,
    Instance,
}

/// The SOINN behind the [`OnlineClassifier`] interface.
pub struct SoinnLearner {
    pub net: Soinn,
    pub level: LabelLevel,
    pub k: usize,
}

impl SoinnLearner {
    pub fn new(
        dim: usize,
        config: SoinnConfig,
        level: LabelLevel,
        k: usize,
    ) -> Result<Self, SoinnError> {
        Ok(Self {
            net: Soinn::new(dim, config)?,
            level,
            k,
        })
    }
}

impl OnlineClassifier for SoinnLearner {
    fn name(&self) -> String {
        format!(
            "lb-soinn/{:?}/{:?}/k{}",
            self.net.config().metric,
            self.level,
            self.k
        )
    }

    fn learn(&mut self, x: &[f32], label: &Label) -> Result<(), SoinnError> {
        let l = match self.level {
            LabelLevel::Instance => label.clone(),
            LabelLevel::Category => Label::category(label.category.clone()),
        };
        self.net.learn(x, &l).map(|_| ())
    }

    /// Brings the whitening up to date with all statistics seen, as streaming
    /// LDA's prediction does (the learning schedule refreshes only at growing
    /// counts).
    fn finish(&mut self) -> Result<(), SoinnError> {
        self.net.refresh_metric();
        Ok(())
    }

    fn predict(&self, x: &[f32]) -> Result<String, SoinnError> {
        self.net.classify(x, self.k).map(|p| p.category)
    }

    fn stored_vectors(&self) -> usize {
        self.net.node_count()
    }

    fn memory_bytes(&self) -> usize {
        // Raw weight plus metric row per node, and the covariance statistics.
        let d = self.net.dim();
        let nodes = self.net.node_count() * 2 * d * 4;
        let metric = self.net.metric_state().map_or(0, |m| {
            (m.sigma.len() + m.factor.as_ref().map_or(0, Vec::len) + m.means.len() * d) * 8
        });
        nodes + metric
    }

    fn class_distances(&self, x: &[f32]) -> Option<Result<Vec<(String, f32)>, SoinnError>> {
        Some(self.net.class_distances(x).map(|d| {
            d.into_iter()
                .map(|(l, d)| match (self.level, l.instance) {
                    (LabelLevel::Instance, Some(i)) => (format!("{}/{i}", l.category), d),
                    _ => (l.category, d),
                })
                .collect()
        }))
    }
}
