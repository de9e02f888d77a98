//! Desired motion for the controllers: x_d and its first three derivatives at t = k·T.
//!
//! CIRC needs x_d continuously differentiable up to third order (Assumption 1). The
//! arctan-sine profiles of the paper are smooth with analytic derivatives. The jerk-limited
//! Ruckig moves have bounded, piecewise-constant jerk; by default they are box-filtered over
//! `smoothing_s` into a jerk-continuous setpoint ([`smoothing`]), see [`ruckig`].

pub mod arctan_sine;
pub mod blend;
pub mod cycle;
pub mod ruckig;
pub mod sine;
pub mod smoothing;
pub mod tune;

pub use arctan_sine::*;
pub use blend::Blend;
pub use cycle::*;
pub use ruckig::*;
pub use sine::{Chirp, Sine, Sinestream};

// The trajectory's parameters are declared once, in the scenario crate (`[trajectory]`).
pub use hil_scenario::trajectory::*;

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

/// A trajectory generator sampled at the tick times (enum dispatch).
#[derive(Debug)]
pub enum Generator {
    /// See [`ArctanSine`]: random access in k, t = k·T exactly.
    ArctanSine(ArctanSine, f64),
    /// See [`RuckigGenerator`]: sampled in order k = 0, 1, 2, …
    Ruckig(Box<RuckigGenerator>),
    /// See [`Sine`]: random access, t = k·T.
    Sine(Sine, f64),
    /// See [`Sinestream`]: random access in k.
    Sinestream(Sinestream),
    /// See [`Chirp`]: random access, t = k·T.
    Chirp(Chirp, f64),
    /// An arctan-sine or sine changed while running ([`Generator::retune`]): random access.
    Blend(Blend),
}

/// Why [`Generator::retune`] refused a change (the profile then runs on unchanged).
#[derive(Debug, Clone, PartialEq)]
pub enum RetuneRefused {
    /// The profile cannot change while running; the reason.
    NotTunable(&'static str),
    /// The change names another kind of profile.
    OtherKind,
    /// An earlier change is still blending until this tick.
    Blending(u64),
}

impl std::fmt::Display for RetuneRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RetuneRefused::NotTunable(why) => f.write_str(why),
            RetuneRefused::OtherKind => f.write_str("the kind of profile cannot change while running"),
            RetuneRefused::Blending(k) => write!(f, "the previous change blends until tick {k}"),
        }
    }
}

impl Generator {
    /// A generator for trajectory `p` with sample period `period_s`, kept inside the stroke.
    pub fn new(p: &TrajectoryParams, period_s: f64, bounds: &MotionBounds) -> Generator {
        match p {
            TrajectoryParams::ArctanSine { amplitude_m, frequency_hz } => {
                Generator::ArctanSine(ArctanSine::new(*amplitude_m, *frequency_hz), period_s)
            }
            TrajectoryParams::Ruckig(r) => {
                let mut g = RuckigGenerator::new(r, period_s);
                g.set_position_limits(bounds.stroke_min_m, bounds.stroke_max_m);
                Generator::Ruckig(Box::new(g))
            }
            TrajectoryParams::Sine(s) => Generator::Sine(Sine::new(s), period_s),
            TrajectoryParams::Sinestream(s) => Generator::Sinestream(Sinestream::new(s, period_s)),
            TrajectoryParams::Chirp(c) => Generator::Chirp(Chirp::new(c), period_s),
        }
    }

    /// The setpoint at tick k. A Ruckig generator must be sampled at consecutive ticks.
    pub fn sample(&mut self, tick: u64) -> SetpointState {
        match self {
            Generator::ArctanSine(a, period_s) => a.at(tick as f64 * *period_s),
            Generator::Ruckig(r) => r.next(tick),
            Generator::Sine(s, period_s) => s.at(tick as f64 * *period_s),
            Generator::Sinestream(s) => s.at(tick),
            Generator::Chirp(c, period_s) => c.at(tick as f64 * *period_s),
            Generator::Blend(b) => b.at(tick),
        }
    }

