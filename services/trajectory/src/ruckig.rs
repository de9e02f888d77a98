//! Jerk-limited moves through waypoints, generated on line with Ruckig (the `rsruckig` port),
//! with Ruckig's control cycle equal to the sample period T: setpoint k is the state at
//! exactly t = k·T (tick 0 is the start state).
//!
//! **Jerk and Assumption 1.** A Ruckig profile has bounded, piecewise-constant jerk, so its
//! x''' is not continuous as Assumption 1 asks: it steps at the profile's switch instants,
//! by up to 2·j_max between two ticks, and CIRC's feed-forward α̇_2c (eq. 15, in u_a of
//! eq. 16) steps with it.
//! `smoothing_s` = τ_s > 0 (default 4 ms) therefore sends the box-filtered motion
//! x_s = (1/τ_s)·∫_{t−τ_s}^{t} x instead, which is C³ with snap bounded by 2·j_max/τ_s and
//! keeps every limit; see [`crate::smoothing`] for the construction and its proof. The
//! raw motion x is then followed in continuous time: a move that follows an arrival without
//! a dwell starts at the arrival instant (not at the next tick), so x stays C² through
//! waypoints, and a retarget starts from the raw state, so the box spans the switch and
//! x_s … x_s''' never jump. With τ_s = 0 the setpoints are Ruckig's own samples, as before:
//! x''' then jumps by up to 2·j_max (by 2·j_max/g_1 ≈ 3.5 mV of valve voltage at
//! j_max = 50 m/s³); position, velocity and acceleration stay continuous.
//!
//! **Retargeting.** A valid [`Retarget`] replaces the rest of the program: a new move from
//! the current raw state (position, velocity, acceleration) to the new target, then
//! hold. An invalid one is refused and the motion continues. New limits are refused unless
//! the current state can stay within them: |a| ≤ a_max and v + a·|a|/(2·j_max) within
//! ±v_max (the velocity reached while the acceleration is brought to zero). With smoothing,
//! the setpoint mixes the old and the new motion for τ_s: it keeps the larger of the old and
//! new limits for τ_s after the retarget, and the new ones from then on.

use hil_model::check_range;
use rsruckig::prelude::*;

use crate::smoothing::BoxSmoother;
use crate::{check_limits, whole_periods, MotionBounds, RuckigParams, SetpointState, Waypoint};

/// Why a retarget was refused (the motion then continues unchanged).
#[derive(Debug, Clone, PartialEq)]
pub enum Refused {
    /// Not a Ruckig trajectory: an arctan-sine cannot be retargeted.
    NotRuckig,
    /// A value of the request is out of its range.
    OutOfRange {
        /// The field (`target position_m`, …).
        key: String,
        /// The value and the allowed range.
        message: String,
    },
    /// No move from the motion now reaches the target inside the stroke (at the new limits):
    /// e.g. a_max too low to stop before the end stop.
    NoMove {
        /// The target.
        position_m: f64,
        /// The current velocity.
        v: f64,
        /// The a_max of the move.
        a_max: f64,
    },
    /// The new limits cannot hold from this tick on.
    BelowTheMotion {
        /// The limit that cannot (`max_acceleration_m_per_s2` or `max_velocity_m_per_s`).
        key: &'static str,
        /// Its new value.
        limit: f64,
        /// The current velocity.
        v: f64,
        /// The current acceleration.
        acc: f64,
        /// The velocity reached while the acceleration is brought to zero at the new j_max.
        v_peak: f64,
    },
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refused::NotRuckig => write!(f, "retargeting needs trajectory.kind = \"ruckig\""),
            Refused::OutOfRange { key, message } => write!(f, "{key}: {message}"),
            // short: the reason travels in 112 bytes with the key's prefix and the tick
            Refused::NoMove { position_m, v, a_max } => {
                write!(f, "target_m: {position_m}: no stop inside the stroke from v {v:.4} m/s at a_max {a_max}")
            }
            Refused::BelowTheMotion { key, limit, acc, .. } if key.starts_with("max_acc") => {
                write!(f, "{key}: {limit} is below the motion (a {acc:.4} m/s²)")
            }
            Refused::BelowTheMotion { key, limit, v, v_peak, .. } => {
                write!(f, "{key}: {limit} is below the motion (v {v:.4}, peak {v_peak:.4} m/s)")
            }
        }
    }
}

