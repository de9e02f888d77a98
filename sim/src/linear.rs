//! Gain check: Theorem 1's conditions and the stability of the sampled-data loop.
//!
//! The sampled loop is linearised at mid-stroke (x = 0, ẋ = 0, P_1 = P_2 = (P_s + P_r)/2,
//! u = 0, x_d ≡ 0) in closed form. The discrete map of one tick is the one the services
//! run: the controller samples at t_k, u_(k−1) is held over [t_k, t_k + τ_io) and u_k over
//! the rest of the period, each segment integrated by the RK4 of
//! [`Plant::tick`](hil_plant::Plant::tick) with the same sub-step counts
//! ([`segment_steps`]). RK4 applied to a linear ODE ṗ = A·p + B·u is exactly
//! p ← P(hA)·p + h·Q(hA)·B·u per sub-step, with
//! P(M) = I + M + M²/2 + M³/6 + M⁴/24 and Q(M) = I + M/2 + M²/6 + M³/24,
//! so the Jacobian is exact, not a difference quotient: its only error is floating-point
//! rounding. (A difference quotient fails here: a step small enough for the controller
//! integral moves the pressures by less than one ulp of 5 MPa, which cuts the integral out
//! of the loop and leaves a spurious mode at |z| ≈ 1.)
//!
//! Accuracy: a test checks the Jacobian entry by entry against a Richardson-extrapolated
//! central difference of the real `Plant::tick`, `VelocityEstimator::update` and
//! `Controller::update`; they agree to ≤ 5·10⁻¹⁰ of each column (states in their natural
//! units), which is the difference's own error, so the analysis cannot drift from the
//! code. The eigenvalues are computed after an exact power-of-2 balancing ([`balanced`])
//! and agree with those of the differentiated code to ~10⁻¹¹.
//!
//! The loop's state is [x, ẋ, P_L], the spool's [x_s, ẋ_s] if the valve has dynamics
//! (`plant.valve.natural_frequency_hz` > 0; then the valve's flow acts through x_s and
//! RK4 runs on all five plant states, as in `Plant::advance`), plus, where they act on the
//! loop, u_(k−1) (only if
//! τ_io > 0), the estimator's x_(k−1) and v_f (only if the law reads an estimated
//! velocity) and the controller's integral (CIRC, RFC-I, PI, VFPI). Removed by a
//! transformation, not by a tolerance:
//! * the mean chamber pressure: at u = 0, the direction δP_1 = δP_2 is in the kernel of
//!   the linearised eqs (2), (5) (the valve's two orifices have equal gains at
//!   (P_s + P_r)/2 and leakage depends on P_L only) and no law reads it, so it is an exact
//!   eigenvalue 1 that nothing controls or observes. The map is taken on the quotient by that direction: the state
//!   carries P_L = P_1 − P_2;
//! * z_2(0) of eq. (18), taken at the first tick: a constant of the run (its row would be
//!   the unit row, an exact eigenvalue 1). It is held at its operating value 0, i.e. the map
//!   is restricted to the invariant subspace z_2(0) = 0;
//! * states with no effect on u (u_(k−1) at τ_io = 0, the estimator when the velocity is
//!   measured or not used): they only add eigenvalues 0 and a.
//!
//! Left out, and said so:
//! * β·sign(z_2): a relay has no linearisation at z_2 = 0 (it adds a small limit cycle,
//!   not an exponential mode);
//! * Q_bias of the leakage error: a constant flow; it moves the operating point (the
//!   integral cancels it) and only changes the modes at second order;
//! * the valve's overlap (a dead band: zero slope exactly at null, which would cut the
//!   valve out of the loop, while any motion works outside it) and null bias (a constant
//!   offset of the opening, like Q_bias); the flow-gain deviation and the null leakage K_c
//!   are in (K_c acts on P_L like C_t and damps the mean pressure, which stays decoupled);
//! * sensor quantisation and noise: the measurement is the true state.

use std::f64::consts::PI;

