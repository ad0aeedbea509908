//! The "ask the tutor" loop: crops the learner called unknown wait in a bounded, persistent queue
//! (`store::unknowns`) until a tutor labels one (learned through the single writer, like a correction) or
//! dismisses it.
//!
//! What is queued: every crop `classify` calls unknown, and, for an observation session that ends unsure
//! (closed or expired without the stopping rule saying done, or with a fused answer of unknown), its single
//! most informative view, so a session never queues more than one entry and its views are not queued one by
//! one as well. The same crop posted twice is one entry whose `seen` count goes up.

use serde::Serialize;

use super::answer::LearnResult;
use super::learner::{validate_label, LearnItem};
use super::perceive::CropInput;
use super::Engine;
use crate::error::{Error, Result};
use crate::store::counters::{CORRECTIONS_KEY, PREFIX_CORRECTED, UNKNOWNS_LABELLED};
use crate::store::evidence::EvidenceSource;
use crate::store::learner::Alongside;
use crate::store::unknowns::{
    not_found, Queued, StoredPrediction, UnknownCrop, UnknownMeta, UnknownSource, UnknownStore,
};
use crate::store::views::{StoredView, ViewSource};
use lore_learner::Label;

pub const DEFAULT_PAGE: usize = 50;
pub const MAX_PAGE: usize = 500;

#[derive(Debug, Clone, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SourceInfo {
    Classify,
    Observation { session: String, view: u32 },
}

#[derive(Debug, Clone, Serialize)]
pub struct ScoreInfo {
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    pub confidence: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PredictionInfo {
    /// Empty when the learner knew nothing yet.
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    pub confidence: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub novelty: Option<f64>,
    pub top_k: Vec<ScoreInfo>,
}

#[derive(Debug, Clone, Serialize)]
pub struct UnknownSummary {
    pub id: u64,
    pub created_at: u64,
    pub last_seen: u64,
    pub seen: u32,
    pub source: SourceInfo,
    pub prediction: PredictionInfo,
    pub model_id: String,
    pub bytes: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct UnknownPage {
    pub unknowns: Vec<UnknownSummary>,
    /// Entries queued in all.
    pub total: u64,
    pub capacity: u64,
    /// Pass as `before` for the next (older) page; absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_cursor: Option<u64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LabelledUnknown {
    pub id: u64,
    pub label: Label,
    pub learned: LearnResult,
}

pub fn summary(id: u64, m: UnknownMeta) -> UnknownSummary {
    UnknownSummary {
        id,
        created_at: m.created_at,
        last_seen: m.last_seen,
        seen: m.seen,
        source: match m.source {
            UnknownSource::Classify => SourceInfo::Classify,
            UnknownSource::Observation { session, view } => {
                SourceInfo::Observation { session, view }
            }
        },
        prediction: PredictionInfo {
            category: m.prediction.category,
            instance: m.prediction.instance,
            confidence: m.prediction.confidence,
            novelty: m.prediction.novelty,
            top_k: m
                .prediction
                .top_k
                .into_iter()
                .map(|s| ScoreInfo {
                    category: s.category,
                    instance: s.instance,
                    confidence: s.confidence,
                })
                .collect(),
        },
        model_id: m.model_id,
        bytes: m.bytes,
    }
}

/// A crop waiting to be queued, with everything its entry records.
#[derive(Debug, Clone)]
pub struct Pending {
    pub crop: CropInput,
    pub vector: Vec<f32>,
    pub prediction: StoredPrediction,
    pub source: UnknownSource,
    pub model_id: String,
}

/// Where unknown crops go.
#[derive(Clone)]
pub enum UnknownSink {
    /// This server's queue.
    Local(UnknownStore),
    /// A fleet replica's: the writer's queue, where the tutor is.
    Writer(std::sync::Arc<crate::fleet::Member>),
}

/// Queues `pending` unless the queue is disabled; failures are logged, never passed on, because the answer
/// that found the crop unknown is still right. A crop sent to a writer's queue has no id here.
pub fn enqueue(sink: &UnknownSink, capacity: usize, pending: Pending) -> Option<Queued> {
    if capacity == 0 {
        return None;
    }
    let (rgb, depth, mask) = pending.crop.stored();
    let now = crate::store::unix_seconds();
    let meta = UnknownMeta {
        created_at: now,
        last_seen: now,
        seen: 1,
        source: pending.source,
        prediction: pending.prediction,
        model_id: pending.model_id,
        digest: [0; 32],
        bytes: 0,
    };
    let crop = UnknownCrop {
        rgb,
        depth,
        mask,
        features: pending.vector,
    };
    let queue = match sink {
        UnknownSink::Local(queue) => queue,
        UnknownSink::Writer(member) => {
            crate::fleet::unknowns::forward(member, meta, crop);
            return None;
        }
    };
    match queue.push(meta, crop, capacity) {
        Ok(queued) => {
            let metrics = crate::telemetry::metrics();
            metrics.add_unknown_evictions(queued.evicted as u64);
            metrics.set_unknowns_queued(queue.len() as i64);
            Some(queued)
        }
        Err(e) => {
            tracing::warn!(error = %e, "cannot queue an unknown crop");
            None
        }
    }
}

impl Engine {
    pub fn unknowns(&self) -> &UnknownStore {
        self.learner().store().unknowns()
    }

