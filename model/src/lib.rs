//! The valve-controlled symmetric cylinder of the paper, Section II: eqs (1)–(7).
//!
//! One set of physical parameters ([`CylinderParams`], Table 1) and the pure functions built
//! on it. The plant emulation uses them with its *true* parameters, the model-based
//! controllers with their *nominal* ones; both call the same code, so a deviation between
//! the two is only ever a deliberate scenario parameter.

use serde::{Deserialize, Serialize};

pub use num_dual;

/// Physical parameters of the cylinder and servo valve (Table 1 defaults), SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CylinderParams {
    /// m: total mass of piston and load.
    pub mass_kg: f64,
    /// A: piston area (both sides, symmetric cylinder).
    pub area_m2: f64,
    /// B: viscous friction coefficient.
    pub viscous_friction_n_s_per_m: f64,
    /// C_t: internal leakage coefficient.
    pub leakage_m3_per_s_pa: f64,
    /// β_e: effective bulk modulus of the oil.
    pub bulk_modulus_pa: f64,
    /// k_t = k_q·k_i: total valve flow gain in m³/s per V per √Pa.
    pub flow_gain_m3_per_s_v_sqrt_pa: f64,
    /// V_01: initial control volume of chamber 1 (at x_p = 0).
    pub v01_m3: f64,
    /// V_02: initial control volume of chamber 2 (at x_p = 0).
    pub v02_m3: f64,
    /// P_s: supply pressure.
    pub supply_pressure_pa: f64,
    /// P_r: return pressure.
    pub return_pressure_pa: f64,
}

impl Default for CylinderParams {
    fn default() -> Self {
        Self {
            mass_kg: 30.0,
            area_m2: 904.778e-6,
            viscous_friction_n_s_per_m: 4000.0,
            leakage_m3_per_s_pa: 1e-12,
            bulk_modulus_pa: 700e6,
            flow_gain_m3_per_s_v_sqrt_pa: 1.1969e-8,
            v01_m3: 3.98e-5,
            v02_m3: 3.98e-5,
            supply_pressure_pa: 10e6,
            return_pressure_pa: 0.0,
        }
    }
}

/// Where the piston rests: the one encoding of the end stops (the wire formats derive
/// their status bits from it, see `hil_interfaces`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EndStop {
    /// Between the stops.
    #[default]
    Free,
    /// On the lower stop (`plant.stroke_min_m`).
    Lower,
    /// On the upper stop (`plant.stroke_max_m`).
    Upper,
}

/// A violated range of a parameter: the dotted key (relative to the parameter block) and a
/// human sentence naming the allowed range.
#[derive(Debug, Clone, PartialEq)]
pub struct RangeError {
    /// Key of the offending field, e.g. `mass_kg`.
    pub key: String,
    /// What is wrong and what is allowed.
    pub message: String,
}

/// Checks `lo <= v <= hi` and finiteness, pushing a [`RangeError`] for `key` otherwise.
pub fn check_range(errors: &mut Vec<RangeError>, key: &str, v: f64, lo: f64, hi: f64, unit: &str) {
    if !v.is_finite() || v < lo || v > hi {
        errors.push(RangeError {
            key: key.to_string(),
            message: format!("{v} is out of range: allowed {lo} ..= {hi} {unit}"),
        });
    }
}

impl CylinderParams {
    /// Range checks of every field (keys relative to this block).
    pub fn validate(&self, errors: &mut Vec<RangeError>) {
        check_range(errors, "mass_kg", self.mass_kg, 1e-3, 1e5, "kg");
        check_range(errors, "area_m2", self.area_m2, 1e-7, 1.0, "m²");
        check_range(errors, "viscous_friction_n_s_per_m", self.viscous_friction_n_s_per_m, 0.0, 1e7, "N·s/m");
        check_range(errors, "leakage_m3_per_s_pa", self.leakage_m3_per_s_pa, 0.0, 1e-9, "m³/(s·Pa)");
        check_range(errors, "bulk_modulus_pa", self.bulk_modulus_pa, 1e6, 1e10, "Pa");
        check_range(
            errors,
            "flow_gain_m3_per_s_v_sqrt_pa",
            self.flow_gain_m3_per_s_v_sqrt_pa,
            1e-12,
            1e-5,
            "m³/s/V/√Pa",
        );
        check_range(errors, "v01_m3", self.v01_m3, 1e-8, 1.0, "m³");
        check_range(errors, "v02_m3", self.v02_m3, 1e-8, 1.0, "m³");
        check_range(errors, "supply_pressure_pa", self.supply_pressure_pa, 1e5, 1e8, "Pa");
        check_range(errors, "return_pressure_pa", self.return_pressure_pa, 0.0, 1e7, "Pa");
        if self.return_pressure_pa >= self.supply_pressure_pa {
            errors.push(RangeError {
                key: "return_pressure_pa".into(),
                message: format!(
                    "{} must be below supply_pressure_pa ({})",
                    self.return_pressure_pa, self.supply_pressure_pa
                ),
            });
        }
    }