use hil_controller::{ControllerKind, ControllerParams};
use hil_model::CylinderParams;
use hil_plant::{segment_steps, PlantParams, SensorParams, UncertaintyParams};
use nalgebra::{Complex, DMatrix, DVector, Matrix3, SMatrix, SVector, SymmetricEigen, Vector3};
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

/// A state of the linearised loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopState {
    /// x: piston position.
    Position,
    /// ẋ: piston velocity.
    Velocity,
    /// P_L = P_1 − P_2.
    LoadPressure,
    /// x_s: the spool position (V), with spool dynamics only.
    SpoolPosition,
    /// ẋ_s: the spool velocity (V/s), with spool dynamics only.
    SpoolVelocity,
    /// u_(k−1), held over [t_k, t_k + τ_io).
    PreviousCommand,
    /// x_(k−1) of the velocity estimator.
    EstimatorPosition,
    /// v_f: the estimator's filtered velocity.
    FilteredVelocity,
    /// The controller's integral (eq. 18 for CIRC/RFC-I, ∫z_1 for PI/VFPI).
    Integral,
}

impl LoopState {
    /// Short name for reports.
    pub fn label(self) -> &'static str {
        match self {
            LoopState::Position => "x",
            LoopState::Velocity => "ẋ",
            LoopState::LoadPressure => "P_L",
            LoopState::SpoolPosition => "x_s",
            LoopState::SpoolVelocity => "ẋ_s",
            LoopState::PreviousCommand => "u(k−1)",
            LoopState::EstimatorPosition => "x(k−1)",
            LoopState::FilteredVelocity => "v_f",
            LoopState::Integral => "integral",
        }
    }
}

/// Whether the law reads the velocity estimate (not the sensor's velocity).
fn velocity_estimated(spec: &LoopSpec, p: &ControllerParams) -> bool {
    let reads_velocity = !matches!(p.kind, ControllerKind::Pi | ControllerKind::Vfpi);
    reads_velocity && !measured_velocity(spec, p)
}

/// The controller's own rule for its velocity source, applied to the sensor set's flag.
fn measured_velocity(spec: &LoopSpec, p: &ControllerParams) -> bool {
    let status = if spec.sensor.measures_velocity() { hil_interfaces::sensor_status::VELOCITY_VALID } else { 0 };
    hil_controller::use_measured_velocity(p.velocity.use_sensor, status)
}

/// Whether the law keeps an integral state (FLC and the paper's RFC do not).
fn has_integral(kind: ControllerKind) -> bool {
    !matches!(kind, ControllerKind::Flc | ControllerKind::Rfc)
}

/// The states of the loop for controller parameters `p`, in the Jacobian's order.
pub fn loop_states(spec: &LoopSpec, p: &ControllerParams) -> Vec<LoopState> {
    let mut s = vec![LoopState::Position, LoopState::Velocity, LoopState::LoadPressure];
    if spec.plant.valve.enabled() {
        s.extend([LoopState::SpoolPosition, LoopState::SpoolVelocity]);
    }
    if spec.io_delay_s > 0.0 {
        s.push(LoopState::PreviousCommand);
    }
    if velocity_estimated(spec, p) {
        s.extend([LoopState::EstimatorPosition, LoopState::FilteredVelocity]);
    }
    if has_integral(p.kind) {
        s.push(LoopState::Integral);
    }
    s
}