    /// Where this server's unknowns go: its own queue, or a replica's writer's.
    pub fn unknown_sink(&self) -> UnknownSink {
        match self.fleet() {
            Some(member) if member.is_replica() => UnknownSink::Writer(member.clone()),
            _ => UnknownSink::Local(self.unknowns().clone()),
        }
    }

    pub fn queue_unknown(&self, pending: Pending) -> Option<Queued> {
        enqueue(
            &self.unknown_sink(),
            self.config().unknown_capacity,
            pending,
        )
    }

    pub fn list_unknowns(&self, limit: Option<usize>, before: Option<u64>) -> Result<UnknownPage> {
        let limit = limit.unwrap_or(DEFAULT_PAGE);
        if limit == 0 || limit > MAX_PAGE {
            return Err(Error::InvalidRequest(format!(
                "limit must lie in 1..={MAX_PAGE}, got {limit}"
            )));
        }
        let queue = self.unknowns();
        // One more than asked tells whether an older page exists.
        let mut entries = queue.list(limit + 1, before)?;
        let more = entries.len() > limit;
        entries.truncate(limit);
        let next_cursor = more.then(|| entries.last().map(|(id, _)| *id)).flatten();
        Ok(UnknownPage {
            unknowns: entries.into_iter().map(|(id, m)| summary(id, m)).collect(),
            total: queue.len() as u64,
            capacity: self.config().unknown_capacity as u64,
            next_cursor,
        })
    }

    pub fn unknown(&self, id: u64) -> Result<UnknownSummary> {
        let meta = self.unknowns().get(id)?.ok_or_else(|| not_found(id))?;
        Ok(summary(id, meta))
    }

    /// A PNG thumbnail of a queued crop's RGB image.
    pub fn unknown_crop_png(&self, id: u64) -> Result<Vec<u8>> {
        let crop = self.unknowns().crop(id)?.ok_or_else(|| not_found(id))?;
        super::views::thumbnail_png(
            &crop.rgb,
            &super::limits(self.config()),
            &format!("queued unknown {id}"),
        )
    }

    /// Learns the queued crop under `label` and removes it from the queue in the same transaction; counted as
    /// a correction of an unknown answer. The stored vector is used when it comes from the model in use;
    /// otherwise (the store was rebuilt for another model since) the crop is perceived again.
    pub async fn label_unknown(&self, id: u64, label: Label) -> Result<LabelledUnknown> {
        self.check_writable()?;
        validate_label(&label)?;
        let queue = self.unknowns();
        let meta = queue.get(id)?.ok_or_else(|| not_found(id))?;
        let crop = queue.crop(id)?.ok_or_else(|| not_found(id))?;
        let vector = if meta.model_id == self.model_id() {
            crop.features.clone()
        } else {
            let input = CropInput {
                rgb: crop.rgb.to_input(),
                depth: crop.depth.as_ref().map(|d| d.to_input()),
                mask: crop.mask.as_ref().map(|m| m.to_input()),
            };
            self.perceive_to_learn(&input).await?.vector
        };
        let evidence = self.held_out_evidence(&vector, &label, EvidenceSource::Unknown);
        let item = LearnItem {
            vector: vector.clone(),
            label: label.clone(),
            view: Some(StoredView {
                label: label.clone(),
                source: ViewSource::Unknown { id },
                rgb: crop.rgb,
                depth: crop.depth,
                mask: crop.mask,
                features: vector,
                model_id: self.model_id().to_string(),
                created_at: crate::store::unix_seconds(),
            }),
        };
        let alongside = Alongside {
            answered_unknowns: vec![id],
            counters: vec![
                CORRECTIONS_KEY.to_string(),
                format!("{PREFIX_CORRECTED}{}", label.category),
                UNKNOWNS_LABELLED.to_string(),
            ],
            evidence: evidence.into_iter().collect(),
            audit: Some(self.audit_note(
                "label_unknown",
                format!("unknown {id} as {}", super::audit::label_text(&label)),
            )),
            ..Alongside::default()
        };
        let mut learned = self.learner().learn_with(vec![item], alongside).await?;
        crate::telemetry::metrics().set_unknowns_queued(queue.len() as i64);
        let learned = learned
            .pop()
            .ok_or_else(|| Error::Internal("the learner returned no result".into()))?;
        Ok(LabelledUnknown {
            id,
            label,
            learned: learned.into(),
        })
    }

    pub fn dismiss_unknown(&self, id: u64) -> Result<UnknownSummary> {
        self.check_writable()?;
        let meta = self.unknowns().dismiss(id)?;
        self.audit_after("dismiss_unknown", format!("unknown {id}"));
        crate::telemetry::metrics().set_unknowns_queued(self.unknowns().len() as i64);
        Ok(summary(id, meta))
    }
}
