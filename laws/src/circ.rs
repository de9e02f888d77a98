//! The backstepping family of Section III: CIRC (eqs 10–18) and, with the same gains and
//! error variables, FLC, RFC and RFC-I (Section IV.B). `[controller.circ]` holds the gains.
use hil_model::{check_range, CylinderParams, RangeError, Real};
use serde::{Deserialize, Serialize};

use crate::{signum0, ControlLaw, GainsBlock, LawMemory, LawState, Measurement, Reference, StateRole, Theorem1};

/// Smallest g_1 used as a divisor. With Table 1, g_1 ≈ 2.8·10⁴ at mid-stroke; it only falls
/// towards 0 when a chamber pressure reaches P_s or P_r, i.e. outside Assumption 1, where
/// the law's output saturates anyway.
pub const G1_FLOOR: f64 = 1.0;

/// Gains of CIRC (Section IV.B defaults), shared by FLC, RFC and RFC-I as in the paper.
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

impl GainsBlock for CircGains {
    fn validate(&self, errors: &mut Vec<RangeError>) {
        check_range(errors, "k1", self.k1, 1e-6, 1e6, "1/s");
        check_range(errors, "k2", self.k2, 1e-6, 1e6, "1/s");
        check_range(errors, "k3", self.k3, 1e-6, 1e6, "1/s");
        check_range(errors, "kr", self.kr, 0.0, 1e8, "");
        check_range(errors, "beta", self.beta, 0.0, 1e10, "");
    }
    fn scaled(&self, s: f64) -> Self {
        Self { k1: self.k1 * s, k2: self.k2 * s, k3: self.k3 * s, kr: self.kr * s, beta: self.beta * s }
    }
}

/// Intermediate signals of one step (for analysis and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircTerms<S = f64> {
    /// z_1 = x_1 − x_1d (eq. 10).
    pub z1: S,
    /// z_2 = x_2 − α_1 (eq. 10).
    pub z2: S,
    /// z_3 = x_3 − α_2 (eq. 10).
    pub z3: S,
    /// Known part of α̇_2 (eq. 15).
    pub alpha2_dot_c: S,
    /// g_1 used (for the sign of the numerator of u).
    pub g1: S,
    /// Model compensation u_a (eq. 16).
    pub u_a: S,
    /// Linear feedback u_s1 (eq. 16).
    pub u_s1: S,
    /// Integral robust term u_s2 (eq. 18).
    pub u_s2: S,
    /// u = u_a + u_s1 + u_s2 before saturation.
    pub u_unsaturated: S,
}

/// Which member of the family runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// CIRC: u = u_a + u_s1 + u_s2 (eqs 16, 18).
    Circ,
    /// FLC: u = u_a + u_s1 (no integral robust term; same gains).
    Flc,
    /// RFC, the paper's "linear robust feedback controller without any model compensation":
    /// u = −[k_3·z_3 + k_r·(z_2 − z_2(0))]/g_1,mid — the linear feedback u_s1 and the
    /// linear part of the robust term of eq. (18), without u_a and without the integral
    /// ∫[k_r·k_2·z_2 + β·sign(z_2)] (which is neither linear, through β·sign, nor "pure
    /// feedback" in the paper's sense). It divides by the constant nominal g_1 at
    /// mid-stroke with u > 0 and P_1 = P_2 = P_s/2 instead of g_1(u, x_3). Without an
    /// integrator the loop is of type 1: at a constant velocity ẋ_d it lags by
    /// z_1 ≈ g_2/ẋ_2·ẋ_d/(k_1·(k_2·k_3 + k_r)) ≈ ẋ_d/(114 1/s) with Table 1 and the paper's
    /// gains — the velocity-proportional errors of the paper's Tables 2–4.
    /// The error variables z_1, z_2, z_3 are those of CIRC (α_2 keeps its b·x_2 term: it
    /// is part of the error definition of eq. 12, not a compensation in u).
    Rfc,
    /// RFC with the whole robust term of eq. (18), integral included: u = u_s1 + u_s2
    /// divided by the same constant g_1,mid — CIRC without u_a.
    RfcIntegral,
}

