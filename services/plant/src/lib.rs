//! Emulated electro-hydraulic plant: the cylinder of eqs (1)–(5) driven through a servo
//! valve, stepped by fixed-step RK4, with the modelling uncertainties and sensor model of a
//! scenario. [`Plant`] is pure and deterministic; [`service`] is the iceoryx2 shell that owns
//! the sample clock.

pub mod params;
pub mod physics;
pub mod sensor;

pub use params::*;
pub use physics::*;
pub use sensor::*;