    /// Changes the running arctan-sine or sine to `p` (same kind, validated) from tick
    /// `from` on, C³ over a blend ([`blend`]); the tick from which the new profile holds
    /// exactly. Ticks before `from` stay as they were; a tick of an earlier change's blend
    /// must have been sampled already (the caller keeps `from` at or after
    /// [`Generator::settled_tick`] and every earlier tick published). Allocation-free.
    pub fn retune(&mut self, p: &TrajectoryParams, from: u64) -> Result<u64, RetuneRefused> {
        use blend::{Before, Shape, Wave};
        let wave = |offset_m: f64, amplitude_m: f64, frequency_hz: f64| Wave {
            offset_m,
            amplitude_m,
            omega: 2.0 * core::f64::consts::PI * frequency_hz,
            phase: 0.0,
        };
        let new = match p {
            TrajectoryParams::ArctanSine { amplitude_m, frequency_hz } => wave(0.0, *amplitude_m, *frequency_hz),
            TrajectoryParams::Sine(s) => wave(s.offset_m, s.amplitude_m, s.frequency_hz),
            _ => return Err(RetuneRefused::OtherKind),
        };
        let (shape, before, old, period_s) = match self {
            Generator::ArctanSine(a, t) => {
                let old = Wave { omega: a.omega(), ..wave(0.0, a.amplitude_m(), 0.0) };
                (Shape::ArctanSine, Before::ArctanSine(*a), old, *t)
            }
            Generator::Sine(s, t) => {
                let q = s.params();
                let shape = Shape::Sine { onset_s: q.onset_periods / q.frequency_hz };
                (shape, Before::Sine(*s), wave(q.offset_m, q.amplitude_m, q.frequency_hz), *t)
            }
            Generator::Blend(b) => {
                if from < b.settled_tick() {
                    return Err(RetuneRefused::Blending(b.settled_tick()));
                }
                (b.shape(), Before::Wave(b.new_wave()), b.new_wave(), b.period_s())
            }
            Generator::Ruckig(_) => {
                return Err(RetuneRefused::NotTunable(
                    "a ruckig trajectory changes by a retarget (trajectory.target_m, `hil target`), not a blend",
                ))
            }
            Generator::Sinestream(_) | Generator::Chirp(..) => return Err(RetuneRefused::NotTunable(
                "a sinestream or chirp cannot change while running: its plan is the frequency response's measurement",
            )),
        };
        if matches!((shape, p), (Shape::ArctanSine, TrajectoryParams::Sine(_)))
            || matches!((shape, p), (Shape::Sine { .. }, TrajectoryParams::ArctanSine { .. }))
        {
            return Err(RetuneRefused::OtherKind);
        }
        let b = Blend::new(shape, before, old, new, from, period_s);
        *self = Generator::Blend(b);
        Ok(b.settled_tick())
    }

    /// The first tick at which a new change may start: after the last change's blend (0
    /// without one).
    pub fn settled_tick(&self) -> u64 {
        match self {
            Generator::Blend(b) => b.settled_tick(),
            _ => 0,
        }
    }

    /// A Ruckig generator's target and limits now ([`RuckigGenerator::aim_now`]); `None`
    /// for the other kinds.
    pub fn aim_now(&self) -> Option<(f64, [f64; 3])> {
        match self {
            Generator::Ruckig(r) => Some(r.aim_now()),
            _ => None,
        }
    }

    /// A Ruckig move given up for want of a profile: (tick, target) ([`RuckigGenerator::gave_up`]).
    pub fn gave_up(&self) -> Option<(u64, f64)> {
        match self {
            Generator::Ruckig(r) => r.gave_up(),
            _ => None,
        }
    }

    /// Applies an on-line retarget (Ruckig only) from the tick after the last one sampled;
    /// `Err` says why it was refused, and the current motion then continues unchanged.
    pub fn retarget(&mut self, request: &Retarget, bounds: &MotionBounds) -> Result<(), Refused> {
        match self {
            Generator::ArctanSine(..)
            | Generator::Sine(..)
            | Generator::Sinestream(_)
            | Generator::Chirp(..)
            | Generator::Blend(_) => Err(Refused::NotRuckig),
            Generator::Ruckig(r) => r.retarget(request, bounds),
        }
    }
}