/// Continuous linearisation ṗ = A·p + B·u of eqs (1), (2), (5) in p = [x, ẋ, P_L] for the
/// true plant at mid-stroke: V_i = V_0i, both orifices at √((P_s − P_r)/2) with the true
/// flow gain, leakage C_t + C_t,extra plus the valve's null leakage K_c (its four edges'
/// laminar leaks lower the load flow by K_c·P_L), and the slope −F_s/v_t of the
/// unmodelled friction at ẋ = 0 if enabled.
fn plant_ab(spec: &LoopSpec) -> (Matrix3<f64>, Vector3<f64>) {
    let c = spec.uncertainty.true_cylinder(&spec.model);
    let f = &spec.uncertainty.friction;
    let friction_slope = if f.enabled { -f.static_n / f.tanh_velocity_m_per_s } else { 0.0 };
    let cv = 1.0 / c.v01_m3 + 1.0 / c.v02_m3;
    let kq = c.flow_gain_m3_per_s_v_sqrt_pa * (0.5 * (c.supply_pressure_pa - c.return_pressure_pa)).sqrt();
    let mut ct = c.leakage_m3_per_s_pa + spec.uncertainty.leakage_extra_m3_per_s_pa;
    if spec.uncertainty.valve_leakage_m3_per_s_pa != 0.0 {
        ct += spec.uncertainty.valve_leakage_m3_per_s_pa;
    }
    let be = c.bulk_modulus_pa;
    #[rustfmt::skip]
    let a = Matrix3::new(
        0.0, 1.0, 0.0,
        0.0, (friction_slope - c.viscous_friction_n_s_per_m) / c.mass_kg, c.area_m2 / c.mass_kg,
        0.0, -be * c.area_m2 * cv, -be * ct * cv,
    );
    (a, Vector3::new(0.0, 0.0, be * kq * cv))
}

/// With spool dynamics: p = [x, ẋ, P_L, x_s, ẋ_s], the valve term of the P_L row acting
/// through x_s, and ẍ_s = ω_n²·(u − x_s) − 2ζ·ω_n·ẋ_s.
fn plant_ab_spool(spec: &LoopSpec) -> (SMatrix<f64, 5, 5>, SVector<f64, 5>) {
    let (a3, b3) = plant_ab(spec);
    let v = &spec.plant.valve;
    let w = v.omega_rad_per_s();
    let mut a = SMatrix::<f64, 5, 5>::zeros();
    a.fixed_view_mut::<3, 3>(0, 0).copy_from(&a3);
    a[(2, 3)] = b3[2];
    a[(3, 4)] = 1.0;
    a[(4, 3)] = -w * w;
    a[(4, 4)] = -2.0 * v.damping * w;
    let mut b = SVector::<f64, 5>::zeros();
    b[4] = w * w;
    (a, b)
}

/// (Φ, Γ) of `steps` RK4 steps over `duration_s` of ṗ = A·p + B·u with u held: the exact
/// map p ← Φ·p + Γ·u of `Plant::advance` on the linear ODE (none if `steps` = 0).
fn rk4_segment<const N: usize>(
    a: &SMatrix<f64, N, N>,
    b: &SVector<f64, N>,
    duration_s: f64,
    steps: u32,
) -> (SMatrix<f64, N, N>, SVector<f64, N>) {
    let (mut phi, mut gamma) = (SMatrix::<f64, N, N>::identity(), SVector::<f64, N>::zeros());
    if steps == 0 || duration_s <= 0.0 {
        return (phi, gamma);
    }
    let h = duration_s / steps as f64;
    let m = a * h;
    let (m2, id) = (m * m, SMatrix::<f64, N, N>::identity());
    let m3 = m2 * m;
    let p = id + m + m2 / 2.0 + m3 / 6.0 + m3 * m / 24.0;
    let q = (id + m / 2.0 + m2 / 6.0 + m3 / 24.0) * b * h;
    for _ in 0..steps {
        gamma = p * gamma + q;
        phi = p * phi;
    }
    (phi, gamma)
}

