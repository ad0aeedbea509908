//! Request bodies of the HTTP API: JSON (images base64-encoded) or multipart form data (images as file parts).
//! Both arrive here and leave as engine types, so handlers never see the difference.

use axum::extract::{FromRequest, Multipart, Request};
use axum::http::header::CONTENT_TYPE;
use base64::Engine as _;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::quote;
use super::error::{ApiError, ApiJson};
use crate::engine::frames::{FrameBox, FrameInput, FrameQuery};
use crate::engine::unknowns::{UnknownPage, UnknownSummary};
use crate::engine::views::ViewSummary;
use crate::engine::{existing_label, make_label, CropInput};
use crate::error::Error;
use lore_learner::Label;
use lore_vision::frame::Region;
use lore_vision::ImageInput;

/// An image in JSON: a base64 string of a PNG/JPEG file, `{"encoded": base64}`, or raw pixels.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(untagged, deny_unknown_fields)]
#[schema(as = Image)]
pub enum ImageJson {
    /// Base64 of a PNG or JPEG file.
    #[schema(format = Byte)]
    Base64(String),
    Encoded {
        /// Base64 of a PNG or JPEG file.
        #[schema(format = Byte)]
        encoded: String,
    },
    Raw {
        raw: RawJson,
    },
}

/// Raw pixels: colour takes 1 (grey), 3 or 4 (alpha dropped) channels of u8; depth 1 channel of
/// little-endian u16 (millimetres); a mask 1 channel of u8.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = RawImage)]
pub struct RawJson {
    pub width: u32,
    pub height: u32,
    pub channels: u8,
    /// Base64 of the row-major pixel bytes (depth: little-endian u16).
    #[schema(format = Byte)]
    pub data: String,
}

/// One RGB-D crop: the colour image, and optionally depth and a foreground mask of the same size.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = Crop)]
pub struct CropJson {
    pub rgb: ImageJson,
    #[serde(default)]
    pub depth: Option<ImageJson>,
    #[serde(default)]
    pub mask: Option<ImageJson>,
}

/// A label to learn or correct to: a category, optionally refined by an instance (empty: none).
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = LabelRequest)]
pub struct LabelJson {
    /// At most 128 bytes of UTF-8 when learned (see `invalid_label`); any existing label when forgotten.
    #[schema(
        pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]"
    )]
    pub category: String,
    #[serde(default)]
    #[schema(
        pattern = "^$|[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]"
    )]
    pub instance: Option<String>,
}

impl LabelJson {
    /// A label to learn.
    pub fn to_label(&self) -> Result<Label, Error> {
        make_label(&self.category, self.instance.as_deref())
    }

    /// A label naming something already learned: what to forget, what the robot answered.
    pub fn to_existing_label(&self) -> Result<Label, Error> {
        existing_label(&self.category, self.instance.as_deref())
    }
}

fn base64_bytes(field: &str, text: &str) -> Result<Vec<u8>, Error> {
    base64::engine::general_purpose::STANDARD
        .decode(text.trim())
        .map_err(|e| Error::InvalidImage(format!("{field} is not valid base64: {e}")))
}

impl ImageJson {
    pub fn to_input(&self, field: &str) -> Result<ImageInput, Error> {
        Ok(match self {
            ImageJson::Base64(text) | ImageJson::Encoded { encoded: text } => {
                ImageInput::encoded(base64_bytes(field, text)?)
            }
            ImageJson::Raw { raw } => ImageInput::Raw {
                width: raw.width,
                height: raw.height,
                channels: raw.channels,
                data: base64_bytes(field, &raw.data)?,
            },
        })
    }
}

impl CropJson {
    pub fn to_input(&self) -> Result<CropInput, Error> {
        Ok(CropInput {
            rgb: self.rgb.to_input("rgb")?,
            depth: self
                .depth
                .as_ref()
                .map(|d| d.to_input("depth"))
                .transpose()?,
            mask: self.mask.as_ref().map(|m| m.to_input("mask")).transpose()?,
        })
    }
}

