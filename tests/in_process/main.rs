//! The library in one process on the synthetic feature backend: no model files, no shared data, and
//! milliseconds per test, so the engine's facets and both front-ends are tested on every build.
//!
//! Every test opens its own engine over its own temporary store. The process-wide metrics registry is
//! shared by all of them, so no test asserts on exact metric values in this process (`metrics` compares
//! exact counts in a child process of its own).

#[path = "../common/pki.rs"]
mod pki;
mod support;

mod edges;
mod engine_calibration;
mod engine_observe;
mod engine_recognition;
mod engine_sessions;
mod engine_stats;
mod engine_teach;
mod engine_unknowns;
mod grpc;
mod http;
mod metrics;
mod store_disk;
mod store_fixtures;
mod tls;
