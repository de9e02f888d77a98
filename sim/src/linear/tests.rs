use super::*;
use hil_controller::{Controller, ControllerKind, Measurement, Reference, VelocityEstimator};
use hil_plant::{FrictionParams, Plant};

const T: f64 = 500e-6;

/// The law of `spec` linearised from its step.
fn lin(spec: &LoopSpec) -> LinearLaw {
    lin_of(spec, &spec.controller)
}

fn lin_of(spec: &LoopSpec, p: &ControllerParams) -> LinearLaw {
    linear_law(spec, p).expect("the built-in laws linearise")
}

fn spec(kind: ControllerKind, io_delay_s: f64) -> LoopSpec {
    LoopSpec {
        model: CylinderParams::default(),
        plant: PlantParams::default(),
        uncertainty: UncertaintyParams::default(),
        sensor: SensorParams::default(),
        controller: ControllerParams { kind, ..Default::default() },
        period_s: T,
        io_delay_s,
    }
}

/// The realistic plant (docs/src/scenarios.md) without Q_bias (a constant flow, not in the Jacobian):
/// friction, leakage and parameter errors, estimated velocity.
fn realistic(kind: ControllerKind, io_delay_s: f64) -> LoopSpec {
    let mut s = spec(kind, io_delay_s);
    s.uncertainty = UncertaintyParams {
        viscous_friction_deviation: 0.1,
        bulk_modulus_deviation: -0.15,
        friction: FrictionParams { enabled: true, ..Default::default() },
        leakage_extra_m3_per_s_pa: 2e-12,
        leakage_bias_m3_per_s: 0.0,
        ..Default::default()
    };
    s.sensor.ideal = false;
    s
}

/// One tick of the real code (`Plant::tick`, `VelocityEstimator`, `Controller::update`)
/// from the loop state `s` (ordered as `states`), with the mean chamber pressure offset by
/// `mean_offset_pa` from (P_s + P_r)/2. Returns the next state.
fn code_step(
    spec: &LoopSpec,
    params: &ControllerParams,
    states: &[LoopState],
    s: &[f64],
    mean_offset_pa: f64,
) -> Vec<f64> {
    let get = |w: LoopState| states.iter().position(|&x| x == w).map_or(0.0, |i| s[i]);
    let pm = 0.5 * (spec.model.supply_pressure_pa + spec.model.return_pressure_pa) + mean_offset_pa;
    let pl = get(LoopState::LoadPressure);
    let (x, v, p1, p2) = (get(LoopState::Position), get(LoopState::Velocity), pm + 0.5 * pl, pm - 0.5 * pl);
    let mut plant = Plant::new(&spec.model, &spec.plant, &spec.uncertainty);
    plant.set_state([x, v, p1, p2]);
    plant.set_spool([get(LoopState::SpoolPosition), get(LoopState::SpoolVelocity)]);
    let mut est = VelocityEstimator::new(spec.period_s, params.velocity.filter_cutoff_hz);
    est.set_state([get(LoopState::EstimatorPosition), get(LoopState::FilteredVelocity)]);
    let mut ctrl = Controller::new(params, &spec.model, spec.period_s);
    let law = lin_of(spec, params);
    let mut memory = [0.0; hil_controller::MAX_LAW_STATES];
    for (name, &i) in law.states.iter().zip(&law.memory_index) {
        memory[i] = get(LoopState::Law(name));
    }
    ctrl.set_state(memory);
    let v_est = est.update(x);
    let v_read = if measured_velocity(spec, params) { v } else { v_est };
    let m = Measurement { position_m: x, velocity_m_per_s: v_read, p1_pa: p1, p2_pa: p2 };
    let u = ctrl.update(&m, &Reference::default()).valve_voltage_v;
    plant.tick(get(LoopState::PreviousCommand), u, spec.period_s, spec.io_delay_s);
    let p = plant.state();
    let e = est.state();
    states
        .iter()
        .map(|w| match w {
            LoopState::Position => p[0],
            LoopState::Velocity => p[1],
            LoopState::LoadPressure => p[2] - p[3],
            LoopState::SpoolPosition => plant.spool()[0],
            LoopState::SpoolVelocity => plant.spool()[1],
            LoopState::PreviousCommand => u,
            LoopState::EstimatorPosition => e[0],
            LoopState::FilteredVelocity => e[1],
            LoopState::Law(name) => ctrl.state()[law.memory_index[law.states.iter().position(|n| n == name).unwrap()]],
        })
        .collect()
}

