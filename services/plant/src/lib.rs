//! Emulated electro-hydraulic plant: the cylinder of eqs (1)–(5) driven through a servo
//! valve, stepped by fixed-step RK4, with the modelling uncertainties and sensor model of a
//! scenario. [`Plant`] is pure and deterministic; [`PlantCycle`] is one tick of the clock
//! owner (apply / hold / fault), driven by the process shell and by the in-process loop.

pub mod cycle;
pub mod device;
pub mod envelope;
pub mod io;
pub mod physics;
pub mod sensor;

pub use cycle::*;
pub use device::*;
pub use envelope::*;
pub use io::*;
pub use physics::*;
pub use sensor::*;

// The plant's parameters are declared once, in the scenario crate (`[plant]`, `[plant.device]`,
// `[uncertainty]`, `[sensor]`); re-exported so the plant's API stays whole.
pub use hil_scenario::device::*;
pub use hil_scenario::plant::*;