impl std::error::Error for Refused {}

/// The range checks of a retarget, which need no state: the position inside the stroke, the
/// limits above zero and v_max within the valve's peak speed. (Whether new limits can hold
/// from the current motion on is checked by [`RuckigGenerator::retarget`], at its tick.)
pub fn check_retarget(r: &Retarget, b: &MotionBounds) -> Result<(), Refused> {
    match retarget_errors(r, b, "position_m").first() {
        Some(e) => Err(Refused::OutOfRange { key: format!("target {}", e.key), message: e.message.clone() }),
        None => Ok(()),
    }
}

/// The range errors of [`check_retarget`], the position's named `position_key`.
pub fn retarget_errors(r: &Retarget, b: &MotionBounds, position_key: &str) -> Vec<hil_model::RangeError> {
    let mut errors = Vec::new();
    check_range(&mut errors, position_key, r.position_m, b.stroke_min_m, b.stroke_max_m, "m (inside the stroke)");
    if let Some(l) = r.limits {
        check_limits(&mut errors, "", l, b.valve_velocity_limit_m_per_s);
    }
    errors
}

/// An on-line change of target (and optionally of limits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Retarget {
    /// New target position (reached at rest).
    pub position_m: f64,
    /// New limits, or `None` to keep the current ones.
    pub limits: Option<[f64; 3]>,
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

/// The continuous-time state of the smoothed path (τ_s > 0).
#[derive(Debug, Clone)]
struct Smoothing {
    filter: BoxSmoother,
    /// Start of the current move, in seconds since tick 0 (an arrival instant or a tick).
    move_start_s: f64,
    /// Whether the current move's profile has been computed.
    planned: bool,
}

/// The on-line generator.
pub struct RuckigGenerator {
    otg: Ruckig<1, ThrowErrorHandler>,
    input: InputParameter<1>,
    output: OutputParameter<1>,
    /// Where a retarget's move is tried before it is taken (allocated once, here).
    trial: Trajectory<1>,
    waypoints: Vec<Waypoint>,
    retarget: Option<Retarget>,
    period_s: f64,
    phase: Phase,
    /// The raw Ruckig state at the last tick: where a new move or a retarget starts from.
    raw: SetpointState,
    /// The last setpoint sent: `raw`, or its box-filtered value when smoothing.
    sent: SetpointState,
    smoothing: Option<Smoothing>,
    next_tick: u64,
    /// The position the generator moves to now (the current waypoint's, or the retarget's).
    target_m: f64,
    /// (tick, target) of a move Ruckig found no profile for: the generator holds from there.
    gave_up: Option<(u64, f64)>,
}

impl core::fmt::Debug for RuckigGenerator {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RuckigGenerator")
            .field("phase", &self.phase)
            .field("raw", &self.raw)
            .field("sent", &self.sent)
            .field("smoothing_s", &self.smoothing.as_ref().map(|s| s.filter.width_s()))
            .finish()
    }
}

impl RuckigGenerator {
    /// A generator at tick 0 (validated parameters; a `smoothing_s` that is not a whole
    /// number of periods is rounded to one).
    pub fn new(p: &RuckigParams, period_s: f64) -> Self {
        let mut input = InputParameter::new(None);
        input.current_position[0] = p.start_position_m;
        input.max_velocity[0] = p.max_velocity_m_per_s;
        input.max_acceleration[0] = p.max_acceleration_m_per_s2;
        input.max_jerk[0] = p.max_jerk_m_per_s3;
        let periods = if p.smoothing_s > 0.0 {
            whole_periods(p.smoothing_s, period_s).unwrap_or((p.smoothing_s / period_s).round() as usize)
        } else {
            0
        };
        let start = SetpointState { position_m: p.start_position_m, ..Default::default() };
        Self {
            otg: Ruckig::new(None, period_s),
            input,
            output: OutputParameter::new(None),
            trial: Trajectory::new(None),
            waypoints: p.waypoints.clone(),
            retarget: None,
            period_s,
            phase: Phase::Start,
            raw: start,
            sent: start,
            smoothing: (periods > 0).then(|| Smoothing {
                filter: BoxSmoother::new(periods, period_s, p.start_position_m),
                move_start_s: 0.0,
                planned: false,
            }),
            next_tick: 0,
            target_m: p.waypoints.first().map_or(p.start_position_m, |w| w.position_m),
            gave_up: None,
        }
    }

