//! Continuous integral robust controller (CIRC), Section III, eqs (10)–(18).
use hil_model::CylinderParams;

use crate::params::CircGains;
use crate::{limit_output, Measurement, Output, Reference};

/// Smallest g_1 used as a divisor. With Table 1, g_1 ≈ 2.8·10⁴ at mid-stroke; it only falls
/// towards 0 when a chamber pressure reaches P_s or P_r, i.e. outside Assumption 1, where
/// the law's output saturates anyway.
pub const G1_FLOOR: f64 = 1.0;

/// Intermediate signals of one CIRC step (for analysis and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircTerms {
    /// z_1 = x_1 − x_1d (eq. 10).
    pub z1: f64,
    /// z_2 = x_2 − α_1 (eq. 10).
    pub z2: f64,
    /// z_3 = x_3 − α_2 (eq. 10).
    pub z3: f64,
    /// Known part of α̇_2 (eq. 15).
    pub alpha2_dot_c: f64,
    /// g_1 used (for the sign of the numerator of u).
    pub g1: f64,
    /// Model compensation u_a (eq. 16).
    pub u_a: f64,
    /// Linear feedback u_s1 (eq. 16).
    pub u_s1: f64,
    /// Integral robust term u_s2 (eq. 18).
    pub u_s2: f64,
    /// u = u_a + u_s1 + u_s2 before saturation.
    pub u_unsaturated: f64,
    /// The saturated output.
    pub output: Output,
}

/// Which member of the backstepping family of Section IV.B runs.
#[derive(Debug, Clone, Copy, PartialEq)]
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
    /// divided by the same constant g_1,mid — CIRC without u_a. This was `rfc` before the
    /// reading above; it is kept as `rfc_integral` for comparison.
    RfcIntegral,
}

/// CIRC (or FLC/RFC/RFC with integral) with its integral state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circ {
    variant: Variant,
    g1_fixed: f64,
    gains: CircGains,
    model: CylinderParams,
    valve_limit_v: f64,
    period_s: f64,
    /// z_2(0), taken at the first tick.
    z2_initial: Option<f64>,
    /// ∫_0^t [k_r·k_2·z_2 + β·sign(z_2)] dτ by the left rectangle rule at T.
    integral: f64,
}

impl Circ {
    /// A controller with gains `gains`, nominal model `model`, output limit and period T.
    pub fn new(gains: CircGains, model: CylinderParams, valve_limit_v: f64, period_s: f64) -> Self {
        Self::with_variant(Variant::Circ, gains, model, valve_limit_v, period_s)
    }

    /// A member of the family: CIRC, FLC, RFC or RFC with integral.
    pub fn with_variant(
        variant: Variant,
        gains: CircGains,
        model: CylinderParams,
        valve_limit_v: f64,
        period_s: f64,
    ) -> Self {
        let mid = 0.5 * (model.supply_pressure_pa + model.return_pressure_pa);
        let g1_fixed = model.g1(true, 0.0, mid, mid);
        Self { variant, g1_fixed, gains, model, valve_limit_v, period_s, z2_initial: None, integral: 0.0 }
    }

    /// The constant g_1 RFC divides by.
    pub fn g1_fixed(&self) -> f64 {
        self.g1_fixed
    }

    /// (∫ term of eq. 18, z_2(0)) — for linearisation.
    pub fn memory(&self) -> [f64; 2] {
        [self.integral, self.z2_initial.unwrap_or(0.0)]
    }

    /// Sets the memory returned by [`Circ::memory`] (z_2(0) counts as taken).
    pub fn set_memory(&mut self, m: [f64; 2]) {
        self.integral = m[0];
        self.z2_initial = Some(m[1]);
    }