impl Variant {
    fn compensates(self) -> bool {
        matches!(self, Variant::Circ | Variant::Flc)
    }
    fn integrates(self) -> bool {
        matches!(self, Variant::Circ | Variant::RfcIntegral)
    }
    fn robust(self) -> bool {
        !matches!(self, Variant::Flc)
    }
}

/// State layout of the family: z_2(0) first, then the integral of eq. (18).
const Z2_INITIAL: usize = 0;
const INTEGRAL: usize = 1;
const Z2_0: LawState = LawState { name: "z2(0)", role: StateRole::RunConstant };
const INTEGRAL_STATE: LawState = LawState { name: "integral", role: StateRole::Dynamic };

/// The family's law: CIRC or a member, with its nominal model and T.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backstepping {
    variant: Variant,
    g1_fixed: f64,
    gains: CircGains,
    model: CylinderParams,
    period_s: f64,
}

impl Backstepping {
    /// A member of the family.
    pub fn new(variant: Variant, gains: CircGains, model: CylinderParams, period_s: f64) -> Self {
        let mid = 0.5 * (model.supply_pressure_pa + model.return_pressure_pa);
        let g1_fixed = model.g1(true, 0.0, mid, mid);
        Self { variant, g1_fixed, gains, model, period_s }
    }

    /// The constant g_1 RFC and RFC-I divide by.
    pub fn g1_fixed(&self) -> f64 {
        self.g1_fixed
    }

    /// One step at tick k with every intermediate signal. The integral term uses the
    /// samples 0..k−1 (left rectangle rule), so u_s2(0) = 0 as eq. (18) gives at t = 0.
    pub fn terms<S: Real>(
        &self,
        state: &mut LawMemory<S>,
        m: &Measurement<S>,
        r: &Reference<S>,
        first: bool,
    ) -> CircTerms<S> {
        let CircGains { k1, k2, k3, kr, beta } = self.gains;
        let c = &self.model;
        let b = c.b();
        let (x1, x2) = (m.position_m, m.velocity_m_per_s);
        let x3 = c.x3(m.p1_pa, m.p2_pa);

        // eq. (10)
        let z1 = x1 - r.position_m;
        let alpha1 = r.velocity_m_per_s - z1 * k1;
        let z2 = x2 - alpha1;
        // α̇_1 = ẍ_d − k_1·ż_1 with ż_1 = x_2 − ẋ_d; eq. (12)
        let alpha1_dot = r.acceleration_m_per_s2 - (x2 - r.velocity_m_per_s) * k1;
        let alpha2 = x2 * b + alpha1_dot - z2 * k2;
        let z3 = x3 - alpha2;
        // eq. (15): α_2 = (b − k1 − k2)·x2 + ẍd + (k1 + k2)·ẋd − k1k2·x1 + k1k2·xd, so
        // ∂α2/∂t = xd''' + (k1+k2)ẍd + k1k2ẋd, ∂α2/∂x1 = −k1k2, ∂α2/∂x2 = b − k1 − k2.
        let alpha2_dot_c = r.jerk_m_per_s3 + r.acceleration_m_per_s2 * (k1 + k2) + r.velocity_m_per_s * (k1 * k2)
            - x2 * (k1 * k2)
            + (x3 - x2 * b) * (b - k1 - k2);

        if first && self.variant.robust() {
            state[Z2_INITIAL] = z2;
        }
        let z2_0 = state[Z2_INITIAL];
        let zero = S::from(0.0);
        let compensation = if self.variant.compensates() { c.g2(x1, x2) + c.g3(x1, x3) + alpha2_dot_c } else { zero };
        // kr(z2 − z2(0)) + ∫[kr·k2·z2 + β·sign z2] of eq. (18); RFC keeps the linear part
        let robust = match self.variant {
            Variant::Flc => zero,
            Variant::Rfc => (z2 - z2_0) * kr,
            Variant::Circ | Variant::RfcIntegral => (z2 - z2_0) * kr + state[INTEGRAL],
        };
        // u = (compensation − k3·z3 − robust)/g1; since g1 > 0 the sign of u is the sign of
        // the numerator, which selects χ1, χ2 of eq. (7).
        let numerator = compensation - z3 * k3 - robust;
        let g1 = if self.variant.compensates() {
            let g1 = c.g1(numerator >= 0.0, x1, m.p1_pa, m.p2_pa);
            // as f64::max: a NaN g_1 becomes the floor
            if g1 >= G1_FLOOR {
                g1
            } else {
                S::from(G1_FLOOR)
            }
        } else {
            S::from(self.g1_fixed)
        };
        let u_a = compensation / g1;
        let u_s1 = -(z3 * k3) / g1;
        let u_s2 = -robust / g1;
        let u = u_a + u_s1 + u_s2;

        if self.variant.integrates() {
            state[INTEGRAL] += (z2 * (kr * k2) + signum0(z2) * beta) * self.period_s;
        }
        CircTerms { z1, z2, z3, alpha2_dot_c, g1, u_a, u_s1, u_s2, u_unsaturated: u }
    }
}

