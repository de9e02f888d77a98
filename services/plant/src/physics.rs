//! The plant's state equations (1)–(5) and their fixed-step RK4 integration, with the
//! valve's optional non-idealities (flow-gain error, null leakage, overlap, null bias) and
//! spool dynamics.
use hil_model::{CylinderParams, EndStop};

use hil_scenario::plant::{segment_steps, FrictionParams, PlantParams, UncertaintyParams};

/// State [x_p, ẋ_p, P_1, P_2] in m, m/s, Pa, Pa.
pub type StateVec = [f64; 4];

/// Spool state [x_s, ẋ_s] in V and V/s (only integrated when the spool has dynamics).
pub type SpoolVec = [f64; 2];

/// The valve's static non-idealities beyond eq. (5) (all zero: eq. 5 exactly).
#[derive(Debug, Clone, Copy, PartialEq)]
struct ValveErrors {
    /// Whether all are zero: then the flow takes eq. (5)'s arithmetic path unchanged.
    ideal: bool,
    leak: f64,
    overlap: f64,
    bias: f64,
}

/// The emulated cylinder with its servo valve.
#[derive(Debug, Clone)]
pub struct Plant {
    cyl: CylinderParams,
    friction: FrictionParams,
    leak_extra: f64,
    leak_bias: f64,
    stroke: (f64, f64),
    valve_limit_v: f64,
    substeps: u32,
    state: StateVec,
    end_stop: EndStop,
    valve: ValveErrors,
    /// ω_n (0: static valve, x_s = u) and ζ of the spool.
    spool_omega: f64,
    spool_zeta: f64,
    spool: SpoolVec,
}

impl Plant {
    /// A plant whose true parameters are `nominal` with `uncertainty` applied.
    pub fn new(nominal: &CylinderParams, params: &PlantParams, uncertainty: &UncertaintyParams) -> Self {
        Self {
            cyl: uncertainty.true_cylinder(nominal),
            friction: uncertainty.friction,
            leak_extra: uncertainty.leakage_extra_m3_per_s_pa,
            leak_bias: uncertainty.leakage_bias_m3_per_s,
            stroke: (params.stroke_min_m, params.stroke_max_m),
            valve_limit_v: params.valve_limit_v,
            substeps: params.substeps,
            state: [params.initial_position_m, 0.0, params.initial_p1_pa, params.initial_p2_pa],
            end_stop: EndStop::Free,
            valve: ValveErrors {
                ideal: uncertainty.valve_ideal(),
                leak: uncertainty.valve_leakage_m3_per_s_pa,
                overlap: uncertainty.valve_overlap_v,
                bias: uncertainty.valve_null_bias_v,
            },
            spool_omega: if params.valve.enabled() { params.valve.omega_rad_per_s() } else { 0.0 },
            spool_zeta: params.valve.damping,
            spool: [0.0, 0.0],
        }
    }

    /// Whether the spool has dynamics (then [`Plant::spool`] is integrated).
    pub fn has_spool_dynamics(&self) -> bool {
        self.spool_omega > 0.0
    }

    /// Spool state [x_s, ẋ_s] (zero and unused for a static valve).
    pub fn spool(&self) -> SpoolVec {
        self.spool
    }

    /// Replaces the spool state (for linearisation and experiments).
    pub fn set_spool(&mut self, s: SpoolVec) {
        self.spool = s;
    }

    /// The opening the orifices see for spool position `x_s` (V): with the null bias u_0
    /// and the overlap u_d, sgn(x)·max(|x| − u_d, 0) for x = x_s + u_0.
    #[inline]
    pub fn opening_v(&self, x_s: f64) -> f64 {
        if self.valve.ideal {
            return x_s;
        }
        let x = x_s + self.valve.bias;
        let d = self.valve.overlap;
        if x > d {
            x - d
        } else if x < -d {
            x + d
        } else {
            0.0
        }
    }

