//! The service's figures: statistics, their history, the fleet and the audit trail.

use axum::extract::State;

use super::params::int64_id;
use super::responses::StorageFailure;
use super::wire::fleet::{FleetQuery, FleetStatus};
use super::wire::stats::{AuditList, AuditQuery, History, HistoryQuery, StatsReport, MAX_SINCE};
use crate::api::blocking;
use crate::api::error::{ApiError, ApiJson, ApiQuery, ApiResult, ErrorBody};
use crate::engine::Engine;
use crate::error::Error;

/// Storage, learner, accuracy and calibration statistics.
#[utoipa::path(get, path = "/v1/stats", tag = "service", operation_id = "getStats",
    responses(
        (status = 200, description = "Current figures", body = StatsReport),
        StorageFailure,
    ))]
pub(super) async fn stats(State(engine): State<Engine>) -> ApiResult<StatsReport> {
    Ok(ApiJson(blocking(move || engine.stats()).await?.into()))
}

/// The growth history: classes, nodes, stored views and bytes over time (a point a minute while something
/// changes, one an hour otherwise; the newest 20,000 are kept).
#[utoipa::path(get, path = "/v1/stats/history", tag = "service", operation_id = "getStatsHistory",
    params(HistoryQuery),
    responses(
        (status = 200, description = "Points, oldest first", body = History),
        (status = 400, description = "`invalid_request`: a bad `since` or an unknown parameter", body = ErrorBody),
        StorageFailure,
    ))]
pub(super) async fn stats_history(
    State(engine): State<Engine>,
    ApiQuery(query): ApiQuery<HistoryQuery>,
) -> ApiResult<History> {
    let since = query.since.unwrap_or(0);
    // The documented bound: the largest integer a JavaScript client reads exactly.
    if since > MAX_SINCE {
        return Err(ApiError(Error::InvalidRequest(format!(
            "since must be a time in unix seconds, at most {MAX_SINCE}"
        ))));
    }
    let points = blocking(move || engine.history_since(since)).await?;
    Ok(ApiJson(points.into()))
}

/// This server's place in its fleet: role, stream position, replica lag, network hash checks, and the other
/// members heard from. `{"enabled": false}` on a server without `--fleet`.
#[utoipa::path(get, path = "/v1/fleet", tag = "service", operation_id = "getFleet",
    params(FleetQuery),
    responses(
        (status = 200, description = "Replication state", body = FleetStatus),
        (status = 400, description = "`invalid_request`: an unknown parameter", body = ErrorBody),
    ))]
pub(super) async fn fleet_status(
    State(engine): State<Engine>,
    ApiQuery(query): ApiQuery<FleetQuery>,
) -> ApiResult<FleetStatus> {
    let with_hash = query.hash.unwrap_or(true);
    Ok(ApiJson(
        blocking(move || Ok(engine.fleet_status(with_hash)))
            .await?
            .into(),
    ))
}

/// The audit trail: recent mutations with their actors, newest first (the newest 10,000 are kept).
#[utoipa::path(get, path = "/v1/audit", tag = "service", operation_id = "listAudit",
    params(AuditQuery),
    responses(
        (status = 200, description = "Recent mutations", body = AuditList),
        (status = 400, description = "`invalid_request`: bad `limit` or `before`, or an unknown parameter", body = ErrorBody),
        StorageFailure,
    ))]
pub(super) async fn audit(
    State(engine): State<Engine>,
    ApiQuery(query): ApiQuery<AuditQuery>,
) -> ApiResult<AuditList> {
    let before = int64_id("before", query.before)?;
    // Out of range either way: the engine names the range.
    let limit = query
        .limit
        .map(|l| usize::try_from(l).unwrap_or(usize::MAX));
    let mutations = blocking(move || engine.audit(query.actor.as_deref(), before, limit)).await?;
    Ok(ApiJson(mutations.into()))
}
