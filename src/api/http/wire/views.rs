//! The representative view store: stored views and their thumbnails.

use serde::Serialize;
use utoipa::ToSchema;

use super::teaching::AugmentOptions;
use crate::engine::views;
use crate::store::views as store_views;

#[derive(Serialize, ToSchema)]
pub struct ViewSummary {
    pub id: u64,
    pub category: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub instance: Option<String>,
    pub source: ViewSource,
    pub bytes: u64,
    pub created_at: u64,
}

impl From<views::ViewSummary> for ViewSummary {
    fn from(value: views::ViewSummary) -> Self {
        let views::ViewSummary {
            id,
            category,
            instance,
            source,
            bytes,
            created_at,
        } = value;
        Self {
            id,
            category,
            instance,
            source: source.into(),
            bytes,
            created_at,
        }
    }
}

/// How a view came to be learned.
#[derive(Serialize, ToSchema)]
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
        augment: AugmentOptions,
        seed: u64,
    },
    /// A queued unknown a tutor labelled.
    Unknown {
        id: u64,
    },
}

impl From<store_views::ViewSource> for ViewSource {
    fn from(value: store_views::ViewSource) -> Self {
        match value {
            store_views::ViewSource::Example => Self::Example,
            store_views::ViewSource::Correction => Self::Correction,
            store_views::ViewSource::Teach { session, order } => Self::Teach { session, order },
            store_views::ViewSource::TeachAugmented {
                session,
                order,
                augment,
                seed,
            } => Self::TeachAugmented {
                session,
                order,
                augment: augment.into(),
                seed,
            },
            store_views::ViewSource::Unknown { id } => Self::Unknown { id },
        }
    }
}

/// A stored view with the address its thumbnail is served at.
#[derive(Serialize, ToSchema)]
pub struct View {
    #[serde(flatten)]
    pub view: ViewSummary,
    /// Path of the view's PNG thumbnail.
    pub thumbnail: String,
}

impl From<views::ViewSummary> for View {
    fn from(view: views::ViewSummary) -> Self {
        let thumbnail = format!("/v1/views/{}/thumbnail", view.id);
        Self {
            view: view.into(),
            thumbnail,
        }
    }
}

#[derive(Serialize, ToSchema)]
pub struct ViewList {
    pub views: Vec<View>,
}

impl From<Vec<views::ViewSummary>> for ViewList {
    fn from(views: Vec<views::ViewSummary>) -> Self {
        Self {
            views: views.into_iter().map(View::from).collect(),
        }
    }
}

/// A PNG image.
#[derive(ToSchema)]
#[schema(value_type = String, format = Binary)]
pub struct Png(#[allow(dead_code)] Vec<u8>);
