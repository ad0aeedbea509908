//! `/metrics`: the process's registry ([`crate::telemetry`]) with the store and learner gauges read at scrape
//! time.

use crate::engine::Engine;
use crate::telemetry::metrics;

/// Prometheus text exposition. Only figures kept as running totals are read: a scrape neither reads the view
/// store nor refits calibration.
pub fn render(engine: &Engine) -> String {
    metrics().render(&engine.gauges())
}
