//! Vision front end: validating RGB-D crops and turning them into CNN inputs.
//!
//! [`image`] decodes and validates what clients send, [`depth`] fills depth holes, computes
//! surface normals and derives a foreground when no mask is given, and [`prepare`] runs the
//! whole pipeline (squaring, resizing, background fading); [`frame`] cuts the objects out of whole camera
//! frames. `docs/pipeline.md` describes each
//! step and the conventions chosen.

pub mod augment;
pub mod debug;
pub mod depth;
pub mod frame;
pub mod image;
pub mod prepare;
pub mod resample;

pub use self::augment::{augment_copies, AugmentOptions, MAX_COPIES};
pub use self::debug::{write_intermediates, IntermediatesError};
pub use self::image::{
    decode_crop, decode_depth, decode_labels, decode_mask, decode_rgb, Crop, DepthImage,
    ImageError, ImageInput, ImageRole, LabelImage, Limits,
};
pub use self::prepare::{
    prepare, prepare_with_intermediates, Intermediates, MaskSource, PrepareOptions, PrepareReport,
    Prepared, Steps, IMAGENET_MEAN_RGB,
};
