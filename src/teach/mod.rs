//! Teaching sessions: a tutor shows the robot a new object, the robot captures
//! views, and the session learns as few of them as it needs, keeping only
//! those.
//!
//! A session trains a private fork of the live network (`Soinn::fork`: its
//! own nodes, the whitening statistics shared until it needs its own), so
//! classification never sees a half-taught label; commit hands the engine the
//! exact learning sequence to replay into the live network through its single
//! writer, abort drops the fork. Views arrive one at a time as the robot captures them; each
//! is scored before anything is learned from it (test, then train), the hardest
//! views not yet recognised are learned, and the session stops once several
//! arrivals in a row were recognised on arrival. Judging on views already
//! trained on, as the view-sampling paper does, stops after the first view,
//! since every captured view is then recognised trivially (see
//! `docs/evaluation.md` for the measurements).

mod measure;
pub mod policy;
pub mod session;

pub use policy::{Selection, StopRule, TeachPolicy};
pub use session::{CommitPlan, CurvePoint, SessionState, TeachReport, TeachSession, TeachingStop};

use lore_learner::SoinnError;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TeachError {
    #[error(transparent)]
    Network(#[from] SoinnError),
    #[error("the session is {0:?}")]
    Closed(SessionState),
    #[error("no views captured yet")]
    NoViews,
    #[error("invalid teaching policy: {0}")]
    InvalidPolicy(String),
    #[error("invalid protocol: {0}")]
    InvalidProtocol(String),
}

impl TeachError {
    /// Stable machine-readable code.
    pub fn code(&self) -> &'static str {
        match self {
            Self::Network(e) => e.code(),
            Self::Closed(_) => "session_closed",
            Self::NoViews => "no_views",
            Self::InvalidPolicy(_) | Self::InvalidProtocol(_) => "invalid_config",
        }
    }
}
