//! The controller service's pure core: [`ControllerCycle`] (the controller's side of a
//! tick, driven by the process shell and by the in-process loop) and the
//! [`VelocityEstimator`]. The laws themselves, CIRC of Section III (eqs 10–18) and its
//! comparators, are `hil-laws`' ([`Controller`] is the registry's enum). No I/O, clocks,
//! locks or allocation per tick.

pub mod cycle;
pub mod tune;
pub mod velocity;

pub use cycle::*;
pub use hil_laws::*;
pub use velocity::*;
