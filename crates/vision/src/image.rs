//! Input decoding and validation for RGB-D crops.
//!
//! Everything a client sends passes through here before any pixel is processed, so every rule that
//! protects the service (size limits, bit depths, matching sizes) is enforced in one place and
//! reported as a typed [`ImageError`] with a stable machine-readable code.

use std::fmt;
use std::io::Cursor;

use ::image::{
    ColorType, DynamicImage, GrayImage, ImageBuffer, ImageDecoder, ImageFormat, ImageReader, Luma,
    RgbImage,
};
use bytes::Bytes;
use serde::{Deserialize, Serialize};

/// A 16-bit depth map in millimetres; 0 marks a missing measurement.
pub type DepthImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// Which image of a crop (or of a whole frame) an error or an input refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageRole {
    Rgb,
    Depth,
    Mask,
    /// A frame's label image: one value per object.
    Labels,
}

impl fmt::Display for ImageRole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ImageRole::Rgb => "rgb",
            ImageRole::Depth => "depth",
            ImageRole::Mask => "mask",
            ImageRole::Labels => "labels",
        })
    }
}

/// One image as a client sends it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ImageInput {
    /// A PNG or JPEG file (depth and mask: PNG only, since JPEG artefacts corrupt both).
    Encoded(Bytes),
    /// An unencoded pixel buffer, row-major, channels interleaved. RGB accepts 1 (grey), 3 or 4
    /// (RGBA, alpha dropped) channels of u8; depth takes 1 channel of little-endian u16; a mask 1
    /// channel of u8.
    Raw {
        width: u32,
        height: u32,
        channels: u8,
        data: Vec<u8>,
    },
}

impl ImageInput {
    /// Convenience for callers holding an encoded file in a `Vec`.
    pub fn encoded(bytes: impl Into<Bytes>) -> Self {
        ImageInput::Encoded(bytes.into())
    }
}

/// Size limits checked against the image header before any pixel is decoded.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct Limits {
    pub max_width: u32,
    pub max_height: u32,
    /// Bound on width × height, so a caller who raises the side limits for long thin images
    /// still cannot ask for an unbounded allocation.
    pub max_pixels: u64,
    /// Smallest accepted width and height: below this the 5×5 and 3×3 filters have no interior.
    pub min_side: u32,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_width: 4096,
            max_height: 4096,
            max_pixels: 4096 * 4096,
            min_side: 8,
        }
    }
}

impl Limits {
    fn check(&self, role: ImageRole, width: u32, height: u32) -> Result<(), ImageError> {
        let pixels = u64::from(width) * u64::from(height);
        if width > self.max_width || height > self.max_height || pixels > self.max_pixels {
            return Err(ImageError::TooLarge {
                role,
                width,
                height,
                max_width: self.max_width,
                max_height: self.max_height,
                max_pixels: self.max_pixels,
            });
        }
        if width < self.min_side || height < self.min_side {
            return Err(ImageError::TooSmall {
                role,
                width,
                height,
                min_side: self.min_side,
            });
        }
        Ok(())
    }

    /// Decoder-side limits, so that even a header that lies about its size cannot make the
    /// decoder allocate more than the largest image we accept (16-bit RGBA is the widest layout a
    /// decoder may produce before we reject it).
    fn decoder_limits(&self) -> ::image::Limits {
        let mut limits = ::image::Limits::default();
        limits.max_image_width = Some(self.max_width);
        limits.max_image_height = Some(self.max_height);
        limits.max_alloc = Some(self.max_pixels.saturating_mul(8).saturating_add(1 << 20));
        limits
    }
}