    /// Valve flows Q_1 (into chamber 1) and Q_2 (out of chamber 2) for spool position
    /// `x_s` (V): eq. (5) at the opening of [`Plant::opening_v`] with the true flow gain,
    /// plus the null leakage K_c of each metering edge.
    #[inline]
    pub fn valve_flows_m3_per_s(&self, x_s: f64, p1: f64, p2: f64) -> (f64, f64) {
        let c = &self.cyl;
        if self.valve.ideal {
            return c.valve_flows_m3_per_s(x_s, p1, p2);
        }
        let (q1, q2) = c.valve_flows_m3_per_s(self.opening_v(x_s), p1, p2);
        let (ps, pr, kc) = (c.supply_pressure_pa, c.return_pressure_pa, self.valve.leak);
        (q1 + kc * (ps - p1) - kc * (p1 - pr), q2 + kc * (p2 - pr) - kc * (ps - p2))
    }

    /// Current true state.
    pub fn state(&self) -> StateVec {
        self.state
    }

    /// Replaces the state (for linearisation and experiments).
    pub fn set_state(&mut self, s: StateVec) {
        self.state = s;
    }

    /// The true cylinder parameters in use.
    pub fn cylinder(&self) -> &CylinderParams {
        &self.cyl
    }

    /// Where the piston rests after the last step.
    pub fn end_stop(&self) -> EndStop {
        self.end_stop
    }

    /// Whether every state component is finite.
    pub fn is_finite(&self) -> bool {
        self.state.iter().all(|v| v.is_finite()) && self.spool.iter().all(|v| v.is_finite())
    }

    /// Valve input after saturation at ±u_max (NaN is mapped to 0 V, the safe state).
    #[inline]
    pub fn saturate(&self, u_v: f64) -> f64 {
        saturate_valve(u_v, self.valve_limit_v)
    }

    /// Time derivative of the state for spool position `u_v` (V; for a static valve the
    /// saturated input).
    #[inline]
    pub fn derivative(&self, s: &StateVec, u_v: f64) -> StateVec {
        let c = &self.cyl;
        let [x, v, p1, p2] = *s;
        let (v1, v2) = c.volumes_m3(x);
        let (q1, q2) = self.valve_flows_m3_per_s(u_v, p1, p2);
        let pl = p1 - p2;
        // q_e1 = q_e2 = −C_t,extra·P_L + Q_bias
        let qe = -self.leak_extra * pl + self.leak_bias;
        let ct = c.leakage_m3_per_s_pa;
        // eq. (1), with F_f = B·ẋ_p and F_d the unmodelled friction
        let mut a = (pl * c.area_m2 - c.viscous_friction_n_s_per_m * v + self.friction.force_n(v)) / c.mass_kg;
        let mut dx = v;
        // An end stop is a rigid, inelastic wall: it cancels any motion and force into it.
        if (x <= self.stroke.0 && v <= 0.0 && a < 0.0) || (x >= self.stroke.1 && v >= 0.0 && a > 0.0) {
            a = 0.0;
            if v == 0.0 {
                dx = 0.0;
            }
        }
        // eq. (2)
        let dp1 = c.bulk_modulus_pa / v1 * (-c.area_m2 * v - ct * pl + qe + q1);
        let dp2 = c.bulk_modulus_pa / v2 * (c.area_m2 * v + ct * pl - qe - q2);
        [dx, a, dp1, dp2]
    }

    /// Projects the state onto the stroke: a piston reaching a stop stays there with zero
    /// velocity (into the wall).
    #[inline]
    fn apply_end_stops(&mut self) {
        let s = &mut self.state;
        self.end_stop = EndStop::Free;
        if s[0] <= self.stroke.0 {
            s[0] = self.stroke.0;
            if s[1] < 0.0 {
                s[1] = 0.0;
            }
            self.end_stop = EndStop::Lower;
        } else if s[0] >= self.stroke.1 {
            s[0] = self.stroke.1;
            if s[1] > 0.0 {
                s[1] = 0.0;
            }
            self.end_stop = EndStop::Upper;
        }
    }

