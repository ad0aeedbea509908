//! `GET /v1/events`: a server-sent event stream of what changes, for the console to follow without reloading.
//!
//! Each connection polls the engine's in-memory change marks (no store read) and sends a `change` event when
//! they move; callers allowed statistics also get the full `stats` report, at most every few seconds while
//! things change and now and then while they don't. The figures the stream costs are taken off the async
//! workers, so a console watching never delays a classify.

use std::convert::Infallible;
use std::time::{Duration, Instant};

use axum::response::sse::{Event, KeepAlive, Sse};
use futures::Stream;
use tokio::sync::watch;

use super::wire::stats as wire;
use crate::access::{Caller, Operation};
use crate::api::blocking;
use crate::engine::changes::ChangeMarks;

/// How often a connection looks at the change marks.
const POLL: Duration = Duration::from_millis(500);
/// Fewest seconds between two `stats` events while things change: the report reads the store.
const STATS_EVERY: Duration = Duration::from_secs(5);
/// Most seconds between two `stats` events while nothing changes (counters like classifications still move).
const STATS_AT_LEAST: Duration = Duration::from_secs(30);
const KEEP_ALIVE: Duration = Duration::from_secs(15);

/// Resolves the server's shutdown for long-lived responses: a stream ends when it fires, so a graceful
/// shutdown is not held up by consoles that are still watching.
#[derive(Clone)]
pub struct Closing(pub watch::Receiver<bool>);

/// The stream for one caller.
pub fn stream(
    engine: crate::engine::Engine,
    caller: &Caller,
    closing: Option<Closing>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let with_stats = caller.role.may(Operation::Stats);
    let events = async_stream::stream! {
        let mut closing = closing.map(|c| c.0);
        let mut tick = tokio::time::interval(POLL);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut last: Option<ChangeMarks> = None;
        let mut stats_for: Option<(ChangeMarks, Instant)> = None;
        loop {
            tokio::select! {
                _ = tick.tick() => {}
                _ = stopped(&mut closing) => break,
            }
            let engine_now = engine.clone();
            let Ok(marks) = blocking(move || Ok(engine_now.change_marks())).await else {
                break;
            };
            if last != Some(marks) {
                last = Some(marks);
                if let Ok(event) = Event::default().event("change").json_data(wire::ChangeMarks::from(marks)) {
                    yield Ok(event);
                }
            }
            if !with_stats {
                continue;
            }
            let due = match stats_for {
                None => true,
                Some((seen, at)) => {
                    (seen != marks && at.elapsed() >= STATS_EVERY) || at.elapsed() >= STATS_AT_LEAST
                }
            };
            if due {
                stats_for = Some((marks, Instant::now()));
                let engine_now = engine.clone();
                match blocking(move || engine_now.stats()).await {
                    Ok(report) => {
                        if let Ok(event) = Event::default().event("stats").json_data(wire::StatsReport::from(report)) {
                            yield Ok(event);
                        }
                    }
                    Err(e) => tracing::warn!(error = %e, "statistics for the event stream failed"),
                }
            }
        }
    };
    Sse::new(events).keep_alive(KeepAlive::new().interval(KEEP_ALIVE).text("keep-alive"))
}

/// Waits for the shutdown signal; forever when there is none (a router used without a server).
async fn stopped(closing: &mut Option<watch::Receiver<bool>>) {
    match closing {
        Some(rx) => {
            if rx.wait_for(|stop| *stop).await.is_err() {
                std::future::pending::<()>().await;
            }
        }
        None => std::future::pending::<()>().await,
    }
}
