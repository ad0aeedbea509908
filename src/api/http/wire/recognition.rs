//! Recognition: classifying one crop (`POST /v1/classify`) and every object of a frame (`POST /v1/frames`).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::body::{form_usize, Crop, Image, MultipartBody};
use crate::engine::frames::{self, FrameInput, FrameQuery};
use crate::engine::{answer, perceive};
use crate::error::Error;
use lore_vision::frame;

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ClassifyRequest {
    pub crop: Crop,
    /// Categories and finest labels to rank (default 5).
    #[serde(default)]
    #[schema(minimum = 1, maximum = 100)]
    pub top_k: Option<usize>,
}

/// A box of a whole frame, in frame pixels (top-left origin), with the caller's id for it.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FrameBox {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    /// Echoed back with the box's answer (a tracker's id, say); at most 256 characters.
    #[serde(default)]
    pub id: Option<String>,
}

impl FrameBox {
    fn to_box(&self) -> frames::FrameBox {
        frames::FrameBox {
            region: frame::Region {
                x: self.x,
                y: self.y,
                width: self.width,
                height: self.height,
            },
            id: self.id.clone(),
        }
    }
}

/// One aligned camera frame and the objects in it: boxes, or a label image with one value per object.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FrameRequest {
    /// The colour frame.
    pub rgb: Image,
    /// The depth frame aligned with it (16-bit millimetres, 0 = missing).
    #[serde(default)]
    pub depth: Option<Image>,
    /// A label image aligned with it: 0 background, every other value one object (8- or 16-bit PNG; raw: one
    /// channel of u8 or of little-endian u16).
    #[serde(default)]
    pub labels: Option<Image>,
    /// The objects' boxes; when empty, one object per label of `labels`.
    #[serde(default)]
    pub boxes: Vec<FrameBox>,
    /// Categories and finest labels to rank per object (default 5).
    #[serde(default)]
    #[schema(minimum = 1, maximum = 100)]
    pub top_k: Option<usize>,
    /// Echoed back (a camera timestamp, a sequence number); at most 256 characters.
    #[serde(default)]
    pub frame_id: Option<String>,
}

impl FrameRequest {
    pub fn to_query(&self) -> Result<FrameQuery, Error> {
        Ok(FrameQuery {
            frame: FrameInput {
                rgb: self.rgb.to_input("rgb")?,
                depth: self
                    .depth
                    .as_ref()
                    .map(|d| d.to_input("depth"))
                    .transpose()?,
                labels: self
                    .labels
                    .as_ref()
                    .map(|l| l.to_input("labels"))
                    .transpose()?,
            },
            boxes: self.boxes.iter().map(FrameBox::to_box).collect(),
            top_k: self.top_k,
            frame_id: self.frame_id.clone(),
        })
    }

    /// A whole frame from its parts: one `rgb` file (its `depth` after it), an optional `labels` file, and
    /// the `boxes` field as a JSON array of boxes.
    pub fn form_query(form: MultipartBody) -> Result<FrameQuery, Error> {
        let top_k = form_usize(&form, "top_k")?;
        let boxes: Vec<FrameBox> = match form.field("boxes") {
            Some(text) => serde_json::from_str(text).map_err(|e| {
                Error::InvalidRequest(format!("`boxes` is not a JSON array of boxes: {e}"))
            })?,
            None => Vec::new(),
        };
        let frame_id = form.field("frame_id").map(str::to_string);
        let labels = form.labels.clone();
        let (crop, _) = form.single_crop()?;
        if crop.mask.is_some() {
            return Err(Error::InvalidRequest(
                "a frame takes a `labels` part, not a `mask`".into(),
            ));
        }
        Ok(FrameQuery {
            frame: FrameInput {
                rgb: crop.rgb,
                depth: crop.depth,
                labels,
            },
            boxes: boxes.iter().map(FrameBox::to_box).collect(),
            top_k,
            frame_id,
        })
    }
}

