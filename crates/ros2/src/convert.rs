//! Between ROS messages and lore's frames and answers: `sensor_msgs/Image` to RGB and depth images,
//! `vision_msgs` boxes to frame regions, and lore's per-object answers to ranked hypotheses.

use image::{Luma, Rgb, RgbImage};

use lore_proto::pb;
use lore_vision::frame::Region;
use lore_vision::DepthImage;

use super::msgs::{
    BoundingBox2D, Detection2D, Detection2DArray, Header, ObjectHypothesis,
    ObjectHypothesisWithPose, Point2D, Pose2D,
};

/// Class id of the hypothesis carrying the category-novelty score.
pub const UNKNOWN_CLASS: &str = "unknown";
/// Class id of the hypothesis carrying the instance-novelty score.
pub const NEW_INSTANCE_CLASS: &str = "new_instance";

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConvertError {
    #[error("unsupported {role} encoding `{encoding}` (colour: rgb8, bgr8, rgba8, bgra8, mono8; depth: 16UC1 in millimetres, 32FC1 in metres)")]
    Encoding {
        role: &'static str,
        encoding: String,
    },
    #[error("{role} image {width}x{height} with step {step} needs {needed} bytes, has {got}")]
    Size {
        role: &'static str,
        width: u32,
        height: u32,
        step: u32,
        needed: usize,
        got: usize,
    },
}

fn rows<'a>(
    image: &'a super::msgs::Image,
    role: &'static str,
    bytes_per_pixel: usize,
) -> Result<impl Iterator<Item = &'a [u8]>, ConvertError> {
    let row = image.width as usize * bytes_per_pixel;
    let step = (image.step as usize).max(row);
    let needed = if image.height == 0 {
        0
    } else {
        step * (image.height as usize - 1) + row
    };
    if image.data.len() < needed || image.width == 0 || image.height == 0 {
        return Err(ConvertError::Size {
            role,
            width: image.width,
            height: image.height,
            step: image.step,
            needed,
            got: image.data.len(),
        });
    }
    Ok((0..image.height as usize).map(move |y| &image.data[y * step..y * step + row]))
}

/// The colour image of a `sensor_msgs/Image`.
pub fn colour_image(image: &super::msgs::Image) -> Result<RgbImage, ConvertError> {
    let (channels, order): (usize, [usize; 3]) = match image.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" => (1, [0, 0, 0]),
        other => {
            return Err(ConvertError::Encoding {
                role: "colour",
                encoding: other.into(),
            })
        }
    };
    let mut out = RgbImage::new(image.width, image.height);
    for (y, row) in rows(image, "colour", channels)?.enumerate() {
        for (x, px) in row.chunks_exact(channels).enumerate() {
            out.put_pixel(
                x as u32,
                y as u32,
                Rgb([px[order[0]], px[order[1]], px[order[2]]]),
            );
        }
    }
    Ok(out)
}

/// The depth image of a `sensor_msgs/Image` in lore's convention: u16 millimetres, 0 = missing (NaN,
/// infinite, non-positive or beyond 65.535 m).
pub fn depth_image(image: &super::msgs::Image) -> Result<DepthImage, ConvertError> {
    let big = image.is_bigendian != 0;
    let mut out = DepthImage::new(image.width, image.height);
    match image.encoding.as_str() {
        "16UC1" | "mono16" => {
            for (y, row) in rows(image, "depth", 2)?.enumerate() {
                for (x, px) in row.chunks_exact(2).enumerate() {
                    let b = [px[0], px[1]];
                    let mm = if big {
                        u16::from_be_bytes(b)
                    } else {
                        u16::from_le_bytes(b)
                    };
                    out.put_pixel(x as u32, y as u32, Luma([mm]));
                }
            }
        }
        "32FC1" => {
            for (y, row) in rows(image, "depth", 4)?.enumerate() {
                for (x, px) in row.chunks_exact(4).enumerate() {
                    let b = [px[0], px[1], px[2], px[3]];
                    let metres = if big {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    };
                    let mm = (metres * 1000.0).round();
                    let mm = if mm.is_finite() && mm > 0.0 && mm <= f32::from(u16::MAX) {
                        mm as u16
                    } else {
                        0
                    };
                    out.put_pixel(x as u32, y as u32, Luma([mm]));
                }
            }
        }
        other => {
            return Err(ConvertError::Encoding {
                role: "depth",
                encoding: other.into(),
            })
        }
    }
    Ok(out)
}

/// The frame region of a box (centre and size in pixels), rounded outwards and clipped to the frame;
/// `None` when nothing of it is inside.
pub fn region(bbox: &BoundingBox2D, width: u32, height: u32) -> Option<Region> {
    let cx = bbox.center.position.x;
    let cy = bbox.center.position.y;
    let (hw, hh) = (bbox.size_x.abs() / 2.0, bbox.size_y.abs() / 2.0);
    if ![cx, cy, hw, hh].iter().all(|v| v.is_finite()) {
        return None;
    }
    let x0 = (cx - hw).floor().clamp(0.0, f64::from(width)) as u32;
    let y0 = (cy - hh).floor().clamp(0.0, f64::from(height)) as u32;
    let x1 = (cx + hw).ceil().clamp(0.0, f64::from(width)) as u32;
    let y1 = (cy + hh).ceil().clamp(0.0, f64::from(height)) as u32;
    (x1 > x0 && y1 > y0).then_some(Region {
        x: x0,
        y: y0,
        width: x1 - x0,
        height: y1 - y0,
    })
}

/// The box of a region, for detections made from label images.
pub fn bbox_of(region: &Region) -> BoundingBox2D {
    BoundingBox2D {
        center: Pose2D {
            position: Point2D {
                x: f64::from(region.x) + f64::from(region.width) / 2.0,
                y: f64::from(region.y) + f64::from(region.height) / 2.0,
            },
            theta: 0.0,
        },
        size_x: f64::from(region.width),
        size_y: f64::from(region.height),
    }
}