/// The plant's map over one tick, p_(k+1) = Φ·p_k + Γ_prev·u_(k−1) + Γ·u_k, for the plant
/// states ([x, ẋ, P_L], plus [x_s, ẋ_s] with spool dynamics).
fn plant_tick(spec: &LoopSpec) -> (DMatrix<f64>, DVector<f64>, DVector<f64>) {
    let (n1, n2) = segment_steps(spec.plant.substeps, spec.period_s, spec.io_delay_s);
    fn maps<const N: usize>(
        a: &SMatrix<f64, N, N>,
        b: &SVector<f64, N>,
        spec: &LoopSpec,
        n1: u32,
        n2: u32,
    ) -> (DMatrix<f64>, DVector<f64>, DVector<f64>) {
        let (phi1, gamma1) = rk4_segment(a, b, spec.io_delay_s, n1);
        let (phi2, gamma2) = rk4_segment(a, b, spec.period_s - spec.io_delay_s, n2);
        let (phi, gamma_prev) = (phi2 * phi1, phi2 * gamma1);
        (
            DMatrix::from_column_slice(N, N, phi.as_slice()),
            DVector::from_column_slice(gamma_prev.as_slice()),
            DVector::from_column_slice(gamma2.as_slice()),
        )
    }
    if spec.plant.valve.enabled() {
        let (a, b) = plant_ab_spool(spec);
        maps(&a, &b, spec, n1, n2)
    } else {
        let (a, b) = plant_ab(spec);
        maps(&a, &b, spec, n1, n2)
    }
}

/// The law at the operating point as u_k = c_x·x + c_v·v + c_P·P_L + c_I·I with the
/// integral update I ← I + d_x·x + d_v·v (v: the velocity the law reads). β = 0 (see the
/// module docs); x_d ≡ 0, so the feed-forward terms vanish.
struct LinearLaw {
    c: [f64; 4],
    d: [f64; 2],
}

fn linear_law(spec: &LoopSpec, p: &ControllerParams) -> LinearLaw {
    let t = spec.period_s;
    let n = &spec.model;
    match p.kind {
        ControllerKind::Pi | ControllerKind::Vfpi => {
            // u = −(k_p·z_1 + k_i·I), I ← I + T·z_1 (eq. 30 with ẋ_d = 0)
            LinearLaw { c: [-p.pi.kp_v_per_m, 0.0, 0.0, -p.pi.ki_v_per_m_s], d: [t, 0.0] }
        }
        kind => {
            let g = p.circ;
            let (k1, k2, k3, kr) = (g.k1, g.k2, g.k3, g.kr);
            let b = n.b();
            let mid = 0.5 * (n.supply_pressure_pa + n.return_pressure_pa);
            // g_1 at mid-stroke; both χ branches of eq. (7) agree there, and N = 0 at the
            // operating point, so ∂(N/g_1) = ∂N/g_1 (the law's g_1 and RFC's fixed one).
            let g1 = n.g1(true, 0.0, mid, mid);
            let x3_per_pl = n.area_m2 / n.mass_kg;
            // eq. (10): z_2 = v + k_1·x; eq. (12): α_2 = (b − k_1 − k_2)·v − k_1·k_2·x;
            // z_3 = x_3 − α_2. Coefficients on [x, v, P_L].
            let bk = b - k1 - k2;
            let z2 = [k1, 1.0, 0.0];
            let z3 = [k1 * k2, -bk, x3_per_pl];
            // u_a numerator (eqs 6, 15, 16): g_2 + g_3 + α̇_2c, linear in v and x_3.
            let cv = 1.0 / n.v01_m3 + 1.0 / n.v02_m3;
            let g2_per_v = n.bulk_modulus_pa * n.area_m2 * n.area_m2 * cv / n.mass_kg;
            let g3_per_x3 = n.bulk_modulus_pa * n.leakage_m3_per_s_pa * cv;
            let comp = match kind {
                ControllerKind::Rfc | ControllerKind::RfcIntegral => [0.0; 3],
                _ => [0.0, g2_per_v - k1 * k2 - bk * b, (g3_per_x3 + bk) * x3_per_pl],
            };
            // robust term of eq. (18): k_r·(z_2 − z_2(0)) + I, z_2(0) = 0 (RFC: no I)
            let (robust, i_coef) = match kind {
                ControllerKind::Flc => ([0.0; 3], 0.0),
                ControllerKind::Rfc => ([kr * z2[0], kr * z2[1], 0.0], 0.0),
                _ => ([kr * z2[0], kr * z2[1], 0.0], 1.0),
            };
            let c = |j: usize| (comp[j] - k3 * z3[j] - robust[j]) / g1;
            LinearLaw { c: [c(0), c(1), c(2), -i_coef / g1], d: [t * kr * k2 * z2[0], t * kr * k2 * z2[1]] }
        }
    }
}

