//! The feature model and the libraries below the engine on real inputs: both inference backends,
//! preprocessing over the RGB-D Object Dataset, and the learner's durability on a real store. The model
//! must be installed (`cargo run --release -- setup-model`); data-dependent tests skip without
//! `../shared/data`.

#[path = "../common/mod.rs"]
mod common;

mod features_candle;
mod features_model;
mod learner_persistence;
mod vision_washington;