    /// V_1 = V_01 + A·x_p and V_2 = V_02 − A·x_p (eq. 2).
    #[inline]
    pub fn volumes_m3<S: Real>(&self, position_m: S) -> (S, S) {
        (S::from(self.v01_m3) + position_m * self.area_m2, S::from(self.v02_m3) - position_m * self.area_m2)
    }

    /// Position at which chamber 1 (`lower`) or chamber 2 would have zero volume.
    pub fn zero_volume_positions_m(&self) -> (f64, f64) {
        (-self.v01_m3 / self.area_m2, self.v02_m3 / self.area_m2)
    }

    /// χ_1, χ_2 of eq. (7) for the sign of u (`opening_positive` ⇔ u ≥ 0), with every
    /// square-root argument clamped at zero (outside Assumption 1 the flow term vanishes
    /// instead of becoming NaN).
    #[inline]
    pub fn chi<S: Real>(&self, opening_positive: bool, p1_pa: S, p2_pa: S) -> (S, S) {
        let (ps, pr) = (S::from(self.supply_pressure_pa), self.return_pressure_pa);
        if opening_positive {
            (sqrt0(ps - p1_pa), sqrt0(p2_pa - pr))
        } else {
            (sqrt0(p1_pa - pr), sqrt0(ps - p2_pa))
        }
    }

    /// Valve flows Q_1 (into chamber 1) and Q_2 (out of chamber 2) of eq. (5).
    ///
    /// Written as the turbulent orifice law Q = k_t·u·sgn(Δp)·√|Δp| for each metering edge;
    /// under Assumption 1 (P_r < P_1, P_2 < P_s) this is exactly eq. (5). Outside it (a
    /// pressure spike above P_s, say) the flow reverses as through a real orifice rather than
    /// being clamped, and no square root ever sees a negative argument.
    #[inline]
    pub fn valve_flows_m3_per_s(&self, u_v: f64, p1_pa: f64, p2_pa: f64) -> (f64, f64) {
        let (ps, pr) = (self.supply_pressure_pa, self.return_pressure_pa);
        let kt = self.flow_gain_m3_per_s_v_sqrt_pa;
        if u_v >= 0.0 {
            (kt * u_v * signed_sqrt(ps - p1_pa), kt * u_v * signed_sqrt(p2_pa - pr))
        } else {
            (kt * u_v * signed_sqrt(p1_pa - pr), kt * u_v * signed_sqrt(ps - p2_pa))
        }
    }

    /// b = B/m of eq. (6).
    #[inline]
    pub fn b(&self) -> f64 {
        self.viscous_friction_n_s_per_m / self.mass_kg
    }

    /// x_3 = A·P_L/m of eq. (6).
    #[inline]
    pub fn x3<S: Real>(&self, p1_pa: S, p2_pa: S) -> S {
        (p1_pa - p2_pa) * self.area_m2 / self.mass_kg
    }

    /// g_1(u, x_3) of eq. (6) for the sign of u.
    #[inline]
    pub fn g1<S: Real>(&self, opening_positive: bool, position_m: S, p1_pa: S, p2_pa: S) -> S {
        let (v1, v2) = self.volumes_m3(position_m);
        let (c1, c2) = self.chi(opening_positive, p1_pa, p2_pa);
        S::from(self.area_m2 * self.bulk_modulus_pa * self.flow_gain_m3_per_s_v_sqrt_pa) * (c1 / v1 + c2 / v2)
            / self.mass_kg
    }

    /// g_2(x_2) of eq. (6).
    #[inline]
    pub fn g2<S: Real>(&self, position_m: S, velocity_m_per_s: S) -> S {
        let (v1, v2) = self.volumes_m3(position_m);
        let one = S::from(1.0);
        S::from(self.bulk_modulus_pa * self.area_m2 * self.area_m2) * (one / v1 + one / v2) * velocity_m_per_s
            / self.mass_kg
    }

    /// g_3(x_3) of eq. (6).
    #[inline]
    pub fn g3<S: Real>(&self, position_m: S, x3: S) -> S {
        let (v1, v2) = self.volumes_m3(position_m);
        let one = S::from(1.0);
        S::from(self.bulk_modulus_pa * self.leakage_m3_per_s_pa) * (one / v1 + one / v2) * x3
    }

