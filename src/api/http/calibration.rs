//! Confidence calibration: fitting the softmax temperature on held-out evidence.

use super::responses::StorageFailure;
use super::wire::calibration::CalibrationFit;
use crate::api::auth::Acting;
use crate::api::error::{ApiJson, ApiResult, ErrorBody};

/// Fit the softmax temperature on the held-out evidence and apply it (persisted).
#[utoipa::path(post, path = "/v1/calibration/fit", tag = "calibration", operation_id = "fitCalibration",
    responses(
        (status = 200, description = "Previous and new temperature, with the calibration at the new one",
            body = CalibrationFit),
        (status = 409, description = "`conflict`: too little evidence, or too few mistakes in it", body = ErrorBody),
        StorageFailure,
    ))]
pub(super) async fn fit_calibration(Acting(engine): Acting) -> ApiResult<CalibrationFit> {
    Ok(ApiJson(engine.fit_calibration().await?.into()))
}
