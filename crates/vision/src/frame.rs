//! Whole camera frames: cutting the objects out of one aligned RGB + depth frame, by the boxes a detector gave
//! or by the label image a segmentation module gave.
//!
//! Each object's depth crop is cut from the full depth frame over the same box as its RGB crop, as the crops
//! of the RGB-D Object Dataset were made (Lai, Bo, Ren & Fox, 2011), so a crop cut here is what a crop posted
//! on its own would have been and goes through the same preprocessing.

use std::collections::BTreeMap;
use std::fmt;

use ::image::{GrayImage, RgbImage};
use serde::{Deserialize, Serialize};

use super::image::{
    decode_depth, decode_labels, decode_rgb, Crop, DepthImage, ImageError, ImageInput, ImageRole,
    LabelImage, Limits,
};

/// A box in frame pixels, top-left origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Region {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl Region {
    fn right(&self) -> u64 {
        u64::from(self.x) + u64::from(self.width)
    }

    fn bottom(&self) -> u64 {
        u64::from(self.y) + u64::from(self.height)
    }
}

impl fmt::Display for Region {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}x{} at ({}, {})",
            self.width, self.height, self.x, self.y
        )
    }
}

/// Why a frame or its objects were rejected. Every variant is a client error with a stable code.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error("{role} frame is {width}x{height} but the rgb frame is {rgb_width}x{rgb_height}")]
    SizeMismatch {
        role: ImageRole,
        width: u32,
        height: u32,
        rgb_width: u32,
        rgb_height: u32,
    },
    #[error("box {index} ({region}) reaches outside the {width}x{height} frame")]
    OutsideFrame {
        index: usize,
        region: Region,
        width: u32,
        height: u32,
    },
    #[error("box {index} ({region}) is smaller than the minimum of {min_side}x{min_side}")]
    TooSmall {
        index: usize,
        region: Region,
        min_side: u32,
    },
    #[error("the frame has {count} objects, more than the {max} one request may carry")]
    TooManyObjects { count: usize, max: usize },
    #[error(
        "the frame names no object: give boxes, or a label image with at least one non-zero label"
    )]
    NoObjects,
}

impl FrameError {
    /// Stable identifier for API error bodies; never changes once published. Image errors keep the code of
    /// the crop errors they are.
    pub fn code(&self) -> &'static str {
        match self {
            FrameError::Image(e) => e.code(),
            FrameError::SizeMismatch { .. } => "frame_size_mismatch",
            FrameError::OutsideFrame { .. } => "box_outside_frame",
            FrameError::TooSmall { .. } => "box_too_small",
            FrameError::TooManyObjects { .. } => "too_many_objects",
            FrameError::NoObjects => "no_objects",
        }
    }
}

/// A whole camera frame, decoded, with depth and labels (when present) the same size as the RGB.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    rgb: RgbImage,
    depth: Option<DepthImage>,
    labels: Option<LabelImage>,
}

impl Frame {
    /// A frame from decoded images; depth and labels must be aligned with the RGB, pixel for pixel.
    pub fn new(
        rgb: RgbImage,
        depth: Option<DepthImage>,
        labels: Option<LabelImage>,
    ) -> Result<Self, FrameError> {
        let dims = rgb.dimensions();
        if let Some(d) = &depth {
            same_size(ImageRole::Depth, d.dimensions(), dims)?;
        }
        if let Some(l) = &labels {
            same_size(ImageRole::Labels, l.dimensions(), dims)?;
        }
        Ok(Frame { rgb, depth, labels })
    }

    pub fn rgb(&self) -> &RgbImage {
        &self.rgb
    }

    pub fn depth(&self) -> Option<&DepthImage> {
        self.depth.as_ref()
    }

    pub fn labels(&self) -> Option<&LabelImage> {
        self.labels.as_ref()
    }

    pub fn width(&self) -> u32 {
        self.rgb.width()
    }

    pub fn height(&self) -> u32 {
        self.rgb.height()
    }
}

fn same_size(role: ImageRole, got: (u32, u32), rgb: (u32, u32)) -> Result<(), FrameError> {
    if got != rgb {
        return Err(FrameError::SizeMismatch {
            role,
            width: got.0,
            height: got.1,
            rgb_width: rgb.0,
            rgb_height: rgb.1,
        });
    }
    Ok(())
}