/// One registered law per member of the family.
macro_rules! member {
    ($law:ident, $variant:ident, $key:literal, $label:literal, $formula:literal, [$($state:expr),*], $doc:literal) => {
        #[doc = $doc]
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub struct $law(pub Backstepping);

        impl ControlLaw for $law {
            type Gains = CircGains;
            const KEY: &'static str = $key;
            const LABEL: &'static str = $label;
            const FORMULA: &'static str = $formula;
            const READS_VELOCITY: bool = true;
            const READS_PRESSURES: bool = true;
            const STATES: &'static [LawState] = &[$($state),*];

            fn new(gains: &CircGains, model: &CylinderParams, period_s: f64) -> Self {
                $law(Backstepping::new(Variant::$variant, *gains, *model, period_s))
            }

            #[inline]
            fn step<S: Real>(&self, state: &mut LawMemory<S>, m: &Measurement<S>, r: &Reference<S>, first: bool) -> S {
                self.0.terms(state, m, r, first).u_unsaturated
            }

            fn theorem1(g: &CircGains) -> Option<Theorem1> {
                Some(Theorem1 { k: [g.k1, g.k2, g.k3], beta: g.beta })
            }
        }
    };
}

member!(
    Circ,
    Circ,
    "circ",
    "CIRC",
    "u = u_a + u_s1 + u_s2 (eqs 16, 18)",
    [Z2_0, INTEGRAL_STATE],
    "Continuous integral robust control (Section III): u = u_a + u_s1 + u_s2."
);
member!(
    Flc,
    Flc,
    "flc",
    "FLC",
    "u = u_a + u_s1 (eq. 16 without u_s2)",
    [],
    "Feedback linearisation: CIRC without the integral robust term, u = u_a + u_s1."
);
member!(
    Rfc,
    Rfc,
    "rfc",
    "RFC",
    "u = −[k3·z3 + kr·(z2 − z2(0))]/g1,mid (no u_a, no integral)",
    [Z2_0],
    "The paper's RFC: linear robust feedback without model compensation (see [`Variant::Rfc`])."
);
member!(
    RfcIntegral,
    RfcIntegral,
    "rfc_integral",
    "RFC-I",
    "u = (u_s1 + u_s2)·g1/g1,mid (no u_a; eq. 18's integral kept)",
    [Z2_0, INTEGRAL_STATE],
    "RFC with the whole robust term of eq. (18), integral included. Not one of the paper's five."
);

#[cfg(test)]
mod tests;