    /// Integrates `duration_s` with constant valve input `u_v` in `steps` RK4 steps.
    pub fn advance(&mut self, u_v: f64, duration_s: f64, steps: u32) {
        if steps == 0 || duration_s <= 0.0 {
            return;
        }
        let u = self.saturate(u_v);
        let h = duration_s / steps as f64;
        if self.has_spool_dynamics() {
            self.advance_with_spool(u, h, steps);
            return;
        }
        for _ in 0..steps {
            let s = self.state;
            let k1 = self.derivative(&s, u);
            let k2 = self.derivative(&axpy(&s, 0.5 * h, &k1), u);
            let k3 = self.derivative(&axpy(&s, 0.5 * h, &k2), u);
            let k4 = self.derivative(&axpy(&s, h, &k3), u);
            for i in 0..4 {
                self.state[i] = s[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            self.apply_end_stops();
        }
    }

    /// Spool derivative [ẋ_s, ẍ_s] = [ẋ_s, ω_n²·(u − x_s) − 2ζ·ω_n·ẋ_s].
    #[inline]
    fn spool_derivative(&self, q: &SpoolVec, u: f64) -> SpoolVec {
        let w = self.spool_omega;
        [q[1], w * w * (u - q[0]) - 2.0 * self.spool_zeta * w * q[1]]
    }

    /// RK4 steps of the six states [x, ẋ, P_1, P_2, x_s, ẋ_s] with the input `u` held at
    /// the spool's input.
    fn advance_with_spool(&mut self, u: f64, h: f64, steps: u32) {
        for _ in 0..steps {
            let (s, q) = (self.state, self.spool);
            let k1 = self.derivative(&s, q[0]);
            let l1 = self.spool_derivative(&q, u);
            let q2 = axpy2(&q, 0.5 * h, &l1);
            let k2 = self.derivative(&axpy(&s, 0.5 * h, &k1), q2[0]);
            let l2 = self.spool_derivative(&q2, u);
            let q3 = axpy2(&q, 0.5 * h, &l2);
            let k3 = self.derivative(&axpy(&s, 0.5 * h, &k2), q3[0]);
            let l3 = self.spool_derivative(&q3, u);
            let q4 = axpy2(&q, h, &l3);
            let k4 = self.derivative(&axpy(&s, h, &k3), q4[0]);
            let l4 = self.spool_derivative(&q4, u);
            for i in 0..4 {
                self.state[i] = s[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            for i in 0..2 {
                self.spool[i] = q[i] + h / 6.0 * (l1[i] + 2.0 * l2[i] + 2.0 * l3[i] + l4[i]);
            }
            self.apply_end_stops();
        }
    }

    /// Advances one sample period per the timing contract: `u_prev` acts over
    /// [t_k, t_k + τ_io), `u_k` over [t_k + τ_io, t_(k+1)). The configured sub-steps are
    /// split between the two segments in proportion to their length (at least one each).
    pub fn tick(&mut self, u_prev: f64, u_k: f64, period_s: f64, io_delay_s: f64) {
        let (n1, n2) = segment_steps(self.substeps, period_s, io_delay_s);
        self.advance(u_prev, io_delay_s, n1);
        self.advance(u_k, period_s - io_delay_s, n2);
    }

    /// First segment of [`Plant::tick`] only (before command k is due).
    pub fn tick_first_segment(&mut self, u_prev: f64, period_s: f64, io_delay_s: f64) {
        let (n1, _) = segment_steps(self.substeps, period_s, io_delay_s);
        self.advance(u_prev, io_delay_s, n1);
    }

    /// Second segment of [`Plant::tick`] only (once command k is known or missed).
    pub fn tick_second_segment(&mut self, u_k: f64, period_s: f64, io_delay_s: f64) {
        let (_, n2) = segment_steps(self.substeps, period_s, io_delay_s);
        self.advance(u_k, period_s - io_delay_s, n2);
    }

    /// Forces the valve to its safe state: the emulated plant's spool is centred (0 V),
    /// which blocks both chambers of a zero-lapped valve and holds the load.
    pub fn safe_voltage_v(&self) -> f64 {
        0.0
    }
}

/// A valve command saturated at ±`limit_v`; NaN becomes 0 V, the safe state. Every
/// backend's valve saturates this way (`PlantCycle` saturates before it writes).
#[inline]
pub fn saturate_valve(u_v: f64, limit_v: f64) -> f64 {
    if u_v.is_nan() {
        0.0
    } else {
        u_v.clamp(-limit_v, limit_v)
    }
}

#[inline]
fn axpy(s: &StateVec, h: f64, k: &StateVec) -> StateVec {
    [s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3]]
}

#[inline]
fn axpy2(s: &SpoolVec, h: f64, k: &SpoolVec) -> SpoolVec {
    [s[0] + h * k[0], s[1] + h * k[1]]
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 500e-6;

    fn nominal() -> Plant {
        Plant::new(&CylinderParams::default(), &PlantParams::default(), &UncertaintyParams::default())
    }

    /// Relative error of RK4 at the default 8 sub-steps against a reference at 1024
    /// sub-steps per period (h = 0.49 µs), open loop, constant u from x = 0, P1 = P2 = Ps/2.
    fn open_loop_error(u_v: f64, substeps: u32) -> (f64, f64) {
        let mk = |n: u32| {
            Plant::new(
                &CylinderParams::default(),
                &PlantParams { substeps: n, ..Default::default() },
                &UncertaintyParams::default(),
            )
        };
        let (mut p, mut r) = (mk(substeps), mk(1024));
        let (mut ex, mut ep) = (0.0f64, 0.0f64);
        // 0.4 s: accelerates, settles at the valve's speed, stays off the end stops.
        for _ in 0..800 {
            p.tick(u_v, u_v, T, 100e-6);
            r.tick(u_v, u_v, T, 100e-6);
            let (a, b) = (p.state(), r.state());
            ex = ex.max((a[0] - b[0]).abs() / b[0].abs().max(1e-3));
            ep = ep.max((a[2] - b[2]).abs().max((a[3] - b[3]).abs()) / 5e6);
        }
        assert!(r.end_stop() == EndStop::Free && r.state()[0].abs() > 1e-3, "{:?}", r.state());
        (ex, ep)
    }

    #[test]
    fn rk4_open_loop_matches_a_fine_reference() {
        let (ex, ep) = open_loop_error(0.5, 8);
        println!("open-loop relative error at 8 sub-steps: position {ex:.3e}, pressure {ep:.3e}");
        assert!(ex < 1e-5 && ep < 1e-5, "position {ex:e}, pressure {ep:e}");
        // and the error shrinks with the step like a 4th-order method should (≥ 8× per halving)
        let (ex16, ep16) = open_loop_error(0.5, 16);
        println!("open-loop relative error at 16 sub-steps: position {ex16:.3e}, pressure {ep16:.3e}");
        assert!(ex16 < ex / 8.0 && ep16 < ep / 8.0, "{ex16:e} vs {ex:e}, {ep16:e} vs {ep:e}");
    }

    #[test]
    fn steady_velocity_matches_the_valve_equation() {
        // Constant u: at steady state Q1 = A·v (+ leakage), P1 − P2 = B·v/A.
        let mut p = nominal();
        let u = 0.5;
        for _ in 0..400 {
            p.tick(u, u, T, 0.0);
        }
        let [x, v, p1, p2] = p.state();
        let c = CylinderParams::default();
        let (q1, _) = c.valve_flows_m3_per_s(u, p1, p2);
        let (v1, _) = c.volumes_m3(x);
        let dp1 = c.bulk_modulus_pa / v1 * (-c.area_m2 * v - c.leakage_m3_per_s_pa * (p1 - p2) + q1);
        assert!(dp1.abs() < 1e3, "P1 not settled: {dp1} Pa/s");
        assert!(((p1 - p2) * c.area_m2 - 4000.0 * v).abs() < 1.0, "force balance {p1} {p2} {v}");
        assert!(v > 0.0);
    }

    #[test]
    fn end_stop_stops_the_piston_and_is_reported() {
        let mut p = nominal();
        for _ in 0..4000 {
            p.tick(5.0, 5.0, T, 0.0);
        }
        let s = p.state();
        assert_eq!(s[0], 0.04);
        assert_eq!(s[1], 0.0);
        assert_eq!(p.end_stop(), EndStop::Upper);
        // pressing against the stop builds up pressure towards P_s in chamber 1
        assert!(s[2] > 9e6, "{s:?}");
        // and reversing leaves the stop
        for _ in 0..200 {
            p.tick(-5.0, -5.0, T, 0.0);
        }
        assert!(p.state()[0] < 0.04 && p.end_stop() == EndStop::Free);
    }

    #[test]
    fn valve_saturates_and_nan_is_safe() {
        let p = nominal();
        assert_eq!(p.saturate(25.0), 10.0);
        assert_eq!(p.saturate(-25.0), -10.0);
        assert_eq!(p.saturate(f64::NAN), 0.0);
    }

    #[test]
    fn split_ticks_equal_whole_ticks() {
        let (mut a, mut b) = (nominal(), nominal());
        for k in 0..100 {
            let (u0, u1) = (0.1 * (k as f64).sin(), 0.1 * ((k + 1) as f64).sin());
            a.tick(u0, u1, T, 100e-6);
            b.tick_first_segment(u0, T, 100e-6);
            b.tick_second_segment(u1, T, 100e-6);
        }
        assert_eq!(a.state(), b.state());
        assert_eq!(segment_steps(8, T, 100e-6), (2, 7));
        assert_eq!(segment_steps(8, T, 0.0), (0, 8));
    }

    #[test]
    fn uncertainties_change_the_response() {
        let run = |u: UncertaintyParams| {
            let mut p = Plant::new(&CylinderParams::default(), &PlantParams::default(), &u);
            for k in 0..400 {
                let uk = 0.3 * (k as f64 * 0.01).sin();
                p.tick(uk, uk, T, 100e-6);
            }
            p.state()
        };
        let base = run(UncertaintyParams::default());
        let variants = [
            UncertaintyParams { viscous_friction_deviation: 0.1, ..Default::default() },
            UncertaintyParams { bulk_modulus_deviation: -0.15, ..Default::default() },
            UncertaintyParams {
                friction: FrictionParams { enabled: true, ..Default::default() },
                ..Default::default()
            },
            UncertaintyParams { leakage_extra_m3_per_s_pa: 2e-12, ..Default::default() },
            UncertaintyParams { leakage_bias_m3_per_s: 2e-7, ..Default::default() },
            UncertaintyParams { flow_gain_deviation: -0.15, ..Default::default() },
            UncertaintyParams { valve_leakage_m3_per_s_pa: 1e-12, ..Default::default() },
            UncertaintyParams { valve_overlap_v: 0.05, ..Default::default() },
            UncertaintyParams { valve_null_bias_v: 0.01, ..Default::default() },
        ];
        for v in variants {
            let s = run(v);
            assert!((s[0] - base[0]).abs() > 1e-9 || (s[2] - base[2]).abs() > 1.0, "{v:?} had no effect");
        }
    }

    #[test]
    fn friction_follows_the_stribeck_curve() {
        let f = FrictionParams { enabled: true, ..Default::default() };
        assert_eq!(f.force_n(0.0), 0.0);
        // well above v_t and v_s: Coulomb level, opposing motion
        assert!((f.force_n(0.5) + 50.0).abs() < 1e-6);
        assert!((f.force_n(-0.5) - 50.0).abs() < 1e-6);
        // at v = v_s (tanh ≈ 1): Fc + (Fs − Fc)/e
        let expect = 50.0 + 25.0 * (-1.0f64).exp();
        assert!((f.force_n(0.01) + expect * (10.0f64).tanh()).abs() < 1e-9);
    }

    fn valve_plant(u: UncertaintyParams, spool_hz: f64, substeps: u32) -> Plant {
        let mut params = PlantParams { substeps, ..Default::default() };
        params.valve.natural_frequency_hz = spool_hz;
        params.valve.damping = 0.5;
        Plant::new(&CylinderParams::default(), &params, &u)
    }

    #[test]
    fn null_leakage_and_flow_gain_follow_the_closed_form() {
        let kc = 1e-12;
        let u = UncertaintyParams { valve_leakage_m3_per_s_pa: kc, flow_gain_deviation: -0.15, ..Default::default() };
        let p = valve_plant(u, 0.0, 8);
        let (ps, kt) = (10e6f64, 1.1969e-8 * 0.85);
        let (p1, p2) = (6.5e6f64, 3.0e6f64);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1e-12);
        // at null only the four edges' laminar leaks flow
        let (q1, q2) = p.valve_flows_m3_per_s(0.0, p1, p2);
        assert!(close(q1, kc * (ps - p1) - kc * p1), "{q1}");
        assert!(close(q2, kc * p2 - kc * (ps - p2)), "{q2}");
        // the load flow at null falls by K_c·P_L about the mean pressure P_s/2
        let (pm, pl) = (5e6, 1e6);
        let (a, b) = p.valve_flows_m3_per_s(0.0, pm + pl / 2.0, pm - pl / 2.0);
        assert!(close(0.5 * (a + b), -kc * pl), "{}", 0.5 * (a + b));
        // opened: orifice (true gain k_t·(1 − 0.15)) plus the same leaks
        for uv in [2.0, -3.0] {
            let (q1, q2) = p.valve_flows_m3_per_s(uv, p1, p2);
            let (c1, c2) = if uv > 0.0 { ((ps - p1).sqrt(), p2.sqrt()) } else { (p1.sqrt(), (ps - p2).sqrt()) };
            assert!(close(q1, kt * uv * c1 + kc * (ps - 2.0 * p1)), "{uv}: {q1}");
            assert!(close(q2, kt * uv * c2 - kc * (ps - 2.0 * p2)), "{uv}: {q2}");
        }
        // blocked load (piston pressed against its upper stop) at null: eq. (2) with ẋ = 0
        // settles where the leaks balance, −C_t·P_L + K_c·(P_s − 2P_1) = 0 and
        // C_t·P_L + K_c·(P_s − 2P_2) = 0, i.e. P_1 = P_2 = P_s/2
        let mut b = valve_plant(u, 0.0, 8);
        b.set_state([0.04, 0.0, 7e6, 3e6]);
        for _ in 0..4000 {
            b.tick(0.0, 0.0, T, 0.0);
        }
        let st = b.state();
        assert!((st[2] - 5e6).abs() < 1.0 && (st[3] - 5e6).abs() < 1.0 && st[0] == 0.04, "{st:?}");
    }

    #[test]
    fn overlap_and_null_bias_shape_the_opening() {
        let u = UncertaintyParams { valve_overlap_v: 0.2, valve_null_bias_v: 0.05, ..Default::default() };
        let p = valve_plant(u, 0.0, 8);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-15;
        // the dead band is |x_s + u_0| ≤ u_d: −0.25 ..= 0.15 V
        for x in [-0.25, -0.1, 0.0, 0.1, 0.15] {
            assert_eq!(p.opening_v(x), 0.0, "{x}");
            assert_eq!(p.valve_flows_m3_per_s(x, 6e6, 4e6), (0.0, 0.0), "{x}");
        }
        assert!(close(p.opening_v(1.0), 0.85) && close(p.opening_v(-1.0), -0.75));
        // and outside it the flows are eq. (5) at the shifted, shrunk opening
        let c = CylinderParams::default();
        assert_eq!(p.valve_flows_m3_per_s(1.0, 6e6, 4e6), c.valve_flows_m3_per_s(1.0 + 0.05 - 0.2, 6e6, 4e6));
        // all zero: the opening is the spool position itself
        assert_eq!(nominal().opening_v(0.123), 0.123);
    }

    #[test]
    fn spool_step_response_matches_the_second_order_closed_form() {
        // f_n = 200 Hz, ζ = 0.5, step of 1 V from rest; piston held far from the stops
        let mut p = valve_plant(UncertaintyParams::default(), 200.0, 8);
        assert!(p.has_spool_dynamics());
        let (w, z) = (2.0 * std::f64::consts::PI * 200.0, 0.5f64);
        let wd = w * (1.0 - z * z).sqrt();
        let mut worst = 0.0f64;
        for k in 1..=40 {
            p.tick(1.0, 1.0, T, 100e-6);
            let t = k as f64 * T;
            let exact = 1.0 - (-z * w * t).exp() * ((wd * t).cos() + z / (1.0 - z * z).sqrt() * (wd * t).sin());
            worst = worst.max((p.spool()[0] - exact).abs());
        }
        println!("spool step response: max error {worst:.2e} V");
        assert!(worst < 1e-5, "{worst:e}");
        // the overshoot of a ζ = 0.5 second order, e^(−πζ/√(1−ζ²)) = 16.3 %, was reached
        let mut q = valve_plant(UncertaintyParams::default(), 200.0, 64);
        let peak = (0..40).map(|_| {
            q.tick(1.0, 1.0, T, 0.0);
            q.spool()[0]
        });
        let peak = peak.fold(0.0, f64::max);
        assert!((peak - 1.0 - (-std::f64::consts::PI * z / (1.0 - z * z).sqrt()).exp()).abs() < 2e-3, "{peak}");
    }

    #[test]
    fn rk4_with_spool_states_converges_at_fourth_order() {
        let run = |n: u32| {
            let mut p = valve_plant(UncertaintyParams::default(), 300.0, n);
            for k in 0..400 {
                let u = 0.5 * (k as f64 * 0.02).sin();
                p.tick(u, u, T, 100e-6);
            }
            (p.state(), p.spool())
        };
        let (r, rq) = run(1024);
        let err = |n: u32| {
            let (s, q) = run(n);
            ((s[0] - r[0]).abs() / r[0].abs().max(1e-3)).max((s[2] - r[2]).abs() / 5e6).max((q[0] - rq[0]).abs())
        };
        let (e8, e16) = (err(8), err(16));
        println!("RK4 with spool states: error {e8:.2e} at 8, {e16:.2e} at 16 sub-steps");
        assert!(e8 < 1e-5, "{e8:e}");
        assert!(e16 < e8 / 8.0, "{e16:e} vs {e8:e}");
    }

    #[test]
    fn a_static_valve_with_zero_errors_is_bit_identical_to_eq5() {
        // the default plant and one built with every new term explicitly at zero
        let mut a = nominal();
        let mut b = valve_plant(UncertaintyParams::default(), 0.0, 8);
        let mut c = nominal();
        for k in 0..500 {
            let u = 0.3 * (k as f64 * 0.01).sin();
            a.tick(u, u, T, 100e-6);
            b.tick(u, u, T, 100e-6);
            c.tick(u, u, T, 100e-6);
        }
        assert_eq!(a.state(), b.state());
        assert_eq!(a.state(), c.state());
        assert_eq!(a.spool(), [0.0, 0.0]);
    }
}
