//! Observation sessions: several views of one object fused into one belief, with a stopping rule and
//! next-view advice.
//!
//! The learner scores each view on its own ([`crate::soinn::Soinn::class_probabilities`] at a fitted
//! temperature, [`calibration`]); a session multiplies those probabilities across views ([`fusion`]) and,
//! when the camera's direction is known, advises the unvisited direction farthest from every visited one
//! ([`viewpoints`]). [`evaluation`] is the ETH-80 held-out-instance protocol the defaults were chosen from.

pub mod calibration;
pub mod evaluation;
pub mod fusion;
pub mod viewpoints;

pub use calibration::{fit_temperature, reliability, DistanceSample, Reliability, ReliabilityBin};
pub use fusion::{
    BeliefReport, Novelty, ObservationSession, ObservePolicy, StopReason, ViewEvidence,
    PROBABILITY_FLOOR,
};
pub use viewpoints::{StepRule, ViewSphere, Viewpoint};
