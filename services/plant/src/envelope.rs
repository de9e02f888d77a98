//! The safety envelope of the clock owner: what the plant side checks on every sample
//! before it lets command k act. It works on the *measurements* (what a bridge to a real
//! rig sees too), not on the emulator's true state. A breach drives the valve to 0 V and
//! ends the run with the breach named.
//!
//! 0 V — the spool centred, both chambers blocked — is this stack's safe state. A real rig
//! adds its own behind it (a dump or pilot valve that vents the supply, an enable line that
//! cuts the valve amplifier, a pressure relief); the envelope is a last software check, not
//! a substitute for those.
use hil_interfaces::{sensor_status, FaultDetail, SensorSample};
use hil_model::CylinderParams;

pub use hil_scenario::SafetyParams;

/// The envelope's memory: the previous sample (for the velocity and the frozen check).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    p: SafetyParams,
    pressure_range: (f64, f64),
    period_s: f64,
    last: Option<(f64, f64, f64)>,
    last_tick: Option<u64>,
    unchanged: u32,
}

impl Envelope {
    /// The envelope for a plant with `model`'s supply and return pressures.
    pub fn new(p: &SafetyParams, model: &CylinderParams, period_s: f64) -> Self {
        let m = p.pressure_margin_pa;
        Self {
            p: *p,
            pressure_range: (model.return_pressure_pa - m, model.supply_pressure_pa + m),
            period_s,
            last: None,
            last_tick: None,
            unchanged: 0,
        }
    }

    /// Checks sample `s`, taken while `u_prev_v` acted. Pure and allocation-free.
    pub fn check(&mut self, s: &SensorSample, u_prev_v: f64) -> Option<FaultDetail> {
        let reading = (s.position_m, s.p1_pa, s.p2_pa);
        let last = self.last.replace(reading);
        // a bridge may have ticks without a reading in between
        let ticks = self.last_tick.replace(s.tick).map_or(1, |t| s.tick.saturating_sub(t).max(1));
        if !self.p.enabled {
            return None;
        }
        let velocity_valid = s.status & sensor_status::VELOCITY_VALID != 0;
        if !(s.position_m.is_finite() && s.p1_pa.is_finite() && s.p2_pa.is_finite())
            || (velocity_valid && !s.velocity_m_per_s.is_finite())
        {
            return Some(FaultDetail::SensorNonFinite);
        }
        if s.position_m < self.p.position_min_m || s.position_m > self.p.position_max_m {
            return Some(FaultDetail::Position);
        }
        let (lo, hi) = self.pressure_range;
        if [s.p1_pa, s.p2_pa].iter().any(|p| *p < lo || *p > hi) {
            return Some(FaultDetail::Pressure);
        }
        let v = if velocity_valid {
            Some(s.velocity_m_per_s)
        } else {
            last.filter(|l| l.0.is_finite()).map(|l| (s.position_m - l.0) / (ticks as f64 * self.period_s))
        };
        if v.is_some_and(|v| v.abs() > self.p.max_velocity_m_per_s) {
            return Some(FaultDetail::Velocity);
        }
        let on_stop = s.status & (sensor_status::END_STOP_LOW | sensor_status::END_STOP_HIGH) != 0;
        if last == Some(reading) && u_prev_v.abs() >= self.p.frozen_min_voltage_v && !on_stop {
            self.unchanged += 1;
        } else {
            self.unchanged = 0;
        }
        if self.p.frozen_ticks > 0 && self.unchanged >= self.p.frozen_ticks {
            return Some(FaultDetail::SensorFrozen);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(x: f64, p1: f64, p2: f64) -> SensorSample {
        SensorSample { position_m: x, p1_pa: p1, p2_pa: p2, ..SensorSample::bare(0, 0) }
    }
    fn env(p: SafetyParams) -> Envelope {
        Envelope::new(&p, &CylinderParams::default(), 500e-6)
    }

    #[test]
    fn each_limit_is_named() {
        let mut e = env(SafetyParams::default());
        assert_eq!(e.check(&sample(0.0, 5e6, 5e6), 0.0), None);
        assert_eq!(env(SafetyParams::default()).check(&sample(0.0381, 5e6, 5e6), 0.0), Some(FaultDetail::Position));
        assert_eq!(env(SafetyParams::default()).check(&sample(-0.0381, 5e6, 5e6), 0.0), Some(FaultDetail::Position));
        let ps = CylinderParams::default().supply_pressure_pa;
        assert_eq!(
            env(SafetyParams::default()).check(&sample(0.0, ps + 1.01e6, 5e6), 0.0),
            Some(FaultDetail::Pressure)
        );
        assert_eq!(env(SafetyParams::default()).check(&sample(0.0, 5e6, -1.01e6), 0.0), Some(FaultDetail::Pressure));
        assert_eq!(
            env(SafetyParams::default()).check(&sample(f64::NAN, 5e6, 5e6), 0.0),
            Some(FaultDetail::SensorNonFinite)
        );
        // velocity: measured, or from two positions 500 µs apart (1 mm → 2 m/s)
        let mut v = sample(0.0, 5e6, 5e6);
        v.status = sensor_status::VELOCITY_VALID;
        v.velocity_m_per_s = -0.6;
        assert_eq!(env(SafetyParams::default()).check(&v, 0.0), Some(FaultDetail::Velocity));
        let mut e = env(SafetyParams::default());
        e.check(&sample(0.0, 5e6, 5e6), 0.0);
        assert_eq!(e.check(&sample(0.001, 5e6, 5e6), 0.0), Some(FaultDetail::Velocity));
        let mut e = env(SafetyParams { enabled: false, ..SafetyParams::default() });
        assert_eq!(e.check(&sample(1.0, f64::NAN, 0.0), 0.0), None);
    }

    #[test]
    fn frozen_readings_are_a_breach_only_with_the_valve_open_and_off_the_stops() {
        let p = SafetyParams { frozen_ticks: 10, ..SafetyParams::default() };
        let s = sample(0.001, 5e6, 5e6);
        let mut e = env(p);
        for _ in 0..50 {
            assert_eq!(e.check(&s, 0.1), None, "valve closed: a resting piston is fine");
        }
        let mut e = env(p);
        let mut stop = s;
        stop.status = sensor_status::END_STOP_HIGH;
        for _ in 0..50 {
            assert_eq!(e.check(&stop, 5.0), None, "pressing on the stop is fine");
        }
        let mut e = env(p);
        let hits: Vec<_> = (0..12).map(|_| e.check(&s, 5.0)).collect();
        assert_eq!(hits[9], None);
        assert_eq!(hits[10], Some(FaultDetail::SensorFrozen));
        for b in [
            FaultDetail::SensorNonFinite,
            FaultDetail::Position,
            FaultDetail::Pressure,
            FaultDetail::Velocity,
            FaultDetail::SensorFrozen,
        ] {
            assert_eq!(FaultDetail::from_wire(b as u32), Some(b));
        }
    }
}
