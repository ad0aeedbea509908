//! The representative view store: every view the learner was trained on, kept as the crop that came in plus
//! its features, so a new feature model can rebuild the whole network (`lore rebuild`).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use lore_learner::Label;
use lore_vision::ImageInput;

pub const VIEWS_TREE: &str = "views";
pub const VIEW_META_TREE: &str = "view_meta";

/// An image exactly as the client sent it: encoded files stay compressed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum StoredImage {
    Encoded(Vec<u8>),
    Raw {
        width: u32,
        height: u32,
        channels: u8,
        data: Vec<u8>,
    },
}

impl StoredImage {
    pub fn len(&self) -> usize {
        match self {
            StoredImage::Encoded(b) => b.len(),
            StoredImage::Raw { data, .. } => data.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn to_input(&self) -> ImageInput {
        match self {
            StoredImage::Encoded(b) => ImageInput::encoded(b.clone()),
            StoredImage::Raw {
                width,
                height,
                channels,
                data,
            } => ImageInput::Raw {
                width: *width,
                height: *height,
                channels: *channels,
                data: data.clone(),
            },
        }
    }
}

impl From<&ImageInput> for StoredImage {
    fn from(input: &ImageInput) -> Self {
        match input {
            ImageInput::Encoded(b) => StoredImage::Encoded(b.to_vec()),
            ImageInput::Raw {
                width,
                height,
                channels,
                data,
            } => StoredImage::Raw {
                width: *width,
                height: *height,
                channels: *channels,
                data: data.clone(),
            },
        }
    }
}

/// How a view came to be learned.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewSource {
    Example,
    Correction,
    /// Selected by a teaching session; `order` is its position in the selection.
    Teach {
        session: String,
        order: u32,
    },
    /// Selected by a teaching session that also learned augmented copies of it. The copies are not stored:
    /// `lore rebuild` regenerates them from the view, `augment` and `seed`.
    TeachAugmented {
        session: String,
        order: u32,
        augment: lore_vision::AugmentOptions,
        seed: u64,
    },
    /// A queued unknown a tutor labelled.
    Unknown {
        id: u64,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredView {
    pub label: Label,
    pub source: ViewSource,
    pub rgb: StoredImage,
    pub depth: Option<StoredImage>,
    pub mask: Option<StoredImage>,
    pub features: Vec<f32>,
    pub model_id: String,
    pub created_at: u64,
}

impl StoredView {
    pub fn crop_bytes(&self) -> u64 {
        (self.rgb.len()
            + self.depth.as_ref().map_or(0, StoredImage::len)
            + self.mask.as_ref().map_or(0, StoredImage::len)) as u64
    }

    pub fn meta(&self) -> ViewMeta {
        ViewMeta {
            label: self.label.clone(),
            source: self.source.clone(),
            bytes: self.crop_bytes() + (self.features.len() * 4) as u64,
            created_at: self.created_at,
            depth: self.depth.is_some(),
        }
    }
}

/// The large part of a stored view: the images as they came in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewCrops {
    pub rgb: StoredImage,
    pub depth: Option<StoredImage>,
    pub mask: Option<StoredImage>,
}

/// What the `views` tree holds for a view since schema 5: everything but the crops, which are in a file of
/// their own (under `<data>/views`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewRecord {
    pub label: Label,
    pub source: ViewSource,
    pub features: Vec<f32>,
    pub model_id: String,
    pub created_at: u64,
}

impl StoredView {
    /// The record kept in sled and the crops kept in a file.
    pub fn split(&self) -> (ViewRecord, ViewCrops) {
        (
            ViewRecord {
                label: self.label.clone(),
                source: self.source.clone(),
                features: self.features.clone(),
                model_id: self.model_id.clone(),
                created_at: self.created_at,
            },
            ViewCrops {
                rgb: self.rgb.clone(),
                depth: self.depth.clone(),
                mask: self.mask.clone(),
            },
        )
    }

    pub fn join(record: ViewRecord, crops: ViewCrops) -> Self {
        StoredView {
            label: record.label,
            source: record.source,
            rgb: crops.rgb,
            depth: crops.depth,
            mask: crops.mask,
            features: record.features,
            model_id: record.model_id,
            created_at: record.created_at,
        }
    }
}

/// What statistics and listings need, without the pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewMeta {
    pub label: Label,
    pub source: ViewSource,
    /// Crop plus feature bytes.
    pub bytes: u64,
    pub created_at: u64,
    /// Whether the crop came with depth (then its features fuse RGB and surface normals).
    pub depth: bool,
}

pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>> {
    bincode::serialize(value).map_err(|e| Error::Internal(format!("encoding failed: {e}")))
}

pub fn decode<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T> {
    bincode::deserialize(bytes)
        .map_err(|e| Error::Storage(format!("stored record is corrupt: {e}")))
}

pub fn view_key(id: u64) -> [u8; 8] {
    id.to_be_bytes()
}

pub fn key_id(key: &[u8]) -> Result<u64> {
    let bytes: [u8; 8] = key
        .try_into()
        .map_err(|_| Error::Storage("stored key is not a u64".into()))?;
    Ok(u64::from_be_bytes(bytes))
}