/// Exact Jacobian of one tick at mid-stroke for the given controller parameters, in the
/// order of [`loop_states`] (see the module docs for what it contains and its accuracy).
pub fn jacobian(spec: &LoopSpec, controller_params: &ControllerParams) -> DMatrix<f64> {
    let states = loop_states(spec, controller_params);
    let n = states.len();
    let at = |s: LoopState| states.iter().position(|&x| x == s);
    let (phi, gamma_prev, gamma2) = plant_tick(spec);
    let np = phi.nrows();
    let law = linear_law(spec, controller_params);

    // the velocity the law reads, as a row over the state
    let mut v_row = DVector::zeros(n);
    match (at(LoopState::EstimatorPosition), at(LoopState::FilteredVelocity)) {
        (Some(ixp), Some(ivf)) => {
            // v_est = a·v_f + (1 − a)·(x_k − x_(k−1))/T (VelocityEstimator)
            let pole = (-2.0 * PI * controller_params.velocity.filter_cutoff_hz * spec.period_s).exp();
            let g = (1.0 - pole) / spec.period_s;
            v_row[0] = g;
            v_row[ixp] = -g;
            v_row[ivf] = pole;
        }
        _ => v_row[1] = 1.0,
    }
    let mut u_row = v_row.clone() * law.c[1];
    u_row[0] += law.c[0];
    u_row[2] += law.c[2];
    if let Some(i) = at(LoopState::Integral) {
        u_row[i] += law.c[3];
    }

    let mut j = DMatrix::zeros(n, n);
    // plant: p_(k+1) = Φ_2·(Φ_1·p_k + Γ_1·u_(k−1)) + Γ_2·u_k
    for r in 0..np {
        for c in 0..np {
            j[(r, c)] = phi[(r, c)];
        }
        if let Some(iu) = at(LoopState::PreviousCommand) {
            j[(r, iu)] += gamma_prev[r];
        }
        for c in 0..n {
            j[(r, c)] += gamma2[r] * u_row[c];
        }
    }
    if let Some(iu) = at(LoopState::PreviousCommand) {
        j.row_mut(iu).copy_from(&u_row.transpose());
    }
    if let (Some(ixp), Some(ivf)) = (at(LoopState::EstimatorPosition), at(LoopState::FilteredVelocity)) {
        j[(ixp, 0)] = 1.0;
        j.row_mut(ivf).copy_from(&v_row.transpose());
    }
    if let Some(i) = at(LoopState::Integral) {
        let mut row = v_row * law.d[1];
        row[0] += law.d[0];
        row[i] += 1.0;
        j.row_mut(i).copy_from(&row.transpose());
    }
    j
}

/// Largest eigenvalue modulus of a square matrix.
pub fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    balanced(m).complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, f64::max)
}

/// D⁻¹·M·D with D diagonal in powers of 2 (exact) such that each state's row and column
/// have comparable norms (Parlett–Reinsch balancing, as LAPACK's gebal). The loop's
/// entries span ~10¹³ (Pa against m and V); without it the eigenvalues lose ~10⁻⁵.
pub fn balanced(m: &DMatrix<f64>) -> DMatrix<f64> {
    let mut a = m.clone();
    let n = a.nrows();
    loop {
        let mut converged = true;
        for i in 0..n {
            let off = |v: f64, j: usize| if j == i { 0.0 } else { v.abs() };
            let mut c: f64 = a.column(i).iter().enumerate().map(|(j, v)| off(*v, j)).sum();
            let mut r: f64 = a.row(i).iter().enumerate().map(|(j, v)| off(*v, j)).sum();
            if c == 0.0 || r == 0.0 {
                continue;
            }
            let total = c + r;
            let mut f = 1.0;
            while c < r / 2.0 {
                c *= 2.0;
                r /= 2.0;
                f *= 2.0;
            }
            while c >= r * 2.0 {
                c /= 2.0;
                r *= 2.0;
                f /= 2.0;
            }
            if c + r < 0.95 * total {
                converged = false;
                a.column_mut(i).scale_mut(f);
                a.row_mut(i).scale_mut(1.0 / f);
            }
        }
        if converged {
            return a;
        }
    }
}

