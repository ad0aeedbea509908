//! Listing the representative view store and rendering thumbnails of stored crops.

use serde::Serialize;

use super::Engine;
use crate::error::{Error, Result};
use crate::store::views::ViewSource;

/// Side of the thumbnails served for stored views.
const THUMBNAIL_SIDE: u32 = 96;

#[derive(Debug, Clone, Serialize)]
pub struct ViewSummary {
    pub id: u64,
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    pub source: ViewSource,
    pub bytes: u64,
    pub created_at: u64,
}

impl Engine {
    pub fn list_views(&self, category: &str, instance: Option<&str>) -> Result<Vec<ViewSummary>> {
        let views: Vec<ViewSummary> = self
            .learner()
            .store()
            .view_metas()?
            .into_iter()
            .filter(|(_, m)| {
                m.label.category == category
                    && instance.is_none_or(|i| m.label.instance.as_deref() == Some(i))
            })
            .map(|(id, m)| ViewSummary {
                id,
                category: m.label.category,
                instance: m.label.instance,
                source: m.source,
                bytes: m.bytes,
                created_at: m.created_at,
            })
            .collect();
        if views.is_empty() {
            return Err(Error::NotFound(match instance {
                Some(i) => format!("no stored views of {category}/{i}"),
                None => format!("no stored views of {category}"),
            }));
        }
        Ok(views)
    }

    /// A small PNG of a stored view's RGB crop.
    pub fn view_thumbnail(&self, id: u64) -> Result<Vec<u8>> {
        let view = self
            .learner()
            .store()
            .view(id)?
            .ok_or_else(|| Error::NotFound(format!("no stored view {id}")))?;
        thumbnail_png(
            &view.rgb,
            &super::limits(self.config()),
            &format!("stored view {id}"),
        )
    }
}

/// A PNG, at most [`THUMBNAIL_SIDE`] on a side, of a crop's RGB image as it was stored.
pub fn thumbnail_png(
    rgb: &crate::store::views::StoredImage,
    limits: &lore_vision::Limits,
    what: &str,
) -> Result<Vec<u8>> {
    let rgb = lore_vision::decode_rgb(&rgb.to_input(), limits)
        .map_err(|e| Error::Storage(format!("{what} no longer decodes: {e}")))?;
    let thumbnail = image::imageops::thumbnail(&rgb, THUMBNAIL_SIDE, THUMBNAIL_SIDE);
    let mut png = Vec::new();
    image::DynamicImage::ImageRgb8(thumbnail)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::Internal(format!("cannot encode thumbnail: {e}")))?;
    Ok(png)
}
