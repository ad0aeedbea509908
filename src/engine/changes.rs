//! Cheap marks of what changed, for live front-ends (the console's event stream) to poll without reading the
//! store: each is a counter or a length kept in memory.

use serde::Serialize;

use super::Engine;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ChangeMarks {
    /// Changes applied to the network since the service started (learning, forgetting, refreshes).
    pub generation: u64,
    pub nodes: u64,
    pub stored_views: u64,
    /// Crops waiting in the unknown queue.
    pub unknowns: u64,
    /// Changes to the queue since start (queued, seen again, labelled, dismissed, evicted): moves even when
    /// one crop leaves as another arrives and the length stays.
    pub unknown_changes: u64,
    /// Open teaching sessions.
    pub teaching: u64,
    /// Open observation sessions.
    pub observation: u64,
    /// Sessions of either kind opened, closed or expired, and views they took, since start: moves whenever an
    /// open session moves.
    pub session_changes: u64,
}

impl Engine {
    pub fn change_marks(&self) -> ChangeMarks {
        ChangeMarks {
            generation: self.learner().generation(),
            nodes: self.learner().read().node_count() as u64,
            stored_views: self.learner().store().stored_views(),
            unknowns: self.unknowns().len() as u64,
            unknown_changes: self.unknowns().changes(),
            teaching: self.teaching().len() as u64,
            observation: self.observations().len() as u64,
            session_changes: self.session_views()
                + self.teaching().changes()
                + self.observations().changes(),
        }
    }
}
