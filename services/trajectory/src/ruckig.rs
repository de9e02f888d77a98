//! Jerk-limited moves through waypoints, generated on line with Ruckig (the `rsruckig` port),
//! with Ruckig's control cycle equal to the sample period T: setpoint k is the state at
//! exactly t = k·T (tick 0 is the start state).
//!
//! **Jerk.** A Ruckig profile has bounded, piecewise-constant jerk, so x_d''' is not
//! continuous as Assumption 1 asks: it steps at the profile's switch instants. The
//! setpoint carries the jerk of the profile segment that contains t = k·T (Ruckig's own
//! sampling), so at a switch the controller sees x_d''' jump between two consecutive ticks
//! by at most 2·j_max, and CIRC's feed-forward α̇_2c jumps with it (by 100 m/s³ / g_1 ≈ 3.5 mV
//! of valve voltage at j_max = 50 m/s³). Position, velocity and acceleration stay continuous.
//!
//! **Retargeting.** A valid [`Retarget`] replaces the rest of the program: a new move from
//! the current setpoint state (position, velocity, acceleration) to the new target, then
//! hold. An invalid one is refused and the motion continues. New limits are refused unless
//! the current state can stay within them: |a| ≤ a_max and v + a·|a|/(2·j_max) within
//! ±v_max (the velocity reached while the acceleration is brought to zero).

use hil_model::{check_range, RangeError};
use rsruckig::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{MotionBounds, SetpointState};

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
}

/// An on-line change of target (and optionally of limits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Retarget {
    /// New target position (reached at rest).
    pub position_m: f64,
    /// New limits, or `None` to keep the current ones.
    pub limits: Option<[f64; 3]>,
}