/// One crop as multipart parts, with the text fields of `POST /v1/classify`.
#[derive(ToSchema)]
pub struct ClassifyForm {
    /// PNG or JPEG colour image.
    #[schema(value_type = String, format = Binary)]
    pub rgb: Vec<u8>,
    /// 16-bit PNG depth image (millimetres), after `rgb`.
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub depth: Option<Vec<u8>>,
    /// Foreground mask (PNG), after `rgb`.
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub mask: Option<Vec<u8>>,
    /// Categories and finest labels to rank (default 5).
    #[schema(minimum = 1, maximum = 100, nullable = false)]
    pub top_k: Option<usize>,
}

/// A whole frame as multipart parts (`POST /v1/frames`).
#[derive(ToSchema)]
pub struct FrameForm {
    /// PNG or JPEG colour frame.
    #[schema(value_type = String, format = Binary)]
    pub rgb: Vec<u8>,
    /// 16-bit PNG depth frame (millimetres) aligned with it, after `rgb`.
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub depth: Option<Vec<u8>>,
    /// 8- or 16-bit PNG label image aligned with it: 0 background, every other value one object.
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub labels: Option<Vec<u8>>,
    /// A JSON array of boxes, `[{"x": 10, "y": 20, "width": 64, "height": 48, "id": "a"}]`; when absent,
    /// one object per label of `labels`.
    #[schema(nullable = false)]
    pub boxes: Option<String>,
    /// Categories and finest labels to rank per object (default 5).
    #[schema(minimum = 1, maximum = 100, nullable = false)]
    pub top_k: Option<usize>,
    /// Echoed back; at most 256 characters.
    #[schema(nullable = false)]
    pub frame_id: Option<String>,
}

#[derive(Serialize, ToSchema)]
pub struct Classification {
    /// Best category (the top of `top_k`); empty when the learner knows nothing yet.
    pub category: String,
    /// The most probable learned instance of `category`, when its labels name instances.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub instance: Option<String>,
    /// Probability of `category` for an object of a learned category (calibrated on learned views scored as
    /// new instances); when `unknown` is set, times `1 − p_unknown`, so then always below one half.
    pub confidence: f64,
    /// Probability that the object is `instance`: new instances taken into account, so a view of an object
    /// never taught gets a low one (0 without an instance).
    pub instance_confidence: f64,
    /// The object belongs to no learned category: `unknown_score` above 1, where `p_unknown` passes one half.
    pub unknown: bool,
    /// Probability that the object belongs to no learned category (1 while nothing is learned).
    pub p_unknown: f64,
    /// Probability that the object is none of the learned instances, a new instance of a learned category or
    /// unknown (so at least `p_unknown`).
    pub p_new_instance: f64,
    /// Category novelty: 0 for a typical new instance of a learned category, above 1 beyond the threshold
    /// that sets `unknown`; absent while the learner knows nothing.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub unknown_score: Option<f64>,
    /// The object is none of the learned instances (a new instance of a learned category, or unknown).
    pub new_instance: bool,
    /// Instance novelty, on the same scale as `unknown_score` against new views of learned instances.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub new_instance_score: Option<f64>,
    /// Ranked categories with their probabilities.
    pub top_k: Vec<ScoredClass>,
    /// Ranked finest labels (instances where known) with the probability of being that one.
    pub top_k_instances: Vec<ScoredClass>,
    /// The modalities the crop was compared on: `rgb_depth` when it came with depth and every learned view
    /// did too, `rgb` otherwise.
    pub compared_on: &'static str,
    /// Id of the unknown-queue entry holding this crop, when it was queued.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub unknown_id: Option<u64>,
    /// The knowledge generation the answer was computed on: committed learning batches (examples,
    /// corrections, labelled unknowns, teaching commits, forgets) over the store's life. An answer given
    /// after a learning call was acknowledged has at least the generation that call returned; the same crop
    /// asked at the same generation gets the same answer, on any replica and after a restart.
    pub generation: u64,
    pub steps: Vec<String>,
    pub timings: Timings,
}