/// A perturbation of each state that moves u by ~1 mV or P_L by ~1 kPa: far above the
/// rounding of a 5 MPa pressure, far below the nonlinearities.
fn step_size(kind: ControllerKind, w: LoopState) -> f64 {
    match w {
        LoopState::Law(_) if matches!(kind, ControllerKind::Pi | ControllerKind::Vfpi) => 1e-7,
        LoopState::Position | LoopState::EstimatorPosition => 1e-6,
        LoopState::Velocity | LoopState::FilteredVelocity => 1e-5,
        LoopState::LoadPressure => 1e3,
        LoopState::PreviousCommand | LoopState::SpoolPosition => 1e-2,
        LoopState::SpoolVelocity => 10.0,
        LoopState::Law(_) => 30.0,
    }
}

/// Jacobian of the real code's tick: central differences at h, h/2, h/4, h/8,
/// Richardson-extrapolated in h (the valve's orifice branches make the error series
/// contain every power of h, so each level removes one). Column `n` (extra) is the
/// derivative with respect to the mean chamber pressure.
fn code_jacobian(spec: &LoopSpec) -> (DMatrix<f64>, DVector<f64>) {
    let mut params = spec.controller;
    params.circ.beta = 0.0;
    let states = loop_states(spec, &lin_of(spec, &params));
    let n = states.len();
    let column = |c: Option<usize>| -> Vec<f64> {
        let h0 = c.map_or(1e3, |c| step_size(spec.controller.kind, states[c]));
        let mut table: Vec<Vec<f64>> = (0..4)
            .map(|l| {
                let h = h0 / f64::from(1u32 << l);
                let eval = |sign: f64| {
                    let mut s = vec![0.0; n];
                    let mut mean = 0.0;
                    match c {
                        Some(c) => s[c] = sign * h,
                        None => mean = sign * h,
                    }
                    code_step(spec, &params, &states, &s, mean)
                };
                let (a, b) = (eval(1.0), eval(-1.0));
                (0..n).map(|r| (a[r] - b[r]) / (2.0 * h)).collect()
            })
            .collect();
        for k in 1..4 {
            let f = f64::from(1u32 << k);
            for l in (k..4).rev() {
                let coarser = table[l - 1].clone();
                for (fine, coarse) in table[l].iter_mut().zip(coarser) {
                    *fine = (f * *fine - coarse) / (f - 1.0);
                }
            }
        }
        table[3].clone()
    };
    let mut j = DMatrix::zeros(n, n);
    for c in 0..n {
        j.set_column(c, &DVector::from_vec(column(Some(c))));
    }
    (j, DVector::from_vec(column(None)))
}

/// max over columns of |ΔJ| / |J| in the column, both scaled by the step sizes (so
/// that a column compares a state's response in the units it moves in).
fn scaled_column_error(spec: &LoopSpec, a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
    let states = loop_states(spec, &lin(spec));
    let n = states.len();
    (0..n)
        .map(|c| {
            let sc = |r: usize, m: &DMatrix<f64>| {
                m[(r, c)] * step_size(spec.controller.kind, states[c]) / step_size(spec.controller.kind, states[r])
            };
            let norm = (0..n).map(|r| sc(r, a).abs()).fold(0.0, f64::max);
            (0..n).map(|r| (sc(r, a) - sc(r, b)).abs()).fold(0.0, f64::max) / norm
        })
        .fold(0.0, f64::max)
}

