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
//! The law's part is the derivative of the law's own [`ControlLaw::step`] at the operating
//! point, by forward-mode automatic differentiation (dual numbers, `num_dual::Dual64`): one
//! pass per input direction (x, the velocity the law reads, P_L, each dynamic state), exact
//! to rounding. No law has a hand-written linearisation here; any registered law is
//! analysed from its code. (The closed-form matrices of the paper's laws survive only as the
//! tests' oracle: they agree with the differentiated step to ≤ 10⁻⁸ in every entry.)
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
//! velocity, [`ControlLaw::READS_VELOCITY`]) and the law's dynamic states
//! ([`StateRole::Dynamic`]: the integral of CIRC, RFC-I, PI, VFPI). Removed by a
//! transformation, not by a tolerance:
//! * the mean chamber pressure: at u = 0, the direction δP_1 = δP_2 is in the kernel of
//!   the linearised eqs (2), (5) (the valve's two orifices have equal gains at
//!   (P_s + P_r)/2 and leakage depends on P_L only) and no law reads it, so it is an exact
//!   eigenvalue 1 that nothing controls or observes. The map is taken on the quotient by that direction: the state
//!   carries P_L = P_1 − P_2. A law whose step does depend on the mean pressure is refused
//!   ([`LinearisationError::ReadsMeanPressure`]) rather than analysed wrongly;
//! * a law's run constants ([`StateRole::RunConstant`], z_2(0) of eq. (18), taken at the
//!   first tick; its row would be the unit row, an exact eigenvalue 1). They are held at
//!   their operating value 0, i.e. the map is restricted to the invariant subspace z_2(0) = 0;
//! * states with no effect on u (u_(k−1) at τ_io = 0, the estimator when the velocity is
//!   measured or not used): they only add eigenvalues 0 and a.
//!
//! Left out, and said so:
//! * β·sign(z_2): a relay has no linearisation at z_2 = 0 (it adds a small limit cycle,
//!   not an exponential mode); differentiated, `signum0` has derivative 0;
//! * Q_bias of the leakage error: a constant flow; it moves the operating point (the
//!   integral cancels it) and only changes the modes at second order;
//! * the valve's overlap (a dead band: zero slope exactly at null, which would cut the
//!   valve out of the loop, while any motion works outside it) and null bias (a constant
//!   offset of the opening, like Q_bias); the flow-gain deviation and the null leakage K_c
//!   are in (K_c acts on P_L like C_t and damps the mean pressure, which stays decoupled);
//! * sensor quantisation and noise: the measurement is the true state.

use std::f64::consts::PI;

use hil_controller::{
    ControlLaw, ControllerParams, LawVisitor, Measurement, Reference, StateRole, Theorem1, MAX_LAW_STATES,
};
use hil_model::num_dual::Dual64;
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
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
    /// A dynamic state of the law, by its [`hil_controller::LawState`] name (`integral`:
    /// eq. 18 for CIRC/RFC-I, ∫z_1 for PI/VFPI).
    Law(&'static str),
}

/// As a snake-case name (`position`, `load_pressure`) or a law state's own (`integral`).
impl Serialize for LoopState {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(match self {
            LoopState::Position => "position",
            LoopState::Velocity => "velocity",
            LoopState::LoadPressure => "load_pressure",
            LoopState::SpoolPosition => "spool_position",
            LoopState::SpoolVelocity => "spool_velocity",
            LoopState::PreviousCommand => "previous_command",
            LoopState::EstimatorPosition => "estimator_position",
            LoopState::FilteredVelocity => "filtered_velocity",
            LoopState::Law(name) => name,
        })
    }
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
            LoopState::Law(name) => name,
        }
    }
}

/// Why a law could not be linearised.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinearisationError {
    /// The step depends on the mean chamber pressure, which the loop's quotient removes.
    #[error("controller.kind = {law}: the law depends on the mean chamber pressure (P_1 + P_2)/2 at the operating point, which the gain check's linearisation removes as uncontrollable; it cannot analyse this law")]
    ReadsMeanPressure {
        /// `controller.kind`.
        law: &'static str,
    },
    /// The law's derivative at the operating point is not finite.
    #[error("controller.kind = {law}: the law's derivative at the operating point (x = 0, ẋ = 0, P_1 = P_2 = (P_s + P_r)/2, x_d ≡ 0) is not finite; the gain check cannot analyse it")]
    NotFinite {
        /// `controller.kind`.
        law: &'static str,
    },
    /// The step depends on an input the law declares it does not read.
    #[error("controller.kind = {law}: the law declares {constant} = false but its step depends on {input}; fix the declaration")]
    UndeclaredInput {
        /// `controller.kind`.
        law: &'static str,
        /// The constant that is wrong.
        constant: &'static str,
        /// The input it depends on.
        input: &'static str,
    },
}