/// The fields of a multipart body: crops in order (each `rgb` part starts a new one; `depth` and `mask` parts
/// belong to the crop before them) and every text field.
#[derive(Debug, Default)]
pub struct MultipartBody {
    pub crops: Vec<CropInput>,
    /// A whole frame's label image (`POST /v1/frames`).
    pub labels: Option<ImageInput>,
    pub fields: Vec<(String, String)>,
}

impl MultipartBody {
    pub fn field(&self, name: &str) -> Option<&str> {
        self.fields
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    pub fn single_crop(mut self) -> Result<(CropInput, Self), Error> {
        match self.crops.len() {
            1 => {
                let crop = self.crops.remove(0);
                Ok((crop, self))
            }
            0 => Err(Error::InvalidRequest(
                "the form has no `rgb` file part".into(),
            )),
            n => Err(Error::InvalidRequest(format!(
                "the form has {n} `rgb` parts; this endpoint takes one crop"
            ))),
        }
    }
}

fn multipart_error(e: axum::extract::multipart::MultipartError) -> Error {
    let message = e.body_text();
    if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
        Error::PayloadTooLarge(message)
    } else {
        Error::InvalidRequest(format!("malformed multipart body: {message}"))
    }
}

pub async fn read_multipart(mut multipart: Multipart) -> Result<MultipartBody, Error> {
    let mut body = MultipartBody::default();
    while let Some(field) = multipart.next_field().await.map_err(multipart_error)? {
        let name = field.name().unwrap_or_default().to_string();
        match name.as_str() {
            "labels" => {
                if body.labels.is_some() {
                    return Err(Error::InvalidRequest("two `labels` parts".into()));
                }
                let bytes = field.bytes().await.map_err(multipart_error)?;
                body.labels = Some(ImageInput::encoded(bytes));
            }
            "rgb" | "depth" | "mask" => {
                let bytes = field.bytes().await.map_err(multipart_error)?;
                let image = ImageInput::encoded(bytes);
                match name.as_str() {
                    "rgb" => body.crops.push(CropInput {
                        rgb: image,
                        depth: None,
                        mask: None,
                    }),
                    other => {
                        let crop = body.crops.last_mut().ok_or_else(|| {
                            Error::InvalidRequest(format!(
                                "a `{other}` part must follow the `rgb` part of its crop"
                            ))
                        })?;
                        let slot = if other == "depth" {
                            &mut crop.depth
                        } else {
                            &mut crop.mask
                        };
                        if slot.is_some() {
                            return Err(Error::InvalidRequest(format!(
                                "two `{other}` parts for one crop"
                            )));
                        }
                        *slot = Some(image);
                    }
                }
            }
            "" => return Err(Error::InvalidRequest("a multipart part has no name".into())),
            _ => {
                // Strictly: a lossy decode would learn a label nobody sent.
                let bytes = field.bytes().await.map_err(multipart_error)?;
                let text = String::from_utf8(bytes.to_vec()).map_err(|_| {
                    let message = format!("the `{}` field is not valid UTF-8", quote(&name));
                    if is_label_field(&name) {
                        Error::InvalidLabel(message)
                    } else {
                        Error::InvalidRequest(message)
                    }
                })?;
                body.fields.push((name, text));
            }
        }
    }
    Ok(body)
}

fn is_label_field(name: &str) -> bool {
    matches!(
        name.strip_prefix("predicted_").unwrap_or(name),
        "category" | "instance"
    )
}

/// A body that is either JSON (`T`) or multipart form data; anything else is `unsupported_media_type`.
pub enum JsonOrForm<T> {
    Json(T),
    Form(MultipartBody),
}

