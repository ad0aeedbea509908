//! Recognition: one crop (`POST /v1/classify`) or every object of a camera frame (`POST /v1/frames`).

use axum::extract::State;

use super::responses::{
    BodyOrImageTooLarge, InferenceQueueFull, ModelOrStorageFailure, NeitherJsonNorMultipart,
    NotReadyOrShuttingDown,
};
use super::wire::body::{form_usize, JsonOrForm};
use super::wire::recognition::{
    Classification, ClassifyForm, ClassifyRequest, FrameAnswer, FrameForm, FrameRequest,
};
use crate::api::error::{ApiJson, ApiResult, ErrorBody};
use crate::engine::Engine;

/// Label one RGB-D crop, or call it unknown (then it joins the unknown queue).
#[utoipa::path(post, path = "/v1/classify", tag = "recognition", operation_id = "classify",
    request_body(content(
        (ClassifyRequest = "application/json"),
        (ClassifyForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "The answer", body = Classification),
        (status = 400, description = "`invalid_image` or `invalid_request` (bad body, `top_k` outside 1..=100)", body = ErrorBody),
        BodyOrImageTooLarge,
        NeitherJsonNorMultipart,
        InferenceQueueFull,
        NotReadyOrShuttingDown,
        ModelOrStorageFailure,
    ))]
pub(super) async fn classify(
    State(engine): State<Engine>,
    body: JsonOrForm<ClassifyRequest>,
) -> ApiResult<Classification> {
    let (crop, top_k) = match body {
        JsonOrForm::Json(json) => (json.crop.to_input()?, json.top_k),
        JsonOrForm::Form(form) => {
            let top_k = form_usize(&form, "top_k")?;
            (form.single_crop()?.0, top_k)
        }
    };
    Ok(ApiJson(engine.classify(&crop, top_k).await?.into()))
}

/// Label every object of one aligned camera frame: the crops are cut out server-side (the depth crop from
/// the depth frame over the same box) and run through the network together; each object gets the answer
/// `POST /v1/classify` gives for the same crop (novel ones join the unknown queue).
#[utoipa::path(post, path = "/v1/frames", tag = "recognition", operation_id = "classifyFrame",
    request_body(content(
        (FrameRequest = "application/json"),
        (FrameForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "One answer per object, in box order (or ascending label order)", body = FrameAnswer),
        (status = 400, description = "`invalid_image`, `invalid_request`, `frame_size_mismatch` (depth or labels not the size of rgb), `box_outside_frame`, `box_too_small`, `too_many_objects` (over `--max-frame-objects`), `no_objects`", body = ErrorBody),
        BodyOrImageTooLarge,
        NeitherJsonNorMultipart,
        InferenceQueueFull,
        NotReadyOrShuttingDown,
        ModelOrStorageFailure,
    ))]
pub(super) async fn classify_frame(
    State(engine): State<Engine>,
    body: JsonOrForm<FrameRequest>,
) -> ApiResult<FrameAnswer> {
    let query = match body {
        JsonOrForm::Json(json) => json.to_query()?,
        JsonOrForm::Form(form) => FrameRequest::form_query(form)?,
    };
    Ok(ApiJson(engine.classify_frame(query).await?.into()))
}