fn check_limits(errors: &mut Vec<RangeError>, prefix: &str, l: [f64; 3], v_valve: f64) {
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
    /// Range checks (keys relative to `trajectory`).
    pub fn validate(&self, b: &MotionBounds, errors: &mut Vec<RangeError>) {
        check_limits(errors, "", self.limits(), b.valve_velocity_limit_m_per_s);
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

    fn limits(&self) -> [f64; 3] {
        [self.max_velocity_m_per_s, self.max_acceleration_m_per_s2, self.max_jerk_m_per_s3]
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// At tick 0: emit the start state.
    Start,
    /// Moving to waypoint `usize` (or to the retarget when `usize::MAX`).
    Moving(usize),
    /// Holding after waypoint `usize` until this tick.
    Dwelling(usize, u64),
    /// Holding the final position.
    Done,
}

const RETARGET: usize = usize::MAX;

/// The on-line generator.
pub struct RuckigGenerator {
    otg: Ruckig<1, ThrowErrorHandler>,
    input: InputParameter<1>,
    output: OutputParameter<1>,
    waypoints: Vec<Waypoint>,
    retarget: Option<Retarget>,
    period_s: f64,
    phase: Phase,
    state: SetpointState,
    next_tick: u64,
}

impl core::fmt::Debug for RuckigGenerator {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RuckigGenerator").field("phase", &self.phase).field("state", &self.state).finish()
    }
}

impl RuckigGenerator {
    /// A generator at tick 0 (validated parameters).
    pub fn new(p: &RuckigParams, period_s: f64) -> Self {
        let mut input = InputParameter::new(None);
        input.current_position[0] = p.start_position_m;
        input.max_velocity[0] = p.max_velocity_m_per_s;
        input.max_acceleration[0] = p.max_acceleration_m_per_s2;
        input.max_jerk[0] = p.max_jerk_m_per_s3;
        Self {
            otg: Ruckig::new(None, period_s),
            input,
            output: OutputParameter::new(None),
            waypoints: p.waypoints.clone(),
            retarget: None,
            period_s,
            phase: Phase::Start,
            state: SetpointState { position_m: p.start_position_m, ..Default::default() },
            next_tick: 0,
        }
    }

    /// The last generated setpoint.
    pub fn state(&self) -> SetpointState {
        self.state
    }

    /// Applies the stroke to Ruckig's position limits.
    pub fn set_position_limits(&mut self, min_m: f64, max_m: f64) {
        self.input.min_position = Some(DataArrayOrVec::Stack([min_m]));
        self.input.max_position = Some(DataArrayOrVec::Stack([max_m]));
    }

    fn aim(&mut self, target: f64, v: f64, a: f64) {
        self.input.current_position[0] = self.state.position_m;
        self.input.current_velocity[0] = self.state.velocity_m_per_s;
        self.input.current_acceleration[0] = self.state.acceleration_m_per_s2;
        self.input.target_position[0] = target;
        self.input.target_velocity[0] = v;
        self.input.target_acceleration[0] = a;
    }

    fn start_waypoint(&mut self, i: usize) {
        match self.waypoints.get(i).copied() {
            Some(w) => {
                self.aim(w.position_m, w.velocity_m_per_s, w.acceleration_m_per_s2);
                self.phase = Phase::Moving(i);
            }
            None => self.phase = Phase::Done,
        }
    }

    fn hold(&mut self) {
        self.state.velocity_m_per_s = 0.0;
        self.state.acceleration_m_per_s2 = 0.0;
        self.state.jerk_m_per_s3 = 0.0;
    }

    /// Setpoint of tick `tick` (which must be the next one).
    pub fn next(&mut self, tick: u64) -> SetpointState {
        debug_assert_eq!(tick, self.next_tick, "a Ruckig generator is sampled at consecutive ticks");
        self.next_tick = tick + 1;
        match self.phase {
            Phase::Start => {
                self.start_waypoint(0);
                return self.state;
            }
            Phase::Dwelling(i, until) => {
                if tick < until {
                    return self.state;
                }
                self.start_waypoint(i + 1);
            }
            Phase::Done => return self.state,
            Phase::Moving(_) => {}
        }
        if let Phase::Moving(i) = self.phase {
            match self.otg.update(&self.input, &mut self.output) {
                Ok(result) => {
                    self.state = SetpointState {
                        position_m: self.output.new_position[0],
                        velocity_m_per_s: self.output.new_velocity[0],
                        acceleration_m_per_s2: self.output.new_acceleration[0],
                        jerk_m_per_s3: self.output.new_jerk[0],
                    };
                    self.output.pass_to_input(&mut self.input);
                    if result == RuckigResult::Finished {
                        self.arrive(i, tick);
                    }
                }
                Err(_) => {
                    // cannot happen for validated inputs; hold still rather than move wrongly
                    self.hold();
                    self.phase = Phase::Done;
                }
            }
        }
        self.state
    }

    fn arrive(&mut self, i: usize, tick: u64) {
        let (target, v, a, dwell) = if i == RETARGET {
            (self.retarget.map_or(self.state.position_m, |r| r.position_m), 0.0, 0.0, 0.0)
        } else {
            let w = self.waypoints[i];
            (w.position_m, w.velocity_m_per_s, w.acceleration_m_per_s2, w.dwell_s)
        };
        // Ruckig ends exactly on the target state; make it bit-exact
        self.state.position_m = target;
        self.state.velocity_m_per_s = v;
        self.state.acceleration_m_per_s2 = a;
        if v == 0.0 && a == 0.0 {
            self.state.jerk_m_per_s3 = 0.0;
        }
        if i == RETARGET {
            self.phase = Phase::Done;
        } else if dwell > 0.0 {
            self.phase = Phase::Dwelling(i, tick + 1 + (dwell / self.period_s).round() as u64);
        } else {
            self.start_waypoint(i + 1);
        }
    }

    /// Validates and applies a retarget from the current setpoint state.
    pub fn retarget(&mut self, r: &Retarget, b: &MotionBounds) -> Result<(), String> {
        let mut errors = Vec::new();
        check_range(&mut errors, "position_m", r.position_m, b.stroke_min_m, b.stroke_max_m, "m (inside the stroke)");
        if let Some(l) = r.limits {
            check_limits(&mut errors, "", l, b.valve_velocity_limit_m_per_s);
        }
        if let Some(e) = errors.first() {
            return Err(format!("target {}: {}", e.key, e.message));
        }
        if let Some(l) = r.limits {
            // The new limits must hold from this tick on: |a| within a_max, and the velocity
            // reached while the acceleration is brought to zero at j_max, v + a·|a|/(2·j_max),
            // within v_max. Otherwise no profile can stay inside them.
            let (v, acc) = (self.state.velocity_m_per_s, self.state.acceleration_m_per_s2);
            let v_peak = v + acc * acc.abs() / (2.0 * l[2]);
            if acc.abs() > l[1] || v.abs() > l[0] || v_peak.abs() > l[0] {
                return Err(format!(
                    "new limits below the current motion (v = {v:.4} m/s, a = {acc:.4} m/s², velocity peak under the new jerk limit {v_peak:.4} m/s)"
                ));
            }
            self.input.max_velocity[0] = l[0];
            self.input.max_acceleration[0] = l[1];
            self.input.max_jerk[0] = l[2];
        }
        self.retarget = Some(*r);
        self.aim(r.position_m, 0.0, 0.0);
        self.phase = Phase::Moving(RETARGET);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 500e-6;
    const BOUNDS: MotionBounds =
        MotionBounds { stroke_min_m: -0.04, stroke_max_m: 0.04, valve_velocity_limit_m_per_s: 0.2958 };

    /// The point-to-point preset: 0 → 20 mm → −10 mm → 0 with dwells.
    pub fn preset() -> RuckigParams {
        RuckigParams {
            start_position_m: 0.0,
            max_velocity_m_per_s: 0.1,
            max_acceleration_m_per_s2: 1.0,
            max_jerk_m_per_s3: 50.0,
            waypoints: vec![
                Waypoint { position_m: 0.02, velocity_m_per_s: 0.0, acceleration_m_per_s2: 0.0, dwell_s: 0.5 },
                Waypoint { position_m: -0.01, velocity_m_per_s: 0.0, acceleration_m_per_s2: 0.0, dwell_s: 0.5 },
                Waypoint { position_m: 0.0, velocity_m_per_s: 0.0, acceleration_m_per_s2: 0.0, dwell_s: 0.0 },
            ],
        }
    }

    fn assert_continuous_and_limited(s: &[SetpointState], l: [f64; 3]) {
        let tol = 1e-9;
        for (k, w) in s.windows(2).enumerate() {
            let (a, b) = (w[0], w[1]);
            assert!(b.velocity_m_per_s.abs() <= l[0] * (1.0 + tol), "v at {k}: {b:?}");
            assert!(b.acceleration_m_per_s2.abs() <= l[1] * (1.0 + tol), "a at {k}: {b:?}");
            assert!(b.jerk_m_per_s3.abs() <= l[2] * (1.0 + tol), "j at {k}: {b:?}");
            // one tick cannot move further than the bounded next derivative allows
            assert!(
                (b.position_m - a.position_m).abs() <= l[0] * T * (1.0 + tol) + 1e-15,
                "x jumps at {k}: {a:?} {b:?}"
            );
            assert!(
                (b.velocity_m_per_s - a.velocity_m_per_s).abs() <= l[1] * T * (1.0 + tol) + 1e-15,
                "v jumps at {k}"
            );
            assert!(
                (b.acceleration_m_per_s2 - a.acceleration_m_per_s2).abs() <= l[2] * T * (1.0 + tol) + 1e-12,
                "a jumps at {k}"
            );
        }
    }

    fn run(g: &mut RuckigGenerator, from: u64, n: u64) -> Vec<SetpointState> {
        (from..from + n).map(|k| g.next(k)).collect()
    }

    #[test]
    fn the_preset_respects_limits_reaches_waypoints_and_dwells() {
        let p = preset();
        let mut e = Vec::new();
        p.validate(&BOUNDS, &mut e);
        assert!(e.is_empty(), "{e:?}");
        let mut g = RuckigGenerator::new(&p, T);
        let s = run(&mut g, 0, 6000);
        assert_eq!(s[0], SetpointState::default(), "tick 0 is the start state");
        assert_continuous_and_limited(&s, p.limits());
        // every waypoint is reached exactly and held for its dwell
        for (target, dwell) in [(0.02, 0.5), (-0.01, 0.5)] {
            let first =
                s.iter().position(|x| x.position_m == target).unwrap_or_else(|| panic!("{target} never reached"));
            let held = s[first..].iter().take_while(|x| x.position_m == target && x.velocity_m_per_s == 0.0).count();
            assert!((held as f64 * T - dwell).abs() <= 2.0 * T, "held {} ticks at {target}", held);
        }
        assert_eq!(s.last().unwrap().position_m, 0.0);
        assert_eq!(s.last().unwrap().velocity_m_per_s, 0.0);
        // time-optimality sanity: 20 mm at 0.1 m/s, 1 m/s², 50 m/s³ takes about 0.3 s
        let t_first = s.iter().position(|x| x.position_m == 0.02).unwrap() as f64 * T;
        assert!(t_first > 0.2 && t_first < 0.4, "{t_first}");
    }

    #[test]
    fn a_retarget_is_continuous_and_replaces_the_program() {
        let p = preset();
        let mut g = RuckigGenerator::new(&p, T);
        let mut s = run(&mut g, 0, 300); // mid-move, at full speed
        assert!(s.last().unwrap().velocity_m_per_s > 0.05);
        g.retarget(&Retarget { position_m: 0.015, limits: None }, &BOUNDS).unwrap();
        s.extend(run(&mut g, 300, 3000));
        assert_continuous_and_limited(&s, p.limits());
        assert_eq!(s.last().unwrap().position_m, 0.015);
        // with new, lower limits
        let mut g = RuckigGenerator::new(&p, T);
        let mut s = run(&mut g, 0, 100);
        let slow = [0.08, 1.0, 20.0];
        assert!(g
            .retarget(&Retarget { position_m: -0.02, limits: Some([0.05, 1.0, 20.0]) }, &BOUNDS)
            .unwrap_err()
            .contains("peak"));
        let err = g.retarget(&Retarget { position_m: -0.02, limits: Some([0.001, 0.5, 20.0]) }, &BOUNDS).unwrap_err();
        assert!(err.contains("below the current motion"), "{err}");
        g.retarget(&Retarget { position_m: -0.02, limits: Some(slow) }, &BOUNDS).unwrap();
        s.extend(run(&mut g, 100, 6000));
        assert_continuous_and_limited(&s[100..], slow);
        assert_eq!(s.last().unwrap().position_m, -0.02);
    }

    #[test]
    fn invalid_input_is_refused_with_the_key() {
        let mut p = preset();
        p.waypoints[1].position_m = 0.05;
        p.max_jerk_m_per_s3 = 0.0;
        p.max_velocity_m_per_s = 0.4;
        let mut e = Vec::new();
        p.validate(&BOUNDS, &mut e);
        let keys: Vec<_> = e.iter().map(|x| x.key.as_str()).collect();
        assert!(
            keys.contains(&"waypoints[1].position_m")
                && keys.contains(&"max_jerk_m_per_s3")
                && keys.contains(&"max_velocity_m_per_s"),
            "{keys:?}"
        );
        assert!(e.iter().any(|x| x.message.contains("valve")));
        let mut g = RuckigGenerator::new(&preset(), T);
        run(&mut g, 0, 10);
        assert!(g.retarget(&Retarget { position_m: 0.1, limits: None }, &BOUNDS).unwrap_err().contains("stroke"));
        assert!(g.retarget(&Retarget { position_m: 0.01, limits: Some([f64::NAN, 1.0, 1.0]) }, &BOUNDS).is_err());
        // and the motion continues as before
        let mut h = RuckigGenerator::new(&preset(), T);
        run(&mut h, 0, 10);
        assert_eq!(run(&mut g, 10, 500), run(&mut h, 10, 500));
    }
}