impl<S, T> FromRequest<S> for JsonOrForm<T>
where
    S: Send + Sync,
    T: serde::de::DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request(request: Request, state: &S) -> Result<Self, Self::Rejection> {
        let content_type = request
            .headers()
            .get(CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .unwrap_or_default()
            .to_ascii_lowercase();
        if content_type.starts_with("multipart/form-data") {
            let multipart = Multipart::from_request(request, state)
                .await
                .map_err(|e| ApiError(Error::InvalidRequest(e.body_text())))?;
            Ok(JsonOrForm::Form(read_multipart(multipart).await?))
        } else if content_type.starts_with("application/json") {
            let ApiJson(value) = ApiJson::<T>::from_request(request, state).await?;
            Ok(JsonOrForm::Json(value))
        } else {
            Err(ApiError(Error::UnsupportedMediaType(format!(
                "expected application/json or multipart/form-data, got `{}`",
                if content_type.is_empty() {
                    "nothing"
                } else {
                    &content_type
                }
            ))))
        }
    }
}

// Request bodies of each endpoint, JSON form.

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = ClassifyRequest)]
pub struct ClassifyJson {
    pub crop: CropJson,
    /// Categories and finest labels to rank (default 5).
    #[serde(default)]
    #[schema(minimum = 1, maximum = 100)]
    pub top_k: Option<usize>,
}

/// A box of a whole frame, in frame pixels (top-left origin), with the caller's id for it.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = FrameBox)]
pub struct FrameBoxJson {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
    /// Echoed back with the box's answer (a tracker's id, say); at most 256 characters.
    #[serde(default)]
    pub id: Option<String>,
}

impl FrameBoxJson {
    fn to_box(&self) -> FrameBox {
        FrameBox {
            region: Region {
                x: self.x,
                y: self.y,
                width: self.width,
                height: self.height,
            },
            id: self.id.clone(),
        }
    }
}

/// One aligned camera frame and the objects in it: boxes, or a label image with one value per object.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = FrameRequest)]
pub struct FrameJson {
    /// The colour frame.
    pub rgb: ImageJson,
    /// The depth frame aligned with it (16-bit millimetres, 0 = missing).
    #[serde(default)]
    pub depth: Option<ImageJson>,
    /// A label image aligned with it: 0 background, every other value one object (8- or 16-bit PNG; raw: one
    /// channel of u8 or of little-endian u16).
    #[serde(default)]
    pub labels: Option<ImageJson>,
    /// The objects' boxes; when empty, one object per label of `labels`.
    #[serde(default)]
    pub boxes: Vec<FrameBoxJson>,
    /// Categories and finest labels to rank per object (default 5).
    #[serde(default)]
    #[schema(minimum = 1, maximum = 100)]
    pub top_k: Option<usize>,
    /// Echoed back (a camera timestamp, a sequence number); at most 256 characters.
    #[serde(default)]
    pub frame_id: Option<String>,
}

impl FrameJson {
    pub fn to_query(&self) -> Result<FrameQuery, Error> {
        Ok(FrameQuery {
            frame: FrameInput {
                rgb: self.rgb.to_input("rgb")?,
                depth: self
                    .depth
                    .as_ref()
                    .map(|d| d.to_input("depth"))
                    .transpose()?,
                labels: self
                    .labels
                    .as_ref()
                    .map(|l| l.to_input("labels"))
                    .transpose()?,
            },
            boxes: self.boxes.iter().map(FrameBoxJson::to_box).collect(),
            top_k: self.top_k,
            frame_id: self.frame_id.clone(),
        })
    }
}