    /// One step at tick k. The integral term uses the samples 0..k−1 (left rectangle rule),
    /// so u_s2(0) = 0 as eq. (18) gives at t = 0.
    pub fn update(&mut self, m: &Measurement, r: &Reference) -> CircTerms {
        let CircGains { k1, k2, k3, kr, beta } = self.gains;
        let c = &self.model;
        let b = c.b();
        let (x1, x2) = (m.position_m, m.velocity_m_per_s);
        let x3 = c.x3(m.p1_pa, m.p2_pa);

        // eq. (10)
        let z1 = x1 - r.position_m;
        let alpha1 = r.velocity_m_per_s - k1 * z1;
        let z2 = x2 - alpha1;
        // α̇_1 = ẍ_d − k_1·ż_1 with ż_1 = x_2 − ẋ_d; eq. (12)
        let alpha1_dot = r.acceleration_m_per_s2 - k1 * (x2 - r.velocity_m_per_s);
        let alpha2 = b * x2 + alpha1_dot - k2 * z2;
        let z3 = x3 - alpha2;
        // eq. (15): α_2 = (b − k1 − k2)·x2 + ẍd + (k1 + k2)·ẋd − k1k2·x1 + k1k2·xd, so
        // ∂α2/∂t = xd''' + (k1+k2)ẍd + k1k2ẋd, ∂α2/∂x1 = −k1k2, ∂α2/∂x2 = b − k1 − k2.
        let alpha2_dot_c = r.jerk_m_per_s3 + (k1 + k2) * r.acceleration_m_per_s2 + k1 * k2 * r.velocity_m_per_s
            - k1 * k2 * x2
            + (b - k1 - k2) * (x3 - b * x2);

        let z2_0 = *self.z2_initial.get_or_insert(z2);
        let g2 = c.g2(x1, x2);
        let g3 = c.g3(x1, x3);
        let compensation = match self.variant {
            Variant::Rfc | Variant::RfcIntegral => 0.0,
            Variant::Circ | Variant::Flc => g2 + g3 + alpha2_dot_c,
        };
        // kr(z2 − z2(0)) + ∫[kr·k2·z2 + β·sign z2] of eq. (18); RFC keeps the linear part
        let robust = match self.variant {
            Variant::Flc => 0.0,
            Variant::Rfc => kr * (z2 - z2_0),
            Variant::Circ | Variant::RfcIntegral => kr * (z2 - z2_0) + self.integral,
        };
        // u = (compensation − k3·z3 − robust)/g1; since g1 > 0 the sign of u is the sign of
        // the numerator, which selects χ1, χ2 of eq. (7).
        let numerator = compensation - k3 * z3 - robust;
        let g1 = match self.variant {
            Variant::Rfc | Variant::RfcIntegral => self.g1_fixed,
            Variant::Circ | Variant::Flc => c.g1(numerator >= 0.0, x1, m.p1_pa, m.p2_pa).max(G1_FLOOR),
        };
        let u_a = compensation / g1;
        let u_s1 = -k3 * z3 / g1;
        let u_s2 = -robust / g1;
        let u = u_a + u_s1 + u_s2;

        if matches!(self.variant, Variant::Circ | Variant::RfcIntegral) {
            self.integral += self.period_s * (kr * k2 * z2 + beta * signum0(z2));
        }
        let output = limit_output(u, self.valve_limit_v);
        CircTerms { z1, z2, z3, alpha2_dot_c, g1, u_a, u_s1, u_s2, u_unsaturated: u, output }
    }

    /// The current value of the integral of eq. (18).
    pub fn integral(&self) -> f64 {
        self.integral
    }
}

