use super::*;
use crate::{limit_output, Running};

const T: f64 = 500e-6;

/// A member of the family with its state, stepping with `terms`.
struct Stepper {
    law: Backstepping,
    state: LawMemory<f64>,
    first: bool,
}

impl Stepper {
    fn new(variant: Variant) -> Self {
        Stepper { law: Backstepping::new(variant, CircGains::default(), CylinderParams::default(), T), state: [0.0; 4], first: true }
    }
    fn update(&mut self, m: &Measurement, r: &Reference) -> CircTerms {
        let t = self.law.terms(&mut self.state, m, r, self.first);
        self.first = false;
        t
    }
    fn integral(&self) -> f64 {
        self.state[INTEGRAL]
    }
    fn g1_fixed(&self) -> f64 {
        self.law.g1_fixed()
    }
}

fn circ() -> Stepper {
    Stepper::new(Variant::Circ)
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
    let mut c = circ();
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
    let p = CylinderParams::default();
    let m = Measurement { position_m: 0.002, velocity_m_per_s: 0.01, p1_pa: 5.2e6, p2_pa: 4.9e6 };
    let r =
        Reference { position_m: 0.0021, velocity_m_per_s: 0.012, acceleration_m_per_s2: 0.1, jerk_m_per_s3: 0.5 };
    let m2 = Measurement { position_m: 0.00203, ..m };
    let (mut circ, mut flc, mut rfc, mut rfci) = (
        Stepper::new(Variant::Circ),
        Stepper::new(Variant::Flc),
        Stepper::new(Variant::Rfc),
        Stepper::new(Variant::RfcIntegral),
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
    let mut c = Running::new(Circ::new(&CircGains::default(), &CylinderParams::default(), T), 10.0);
    let r = Reference::default();
    let t = c.update(&Measurement { position_m: 0.02, velocity_m_per_s: 0.0, p1_pa: 5e6, p2_pa: 5e6 }, &r);
    assert!(t.valve_voltage_v == -10.0 && t.saturated);
    let t = c.update(&Measurement { position_m: f64::NAN, velocity_m_per_s: 0.0, p1_pa: 5e6, p2_pa: 5e6 }, &r);
    assert!(t.non_finite && t.valve_voltage_v == 0.0);
    assert_eq!(limit_output(-12.0, 10.0).valve_voltage_v, -10.0);
}
