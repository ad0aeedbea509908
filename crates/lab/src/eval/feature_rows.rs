//! The held-out-instance protocol on a plain feature file (rows of float32 with a JSON list of their labels),
//! for learners compared outside the dataset scanner: per run, one random instance per category is held out
//! for testing; the remaining instances are taught one at a time in random order, with the views of each
//! instance shuffled ([`super::split`]).

use super::split::{teaching_order, InstanceGroups};
use crate::baselines::OnlineClassifier;
use lore_learner::{Label, SoinnError};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One row of the feature file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureRow {
    pub category: String,
    pub instance: String,
    #[serde(default)]
    pub file: String,
}

#[derive(Debug, thiserror::Error)]
pub enum FeatureRowsError {
    #[error("{rows} metadata rows but {values} feature values for dimension {dim}")]
    Shape {
        rows: usize,
        values: usize,
        dim: usize,
    },
    #[error("category {0} has fewer than two instances")]
    TooFewInstances(String),
    #[error(transparent)]
    Learner(#[from] SoinnError),
}

/// Row indices of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// Training rows in teaching order.
    pub train: Vec<usize>,
    pub test: Vec<usize>,
}

pub fn split(rows: &[FeatureRow], seed: u64) -> Result<Split, FeatureRowsError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let groups = InstanceGroups::new(
        rows.iter()
            .enumerate()
            .map(|(i, r)| (i, r.category.as_str(), r.instance.as_str())),
    );
    let mut test = Vec::new();
    let mut taught = Vec::new();
    for drawn in groups.draw(1, &mut rng) {
        if drawn.all.len() < 2 {
            return Err(FeatureRowsError::TooFewInstances(
                drawn.category.to_string(),
            ));
        }
        test.extend(drawn.drawn[0].1);
        taught.extend(drawn.rows_except(1));
    }
    let train = teaching_order(taught, 1, &mut rng);
    Ok(Split { train, test })
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub seed: u64,
    pub accuracy: f64,
    pub stored_vectors: usize,
    pub train_views: usize,
    pub memory_bytes: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProtocolSummary {
    pub name: String,
    pub runs: Vec<RunResult>,
    /// Mean accuracy over runs.
    pub mean: f64,
    /// Sample standard deviation of the accuracy over runs.
    pub std: f64,
    /// Mean of stored vectors / training views.
    pub stored_fraction: f64,
}

/// Runs the protocol for `seeds`, building a fresh learner per run.
pub fn evaluate(
    features: &[f32],
    meta: &[FeatureRow],
    dim: usize,
    seeds: std::ops::Range<u64>,
    make: &dyn Fn() -> Result<Box<dyn OnlineClassifier>, SoinnError>,
) -> Result<ProtocolSummary, FeatureRowsError> {
    if dim == 0 || features.len() != meta.len() * dim {
        return Err(FeatureRowsError::Shape {
            rows: meta.len(),
            values: features.len(),
            dim,
        });
    }
    let row = |i: usize| &features[i * dim..(i + 1) * dim];
    let mut runs = Vec::new();
    let mut name = String::new();
    for seed in seeds {
        let sp = split(meta, seed)?;
        let mut learner = make()?;
        name = learner.name();
        for &i in &sp.train {
            let label = Label::instance(meta[i].category.clone(), meta[i].instance.clone());
            learner.learn(row(i), &label)?;
        }
        learner.finish()?;
        let mut correct = 0usize;
        for &i in &sp.test {
            if learner.predict(row(i))? == meta[i].category {
                correct += 1;
            }
        }
        runs.push(RunResult {
            seed,
            accuracy: correct as f64 / sp.test.len().max(1) as f64,
            stored_vectors: learner.stored_vectors(),
            train_views: sp.train.len(),
            memory_bytes: learner.memory_bytes(),
        });
    }
    let n = runs.len().max(1) as f64;
    let mean = runs.iter().map(|r| r.accuracy).sum::<f64>() / n;
    let var = if runs.len() > 1 {
        runs.iter()
            .map(|r| (r.accuracy - mean).powi(2))
            .sum::<f64>()
            / (n - 1.0)
    } else {
        0.0
    };
    let stored_fraction = runs
        .iter()
        .map(|r| r.stored_vectors as f64 / r.train_views.max(1) as f64)
        .sum::<f64>()
        / n;
    Ok(ProtocolSummary {
        name,
        runs,
        mean,
        std: var.sqrt(),
        stored_fraction,
    })
}

/// Reads a row-major float32 feature file and its JSON row metadata.
pub fn load_feature_cache(
    features: &std::path::Path,
    meta: &std::path::Path,
) -> Result<(Vec<f32>, Vec<FeatureRow>), std::io::Error> {
    let bytes = std::fs::read(features)?;
    let rows: Vec<FeatureRow> = serde_json::from_slice(&std::fs::read(meta)?)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))?;
    if bytes.len() % 4 != 0 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "feature file length is not a multiple of 4",
        ));
    }
    let feats = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok((feats, rows))
}
