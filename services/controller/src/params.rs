//! The controller's parameters are declared in the scenario crate (`[controller]`).
pub use hil_scenario::controller::*;
