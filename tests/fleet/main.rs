//! The fleet end to end: a real `nats-server` with JetStream, one `lore serve` writer and replicas following
//! its journal stream, each with the real feature model and its own store, taught real ETH-80 views. Tests
//! skip with a message when `nats-server` or the images are absent (`LORE_REQUIRE_NATS=1` makes a missing
//! server a failure). Each test runs its own NATS server and processes, one test at a time.

#[path = "../common/mod.rs"]
mod common;

mod harness;

mod bootstrap;
mod disabled;
mod outage;
mod replicas;
mod writers;
