//! `[plant]`, `[uncertainty]` and `[sensor]`: the emulated plant's parameters, with units
//! and defaults in one place.
use hil_model::{check_range, CylinderParams, RangeError};
use serde::{Deserialize, Serialize};

/// Everything the plant needs beyond the nominal cylinder parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantParams {
    /// Lower end stop of the piston.
    pub stroke_min_m: f64,
    /// Upper end stop of the piston.
    pub stroke_max_m: f64,
    /// Valve input saturation ±u_max.
    pub valve_limit_v: f64,
    /// RK4 sub-steps per sample period T (split between the two τ_io segments).
    pub substeps: u32,
    /// Initial piston position.
    pub initial_position_m: f64,
    /// Initial pressure of chamber 1.
    pub initial_p1_pa: f64,
    /// Initial pressure of chamber 2.
    pub initial_p2_pa: f64,
    /// `[plant.valve]`: the servo valve's spool dynamics (off by default: eq. 5's
    /// proportional valve).
    pub valve: ValveDynamics,
    /// `[plant.io]`: the I/O backend of the clock owner and its own block — `kind = "sim"`
    /// (this emulated cylinder) or `kind = "udp"` (a DAQ bridge to a device). `plant.io =
    /// "udp"` is short for `[plant.io] kind = "udp"`.
    pub io: crate::device::IoParams,
}

/// Second-order spool dynamics of the servo valve between the command u and the spool
/// position x_s (in volts of command, so that x_s = u in steady state):
/// ẍ_s = ω_n²·(u − x_s) − 2ζ·ω_n·ẋ_s, ω_n = 2π·`natural_frequency_hz`. With
/// `natural_frequency_hz = 0` the valve is static (x_s = u, eq. 5) and the plant has no
/// spool states; otherwise x_s and ẋ_s are integrated in the same RK4 steps as the
/// cylinder, and enter the gain check's linearisation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValveDynamics {
    /// f_n: natural frequency of the spool in Hz; 0 = static valve. Allowed 0 or
    /// 1 ..= 20000 Hz, and ω_n·h ≤ 1 for the RK4 sub-step h = T/substeps.
    pub natural_frequency_hz: f64,
    /// ζ: damping ratio of the spool (dimensionless), 0.05 ..= 5.
    pub damping: f64,
}

impl Default for ValveDynamics {
    fn default() -> Self {
        Self { natural_frequency_hz: 0.0, damping: 0.7 }
    }
}

impl ValveDynamics {
    /// Whether the spool has dynamics (otherwise x_s = u).
    pub fn enabled(&self) -> bool {
        self.natural_frequency_hz > 0.0
    }

    /// ω_n in rad/s.
    pub fn omega_rad_per_s(&self) -> f64 {
        2.0 * std::f64::consts::PI * self.natural_frequency_hz
    }
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            stroke_min_m: -0.04,
            stroke_max_m: 0.04,
            valve_limit_v: 10.0,
            substeps: 8,
            initial_position_m: 0.0,
            initial_p1_pa: 5e6,
            initial_p2_pa: 5e6,
            valve: ValveDynamics::default(),
            io: crate::device::IoParams::default(),
        }
    }
}

/// Smallest share of V_01 (V_02) a chamber may keep at its end stop. A stroke that lets a
/// chamber volume approach zero makes eq. (2) singular and is refused.
pub const MIN_CHAMBER_VOLUME_FRACTION: f64 = 0.05;

