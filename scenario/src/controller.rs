//! `[controller]`: which law runs and its gains, with units and defaults in one place.
use hil_model::{check_range, RangeError};
use serde::{Deserialize, Serialize};

/// Which control law runs (Section IV.B).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// Continuous integral robust control (Section III): u = u_a + u_s1 + u_s2.
    #[default]
    Circ,
    /// Feedback linearisation: CIRC without the integral robust term, u = u_a + u_s1.
    Flc,
    /// The paper's RFC, linear robust feedback without model compensation:
    /// u = −[k_3·z_3 + k_r·(z_2 − z_2(0))]/g_1,mid (u_s1 and the linear part of eq. 18; no
    /// integral), the divisor g_1 fixed at its nominal mid-stroke value.
    Rfc,
    /// RFC with the whole robust term of eq. (18), integral included: u = u_s1 + u_s2 over
    /// the same fixed g_1,mid (CIRC without u_a). Not one of the paper's five.
    #[serde(rename = "rfc_integral")]
    RfcIntegral,
    /// u = −(k_p·z_1 + k_i·∫z_1 dt).
    Pi,
    /// PI plus velocity feed-forward k_f·ẋ_d (eq. 30).
    Vfpi,
}

impl ControllerKind {
    /// The paper's five controllers, in its table order.
    pub const ALL: [ControllerKind; 5] =
        [ControllerKind::Rfc, ControllerKind::Pi, ControllerKind::Flc, ControllerKind::Vfpi, ControllerKind::Circ];

    /// Upper-case name as in the paper.
    pub fn label(self) -> &'static str {
        match self {
            ControllerKind::Circ => "CIRC",
            ControllerKind::Flc => "FLC",
            ControllerKind::Rfc => "RFC",
            ControllerKind::RfcIntegral => "RFC-I",
            ControllerKind::Pi => "PI",
            ControllerKind::Vfpi => "VFPI",
        }
    }

    /// The control law in one line (for tables and reports).
    pub fn law(self) -> &'static str {
        match self {
            ControllerKind::Circ => "u = u_a + u_s1 + u_s2 (eqs 16, 18)",
            ControllerKind::Flc => "u = u_a + u_s1 (eq. 16 without u_s2)",
            ControllerKind::Rfc => "u = −[k3·z3 + kr·(z2 − z2(0))]/g1,mid (no u_a, no integral)",
            ControllerKind::RfcIntegral => "u = (u_s1 + u_s2)·g1/g1,mid (no u_a; eq. 18's integral kept)",
            ControllerKind::Pi => "u = −(kp·z1 + ki·∫z1 dt)",
            ControllerKind::Vfpi => "u = −(kp·z1 + ki·∫z1 dt) + kf·ẋd (eq. 30)",
        }
    }

    /// Lower-case name as in the TOML.
    pub fn key(self) -> &'static str {
        match self {
            ControllerKind::Circ => "circ",
            ControllerKind::Flc => "flc",
            ControllerKind::Rfc => "rfc",
            ControllerKind::RfcIntegral => "rfc_integral",
            ControllerKind::Pi => "pi",
            ControllerKind::Vfpi => "vfpi",
        }
    }
}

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

/// Gains of CIRC (Section IV.B defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CircGains {
    /// k_1 in 1/s (eq. 10).
    pub k1: f64,
    /// k_2 in 1/s (eq. 12).
    pub k2: f64,
    /// k_3 in 1/s (eq. 16).
    pub k3: f64,
    /// k_r (eq. 18).
    pub kr: f64,
    /// β (eq. 18).
    pub beta: f64,
}

impl Default for CircGains {
    fn default() -> Self {
        Self { k1: 1800.0, k2: 600.0, k3: 100.0, kr: 1000.0, beta: 80000.0 }
    }
}

/// Velocity source of the controllers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VelocityParams {
    /// Use the sensor's velocity when the sample flags it valid; otherwise (or when false)
    /// estimate it from position.
    pub use_sensor: bool,
    /// Cut-off of the first-order low-pass after the backward difference.
    pub filter_cutoff_hz: f64,
}

impl Default for VelocityParams {
    fn default() -> Self {
        Self { use_sensor: true, filter_cutoff_hz: 1000.0 }
    }
}

/// Everything the controller service needs besides the nominal model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerParams {
    /// The control law.
    pub kind: ControllerKind,
    /// CIRC gains (also used by FLC, RFC and RFC-I, as in the paper).
    pub circ: CircGains,
    /// PI and VFPI gains.
    pub pi: PiGains,
    /// Output saturation ±u_max.
    pub valve_limit_v: f64,
    /// Velocity measurement or estimation.
    pub velocity: VelocityParams,
}

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            kind: ControllerKind::Circ,
            circ: CircGains::default(),
            pi: PiGains::default(),
            valve_limit_v: 10.0,
            velocity: VelocityParams::default(),
        }
    }
}

impl ControllerParams {
    /// Range checks (keys relative to `controller`).
    pub fn validate(&self, period_s: f64, errors: &mut Vec<RangeError>) {
        let g = &self.circ;
        check_range(errors, "circ.k1", g.k1, 1e-6, 1e6, "1/s");
        check_range(errors, "circ.k2", g.k2, 1e-6, 1e6, "1/s");
        check_range(errors, "circ.k3", g.k3, 1e-6, 1e6, "1/s");
        check_range(errors, "circ.kr", g.kr, 0.0, 1e8, "");
        check_range(errors, "circ.beta", g.beta, 0.0, 1e10, "");
        check_range(errors, "pi.kp_v_per_m", self.pi.kp_v_per_m, 0.0, 1e8, "V/m");
        check_range(errors, "pi.ki_v_per_m_s", self.pi.ki_v_per_m_s, 0.0, 1e10, "V/(m·s)");
        check_range(errors, "pi.kf_v_s_per_m", self.pi.kf_v_s_per_m, -1e6, 1e6, "V·s/m");
        check_range(errors, "valve_limit_v", self.valve_limit_v, 0.1, 100.0, "V");
        let nyquist = 0.5 / period_s;
        check_range(
            errors,
            "velocity.filter_cutoff_hz",
            self.velocity.filter_cutoff_hz,
            1e-3,
            nyquist,
            "Hz (below the Nyquist frequency 1/(2T))",
        );
    }
}
