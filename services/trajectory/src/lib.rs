//! Desired motion for the controllers: x_d and its first three derivatives at t = k·T.
//!
//! CIRC needs x_d continuously differentiable up to third order (Assumption 1). The
//! arctan-sine profiles of the paper are smooth with analytic derivatives. The jerk-limited
//! Ruckig moves have bounded, piecewise-constant jerk; by default they are box-filtered over
//! `smoothing_s` into a jerk-continuous setpoint ([`smoothing`]), see [`ruckig`].

pub mod arctan_sine;
pub mod cycle;
pub mod ruckig;
pub mod smoothing;

pub use arctan_sine::*;
pub use cycle::*;
pub use ruckig::*;

use hil_model::{check_range, RangeError};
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// Jerk-limited point-to-point moves through waypoints (Ruckig), retargetable on line.
    Ruckig(RuckigParams),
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

/// What the trajectory must respect: the stroke and the valve's speed limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionBounds {
    /// Lower end stop.
    pub stroke_min_m: f64,
    /// Upper end stop.
    pub stroke_max_m: f64,
    /// k_t·u_max·√(P_s/2)/A: the largest speed the valve can deliver.
    pub valve_velocity_limit_m_per_s: f64,
}

impl TrajectoryParams {
    /// Range checks (keys relative to `trajectory`), for sample period `period_s`.
    pub fn validate(&self, bounds: &MotionBounds, period_s: f64, errors: &mut Vec<RangeError>) {
        match self {
            TrajectoryParams::ArctanSine { amplitude_m, frequency_hz } => {
                let reach = bounds.stroke_min_m.abs().min(bounds.stroke_max_m.abs());
                check_range(errors, "amplitude_m", *amplitude_m, 0.0, reach, "m (inside the stroke)");
                check_range(errors, "frequency_hz", *frequency_hz, 1e-3, 50.0, "Hz");
            }
            TrajectoryParams::Ruckig(r) => r.validate(bounds, period_s, errors),
        }
    }

    /// The default tracking window: the last two periods of a periodic motion (the paper's
    /// Tables 2 and 3 use two periods; Table 4 uses one), or the whole program of moves.
    pub fn default_window_s(&self) -> f64 {
        match self {
            TrajectoryParams::ArctanSine { frequency_hz, .. } => 2.0 / frequency_hz,
            TrajectoryParams::Ruckig(_) => f64::INFINITY,
        }
    }

    /// A generator for this trajectory with sample period `period_s`, kept inside the stroke.
    pub fn generator(&self, period_s: f64, bounds: &MotionBounds) -> Generator {
        match self {
            TrajectoryParams::ArctanSine { amplitude_m, frequency_hz } => {
                Generator::ArctanSine(ArctanSine::new(*amplitude_m, *frequency_hz), period_s)
            }
            TrajectoryParams::Ruckig(r) => {
                let mut g = RuckigGenerator::new(r, period_s);
                g.set_position_limits(bounds.stroke_min_m, bounds.stroke_max_m);
                Generator::Ruckig(Box::new(g))
            }
        }
    }
}

/// A trajectory generator sampled at the tick times (enum dispatch).
#[derive(Debug)]
pub enum Generator {
    /// See [`ArctanSine`]: random access in k, t = k·T exactly.
    ArctanSine(ArctanSine, f64),
    /// See [`RuckigGenerator`]: sampled in order k = 0, 1, 2, …
    Ruckig(Box<RuckigGenerator>),
}

impl Generator {
    /// The setpoint at tick k. A Ruckig generator must be sampled at consecutive ticks.
    pub fn sample(&mut self, tick: u64) -> SetpointState {
        match self {
            Generator::ArctanSine(a, period_s) => a.at(tick as f64 * *period_s),
            Generator::Ruckig(r) => r.next(tick),
        }
    }

    /// Applies an on-line retarget (Ruckig only); `Err` says why it was refused, and the
    /// current motion then continues unchanged.
    pub fn retarget(&mut self, request: &Retarget, bounds: &MotionBounds) -> Result<(), String> {
        match self {
            Generator::ArctanSine(..) => Err("retargeting needs trajectory.kind = \"ruckig\"".into()),
            Generator::Ruckig(r) => r.retarget(request, bounds),
        }
    }
}
