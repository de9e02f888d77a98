//! Desired motion for the controllers: x_d and its first three derivatives at t = k·T.
//!
//! CIRC needs x_d continuously differentiable up to third order (Assumption 1). The
//! arctan-sine profiles of the paper are smooth with analytic derivatives. The jerk-limited
//! Ruckig moves have bounded, piecewise-constant jerk; by default they are box-filtered over
//! `smoothing_s` into a jerk-continuous setpoint ([`smoothing`]), see [`ruckig`].

pub mod arctan_sine;
pub mod cycle;
pub mod ruckig;
pub mod sine;
pub mod smoothing;

pub use arctan_sine::*;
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
        }
    }

    /// Applies an on-line retarget (Ruckig only); `Err` says why it was refused, and the
    /// current motion then continues unchanged.
    pub fn retarget(&mut self, request: &Retarget, bounds: &MotionBounds) -> Result<(), Refused> {
        match self {
            Generator::ArctanSine(..) | Generator::Sine(..) | Generator::Sinestream(_) | Generator::Chirp(..) => {
                Err(Refused::NotRuckig)
            }
            Generator::Ruckig(r) => r.retarget(request, bounds),
        }
    }
}
