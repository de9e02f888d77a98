//! Desired motion for the controllers: x_d and its first three derivatives at t = k·T.
//!
//! CIRC needs x_d continuously differentiable up to third order (Assumption 1), so every
//! profile here provides analytic derivatives up to the jerk. New profile kinds (the
//! jerk-limited Ruckig moves) plug in as further [`TrajectoryParams`] variants.

pub mod arctan_sine;

pub use arctan_sine::*;

use hil_model::RangeError;
use serde::{Deserialize, Serialize};

/// x_d and its derivatives at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SetpointState {
    /// x_d.
    pub position_m: f64,
    /// ẋ_d.
    pub velocity_m_per_s: f64,
    /// ẍ_d.
    pub acceleration_m_per_s2: f64,
    /// x_d'''.
    pub jerk_m_per_s3: f64,
}

/// The trajectory of a scenario.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TrajectoryParams {
    /// The paper's x_d = a·atan(sin 2πft)·(1 − e^(−t))/(π/4).
    ArctanSine {
        /// a: amplitude.
        #[serde(default = "default_amplitude")]
        amplitude_m: f64,
        /// f: frequency.
        #[serde(default = "default_frequency")]
        frequency_hz: f64,
    },
}

fn default_amplitude() -> f64 {
    0.02
}
fn default_frequency() -> f64 {
    0.5
}

impl Default for TrajectoryParams {
    fn default() -> Self {
        TrajectoryParams::ArctanSine { amplitude_m: default_amplitude(), frequency_hz: default_frequency() }
    }
}

/// The three profiles of Section IV: (amplitude, frequency) of Tables 2, 3 and 4.
pub const PAPER_PROFILES: [(f64, f64); 3] = [(0.02, 0.5), (0.02, 1.0), (0.01, 0.1)];

impl TrajectoryParams {
    /// Range checks against the stroke [`stroke_min_m`, `stroke_max_m`].
    pub fn validate(&self, stroke: (f64, f64), errors: &mut Vec<RangeError>) {
        match *self {
            TrajectoryParams::ArctanSine { amplitude_m, frequency_hz } => {
                let reach = stroke.0.abs().min(stroke.1.abs());
                hil_model::check_range(errors, "amplitude_m", amplitude_m, 0.0, reach, "m (inside the stroke)");
                hil_model::check_range(errors, "frequency_hz", frequency_hz, 1e-3, 50.0, "Hz");
            }
        }
    }

    /// The default tracking window: the last two periods of the motion (the paper's
    /// Tables 2 and 3 use two periods; Table 4 uses one).
    pub fn default_window_s(&self) -> f64 {
        match *self {
            TrajectoryParams::ArctanSine { frequency_hz, .. } => 2.0 / frequency_hz,
        }
    }

    /// A generator for this trajectory.
    pub fn generator(&self) -> Generator {
        match *self {
            TrajectoryParams::ArctanSine { amplitude_m, frequency_hz } => {
                Generator::ArctanSine(ArctanSine::new(amplitude_m, frequency_hz))
            }
        }
    }
}

/// A trajectory generator sampled at the tick times (enum dispatch, no allocation).
#[derive(Debug, Clone)]
pub enum Generator {
    /// See [`ArctanSine`].
    ArctanSine(ArctanSine),
}

impl Generator {
    /// The setpoint at tick k of period `period_s` (exactly t = k·T: no accumulated time).
    pub fn sample(&mut self, tick: u64, period_s: f64) -> SetpointState {
        match self {
            Generator::ArctanSine(a) => a.at(tick as f64 * period_s),
        }
    }
}
