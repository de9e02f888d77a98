//! `[trajectory]`: the desired motion (the paper's arctan-sine, or Ruckig moves through
//! waypoints), its range checks, and the bounds it must respect.
use hil_model::{check_range, RangeError};
use serde::{Deserialize, Serialize};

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
}

/// One waypoint of a Ruckig program.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Target position.
    pub position_m: f64,
    /// Target velocity on arrival (default 0; non-zero only without a dwell).
    #[serde(default)]
    pub velocity_m_per_s: f64,
    /// Target acceleration on arrival (default 0).
    #[serde(default)]
    pub acceleration_m_per_s2: f64,
    /// Time to hold still after arrival.
    #[serde(default)]
    pub dwell_s: f64,
}

/// `[trajectory]` with `kind = "ruckig"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuckigParams {
    /// Position at tick 0 (at rest).
    #[serde(default)]
    pub start_position_m: f64,
    /// v_max.
    pub max_velocity_m_per_s: f64,
    /// a_max.
    pub max_acceleration_m_per_s2: f64,
    /// j_max.
    pub max_jerk_m_per_s3: f64,
    /// The program, in order.
    #[serde(default)]
    pub waypoints: Vec<Waypoint>,
    /// τ_s: width of the box filter that makes the setpoint jerk-continuous (Assumption 1);
    /// a whole number of sample periods, at most 0.1 s; 0 sends raw Ruckig samples.
    #[serde(default = "default_smoothing_s")]
    pub smoothing_s: f64,
}

/// The default τ_s: 8 periods at T = 500 µs; snap ≤ 2·j_max/τ_s = 25 000 m/s⁴ at j_max = 50 m/s³.
pub const DEFAULT_SMOOTHING_S: f64 = 0.004;

/// The largest τ_s: 200 periods at T = 500 µs (the box delays a move by up to τ_s).
pub const MAX_SMOOTHING_S: f64 = 0.1;

fn default_smoothing_s() -> f64 {
    DEFAULT_SMOOTHING_S
}

/// τ_s / T when it is a whole number (to 1e-9), else `None`.
pub fn whole_periods(smoothing_s: f64, period_s: f64) -> Option<usize> {
    let n = smoothing_s / period_s;
    ((n - n.round()).abs() <= 1e-9 * n.max(1.0)).then_some(n.round() as usize)
}

/// Range checks of a set of limits [v_max, a_max, j_max] under key prefix `prefix`.
pub fn check_limits(errors: &mut Vec<RangeError>, prefix: &str, l: [f64; 3], v_valve: f64) {
    check_range(
        errors,
        &format!("{prefix}max_velocity_m_per_s"),
        l[0],
        1e-9,
        v_valve,
        "m/s (above zero, at most the valve's k_t·u_max·√(P_s/2)/A)",
    );
    check_range(errors, &format!("{prefix}max_acceleration_m_per_s2"), l[1], 1e-9, 1e4, "m/s² (above zero)");
    check_range(errors, &format!("{prefix}max_jerk_m_per_s3"), l[2], 1e-9, 1e7, "m/s³ (above zero)");
}

impl RuckigParams {
    /// Range checks (keys relative to `trajectory`), for sample period `period_s`.
    pub fn validate(&self, b: &MotionBounds, period_s: f64, errors: &mut Vec<RangeError>) {
        check_limits(errors, "", self.limits(), b.valve_velocity_limit_m_per_s);
        let tau = self.smoothing_s;
        check_range(errors, "smoothing_s", tau, 0.0, MAX_SMOOTHING_S, "s (0 = raw Ruckig)");
        if (0.0..=MAX_SMOOTHING_S).contains(&tau) && period_s > 0.0 && whole_periods(tau, period_s).is_none() {
            let n = (tau / period_s).floor();
            errors.push(RangeError {
                key: "smoothing_s".into(),
                message: format!(
                    "{tau} is not a whole number of sample periods: allowed 0 ..= {MAX_SMOOTHING_S} s in steps of timing.period_us (T = {period_s} s), e.g. {} or {} s",
                    (n * period_s * 1e9).round() / 1e9,
                    ((n + 1.0) * period_s * 1e9).round() / 1e9
                ),
            });
        }
        let inside = |e: &mut Vec<RangeError>, k: &str, x: f64| {
            check_range(e, k, x, b.stroke_min_m, b.stroke_max_m, "m (inside the stroke)")
        };
        inside(errors, "start_position_m", self.start_position_m);
        if self.waypoints.is_empty() {
            errors.push(RangeError { key: "waypoints".into(), message: "at least one waypoint is needed".into() });
        }
        for (i, w) in self.waypoints.iter().enumerate() {
            let k = |f: &str| format!("waypoints[{i}].{f}");
            inside(errors, &k("position_m"), w.position_m);
            check_range(
                errors,
                &k("velocity_m_per_s"),
                w.velocity_m_per_s,
                -self.max_velocity_m_per_s,
                self.max_velocity_m_per_s,
                "m/s (within ±max_velocity_m_per_s)",
            );
            check_range(
                errors,
                &k("acceleration_m_per_s2"),
                w.acceleration_m_per_s2,
                -self.max_acceleration_m_per_s2,
                self.max_acceleration_m_per_s2,
                "m/s² (within ±max_acceleration_m_per_s2)",
            );
            check_range(errors, &k("dwell_s"), w.dwell_s, 0.0, 86400.0, "s");
            if w.dwell_s > 0.0 && (w.velocity_m_per_s != 0.0 || w.acceleration_m_per_s2 != 0.0) {
                errors.push(RangeError {
                    key: k("dwell_s"),
                    message: "a dwell needs the waypoint reached at rest (velocity and acceleration 0)".into(),
                });
            }
        }
        if let Some(last) = self.waypoints.last() {
            if last.velocity_m_per_s != 0.0 || last.acceleration_m_per_s2 != 0.0 {
                errors.push(RangeError {
                    key: format!("waypoints[{}].velocity_m_per_s", self.waypoints.len() - 1),
                    message: "the last waypoint must be reached at rest".into(),
                });
            }
        }
    }

    /// [v_max, a_max, j_max].
    pub fn limits(&self) -> [f64; 3] {
        [self.max_velocity_m_per_s, self.max_acceleration_m_per_s2, self.max_jerk_m_per_s3]
    }
}
