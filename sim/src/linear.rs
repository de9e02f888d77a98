//! Gain check: Theorem 1's conditions and the stability of the sampled-data loop.
//!
//! The sampled loop is linearised at mid-stroke (x = 0, ẋ = 0, P_1 = P_2 = P_s/2, u = 0,
//! x_d ≡ 0) by central differences of the *actual* discrete map of one tick — the same
//! [`Plant::tick`] (zero-order hold, τ_io split, RK4 sub-steps), velocity estimator and
//! control law that run in the services — so the analysis cannot drift from the code.
//! The state of the loop is [x, ẋ, P_L, u_(k−1), x_(k−1) of the estimator, v_f,
//! controller integral]. Left out, and said so:
//! * the mean chamber pressure: at u = 0 the volume-weighted sum of P_1 and P_2 is
//!   conserved and the valve has no first-order effect on it — an exact eigenvalue 1
//!   that no controller sees or moves. It is held at P_s/2 (P_1,2 = P_s/2 ± P_L/2);
//! * β·sign(z_2): a relay has no linearisation at z_2 = 0 (it adds a small limit cycle,
//!   not an exponential mode);
//! * sensor quantisation and noise: the measurement is the true state.

use hil_controller::{Controller, ControllerKind, ControllerParams, Measurement, Reference, VelocityEstimator};
use hil_model::CylinderParams;
use hil_plant::{Plant, PlantParams, SensorParams, UncertaintyParams};
use nalgebra::{DMatrix, Matrix3, SymmetricEigen};
use serde::Serialize;

/// Everything the loop's linearisation depends on.
#[derive(Debug, Clone, Copy)]
pub struct LoopSpec {
    /// Nominal model (controller).
    pub model: CylinderParams,
    /// Plant parameters.
    pub plant: PlantParams,
    /// True plant deviations.
    pub uncertainty: UncertaintyParams,
    /// Sensors (only `ideal` matters: whether a velocity is measured).
    pub sensor: SensorParams,
    /// Controller.
    pub controller: ControllerParams,
    /// T.
    pub period_s: f64,
    /// τ_io.
    pub io_delay_s: f64,
}

const N: usize = 7;

fn mean_pressure(spec: &LoopSpec) -> f64 {
    0.5 * (spec.model.supply_pressure_pa + spec.model.return_pressure_pa)
}

/// One tick of the closed loop from state `s` (reference ≡ 0, ideal measurement).
fn step(spec: &LoopSpec, controller_params: &ControllerParams, s: &[f64; N]) -> [f64; N] {
    let pm = mean_pressure(spec);
    let (p1, p2) = (pm + 0.5 * s[2], pm - 0.5 * s[2]);
    let mut plant = Plant::new(&spec.model, &spec.plant, &spec.uncertainty);
    plant.set_state([s[0], s[1], p1, p2]);
    let mut est = VelocityEstimator::new(spec.period_s, controller_params.velocity.filter_cutoff_hz);
    est.set_state([s[4], s[5]]);
    let mut ctrl = Controller::new(controller_params, &spec.model, spec.period_s);
    ctrl.set_memory([s[6], 0.0]);
    let v_est = est.update(s[0]);
    let v = if controller_params.velocity.use_sensor && spec.sensor.ideal { s[1] } else { v_est };
    let m = Measurement { position_m: s[0], velocity_m_per_s: v, p1_pa: p1, p2_pa: p2 };
    let u = ctrl.update(&m, &Reference::default()).valve_voltage_v;
    plant.tick(s[3], u, spec.period_s, spec.io_delay_s);
    let x = plant.state();
    let e = est.state();
    [x[0], x[1], x[2] - x[3], u, e[0], e[1], ctrl.memory()[0]]
}

/// Jacobian of one tick at mid-stroke for the given controller parameters. FLC has no
/// integral, so that state is left out for it (it would be a constant: eigenvalue 1).
pub fn jacobian(spec: &LoopSpec, controller_params: &ControllerParams) -> DMatrix<f64> {
    let mut params = *controller_params;
    params.circ.beta = 0.0; // the relay term is not linearisable (see the module docs)
    let states: Vec<usize> = match params.kind {
        ControllerKind::Flc => (0..N - 1).collect(),
        _ => (0..N).collect(),
    };
    let scale = [1e-4, 1e-3, 1e-3 * spec.model.supply_pressure_pa, 1e-2, 1e-4, 1e-3, 1e-6];
    let mut j = DMatrix::zeros(states.len(), states.len());
    for (c, &sc) in states.iter().enumerate() {
        let h = 1e-4 * scale[sc];
        let (mut a, mut b) = ([0.0; N], [0.0; N]);
        a[sc] += h;
        b[sc] -= h;
        let (fa, fb) = (step(spec, &params, &a), step(spec, &params, &b));
        for (r, &sr) in states.iter().enumerate() {
            j[(r, c)] = (fa[sr] - fb[sr]) / (2.0 * h);
        }
    }
    j
}