    /// The largest piston speed the valve can sustain at full opening with the load
    /// pressure at zero: k_t·u_max·√(P_s/2)/A.
    pub fn max_velocity_m_per_s(&self, u_max_v: f64) -> f64 {
        self.flow_gain_m3_per_s_v_sqrt_pa * u_max_v * (0.5 * (self.supply_pressure_pa - self.return_pressure_pa)).sqrt()
            / self.area_m2
    }
}

/// √max(x, 0).
#[inline]
pub fn sqrt0<S: Real>(x: S) -> S {
    if x > 0.0 {
        x.sqrt()
    } else {
        S::from(0.0)
    }
}

/// The number type of the model's and the laws' formulas: `f64` in every run, a dual
/// number (`num_dual::Dual64`) when the gain check differentiates a law's own step. Write a
/// formula once, generic over `S: Real`, keeping constants as `S::from(c)` or on the right of
/// `*`, `/`, `+`, `−` (`x * k`): for `f64` the code is the plain arithmetic, bit for bit.
pub trait Real: num_dual::DualNum<Primitive = f64> + Copy {}

impl<T: num_dual::DualNum<Primitive = f64> + Copy> Real for T {}

/// sgn(x)·√|x|.
#[inline]
pub fn signed_sqrt(x: f64) -> f64 {
    if x >= 0.0 {
        x.sqrt()
    } else {
        -(-x).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table1_defaults_and_derived_quantities() {
        let p = CylinderParams::default();
        let (lo, hi) = p.zero_volume_positions_m();
        // V1 = V01 + A·x reaches zero at x ≈ −44 mm with Table 1.
        assert!((lo + 0.04399).abs() < 1e-4, "{lo}");
        assert!((hi - 0.04399).abs() < 1e-4, "{hi}");
        // Valve speed limit ≈ 0.3 m/s.
        let v = p.max_velocity_m_per_s(10.0);
        assert!((v - 0.2958).abs() < 1e-3, "{v}");
        let mut e = Vec::new();
        p.validate(&mut e);
        assert!(e.is_empty(), "{e:?}");
    }

    #[test]
    fn flows_follow_eq5_inside_assumption1() {
        let p = CylinderParams::default();
        let (p1, p2) = (6e6, 3e6);
        let (q1, q2) = p.valve_flows_m3_per_s(2.0, p1, p2);
        let kt = p.flow_gain_m3_per_s_v_sqrt_pa;
        assert_eq!(q1, kt * 2.0 * (10e6f64 - p1).sqrt());
        assert_eq!(q2, kt * 2.0 * p2.sqrt());
        let (q1, q2) = p.valve_flows_m3_per_s(-2.0, p1, p2);
        assert_eq!(q1, kt * -2.0 * p1.sqrt());
        assert_eq!(q2, kt * -2.0 * (10e6f64 - p2).sqrt());
        // g1 is the coefficient of u in ẋ3: βe·A/m·(Q1/V1 + Q2/V2) = g1·u.
        let x = 0.01;
        let (v1, v2) = p.volumes_m3(x);
        let (q1, q2) = p.valve_flows_m3_per_s(1.5, p1, p2);
        let lhs = p.bulk_modulus_pa * p.area_m2 / p.mass_kg * (q1 / v1 + q2 / v2);
        let rhs = p.g1(true, x, p1, p2) * 1.5;
        assert!((lhs - rhs).abs() <= 1e-12 * rhs.abs(), "{lhs} {rhs}");
    }

    #[test]
    fn square_roots_never_see_negative_arguments() {
        let p = CylinderParams::default();
        let (q1, _) = p.valve_flows_m3_per_s(1.0, 12e6, 1e6);
        assert!(q1 < 0.0 && q1.is_finite(), "reverse flow above supply: {q1}");
        let (c1, c2) = p.chi(true, 12e6, -1e5);
        assert_eq!((c1, c2), (0.0, 0.0));
        assert!(p.g1(false, 0.0, -1.0, 11e6) == 0.0);
    }

    #[test]
    fn validation_names_the_field_and_range() {
        let mut p = CylinderParams { mass_kg: f64::NAN, ..Default::default() };
        p.return_pressure_pa = 20e6;
        let mut e = Vec::new();
        p.validate(&mut e);
        assert_eq!(e[0].key, "mass_kg");
        assert!(e[0].message.contains("allowed"), "{}", e[0].message);
        assert!(e.iter().any(|x| x.key == "return_pressure_pa"));
    }
}