/// Intersection over union of two regions.
pub fn iou(a: &Region, b: &Region) -> f64 {
    let x0 = a.x.max(b.x);
    let y0 = a.y.max(b.y);
    let x1 = (a.x + a.width).min(b.x + b.width);
    let y1 = (a.y + a.height).min(b.y + b.height);
    if x1 <= x0 || y1 <= y0 {
        return 0.0;
    }
    let inter = f64::from(x1 - x0) * f64::from(y1 - y0);
    let union =
        f64::from(a.width) * f64::from(a.height) + f64::from(b.width) * f64::from(b.height) - inter;
    inter / union
}

/// The id a detection goes by: its own, else its index in the array (detectors that leave `id` empty).
pub fn detection_id(detection: &Detection2D, index: usize) -> String {
    if detection.id.is_empty() {
        index.to_string()
    } else {
        detection.id.clone()
    }
}

fn hypothesis(class_id: String, score: f64) -> ObjectHypothesisWithPose {
    ObjectHypothesisWithPose {
        hypothesis: ObjectHypothesis { class_id, score },
        ..Default::default()
    }
}

/// The ranked hypotheses of one answer (docs/ros2.md, "Message conventions"): the category with its
/// calibrated confidence, `category/instance` with the instance confidence, the other ranked categories,
/// then `unknown` and `new_instance` with their probabilities `p_unknown` and `p_new_instance` (the flag is
/// set exactly when its probability is above one half), so every score is a probability.
pub fn hypotheses(answer: &pb::ClassifyResponse) -> Vec<ObjectHypothesisWithPose> {
    let mut out = Vec::new();
    if !answer.category.is_empty() {
        out.push(hypothesis(answer.category.clone(), answer.confidence));
        if !answer.instance.is_empty() {
            out.push(hypothesis(
                format!("{}/{}", answer.category, answer.instance),
                answer.instance_confidence,
            ));
        }
    }
    for scored in &answer.top_k {
        if scored.category != answer.category && !scored.category.is_empty() {
            out.push(hypothesis(scored.category.clone(), scored.confidence));
        }
    }
    if !answer.category.is_empty() {
        out.push(hypothesis(UNKNOWN_CLASS.into(), answer.p_unknown));
        out.push(hypothesis(NEW_INSTANCE_CLASS.into(), answer.p_new_instance));
    }
    out
}

/// The output message: the input header, each input detection with its id and box and lore's answer as
/// results. Detections lore did not answer (a box outside the frame) keep their input results.
pub fn output(
    input: &Detection2DArray,
    answers: &[(usize, pb::ClassifyResponse)],
) -> Detection2DArray {
    let mut detections: Vec<Detection2D> = input
        .detections
        .iter()
        .enumerate()
        .map(|(i, d)| Detection2D {
            header: if d.header == Header::default() {
                input.header.clone()
            } else {
                d.header.clone()
            },
            results: d.results.clone(),
            bbox: d.bbox,
            id: detection_id(d, i),
        })
        .collect();
    for (index, answer) in answers {
        if let Some(d) = detections.get_mut(*index) {
            d.results = hypotheses(answer);
        }
    }
    Detection2DArray {
        header: input.header.clone(),
        detections,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::Image;

    fn image(encoding: &str, width: u32, height: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            encoding: encoding.into(),
            width,
            height,
            step,
            data,
            ..Default::default()
        }
    }

    #[test]
    fn colour_orders_and_padding() {
        let bgr = image("bgr8", 2, 1, 8, vec![1, 2, 3, 4, 5, 6, 0, 0]);
        let rgb = colour_image(&bgr).unwrap();
        assert_eq!(rgb.get_pixel(0, 0).0, [3, 2, 1]);
        assert_eq!(rgb.get_pixel(1, 0).0, [6, 5, 4]);
        let mono = colour_image(&image("mono8", 1, 1, 1, vec![9])).unwrap();
        assert_eq!(mono.get_pixel(0, 0).0, [9, 9, 9]);
        assert!(matches!(
            colour_image(&image("yuv422", 1, 1, 2, vec![0, 0])),
            Err(ConvertError::Encoding { .. })
        ));
        assert!(matches!(
            colour_image(&image("rgb8", 2, 2, 6, vec![0; 6])),
            Err(ConvertError::Size { .. })
        ));
    }

    #[test]
    fn depth_units() {
        let mm = image("16UC1", 1, 1, 2, 1234u16.to_le_bytes().to_vec());
        assert_eq!(depth_image(&mm).unwrap().get_pixel(0, 0).0, [1234]);
        let mut data = 0.75f32.to_le_bytes().to_vec();
        data.extend(f32::NAN.to_le_bytes());
        let metres = image("32FC1", 2, 1, 8, data);
        let d = depth_image(&metres).unwrap();
        assert_eq!(d.get_pixel(0, 0).0, [750]);
        assert_eq!(d.get_pixel(1, 0).0, [0]);
    }

    #[test]
    fn boxes_are_clipped() {
        let bbox = BoundingBox2D {
            center: Pose2D {
                position: Point2D { x: 5.0, y: 10.0 },
                theta: 0.0,
            },
            size_x: 20.0,
            size_y: 10.0,
        };
        let r = region(&bbox, 100, 100).unwrap();
        assert_eq!((r.x, r.y, r.width, r.height), (0, 5, 15, 10));
        assert!(region(&bbox, 100, 3).is_none());
        let a = bbox_of(&r);
        assert_eq!(region(&a, 100, 100), Some(r));
        assert!((iou(&r, &r) - 1.0).abs() < 1e-12);
    }
}