/// Decodes and validates a frame: each image within `limits`, depth and labels the size of the RGB. The
/// sizes are compared before the label image is decoded, so a mismatched upload costs one decode less.
pub fn decode_frame(
    rgb: &ImageInput,
    depth: Option<&ImageInput>,
    labels: Option<&ImageInput>,
    limits: &Limits,
) -> Result<Frame, FrameError> {
    let rgb = decode_rgb(rgb, limits)?;
    let dims = rgb.dimensions();
    let depth = depth
        .map(|d| -> Result<DepthImage, FrameError> {
            let d = decode_depth(d, limits)?;
            same_size(ImageRole::Depth, d.dimensions(), dims)?;
            Ok(d)
        })
        .transpose()?;
    let labels = labels
        .map(|l| decode_labels(l, limits).map_err(FrameError::from))
        .transpose()?;
    Frame::new(rgb, depth, labels)
}

/// One object cut out of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameObject {
    /// Its position among the request's boxes, or among the frame's labels in ascending order.
    pub index: usize,
    pub region: Region,
    /// The label whose pixels make its mask, when the frame came with a label image.
    pub label: Option<u16>,
    /// The RGB crop, the depth crop over the same box (left out when the box holds no measurement at all)
    /// and the mask of its label.
    pub crop: Crop,
}

/// Cuts the objects out of a frame.
///
/// With `boxes`, one object per box, in order; a label image, when present, gives each box the mask of the
/// label most of the box's labelled pixels carry. Without boxes, one object per distinct non-zero label of
/// the label image, in ascending label order, boxed by its bounding box (grown to `limits.min_side` where
/// the segmentation found a smaller blob, so a speck is answered rather than refused).
pub fn cut_objects(
    frame: &Frame,
    boxes: &[Region],
    max_objects: usize,
    limits: &Limits,
) -> Result<Vec<FrameObject>, FrameError> {
    let targets: Vec<(Region, Option<u16>)> = if boxes.is_empty() {
        let labels = frame.labels().ok_or(FrameError::NoObjects)?;
        let found = label_boxes(labels);
        if found.len() > max_objects {
            return Err(FrameError::TooManyObjects {
                count: found.len(),
                max: max_objects,
            });
        }
        found
            .into_iter()
            .map(|(label, region)| {
                (
                    grown(region, limits.min_side, frame.width(), frame.height()),
                    Some(label),
                )
            })
            .collect()
    } else {
        if boxes.len() > max_objects {
            return Err(FrameError::TooManyObjects {
                count: boxes.len(),
                max: max_objects,
            });
        }
        for (index, region) in boxes.iter().enumerate() {
            check_box(index, region, frame, limits)?;
        }
        boxes
            .iter()
            .map(|region| {
                let label = frame.labels().and_then(|l| dominant_label(l, region));
                (*region, label)
            })
            .collect()
    };
    if targets.is_empty() {
        return Err(FrameError::NoObjects);
    }
    targets
        .into_iter()
        .enumerate()
        .map(|(index, (region, label))| {
            let crop = cut(frame, &region, label, limits)?;
            Ok(FrameObject {
                index,
                region,
                label,
                crop,
            })
        })
        .collect()
}

fn check_box(
    index: usize,
    region: &Region,
    frame: &Frame,
    limits: &Limits,
) -> Result<(), FrameError> {
    if region.right() > u64::from(frame.width()) || region.bottom() > u64::from(frame.height()) {
        return Err(FrameError::OutsideFrame {
            index,
            region: *region,
            width: frame.width(),
            height: frame.height(),
        });
    }
    if region.width < limits.min_side || region.height < limits.min_side {
        return Err(FrameError::TooSmall {
            index,
            region: *region,
            min_side: limits.min_side,
        });
    }
    Ok(())
}

/// The bounding box of every non-zero label.
fn label_boxes(labels: &LabelImage) -> BTreeMap<u16, Region> {
    let mut extents: BTreeMap<u16, [u32; 4]> = BTreeMap::new();
    for (x, y, value) in labels.enumerate_pixels() {
        let label = value.0[0];
        if label == 0 {
            continue;
        }
        let e = extents.entry(label).or_insert([x, y, x, y]);
        e[0] = e[0].min(x);
        e[1] = e[1].min(y);
        e[2] = e[2].max(x);
        e[3] = e[3].max(y);
    }
    extents
        .into_iter()
        .map(|(label, [x0, y0, x1, y1])| {
            (
                label,
                Region {
                    x: x0,
                    y: y0,
                    width: x1 - x0 + 1,
                    height: y1 - y0 + 1,
                },
            )
        })
        .collect()
}

