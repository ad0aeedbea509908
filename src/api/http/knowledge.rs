//! What the learner knows (`/v1/knowledge`, `/v1/classes`), and forgetting it.

use axum::extract::State;

use super::responses::{
    BlankCategory, LearnerQueueFull, NoSuchInstance, NotJson, PayloadTooLarge, ShuttingDown,
    StorageFailure,
};
use super::wire::body::LabelRequest;
use super::wire::knowledge::{ClassList, Forgotten, Knowledge};
use crate::api::auth::Acting;
use crate::api::blocking;
use crate::api::error::{ApiJson, ApiPath as Path, ApiResult, ErrorBody};
use crate::engine::Engine;

/// Every category and instance with what it rests on (nodes, inputs, stored views), when it last changed,
/// its held-out accuracy and its corrections.
#[utoipa::path(get, path = "/v1/knowledge", tag = "classes", operation_id = "getKnowledge",
    responses(
        (status = 200, description = "What the service knows", body = Knowledge),
        StorageFailure,
    ))]
pub(super) async fn knowledge(State(engine): State<Engine>) -> ApiResult<Knowledge> {
    Ok(ApiJson(blocking(move || engine.knowledge()).await?.into()))
}

/// Known categories with their instances and node counts.
#[utoipa::path(get, path = "/v1/classes", tag = "classes", operation_id = "listClasses",
    responses(
        (status = 200, description = "Known classes", body = ClassList),
        StorageFailure,
    ))]
pub(super) async fn list_classes(State(engine): State<Engine>) -> ApiResult<ClassList> {
    let classes = blocking(move || engine.classes()).await?;
    Ok(ApiJson(classes.into()))
}

/// Forget a category: its nodes and stored views.
#[utoipa::path(delete, path = "/v1/classes/{category}", tag = "classes", operation_id = "forgetCategory",
    params(("category" = String, Path, pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]", description = "The category to forget (not blank)")),
    responses(
        (status = 200, description = "What was removed", body = Forgotten),
        BlankCategory,
        (status = 404, description = "`not_found`: no such category", body = ErrorBody),
        LearnerQueueFull,
        ShuttingDown,
        StorageFailure,
    ))]
pub(super) async fn forget_category(
    Acting(engine): Acting,
    Path(category): Path<String>,
) -> ApiResult<Forgotten> {
    let done = engine.forget(&category, None).await?;
    Ok(ApiJson(done.into()))
}

/// Forget one instance of a category: its nodes and stored views.
#[utoipa::path(delete, path = "/v1/classes/{category}/{instance}", tag = "classes", operation_id = "forgetInstance",
    params(
        ("category" = String, Path, pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]", description = "The instance's category (not blank)"),
        ("instance" = String, Path, pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]", description = "The instance to forget (not blank)"),
    ),
    responses(
        (status = 200, description = "What was removed", body = Forgotten),
        (status = 400, description = "`invalid_label`: a blank category or instance", body = ErrorBody),
        NoSuchInstance,
        LearnerQueueFull,
        ShuttingDown,
        StorageFailure,
    ))]
pub(super) async fn forget_instance(
    Acting(engine): Acting,
    Path((category, instance)): Path<(String, String)>,
) -> ApiResult<Forgotten> {
    let done = engine.forget(&category, Some(&instance)).await?;
    Ok(ApiJson(done.into()))
}

/// Forget an instance named `views`, whose `DELETE` path is the same as the category's view list.
#[utoipa::path(delete, path = "/v1/classes/{category}/views", tag = "classes", operation_id = "forgetInstanceNamedViews",
    params(("category" = String, Path, pattern = "[^\\t-\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]", description = "The instance's category (not blank)")),
    responses(
        (status = 200, description = "What was removed", body = Forgotten),
        BlankCategory,
        NoSuchInstance,
        LearnerQueueFull,
        ShuttingDown,
        StorageFailure,
    ))]
pub(super) async fn forget_instance_named_views(
    State(engine): State<Engine>,
    Path(category): Path<String>,
) -> ApiResult<Forgotten> {
    let done = engine.forget(&category, Some("views")).await?;
    Ok(ApiJson(done.into()))
}

/// Forget a category, or one instance of it, named in the body: for labels that do not fit in a URL (such
/// as ones learned before labels were limited to 128 bytes). Any existing label is accepted.
#[utoipa::path(post, path = "/v1/classes:forget", tag = "classes", operation_id = "forgetLabel",
    request_body(content = LabelRequest, content_type = "application/json"),
    responses(
        (status = 200, description = "What was removed", body = Forgotten),
        (status = 400, description = "`invalid_label` (a blank category or instance) or `invalid_request` (bad JSON)", body = ErrorBody),
        (status = 404, description = "`not_found`: no such category or instance", body = ErrorBody),
        PayloadTooLarge,
        NotJson,
        LearnerQueueFull,
        ShuttingDown,
        StorageFailure,
    ))]
pub(super) async fn forget_label(
    State(engine): State<Engine>,
    ApiJson(label): ApiJson<LabelRequest>,
) -> ApiResult<Forgotten> {
    let label = label.to_existing_label()?;
    let done = engine
        .forget(&label.category, label.instance.as_deref())
        .await?;
    Ok(ApiJson(done.into()))
}
