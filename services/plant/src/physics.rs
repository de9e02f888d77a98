//! The plant's state equations (1)–(5) and their fixed-step RK4 integration.
use hil_model::{CylinderParams, EndStop};

use crate::params::{FrictionParams, PlantParams, UncertaintyParams};

/// State [x_p, ẋ_p, P_1, P_2] in m, m/s, Pa, Pa.
pub type StateVec = [f64; 4];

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
        }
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
        self.state.iter().all(|v| v.is_finite())
    }

    /// Valve input after saturation at ±u_max (NaN is mapped to 0 V, the safe state).
    #[inline]
    pub fn saturate(&self, u_v: f64) -> f64 {
        if u_v.is_nan() {
            0.0
        } else {
            u_v.clamp(-self.valve_limit_v, self.valve_limit_v)
        }
    }

    /// Time derivative of the state for valve input `u_v` (already saturated).
    #[inline]
    pub fn derivative(&self, s: &StateVec, u_v: f64) -> StateVec {
        let c = &self.cyl;
        let [x, v, p1, p2] = *s;
        let (v1, v2) = c.volumes_m3(x);
        let (q1, q2) = c.valve_flows_m3_per_s(u_v, p1, p2);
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

/// Sub-steps of the [t_k, t_k+τ) and [t_k+τ, t_(k+1)) segments.
pub fn segment_steps(substeps: u32, period_s: f64, io_delay_s: f64) -> (u32, u32) {
    if io_delay_s <= 0.0 {
        return (0, substeps.max(1));
    }
    let n1 = ((substeps as f64 * io_delay_s / period_s).ceil() as u32).max(1);
    let n2 = ((substeps as f64 * (period_s - io_delay_s) / period_s).ceil() as u32).max(1);
    (n1, n2)
}

#[inline]
fn axpy(s: &StateVec, h: f64, k: &StateVec) -> StateVec {
    [s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3]]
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
}