impl PlantParams {
    /// Range checks, including the stroke against the chamber volumes of `model` (the I/O
    /// backend's block is checked with the run's mode: [`crate::device::IoParams::validate`]).
    pub fn validate(&self, model: &CylinderParams, errors: &mut Vec<RangeError>) {
        let (zero_lo, zero_hi) = model.zero_volume_positions_m();
        let lo_limit = zero_lo * (1.0 - MIN_CHAMBER_VOLUME_FRACTION);
        let hi_limit = zero_hi * (1.0 - MIN_CHAMBER_VOLUME_FRACTION);
        check_range(errors, "stroke_min_m", self.stroke_min_m, lo_limit, 0.0, "m (chamber 1 keeps ≥ 5 % of V01)");
        check_range(errors, "stroke_max_m", self.stroke_max_m, 0.0, hi_limit, "m (chamber 2 keeps ≥ 5 % of V02)");
        if self.stroke_min_m >= self.stroke_max_m {
            errors.push(RangeError {
                key: "stroke_min_m".into(),
                message: format!("{} must be below stroke_max_m ({})", self.stroke_min_m, self.stroke_max_m),
            });
        }
        check_range(errors, "valve_limit_v", self.valve_limit_v, 0.1, 100.0, "V");
        if !(1..=4096).contains(&self.substeps) {
            errors.push(RangeError {
                key: "substeps".into(),
                message: format!("{} is out of range: allowed 1 ..= 4096", self.substeps),
            });
        }
        check_range(
            errors,
            "initial_position_m",
            self.initial_position_m,
            self.stroke_min_m,
            self.stroke_max_m,
            "m (inside the stroke)",
        );
        check_range(
            errors,
            "initial_p1_pa",
            self.initial_p1_pa,
            model.return_pressure_pa,
            model.supply_pressure_pa,
            "Pa (P_r ..= P_s)",
        );
        check_range(
            errors,
            "initial_p2_pa",
            self.initial_p2_pa,
            model.return_pressure_pa,
            model.supply_pressure_pa,
            "Pa (P_r ..= P_s)",
        );
        let v = &self.valve;
        if v.natural_frequency_hz != 0.0 {
            check_range(errors, "valve.natural_frequency_hz", v.natural_frequency_hz, 1.0, 20000.0, "Hz (0 = static)");
        }
        check_range(errors, "valve.damping", v.damping, 0.05, 5.0, "(damping ratio)");
    }

    /// The spool's step-size condition ω_n·h ≤ 1 for the longest RK4 sub-step h of a tick
    /// with period `period_s` and I/O delay `io_delay_s` (RK4 would otherwise misrepresent or
    /// blow up the spool's fast mode).
    pub fn validate_step(&self, period_s: f64, io_delay_s: f64, errors: &mut Vec<RangeError>) {
        if !self.valve.enabled() {
            return;
        }
        let (n1, n2) = segment_steps(self.substeps.max(1), period_s, io_delay_s);
        let h1 = if n1 > 0 { io_delay_s / n1 as f64 } else { 0.0 };
        let h = h1.max((period_s - io_delay_s) / n2.max(1) as f64);
        let f_max = 1.0 / (2.0 * std::f64::consts::PI * h);
        if self.valve.natural_frequency_hz > f_max {
            errors.push(RangeError {
                key: "valve.natural_frequency_hz".into(),
                message: format!(
                    "{} is out of range: allowed ..= {f_max:.0} Hz at {} sub-steps (ω_n·h ≤ 1); raise plant.substeps",
                    self.valve.natural_frequency_hz, self.substeps
                ),
            });
        }
    }
}

/// Coulomb + Stribeck friction F_d = −[F_c + (F_s − F_c)·exp(−(v/v_s)²)]·tanh(v/v_t).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrictionParams {
    /// Whether this friction acts on the plant (it is never in the controllers' model).
    pub enabled: bool,
    /// F_c: Coulomb friction force.
    pub coulomb_n: f64,
    /// F_s: static (break-away) friction force.
    pub static_n: f64,
    /// v_s: Stribeck velocity.
    pub stribeck_velocity_m_per_s: f64,
    /// v_t: velocity scale of the tanh that smooths sign(v).
    pub tanh_velocity_m_per_s: f64,
}

impl Default for FrictionParams {
    fn default() -> Self {
        Self {
            enabled: false,
            coulomb_n: 50.0,
            static_n: 75.0,
            stribeck_velocity_m_per_s: 0.01,
            tanh_velocity_m_per_s: 1e-3,
        }
    }
}