impl MultipartBody {
    /// A whole frame from its parts: one `rgb` file (its `depth` after it), an optional `labels` file, and
    /// the `boxes` field as a JSON array of boxes.
    pub fn frame_query(self) -> Result<FrameQuery, Error> {
        let top_k = form_usize(&self, "top_k")?;
        let boxes: Vec<FrameBoxJson> = match self.field("boxes") {
            Some(text) => serde_json::from_str(text).map_err(|e| {
                Error::InvalidRequest(format!("`boxes` is not a JSON array of boxes: {e}"))
            })?,
            None => Vec::new(),
        };
        let frame_id = self.field("frame_id").map(str::to_string);
        let labels = self.labels.clone();
        let (crop, _) = self.single_crop()?;
        if crop.mask.is_some() {
            return Err(Error::InvalidRequest(
                "a frame takes a `labels` part, not a `mask`".into(),
            ));
        }
        Ok(FrameQuery {
            frame: FrameInput {
                rgb: crop.rgb,
                depth: crop.depth,
                labels,
            },
            boxes: boxes.iter().map(FrameBoxJson::to_box).collect(),
            top_k,
            frame_id,
        })
    }
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = Example)]
pub struct ExampleJson {
    pub crop: CropJson,
    pub label: LabelJson,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = ExamplesRequest)]
pub struct ExamplesJson {
    #[schema(min_items = 1)]
    pub examples: Vec<ExampleJson>,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = CorrectionRequest)]
pub struct CorrectionJson {
    pub crop: CropJson,
    /// The right label.
    pub label: LabelJson,
    /// What the robot answered, when it named a category.
    #[serde(default)]
    pub predicted: Option<LabelJson>,
}

pub fn form_label(form: &MultipartBody, prefix: &str) -> Result<Option<Label>, Error> {
    let category = form.field(&format!("{prefix}category"));
    let instance = form.field(&format!("{prefix}instance"));
    match category {
        None if instance.is_none() => Ok(None),
        None => Err(Error::InvalidLabel(format!(
            "`{prefix}instance` given without `{prefix}category`"
        ))),
        // A predicted label names one already learned, perhaps before today's label rules.
        Some(category) if prefix == "predicted_" => Ok(Some(existing_label(category, instance)?)),
        Some(category) => Ok(Some(make_label(category, instance)?)),
    }
}

pub fn form_usize(form: &MultipartBody, name: &str) -> Result<Option<usize>, Error> {
    form.field(name)
        .map(|v| {
            v.trim().parse().map_err(|_| {
                Error::InvalidRequest(format!("`{name}` must be a non-negative integer"))
            })
        })
        .transpose()
}

#[derive(Debug, Deserialize, Default, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = OpenObservationRequest)]
pub struct OpenObservationJson {
    /// Stopping rule and fusion settings; absent: the defaults.
    #[serde(default)]
    pub policy: Option<crate::observe::ObservePolicy>,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = ObserveViewRequest)]
pub struct ObserveViewJson {
    pub crop: CropJson,
    /// Where the camera was, for next-view advice.
    #[serde(default)]
    pub viewpoint: Option<crate::observe::Viewpoint>,
}

fn form_f32(form: &MultipartBody, name: &str) -> Result<Option<f32>, Error> {
    form.field(name)
        .map(|v| {
            v.trim()
                .parse()
                .map_err(|_| Error::InvalidRequest(format!("`{name}` must be a number")))
        })
        .transpose()
}

/// `azimuth_deg` and `elevation_deg` form fields: both or neither.
pub fn form_viewpoint(form: &MultipartBody) -> Result<Option<crate::observe::Viewpoint>, Error> {
    match (
        form_f32(form, "azimuth_deg")?,
        form_f32(form, "elevation_deg")?,
    ) {
        (Some(azimuth), Some(elevation)) => {
            Ok(Some(crate::observe::Viewpoint::new(azimuth, elevation)))
        }
        (None, None) => Ok(None),
        _ => Err(Error::InvalidRequest(
            "a viewpoint needs both `azimuth_deg` and `elevation_deg`".into(),
        )),
    }
}

