//! What the node and the replay share: the gRPC connection to lore, one `ClassifyFrame` call per matched
//! (colour, depth, detections) triple, and the answers as a `Detection2DArray` and as a JSON record.

use anyhow::{bail, Context};
use image::RgbImage;
use serde::Serialize;

use lore_client::grpc::Recognition;
use lore_client::TlsFiles;
use lore_proto::pb;
use lore_vision::frame::{cut_objects, Frame, Region};
use lore_vision::{Crop, DepthImage, Limits};

use super::convert::{self, detection_id, region};
use super::msgs::{Detection2DArray, Image};
use super::sync::Matched;

/// The lore server over gRPC, with the command's TLS files and API key.
#[derive(Clone)]
pub struct Lore {
    client: Recognition,
}

fn raw(width: u32, height: u32, channels: u32, data: Vec<u8>) -> pb::Image {
    pb::Image {
        data: Some(pb::image::Data::Raw(pb::RawImage {
            width,
            height,
            channels,
            data,
        })),
    }
}

fn rgb_message(rgb: &RgbImage) -> pb::Image {
    raw(rgb.width(), rgb.height(), 3, rgb.as_raw().clone())
}

fn depth_message(depth: &DepthImage) -> pb::Image {
    let data = depth
        .as_raw()
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    raw(depth.width(), depth.height(), 1, data)
}

/// A cut-out object as the crop message of the teaching and observation calls.
pub fn crop_message(crop: &Crop) -> pb::Crop {
    pb::Crop {
        rgb: Some(rgb_message(crop.rgb())),
        depth: crop.depth().map(depth_message),
        mask: crop
            .mask()
            .map(|m| raw(m.width(), m.height(), 1, m.as_raw().clone())),
    }
}

impl Lore {
    pub async fn connect(
        server: &str,
        tls: &TlsFiles,
        api_key: Option<&str>,
    ) -> anyhow::Result<Self> {
        Ok(Self {
            client: lore_client::grpc::connect(server, tls, api_key).await?,
        })
    }

    pub async fn classify_frame(
        &mut self,
        frame: &Frame,
        boxes: &[(String, Region)],
        top_k: u32,
        frame_id: String,
    ) -> anyhow::Result<pb::ClassifyFrameResponse> {
        let message = pb::ClassifyFrameRequest {
            frame: Some(pb::Frame {
                rgb: Some(rgb_message(frame.rgb())),
                depth: frame.depth().map(depth_message),
                labels: None,
            }),
            boxes: boxes
                .iter()
                .map(|(id, r)| pb::FrameBox {
                    region: Some(pb::Region {
                        x: r.x,
                        y: r.y,
                        width: r.width,
                        height: r.height,
                    }),
                    id: id.clone(),
                })
                .collect(),
            top_k,
            frame_id,
        };
        Ok(self
            .client
            .classify_frame(message)
            .await
            .context("ClassifyFrame")?
            .into_inner())
    }

    pub async fn open_teach(
        &mut self,
        category: &str,
        instance: &str,
    ) -> anyhow::Result<pb::TeachStatus> {
        let request = pb::OpenTeachRequest {
            label: Some(pb::Label {
                category: category.into(),
                instance: instance.into(),
            }),
            ..Default::default()
        };
        Ok(self
            .client
            .open_teach(request)
            .await
            .context("OpenTeach")?
            .into_inner())
    }

    pub async fn add_teach_view(
        &mut self,
        id: &str,
        crop: &Crop,
    ) -> anyhow::Result<pb::TeachStatus> {
        let request = pb::TeachViewsRequest {
            id: id.into(),
            crops: vec![crop_message(crop)],
            viewpoints: Vec::new(),
            no_wait: false,
        };
        Ok(self
            .client
            .add_teach_views(request)
            .await
            .context("AddTeachViews")?
            .into_inner())
    }

    pub async fn commit_teach(&mut self, id: &str) -> anyhow::Result<pb::TeachCommitted> {
        let request = pb::TeachRef { id: id.into() };
        Ok(self
            .client
            .commit_teach(request)
            .await
            .context("CommitTeach")?
            .into_inner())
    }