/// The law at the operating point (x = ẋ = 0, P_1 = P_2 = (P_s + P_r)/2, x_d ≡ 0; dynamic
/// states 0, run constants as the law's first tick takes them there), from its own step: rows u_k and each dynamic state's next value, columns x, the
/// velocity the law reads, P_L and each dynamic state.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearLaw {
    /// `controller.kind`.
    pub key: &'static str,
    /// The law's label.
    pub label: &'static str,
    /// [`ControlLaw::READS_VELOCITY`].
    pub reads_velocity: bool,
    /// Names of the dynamic states, in the order of the rows and columns.
    pub states: Vec<&'static str>,
    /// Where each dynamic state sits in the law's [`hil_controller::LawMemory`].
    pub memory_index: Vec<usize>,
    /// (1 + states) × (3 + states).
    pub d: DMatrix<f64>,
    /// Theorem 1's gains, for the backstepping family.
    pub theorem1: Option<Theorem1>,
}

struct Linearise<'a>(&'a LoopSpec);

impl LawVisitor for Linearise<'_> {
    type Output = Result<LinearLaw, LinearisationError>;

    fn visit<L: ControlLaw>(self, gains: &L::Gains) -> Self::Output {
        let spec = self.0;
        let law = L::new(gains, &spec.model, spec.period_s);
        let dynamic: Vec<usize> = (0..L::STATES.len()).filter(|&i| L::STATES[i].role == StateRole::Dynamic).collect();
        let mid = 0.5 * (spec.model.supply_pressure_pa + spec.model.return_pressure_pa);
        let zero = Dual64::from(0.0);
        let r =
            Reference { position_m: zero, velocity_m_per_s: zero, acceleration_m_per_s2: zero, jerk_m_per_s3: zero };
        // the run constants (z_2(0)) as the first tick at the operating point takes them; the
        // dynamic states start at 0 (the integrals' equilibrium at rest)
        let mut start = [zero; MAX_LAW_STATES];
        let at_rest = Measurement {
            position_m: zero,
            velocity_m_per_s: zero,
            p1_pa: Dual64::from(mid),
            p2_pa: Dual64::from(mid),
        };
        law.step(&mut start, &at_rest, &r, true);
        for &j in &dynamic {
            start[j] = zero;
        }
        // one forward pass along (dx, dv, dP_1, dP_2, d state_j): (du, d next state_i)
        let pass = |dx: f64, dv: f64, dp1: f64, dp2: f64, dstate: Option<usize>| {
            let m = Measurement {
                position_m: Dual64::new(0.0, dx),
                velocity_m_per_s: Dual64::new(0.0, dv),
                p1_pa: Dual64::new(mid, dp1),
                p2_pa: Dual64::new(mid, dp2),
            };
            let mut state = start;
            if let Some(j) = dstate {
                state[j].eps = 1.0;
            }
            let u = law.step(&mut state, &m, &r, false);
            std::iter::once(u.eps).chain(dynamic.iter().map(|&i| state[i].eps)).collect::<Vec<f64>>()
        };
        let mut columns = vec![pass(1.0, 0.0, 0.0, 0.0, None), pass(0.0, 1.0, 0.0, 0.0, None)];
        columns.push(pass(0.0, 0.0, 0.5, -0.5, None));
        columns.extend(dynamic.iter().map(|&j| pass(0.0, 0.0, 0.0, 0.0, Some(j))));
        let rows = 1 + dynamic.len();
        let d = DMatrix::from_fn(rows, columns.len(), |r, c| columns[c][r]);
        let mean = pass(0.0, 0.0, 1.0, 1.0, None);
        if d.iter().chain(&mean).any(|v| !v.is_finite()) {
            return Err(LinearisationError::NotFinite { law: L::KEY });
        }
        let undeclared = |constant, input| Err(LinearisationError::UndeclaredInput { law: L::KEY, constant, input });
        if !L::READS_VELOCITY && d.column(1).iter().any(|&v| v != 0.0) {
            return undeclared("READS_VELOCITY", "the velocity");
        }
        if !L::READS_PRESSURES && d.column(2).iter().chain(&mean).any(|&v| v != 0.0) {
            return undeclared("READS_PRESSURES", "the pressures");
        }
        // the quotient by the mean pressure must lose nothing: each row's sensitivity to it
        // is zero (to rounding, against the row's sensitivity to P_L)
        if (0..rows).any(|r| mean[r].abs() > 1e-9 * d[(r, 2)].abs()) {
            return Err(LinearisationError::ReadsMeanPressure { law: L::KEY });
        }
        Ok(LinearLaw {
            key: L::KEY,
            label: L::LABEL,
            reads_velocity: L::READS_VELOCITY,
            states: dynamic.iter().map(|&i| L::STATES[i].name).collect(),
            memory_index: dynamic,
            d,
            theorem1: L::theorem1(gains),
        })
    }
}