fn cases() -> Vec<(&'static str, LoopSpec)> {
    vec![
        ("CIRC nominal τ=0", spec(ControllerKind::Circ, 0.0)),
        ("CIRC nominal τ=100µs", spec(ControllerKind::Circ, 100e-6)),
        ("FLC nominal τ=250µs", spec(ControllerKind::Flc, 250e-6)),
        ("RFC realistic τ=100µs", realistic(ControllerKind::Rfc, 100e-6)),
        ("RFC-I realistic τ=100µs", realistic(ControllerKind::RfcIntegral, 100e-6)),
        ("CIRC realistic τ=100µs", realistic(ControllerKind::Circ, 100e-6)),
        ("PI nominal τ=100µs", spec(ControllerKind::Pi, 100e-6)),
        ("VFPI realistic τ=0", realistic(ControllerKind::Vfpi, 0.0)),
        ("CIRC spool 800 Hz τ=100µs", spool(ControllerKind::Circ, 800.0, 100e-6)),
        ("PI spool 300 Hz, valve errors, τ=100µs", valve_errors(spool(ControllerKind::Pi, 300.0, 100e-6))),
        ("RFC valve errors realistic τ=100µs", valve_errors(realistic(ControllerKind::Rfc, 100e-6))),
        ("PD-FF nominal τ=100µs", spec(ControllerKind::PdFf, 100e-6)),
        ("PD-FF realistic τ=100µs", realistic(ControllerKind::PdFf, 100e-6)),
    ]
}

/// Spool dynamics at `hz` (ζ = 0.7) on the nominal plant.
fn spool(kind: ControllerKind, hz: f64, io_delay_s: f64) -> LoopSpec {
    let mut s = spec(kind, io_delay_s);
    s.plant.valve.natural_frequency_hz = hz;
    s.plant.valve.damping = 0.7;
    s
}

