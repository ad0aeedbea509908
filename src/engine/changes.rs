//! Cheap marks of what changed, for live front-ends (the console's event stream) to poll without reading the
//! store: each is a counter or a length kept in memory.

use serde::Serialize;

use super::Engine;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, utoipa::ToSchema)]
pub struct ChangeMarks {
    /// Changes applied to the network since the service started (learning, forgetting, refreshes).
    pub generation: u64,
    pub nodes: u64,
    pub stored_views: u64,
    /// Crops waiting in the unknown queue.
    pub unknowns: u64,
    /// Open teaching sessions.
    pub teaching: u64,
    /// Open observation sessions.
    pub observation: u64,
    /// Views offered to teaching sessions and to observation sessions (in memory, since start): moves when
    /// an open session moves.
    pub session_views: u64,
}

impl Engine {
    pub fn change_marks(&self) -> ChangeMarks {
        ChangeMarks {
            generation: self.learner().generation(),
            nodes: self.learner().read().node_count() as u64,
            stored_views: self.learner().store().stored_views(),
            unknowns: self.unknowns().len() as u64,
            teaching: self.teaching().len() as u64,
            observation: self.observations().len() as u64,
            session_views: self.session_views(),
        }
    }
}