/// The law of `p` linearised from its own step (see [`LinearLaw`]).
pub fn linear_law(spec: &LoopSpec, p: &ControllerParams) -> Result<LinearLaw, LinearisationError> {
    p.visit(Linearise(spec))
}

/// Whether the law reads the velocity estimate (not the sensor's velocity).
fn velocity_estimated(spec: &LoopSpec, law: &LinearLaw) -> bool {
    law.reads_velocity && !measured_velocity(spec, &spec.controller)
}

/// The controller's own rule for its velocity source, applied to the sensor set's flag.
fn measured_velocity(spec: &LoopSpec, p: &ControllerParams) -> bool {
    let status = if spec.sensor.measures_velocity() { hil_interfaces::sensor_status::VELOCITY_VALID } else { 0 };
    hil_controller::use_measured_velocity(p.velocity.use_sensor, status)
}

/// The states of the loop for the linearised law `law`, in the Jacobian's order.
pub fn loop_states(spec: &LoopSpec, law: &LinearLaw) -> Vec<LoopState> {
    let mut s = vec![LoopState::Position, LoopState::Velocity, LoopState::LoadPressure];
    if spec.plant.valve.enabled() {
        s.extend([LoopState::SpoolPosition, LoopState::SpoolVelocity]);
    }
    if spec.io_delay_s > 0.0 {
        s.push(LoopState::PreviousCommand);
    }
    if velocity_estimated(spec, law) {
        s.extend([LoopState::EstimatorPosition, LoopState::FilteredVelocity]);
    }
    s.extend(law.states.iter().map(|&n| LoopState::Law(n)));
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

/// The rows of the law over the loop's state: the velocity it reads, u_k, and each dynamic
/// state's next value.
fn law_rows(spec: &LoopSpec, law: &LinearLaw) -> (DVector<f64>, DVector<f64>, Vec<DVector<f64>>) {
    let states = loop_states(spec, law);
    let n = states.len();
    let at = |s: LoopState| states.iter().position(|&x| x == s);

    // the velocity the law reads, as a row over the state
    let mut v_row = DVector::zeros(n);
    match (at(LoopState::EstimatorPosition), at(LoopState::FilteredVelocity)) {
        (Some(ixp), Some(ivf)) => {
            // v_est = a·v_f + (1 − a)·(x_k − x_(k−1))/T (VelocityEstimator)
            let pole = (-2.0 * PI * spec.controller.velocity.filter_cutoff_hz * spec.period_s).exp();
            let g = (1.0 - pole) / spec.period_s;
            v_row[0] = g;
            v_row[ixp] = -g;
            v_row[ivf] = pole;
        }
        _ => v_row[1] = 1.0,
    }
    let first_state = n - law.states.len();
    // row r of the law (u, then each state's next value) over the loop's state
    let law_row = |r: usize| {
        let mut row = v_row.clone() * law.d[(r, 1)];
        row[0] += law.d[(r, 0)];
        row[2] += law.d[(r, 2)];
        for j in 0..law.states.len() {
            row[first_state + j] += law.d[(r, 3 + j)];
        }
        row
    };
    let state_rows = (0..law.states.len()).map(|i| law_row(1 + i)).collect();
    (v_row.clone(), law_row(0), state_rows)
}

/// The command's row over the loop's state (see [`jacobian`]).
fn u_row(spec: &LoopSpec, law: &LinearLaw) -> DVector<f64> {
    law_rows(spec, law).1
}

/// Exact Jacobian of one tick at mid-stroke for the linearised law `law`, in the order of
/// [`loop_states`] (see the module docs for what it contains and its accuracy).
pub fn jacobian(spec: &LoopSpec, law: &LinearLaw) -> DMatrix<f64> {
    let states = loop_states(spec, law);
    let n = states.len();
    let at = |s: LoopState| states.iter().position(|&x| x == s);
    let (phi, gamma_prev, gamma2) = plant_tick(spec);
    let np = phi.nrows();
    let (v_row, u_row, state_rows) = law_rows(spec, law);
    let first_state = n - law.states.len();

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
    for (i, row) in state_rows.iter().enumerate() {
        j.row_mut(first_state + i).copy_from(&row.transpose());
    }
    j
}

/// The law's sensitivity to the reference at the operating point, from its own step as
/// [`LinearLaw::d`]: rows u_k and each dynamic state's next value (in the order of
/// [`LinearLaw::states`]), columns x_d, ẋ_d, ẍ_d, x_d'''.
pub fn reference_law(spec: &LoopSpec, p: &ControllerParams) -> Result<DMatrix<f64>, LinearisationError> {
    p.visit(ReferenceColumns(spec))
}

struct ReferenceColumns<'a>(&'a LoopSpec);

