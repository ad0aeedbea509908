//! Learning from labelled crops: bulk examples and corrections of the robot's answers.

use super::responses::{
    InferenceOrLearnerQueueFull, InvalidExample, ModelOrStorageFailure, NotReadyOrShuttingDown,
    PayloadTooLarge, UnsupportedMediaType,
};
use super::wire::body::{form_label, JsonOrForm};
use super::wire::examples::{
    CorrectionForm, CorrectionRequest, ExamplesForm, ExamplesRequest, LearnResult, LearnResults,
};
use crate::api::auth::Acting;
use crate::api::error::{ApiJson, ApiResult};
use crate::error::Error;

/// Learn labelled crops immediately (bulk import); each is kept as a representative view.
#[utoipa::path(post, path = "/v1/examples", tag = "recognition", operation_id = "learnExamples",
    request_body(content(
        (ExamplesRequest = "application/json"),
        (ExamplesForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "One result per example", body = LearnResults),
        InvalidExample,
        PayloadTooLarge,
        UnsupportedMediaType,
        InferenceOrLearnerQueueFull,
        NotReadyOrShuttingDown,
        ModelOrStorageFailure,
    ))]
pub(super) async fn learn_examples(
    Acting(engine): Acting,
    body: JsonOrForm<ExamplesRequest>,
) -> ApiResult<LearnResults> {
    let examples = match body {
        JsonOrForm::Json(json) => json
            .examples
            .iter()
            .map(|e| Ok((e.crop.to_input()?, e.label.to_label()?)))
            .collect::<Result<Vec<_>, Error>>()?,
        JsonOrForm::Form(form) => {
            // A form carries one label for all of its crops.
            let label = form_label(&form, "")?
                .ok_or_else(|| Error::InvalidLabel("the form has no `category` field".into()))?;
            form.crops
                .into_iter()
                .map(|crop| (crop, label.clone()))
                .collect()
        }
    };
    let results = engine.learn_examples(examples).await?;
    Ok(ApiJson(results.into()))
}

/// A crop the robot got wrong, with the right label: learned, kept and counted.
#[utoipa::path(post, path = "/v1/corrections", tag = "recognition", operation_id = "correct",
    request_body(content(
        (CorrectionRequest = "application/json"),
        (CorrectionForm = "multipart/form-data"),
    )),
    responses(
        (status = 200, description = "Learned", body = LearnResult),
        InvalidExample,
        PayloadTooLarge,
        UnsupportedMediaType,
        InferenceOrLearnerQueueFull,
        NotReadyOrShuttingDown,
        ModelOrStorageFailure,
    ))]
pub(super) async fn correct(
    Acting(engine): Acting,
    body: JsonOrForm<CorrectionRequest>,
) -> ApiResult<LearnResult> {
    let (crop, label, predicted) = match body {
        JsonOrForm::Json(json) => (
            json.crop.to_input()?,
            json.label.to_label()?,
            json.predicted
                .as_ref()
                .map(|p| p.to_existing_label())
                .transpose()?,
        ),
        JsonOrForm::Form(form) => {
            let label = form_label(&form, "")?
                .ok_or_else(|| Error::InvalidLabel("the form has no `category` field".into()))?;
            let predicted = form_label(&form, "predicted_")?;
            (form.single_crop()?.0, label, predicted)
        }
    };
    Ok(ApiJson(
        engine.correct(crop, label, predicted).await?.into(),
    ))
}