/// Why an input was rejected. Every variant is a client error; [`ImageError::code`] gives a
/// stable identifier for API responses.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    #[error("invalid {role} image: {reason}")]
    Invalid { role: ImageRole, reason: String },
    #[error(
        "{role} image is {width}x{height}, over the limit of {max_width}x{max_height} \
         and {max_pixels} pixels"
    )]
    TooLarge {
        role: ImageRole,
        width: u32,
        height: u32,
        max_width: u32,
        max_height: u32,
        max_pixels: u64,
    },
    #[error("{role} image is {width}x{height}, smaller than the minimum of {min_side}x{min_side}")]
    TooSmall {
        role: ImageRole,
        width: u32,
        height: u32,
        min_side: u32,
    },
    #[error("{role} image is {width}x{height} but the rgb image is {rgb_width}x{rgb_height}")]
    SizeMismatch {
        role: ImageRole,
        width: u32,
        height: u32,
        rgb_width: u32,
        rgb_height: u32,
    },
    #[error("depth image has no valid measurement (every pixel is 0)")]
    EmptyDepth,
    #[error("mask image marks no pixel as object (every pixel is 0)")]
    EmptyMask,
    #[error("invalid preprocessing options: {0}")]
    InvalidOptions(String),
}

impl ImageError {
    /// Stable identifier for API error bodies; never changes once published.
    pub fn code(&self) -> &'static str {
        match self {
            ImageError::Invalid { .. } => "invalid_image",
            ImageError::TooLarge { .. } => "image_too_large",
            ImageError::TooSmall { .. } => "image_too_small",
            ImageError::SizeMismatch { .. } => "size_mismatch",
            ImageError::EmptyDepth => "empty_depth",
            ImageError::EmptyMask => "empty_mask",
            ImageError::InvalidOptions(_) => "invalid_options",
        }
    }

    fn invalid(role: ImageRole, reason: impl Into<String>) -> Self {
        ImageError::Invalid {
            role,
            reason: reason.into(),
        }
    }
}

/// A validated crop: RGB, optional depth and optional mask, all of the same size.
#[derive(Debug, Clone, PartialEq)]
pub struct Crop {
    rgb: RgbImage,
    depth: Option<DepthImage>,
    mask: Option<GrayImage>,
}

impl Crop {
    /// Builds a crop from already decoded images, applying the same rules as [`decode_crop`].
    /// The mask is normalised to 0 / 255.
    pub fn new(
        rgb: RgbImage,
        depth: Option<DepthImage>,
        mask: Option<GrayImage>,
        limits: &Limits,
    ) -> Result<Self, ImageError> {
        let (w, h) = rgb.dimensions();
        limits.check(ImageRole::Rgb, w, h)?;
        if let Some(d) = &depth {
            same_size(ImageRole::Depth, d.dimensions(), (w, h))?;
            if d.as_raw().iter().all(|&v| v == 0) {
                return Err(ImageError::EmptyDepth);
            }
        }
        let mask = match mask {
            Some(mut m) => {
                same_size(ImageRole::Mask, m.dimensions(), (w, h))?;
                let mut any = false;
                for v in m.iter_mut() {
                    any |= *v != 0;
                    *v = if *v != 0 { 255 } else { 0 };
                }
                if !any {
                    return Err(ImageError::EmptyMask);
                }
                Some(m)
            }
            None => None,
        };
        Ok(Crop { rgb, depth, mask })
    }

    pub fn rgb(&self) -> &RgbImage {
        &self.rgb
    }

    pub fn depth(&self) -> Option<&DepthImage> {
        self.depth.as_ref()
    }

    /// Object pixels are 255, background 0.
    pub fn mask(&self) -> Option<&GrayImage> {
        self.mask.as_ref()
    }

    pub fn width(&self) -> u32 {
        self.rgb.width()
    }

    pub fn height(&self) -> u32 {
        self.rgb.height()
    }
}

fn same_size(role: ImageRole, got: (u32, u32), rgb: (u32, u32)) -> Result<(), ImageError> {
    if got != rgb {
        return Err(ImageError::SizeMismatch {
            role,
            width: got.0,
            height: got.1,
            rgb_width: rgb.0,
            rgb_height: rgb.1,
        });
    }
    Ok(())
}