impl LawVisitor for ReferenceColumns<'_> {
    type Output = Result<DMatrix<f64>, LinearisationError>;

    fn visit<L: ControlLaw>(self, gains: &L::Gains) -> Self::Output {
        let spec = self.0;
        let law = L::new(gains, &spec.model, spec.period_s);
        let dynamic: Vec<usize> = (0..L::STATES.len()).filter(|&i| L::STATES[i].role == StateRole::Dynamic).collect();
        let mid = Dual64::from(0.5 * (spec.model.supply_pressure_pa + spec.model.return_pressure_pa));
        let zero = Dual64::from(0.0);
        let m = Measurement { position_m: zero, velocity_m_per_s: zero, p1_pa: mid, p2_pa: mid };
        let rest =
            Reference { position_m: zero, velocity_m_per_s: zero, acceleration_m_per_s2: zero, jerk_m_per_s3: zero };
        // the same operating point as `Linearise`: run constants from a first tick at rest
        let mut start = [zero; MAX_LAW_STATES];
        law.step(&mut start, &m, &rest, true);
        for &j in &dynamic {
            start[j] = zero;
        }
        let pass = |d: usize| {
            let e = |i: usize| Dual64::new(0.0, if i == d { 1.0 } else { 0.0 });
            let r = Reference {
                position_m: e(0),
                velocity_m_per_s: e(1),
                acceleration_m_per_s2: e(2),
                jerk_m_per_s3: e(3),
            };
            let mut state = start;
            let u = law.step(&mut state, &m, &r, false);
            std::iter::once(u.eps).chain(dynamic.iter().map(|&i| state[i].eps)).collect::<Vec<f64>>()
        };
        let columns: Vec<Vec<f64>> = (0..4).map(pass).collect();
        let d = DMatrix::from_fn(1 + dynamic.len(), 4, |r, c| columns[c][r]);
        if d.iter().any(|v| !v.is_finite()) {
            return Err(LinearisationError::NotFinite { law: L::KEY });
        }
        Ok(d)
    }
}

/// The sampled loop's response at one frequency to x_d = e^(jωt), from the linearisation at
/// mid-stroke (the reference enters through [`reference_law`] with ẋ_d = jω·x_d, …).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopResponse {
    /// The frequency.
    pub frequency_hz: f64,
    /// T = X/X_d: the position sample k (ideal sensor) over x_d(t_k).
    pub closed_loop: Complex<f64>,
    /// E/X_d with E = z_1 = x − x_d: T − 1.
    pub error: Complex<f64>,
    /// U/X_d: command k over x_d(t_k).
    pub effort: Complex<f64>,
    /// G = X/U = T/(U/X_d): the plant as the loop sees it (valve, cylinder, τ_io, the hold).
    pub plant: Complex<f64>,
}

