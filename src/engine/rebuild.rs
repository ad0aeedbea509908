//! `lore rebuild`: re-extracts every stored view with the configured feature model and rebuilds the network from
//! them, in the order they were learned. This is what keeping representative views is for: a new model (or a new
//! fusion rule) costs a rebuild, not a re-teaching.

use super::learner::{LearnItem, Learner};
use super::perceive::{CropInput, Perceiver};
use super::{fusion_name, limits, start_features};
use crate::config::Config;
use crate::error::{Error, Result};
use crate::store::learner::LearnerStore;
use crate::store::views::{StoredView, ViewSource};
use crate::store::Store;
use lore_features::fused_dim;

#[derive(Debug, Clone, serde::Serialize)]
pub struct RebuildReport {
    pub previous_model: Option<String>,
    pub model: String,
    pub views: usize,
    /// Augmented copies regenerated from views kept by augmented teaching sessions (learned, not stored).
    pub augmented: usize,
    pub nodes: usize,
}

pub fn rebuild(config: &Config) -> Result<RebuildReport> {
    let store = Store::open(&config.data_dir)?;
    let previous_model = store.model_id()?;
    let features = start_features(config)?;
    let manifest = features.manifest().clone();
    let model = format!("{}/{}", manifest.id, fusion_name(config.fusion));
    let perceiver = Perceiver::new(features.clone(), config.fusion, config.seed, limits(config))?;
    let learner_store = LearnerStore::open(&store)?;

    // Extract everything first: if any view fails, the old network is still intact.
    let metas = learner_store.view_metas()?;
    let mut views: Vec<(u64, StoredView)> = Vec::with_capacity(metas.len());
    // Augmented copies of a view are not stored; they are regenerated from it with the seed it records.
    let mut copies: Vec<Vec<Vec<f32>>> = Vec::with_capacity(metas.len());
    for (id, _) in &metas {
        let mut view = learner_store
            .view(*id)?
            .ok_or_else(|| Error::Storage(format!("view {id} has metadata but no record")))?;
        let crop = CropInput {
            rgb: view.rgb.to_input(),
            depth: view.depth.as_ref().map(|d| d.to_input()),
            mask: view.mask.as_ref().map(|m| m.to_input()),
        };
        view.features = perceiver.perceive_blocking(&crop)?.vector;
        copies.push(match &view.source {
            ViewSource::TeachAugmented { augment, seed, .. } => {
                perceiver.perceive_augmented_blocking(&crop, augment, *seed)?
            }
            _ => Vec::new(),
        });
        view.model_id = model.clone();
        views.push((*id, view));
        if views.len() % 100 == 0 {
            tracing::info!(
                done = views.len(),
                total = metas.len(),
                "re-extracting views"
            );
        }
    }
    features.shutdown();

    learner_store.reset()?;
    learner_store.replace_views(&views)?;
    store.rebind_model(&model)?;
    let learner = Learner::open(
        learner_store,
        fused_dim(manifest.feature_dim, config.fusion),
        config.soinn_config()?,
        config.checkpoint_every,
        None,
    )?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .build()
        .map_err(|e| Error::Internal(format!("cannot start a runtime: {e}")))?;
    let items: Vec<LearnItem> = views
        .iter()
        .zip(&copies)
        .flat_map(|((_, view), copies)| {
            std::iter::once(&view.features)
                .chain(copies)
                .map(|vector| LearnItem {
                    vector: vector.clone(),
                    label: view.label.clone(),
                    view: None,
                })
        })
        .collect();
    let mut items = items.into_iter().peekable();
    while items.peek().is_some() {
        runtime.block_on(learner.learn(items.by_ref().take(64).collect()))?;
    }
    let nodes = learner.read().node_count();
    learner.shutdown();
    Ok(RebuildReport {
        previous_model,
        model,
        views: views.len(),
        augmented: copies.iter().map(Vec::len).sum(),
        nodes,
    })
}