/// Decodes and validates a crop. Sizes are checked against `limits` from the headers before any
/// pixel data is decoded.
pub fn decode_crop(
    rgb: &ImageInput,
    depth: Option<&ImageInput>,
    mask: Option<&ImageInput>,
    limits: &Limits,
) -> Result<Crop, ImageError> {
    let rgb = decode_rgb(rgb, limits)?;
    let dims = rgb.dimensions();
    let depth = depth
        .map(|d| {
            // Checking the size before decoding the others avoids decoding a file we will reject.
            decode_depth(d, limits).and_then(|d| {
                same_size(ImageRole::Depth, d.dimensions(), dims)?;
                Ok(d)
            })
        })
        .transpose()?;
    let mask = mask.map(|m| decode_mask(m, limits)).transpose()?;
    Crop::new(rgb, depth, mask, limits)
}

/// Decodes one RGB image (PNG or JPEG, 8 bits per channel; grey and RGBA are converted).
pub fn decode_rgb(input: &ImageInput, limits: &Limits) -> Result<RgbImage, ImageError> {
    let role = ImageRole::Rgb;
    match input {
        ImageInput::Encoded(bytes) => {
            let img = decode_encoded(
                role,
                bytes,
                &[ImageFormat::Png, ImageFormat::Jpeg],
                limits,
                |c| {
                    matches!(
                        c,
                        ColorType::L8 | ColorType::La8 | ColorType::Rgb8 | ColorType::Rgba8
                    )
                },
                "8 bits per channel",
            )?;
            Ok(match img {
                DynamicImage::ImageRgb8(i) => i,
                other => other.to_rgb8(),
            })
        }
        ImageInput::Raw {
            width,
            height,
            channels,
            data,
        } => {
            let (w, h, c) = (*width, *height, *channels);
            if !matches!(c, 1 | 3 | 4) {
                return Err(ImageError::invalid(
                    role,
                    format!("raw buffer has {c} channels, expected 1, 3 or 4"),
                ));
            }
            check_raw(role, w, h, usize::from(c), data.len(), limits)?;
            let out: Vec<u8> = match c {
                3 => data.clone(),
                1 => data.iter().flat_map(|&g| [g, g, g]).collect(),
                _ => data
                    .chunks_exact(4)
                    .flat_map(|p| [p[0], p[1], p[2]])
                    .collect(),
            };
            RgbImage::from_raw(w, h, out)
                .ok_or_else(|| ImageError::invalid(role, "raw buffer does not match its size"))
        }
    }
}

/// Decodes a depth map (16-bit grey PNG, or raw little-endian u16).
pub fn decode_depth(input: &ImageInput, limits: &Limits) -> Result<DepthImage, ImageError> {
    let role = ImageRole::Depth;
    let img = match input {
        ImageInput::Encoded(bytes) => {
            let img = decode_encoded(
                role,
                bytes,
                &[ImageFormat::Png],
                limits,
                |c| c == ColorType::L16,
                "16-bit greyscale",
            )?;
            match img {
                DynamicImage::ImageLuma16(i) => i,
                _ => return Err(ImageError::invalid(role, "expected 16-bit greyscale")),
            }
        }
        ImageInput::Raw {
            width,
            height,
            channels,
            data,
        } => {
            if *channels != 1 {
                return Err(ImageError::invalid(
                    role,
                    format!("raw depth has {channels} channels, expected 1 (u16 little-endian)"),
                ));
            }
            check_raw(role, *width, *height, 2, data.len(), limits)?;
            let values = data
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect();
            DepthImage::from_raw(*width, *height, values)
                .ok_or_else(|| ImageError::invalid(role, "raw buffer does not match its size"))?
        }
    };
    Ok(img)
}