/// [`LoopResponse`] at `frequency_hz` for the law `law` with reference sensitivity `dr`.
pub fn frequency_response(spec: &LoopSpec, law: &LinearLaw, dr: &DMatrix<f64>, frequency_hz: f64) -> LoopResponse {
    let states = loop_states(spec, law);
    let n = states.len();
    let at = |s: LoopState| states.iter().position(|&x| x == s);
    let j = jacobian(spec, law);
    let (_, _, gamma2) = plant_tick(spec);
    let w = 2.0 * PI * frequency_hz;
    let jw = Complex::new(0.0, w);
    let r = [Complex::new(1.0, 0.0), jw, jw * jw, jw * jw * jw];
    let row_r = |row: usize| (0..4).map(|c| r[c] * dr[(row, c)]).sum::<Complex<f64>>();
    let u_r = row_r(0);
    // input column b: z_(k+1) = J·z_k + b·x_d(t_k)
    let mut b = DVector::<Complex<f64>>::zeros(n);
    for i in 0..gamma2.len() {
        b[i] = u_r * gamma2[i];
    }
    if let Some(iu) = at(LoopState::PreviousCommand) {
        b[iu] = u_r;
    }
    let first_state = n - law.states.len();
    for i in 0..law.states.len() {
        b[first_state + i] = row_r(1 + i);
    }
    // (zI − J)·Z = b with z = e^(jωT), in balanced coordinates (entries span ~10¹³)
    let (jb, d) = balancing(&j);
    let z = Complex::from_polar(1.0, w * spec.period_s);
    let m = DMatrix::<Complex<f64>>::from_fn(n, n, |r, c| {
        let v = Complex::new(-jb[(r, c)], 0.0);
        if r == c {
            v + z
        } else {
            v
        }
    });
    let bb = DVector::<Complex<f64>>::from_fn(n, |i, _| b[i] / d[i]);
    let zb = m.lu().solve(&bb).unwrap_or_else(|| DVector::from_element(n, Complex::new(f64::NAN, f64::NAN)));
    let zs = DVector::<Complex<f64>>::from_fn(n, |i, _| zb[i] * d[i]);
    // u_k = (the law's row over the state) · Z + u_r
    let u_row = u_row(spec, law);
    let effort = (0..n).map(|c| zs[c] * u_row[c]).sum::<Complex<f64>>() + u_r;
    let closed_loop = zs[0];
    LoopResponse { frequency_hz, closed_loop, error: closed_loop - 1.0, effort, plant: closed_loop / effort }
}

/// Largest eigenvalue modulus of a square matrix.
pub fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    balanced(m).complex_eigenvalues().iter().map(|z| z.norm()).fold(0.0, f64::max)
}

/// D⁻¹·M·D with D diagonal in powers of 2 (exact) such that each state's row and column
/// have comparable norms (Parlett–Reinsch balancing, as LAPACK's gebal). The loop's
/// entries span ~10¹³ (Pa against m and V); without it the eigenvalues lose ~10⁻⁵.
pub fn balanced(m: &DMatrix<f64>) -> DMatrix<f64> {
    balancing(m).0
}

/// [`balanced`], with the diagonal of D (M_balanced = D⁻¹·M·D).
pub fn balancing(m: &DMatrix<f64>) -> (DMatrix<f64>, Vec<f64>) {
    let mut a = m.clone();
    let n = a.nrows();
    let mut scale = vec![1.0; n];
    loop {
        let mut converged = true;
        for (i, d) in scale.iter_mut().enumerate() {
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
                *d *= f;
            }
        }
        if converged {
            return (a, scale);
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

/// The controller parameters with every feedback gain of the selected law multiplied by
/// `s` (the law's own [`GainsBlock::scaled`](hil_controller::GainsBlock::scaled)).
pub fn scaled(p: &ControllerParams, s: f64) -> ControllerParams {
    p.scaled(s)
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
pub fn check(spec: &LoopSpec, delta: Option<[f64; 3]>) -> Result<GainCheck, LinearisationError> {
    check_with(spec, delta, &|p| linear_law(spec, p))
}

/// [`check`] with the law's linearisation from `law_of` (the tests' closed-form oracle).
pub fn check_with(
    spec: &LoopSpec,
    delta: Option<[f64; 3]>,
    law_of: &dyn Fn(&ControllerParams) -> Result<LinearLaw, LinearisationError>,
) -> Result<GainCheck, LinearisationError> {
    let p = spec.controller;
    let law = law_of(&p)?;
    let rho = |s: f64| match law_of(&scaled(&p, s)) {
        Ok(l) => spectral_radius(&jacobian(spec, &l)),
        Err(_) => f64::INFINITY,
    };
    let j = jacobian(spec, &law);
    let rho1 = spectral_radius(&j);
    let stable = rho1 < 1.0;
    let (min_scale, max_scale) =
        if stable { (Some(boundary(&rho, 1.0, 1e-3)), Some(boundary(&rho, 1.0, 100.0))) } else { (None, None) };
    let theorem = law.theorem1;
    let lambda = theorem.map(|t| lambda_eigenvalues(t.k[0], t.k[1], t.k[2]));
    let states = loop_states(spec, &law);
    Ok(GainCheck {
        controller: law.label.into(),
        period_s: spec.period_s,
        io_delay_s: spec.io_delay_s,
        lambda_eigenvalues: lambda,
        lambda_positive_definite: lambda.map(|e| e[0] > 0.0),
        beta: theorem.filter(|_| delta.is_some()).map(|t| t.beta),
        beta_required: delta.and_then(|d| theorem.map(|t| beta_bound(t.k[1], t.k[2], d))),
        spectral_radius: rho1,
        stable,
        stable_scale_min: min_scale,
        stable_scale_max: max_scale,
        modes: modes(&j, &states, spec.period_s),
        states,
    })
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