/// Largest eigenvalue modulus of a square matrix.
pub fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    m.complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, f64::max)
}

/// Eigenvalues of Λ (eq. 29), ascending.
pub fn lambda_eigenvalues(k1: f64, k2: f64, k3: f64) -> [f64; 3] {
    let l = Matrix3::new(k1, -0.5, 0.0, -0.5, k2, -0.5, 0.0, -0.5, k3);
    let mut e: Vec<f64> = SymmetricEigen::new(l).eigenvalues.iter().copied().collect();
    e.sort_by(f64::total_cmp);
    [e[0], e[1], e[2]]
}

/// The right-hand side of eq. (26): δ_1 + (δ_3 + (k_2 + k_3)·δ_2)/(k_2·k_3).
pub fn beta_bound(k2: f64, k3: f64, delta: [f64; 3]) -> f64 {
    delta[0] + (delta[2] + (k2 + k3) * delta[1]) / (k2 * k3)
}

/// The controller parameters with every feedback gain multiplied by `s`.
pub fn scaled(p: &ControllerParams, s: f64) -> ControllerParams {
    let mut q = *p;
    match p.kind {
        ControllerKind::Circ | ControllerKind::Flc | ControllerKind::Rfc => {
            q.circ.k1 *= s;
            q.circ.k2 *= s;
            q.circ.k3 *= s;
            q.circ.kr *= s;
            q.circ.beta *= s;
        }
        ControllerKind::Pi | ControllerKind::Vfpi => {
            q.pi.kp_v_per_m *= s;
            q.pi.ki_v_per_m_s *= s;
        }
    }
    q
}

/// Result of the gain check.
#[derive(Debug, Clone, Serialize)]
pub struct GainCheck {
    /// Controller checked.
    pub controller: String,
    /// Eigenvalues of Λ (backstepping family only).
    pub lambda_eigenvalues: Option<[f64; 3]>,
    /// Whether Λ is positive definite (Theorem 1).
    pub lambda_positive_definite: Option<bool>,
    /// β and the bound of eq. (26), when δ_1…δ_3 were given.
    pub beta: Option<f64>,
    /// Required β of eq. (26).
    pub beta_required: Option<f64>,
    /// Spectral radius of the linearised sampled loop (< 1: stable).
    pub spectral_radius: f64,
    /// The largest s such that every gain scale in [1, s] keeps the loop stable
    /// (only when stable at s = 1), searched up to 100.
    pub max_gain_scale: Option<f64>,
    /// The smallest s such that every scale in [s, 1] keeps the loop stable.
    pub min_gain_scale: Option<f64>,
}

impl GainCheck {
    /// Whether the sampled loop is predicted stable.
    pub fn stable(&self) -> bool {
        self.spectral_radius < 1.0
    }
}

/// Runs the whole check for `spec`; `delta` are δ_1…δ_3 of Assumption 2 if known.
pub fn check(spec: &LoopSpec, delta: Option<[f64; 3]>) -> GainCheck {
    let p = spec.controller;
    let family = matches!(p.kind, ControllerKind::Circ | ControllerKind::Flc | ControllerKind::Rfc);
    let rho = |s: f64| spectral_radius(&jacobian(spec, &scaled(&p, s)));
    let rho1 = rho(1.0);
    let (mut max_scale, mut min_scale) = (None, None);
    if rho1 < 1.0 {
        max_scale = Some(boundary(&rho, 1.0, 100.0));
        min_scale = Some(boundary(&rho, 1.0, 1e-3));
    }
    let lambda = family.then(|| lambda_eigenvalues(p.circ.k1, p.circ.k2, p.circ.k3));
    GainCheck {
        controller: p.kind.label().into(),
        lambda_eigenvalues: lambda,
        lambda_positive_definite: lambda.map(|e| e[0] > 0.0),
        beta: (family && delta.is_some()).then_some(p.circ.beta),
        beta_required: delta.filter(|_| family).map(|d| beta_bound(p.circ.k2, p.circ.k3, d)),
        spectral_radius: rho1,
        max_gain_scale: max_scale,
        min_gain_scale: min_scale,
    }
}

