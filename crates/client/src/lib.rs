//! The one client of a lore server: HTTP (`http`) and gRPC (`grpc`, `lore_proto`'s client with keys and
//! TLS), the launcher that starts a real `lore serve` for tests, benchmarks and the evaluation
//! (`launcher`, with `nats` for fleet members), and the shutdown signal every lore program stops on.

pub mod args;
pub mod grpc;
pub mod http;
pub mod launcher;
pub mod locations;
pub mod nats;
pub mod signal;

pub use args::ClientArgs;
pub use http::{Client, Crop, TlsFiles};
pub use signal::shutdown_signal;