/// Decodes a mask: non-zero is object. A PNG of 8-bit (or fewer, e.g. 1-bit) channels; for colour PNGs any
/// non-zero colour channel counts, alpha is ignored. A 16-bit PNG is refused: it is what a depth image
/// looks like, so one posted as a mask is most likely a mix-up, and binarising it would hide that.
pub fn decode_mask(input: &ImageInput, limits: &Limits) -> Result<GrayImage, ImageError> {
    let role = ImageRole::Mask;
    match input {
        ImageInput::Encoded(bytes) => {
            let eight_bit = |c: ColorType| c.bits_per_pixel() == 8 * u16::from(c.channel_count());
            let img = decode_encoded(
                role,
                bytes,
                &[ImageFormat::Png],
                limits,
                eight_bit,
                "an 8-bit or 1-bit PNG",
            )?;
            let (w, h) = (img.width(), img.height());
            let bin: Vec<u8> = match &img {
                DynamicImage::ImageLuma8(i) => i.as_raw().iter().map(|&v| nz(v != 0)).collect(),
                DynamicImage::ImageLumaA8(i) => {
                    i.as_raw().chunks_exact(2).map(|p| nz(p[0] != 0)).collect()
                }
                DynamicImage::ImageRgb8(i) => i
                    .as_raw()
                    .chunks_exact(3)
                    .map(|p| nz(p.iter().any(|&v| v != 0)))
                    .collect(),
                DynamicImage::ImageRgba8(i) => i
                    .as_raw()
                    .chunks_exact(4)
                    .map(|p| nz(p[..3].iter().any(|&v| v != 0)))
                    .collect(),
                other => other
                    .to_rgb8()
                    .as_raw()
                    .chunks_exact(3)
                    .map(|p| nz(p.iter().any(|&v| v != 0)))
                    .collect(),
            };
            GrayImage::from_raw(w, h, bin)
                .ok_or_else(|| ImageError::invalid(role, "decoded mask does not match its size"))
        }
        ImageInput::Raw {
            width,
            height,
            channels,
            data,
        } => {
            if *channels != 1 {
                return Err(ImageError::invalid(
                    role,
                    format!("raw mask has {channels} channels, expected 1"),
                ));
            }
            check_raw(role, *width, *height, 1, data.len(), limits)?;
            GrayImage::from_raw(*width, *height, data.clone())
                .ok_or_else(|| ImageError::invalid(role, "raw buffer does not match its size"))
        }
    }
}

/// A label image: 0 is background, every other value one object.
pub type LabelImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// Decodes a frame's label image, as a segmentation module gives it: an 8- or 16-bit greyscale PNG, or a raw
/// one-channel buffer of u8 values (width × height bytes) or little-endian u16 values (twice that). Labels
/// are identities, not intensities, so 8-bit values are kept as they are rather than scaled to 16 bits.
pub fn decode_labels(input: &ImageInput, limits: &Limits) -> Result<LabelImage, ImageError> {
    let role = ImageRole::Labels;
    match input {
        ImageInput::Encoded(bytes) => {
            let img = decode_encoded(
                role,
                bytes,
                &[ImageFormat::Png],
                limits,
                |c| matches!(c, ColorType::L8 | ColorType::L16),
                "8- or 16-bit greyscale",
            )?;
            let (w, h) = (img.width(), img.height());
            let values: Vec<u16> = match img {
                DynamicImage::ImageLuma8(i) => i.into_raw().into_iter().map(u16::from).collect(),
                DynamicImage::ImageLuma16(i) => i.into_raw(),
                _ => return Err(ImageError::invalid(role, "expected 8- or 16-bit greyscale")),
            };
            LabelImage::from_raw(w, h, values)
                .ok_or_else(|| ImageError::invalid(role, "decoded labels do not match their size"))
        }
        ImageInput::Raw {
            width,
            height,
            channels,
            data,
        } => {
            if *channels != 1 {
                return Err(ImageError::invalid(
                    role,
                    format!(
                        "raw labels have {channels} channels, expected 1 (u8 or u16 little-endian)"
                    ),
                ));
            }
            let pixels = u64::from(*width) * u64::from(*height);
            let wide = data.len() as u64 == pixels * 2;
            check_raw(
                role,
                *width,
                *height,
                if wide { 2 } else { 1 },
                data.len(),
                limits,
            )?;
            let values: Vec<u16> = if wide {
                data.chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]]))
                    .collect()
            } else {
                data.iter().map(|&v| u16::from(v)).collect()
            };
            LabelImage::from_raw(*width, *height, values)
                .ok_or_else(|| ImageError::invalid(role, "raw buffer does not match its size"))
        }
    }
}