    /// The target and the limits v_max, a_max, j_max the generator moves with now: the old
    /// values of a retarget.
    pub fn aim_now(&self) -> (f64, [f64; 3]) {
        (self.target_m, [self.input.max_velocity[0], self.input.max_acceleration[0], self.input.max_jerk[0]])
    }

    /// The last generated setpoint.
    pub fn state(&self) -> SetpointState {
        self.sent
    }

    /// Applies the stroke to Ruckig's position limits.
    pub fn set_position_limits(&mut self, min_m: f64, max_m: f64) {
        self.input.min_position = Some(DataArrayOrVec::Stack([min_m]));
        self.input.max_position = Some(DataArrayOrVec::Stack([max_m]));
    }

    fn aim(&mut self, target: f64, v: f64, a: f64) {
        self.input.current_position[0] = self.raw.position_m;
        self.input.current_velocity[0] = self.raw.velocity_m_per_s;
        self.input.current_acceleration[0] = self.raw.acceleration_m_per_s2;
        self.input.target_position[0] = target;
        self.target_m = target;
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
        self.raw.velocity_m_per_s = 0.0;
        self.raw.acceleration_m_per_s2 = 0.0;
        self.raw.jerk_m_per_s3 = 0.0;
    }

    /// No profile to the target: holds where it is for the rest of the run, and says so in
    /// [`Self::aim_now`] (a retarget's "old" target is where it holds, not the one it gave up).
    fn give_up(&mut self, tick: u64) {
        self.hold();
        self.phase = Phase::Done;
        self.gave_up = Some((tick, self.target_m));
        self.target_m = self.raw.position_m;
    }

    /// (tick, target) of the move given up for want of a profile, if one was: from that tick
    /// the generator holds still at [`Self::aim_now`]'s position, until a retarget.
    pub fn gave_up(&self) -> Option<(u64, f64)> {
        self.gave_up
    }