/// An optional JSON object: an empty body (or `null`) means all defaults.
pub fn optional_json<T: serde::de::DeserializeOwned + Default>(body: &[u8]) -> Result<T, Error> {
    let invalid = |e: serde_json::Error| Error::InvalidRequest(format!("invalid JSON body: {e}"));
    match body.iter().find(|b| !b.is_ascii_whitespace()) {
        None => Ok(T::default()),
        // serde would also read a struct from an array of its fields; the document promises an object.
        Some(b'{') => serde_json::from_slice(body).map_err(invalid),
        Some(_) => serde_json::from_slice::<()>(body)
            .map(|()| T::default())
            .map_err(|_| Error::InvalidRequest("the body must be a JSON object or null".into())),
    }
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = OpenTeachRequest)]
pub struct OpenTeachJson {
    pub label: LabelJson,
    /// View selection and stopping rule; absent: the defaults.
    #[serde(default)]
    pub policy: Option<crate::teach::TeachPolicy>,
    /// Augmented copies learned with each kept view; absent: the server's `--teach-augment-copies`.
    #[serde(default)]
    pub augment: Option<lore_vision::AugmentOptions>,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = TeachViewsRequest)]
pub struct TeachViewsJson {
    #[schema(min_items = 1)]
    pub crops: Vec<CropJson>,
    /// One per crop when given: where the camera was.
    #[serde(default)]
    pub viewpoints: Vec<crate::observe::Viewpoint>,
}

/// Pairs crops with the viewpoints given for them (all or none).
pub fn with_viewpoints<T>(
    crops: Vec<T>,
    viewpoints: Vec<crate::observe::Viewpoint>,
) -> Result<Vec<(T, Option<crate::observe::Viewpoint>)>, Error> {
    if viewpoints.is_empty() {
        return Ok(crops.into_iter().map(|c| (c, None)).collect());
    }
    if viewpoints.len() != crops.len() {
        return Err(Error::InvalidRequest(format!(
            "{} viewpoints for {} crops; give one per crop or none",
            viewpoints.len(),
            crops.len()
        )));
    }
    Ok(crops
        .into_iter()
        .zip(viewpoints.into_iter().map(Some))
        .collect())
}

/// Every `azimuth_deg`/`elevation_deg` pair of a form, in order.
pub fn form_viewpoints(form: &MultipartBody) -> Result<Vec<crate::observe::Viewpoint>, Error> {
    let numbers = |name: &str| -> Result<Vec<f32>, Error> {
        form.fields
            .iter()
            .filter(|(n, _)| n == name)
            .map(|(_, v)| {
                v.trim()
                    .parse()
                    .map_err(|_| Error::InvalidRequest(format!("`{name}` must be a number")))
            })
            .collect()
    };
    let (azimuths, elevations) = (numbers("azimuth_deg")?, numbers("elevation_deg")?);
    if azimuths.len() != elevations.len() {
        return Err(Error::InvalidRequest(
            "every viewpoint needs both `azimuth_deg` and `elevation_deg`".into(),
        ));
    }
    Ok(azimuths
        .into_iter()
        .zip(elevations)
        .map(|(a, e)| crate::observe::Viewpoint::new(a, e))
        .collect())
}

/// `?wait=false` answers a teaching upload once its views are accepted, before they are processed.
#[derive(Debug, Default, Deserialize)]
pub struct TeachViewsQuery {
    #[serde(default)]
    pub wait: Option<bool>,
}

/// A queued unknown with the address its crop is served at.
#[derive(Debug, Serialize, ToSchema)]
#[schema(as = Unknown)]
pub struct UnknownJson {
    #[serde(flatten)]
    pub unknown: UnknownSummary,
    /// Path of the crop's PNG thumbnail.
    pub crop: String,
}

impl From<UnknownSummary> for UnknownJson {
    fn from(unknown: UnknownSummary) -> Self {
        let crop = format!("/v1/unknowns/{}/crop", unknown.id);
        Self { unknown, crop }
    }
}

/// One page of the unknown queue, newest first.
#[derive(Debug, Serialize, ToSchema)]
#[schema(as = UnknownPage)]
pub struct UnknownPageJson {
    pub unknowns: Vec<UnknownJson>,
    /// Entries queued in all.
    pub total: u64,
    pub capacity: u64,
    /// Pass as `before` for the next (older) page; absent on the last page.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub next_cursor: Option<u64>,
}