/// The region grown about its centre to at least `min_side` a side, kept inside the frame.
fn grown(region: Region, min_side: u32, frame_width: u32, frame_height: u32) -> Region {
    let (x, width) = grow_axis(region.x, region.width, min_side, frame_width);
    let (y, height) = grow_axis(region.y, region.height, min_side, frame_height);
    Region {
        x,
        y,
        width,
        height,
    }
}

fn grow_axis(start: u32, len: u32, min_len: u32, frame_len: u32) -> (u32, u32) {
    if len >= min_len {
        return (start, len);
    }
    let len_new = min_len.min(frame_len);
    let centre = start + len / 2;
    let start_new = centre.saturating_sub(len_new / 2).min(frame_len - len_new);
    (start_new, len_new)
}

/// The non-zero label covering most of the box, if any pixel of it is labelled.
fn dominant_label(labels: &LabelImage, region: &Region) -> Option<u16> {
    let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
    for y in region.y..region.y + region.height {
        for x in region.x..region.x + region.width {
            let label = labels.get_pixel(x, y).0[0];
            if label != 0 {
                *counts.entry(label).or_default() += 1;
            }
        }
    }
    // Ties go to the lower label, so the choice does not depend on map order.
    counts
        .into_iter()
        .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
        .map(|(label, _)| label)
}