fn nz(on: bool) -> u8 {
    if on {
        255
    } else {
        0
    }
}

fn check_raw(
    role: ImageRole,
    width: u32,
    height: u32,
    bytes_per_pixel: usize,
    len: usize,
    limits: &Limits,
) -> Result<(), ImageError> {
    limits.check(role, width, height)?;
    // The limits above bound width × height, so this cannot overflow on 64-bit targets; checked
    // arithmetic keeps 32-bit targets honest too.
    let expected = (width as usize)
        .checked_mul(height as usize)
        .and_then(|p| p.checked_mul(bytes_per_pixel));
    match expected {
        Some(n) if n == len => Ok(()),
        Some(n) => Err(ImageError::invalid(
            role,
            format!("raw buffer has {len} bytes, expected {n} for {width}x{height}"),
        )),
        None => Err(ImageError::invalid(role, "raw buffer size overflows")),
    }
}

fn decode_encoded(
    role: ImageRole,
    bytes: &[u8],
    formats: &[ImageFormat],
    limits: &Limits,
    accept: impl Fn(ColorType) -> bool,
    expected: &str,
) -> Result<DynamicImage, ImageError> {
    let reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| ImageError::invalid(role, e.to_string()))?;
    let format = reader.format().filter(|f| formats.contains(f));
    let Some(format) = format else {
        let names: Vec<&str> = formats.iter().map(|f| f.extensions_str()[0]).collect();
        return Err(ImageError::invalid(
            role,
            format!("not a recognised {} file", names.join(" or ")),
        ));
    };
    let mut decoder = reader
        .into_decoder()
        .map_err(|e| map_decode(role, e, limits, None))?;
    let (w, h) = decoder.dimensions();
    limits.check(role, w, h)?;
    decoder
        .set_limits(limits.decoder_limits())
        .map_err(|e| map_decode(role, e, limits, Some((w, h))))?;
    let color = decoder.color_type();
    if !accept(color) {
        return Err(ImageError::invalid(
            role,
            format!("pixel format {color:?} is not supported, expected {expected}"),
        ));
    }
    if format == ImageFormat::Jpeg && !jpeg_complete(bytes) {
        // The JPEG decoder fills a truncated scan with grey instead of failing, which would let a
        // cut-off upload through as a plausible but wrong image.
        return Err(ImageError::invalid(
            role,
            "truncated JPEG (no end-of-image marker)",
        ));
    }
    DynamicImage::from_decoder(decoder).map_err(|e| map_decode(role, e, limits, Some((w, h))))
}

/// True when the JPEG ends with an end-of-image marker, allowing a little trailing padding that
/// some encoders append.
fn jpeg_complete(bytes: &[u8]) -> bool {
    let tail = &bytes[bytes.len().saturating_sub(64)..];
    tail.windows(2).any(|w| w == [0xFF, 0xD9])
}

