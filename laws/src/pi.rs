//! PI and velocity-feed-forward PI (VFPI, eq. 30) of Section IV.B. `[controller.pi]` holds
//! the gains of both.
use hil_model::{check_range, CylinderParams, RangeError, Real};
use serde::{Deserialize, Serialize};

use crate::{ControlLaw, GainsBlock, LawMemory, LawState, Measurement, Reference, StateRole};

/// Gains of PI and VFPI (Section IV.B defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PiGains {
    /// k_p in V/m.
    pub kp_v_per_m: f64,
    /// k_i in V/(m·s).
    pub ki_v_per_m_s: f64,
    /// k_f in V·s/m, used by VFPI only (eq. 30).
    pub kf_v_s_per_m: f64,
}

impl Default for PiGains {
    fn default() -> Self {
        Self { kp_v_per_m: 8000.0, ki_v_per_m_s: 2000.0, kf_v_s_per_m: 28.0 }
    }
}

impl GainsBlock for PiGains {
    fn validate(&self, errors: &mut Vec<RangeError>) {
        check_range(errors, "kp_v_per_m", self.kp_v_per_m, 0.0, 1e8, "V/m");
        check_range(errors, "ki_v_per_m_s", self.ki_v_per_m_s, 0.0, 1e10, "V/(m·s)");
        check_range(errors, "kf_v_s_per_m", self.kf_v_s_per_m, -1e6, 1e6, "V·s/m");
    }
    /// k_f is a feed-forward gain: unscaled.
    fn scaled(&self, s: f64) -> Self {
        Self { kp_v_per_m: self.kp_v_per_m * s, ki_v_per_m_s: self.ki_v_per_m_s * s, ..*self }
    }
}

const INTEGRAL: LawState = LawState { name: "integral", role: StateRole::Dynamic };

/// u = −(k_p·z_1 + k_i·∫z_1 dt) [+ k_f·ẋ_d for VFPI], z_1 = x_1 − x_1d.
///
/// The paper prints eq. (30) as u = k_p·z_1 + k_i∫z_1 + k_f·ẋ_d; with z_1 = x_1 − x_1d
/// and a valve that extends the piston for u > 0 the feedback must be negative, so the
/// feedback terms carry a minus sign here (the feed-forward does not). The integral holds
/// the samples 0..k−1 (left rectangle rule at T).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PiLaw {
    gains: PiGains,
    feed_forward: bool,
    period_s: f64,
}

impl PiLaw {
    #[inline]
    fn step<S: Real>(&self, state: &mut LawMemory<S>, m: &Measurement<S>, r: &Reference<S>) -> S {
        let z1 = m.position_m - r.position_m;
        let mut u = -(z1 * self.gains.kp_v_per_m + state[0] * self.gains.ki_v_per_m_s);
        if self.feed_forward {
            u += r.velocity_m_per_s * self.gains.kf_v_s_per_m;
        }
        state[0] += z1 * self.period_s;
        u
    }
}

/// One registered law per member: PI and VFPI differ only in the feed-forward.
macro_rules! member {
    ($law:ident, $feed_forward:literal, $key:literal, $label:literal, $formula:literal, $doc:literal) => {
        #[doc = $doc]
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub struct $law(pub PiLaw);

        impl ControlLaw for $law {
            type Gains = PiGains;
            const KEY: &'static str = $key;
            const LABEL: &'static str = $label;
            const FORMULA: &'static str = $formula;
            const READS_VELOCITY: bool = false;
            const READS_PRESSURES: bool = false;
            const STATES: &'static [LawState] = &[INTEGRAL];

            fn new(gains: &PiGains, _model: &CylinderParams, period_s: f64) -> Self {
                $law(PiLaw { gains: *gains, feed_forward: $feed_forward, period_s })
            }
            #[inline]
            fn step<S: Real>(&self, state: &mut LawMemory<S>, m: &Measurement<S>, r: &Reference<S>, _first: bool) -> S {
                self.0.step(state, m, r)
            }
        }
    };
}

member!(Pi, false, "pi", "PI", "u = −(kp·z1 + ki·∫z1 dt)", "u = −(k_p·z_1 + k_i·∫z_1 dt).");
member!(
    Vfpi,
    true,
    "vfpi",
    "VFPI",
    "u = −(kp·z1 + ki·∫z1 dt) + kf·ẋd (eq. 30)",
    "PI plus velocity feed-forward k_f·ẋ_d (eq. 30)."
);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ControllerKind, ControllerParams, Controller};

    #[test]
    fn pi_and_vfpi_match_hand_computation() {
        let t = 500e-6;
        let model = CylinderParams::default();
        let m = |x: f64| Measurement { position_m: x, velocity_m_per_s: 0.0, p1_pa: 5e6, p2_pa: 5e6 };
        let r = Reference { position_m: 0.001, velocity_m_per_s: 0.05, acceleration_m_per_s2: 0.0, jerk_m_per_s3: 0.0 };
        let of = |kind| Controller::new(&ControllerParams { kind, ..Default::default() }, &model, t);
        let (mut pi, mut vfpi) = (of(ControllerKind::Pi), of(ControllerKind::Vfpi));
        // tick 0: z1 = −0.0002 → u = −8000·(−0.0002) = 1.6 V; VFPI adds 28·0.05 = 1.4 V
        assert!((pi.update(&m(0.0008), &r).valve_voltage_v - 1.6).abs() < 1e-12);
        assert!((vfpi.update(&m(0.0008), &r).valve_voltage_v - 3.0).abs() < 1e-12);
        // tick 1: z1 = 0.0005, ∫ = 500e-6·(−0.0002) = −1e-7 → u = −(4 + 2000·(−1e-7)) = −3.9998
        assert!((pi.update(&m(0.0015), &r).valve_voltage_v + 3.9998).abs() < 1e-12);
        let out = vfpi.update(&m(0.0015), &r);
        assert!((out.valve_voltage_v - (-3.9998 + 1.4)).abs() < 1e-12 && !out.saturated);
        // saturation
        let out = pi.update(&m(0.01), &r);
        assert!(out.valve_voltage_v == -10.0 && out.saturated);
        assert!((pi.state()[0] - t * (-0.0002 + 0.0005 + 0.009)).abs() < 1e-15);
    }
}
