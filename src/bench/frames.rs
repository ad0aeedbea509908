//! Robots that post whole camera frames: query crops pasted side by side into a 640×480 frame (colour and
//! depth at the same place, as an aligned RGB-D camera gives them), asked about by their boxes in one request,
//! over HTTP (PNG files, as a robot that encodes its frames sends them) or gRPC (raw pixels, as a ROS node
//! holding the camera's buffers sends them).

use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use image::{ImageBuffer, Luma, Rgb, RgbImage};
use reqwest::blocking::{multipart, Client};
use serde_json::Value;

use super::load::Crop;
use crate::api::grpc::pb;
use crate::api::grpc::RecognitionClient;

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
    pub fn compose(crops: &[&Crop]) -> anyhow::Result<Option<Self>> {
        let mut rgb = RgbImage::from_fn(FRAME_WIDTH, FRAME_HEIGHT, |x, y| {
            // A mild texture, so the PNG is not trivially small.
            let v = 90 + ((x * 7 + y * 3) % 40) as u8;
            Rgb([v, v.wrapping_add(10), v])
        });
        let mut depth = Depth::new(FRAME_WIDTH, FRAME_HEIGHT);
        let mut boxes = Vec::with_capacity(crops.len());
        let (mut x, mut y, mut row_height) = (GAP, GAP, 0);
        for crop in crops {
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
            depth_raw: depth.as_raw().iter().flat_map(|v| v.to_le_bytes()).collect(),
            rgb_raw: rgb.into_raw(),
            boxes,
        }))
    }

    pub fn objects(&self) -> usize {
        self.boxes.len()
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
pub fn frames(queries: &[Crop], objects: usize, count: usize) -> anyhow::Result<Vec<FrameLoad>> {
    let mut out = Vec::with_capacity(count);
    let mut start = 0;
    while out.len() < count && start < queries.len() * 2 {
        let group: Vec<&Crop> = (0..objects)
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

/// An HTTP robot posting frames with its own keep-alive connection.
pub struct HttpFrameRobot {
    client: Client,
    url: String,
}

impl HttpFrameRobot {
    pub fn new(server: &str) -> anyhow::Result<Self> {
        Ok(Self {
            client: crate::client::client()?,
            url: format!("{}/v1/frames", server.trim_end_matches('/')),
        })
    }

    /// Posts one frame; the latency is the client's wall time, request built to body read.
    pub fn classify(&self, frame: &FrameLoad) -> anyhow::Result<Duration> {
        let started = Instant::now();
        let form = multipart::Form::new()
            .part(
                "rgb",
                multipart::Part::bytes(frame.rgb_png.clone()).file_name("rgb.png"),
            )
            .part(
                "depth",
                multipart::Part::bytes(frame.depth_png.clone()).file_name("depth.png"),
            )
            .text("boxes", frame.boxes_json());
        let response = self.client.post(&self.url).multipart(form).send()?;
        let status = response.status();
        let body: Value = response.json().context("frames answered without JSON")?;
        let took = started.elapsed();
        if !status.is_success() {
            bail!("frames answered {status}: {body}");
        }
        let answered = body["objects"].as_array().map_or(0, Vec::len);
        if answered != frame.objects() {
            bail!("{answered} answers for {} objects", frame.objects());
        }
        Ok(took)
    }
}

/// A gRPC robot posting frames one after another on one channel.
pub struct GrpcFrameRobot {
    runtime: tokio::runtime::Runtime,
    client: RecognitionClient<tonic::transport::Channel>,
    authorization: Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
}

impl GrpcFrameRobot {
    pub fn new(endpoint: &str) -> anyhow::Result<Self> {
        let authorization = crate::client::api_key()
            .map(|k| format!("Bearer {k}").parse())
            .transpose()
            .context("the API key is not a valid metadata value")?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let client = runtime
            .block_on(RecognitionClient::connect(endpoint.to_string()))
            .with_context(|| format!("connecting to {endpoint}"))?
            .max_encoding_message_size(64 << 20)
            .max_decoding_message_size(64 << 20);
        Ok(Self {
            runtime,
            client,
            authorization,
        })
    }

    pub fn classify(&mut self, frame: &FrameLoad) -> anyhow::Result<Duration> {
        let mut request = tonic::Request::new(frame.message());
        if let Some(value) = &self.authorization {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        let started = Instant::now();
        let client = &mut self.client;
        let answer = self
            .runtime
            .block_on(client.classify_frame(request))
            .context("gRPC classify frame")?
            .into_inner();
        let took = started.elapsed();
        if answer.objects.len() != frame.objects() {
            bail!(
                "{} answers for {} objects",
                answer.objects.len(),
                frame.objects()
            );
        }
        Ok(took)
    }
}
