//! The example law of `docs/src/laws.md`, one the paper does not have: PD feedback on the
//! position error, load-pressure feedback and velocity feed-forward,
//!
//! u = −k_p·z_1 − k_d·ż_1 − k_L·P_L + k_f·ẋ_d,  z_1 = x_1 − x_1d, ż_1 = x_2 − ẋ_d,
//! P_L = P_1 − P_2.
//!
//! The load-pressure term is the servo-hydraulic engineer's classic damper: without it the
//! nominal cylinder's barely damped hydraulic resonance makes this PD unstable at these gains
//! with τ_io = 100 µs (`hil check-gains`: ρ = 1.026, a growing 172 Hz mode), as it does PI;
//! k_L = 3·10⁻⁷ V/Pa brings ρ to 0.959 (gains ×0.001 … ×20.6). Both figures are checked by
//! `tests/laws.rs`.
//!
//! This file and the line `pdff::{PdFf};` of the registry are all it takes: the gains block
//! `[controller.pdff]`, `controller.kind = "pdff"`, `hil run`, `hil compare --controllers`,
//! `hil check-gains` (which differentiates `step` below) and the in-process loop.
use hil_model::{check_range, CylinderParams, RangeError, Real};
use serde::{Deserialize, Serialize};

use crate::{ControlLaw, GainsBlock, LawMemory, LawState, Measurement, Reference};

// ANCHOR: gains
/// `[controller.pdff]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PdFfGains {
    /// k_p in V/m: position error feedback.
    pub kp_v_per_m: f64,
    /// k_d in V·s/m: velocity error feedback (the velocity the controller reads: the
    /// sensor's or its estimate, `[controller.velocity]`).
    pub kd_v_s_per_m: f64,
    /// k_L in V/Pa: load-pressure feedback on P_L = P_1 − P_2, which damps the hydraulic
    /// resonance as a leakage k_q·k_L would (k_q: the valve's flow gain at P_L = 0).
    pub kl_v_per_pa: f64,
    /// k_f in V·s/m: velocity feed-forward; ≈ A/(k_t·√((P_s − P_r)/2)) makes the valve
    /// deliver ẋ_d at zero load pressure (28 V·s/m with Table 1).
    pub kf_v_s_per_m: f64,
}

impl Default for PdFfGains {
    fn default() -> Self {
        Self { kp_v_per_m: 8000.0, kd_v_s_per_m: 10.0, kl_v_per_pa: 3e-7, kf_v_s_per_m: 28.0 }
    }
}

impl GainsBlock for PdFfGains {
    fn validate(&self, errors: &mut Vec<RangeError>) {
        check_range(errors, "kp_v_per_m", self.kp_v_per_m, 0.0, 1e8, "V/m");
        check_range(errors, "kd_v_s_per_m", self.kd_v_s_per_m, 0.0, 1e6, "V·s/m");
        check_range(errors, "kl_v_per_pa", self.kl_v_per_pa, 0.0, 1e-3, "V/Pa");
        check_range(errors, "kf_v_s_per_m", self.kf_v_s_per_m, -1e6, 1e6, "V·s/m");
    }
    /// k_p, k_d and k_L are feedback, k_f is not.
    fn scaled(&self, s: f64) -> Self {
        Self {
            kp_v_per_m: self.kp_v_per_m * s,
            kd_v_s_per_m: self.kd_v_s_per_m * s,
            kl_v_per_pa: self.kl_v_per_pa * s,
            ..*self
        }
    }
}

// ANCHOR_END: gains

// ANCHOR: law
/// PD with load-pressure feedback and velocity feed-forward.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdFf {
    gains: PdFfGains,
}

impl ControlLaw for PdFf {
    type Gains = PdFfGains;
    const KEY: &'static str = "pdff";
    const LABEL: &'static str = "PD-FF";
    const FORMULA: &'static str = "u = −kp·z1 − kd·(ẋ − ẋd) − kL·(P1 − P2) + kf·ẋd";
    const READS_VELOCITY: bool = true;
    const READS_PRESSURES: bool = true;
    /// No state: the law is static in its inputs.
    const STATES: &'static [LawState] = &[];

    fn new(gains: &PdFfGains, _model: &CylinderParams, _period_s: f64) -> Self {
        Self { gains: *gains }
    }

    #[inline]
    fn step<S: Real>(&self, _state: &mut LawMemory<S>, m: &Measurement<S>, r: &Reference<S>, _first: bool) -> S {
        let g = &self.gains;
        let z1 = m.position_m - r.position_m;
        let z1_dot = m.velocity_m_per_s - r.velocity_m_per_s;
        let load_pa = m.p1_pa - m.p2_pa;
        -(z1 * g.kp_v_per_m) - z1_dot * g.kd_v_s_per_m - load_pa * g.kl_v_per_pa + r.velocity_m_per_s * g.kf_v_s_per_m
    }
}

// ANCHOR_END: law

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_step_by_hand() {
        let law = PdFf::new(&PdFfGains::default(), &CylinderParams::default(), 500e-6);
        let m = Measurement { position_m: 0.0011, velocity_m_per_s: 0.02, p1_pa: 5e6, p2_pa: 5e6 };
        let r = Reference { position_m: 0.001, velocity_m_per_s: 0.025, ..Default::default() };
        let u: f64 = law.step(&mut [0.0; 4], &m, &r, true);
        // −8000·0.0001 − 10·(−0.005) + 28·0.025 = −0.8 + 0.05 + 0.7
        assert!((u - (-0.8 + 0.05 + 0.7)).abs() < 1e-12, "{u}");
    }
}