/// Below this |z| a mode is reported as z = 0 (a deadbeat state such as x_(k−1) ← x_k,
/// whose computed eigenvalue is rounding, ~10⁻¹⁶); it does not enter ρ or the verdict.
const DEADBEAT: f64 = 1e-12;

/// A state's share of a mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Participation {
    /// The state.
    pub state: LoopState,
    /// Its participation factor |w_i·v_i| / Σ_j |w_j·v_j| (w, v: left and right
    /// eigenvectors), independent of the states' units.
    pub share: f64,
}

/// One eigenvalue of the sampled loop (a complex pair is listed once, Im z ≥ 0).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Mode {
    /// Re z.
    pub z_re: f64,
    /// Im z.
    pub z_im: f64,
    /// |z| (< 1: decays).
    pub magnitude: f64,
    /// Re of the equivalent continuous pole s = ln(z)/T in 1/s (None for z = 0). A negative
    /// real z alternates sign every tick: Im s = π/T.
    pub s_re_per_s: Option<f64>,
    /// Im of s = ln(z)/T in rad/s.
    pub s_im_rad_per_s: Option<f64>,
    /// Natural frequency |s|/(2π).
    pub frequency_hz: Option<f64>,
    /// Damping ratio −Re(s)/|s| (1 for a real positive z, negative if growing).
    pub damping_ratio: Option<f64>,
    /// States with a share ≥ 10 %, largest first.
    pub dominant_states: Vec<Participation>,
}

/// The null vector of a complex square matrix (its right singular vector of the smallest
/// singular value).
fn null_vector(m: DMatrix<Complex<f64>>) -> DVector<Complex<f64>> {
    let svd = m.svd(false, true);
    let v_t = svd.v_t.expect("requested");
    let imin = svd.singular_values.argmin().0;
    v_t.row(imin).adjoint()
}