impl From<answer::Classification> for Classification {
    fn from(value: answer::Classification) -> Self {
        let answer::Classification {
            category,
            instance,
            confidence,
            instance_confidence,
            unknown,
            p_unknown,
            p_new_instance,
            unknown_score,
            new_instance,
            new_instance_score,
            top_k,
            top_k_instances,
            compared_on,
            unknown_id,
            generation,
            steps,
            timings,
        } = value;
        Self {
            category,
            instance,
            confidence,
            instance_confidence,
            unknown,
            p_unknown,
            p_new_instance,
            unknown_score,
            new_instance,
            new_instance_score,
            top_k: top_k.into_iter().map(Into::into).collect(),
            top_k_instances: top_k_instances.into_iter().map(Into::into).collect(),
            compared_on,
            unknown_id,
            generation,
            steps,
            timings: timings.into(),
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ScoredClass {
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    #[schema(nullable = false)]
    pub instance: Option<String>,
    pub confidence: f64,
}

impl From<answer::ScoredClass> for ScoredClass {
    fn from(value: answer::ScoredClass) -> Self {
        let answer::ScoredClass {
            category,
            instance,
            confidence,
        } = value;
        Self {
            category,
            instance,
            confidence,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct Timings {
    pub decode_ms: f64,
    pub preprocess_ms: f64,
    pub features_ms: f64,
    pub search_ms: f64,
    pub total_ms: f64,
}

impl From<perceive::Timings> for Timings {
    fn from(value: perceive::Timings) -> Self {
        let perceive::Timings {
            decode_ms,
            preprocess_ms,
            features_ms,
            search_ms,
            total_ms,
        } = value;
        Self {
            decode_ms,
            preprocess_ms,
            features_ms,
            search_ms,
            total_ms,
        }
    }
}

/// The answers about every object of a frame, in box order (or ascending label order).
#[derive(Serialize, ToSchema)]
pub struct FrameAnswer {
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub frame_id: Option<String>,
    pub objects: Vec<ObjectAnswer>,
    pub timings: FrameTimings,
}

impl From<frames::FrameAnswer> for FrameAnswer {
    fn from(value: frames::FrameAnswer) -> Self {
        let frames::FrameAnswer {
            frame_id,
            objects,
            timings,
        } = value;
        Self {
            frame_id,
            objects: objects.into_iter().map(Into::into).collect(),
            timings: timings.into(),
        }
    }
}

/// The answer about one object of a frame.
#[derive(Serialize, ToSchema)]
pub struct ObjectAnswer {
    /// The caller's id of its box, when it gave one.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub id: Option<String>,
    /// The box it was cut from (for objects of a label image, the label's bounding box).
    pub region: FrameRegion,
    /// The label of the label image whose pixels made its mask.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub label: Option<u16>,
    /// What `POST /v1/classify` answers for the same crop. Its timings are this object's own preprocessing
    /// and search, the frame's shared feature pass, and the frame's total.
    pub answer: Classification,
}

impl From<frames::ObjectAnswer> for ObjectAnswer {
    fn from(value: frames::ObjectAnswer) -> Self {
        let frames::ObjectAnswer {
            id,
            region,
            label,
            answer,
        } = value;
        Self {
            id,
            region: region.into(),
            label,
            answer: answer.into(),
        }
    }
}

/// Where the time of a frame went, in milliseconds.
#[derive(Serialize, ToSchema)]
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

impl From<frames::FrameTimings> for FrameTimings {
    fn from(value: frames::FrameTimings) -> Self {
        let frames::FrameTimings {
            decode_ms,
            cut_ms,
            preprocess_ms,
            features_ms,
            search_ms,
            total_ms,
        } = value;
        Self {
            decode_ms,
            cut_ms,
            preprocess_ms,
            features_ms,
            search_ms,
            total_ms,
        }
    }
}

/// A box in frame pixels, top-left origin.
#[derive(Serialize, ToSchema)]
pub struct FrameRegion {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl From<frame::Region> for FrameRegion {
    fn from(value: frame::Region) -> Self {
        let frame::Region {
            x,
            y,
            width,
            height,
        } = value;
        Self {
            x,
            y,
            width,
            height,
        }
    }
}