/// sign(x) with sign(0) = 0 (the standard signum of eq. 18).
#[inline]
pub fn signum0(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 500e-6;

    fn circ() -> Circ {
        Circ::new(CircGains::default(), CylinderParams::default(), 10.0, T)
    }

    /// Hand computation of one step from the paper's formulas, written independently of the
    /// implementation (direct α2 differentiation terms).
    #[test]
    fn first_two_steps_match_a_hand_computation() {
        let mut c = circ();
        let m = Measurement { position_m: 0.001, velocity_m_per_s: 0.02, p1_pa: 5.5e6, p2_pa: 4.6e6 };
        let r =
            Reference { position_m: 0.0012, velocity_m_per_s: 0.025, acceleration_m_per_s2: 0.3, jerk_m_per_s3: -2.0 };
        let p = CylinderParams::default();
        let (k1, k2, k3, kr, beta) = (1800.0, 600.0, 100.0, 1000.0, 80000.0);
        let b = 4000.0 / 30.0;
        let x3 = p.area_m2 * (5.5e6 - 4.6e6) / 30.0;
        let z1: f64 = 0.001 - 0.0012;
        let z2 = 0.02 - (0.025 - k1 * z1);
        let alpha2 = b * 0.02 + 0.3 - k1 * (0.02 - 0.025) - k2 * z2;
        let z3 = x3 - alpha2;
        let a2c = -2.0 + (k1 + k2) * 0.3 + k1 * k2 * 0.025 - k1 * k2 * 0.02 + (b - k1 - k2) * (x3 - b * 0.02);
        let v1 = 3.98e-5 + p.area_m2 * 0.001;
        let v2 = 3.98e-5 - p.area_m2 * 0.001;
        let g2 = 700e6 * p.area_m2 * p.area_m2 * (1.0 / v1 + 1.0 / v2) * 0.02 / 30.0;
        let g3 = 700e6 * 1e-12 * (1.0 / v1 + 1.0 / v2) * x3;
        let num = g2 + g3 + a2c - k3 * z3; // robust term is zero at the first tick
        let (c1, c2) = if num >= 0.0 {
            ((10e6f64 - 5.5e6).sqrt(), 4.6e6f64.sqrt())
        } else {
            (5.5e6f64.sqrt(), (10e6f64 - 4.6e6).sqrt())
        };
        let g1 = p.area_m2 * 700e6 * 1.1969e-8 * (c1 / v1 + c2 / v2) / 30.0;
        let t = c.update(&m, &r);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1e-9);
        assert!(close(t.z1, z1) && close(t.z2, z2) && close(t.z3, z3), "{t:?}");
        assert!(close(t.alpha2_dot_c, a2c), "{} vs {a2c}", t.alpha2_dot_c);
        assert!(close(t.g1, g1));
        assert_eq!(t.u_s2, 0.0);
        assert!(close(t.u_unsaturated, num / g1), "{} vs {}", t.u_unsaturated, num / g1);
        // second step: integral holds T·(kr·k2·z2(0) + β·sign z2(0)), and kr(z2 − z2(0)) enters
        let integral = T * (kr * k2 * z2 + beta * z2.signum());
        assert!(close(c.integral(), integral));
        let m2 = Measurement { position_m: 0.00101, ..m };
        let t2 = c.update(&m2, &r);
        let z2b = 0.02 - (0.025 - k1 * (0.00101 - 0.0012));
        assert!(close(t2.u_s2, -(kr * (z2b - z2) + integral) / t2.g1), "{t2:?}");
    }

    /// The known part α̇2c plus ∂α2/∂x2·D is the true derivative of α2 along (6): check it
    /// against a finite difference of α2 along a smooth trajectory of the nominal model.
    #[test]
    fn alpha2_dot_c_is_the_derivative_of_alpha2() {
        let p = CylinderParams::default();
        let g = CircGains::default();
        let b = p.b();
        let alpha2 = |t: f64, x1: f64, x2: f64| {
            let (xd, vd, ad) = ((3.0 * t).sin() * 0.01, (3.0 * t).cos() * 0.03, -(3.0 * t).sin() * 0.09);
            let z1 = x1 - xd;
            let z2 = x2 - (vd - g.k1 * z1);
            b * x2 + ad - g.k1 * (x2 - vd) - g.k2 * z2
        };
        // a state trajectory with D = 0: ẋ1 = x2, ẋ2 = x3 − b·x2, x3(t) chosen freely
        let x3 = |t: f64| 2.0 * (5.0 * t).cos();
        let (t0, h) = (0.3, 1e-6);
        let (x1, x2) = (0.004, 0.05);
        let x2dot = x3(t0) - b * x2;
        let num =
            (alpha2(t0 + h, x1 + h * x2, x2 + h * x2dot) - alpha2(t0 - h, x1 - h * x2, x2 - h * x2dot)) / (2.0 * h);
        let mut c = Circ::new(g, p, 10.0, T);
        let r = Reference {
            position_m: (3.0 * t0).sin() * 0.01,
            velocity_m_per_s: (3.0 * t0).cos() * 0.03,
            acceleration_m_per_s2: -(3.0 * t0).sin() * 0.09,
            jerk_m_per_s3: -(3.0 * t0).cos() * 0.27,
        };
        let dp = x3(t0) * p.mass_kg / p.area_m2;
        let t = c.update(
            &Measurement { position_m: x1, velocity_m_per_s: x2, p1_pa: 5e6 + dp / 2.0, p2_pa: 5e6 - dp / 2.0 },
            &r,
        );
        assert!((t.alpha2_dot_c - num).abs() < 1e-4 * num.abs(), "{} vs {num}", t.alpha2_dot_c);
    }

    #[test]
    fn flc_and_rfc_are_the_documented_parts_of_circ() {
        let g = CircGains::default();
        let p = CylinderParams::default();
        let m = Measurement { position_m: 0.002, velocity_m_per_s: 0.01, p1_pa: 5.2e6, p2_pa: 4.9e6 };
        let r =
            Reference { position_m: 0.0021, velocity_m_per_s: 0.012, acceleration_m_per_s2: 0.1, jerk_m_per_s3: 0.5 };
        let m2 = Measurement { position_m: 0.00203, ..m };
        let (mut circ, mut flc, mut rfc, mut rfci) = (
            Circ::with_variant(Variant::Circ, g, p, 10.0, T),
            Circ::with_variant(Variant::Flc, g, p, 10.0, T),
            Circ::with_variant(Variant::Rfc, g, p, 10.0, T),
            Circ::with_variant(Variant::RfcIntegral, g, p, 10.0, T),
        );
        let (c1, f1, r1, i1) = (circ.update(&m, &r), flc.update(&m, &r), rfc.update(&m, &r), rfci.update(&m, &r));
        // first tick: u_s2 = 0 for all, so FLC = CIRC and RFC = −k3·z3/g1(mid-stroke)
        assert_eq!(f1.u_unsaturated, c1.u_unsaturated);
        let g1_mid = p.area_m2 * 700e6 * 1.1969e-8 * (2.0 * 5e6f64.sqrt() / 3.98e-5) / 30.0;
        assert!((rfc.g1_fixed() - g1_mid).abs() < 1e-9 * g1_mid);
        assert!((r1.u_unsaturated - (-100.0 * c1.z3 / g1_mid)).abs() < 1e-12 * r1.u_unsaturated.abs().max(1.0));
        assert_eq!(r1.u_a, 0.0);
        assert_eq!(i1.u_unsaturated, r1.u_unsaturated);
        // second tick: FLC has no robust term; CIRC's and RFC-I's robust terms are equal
        // before division; RFC's is the linear k_r·(z_2 − z_2(0)) only and never integrates
        let (c2, f2, r2, i2) = (circ.update(&m2, &r), flc.update(&m2, &r), rfc.update(&m2, &r), rfci.update(&m2, &r));
        assert_eq!(f2.u_s2, 0.0);
        assert!((f2.u_unsaturated - (c2.u_a + c2.u_s1) * c2.g1 / f2.g1).abs() < 1e-9, "{f2:?} {c2:?}");
        let robust = 1000.0 * (c2.z2 - c1.z2) + T * (1000.0 * 600.0 * c1.z2 + 80000.0 * c1.z2.signum());
        assert!((i2.u_s2 - (-robust / g1_mid)).abs() < 1e-12, "{} vs {}", i2.u_s2, -robust / g1_mid);
        assert!((c2.u_s2 - (-robust / c2.g1)).abs() < 1e-12);
        let linear = 1000.0 * (c2.z2 - c1.z2);
        assert!((r2.u_s2 - (-linear / g1_mid)).abs() < 1e-12, "{} vs {}", r2.u_s2, -linear / g1_mid);
        assert!((r2.u_unsaturated - (-(100.0 * c2.z3 + linear) / g1_mid)).abs() < 1e-12);
        assert_eq!((rfc.integral(), flc.integral()), (0.0, 0.0));
    }

    #[test]
    fn output_saturates_and_rejects_nan() {
        let mut c = circ();
        let r = Reference::default();
        let t = c.update(&Measurement { position_m: 0.02, velocity_m_per_s: 0.0, p1_pa: 5e6, p2_pa: 5e6 }, &r);
        assert!(t.u_unsaturated < -10.0 && t.output.valve_voltage_v == -10.0 && t.output.saturated);
        let t = c.update(&Measurement { position_m: f64::NAN, velocity_m_per_s: 0.0, p1_pa: 5e6, p2_pa: 5e6 }, &r);
        assert!(t.output.non_finite && t.output.valve_voltage_v == 0.0);
    }
}