    pub async fn abort_teach(&mut self, id: &str) -> anyhow::Result<pb::TeachStatus> {
        let request = pb::TeachRef { id: id.into() };
        Ok(self
            .client
            .abort_teach(request)
            .await
            .context("AbortTeach")?
            .into_inner())
    }

    pub async fn open_observation(&mut self) -> anyhow::Result<String> {
        let request = pb::OpenObservationRequest { policy: None };
        Ok(self
            .client
            .open_observation(request)
            .await
            .context("OpenObservation")?
            .into_inner()
            .id)
    }

    pub async fn add_observation_view(
        &mut self,
        id: &str,
        crop: &Crop,
    ) -> anyhow::Result<pb::Belief> {
        let request = pb::ObservationViewRequest {
            id: id.into(),
            crop: Some(crop_message(crop)),
            viewpoint: None,
        };
        Ok(self
            .client
            .add_observation_view(request)
            .await
            .context("AddObservationView")?
            .into_inner())
    }

    pub async fn close_observation(&mut self, id: &str) -> anyhow::Result<pb::Belief> {
        let request = pb::ObservationRef { id: id.into() };
        Ok(self
            .client
            .close_observation(request)
            .await
            .context("CloseObservation")?
            .into_inner())
    }
}

/// A matched input triple, decoded.
pub struct Decoded {
    pub frame: Frame,
    /// (index in the input array, id, region) of every box inside the frame.
    pub boxes: Vec<(usize, String, Region)>,
    pub detections: Detection2DArray,
}

/// Why a triple was skipped (logged, counted in the replay summary).
#[derive(Debug, thiserror::Error)]
pub enum Skip {
    #[error(transparent)]
    Image(#[from] convert::ConvertError),
    #[error("colour {colour:?} and depth {depth:?} differ in size")]
    SizeMismatch {
        colour: (u32, u32),
        depth: (u32, u32),
    },
    #[error("{0}")]
    Frame(String),
    #[error("no box inside the frame")]
    NoBoxes,
}

/// The frame and boxes of a triple: colour and depth converted, boxes clipped to the frame.
pub fn decode(matched: Matched<Image, Image, Detection2DArray>) -> Result<Decoded, Skip> {
    let rgb = convert::colour_image(&matched.colour.value)?;
    let depth = convert::depth_image(&matched.depth.value)?;
    if rgb.dimensions() != depth.dimensions() {
        return Err(Skip::SizeMismatch {
            colour: rgb.dimensions(),
            depth: depth.dimensions(),
        });
    }
    // An all-missing depth image (a sensor warming up) is no depth at all.
    let depth = depth.as_raw().iter().any(|&v| v != 0).then_some(depth);
    let frame = Frame::new(rgb, depth, None).map_err(|e| Skip::Frame(e.to_string()))?;
    let (w, h) = (frame.width(), frame.height());
    let min_side = Limits::default().min_side;
    let boxes: Vec<_> = matched
        .detections
        .value
        .detections
        .iter()
        .enumerate()
        .filter_map(|(i, d)| {
            region(&d.bbox, w, h)
                .filter(|r| r.width >= min_side && r.height >= min_side)
                .map(|r| (i, detection_id(d, i), r))
        })
        .collect();
    if boxes.is_empty() {
        return Err(Skip::NoBoxes);
    }
    Ok(Decoded {
        frame,
        boxes,
        detections: matched.detections.value,
    })
}

/// One object's answer in the JSONL output.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct ObjectRecord {
    pub id: String,
    pub region: Region,
    pub category: String,
    pub instance: String,
    pub confidence: f64,
    pub instance_confidence: f64,
    pub unknown: bool,
    pub unknown_score: Option<f64>,
    /// Probability of no learned category; `unknown` is `p_unknown > 0.5`.
    pub p_unknown: f64,
    pub new_instance: bool,
    pub new_instance_score: Option<f64>,
    /// Probability of none of the learned instances; `new_instance` is `p_new_instance > 0.5`.
    pub p_new_instance: f64,
}