/// The eigenvalues of `m`, largest |z| first, with their participation factors.
pub fn modes(m: &DMatrix<f64>, states: &[LoopState], period_s: f64) -> Vec<Mode> {
    let n = m.nrows();
    // participation factors are invariant under the diagonal similarity of `balanced`
    let m = balanced(m);
    let mc: DMatrix<Complex<f64>> = m.map(|x| Complex::new(x, 0.0));
    let mut out: Vec<Mode> = m
        .complex_eigenvalues()
        .iter()
        .filter(|z| z.im >= 0.0)
        .map(|&z| {
            let shifted = |a: &DMatrix<Complex<f64>>| a - DMatrix::from_diagonal_element(n, n, z);
            let v = null_vector(shifted(&mc));
            let w = null_vector(shifted(&mc.transpose()));
            let p: Vec<f64> = (0..n).map(|i| (w[i] * v[i]).norm()).collect();
            let total: f64 = p.iter().sum();
            let mut dominant: Vec<Participation> = (0..n)
                .map(|i| Participation { state: states[i], share: if total > 0.0 { p[i] / total } else { 0.0 } })
                .filter(|q| q.share >= 0.1)
                .collect();
            dominant.sort_by(|a, b| b.share.total_cmp(&a.share));
            // |z| at rounding level is a deadbeat mode (e.g. x_(k−1) ← x_k): z = 0, no s
            let s = (z.norm() > DEADBEAT).then(|| z.ln() / period_s);
            Mode {
                z_re: z.re,
                z_im: z.im,
                magnitude: z.norm(),
                s_re_per_s: s.map(|s| s.re),
                s_im_rad_per_s: s.map(|s| s.im),
                frequency_hz: s.map(|s| s.norm() / (2.0 * PI)),
                damping_ratio: s.filter(|s| s.norm() > 0.0).map(|s| -s.re / s.norm()),
                dominant_states: dominant,
            }
        })
        .collect();
    out.sort_by(|a, b| b.magnitude.total_cmp(&a.magnitude));
    out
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
        ControllerKind::Circ | ControllerKind::Flc | ControllerKind::Rfc | ControllerKind::RfcIntegral => {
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
    /// T.
    pub period_s: f64,
    /// τ_io.
    pub io_delay_s: f64,
    /// Eigenvalues of Λ (backstepping family only).
    pub lambda_eigenvalues: Option<[f64; 3]>,
    /// Whether Λ is positive definite (Theorem 1).
    pub lambda_positive_definite: Option<bool>,
    /// β and the bound of eq. (26), when δ_1…δ_3 were given.
    pub beta: Option<f64>,
    /// Required β of eq. (26).
    pub beta_required: Option<f64>,
    /// Spectral radius of the linearised sampled loop.
    pub spectral_radius: f64,
    /// Whether the sampled loop is predicted stable (spectral radius < 1).
    pub stable: bool,
    /// The smallest s such that every gain scale in [s, 1] keeps the loop stable (only when
    /// stable at s = 1), searched down to 0.001.
    pub stable_scale_min: Option<f64>,
    /// The largest s such that every gain scale in [1, s] keeps the loop stable, searched
    /// up to 100.
    pub stable_scale_max: Option<f64>,
    /// The loop's states, in the order of [`jacobian`].
    pub states: Vec<LoopState>,
    /// Every mode of the loop, largest |z| first.
    pub modes: Vec<Mode>,
}

impl GainCheck {
    /// Whether the sampled loop is predicted stable.
    pub fn stable(&self) -> bool {
        self.stable
    }
}

/// Runs the whole check for `spec`; `delta` are δ_1…δ_3 of Assumption 2 if known.
pub fn check(spec: &LoopSpec, delta: Option<[f64; 3]>) -> GainCheck {
    let p = spec.controller;
    let family = matches!(
        p.kind,
        ControllerKind::Circ | ControllerKind::Flc | ControllerKind::Rfc | ControllerKind::RfcIntegral
    );
    let rho = |s: f64| spectral_radius(&jacobian(spec, &scaled(&p, s)));
    let j = jacobian(spec, &p);
    let rho1 = spectral_radius(&j);
    let stable = rho1 < 1.0;
    let (min_scale, max_scale) =
        if stable { (Some(boundary(&rho, 1.0, 1e-3)), Some(boundary(&rho, 1.0, 100.0))) } else { (None, None) };
    let lambda = family.then(|| lambda_eigenvalues(p.circ.k1, p.circ.k2, p.circ.k3));
    let states = loop_states(spec, &p);
    GainCheck {
        controller: p.kind.label().into(),
        period_s: spec.period_s,
        io_delay_s: spec.io_delay_s,
        lambda_eigenvalues: lambda,
        lambda_positive_definite: lambda.map(|e| e[0] > 0.0),
        beta: (family && delta.is_some()).then_some(p.circ.beta),
        beta_required: delta.filter(|_| family).map(|d| beta_bound(p.circ.k2, p.circ.k3, d)),
        spectral_radius: rho1,
        stable,
        stable_scale_min: min_scale,
        stable_scale_max: max_scale,
        modes: modes(&j, &states, spec.period_s),
        states,
    }
}

/// From the stable scale `from`, walks geometrically towards `to` and returns the last
/// stable scale before the first unstable one (refined by bisection to 1e-9 relative), or
/// `to` if none.
fn boundary(rho: &dyn Fn(f64) -> f64, from: f64, to: f64) -> f64 {
    let steps = 120;
    let ratio = (to / from).powf(1.0 / steps as f64);
    let mut stable = from;
    for i in 1..=steps {
        let s = from * ratio.powi(i);
        if rho(s) >= 1.0 {
            let mut unstable = s;
            while (unstable / stable).ln().abs() > 1e-9 {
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
mod tests;
