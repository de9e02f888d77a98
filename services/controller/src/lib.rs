//! Motion controllers of the electro-hydraulic cylinder. [`Circ`] is the continuous integral
//! robust controller of Section III (eqs 10–18). All control code is pure: no I/O, clocks,
//! locks or allocation per tick; [`ControllerCycle`] is the controller's side of a tick,
//! driven by the process shell and by the in-process loop.

pub mod circ;
pub mod cycle;
pub mod params;
pub mod pi;
pub mod velocity;

pub use circ::*;
pub use cycle::*;
pub use params::*;
pub use pi::*;
pub use velocity::*;

/// What a controller measures at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// x_1: measured position.
    pub position_m: f64,
    /// x_2: velocity (measured, or estimated by [`VelocityEstimator`]).
    pub velocity_m_per_s: f64,
    /// Measured P1.
    pub p1_pa: f64,
    /// Measured P2.
    pub p2_pa: f64,
}

/// Desired motion at tick k: x_d and its first three derivatives.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reference {
    /// x_1d.
    pub position_m: f64,
    /// ẋ_1d.
    pub velocity_m_per_s: f64,
    /// ẍ_1d.
    pub acceleration_m_per_s2: f64,
    /// x_1d'''.
    pub jerk_m_per_s3: f64,
}

/// A controller's answer for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// Valve voltage after saturation.
    pub valve_voltage_v: f64,
    /// Whether saturation clipped the law's output.
    pub saturated: bool,
    /// Whether the inputs or the law's output were non-finite (then the voltage is 0 V).
    pub non_finite: bool,
}

/// The controller selected by the scenario (an enum, not a trait object: no allocation and
/// static dispatch in the per-tick path).
#[derive(Debug, Clone)]
pub enum Controller {
    /// CIRC, FLC, RFC or RFC-I: the backstepping family of eqs (10)–(18).
    Circ(Circ),
    /// PI or VFPI.
    Pi(Pi),
}

impl Controller {
    /// Builds the controller the parameters select, with the nominal model `model` and
    /// sample period `period_s`.
    pub fn new(params: &ControllerParams, model: &hil_model::CylinderParams, period_s: f64) -> Self {
        let (g, u_max) = (params.circ, params.valve_limit_v);
        match params.kind {
            ControllerKind::Circ => Controller::Circ(Circ::with_variant(Variant::Circ, g, *model, u_max, period_s)),
            ControllerKind::Flc => Controller::Circ(Circ::with_variant(Variant::Flc, g, *model, u_max, period_s)),
            ControllerKind::Rfc => Controller::Circ(Circ::with_variant(Variant::Rfc, g, *model, u_max, period_s)),
            ControllerKind::RfcIntegral => {
                Controller::Circ(Circ::with_variant(Variant::RfcIntegral, g, *model, u_max, period_s))
            }
            ControllerKind::Pi => Controller::Pi(Pi::new(params.pi, false, u_max, period_s)),
            ControllerKind::Vfpi => Controller::Pi(Pi::new(params.pi, true, u_max, period_s)),
        }
    }

    /// One control step.
    pub fn update(&mut self, m: &Measurement, r: &Reference) -> Output {
        match self {
            Controller::Circ(c) => c.update(m, r).output,
            Controller::Pi(p) => p.update(m, r).1,
        }
    }

    /// The controller's memory (integral states), for linearisation.
    pub fn memory(&self) -> [f64; 2] {
        match self {
            Controller::Circ(c) => c.memory(),
            Controller::Pi(p) => [p.integral(), 0.0],
        }
    }

    /// Sets the memory returned by [`Controller::memory`].
    pub fn set_memory(&mut self, m: [f64; 2]) {
        match self {
            Controller::Circ(c) => c.set_memory(m),
            Controller::Pi(p) => p.set_integral(m[0]),
        }
    }
}

/// Clips `u` to ±`limit`, mapping non-finite values to 0 V (the valve's safe state).
#[inline]
pub fn limit_output(u: f64, limit: f64) -> Output {
    if !u.is_finite() {
        return Output { valve_voltage_v: 0.0, saturated: false, non_finite: true };
    }
    let c = u.clamp(-limit, limit);
    Output { valve_voltage_v: c, saturated: c != u, non_finite: false }
}