/// The valve's linearisable errors: flow gain −15 %, null leakage K_c = 1e-12.
fn valve_errors(mut s: LoopSpec) -> LoopSpec {
    s.uncertainty.flow_gain_deviation = -0.15;
    s.uncertainty.valve_leakage_m3_per_s_pa = 1e-12;
    s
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

/// The Jacobian is the derivative of the code's tick: entry by entry against a
/// Richardson-extrapolated difference of `Plant::tick` and `Controller::update`.
#[test]
fn jacobian_matches_the_code() {
    for (name, s) in cases() {
        let a = jacobian(&s, &lin(&s));
        let (fd, _) = code_jacobian(&s);
        let err = scaled_column_error(&s, &a, &fd);
        println!("{name}: {} states, max scaled column error {err:.2e}", a.nrows());
        assert!(err < 1e-9, "{name}: {err:e}\nanalytic {a}\ncode {fd}");
    }
}

/// The mean chamber pressure is removed because it is exactly decoupled: the real code's
/// tick does not move any loop state with it to first order.
#[test]
fn mean_chamber_pressure_does_not_act_on_the_loop() {
    for (name, s) in cases() {
        let (fd, mean) = code_jacobian(&s);
        let states = loop_states(&s, &lin(&s));
        // the response to 1 kPa of mean pressure against that to 1 kPa of P_L
        let worst = (0..states.len())
            .map(|r| (mean[r] / (fd[(r, 2)].abs() + 1e-300)).abs())
            .filter(|x| x.is_finite())
            .fold(0.0, f64::max);
        println!("{name}: mean-pressure response / P_L response ≤ {worst:.1e}");
        assert!(worst < 1e-8, "{name}: {mean}");
    }
}

/// Every eigenvalue of the loop against those of the independently built matrix (the
/// differentiated code), one to one.
#[test]
fn every_eigenvalue_matches_the_differentiated_code() {
    let s = spec(ControllerKind::Circ, 100e-6);
    let a = balanced(&jacobian(&s, &lin(&s))).complex_eigenvalues();
    let (fd, _) = code_jacobian(&s);
    let mut b: Vec<_> = balanced(&fd).complex_eigenvalues().iter().copied().collect();
    assert_eq!(a.len(), b.len());
    for z in a.iter() {
        let (i, d) = b
            .iter()
            .enumerate()
            .map(|(i, w)| (i, (w - z).norm()))
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .expect("same size");
        println!("z = {z:.9}  |Δz| = {d:.1e}");
        assert!(d < 1e-9, "{z} vs {}", b[i]);
        b.remove(i);
    }
}

/// With zero gains the loop is the open plant under RK4: its plant modes are P(hλ)^n for
/// the eigenvalues λ of the closed-form continuous linearisation (and within RK4's error
/// of exp(λ·T)).
#[test]
fn zero_gain_loop_is_the_rk4_discretised_plant() {
    let mut s = spec(ControllerKind::Pi, 0.0);
    s.controller.pi.kp_v_per_m = 0.0;
    s.controller.pi.ki_v_per_m_s = 0.0;
    let j = jacobian(&s, &lin(&s));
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
    let h = T / 8.0;
    let rk4 = |l: Complex<f64>| {
        let z = l * h;
        (Complex::new(1.0, 0.0) + z + z * z / 2.0 + z * z * z / 6.0 + z * z * z * z / 24.0).powu(8)
    };
    let got = j.complex_eigenvalues();
    for l in cont.complex_eigenvalues().iter() {
        let (e, exact) = (rk4(*l), (l * T).exp());
        let nearest = got.iter().map(|g| (g - e).norm()).fold(f64::INFINITY, f64::min);
        // the x integrator (λ = 0) and the PI integral form a Jordan block at 1: √ε
        let tol = if l.norm() == 0.0 { 1e-7 } else { 1e-12 };
        assert!(nearest < tol, "mode {e} not found in {got:?}");
        assert!((e - exact).norm() < 1e-6, "RK4 {e} vs exp {exact}");
    }
    // the hydraulic resonance is in there: arg ≈ ω_h·T
    let wh = (2.0 * be * a * a / (v0 * m)).sqrt();
    assert!(got.iter().any(|e| (e.arg().abs() - wh * T).abs() < 0.01 * wh * T));
}

/// The slow real pole of s² + k_3·s + k_r (the robust term of eq. 18 against k_3) limits
/// the nominal loop at τ_io = 0: ρ = e^(−11.27·T).
#[test]
fn paper_gains_are_stable_without_and_with_the_io_delay() {
    let g = hil_controller::circ::CircGains::default();
    let slow = 0.5 * (-g.k3 + (g.k3 * g.k3 - 4.0 * g.kr).sqrt());
    let c0 = check(&spec(ControllerKind::Circ, 0.0), None).unwrap();
    let c100 = check(&spec(ControllerKind::Circ, 100e-6), None).unwrap();
    for c in [&c0, &c100] {
        println!(
            "CIRC τ_io = {} µs: ρ = {:.6}, scale {:.4} … {:.4}",
            c.io_delay_s * 1e6,
            c.spectral_radius,
            c.stable_scale_min.unwrap_or(f64::NAN),
            c.stable_scale_max.unwrap_or(f64::NAN)
        );
        for m in &c.modes {
            println!("  {m:?}");
        }
        assert!(c.stable(), "{c:?}");
    }
    assert!((c0.spectral_radius - (slow * T).exp()).abs() < 2e-4, "{} vs {}", c0.spectral_radius, (slow * T).exp());
    let hi = c0.stable_scale_max.expect("stable");
    assert!((hi / 1.64 - 1.0).abs() < 0.03, "{hi}");
    let hi100 = c100.stable_scale_max.expect("stable");
    assert!((hi100 / 2.37 - 1.0).abs() < 0.03, "{hi100}");
    // the limiting mode is real, slow, and carried by the integral and the position
    let m = &c0.modes[0];
    assert!(m.z_im == 0.0 && (m.s_re_per_s.unwrap() - slow).abs() < 0.5, "{m:?}");
}

/// docs/src/controllers.md's RFC and RFC-I rows on the nominal plant: RFC, without the
/// integral, is limited by the lightly damped hydraulic pair; RFC-I by its slow integral.
#[test]
fn rfc_and_rfc_integral_have_the_radii_and_limits_the_docs_give() {
    for (kind, rho0, rho100) in
        [(ControllerKind::Rfc, 0.97069, 0.97647), (ControllerKind::RfcIntegral, 0.99443, 0.99443)]
    {
        let c0 = check(&spec(kind, 0.0), None).unwrap();
        let c100 = check(&spec(kind, 100e-6), None).unwrap();
        assert!((c0.spectral_radius - rho0).abs() < 1e-5, "{kind:?}: {}", c0.spectral_radius);
        assert!((c100.spectral_radius - rho100).abs() < 1e-5, "{kind:?}: {}", c100.spectral_radius);
        assert!((c0.stable_scale_max.unwrap() / 1.36 - 1.0).abs() < 0.01, "{kind:?}");
        assert!((c100.stable_scale_max.unwrap() / 1.26 - 1.0).abs() < 0.01, "{kind:?}");
        let m = &c100.modes[0];
        if kind == ControllerKind::Rfc {
            let (f, zeta) = (m.frequency_hz.unwrap(), m.damping_ratio.unwrap());
            assert!((f - 173.0).abs() < 1.0 && (zeta - 0.044).abs() < 0.001, "{m:?}");
        } else {
            assert!(m.z_im == 0.0 && (m.s_re_per_s.unwrap() + 11.2).abs() < 0.1, "{m:?}");
        }
    }
}

#[test]
fn known_unstable_loops_are_refused() {
    for (name, s) in [
        ("PI nominal", spec(ControllerKind::Pi, 100e-6)),
        ("VFPI nominal", spec(ControllerKind::Vfpi, 100e-6)),
        ("CIRC τ_io = 499 µs", spec(ControllerKind::Circ, 499e-6)),
    ] {
        let c = check(&s, None).unwrap();
        println!("{name}: ρ = {:.5}", c.spectral_radius);
        assert!(!c.stable() && c.stable_scale_max.is_none(), "{name}: {c:?}");
    }
}

/// A slow spool is a lag in the loop: at the paper's gains CIRC and FLC become unstable below
/// a few hundred Hz (the rig's Fig. 5 shows a smooth input, so its valve was fast), and a
/// fast spool leaves the verdict of the static valve. The prediction holds in the loop:
/// a simulated run with the slow spool chatters at the valve's limits.
#[test]
fn slow_spool_dynamics_are_predicted_unstable() {
    for kind in [ControllerKind::Circ, ControllerKind::Flc] {
        let fast = check(&spool(kind, 2000.0, 100e-6), None).unwrap();
        let slow = check(&spool(kind, 150.0, 100e-6), None).unwrap();
        println!("{}: ρ = {:.5} at 2 kHz, {:.5} at 150 Hz", kind.label(), fast.spectral_radius, slow.spectral_radius);
        assert!(fast.stable(), "{fast:?}");
        assert!(!slow.stable(), "{slow:?}");
        // the growing mode involves the spool
        let m = &slow.modes[0];
        assert!(m.magnitude > 1.0);
        assert!(
            m.dominant_states.iter().any(|p| matches!(p.state, LoopState::SpoolPosition | LoopState::SpoolVelocity)),
            "{m:?}"
        );
    }
    // the boundary in f_n for CIRC, by bisection on the check
    let rho = |hz: f64| check(&spool(ControllerKind::Circ, hz, 100e-6), None).unwrap().spectral_radius;
    let (mut lo, mut hi) = (150.0, 2000.0);
    while hi - lo > 1.0 {
        let mid = 0.5 * (lo + hi);
        if rho(mid) < 1.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    println!("CIRC at the paper's gains needs f_n ≥ {hi:.0} Hz (ζ = 0.7, τ_io = 100 µs)");
    assert!(hi > 200.0 && hi < 1500.0, "{hi}");
}

/// The laws with a closed-form linearisation below.
const CLOSED_FORM: [ControllerKind; 6] = [
    ControllerKind::Circ,
    ControllerKind::Flc,
    ControllerKind::Rfc,
    ControllerKind::RfcIntegral,
    ControllerKind::Pi,
    ControllerKind::Vfpi,
];

/// The closed-form linearisation of the paper's laws (and RFC-I), written by hand from
/// eqs (10)–(18) and (30): the oracle the differentiated step is checked against. u_k =
/// c_x·x + c_v·v + c_P·P_L + c_I·I with I ← I + d_x·x + d_v·v (v: the velocity the law
/// reads); β = 0; x_d ≡ 0, so the feed-forward terms vanish. Every field is written here,
/// none taken from [`linear_law`]; `None` for a law without a closed form.
fn closed_form(spec: &LoopSpec, p: &ControllerParams) -> Option<LinearLaw> {
    let t = spec.period_s;
    let n = &spec.model;
    let (c, d): ([f64; 4], Option<[f64; 2]>) = match p.kind {
        ControllerKind::Pi | ControllerKind::Vfpi => {
            // u = −(k_p·z_1 + k_i·I), I ← I + T·z_1 (eq. 30 with ẋ_d = 0)
            ([-p.pi.kp_v_per_m, 0.0, 0.0, -p.pi.ki_v_per_m_s], Some([t, 0.0]))
        }
        kind @ (ControllerKind::Circ | ControllerKind::Flc | ControllerKind::Rfc | ControllerKind::RfcIntegral) => {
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
            let compensates = matches!(kind, ControllerKind::Circ | ControllerKind::Flc);
            let comp =
                if compensates { [0.0, g2_per_v - k1 * k2 - bk * b, (g3_per_x3 + bk) * x3_per_pl] } else { [0.0; 3] };
            // robust term of eq. (18): k_r·(z_2 − z_2(0)) + I, z_2(0) = 0 (RFC: no I)
            let (robust, i_coef) = if kind == ControllerKind::Flc {
                ([0.0; 3], 0.0)
            } else if kind == ControllerKind::Rfc {
                ([kr * z2[0], kr * z2[1], 0.0], 0.0)
            } else {
                ([kr * z2[0], kr * z2[1], 0.0], 1.0)
            };
            let c = |j: usize| (comp[j] - k3 * z3[j] - robust[j]) / g1;
            let integral = matches!(kind, ControllerKind::Circ | ControllerKind::RfcIntegral);
            ([c(0), c(1), c(2), -i_coef / g1], integral.then_some([t * kr * k2 * z2[0], t * kr * k2 * z2[1]]))
        }
        _ => return None,
    };
    let pi = matches!(p.kind, ControllerKind::Pi | ControllerKind::Vfpi);
    let g = p.circ;
    Some(LinearLaw {
        key: p.kind.key(),
        label: p.kind.label(),
        reads_velocity: !pi,
        states: if d.is_some() { vec!["integral"] } else { vec![] },
        memory_index: match (d.is_some(), pi) {
            (false, _) => vec![],
            (true, true) => vec![0],
            (true, false) => vec![1],
        },
        d: match d {
            Some(d) => DMatrix::from_row_slice(2, 4, &[c[0], c[1], c[2], c[3], d[0], d[1], 0.0, 1.0]),
            None => DMatrix::from_row_slice(1, 3, &c[..3]),
        },
        theorem1: (!pi).then_some(hil_controller::Theorem1 { k: [g.k1, g.k2, g.k3], beta: g.beta }),
    })
}

/// The gain check reads the law's own code: for every built-in law with a closed form, the
/// differentiated step and the hand-written matrices agree to ≤ 10⁻⁸ in every entry of the
/// law's and the loop's Jacobian, and ρ, the stable-scale interval and the modes agree to the
/// printed digits.
#[test]
fn the_differentiated_step_matches_the_closed_form_oracle() {
    let rel = |a: f64, b: f64| if a == b { 0.0 } else { (a - b).abs() / a.abs().max(b.abs()) };
    for (name, base) in cases() {
        for kind in CLOSED_FORM {
            let mut s = base;
            s.controller.kind = kind;
            let (auto, oracle) = (lin(&s), closed_form(&s, &s.controller).unwrap());
            assert_eq!(auto, LinearLaw { d: auto.d.clone(), ..oracle.clone() }, "{name} {kind:?}: all but d");
            assert_eq!(auto.d.shape(), oracle.d.shape(), "{name} {kind:?}");
            let law_err = auto.d.iter().zip(oracle.d.iter()).map(|(a, b)| rel(*a, *b)).fold(0.0, f64::max);
            let (ja, jo) = (jacobian(&s, &auto), jacobian(&s, &oracle));
            let jac_err = ja.iter().zip(jo.iter()).map(|(a, b)| rel(*a, *b)).fold(0.0, f64::max);
            println!("{name}, {}: law {law_err:.1e}, loop Jacobian {jac_err:.1e}", kind.label());
            assert!(law_err <= 1e-8 && jac_err <= 1e-8, "{name} {kind:?}\n{}\n{}", auto.d, oracle.d);
            let (ca, co) = (
                check(&s, None).unwrap(),
                check_with(&s, None, &|p| Ok(closed_form(&s, p).expect("a closed form"))).unwrap(),
            );
            let printed = |c: &GainCheck| {
                let modes: Vec<String> = c
                    .modes
                    .iter()
                    .map(|m| {
                        let f = m.frequency_hz.map_or("-".into(), |f| format!("{f:.3}"));
                        let z = m.damping_ratio.map_or("-".into(), |z| format!("{z:.3}"));
                        format!("{:.6} {f} {z}", m.magnitude)
                    })
                    .collect();
                let scale = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.4}"));
                format!(
                    "{:.6} {} {} {} {modes:?}",
                    c.spectral_radius,
                    c.stable,
                    scale(c.stable_scale_min),
                    scale(c.stable_scale_max)
                )
            };
            assert_eq!(printed(&ca), printed(&co), "{name} {kind:?}");
        }
    }
}

/// The example law is analysed from its code like the built-ins: it reads the velocity (so
/// an estimated one brings the estimator's states), has no state of its own, and its loop's
/// Jacobian is that of the differentiated code (in [`jacobian_matches_the_code`]'s cases).
#[test]
fn the_example_law_is_checked_from_its_own_step() {
    let s = realistic(ControllerKind::PdFf, 100e-6);
    let law = lin(&s);
    assert!(law.reads_velocity && law.states.is_empty() && law.theorem1.is_none());
    let g = hil_controller::pdff::PdFfGains::default();
    // ∂u/∂x = −k_p, ∂u/∂v = −k_d, ∂u/∂P_L = −k_L
    assert_eq!(law.d.row(0).iter().copied().collect::<Vec<_>>(), [-g.kp_v_per_m, -g.kd_v_s_per_m, -g.kl_v_per_pa]);
    let states = loop_states(&s, &law);
    assert!(states.contains(&LoopState::FilteredVelocity), "{states:?}");
    let c = check(&s, None).unwrap();
    println!("PD-FF realistic τ = 100 µs: ρ = {:.6}, stable {}", c.spectral_radius, c.stable);
    assert!(c.stable && c.lambda_eigenvalues.is_none(), "{c:?}");
}
