//! Operator-facing counters: classifications served and corrections received, per category.

use std::collections::BTreeMap;

use super::Store;
use crate::error::Result;

pub const COUNTERS_TREE: &str = "counters";
const CLASSIFICATIONS: &str = "classifications";
const CORRECTIONS: &str = "corrections";
pub const PREFIX_CORRECTED: &str = "corrected_to/";
pub const PREFIX_MISTAKEN: &str = "mistaken_for/";
pub const CORRECTIONS_KEY: &str = CORRECTIONS;
pub const UNKNOWNS_LABELLED: &str = "unknowns_labelled";
pub const UNKNOWNS_DISMISSED: &str = "unknowns_dismissed";
pub const UNKNOWNS_EVICTED: &str = "unknowns_evicted";
/// Committed batches that changed the network (see `LearnerStore::knowledge_generation`).
pub const KNOWLEDGE_GENERATION: &str = "knowledge_generation";

#[derive(Clone)]
pub struct ServiceCounters {
    tree: sled::Tree,
    store: Store,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct CounterReport {
    pub classifications: u64,
    pub corrections: u64,
    /// Corrections whose right answer was this category (it was missed).
    pub corrected_to: BTreeMap<String, u64>,
    /// Corrections where the robot had answered this category (a false positive).
    pub mistaken_for: BTreeMap<String, u64>,
    /// Queued unknowns a tutor labelled (each also counts as a correction of an unknown answer).
    pub unknowns_labelled: u64,
    pub unknowns_dismissed: u64,
    /// Queued unknowns dropped, oldest first, because the queue was full.
    pub unknowns_evicted: u64,
}

fn bump(tree: &sled::Tree, key: &str) -> Result<()> {
    tree.update_and_fetch(key.as_bytes(), |old| {
        let n = old
            .and_then(|b| <[u8; 8]>::try_from(b).ok())
            .map_or(0, u64::from_be_bytes);
        Some((n + 1).to_be_bytes().to_vec())
    })?;
    Ok(())
}

/// The same increment inside a transaction that also writes other trees.
pub fn bump_in(
    tree: &sled::transaction::TransactionalTree,
    key: &str,
    by: u64,
) -> Result<(), sled::transaction::UnabortableTransactionError> {
    let n = tree.get(key.as_bytes())?.map_or(0, |v| read(&v));
    tree.insert(key.as_bytes(), &(n + by).to_be_bytes())?;
    Ok(())
}

fn read(value: &[u8]) -> u64 {
    <[u8; 8]>::try_from(value).map_or(0, u64::from_be_bytes)
}

impl ServiceCounters {
    pub fn open(store: &Store) -> Result<Self> {
        Ok(Self {
            tree: store.tree(COUNTERS_TREE)?,
            store: store.clone(),
        })
    }

    /// Best effort: a classification count lost in a crash is not a lost acknowledged write.
    pub fn add_classification(&self) {
        if let Err(e) = bump(&self.tree, CLASSIFICATIONS) {
            tracing::warn!(error = %e, "cannot count a classification");
        }
    }

    pub fn add_correction(&self, right: &str, predicted: Option<&str>) -> Result<()> {
        bump(&self.tree, CORRECTIONS)?;
        bump(&self.tree, &format!("{PREFIX_CORRECTED}{right}"))?;
        if let Some(predicted) = predicted.filter(|p| !p.is_empty()) {
            bump(&self.tree, &format!("{PREFIX_MISTAKEN}{predicted}"))?;
        }
        self.store.flush()
    }

    pub fn report(&self) -> Result<CounterReport> {
        let mut report = CounterReport::default();
        for entry in self.tree.iter() {
            let (key, value) = entry?;
            let key = String::from_utf8_lossy(&key);
            let n = read(&value);
            if key == CLASSIFICATIONS {
                report.classifications = n;
            } else if key == CORRECTIONS {
                report.corrections = n;
            } else if key == UNKNOWNS_LABELLED {
                report.unknowns_labelled = n;
            } else if key == UNKNOWNS_DISMISSED {
                report.unknowns_dismissed = n;
            } else if key == UNKNOWNS_EVICTED {
                report.unknowns_evicted = n;
            } else if let Some(c) = key.strip_prefix(PREFIX_CORRECTED) {
                report.corrected_to.insert(c.to_string(), n);
            } else if let Some(c) = key.strip_prefix(PREFIX_MISTAKEN) {
                report.mistaken_for.insert(c.to_string(), n);
            }
        }
        Ok(report)
    }
}
