//! Offline protocols for the two session algorithms, run on cached features without a server: teaching
//! ([`teach`]: how many views a session needs and what it reaches) and observation ([`observe`]: how
//! accuracy grows with fused views, and where the stopping rule stops). They compare policies quickly;
//! the figures that describe the service come from `lore eval --robot` through the running server.

pub mod observe;
pub mod teach;
