//! lore: lifelong object recognition engine.
//!
//! A long-running service that learns objects incrementally from a robot's RGB-D camera: crops are turned into
//! an RGB and a surface-normals image ([`lore_vision`]), described by CNN features ([`lore_features`]), and
//! learned one at a time by a supervised LB-SOINN ([`lore_learner`]), whose distances are calibrated into
//! confidences by [`lore_calibration`]. One [`engine::Engine`] serves both front-ends in [`api`].

pub mod access;
pub mod api;
pub mod config;
pub mod engine;
pub mod error;
pub mod fleet;
pub mod logging;
pub mod observe;
pub mod openset;
pub mod store;
pub mod teach;
pub mod telemetry;

pub use engine::Engine;
pub use error::{Error, Result};