    /// Setpoint of tick `tick` (which must be the next one).
    pub fn next(&mut self, tick: u64) -> SetpointState {
        debug_assert_eq!(tick, self.next_tick, "a Ruckig generator is sampled at consecutive ticks");
        self.next_tick = tick + 1;
        if self.smoothing.is_some() {
            return self.next_smoothed(tick);
        }
        match self.phase {
            Phase::Start => {
                self.start_waypoint(0);
                return self.raw;
            }
            Phase::Dwelling(i, until) => {
                if tick < until {
                    return self.raw;
                }
                self.start_waypoint(i + 1);
            }
            Phase::Done => return self.raw,
            Phase::Moving(_) => {}
        }
        if let Phase::Moving(i) = self.phase {
            match self.otg.update(&self.input, &mut self.output) {
                Ok(result) => {
                    self.raw = SetpointState {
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
                    // no profile (a target the position limits exclude): hold still rather
                    // than move wrongly
                    self.give_up(tick);
                }
            }
        }
        self.sent = self.raw;
        self.raw
    }

    /// Makes the current move start at `t_s` (seconds since tick 0) on the smoothed path.
    fn begin_move_at(&mut self, t_s: f64) {
        if let Some(s) = &mut self.smoothing {
            s.move_start_s = t_s;
            s.planned = false;
        }
    }

    /// Tick `tick` of the smoothed path: advances the raw motion in continuous time over
    /// [t_{k−1}, t_k], integrating x exactly, and feeds the box filter.
    fn next_smoothed(&mut self, tick: u64) -> SetpointState {
        if tick == 0 {
            if self.phase == Phase::Start {
                self.start_waypoint(0);
                self.begin_move_at(0.0);
            }
            self.sent = self.smoothing.as_ref().map_or(self.raw, |s| s.filter.output());
            return self.sent;
        }
        let t1 = tick as f64 * self.period_s;
        let mut t0 = (tick - 1) as f64 * self.period_s;
        // ∫ (x − x_ref): the widths of the pieces are differences of times near t_k, rounded
        // to ulp(t_k); relative to x_ref they only scale the excursion within the period
        let x_ref = self.raw.position_m;
        let mut integral = 0.0;
        let mut moved = false;
        // each pass ends the period or completes a move, so this bounds zero-length moves
        for _ in 0..self.waypoints.len() + 2 {
            match self.phase {
                Phase::Start | Phase::Done => break,
                Phase::Dwelling(i, until) => {
                    if tick < until {
                        break;
                    }
                    self.start_waypoint(i + 1);
                    self.begin_move_at(t0);
                }
                Phase::Moving(i) => {
                    let Some(s) = &mut self.smoothing else { break };
                    if !s.planned {
                        if !matches!(
                            self.otg.calculate(&self.input, &mut self.output.trajectory),
                            Ok(RuckigResult::Working)
                        ) {
                            // no profile (e.g. one that would leave the stroke): hold still
                            // rather than move wrongly; x_d and ẋ_d stay continuous, ẍ_d and
                            // x_d''' step once by the raw v/τ_s and a/τ_s
                            self.give_up(tick);
                            break;
                        }
                        s.planned = true;
                    }
                    let start_s = s.move_start_s;
                    let duration_s = self.output.trajectory.get_duration();
                    moved = true;
                    if t1 - start_s <= duration_s {
                        // as Ruckig: still moving while t ≤ its duration
                        integral += self.move_integral(t0 - start_s, t1 - start_s, x_ref);
                        self.raw = self.move_state(t1 - start_s);
                        t0 = t1;
                        break;
                    }
                    integral += self.move_integral(t0 - start_s, duration_s, x_ref);
                    let end_s = start_s + duration_s;
                    t0 = end_s.max(t0);
                    self.arrive(i, tick);
                    if let Phase::Moving(_) = self.phase {
                        // no dwell: the next move starts at the arrival instant
                        self.begin_move_at(end_s);
                    }
                }
            }
        }
        // the rest of the period holds still (after an arrival at rest, dwelling or done)
        let mean_m = if moved {
            x_ref + (integral + (self.raw.position_m - x_ref) * (t1 - t0).max(0.0)) / self.period_s
        } else {
            self.raw.position_m
        };
        let raw = self.raw;
        self.sent = self.smoothing.as_mut().map_or(raw, |s| s.filter.push(&raw, mean_m));
        self.sent
    }

    /// The raw state of the current move `local_s` after its start (Ruckig's own evaluation).
    fn move_state(&self, local_s: f64) -> SetpointState {
        let mut out = self.raw;
        let mut section = 0;
        self.output.trajectory.state_to_integrate_from(local_s, &mut section, |_, t, p, v, a, j| {
            out = SetpointState {
                position_m: p + t * (v + t * (a / 2.0 + t * j / 6.0)),
                velocity_m_per_s: v + t * (a + t * j / 2.0),
                acceleration_m_per_s2: a + t * j,
                jerk_m_per_s3: j,
            };
        });
        out
    }

    /// ∫ (x − x_ref) over [from_s, to_s] of the current move (times since its start): split
    /// at the profile's phase boundaries, Simpson's rule on each piece, which is one cubic,
    /// so the integral is exact up to rounding.
    fn move_integral(&self, from_s: f64, to_s: f64, x_ref: f64) -> f64 {
        if to_s <= from_s {
            return 0.0;
        }
        let p = &self.output.trajectory.profiles[0][0];
        let mut cuts = [f64::INFINITY; 9];
        let pre_s = p.brake.duration;
        let mut n = 0;
        if pre_s > 0.0 {
            cuts[0] = p.brake.t[0];
            cuts[1] = pre_s;
            n = 2;
        }
        for t in p.t_sum {
            cuts[n] = pre_s + t;
            n += 1;
        }
        let x = |t: f64| self.move_state(t).position_m - x_ref;
        let mut a = from_s;
        let mut sum = 0.0;
        for &c in cuts[..n].iter().chain(core::iter::once(&to_s)) {
            if c <= a {
                continue;
            }
            let b = c.min(to_s);
            sum += (b - a) / 6.0 * (x(a) + 4.0 * x(0.5 * (a + b)) + x(b));
            a = b;
            if a >= to_s {
                break;
            }
        }
        sum
    }

    fn arrive(&mut self, i: usize, tick: u64) {
        let (target, v, a, dwell) = if i == RETARGET {
            (self.retarget.map_or(self.raw.position_m, |r| r.position_m), 0.0, 0.0, 0.0)
        } else {
            let w = self.waypoints[i];
            (w.position_m, w.velocity_m_per_s, w.acceleration_m_per_s2, w.dwell_s)
        };
        // Ruckig ends exactly on the target state; make it bit-exact
        self.raw.position_m = target;
        self.raw.velocity_m_per_s = v;
        self.raw.acceleration_m_per_s2 = a;
        if v == 0.0 && a == 0.0 {
            self.raw.jerk_m_per_s3 = 0.0;
        }
        if i == RETARGET {
            self.phase = Phase::Done;
        } else if dwell > 0.0 {
            self.phase = Phase::Dwelling(i, tick + 1 + (dwell / self.period_s).round() as u64);
        } else {
            self.start_waypoint(i + 1);
        }
    }

    /// Validates and applies a retarget from the current raw state (that of the last tick).
    pub fn retarget(&mut self, r: &Retarget, b: &MotionBounds) -> Result<(), Refused> {
        check_retarget(r, b)?;
        if let Some(l) = r.limits {
            // The new limits must hold from this tick on: |a| within a_max, and the velocity
            // reached while the acceleration is brought to zero at j_max, v + a·|a|/(2·j_max),
            // within v_max. Otherwise no profile can stay inside them.
            let (v, acc) = (self.raw.velocity_m_per_s, self.raw.acceleration_m_per_s2);
            let v_peak = v + acc * acc.abs() / (2.0 * l[2]);
            if acc.abs() > l[1] {
                return Err(Refused::BelowTheMotion { key: "max_acceleration_m_per_s2", limit: l[1], v, acc, v_peak });
            }
            if v.abs() > l[0] || v_peak.abs() > l[0] {
                return Err(Refused::BelowTheMotion { key: "max_velocity_m_per_s", limit: l[0], v, acc, v_peak });
            }
        }
        // the move is tried before it is taken: Ruckig finds none when it would leave the
        // stroke (a_max too low to stop in time, a fast move retargeted behind the end stop),
        // and the generator would then hold still at once rather than move wrongly
        let mut trial = self.input.clone();
        if let Some(l) = r.limits {
            [trial.max_velocity[0], trial.max_acceleration[0], trial.max_jerk[0]] = l;
        }
        trial.current_position[0] = self.raw.position_m;
        trial.current_velocity[0] = self.raw.velocity_m_per_s;
        trial.current_acceleration[0] = self.raw.acceleration_m_per_s2;
        (trial.target_position[0], trial.target_velocity[0], trial.target_acceleration[0]) = (r.position_m, 0.0, 0.0);
        if self.otg.calculate(&trial, &mut self.trial).is_err() {
            let (position_m, v, a_max) = (r.position_m, self.raw.velocity_m_per_s, trial.max_acceleration[0]);
            return Err(Refused::NoMove { position_m, v, a_max });
        }
        if let Some(l) = r.limits {
            self.input.max_velocity[0] = l[0];
            self.input.max_acceleration[0] = l[1];
            self.input.max_jerk[0] = l[2];
        }
        self.retarget = Some(*r);
        self.aim(r.position_m, 0.0, 0.0);
        self.phase = Phase::Moving(RETARGET);
        // a new move: a give-up before it is history
        self.gave_up = None;
        // the raw state is that of tick next_tick − 1: the new move starts there
        self.begin_move_at(self.next_tick.saturating_sub(1) as f64 * self.period_s);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DEFAULT_SMOOTHING_S;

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
            smoothing_s: 0.0,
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
        p.validate(&BOUNDS, T, &mut e);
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
        let err = g
            .retarget(&Retarget { position_m: -0.02, limits: Some([0.05, 1.0, 20.0]) }, &BOUNDS)
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("max_velocity_m_per_s: 0.05 is below the motion (v "), "{err}");
        assert!(err.contains("peak"), "{err}");
        let err2 = g
            .retarget(&Retarget { position_m: -0.02, limits: Some([0.001, 0.5, 20.0]) }, &BOUNDS)
            .unwrap_err()
            .to_string();
        assert!(err2.starts_with("max_acceleration_m_per_s2: 0.5 is below the motion (a "), "{err2}");
        // no stop inside the stroke at a_max 0.001 from full speed: refused, the motion goes on
        let mut fast = RuckigGenerator::new(&p, T);
        fast.set_position_limits(BOUNDS.stroke_min_m, BOUNDS.stroke_max_m);
        let at_speed = run(&mut fast, 0, 300);
        let v = at_speed.last().unwrap().velocity_m_per_s;
        let slow_stop = Retarget { position_m: 0.03, limits: Some([0.1, 0.001, 50.0]) };
        let err3 = fast.retarget(&slow_stop, &BOUNDS).unwrap_err();
        assert!(matches!(err3, Refused::NoMove { .. }), "{err3} at v {v}");
        let err3 = err3.to_string();
        assert!(
            err3.starts_with("target_m: 0.03: no stop inside the stroke from v ") && err3.ends_with("at a_max 0.001"),
            "{err3}"
        );
        assert!(run(&mut fast, 300, 3000).iter().any(|x| x.position_m == 0.02), "the program went on");
        for e in [err, err2, err3] {
            // as the trajectory answers it: within the answer's 112 bytes
            let answer = format!("at tick 123456789: trajectory.{e}");
            assert!(answer.len() <= hil_interfaces::TUNE_REASON_LEN, "{} bytes: {answer}", answer.len());
        }
        g.retarget(&Retarget { position_m: -0.02, limits: Some(slow) }, &BOUNDS).unwrap();
        s.extend(run(&mut g, 100, 6000));
        assert_continuous_and_limited(&s[100..], slow);
        assert_eq!(s.last().unwrap().position_m, -0.02);
    }

