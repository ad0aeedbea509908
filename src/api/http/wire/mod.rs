//! The HTTP API's JSON contract: every body a handler reads or writes, and every schema `/openapi.json`
//! shows. The engine's types stay free of the wire: each type here mirrors one of them field for field
//! (same names, order and serde attributes, so the JSON is the same) and converts from it, or, for request
//! bodies, into it. Conversions destructure the engine value, so a field added there fails to build here
//! until the contract takes a position on it.
//!
//! The multipart forms (`...Form`) exist only for the document: `body::read_multipart` reads every form
//! part by part, each `rgb` file starting a crop and the `depth` and `mask` files after it belonging to it.

/// `From` both ways between a wire enum without data and the engine enum it mirrors, variant for variant;
/// the matches are exhaustive, so a variant added on either side fails to build until the other has it.
macro_rules! mirror_unit_enum {
    ($wire:ident, $engine:ty, [$($variant:ident),+ $(,)?]) => {
        impl From<$engine> for $wire {
            fn from(value: $engine) -> Self {
                type Engine = $engine;
                match value {
                    $(Engine::$variant => Self::$variant,)+
                }
            }
        }

        impl From<$wire> for $engine {
            fn from(value: $wire) -> Self {
                match value {
                    $($wire::$variant => Self::$variant,)+
                }
            }
        }
    };
}

pub mod body;
pub mod calibration;
pub mod examples;
pub mod fleet;
pub mod knowledge;
pub mod observation;
pub mod recognition;
pub mod service;
pub mod stats;
pub mod teaching;
pub mod unknowns;
pub mod views;