impl From<UnknownPage> for UnknownPageJson {
    fn from(page: UnknownPage) -> Self {
        Self {
            unknowns: page.unknowns.into_iter().map(UnknownJson::from).collect(),
            total: page.total,
            capacity: page.capacity,
            next_cursor: page.next_cursor,
        }
    }
}

/// A stored view with the address its thumbnail is served at.
#[derive(Debug, Serialize, ToSchema)]
#[schema(as = View)]
pub struct ViewJson {
    #[serde(flatten)]
    pub view: ViewSummary,
    /// Path of the view's PNG thumbnail.
    pub thumbnail: String,
}

impl From<ViewSummary> for ViewJson {
    fn from(view: ViewSummary) -> Self {
        let thumbnail = format!("/v1/views/{}/thumbnail", view.id);
        Self { view, thumbnail }
    }
}

// The multipart forms each endpoint reads, as the OpenAPI document describes them. `read_multipart` takes
// the parts in order: each `rgb` file part starts a crop, and the `depth` and `mask` parts after it belong
// to that crop.

/// One crop as multipart parts, with the text fields of `POST /v1/classify`.
#[derive(ToSchema)]
#[schema(as = ClassifyForm)]
pub struct ClassifyForm {
    /// PNG or JPEG colour image.
    #[schema(value_type = String, format = Binary)]
    pub rgb: Vec<u8>,
    /// 16-bit PNG depth image (millimetres), after `rgb`.
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub depth: Option<Vec<u8>>,
    /// Foreground mask (PNG), after `rgb`.
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub mask: Option<Vec<u8>>,
    /// Categories and finest labels to rank (default 5).
    #[schema(minimum = 1, maximum = 100, nullable = false)]
    pub top_k: Option<usize>,
}

/// A whole frame as multipart parts (`POST /v1/frames`).
#[derive(ToSchema)]
#[schema(as = FrameForm)]
pub struct FrameForm {
    /// PNG or JPEG colour frame.
    #[schema(value_type = String, format = Binary)]
    pub rgb: Vec<u8>,
    /// 16-bit PNG depth frame (millimetres) aligned with it, after `rgb`.
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub depth: Option<Vec<u8>>,
    /// 8- or 16-bit PNG label image aligned with it: 0 background, every other value one object.
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub labels: Option<Vec<u8>>,
    /// A JSON array of boxes, `[{"x": 10, "y": 20, "width": 64, "height": 48, "id": "a"}]`; when absent,
    /// one object per label of `labels`.
    #[schema(nullable = false)]
    pub boxes: Option<String>,
    /// Categories and finest labels to rank per object (default 5).
    #[schema(minimum = 1, maximum = 100, nullable = false)]
    pub top_k: Option<usize>,
    /// Echoed back; at most 256 characters.
    #[schema(nullable = false)]
    pub frame_id: Option<String>,
}

/// Crops of one label as multipart parts (`POST /v1/examples`): one `rgb` part per example, each followed
/// by its optional `depth` and `mask` parts.
#[derive(ToSchema)]
#[schema(as = ExamplesForm)]
pub struct ExamplesForm {
    #[schema(value_type = Vec<String>, format = Binary, min_items = 1)]
    pub rgb: Vec<Vec<u8>>,
    #[schema(value_type = Option<Vec<String>>, format = Binary, nullable = false)]
    pub depth: Option<Vec<Vec<u8>>>,
    #[schema(value_type = Option<Vec<String>>, format = Binary, nullable = false)]
    pub mask: Option<Vec<Vec<u8>>>,
    /// The label of every crop in the form.
    #[schema(
        pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]"
    )]
    pub category: String,
    #[schema(
        pattern = "^$|[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]",
        nullable = false
    )]
    pub instance: Option<String>,
}

