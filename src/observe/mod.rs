//! Observation sessions: several views of one object fused into one belief, with a stopping rule and
//! next-view advice.
//!
//! The learner scores each view on its own ([`lore_learner::Soinn::class_probabilities`] at a fitted
//! temperature, [`lore_calibration`]); a session multiplies those probabilities across views ([`fusion`]) and,
//! when the camera's direction is known, advises the unvisited direction farthest from every visited one
//! ([`viewpoints`]). The ETH-80 held-out-instance protocol
//! the defaults were chosen from is `lore_lab::eval::sessions::observe` (crates/lab).

pub mod bounds;
pub mod fusion;
pub mod viewpoints;

pub use fusion::{
    BeliefReport, Novelty, ObservationSession, ObservationStop, ObservePolicy, ViewEvidence,
    PROBABILITY_FLOOR,
};
pub use viewpoints::{StepRule, ViewSphere, Viewpoint};
