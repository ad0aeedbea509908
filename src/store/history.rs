//! The growth history the console charts: one point of the service's size every so often, kept across
//! restarts. The tree is additive: a store without it simply has no history yet, and versions that predate it
//! ignore it, so it needs no schema migration.

use serde::{Deserialize, Serialize};

use super::views::{decode, encode};
use super::Store;
use crate::error::Result;

pub const HISTORY_TREE: &str = "stats_history";

/// Points kept; the oldest go first. At one point a minute while something changes, about two weeks of
/// busy days, and far longer for a service that mostly classifies.
pub const MAX_POINTS: usize = 20_000;

/// The service's size at one moment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct HistoryPoint {
    /// Unix seconds.
    pub at: u64,
    pub classes: u64,
    pub labels: u64,
    pub nodes: u64,
    pub stored_views: u64,
    pub view_bytes: u64,
    pub bytes_on_disk: u64,
    pub unknowns_queued: u64,
    pub inputs_learned: u64,
    pub corrections: u64,
}

impl HistoryPoint {
    /// Whether anything but the time and the disk's size differs: sled's file grows and shrinks on its own,
    /// so it alone does not make a point worth keeping.
    pub fn same_as(&self, other: &HistoryPoint) -> bool {
        HistoryPoint {
            at: 0,
            bytes_on_disk: 0,
            ..*self
        } == HistoryPoint {
            at: 0,
            bytes_on_disk: 0,
            ..*other
        }
    }
}

#[derive(Clone)]
pub struct HistoryStore {
    tree: sled::Tree,
}

impl HistoryStore {
    pub fn open(store: &Store) -> Result<Self> {
        Ok(Self {
            tree: store.tree(HISTORY_TREE)?,
        })
    }

    /// Records a point (replacing one of the same second) and drops the oldest beyond [`MAX_POINTS`]. Not
    /// flushed on its own: a point lost in a crash is a gap in a chart, not a lost write, and the next flush of
    /// the store carries it.
    pub fn record(&self, point: &HistoryPoint) -> Result<()> {
        self.tree.insert(point.at.to_be_bytes(), encode(point)?)?;
        while self.tree.len() > MAX_POINTS {
            match self.tree.pop_min()? {
                Some(_) => {}
                None => break,
            }
        }
        Ok(())
    }

    /// The newest point, if any.
    pub fn last(&self) -> Result<Option<HistoryPoint>> {
        match self.tree.last()? {
            Some((_, raw)) => Ok(Some(decode(&raw)?)),
            None => Ok(None),
        }
    }

    /// Points taken at or after `since` (unix seconds), oldest first, at most `limit` of them: the newest ones
    /// when there are more.
    pub fn since(&self, since: u64, limit: usize) -> Result<Vec<HistoryPoint>> {
        let mut points = Vec::new();
        for entry in self.tree.range(since.to_be_bytes()..).rev() {
            let (_, raw) = entry?;
            points.push(decode(&raw)?);
            if points.len() >= limit {
                break;
            }
        }
        points.reverse();
        Ok(points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(at: u64, nodes: u64) -> HistoryPoint {
        HistoryPoint {
            at,
            nodes,
            ..HistoryPoint::default()
        }
    }

    #[test]
    fn points_come_back_oldest_first_from_a_time_on_and_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        {
            let store = Store::open(dir.path()).unwrap();
            let history = HistoryStore::open(&store).unwrap();
            for (at, nodes) in [(30, 3), (10, 1), (20, 2)] {
                history.record(&point(at, nodes)).unwrap();
            }
            store.flush().unwrap();
        }
        let store = Store::open(dir.path()).unwrap();
        let history = HistoryStore::open(&store).unwrap();
        let all: Vec<u64> = history
            .since(0, 100)
            .unwrap()
            .iter()
            .map(|p| p.nodes)
            .collect();
        assert_eq!(all, [1, 2, 3]);
        let later: Vec<u64> = history
            .since(15, 100)
            .unwrap()
            .iter()
            .map(|p| p.at)
            .collect();
        assert_eq!(later, [20, 30]);
        let newest: Vec<u64> = history.since(0, 2).unwrap().iter().map(|p| p.at).collect();
        assert_eq!(newest, [20, 30], "a limit keeps the newest points");
        assert_eq!(history.last().unwrap().map(|p| p.at), Some(30));
    }

    #[test]
    fn the_disk_size_alone_is_no_change() {
        let a = point(1, 5);
        let b = HistoryPoint {
            at: 99,
            bytes_on_disk: 1 << 20,
            ..a
        };
        assert!(a.same_as(&b));
        assert!(!a.same_as(&point(1, 6)));
    }
}
