//! Wire contract of the HIL stack: payload types, service names, QoS and event ids.
//!
//! Everything a process needs to take part in a run is declared here once, so that a
//! replacement written in C, C++ or Python can be checked against `interfaces/README.md`
//! (whose byte-offset tables the layout tests in this crate assert).
//!
//! All payloads are `#[repr(C)]`, fixed-size, use SI units and carry the tick they are valid
//! for. Fields ending in `_mono_ns` are CLOCK_MONOTONIC wall stamps of this host: they are
//! for timing analysis only and are *not* part of the deterministic stream.

pub mod cleanup;
pub mod device;
pub mod monitor;
pub mod ports;
pub mod wire;

pub use ports::*;
pub use wire::*;