/// From the stable scale `from`, walks geometrically towards `to` and returns the last
/// stable scale before the first unstable one (refined by bisection), or `to` if none.
fn boundary(rho: &dyn Fn(f64) -> f64, from: f64, to: f64) -> f64 {
    let steps = 60;
    let ratio = (to / from).powf(1.0 / steps as f64);
    let mut stable = from;
    for i in 1..=steps {
        let s = from * ratio.powi(i);
        if rho(s) >= 1.0 {
            let mut unstable = s;
            for _ in 0..30 {
                let mid = (stable * unstable).sqrt();
                if rho(mid) < 1.0 {
                    stable = mid;
                } else {
                    unstable = mid;
                }
            }
            return stable;
        }
        stable = s;
    }
    to
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(kind: ControllerKind, io_delay_s: f64) -> LoopSpec {
        LoopSpec {
            model: CylinderParams::default(),
            plant: PlantParams::default(),
            uncertainty: UncertaintyParams::default(),
            sensor: SensorParams::default(),
            controller: ControllerParams { kind, ..Default::default() },
            period_s: 500e-6,
            io_delay_s,
        }
    }

    #[test]
    fn lambda_eigenvalues_have_the_known_closed_form() {
        // tridiagonal Toeplitz: λ_j = 1 − cos(jπ/4)
        let e = lambda_eigenvalues(1.0, 1.0, 1.0);
        let h = 0.5f64.sqrt();
        for (a, b) in e.iter().zip([1.0 - h, 1.0, 1.0 + h]) {
            assert!((a - b).abs() < 1e-12, "{e:?}");
        }
        // and a gain set that is not positive definite
        assert!(lambda_eigenvalues(0.2, 0.2, 0.2)[0] < 0.0);
        assert!((beta_bound(600.0, 100.0, [1.0, 2.0, 3.0]) - (1.0 + (3.0 + 700.0 * 2.0) / 60000.0)).abs() < 1e-15);
    }

    /// With zero gains the loop is the open plant under a ZOH: its modes must be
    /// exp(λ·T) of the analytic continuous linearisation at mid-stroke.
    #[test]
    fn zero_gain_loop_is_the_zoh_discretised_plant() {
        let mut s = spec(ControllerKind::Pi, 0.0);
        s.controller.pi.kp_v_per_m = 0.0;
        s.controller.pi.ki_v_per_m_s = 0.0;
        let j = jacobian(&s, &s.controller);
        let c = CylinderParams::default();
        let (a, m, b, ct, be, v0) =
            (c.area_m2, c.mass_kg, c.viscous_friction_n_s_per_m, c.leakage_m3_per_s_pa, c.bulk_modulus_pa, c.v01_m3);
        // [x, ẋ, P_L] with V_1 = V_2 = V_0 at mid-stroke
        #[rustfmt::skip]
        let cont = Matrix3::new(
            0.0, 1.0, 0.0,
            0.0, -b / m, a / m,
            0.0, -2.0 * be * a / v0, -2.0 * be * ct / v0,
        );
        let expected: Vec<_> = cont.complex_eigenvalues().iter().map(|l| (l * 500e-6).exp()).collect();
        let got = j.complex_eigenvalues();
        for e in &expected {
            let nearest = got.iter().map(|g| (g - e).norm()).fold(f64::INFINITY, f64::min);
            assert!(nearest < 1e-6, "mode {e} not found in {got:?}");
        }
        // the hydraulic resonance is in there: |λ| < 1 (damped by B), arg ≈ ω_h·T
        let wh = (2.0 * be * a * a / (v0 * m)).sqrt();
        assert!(expected.iter().any(|e| (e.arg().abs() - wh * 500e-6).abs() < 0.01 * wh * 500e-6));
    }

    #[test]
    fn paper_gains_are_stable_with_small_delay_and_not_with_a_full_period() {
        let stable = check(&spec(ControllerKind::Circ, 100e-6), None);
        assert!(stable.stable(), "{stable:?}");
        assert!(stable.max_gain_scale.unwrap() > 1.0);
        let late = check(&spec(ControllerKind::Circ, 499e-6), None);
        println!(
            "CIRC ρ at τ=100 µs {:.5}, at 499 µs {:.5}; scale {:?}..{:?}",
            stable.spectral_radius, late.spectral_radius, stable.min_gain_scale, stable.max_gain_scale
        );
        assert!(!late.stable(), "{late:?}");
    }
}
