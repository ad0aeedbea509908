//! Robots that post whole camera frames: query crops pasted side by side into a 640×480 frame (colour and
//! depth at the same place, as an aligned RGB-D camera gives them), asked about by their boxes in one request,
//! over HTTP (PNG files, as a robot that encodes its frames sends them) or gRPC (raw pixels, as a ROS node
//! holding the camera's buffers sends them).

use std::time::Duration;

use anyhow::bail;
use image::{ImageBuffer, Luma, Rgb, RgbImage};
use serde_json::Value;

use super::load::{Example, GrpcRobot, HttpRobot};
use lore_proto::pb;

const FRAME_WIDTH: u32 = 640;
const FRAME_HEIGHT: u32 = 480;
/// Free pixels between two pasted crops and at the frame's edges.
const GAP: u32 = 8;

type Depth = ImageBuffer<Luma<u16>, Vec<u16>>;

/// One frame ready to send, in both encodings.
pub struct FrameLoad {
    rgb_png: Vec<u8>,
    depth_png: Vec<u8>,
    rgb_raw: Vec<u8>,
    depth_raw: Vec<u8>,
    boxes: Vec<[u32; 4]>,
}

impl FrameLoad {
    /// The crops pasted row by row into one frame; `None` when they do not fit.
    pub fn compose(crops: &[&Example]) -> anyhow::Result<Option<Self>> {
        let mut rgb = RgbImage::from_fn(FRAME_WIDTH, FRAME_HEIGHT, |x, y| {
            // A mild texture, so the PNG is not trivially small.
            let v = 90 + ((x * 7 + y * 3) % 40) as u8;
            Rgb([v, v.wrapping_add(10), v])
        });
        let mut depth = Depth::new(FRAME_WIDTH, FRAME_HEIGHT);
        let mut boxes = Vec::with_capacity(crops.len());
        let (mut x, mut y, mut row_height) = (GAP, GAP, 0);
        for example in crops {
            let crop = &example.crop;
            let c = image::load_from_memory(&crop.rgb)?.to_rgb8();
            let d = match &crop.depth {
                Some(bytes) => image::load_from_memory(bytes)?.into_luma16(),
                None => bail!("frame crops need depth"),
            };
            if x + c.width() + GAP > FRAME_WIDTH {
                (x, y, row_height) = (GAP, y + row_height + GAP, 0);
            }
            if x + c.width() + GAP > FRAME_WIDTH || y + c.height() + GAP > FRAME_HEIGHT {
                return Ok(None);
            }
            image::imageops::replace(&mut rgb, &c, x.into(), y.into());
            image::imageops::replace(&mut depth, &d, x.into(), y.into());
            boxes.push([x, y, c.width(), c.height()]);
            x += c.width() + GAP;
            row_height = row_height.max(c.height());
        }
        let png = |image: image::DynamicImage| -> anyhow::Result<Vec<u8>> {
            let mut out = Vec::new();
            image.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)?;
            Ok(out)
        };
        Ok(Some(Self {
            rgb_png: png(rgb.clone().into())?,
            depth_png: png(image::DynamicImage::ImageLuma16(depth.clone()))?,
            depth_raw: depth
                .as_raw()
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
            rgb_raw: rgb.into_raw(),
            boxes,
        }))
    }

    pub fn objects(&self) -> usize {
        self.boxes.len()
    }

    fn check(&self, answered: usize) -> anyhow::Result<()> {
        if answered != self.objects() {
            bail!("{answered} answers for {} objects", self.objects());
        }
        Ok(())
    }

    fn boxes_json(&self) -> String {
        let boxes: Vec<Value> = self
            .boxes
            .iter()
            .map(|[x, y, w, h]| serde_json::json!({"x": x, "y": y, "width": w, "height": h}))
            .collect();
        Value::Array(boxes).to_string()
    }

    fn message(&self) -> pb::ClassifyFrameRequest {
        let raw = |channels: u32, data: &Vec<u8>| pb::Image {
            data: Some(pb::image::Data::Raw(pb::RawImage {
                width: FRAME_WIDTH,
                height: FRAME_HEIGHT,
                channels,
                data: data.clone(),
            })),
        };
        pb::ClassifyFrameRequest {
            frame: Some(pb::Frame {
                rgb: Some(raw(3, &self.rgb_raw)),
                depth: Some(raw(1, &self.depth_raw)),
                labels: None,
            }),
            boxes: self
                .boxes
                .iter()
                .map(|&[x, y, width, height]| pb::FrameBox {
                    region: Some(pb::Region {
                        x,
                        y,
                        width,
                        height,
                    }),
                    id: String::new(),
                })
                .collect(),
            top_k: 5,
            frame_id: String::new(),
        }
    }
}

/// Frames of `objects` query crops each, taken in order and cycled; frames whose crops do not fit are
/// skipped.
pub fn frames(queries: &[Example], objects: usize, count: usize) -> anyhow::Result<Vec<FrameLoad>> {
    let mut out = Vec::with_capacity(count);
    let mut start = 0;
    while out.len() < count && start < queries.len() * 2 {
        let group: Vec<&Example> = (0..objects)
            .map(|k| &queries[(start + k * 7) % queries.len()])
            .collect();
        if let Some(frame) = FrameLoad::compose(&group)? {
            out.push(frame);
        }
        start += 1;
    }
    if out.is_empty() {
        bail!("no {objects} query crops fit one {FRAME_WIDTH}x{FRAME_HEIGHT} frame");
    }
    Ok(out)
}

/// Posts one frame over HTTP (multipart, PNG files) and checks it was answered object for object.
pub fn classify_http(robot: &HttpRobot, frame: &FrameLoad) -> anyhow::Result<Duration> {
    let (took, body) =
        robot.classify_frame(&frame.rgb_png, &frame.depth_png, &frame.boxes_json())?;
    frame.check(body["objects"].as_array().map_or(0, Vec::len))?;
    Ok(took)
}

/// Sends one frame over gRPC (raw pixels) and checks it was answered object for object.
pub fn classify_grpc(robot: &mut GrpcRobot, frame: &FrameLoad) -> anyhow::Result<Duration> {
    let (took, answer) = robot.classify_frame(frame.message())?;
    frame.check(answer.objects.len())?;
    Ok(took)
}