/// One output message in the JSONL output.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct FrameRecord {
    pub stamp: super::msgs::Time,
    pub stamp_ns: i64,
    pub frame_id: String,
    pub objects: Vec<ObjectRecord>,
}

/// The answer to one triple: the output message and its record.
pub struct Answered {
    pub message: Detection2DArray,
    pub record: FrameRecord,
    /// Per answered box: its index in the input array and region.
    pub answers: Vec<(usize, Region, pb::ClassifyResponse)>,
}

/// Classifies every box of `decoded` with one `ClassifyFrame` call.
pub async fn answer(lore: &mut Lore, decoded: &Decoded, top_k: u32) -> anyhow::Result<Answered> {
    let header = &decoded.detections.header;
    let frame_id = format!(
        "{}@{}.{:09}",
        header.frame_id, header.stamp.sec, header.stamp.nanosec
    );
    let boxes: Vec<(String, Region)> = decoded
        .boxes
        .iter()
        .map(|(_, id, r)| (id.clone(), *r))
        .collect();
    let response = lore
        .classify_frame(&decoded.frame, &boxes, top_k, frame_id)
        .await?;
    if response.objects.len() != boxes.len() {
        bail!(
            "ClassifyFrame answered {} objects for {} boxes",
            response.objects.len(),
            boxes.len()
        );
    }
    let mut answers = Vec::new();
    let mut objects = Vec::new();
    // Objects come back in box order.
    for ((index, id, region), object) in decoded.boxes.iter().zip(response.objects) {
        let answer = object.answer.unwrap_or_default();
        objects.push(ObjectRecord {
            id: id.clone(),
            region: *region,
            category: answer.category.clone(),
            instance: answer.instance.clone(),
            confidence: answer.confidence,
            instance_confidence: answer.instance_confidence,
            unknown: answer.unknown,
            unknown_score: answer.unknown_score,
            p_unknown: answer.p_unknown,
            new_instance: answer.new_instance,
            new_instance_score: answer.new_instance_score,
            p_new_instance: answer.p_new_instance,
        });
        answers.push((*index, *region, answer));
    }
    let indexed: Vec<(usize, pb::ClassifyResponse)> =
        answers.iter().map(|(i, _, a)| (*i, a.clone())).collect();
    let message = convert::output(&decoded.detections, &indexed);
    Ok(Answered {
        message,
        record: FrameRecord {
            stamp: header.stamp,
            stamp_ns: header.stamp.nanos(),
            frame_id: header.frame_id.clone(),
            objects,
        },
        answers,
    })
}

/// Follows one detected object across frames: by detection id, else by the best overlap with its last box.
#[derive(Debug, Clone)]
pub struct Track {
    pub id: String,
    pub last: Region,
}

/// Least overlap with the last box for a detection of another id to count as the same object.
const MIN_IOU: f64 = 0.3;

impl Track {
    /// The tracked object's box in `decoded`, updating the track.
    pub fn follow(&mut self, decoded: &Decoded) -> Option<Region> {
        let found = decoded
            .boxes
            .iter()
            .find(|(_, id, _)| *id == self.id)
            .map(|(_, _, r)| *r)
            .or_else(|| {
                decoded
                    .boxes
                    .iter()
                    .map(|(_, _, r)| (convert::iou(r, &self.last), *r))
                    .filter(|(iou, _)| *iou >= MIN_IOU)
                    .max_by(|a, b| a.0.total_cmp(&b.0))
                    .map(|(_, r)| r)
            })?;
        self.last = found;
        Some(found)
    }
}

/// The tracked object cut out of the frame (with the depth over the same box).
pub fn cut(frame: &Frame, region: Region) -> anyhow::Result<Crop> {
    let mut objects = cut_objects(frame, &[region], 1, &Limits::default())
        .map_err(|e| anyhow::anyhow!("cutting the tracked box: {e}"))?;
    Ok(objects.remove(0).crop)
}