fn cut(
    frame: &Frame,
    region: &Region,
    label: Option<u16>,
    limits: &Limits,
) -> Result<Crop, FrameError> {
    let (x, y, w, h) = (region.x, region.y, region.width, region.height);
    let rgb = ::image::imageops::crop_imm(frame.rgb(), x, y, w, h).to_image();
    let depth = frame
        .depth()
        .map(|d| ::image::imageops::crop_imm(d, x, y, w, h).to_image())
        // A box over a surface too near, too dark or too shiny for the sensor has no measurement at all; the
        // object is then answered from its colour alone, as a crop posted without depth would be.
        .filter(|d| d.as_raw().iter().any(|&v| v != 0));
    let mask = match (frame.labels(), label) {
        (Some(labels), Some(label)) => Some(GrayImage::from_fn(w, h, |cx, cy| {
            let on = labels.get_pixel(x + cx, y + cy).0[0] == label;
            ::image::Luma([if on { 255 } else { 0 }])
        })),
        _ => None,
    };
    Ok(Crop::new(rgb, depth, mask, limits)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::image::{ImageBuffer, Luma, Rgb};

    fn frame(width: u32, height: u32) -> Frame {
        let rgb = RgbImage::from_fn(width, height, |x, y| Rgb([x as u8, y as u8, 7]));
        let depth = DepthImage::from_fn(width, height, |x, _| Luma([if x < 10 { 0 } else { 800 }]));
        Frame::new(rgb, Some(depth), None).unwrap()
    }

    fn region(x: u32, y: u32, width: u32, height: u32) -> Region {
        Region {
            x,
            y,
            width,
            height,
        }
    }

    #[test]
    fn boxes_cut_rgb_and_depth_over_the_same_pixels() {
        let f = frame(64, 48);
        let objects = cut_objects(&f, &[region(20, 10, 16, 12)], 8, &Limits::default()).unwrap();
        assert_eq!(objects.len(), 1);
        let crop = &objects[0].crop;
        assert_eq!((crop.width(), crop.height()), (16, 12));
        assert_eq!(crop.rgb().get_pixel(0, 0), &Rgb([20, 10, 7]));
        assert_eq!(crop.rgb().get_pixel(15, 11), &Rgb([35, 21, 7]));
        assert_eq!(crop.depth().unwrap().get_pixel(0, 0).0[0], 800);
        assert!(crop.mask().is_none());
    }

    #[test]
    fn a_box_without_any_depth_measurement_is_cut_without_depth() {
        let f = frame(64, 48);
        let objects = cut_objects(&f, &[region(0, 0, 10, 10)], 8, &Limits::default()).unwrap();
        assert!(objects[0].crop.depth().is_none());
    }

    #[test]
    fn boxes_are_checked_against_the_frame_and_the_limits() {
        let f = frame(64, 48);
        let limits = Limits::default();
        let outside = cut_objects(&f, &[region(0, 0, 8, 8), region(60, 0, 8, 8)], 8, &limits);
        assert!(matches!(
            outside,
            Err(FrameError::OutsideFrame { index: 1, .. })
        ));
        assert_eq!(outside.unwrap_err().code(), "box_outside_frame");
        // Coordinates near u32::MAX must not wrap around into the frame.
        let wrapping = cut_objects(&f, &[region(u32::MAX, 0, 8, 8)], 8, &limits);
        assert_eq!(wrapping.unwrap_err().code(), "box_outside_frame");
        let small = cut_objects(&f, &[region(0, 0, 4, 20)], 8, &limits);
        assert_eq!(small.unwrap_err().code(), "box_too_small");
        let many = cut_objects(&f, &[region(0, 0, 8, 8); 3], 2, &limits);
        assert_eq!(
            many.unwrap_err(),
            FrameError::TooManyObjects { count: 3, max: 2 }
        );
        assert_eq!(
            cut_objects(&f, &[], 8, &limits).unwrap_err(),
            FrameError::NoObjects
        );
    }

    #[test]
    fn depth_and_labels_must_be_aligned_with_the_rgb() {
        let rgb = RgbImage::new(32, 32);
        let depth = DepthImage::new(32, 30);
        let err = Frame::new(rgb.clone(), Some(depth), None).unwrap_err();
        assert_eq!(err.code(), "frame_size_mismatch");
        let labels: LabelImage = ImageBuffer::new(31, 32);
        let err = Frame::new(rgb, None, Some(labels)).unwrap_err();
        assert_eq!(err.code(), "frame_size_mismatch");
    }

    #[test]
    fn a_label_image_gives_one_object_per_label_with_its_mask() {
        let labels: LabelImage = ImageBuffer::from_fn(64, 48, |x, y| {
            Luma([match (x, y) {
                (10..=29, 5..=24) => 3,
                (40..=59, 20..=39) => 9,
                (0, 0) => 5, // a one-pixel blob
                _ => 0,
            }])
        });
        let rgb = RgbImage::new(64, 48);
        let f = Frame::new(rgb, None, Some(labels)).unwrap();
        let objects = cut_objects(&f, &[], 8, &Limits::default()).unwrap();
        let found: Vec<(Option<u16>, Region)> =
            objects.iter().map(|o| (o.label, o.region)).collect();
        assert_eq!(
            found,
            vec![
                (Some(3), region(10, 5, 20, 20)),
                (Some(5), region(0, 0, 8, 8)),
                (Some(9), region(40, 20, 20, 20)),
            ]
        );
        let mask = objects[1].crop.mask().unwrap();
        assert_eq!(mask.get_pixel(0, 0).0[0], 255);
        assert_eq!(mask.get_pixel(1, 0).0[0], 0);
        let too_many = cut_objects(&f, &[], 2, &Limits::default()).unwrap_err();
        assert_eq!(too_many.code(), "too_many_objects");
    }

    #[test]
    fn a_box_over_a_label_image_takes_the_mask_of_its_main_label() {
        let labels: LabelImage = ImageBuffer::from_fn(64, 48, |x, _| {
            Luma([match x {
                0..=19 => 1,
                20..=23 => 2,
                _ => 0,
            }])
        });
        let f = Frame::new(RgbImage::new(64, 48), None, Some(labels)).unwrap();
        let objects = cut_objects(
            &f,
            &[region(10, 0, 20, 20), region(40, 0, 10, 10)],
            8,
            &Limits::default(),
        )
        .unwrap();
        assert_eq!(objects[0].label, Some(1));
        let mask = objects[0].crop.mask().unwrap();
        assert_eq!(mask.get_pixel(9, 0).0[0], 255);
        assert_eq!(mask.get_pixel(10, 0).0[0], 0);
        // A box over no labelled pixel has no mask rather than an empty one.
        assert_eq!(objects[1].label, None);
        assert!(objects[1].crop.mask().is_none());
    }

    #[test]
    fn label_images_decode_from_8_and_16_bit_raw_buffers() {
        let limits = Limits::default();
        let narrow = ImageInput::Raw {
            width: 8,
            height: 8,
            channels: 1,
            data: vec![4; 64],
        };
        assert_eq!(
            decode_labels(&narrow, &limits).unwrap().get_pixel(0, 0).0[0],
            4
        );
        let wide = ImageInput::Raw {
            width: 8,
            height: 8,
            channels: 1,
            data: [0x01u8, 0x02].repeat(64),
        };
        assert_eq!(
            decode_labels(&wide, &limits).unwrap().get_pixel(7, 7).0[0],
            0x0201
        );
        let wrong = ImageInput::Raw {
            width: 8,
            height: 8,
            channels: 1,
            data: vec![0; 65],
        };
        assert_eq!(
            decode_labels(&wrong, &limits).unwrap_err().code(),
            "invalid_image"
        );
    }
}
