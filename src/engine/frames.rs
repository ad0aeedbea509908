//! Whole camera frames: every object cut out server-side, its images sent through the network together with
//! the other objects' in one request to the inference queue, and each answered exactly as the same crop
//! posted on its own would be (same preprocessing, same comparison, queued for the tutor when novel).

use std::time::Instant;

use serde::Serialize;

use super::answer::Classification;
use super::perceive::ms;
use super::recognition::{checked_top_k, NovelCrop};
use super::Engine;
use crate::error::{Error, Result};
use lore_features::Lane;
use lore_vision::frame::{cut_objects, decode_frame, Region};
use lore_vision::ImageInput;

/// Longest caller-chosen id of a frame or box echoed back.
pub const MAX_ID_CHARS: usize = 256;

/// One aligned camera frame as a client sent it.
#[derive(Debug, Clone)]
pub struct FrameInput {
    pub rgb: ImageInput,
    pub depth: Option<ImageInput>,
    /// A label image: 0 background, every other value one object.
    pub labels: Option<ImageInput>,
}

/// A box of the frame and the caller's id for it.
#[derive(Debug, Clone)]
pub struct FrameBox {
    pub region: Region,
    pub id: Option<String>,
}

/// What a whole-frame request asks.
#[derive(Debug, Clone)]
pub struct FrameQuery {
    pub frame: FrameInput,
    /// The objects' boxes; empty to take one object per label of the label image.
    pub boxes: Vec<FrameBox>,
    pub top_k: Option<usize>,
    /// The caller's id for the frame (a camera timestamp, a sequence number), echoed back.
    pub frame_id: Option<String>,
}

/// The answer about one object of a frame.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectAnswer {
    /// The caller's id of its box, when it gave one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// The box it was cut from (for objects of a label image, the label's bounding box).
    pub region: Region,
    /// The label of the label image whose pixels made its mask.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub label: Option<u16>,
    /// What `POST /v1/classify` answers for the same crop. Its timings are this object's own preprocessing
    /// and search, the frame's shared feature pass, and the frame's total.
    pub answer: Classification,
}

/// Where the time of a frame went, in milliseconds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct FrameTimings {
    pub decode_ms: f64,
    /// Cutting the crops out of the frame.
    pub cut_ms: f64,
    /// Preprocessing of all the crops (wall time: they are prepared two at a time).
    pub preprocess_ms: f64,
    /// The one pass of the network over every crop's images.
    pub features_ms: f64,
    /// Classifying all the vectors.
    pub search_ms: f64,
    pub total_ms: f64,
}

/// The answers about every object of a frame, in box order (or ascending label order).
#[derive(Debug, Clone, Serialize)]
pub struct FrameAnswer {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_id: Option<String>,
    pub objects: Vec<ObjectAnswer>,
    pub timings: FrameTimings,
}

fn checked_id(id: Option<String>, what: &str) -> Result<Option<String>> {
    match id {
        Some(id) if id.chars().count() > MAX_ID_CHARS => Err(Error::InvalidRequest(format!(
            "{what} is longer than {MAX_ID_CHARS} characters"
        ))),
        Some(id) if id.is_empty() => Ok(None),
        other => Ok(other),
    }
}

impl Engine {
    /// Classifies every object of one camera frame.
    pub async fn classify_frame(&self, query: FrameQuery) -> Result<FrameAnswer> {
        let started = Instant::now();
        let top_k = checked_top_k(query.top_k)?;
        let frame_id = checked_id(query.frame_id, "frame_id")?;
        let mut ids = Vec::with_capacity(query.boxes.len());
        let mut regions = Vec::with_capacity(query.boxes.len());
        for (index, b) in query.boxes.into_iter().enumerate() {
            ids.push(checked_id(b.id, &format!("the id of box {index}"))?);
            regions.push(b.region);
        }
        let limits = super::limits(self.config());
        let max_objects = self.config().max_frame_objects;
        let perceiver = self.perceiver().clone();
        let frame = query.frame;
        let (objects, prepared, stage_ms) = tokio::task::spawn_blocking(move || {
            let t0 = Instant::now();
            let decoded = decode_frame(
                &frame.rgb,
                frame.depth.as_ref(),
                frame.labels.as_ref(),
                &limits,
            )?;
            let decode_ms = ms(t0);
            let t1 = Instant::now();
            let objects = cut_objects(&decoded, &regions, max_objects, &limits)?;
            let cut_ms = ms(t1);
            let t2 = Instant::now();
            let crops: Vec<&lore_vision::Crop> = objects.iter().map(|o| &o.crop).collect();
            let prepared = perceiver.prepare_decoded(&crops)?;
            Ok::<_, Error>((objects, prepared, [decode_ms, cut_ms, ms(t2)]))
        })
        .await
        .map_err(|e| Error::Internal(format!("frame preprocessing task failed: {e}")))??;
        let [decode_ms, cut_ms, preprocess_ms] = stage_ms;
        let (perceived, features_ms) = self
            .perceiver()
            .perceive_prepared(prepared, Lane::Recognition)
            .await?;
        let t_search = Instant::now();
        let mut answers = Vec::with_capacity(objects.len());
        for (object, perceived) in objects.into_iter().zip(perceived) {
            let crop = object.crop;
            let mut answer = self
                .answer_perceived(perceived, top_k, move || NovelCrop::Cut(crop))
                .await?;
            answer.timings.total_ms = ms(started);
            answers.push(ObjectAnswer {
                id: ids.get(object.index).cloned().flatten(),
                region: object.region,
                label: object.label,
                answer,
            });
        }
        let search_ms = ms(t_search);
        crate::telemetry::metrics().count_frame(answers.len());
        Ok(FrameAnswer {
            frame_id,
            objects: answers,
            timings: FrameTimings {
                decode_ms,
                cut_ms,
                preprocess_ms,
                features_ms,
                search_ms,
                total_ms: ms(started),
            },
        })
    }
}
