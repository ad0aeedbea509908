//! The growth history behind the console's charts: how many classes, nodes and stored views the service held
//! over time. A point is taken by the server's housekeeping tick and kept when something changed since the
//! last one, or when an hour passed (so a quiet service still shows it was up).

use super::Engine;
use crate::error::Result;
use crate::store::history::{HistoryPoint, MAX_POINTS};

/// A point identical to the last one is still kept after this long.
const QUIET_POINT_SECS: u64 = 3600;

impl Engine {
    /// The service's size now, from running totals only (no view or node is read).
    pub fn history_point(&self) -> Result<HistoryPoint> {
        let learner = self.learner().read().stats();
        let classes = learner
            .classes
            .iter()
            .map(|c| c.label.category.as_str())
            .collect::<std::collections::BTreeSet<_>>()
            .len();
        let totals = self.learner().store().view_totals();
        Ok(HistoryPoint {
            at: crate::store::unix_seconds(),
            classes: classes as u64,
            labels: learner.classes.len() as u64,
            nodes: learner.nodes as u64,
            stored_views: totals.views,
            view_bytes: totals.bytes,
            bytes_on_disk: self.store().bytes_on_disk(),
            unknowns_queued: self.unknowns().len() as u64,
            inputs_learned: learner.inputs,
            corrections: self.counters().report()?.corrections,
        })
    }

    /// Takes a point and keeps it if it says something new; returns whether it was kept.
    pub fn record_history(&self) -> Result<bool> {
        let point = self.history_point()?;
        let history = self.history();
        let keep = match history.last()? {
            Some(last) => {
                !point.same_as(&last) || point.at >= last.at.saturating_add(QUIET_POINT_SECS)
            }
            None => true,
        };
        if keep {
            history.record(&point)?;
        }
        Ok(keep)
    }

    /// Points from `since` (unix seconds) on, oldest first, ending with the service as it is now.
    pub fn history_since(&self, since: u64) -> Result<Vec<HistoryPoint>> {
        let mut points = self.history().since(since, MAX_POINTS)?;
        let now = self.history_point()?;
        // A point taken earlier in this same second may predate a change; the live one replaces it.
        while points.last().is_some_and(|last| last.at >= now.at) {
            points.pop();
        }
        points.push(now);
        Ok(points)
    }
}

#[cfg(test)]
mod tests {
    use crate::store::history::HistoryPoint;

    #[test]
    fn a_new_count_is_a_change_and_the_same_counts_later_are_not() {
        let first = HistoryPoint {
            at: 100,
            nodes: 4,
            ..HistoryPoint::default()
        };
        let later = HistoryPoint { at: 160, ..first };
        assert!(first.same_as(&later));
        let grown = HistoryPoint {
            stored_views: 1,
            ..later
        };
        assert!(!first.same_as(&grown));
    }
}