impl FrictionParams {
    /// F_d(v); zero when disabled.
    #[inline]
    pub fn force_n(&self, v: f64) -> f64 {
        if !self.enabled {
            return 0.0;
        }
        let r = v / self.stribeck_velocity_m_per_s;
        -(self.coulomb_n + (self.static_n - self.coulomb_n) * (-r * r).exp()) * (v / self.tanh_velocity_m_per_s).tanh()
    }
}

/// Deviations of the true plant from the controllers' nominal model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct UncertaintyParams {
    /// Relative deviation of the true B from the nominal: B_true = B·(1 + this).
    pub viscous_friction_deviation: f64,
    /// Relative deviation of the true β_e: β_true = β_e·(1 + this).
    pub bulk_modulus_deviation: f64,
    /// Unmodelled Coulomb + Stribeck friction (part of F_d in eq. 1).
    pub friction: FrictionParams,
    /// C_t,extra of the leakage error q_e1 = q_e2 = −C_t,extra·P_L + Q_bias (eq. 2).
    pub leakage_extra_m3_per_s_pa: f64,
    /// Q_bias of the leakage error.
    pub leakage_bias_m3_per_s: f64,
    /// Relative deviation of the true valve flow gain: k_t,true = k_t·(1 + this)
    /// (dimensionless, −0.9 ..= 1).
    pub flow_gain_deviation: f64,
    /// K_c: null leakage of the valve in m³/(s·Pa), 0 ..= 1e-9. Each of the four metering
    /// edges passes a laminar leak K_c·Δp at any spool position besides its orifice flow:
    /// Q_1 = k_t·u·χ_1 + K_c·(P_s − P_1) − K_c·(P_1 − P_r) and
    /// Q_2 = k_t·u·χ_2 + K_c·(P_2 − P_r) − K_c·(P_s − P_2), so that at null the load flow
    /// Q_L = (Q_1 + Q_2)/2 falls by K_c·P_L (K_c is the valve's flow-pressure coefficient).
    pub valve_leakage_m3_per_s_pa: f64,
    /// u_d: overlap of the spool lands as a dead band of the opening in V, 0 ..= 2: the
    /// orifices see sgn(x)·max(|x| − u_d, 0) for the spool position x (after the bias).
    pub valve_overlap_v: f64,
    /// u_0: null bias of the spool in V, −1 ..= 1: the spool sits at x_s + u_0.
    pub valve_null_bias_v: f64,
}

impl UncertaintyParams {
    /// Range checks.
    pub fn validate(&self, errors: &mut Vec<RangeError>) {
        check_range(errors, "viscous_friction_deviation", self.viscous_friction_deviation, -0.9, 10.0, "(fraction)");
        check_range(errors, "bulk_modulus_deviation", self.bulk_modulus_deviation, -0.9, 10.0, "(fraction)");
        check_range(errors, "leakage_extra_m3_per_s_pa", self.leakage_extra_m3_per_s_pa, 0.0, 1e-9, "m³/(s·Pa)");
        check_range(errors, "leakage_bias_m3_per_s", self.leakage_bias_m3_per_s, -1e-4, 1e-4, "m³/s");
        check_range(errors, "flow_gain_deviation", self.flow_gain_deviation, -0.9, 1.0, "(fraction)");
        check_range(errors, "valve_leakage_m3_per_s_pa", self.valve_leakage_m3_per_s_pa, 0.0, 1e-9, "m³/(s·Pa)");
        check_range(errors, "valve_overlap_v", self.valve_overlap_v, 0.0, 2.0, "V");
        check_range(errors, "valve_null_bias_v", self.valve_null_bias_v, -1.0, 1.0, "V");
        let f = &self.friction;
        check_range(errors, "friction.coulomb_n", f.coulomb_n, 0.0, 1e5, "N");
        check_range(errors, "friction.static_n", f.static_n, 0.0, 1e5, "N");
        check_range(errors, "friction.stribeck_velocity_m_per_s", f.stribeck_velocity_m_per_s, 1e-6, 10.0, "m/s");
        check_range(errors, "friction.tanh_velocity_m_per_s", f.tanh_velocity_m_per_s, 1e-6, 1.0, "m/s");
    }

