//! How request bodies arrive: JSON (images base64-encoded) or multipart form data (images as file parts).
//! Both are read here into engine inputs, so handlers never see the difference. This module holds what every
//! endpoint's body is made of (images, crops, labels, form fields); each resource's own bodies live in its
//! module.

use axum::extract::{FromRequest, Multipart, Request};
use axum::http::header::CONTENT_TYPE;
use base64::Engine as _;
use serde::Deserialize;
use utoipa::ToSchema;

use crate::api::error::{ApiError, ApiJson};
use crate::api::shared::quote;
use crate::engine::{existing_label, make_label, CropInput};
use crate::error::Error;
use crate::observe::Viewpoint;
use lore_learner::Label;
use lore_vision::ImageInput;

/// An image in JSON: a base64 string of a PNG/JPEG file, `{"encoded": base64}`, or raw pixels.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(untagged, deny_unknown_fields)]
pub enum Image {
    /// Base64 of a PNG or JPEG file.
    #[schema(format = Byte)]
    Base64(String),
    Encoded {
        /// Base64 of a PNG or JPEG file.
        #[schema(format = Byte)]
        encoded: String,
    },
    Raw {
        raw: RawImage,
    },
}

/// Raw pixels: colour takes 1 (grey), 3 or 4 (alpha dropped) channels of u8; depth 1 channel of
/// little-endian u16 (millimetres); a mask 1 channel of u8.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RawImage {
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
pub struct Crop {
    pub rgb: Image,
    #[serde(default)]
    pub depth: Option<Image>,
    #[serde(default)]
    pub mask: Option<Image>,
}

/// A label to learn or correct to: a category, optionally refined by an instance (empty: none).
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LabelRequest {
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

impl LabelRequest {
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

impl Image {
    pub fn to_input(&self, field: &str) -> Result<ImageInput, Error> {
        Ok(match self {
            Image::Base64(text) | Image::Encoded { encoded: text } => {
                ImageInput::encoded(base64_bytes(field, text)?)
            }
            Image::Raw { raw } => ImageInput::Raw {
                width: raw.width,
                height: raw.height,
                channels: raw.channels,
                data: base64_bytes(field, &raw.data)?,
            },
        })
    }
}

impl Crop {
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
pub fn form_viewpoint(form: &MultipartBody) -> Result<Option<Viewpoint>, Error> {
    match (
        form_f32(form, "azimuth_deg")?,
        form_f32(form, "elevation_deg")?,
    ) {
        (Some(azimuth), Some(elevation)) => Ok(Some(Viewpoint::new(azimuth, elevation))),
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

/// Every `azimuth_deg`/`elevation_deg` pair of a form, in order.
pub fn form_viewpoints(form: &MultipartBody) -> Result<Vec<Viewpoint>, Error> {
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
        .map(|(a, e)| Viewpoint::new(a, e))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::api::http::wire::observation::OpenObservationRequest;

    #[test]
    fn image_objects_take_no_unknown_fields() {
        // The document's image variants exclude each other only if extra fields are refused.
        for bad in [
            r#"{"encoded": "AAAA", "raw": {"width": 1, "height": 1, "channels": 1, "data": "AA=="}}"#,
            r#"{"encoded": "AAAA", "extra": 1}"#,
        ] {
            assert!(serde_json::from_str::<Image>(bad).is_err(), "{bad}");
        }
        assert!(serde_json::from_str::<Image>(r#"{"encoded": "AAAA"}"#).is_ok());
        assert!(serde_json::from_str::<Image>(r#""AAAA""#).is_ok());
    }

    #[test]
    fn an_absent_or_null_optional_body_is_the_default() {
        for body in ["", "  ", "null", " null ", "{}"] {
            let parsed: OpenObservationRequest = optional_json(body.as_bytes()).unwrap();
            assert!(parsed.policy.is_none(), "{body}");
        }
        for bad in ["[]", "[null]", r#""policy""#, "1", "nul", "{"] {
            assert!(
                optional_json::<OpenObservationRequest>(bad.as_bytes()).is_err(),
                "{bad}"
            );
        }
    }
}