/// Decoder failures are malformed input, except when the decoder hit its allocation limit, which
/// means the image would need more memory than the limits allow.
fn map_decode(
    role: ImageRole,
    e: ::image::ImageError,
    limits: &Limits,
    dims: Option<(u32, u32)>,
) -> ImageError {
    match (e, dims) {
        (::image::ImageError::Limits(_), Some((width, height))) => ImageError::TooLarge {
            role,
            width,
            height,
            max_width: limits.max_width,
            max_height: limits.max_height,
            max_pixels: limits.max_pixels,
        },
        (other, _) => ImageError::invalid(role, other.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::image::{ImageEncoder, Rgb};

    fn png_rgb(w: u32, h: u32) -> Vec<u8> {
        let img = RgbImage::from_fn(w, h, |x, y| Rgb([x as u8, y as u8, 7]));
        let mut out = Vec::new();
        ::image::codecs::png::PngEncoder::new(&mut out)
            .write_image(img.as_raw(), w, h, ::image::ExtendedColorType::Rgb8)
            .unwrap();
        out
    }

    fn png_gray16(w: u32, h: u32, f: impl Fn(u32, u32) -> u16) -> Vec<u8> {
        let img = DepthImage::from_fn(w, h, |x, y| Luma([f(x, y)]));
        let bytes: Vec<u8> = img.as_raw().iter().flat_map(|v| v.to_ne_bytes()).collect();
        let mut out = Vec::new();
        ::image::codecs::png::PngEncoder::new(&mut out)
            .write_image(&bytes, w, h, ::image::ExtendedColorType::L16)
            .unwrap();
        out
    }

    fn png_gray8(w: u32, h: u32, f: impl Fn(u32, u32) -> u8) -> Vec<u8> {
        let img = GrayImage::from_fn(w, h, |x, y| Luma([f(x, y)]));
        let mut out = Vec::new();
        ::image::codecs::png::PngEncoder::new(&mut out)
            .write_image(img.as_raw(), w, h, ::image::ExtendedColorType::L8)
            .unwrap();
        out
    }

    fn enc(v: Vec<u8>) -> ImageInput {
        ImageInput::encoded(v)
    }

    fn code(r: Result<Crop, ImageError>) -> &'static str {
        r.expect_err("expected a rejection").code()
    }

    #[test]
    fn accepts_valid_crop_with_depth_and_mask() {
        let l = Limits::default();
        let crop = decode_crop(
            &enc(png_rgb(20, 10)),
            Some(&enc(png_gray16(20, 10, |x, _| 500 + x as u16))),
            Some(&enc(png_gray8(20, 10, |x, _| u8::from(x > 5)))),
            &l,
        )
        .unwrap();
        assert_eq!((crop.width(), crop.height()), (20, 10));
        assert_eq!(crop.depth().unwrap().get_pixel(3, 0)[0], 503);
        assert_eq!(crop.mask().unwrap().get_pixel(6, 0)[0], 255);
        assert_eq!(crop.mask().unwrap().get_pixel(5, 0)[0], 0);
    }

    #[test]
    fn rejects_garbage_and_truncated_files() {
        let l = Limits::default();
        assert_eq!(
            code(decode_crop(&enc(vec![1, 2, 3]), None, None, &l)),
            "invalid_image"
        );
        let png = png_rgb(40, 40);
        let cut = png[..png.len() / 2].to_vec();
        assert_eq!(
            code(decode_crop(&enc(cut), None, None, &l)),
            "invalid_image"
        );
        let mut jpg = Vec::new();
        ::image::codecs::jpeg::JpegEncoder::new(&mut jpg)
            .write_image(
                RgbImage::from_pixel(40, 40, Rgb([9, 99, 199])).as_raw(),
                40,
                40,
                ::image::ExtendedColorType::Rgb8,
            )
            .unwrap();
        assert!(decode_crop(&enc(jpg.clone()), None, None, &l).is_ok());
        let cut = jpg[..jpg.len() * 2 / 3].to_vec();
        assert_eq!(
            code(decode_crop(&enc(cut), None, None, &l)),
            "invalid_image"
        );
        assert_eq!(
            code(decode_crop(&enc(Vec::new()), None, None, &l)),
            "invalid_image"
        );
    }

    #[test]
    fn rejects_wrong_bit_depth() {
        let l = Limits::default();
        // 16-bit RGB is refused: the CNN path is 8-bit and silently dropping bits hides client bugs.
        let rgb16 = {
            let mut out = Vec::new();
            ::image::codecs::png::PngEncoder::new(&mut out)
                .write_image(
                    &[0u8; 10 * 10 * 6],
                    10,
                    10,
                    ::image::ExtendedColorType::Rgb16,
                )
                .unwrap();
            out
        };
        assert_eq!(
            code(decode_crop(&enc(rgb16), None, None, &l)),
            "invalid_image"
        );
        // 8-bit depth is refused: millimetres do not fit in 8 bits.
        let d8 = enc(png_gray8(10, 10, |_, _| 9));
        assert_eq!(
            code(decode_crop(&enc(png_rgb(10, 10)), Some(&d8), None, &l)),
            "invalid_image"
        );
        // Raw depth must be one channel of u16.
        let raw = ImageInput::Raw {
            width: 10,
            height: 10,
            channels: 3,
            data: vec![0; 600],
        };
        assert_eq!(
            code(decode_crop(&enc(png_rgb(10, 10)), Some(&raw), None, &l)),
            "invalid_image"
        );
    }

    #[test]
    fn grey_and_rgba_rgb_inputs_are_converted() {
        let l = Limits::default();
        let grey = decode_rgb(&enc(png_gray8(9, 9, |x, _| x as u8 * 10)), &l).unwrap();
        assert_eq!(grey.get_pixel(2, 0).0, [20, 20, 20]);
        let raw = ImageInput::Raw {
            width: 8,
            height: 8,
            channels: 4,
            data: (0..256).map(|i| i as u8).collect(),
        };
        let rgba = decode_rgb(&raw, &l).unwrap();
        assert_eq!(rgba.get_pixel(1, 0).0, [4, 5, 6]);
    }

    #[test]
    fn rejects_size_mismatch() {
        let l = Limits::default();
        let d = enc(png_gray16(12, 10, |_, _| 800));
        assert_eq!(
            code(decode_crop(&enc(png_rgb(10, 10)), Some(&d), None, &l)),
            "size_mismatch"
        );
        let m = enc(png_gray8(10, 11, |_, _| 1));
        assert_eq!(
            code(decode_crop(&enc(png_rgb(10, 10)), None, Some(&m), &l)),
            "size_mismatch"
        );
    }

    #[test]
    fn rejects_too_small_and_too_large() {
        let l = Limits::default();
        assert_eq!(
            code(decode_crop(&enc(png_rgb(7, 30)), None, None, &l)),
            "image_too_small"
        );
        let small = Limits {
            max_width: 64,
            max_height: 64,
            max_pixels: 64 * 64,
            min_side: 8,
        };
        assert_eq!(
            code(decode_crop(&enc(png_rgb(65, 10)), None, None, &small)),
            "image_too_large"
        );
        let budget = Limits {
            max_pixels: 1000,
            ..small.clone()
        };
        assert_eq!(
            code(decode_crop(&enc(png_rgb(40, 40)), None, None, &budget)),
            "image_too_large"
        );
        // A raw buffer claiming an enormous size is rejected before its length is even compared.
        let raw = ImageInput::Raw {
            width: 100_000,
            height: 100_000,
            channels: 3,
            data: vec![],
        };
        assert_eq!(code(decode_crop(&raw, None, None, &l)), "image_too_large");
    }

    #[test]
    fn oversized_header_is_rejected_without_decoding() {
        // A PNG whose IHDR claims 60000x60000 but carries almost no data: the header check must
        // fire before the decoder tries to allocate the image.
        let mut png = png_rgb(8, 8);
        png[16..20].copy_from_slice(&60_000u32.to_be_bytes());
        png[20..24].copy_from_slice(&60_000u32.to_be_bytes());
        // Fix the IHDR CRC so the file is otherwise well formed.
        let crc = crc32(&png[12..29]);
        png[29..33].copy_from_slice(&crc.to_be_bytes());
        let err = decode_crop(&enc(png), None, None, &Limits::default()).unwrap_err();
        assert!(
            matches!(err.code(), "image_too_large" | "invalid_image"),
            "{err}"
        );
    }

    fn crc32(data: &[u8]) -> u32 {
        let mut crc = 0xFFFF_FFFFu32;
        for &b in data {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 != 0 {
                    (crc >> 1) ^ 0xEDB8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }

    #[test]
    fn rejects_empty_depth_and_empty_mask() {
        let l = Limits::default();
        let d = enc(png_gray16(10, 10, |_, _| 0));
        assert_eq!(
            code(decode_crop(&enc(png_rgb(10, 10)), Some(&d), None, &l)),
            "empty_depth"
        );
        let m = enc(png_gray8(10, 10, |_, _| 0));
        assert_eq!(
            code(decode_crop(&enc(png_rgb(10, 10)), None, Some(&m), &l)),
            "empty_mask"
        );
    }

    #[test]
    fn a_sixteen_bit_mask_is_refused_not_binarised() {
        let l = Limits::default();
        let rgb = enc(png_rgb(10, 10));
        let sixteen = enc(png_gray16(10, 10, |x, _| 1000 * u16::from(x > 4)));
        let refused = decode_crop(&rgb, None, Some(&sixteen), &l).expect_err("16-bit mask");
        assert_eq!(refused.code(), "invalid_image");
        assert!(refused.to_string().contains("8-bit"), "{refused}");
        // Depth keeps its 16 bits, and an 8-bit mask is still a mask.
        let eight = enc(png_gray8(10, 10, |x, _| u8::from(x > 4)));
        assert!(decode_crop(&rgb, Some(&sixteen), Some(&eight), &l).is_ok());
    }

    #[test]
    fn raw_buffers_are_checked() {
        let l = Limits::default();
        let rgb = ImageInput::Raw {
            width: 10,
            height: 10,
            channels: 3,
            data: vec![5; 299],
        };
        assert_eq!(code(decode_crop(&rgb, None, None, &l)), "invalid_image");
        let rgb = ImageInput::Raw {
            width: 10,
            height: 10,
            channels: 2,
            data: vec![5; 200],
        };
        assert_eq!(code(decode_crop(&rgb, None, None, &l)), "invalid_image");
        let rgb = ImageInput::Raw {
            width: 10,
            height: 10,
            channels: 3,
            data: vec![5; 300],
        };
        let depth = ImageInput::Raw {
            width: 10,
            height: 10,
            channels: 1,
            data: (0..100u16).flat_map(|v| (v + 1000).to_le_bytes()).collect(),
        };
        let crop = decode_crop(&rgb, Some(&depth), None, &l).unwrap();
        assert_eq!(crop.depth().unwrap().get_pixel(3, 1)[0], 1013);
    }

    #[test]
    fn corrupted_files_never_panic() {
        // Seeded byte flips and truncations of valid PNG and JPEG files: any outcome but a panic
        // is acceptable, and a successful decode must still respect the limits.
        let l = Limits::default();
        let mut jpg = Vec::new();
        ::image::codecs::jpeg::JpegEncoder::new(&mut jpg)
            .write_image(
                RgbImage::from_fn(24, 24, |x, y| Rgb([x as u8 * 9, y as u8 * 9, 1])).as_raw(),
                24,
                24,
                ::image::ExtendedColorType::Rgb8,
            )
            .unwrap();
        let files = [
            png_rgb(24, 24),
            jpg,
            png_gray16(24, 24, |x, y| (x * y) as u16),
        ];
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for file in &files {
            for _ in 0..300 {
                let mut f = file.clone();
                for _ in 0..1 + next() % 4 {
                    let i = (next() % f.len() as u64) as usize;
                    f[i] = next() as u8;
                }
                if next() % 3 == 0 {
                    f.truncate((next() % f.len() as u64) as usize);
                }
                let input = enc(f);
                if let Ok(c) = decode_crop(&input, None, None, &l) {
                    assert!(c.width() <= l.max_width && c.height() <= l.max_height);
                }
                let rgb = enc(png_rgb(24, 24));
                let _ = decode_crop(&rgb, Some(&input), Some(&input), &l);
            }
        }
    }

    #[test]
    fn error_codes_and_messages_are_stable() {
        let e = ImageError::SizeMismatch {
            role: ImageRole::Mask,
            width: 3,
            height: 4,
            rgb_width: 5,
            rgb_height: 6,
        };
        assert_eq!(e.code(), "size_mismatch");
        assert_eq!(e.to_string(), "mask image is 3x4 but the rgb image is 5x6");
    }
}