    #[test]
    fn smoothing_is_a_whole_number_of_periods_up_to_a_tenth_of_a_second() {
        let refused = |tau: f64, period_s: f64| {
            let mut e = Vec::new();
            RuckigParams { smoothing_s: tau, ..preset() }.validate(&BOUNDS, period_s, &mut e);
            e.into_iter().find(|e| e.key == "smoothing_s").map(|e| e.message)
        };
        for ok in [0.0, T, DEFAULT_SMOOTHING_S, 0.1] {
            assert_eq!(refused(ok, T), None, "{ok}");
        }
        for (bad, says) in [(-0.001, "0 ..= 0.1"), (0.2, "0 ..= 0.1"), (f64::NAN, "NaN"), (0.0013, "whole number")] {
            let m = refused(bad, T).unwrap_or_else(|| panic!("{bad} accepted"));
            assert!(m.contains(says), "{bad}: {m}");
        }
        assert!(
            refused(DEFAULT_SMOOTHING_S, 300e-6).unwrap().contains("0.0039 or 0.0042"),
            "{:?}",
            refused(0.004, 300e-6)
        );
    }

    #[test]
    fn invalid_input_is_refused_with_the_key() {
        let mut p = preset();
        p.waypoints[1].position_m = 0.05;
        p.max_jerk_m_per_s3 = 0.0;
        p.max_velocity_m_per_s = 0.4;
        let mut e = Vec::new();
        p.validate(&BOUNDS, T, &mut e);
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
        assert!(g
            .retarget(&Retarget { position_m: 0.1, limits: None }, &BOUNDS)
            .unwrap_err()
            .to_string()
            .contains("stroke"));
        assert!(g.retarget(&Retarget { position_m: 0.01, limits: Some([f64::NAN, 1.0, 1.0]) }, &BOUNDS).is_err());
        // and the motion continues as before
        let mut h = RuckigGenerator::new(&preset(), T);
        run(&mut h, 0, 10);
        assert_eq!(run(&mut g, 10, 500), run(&mut h, 10, 500));
    }

    #[test]
    fn a_target_without_a_profile_is_given_up_where_the_generator_holds() {
        for smoothing_s in [0.0, DEFAULT_SMOOTHING_S] {
            let mut g = RuckigGenerator::new(&RuckigParams { smoothing_s, ..preset() }, T);
            // the first waypoint (20 mm) outside the position limits: Ruckig has no profile
            g.set_position_limits(-0.005, 0.005);
            let s: Vec<SetpointState> = (0..100).map(|k| g.next(k)).collect();
            assert!(s.iter().all(|x| x.position_m == 0.0 && x.velocity_m_per_s == 0.0), "{smoothing_s}: {:?}", s[99]);
            assert_eq!(g.aim_now(), (0.0, [0.1, 1.0, 50.0]), "smoothing {smoothing_s} s");
            assert_eq!(g.gave_up(), Some((1, 0.02)), "smoothing {smoothing_s} s");
        }
    }
}