    /// Whether the valve is eq. (5)'s ideal one (no null leakage, overlap or bias; the
    /// flow gain may deviate).
    pub fn valve_ideal(&self) -> bool {
        self.valve_leakage_m3_per_s_pa == 0.0 && self.valve_overlap_v == 0.0 && self.valve_null_bias_v == 0.0
    }

    /// The true cylinder parameters given the nominal ones.
    pub fn true_cylinder(&self, nominal: &CylinderParams) -> CylinderParams {
        CylinderParams {
            viscous_friction_n_s_per_m: nominal.viscous_friction_n_s_per_m * (1.0 + self.viscous_friction_deviation),
            bulk_modulus_pa: nominal.bulk_modulus_pa * (1.0 + self.bulk_modulus_deviation),
            flow_gain_m3_per_s_v_sqrt_pa: nominal.flow_gain_m3_per_s_v_sqrt_pa * (1.0 + self.flow_gain_deviation),
            ..*nominal
        }
    }
}

/// Sensor model: `ideal` gives the true state; otherwise position is quantised, pressures
/// get seeded Gaussian noise and are quantised by an ADC, and no velocity is measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorParams {
    /// True position, velocity and pressures, no quantisation or noise.
    pub ideal: bool,
    /// Resolution of the position encoder (rounding to nearest).
    pub position_resolution_m: f64,
    /// Standard deviation of the Gaussian noise added to each pressure.
    pub pressure_noise_std_pa: f64,
    /// Resolution of the pressure ADC in bits.
    pub pressure_bits: u32,
    /// Full scale of the pressure ADC (0 ..= this).
    pub pressure_range_pa: f64,
    /// Seed of the noise generator (same seed ⇒ same noise).
    pub seed: u64,
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            ideal: true,
            position_resolution_m: 1e-7,
            pressure_noise_std_pa: 2e3,
            pressure_bits: 16,
            pressure_range_pa: 20e6,
            seed: 1,
        }
    }
}

impl SensorParams {
    /// Whether the sensor set measures the velocity (only the ideal one does), i.e. whether
    /// its samples carry `VELOCITY_VALID`.
    pub fn measures_velocity(&self) -> bool {
        self.ideal
    }

    /// Range checks.
    pub fn validate(&self, errors: &mut Vec<RangeError>) {
        check_range(errors, "position_resolution_m", self.position_resolution_m, 1e-12, 1e-3, "m");
        check_range(errors, "pressure_noise_std_pa", self.pressure_noise_std_pa, 0.0, 1e6, "Pa");
        check_range(errors, "pressure_range_pa", self.pressure_range_pa, 1e5, 1e9, "Pa");
        if !(2..=32).contains(&self.pressure_bits) {
            errors.push(RangeError {
                key: "pressure_bits".into(),
                message: format!("{} is out of range: allowed 2 ..= 32", self.pressure_bits),
            });
        }
    }
}

/// Sub-steps of the [t_k, t_k+τ) and [t_k+τ, t_(k+1)) segments of a tick: `substeps` per
/// period, split in proportion (at least one each when τ_io > 0).
pub fn segment_steps(substeps: u32, period_s: f64, io_delay_s: f64) -> (u32, u32) {
    if io_delay_s <= 0.0 {
        return (0, substeps.max(1));
    }
    let n1 = ((substeps as f64 * io_delay_s / period_s).ceil() as u32).max(1);
    let n2 = ((substeps as f64 * (period_s - io_delay_s) / period_s).ceil() as u32).max(1);
    (n1, n2)
}
