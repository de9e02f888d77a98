//! Emulated electro-hydraulic plant: the cylinder of eqs (1)–(5) driven through a servo
//! valve, stepped by fixed-step RK4, with the modelling uncertainties and sensor model of a
//! scenario. [`Plant`] is pure and deterministic; [`PlantCycle`] is one tick of the clock
//! owner (apply / hold / fault), driven by the process shell and by the in-process loop.

pub mod bridge;
pub mod cycle;
pub mod device;
pub mod envelope;
pub mod io;
pub mod params;
pub mod physics;
pub mod sensor;

pub use bridge::*;
pub use cycle::*;
pub use device::*;
pub use envelope::*;
pub use io::*;
pub use params::*;
pub use physics::*;
pub use sensor::*;
