//! The failure responses several operations share, each declared once: an operation lists them by type in
//! its `responses(...)` beside its own. Every one answers the error body. A failure whose meaning differs per
//! operation (most `400`s, `404`s and `409`s) is described inline where it arises.

use utoipa::IntoResponses;

use crate::api::error::ErrorBody;

#[derive(IntoResponses)]
#[response(
    status = 400,
    description = "`invalid_request`: the id is not a number"
)]
pub struct IdNotANumber(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(
    status = 400,
    description = "`invalid_image`, `invalid_label` or `invalid_request`"
)]
pub struct InvalidExample(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 400, description = "`invalid_label`: a blank category")]
pub struct BlankCategory(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(
    status = 404,
    description = "`not_found`: no open session with this id"
)]
pub struct NoOpenSession(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 404, description = "`not_found`: no such instance")]
pub struct NoSuchInstance(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 404, description = "`unknown_not_found`")]
pub struct UnknownNotFound(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 413, description = "`payload_too_large`")]
pub struct PayloadTooLarge(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(
    status = 413,
    description = "`payload_too_large`: body or image too large"
)]
pub struct BodyOrImageTooLarge(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 415, description = "`unsupported_media_type`")]
pub struct UnsupportedMediaType(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 415, description = "`unsupported_media_type`: not JSON")]
pub struct NotJson(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(
    status = 415,
    description = "`unsupported_media_type`: neither JSON nor multipart"
)]
pub struct NeitherJsonNorMultipart(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 429, description = "`overloaded`: the learner queue is full")]
pub struct LearnerQueueFull(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(
    status = 429,
    description = "`overloaded`: the inference queue is full"
)]
pub struct InferenceQueueFull(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(
    status = 429,
    description = "`overloaded`: inference or learner queue full"
)]
pub struct InferenceOrLearnerQueueFull(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(
    status = 429,
    description = "`overloaded`: the inference queue is full; `session_memory_exhausted` (with `Retry-After`): open sessions hold all the memory they may"
)]
pub struct InferenceQueueOrSessionMemoryFull(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 500, description = "Storage failure")]
pub struct StorageFailure(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 500, description = "Model failure")]
pub struct ModelFailure(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 500, description = "Model or storage failure")]
pub struct ModelOrStorageFailure(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 503, description = "`shutting_down`")]
pub struct ShuttingDown(pub ErrorBody<'static>);

#[derive(IntoResponses)]
#[response(status = 503, description = "`not_ready` or `shutting_down`")]
pub struct NotReadyOrShuttingDown(pub ErrorBody<'static>);
