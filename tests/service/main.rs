//! End to end through the real `lore` binary: the real feature model, real HTTP and gRPC servers on
//! ephemeral loopback ports, a real store in a temporary directory, and real images from
//! `../shared/data` (tests that need data skip without it). One module per area; they run in parallel,
//! each with its own server and data directory.

#[path = "../common/mod.rs"]
mod common;

mod augment_e2e;
mod auth_e2e;
mod calibration_e2e;
mod console_api_e2e;
mod frames_e2e;
mod modality_e2e;
mod observe_e2e;
mod recognition_e2e;
mod service_e2e;
mod session_memory_e2e;
mod stability_e2e;
mod teach_e2e;
mod tls_e2e;
mod unknowns_e2e;