/// A crop the robot got wrong, as multipart parts (`POST /v1/corrections`).
#[derive(ToSchema)]
#[schema(as = CorrectionForm)]
pub struct CorrectionForm {
    #[schema(value_type = String, format = Binary)]
    pub rgb: Vec<u8>,
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub depth: Option<Vec<u8>>,
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub mask: Option<Vec<u8>>,
    /// The right label.
    #[schema(
        pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]"
    )]
    pub category: String,
    #[schema(
        pattern = "^$|[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]",
        nullable = false
    )]
    pub instance: Option<String>,
    /// What the robot answered.
    #[schema(
        pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]",
        nullable = false
    )]
    pub predicted_category: Option<String>,
    /// Needs `predicted_category`.
    #[schema(
        pattern = "^$|[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]",
        nullable = false
    )]
    pub predicted_instance: Option<String>,
}

/// One view of an observation session as multipart parts (`POST /v1/observe/{id}/views`).
#[derive(ToSchema)]
#[schema(as = ObserveViewForm)]
pub struct ObserveViewForm {
    #[schema(value_type = String, format = Binary)]
    pub rgb: Vec<u8>,
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub depth: Option<Vec<u8>>,
    #[schema(value_type = Option<String>, format = Binary, nullable = false)]
    pub mask: Option<Vec<u8>>,
    /// Camera azimuth in degrees; with `elevation_deg` or not at all.
    #[schema(nullable = false)]
    pub azimuth_deg: Option<f32>,
    /// Camera elevation in degrees (-90..=90); with `azimuth_deg` or not at all.
    #[schema(minimum = -90, maximum = 90, nullable = false)]
    pub elevation_deg: Option<f32>,
}

/// Captured views of a teaching session as multipart parts (`POST /v1/teach/{id}/views`): `rgb` parts, each
/// followed by its optional `depth` and `mask`, and one `azimuth_deg`/`elevation_deg` pair per crop or none.
#[derive(ToSchema)]
#[schema(as = TeachViewsForm)]
pub struct TeachViewsForm {
    #[schema(value_type = Vec<String>, format = Binary, min_items = 1)]
    pub rgb: Vec<Vec<u8>>,
    #[schema(value_type = Option<Vec<String>>, format = Binary, nullable = false)]
    pub depth: Option<Vec<Vec<u8>>>,
    #[schema(value_type = Option<Vec<String>>, format = Binary, nullable = false)]
    pub mask: Option<Vec<Vec<u8>>>,
    #[schema(nullable = false)]
    pub azimuth_deg: Option<Vec<f32>>,
    #[schema(nullable = false)]
    pub elevation_deg: Option<Vec<f32>>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_objects_take_no_unknown_fields() {
        // The document's image variants exclude each other only if extra fields are refused.
        for bad in [
            r#"{"encoded": "AAAA", "raw": {"width": 1, "height": 1, "channels": 1, "data": "AA=="}}"#,
            r#"{"encoded": "AAAA", "extra": 1}"#,
        ] {
            assert!(serde_json::from_str::<ImageJson>(bad).is_err(), "{bad}");
        }
        assert!(serde_json::from_str::<ImageJson>(r#"{"encoded": "AAAA"}"#).is_ok());
        assert!(serde_json::from_str::<ImageJson>(r#""AAAA""#).is_ok());
    }

    #[test]
    fn an_absent_or_null_optional_body_is_the_default() {
        for body in ["", "  ", "null", " null ", "{}"] {
            let parsed: OpenObservationJson = optional_json(body.as_bytes()).unwrap();
            assert!(parsed.policy.is_none(), "{body}");
        }
        for bad in ["[]", "[null]", r#""policy""#, "1", "nul", "{"] {
            assert!(
                optional_json::<OpenObservationJson>(bad.as_bytes()).is_err(),
                "{bad}"
            );
        }
    }
}
