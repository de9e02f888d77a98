//! `[safety]`: the limits of the clock owner's safety envelope (checked in `hil_plant::Envelope`).
use hil_model::{check_range, RangeError};
use serde::{Deserialize, Serialize};

use crate::plant::PlantParams;

/// `[safety]`: limits that the `nominal` and `realistic` presets never reach.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyParams {
    /// Check the envelope (on by default).
    pub enabled: bool,
    /// Soft stroke limit below: measured position under it is a breach.
    pub position_min_m: f64,
    /// Soft stroke limit above.
    pub position_max_m: f64,
    /// Measured chamber pressures must stay within [P_r − margin, P_s + margin].
    pub pressure_margin_pa: f64,
    /// Largest |velocity| (measured, or the difference of two measured positions).
    pub max_velocity_m_per_s: f64,
    /// A sensor set whose position and both pressures repeat bit for bit for this many
    /// ticks while the valve is open (|u| ≥ `frozen_min_voltage_v`) and the piston is off
    /// its end stops is frozen; 0 turns the check off.
    pub frozen_ticks: u32,
    /// See `frozen_ticks`.
    pub frozen_min_voltage_v: f64,
}

impl SafetyParams {
    /// The defaults (a `const`, for tables of configurations).
    pub const DEFAULT: Self = Self {
        enabled: true,
        position_min_m: -0.038,
        position_max_m: 0.038,
        pressure_margin_pa: 1e6,
        max_velocity_m_per_s: 0.5,
        frozen_ticks: 200,
        frozen_min_voltage_v: 0.5,
    };
}

impl Default for SafetyParams {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl SafetyParams {
    /// Range checks (the soft limits lie inside the end stops).
    pub fn validate(&self, plant: &PlantParams, errors: &mut Vec<RangeError>) {
        check_range(
            errors,
            "position_min_m",
            self.position_min_m,
            plant.stroke_min_m,
            0.0,
            "m (within plant.stroke_min_m ..= 0)",
        );
        check_range(
            errors,
            "position_max_m",
            self.position_max_m,
            0.0,
            plant.stroke_max_m,
            "m (within 0 ..= plant.stroke_max_m)",
        );
        check_range(errors, "pressure_margin_pa", self.pressure_margin_pa, 0.0, 1e8, "Pa");
        check_range(errors, "max_velocity_m_per_s", self.max_velocity_m_per_s, 1e-4, 100.0, "m/s");
        if self.frozen_ticks > 1_000_000 {
            errors.push(RangeError {
                key: "frozen_ticks".into(),
                message: format!("{} is out of range: allowed 0 (off) ..= 1000000 ticks", self.frozen_ticks),
            });
        }
        check_range(errors, "frozen_min_voltage_v", self.frozen_min_voltage_v, 0.0, 100.0, "V");
    }
}
