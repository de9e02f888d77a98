//! Excitation profiles for frequency responses: a sine, stepped sines and a logarithmic
//! chirp, each switched on and off by a C³ ramp so x_d is C³ everywhere (Assumption 1) and
//! CIRC's α̇ terms stay bounded at the switch.
//!
//! The ramp is the septic smoothstep w(s) = 35s⁴ − 84s⁵ + 70s⁶ − 20s⁷ on s ∈ [0, 1]:
//! w' = 140·s³(1 − s)³, so w', w'' and w''' vanish at both ends. A profile is
//! x_d = w·g for a smooth g (offset + a·sin φ); its derivatives follow by Leibniz's rule.
use core::f64::consts::PI;

use crate::{ChirpParams, Segment, SetpointState, SineParams, SinestreamParams};

/// w(s) and its first three derivatives in s, clamped to 0 below s = 0 and 1 above s = 1.
pub fn smoothstep7(s: f64) -> [f64; 4] {
    if s <= 0.0 {
        return [0.0; 4];
    }
    if s >= 1.0 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    let r = 1.0 - s;
    let w = s.powi(4) * (35.0 - 84.0 * s + 70.0 * s * s - 20.0 * s * s * s);
    let w1 = 140.0 * (s * r).powi(3);
    let w2 = 420.0 * (s * r).powi(2) * (1.0 - 2.0 * s);
    let w3 = 840.0 * s * r * ((1.0 - 2.0 * s).powi(2) - s * r);
    [w, w1, w2, w3]
}

/// The ramp up over [t0, t0 + len] in time t: w and its time derivatives.
pub(crate) fn ramp_up(t: f64, t0: f64, len: f64) -> [f64; 4] {
    let [w, w1, w2, w3] = smoothstep7((t - t0) / len);
    [w, w1 / len, w2 / (len * len), w3 / (len * len * len)]
}

/// The ramp down over [t0, t0 + len]: 1 − ramp_up.
fn ramp_down(t: f64, t0: f64, len: f64) -> [f64; 4] {
    let [w, w1, w2, w3] = ramp_up(t, t0, len);
    [1.0 - w, -w1, -w2, -w3]
}

/// The product of two functions given with three derivatives each (Leibniz).
pub(crate) fn product(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0],
        a[1] * b[0] + a[0] * b[1],
        a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2],
        a[3] * b[0] + 3.0 * a[2] * b[1] + 3.0 * a[1] * b[2] + a[0] * b[3],
    ]
}

/// a·sin(ω·τ) and its derivatives in τ.
fn sine(a: f64, omega: f64, tau: f64) -> [f64; 4] {
    let (s, c) = (omega * tau).sin_cos();
    [a * s, a * omega * c, -a * omega * omega * s, -a * omega * omega * omega * c]
}

pub(crate) fn state(x: [f64; 4]) -> SetpointState {
    SetpointState { position_m: x[0], velocity_m_per_s: x[1], acceleration_m_per_s2: x[2], jerk_m_per_s3: x[3] }
}

fn add(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]]
}

/// `kind = "sine"`: x_d = w(t)·(offset + a·sin 2πft).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sine {
    p: SineParams,
}

impl Sine {
    /// The profile of `p`.
    pub fn new(p: &SineParams) -> Self {
        Self { p: *p }
    }

    /// Its parameters.
    pub fn params(&self) -> &SineParams {
        &self.p
    }

    /// The setpoint at time `t_s` ≥ 0.
    pub fn at(&self, t_s: f64) -> SetpointState {
        let p = &self.p;
        let w = ramp_up(t_s, 0.0, p.onset_periods / p.frequency_hz);
        let mut g = sine(p.amplitude_m, 2.0 * PI * p.frequency_hz, t_s);
        g[0] += p.offset_m;
        state(product(w, g))
    }
}

/// `kind = "sinestream"`: the segments of [`SinestreamParams::segments`] one after another,
/// each a·sin(2πf·τ) from its own start, ramped in and out; the offset ramped in once.
#[derive(Debug, Clone, PartialEq)]
pub struct Sinestream {
    offset_m: f64,
    period_s: f64,
    segments: Vec<Segment>,
}

impl Sinestream {
    /// The profile of `p` at sample period `period_s`.
    pub fn new(p: &SinestreamParams, period_s: f64) -> Self {
        Self { offset_m: p.offset_m, period_s, segments: p.segments(period_s) }
    }

    /// The plan it plays.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// The setpoint at tick `k` (random access).
    pub fn at(&self, k: u64) -> SetpointState {
        self.at_time(k as f64 * self.period_s)
    }

    /// The setpoint at time `t` ≥ 0 (between ticks too).
    pub fn at_time(&self, t: f64) -> SetpointState {
        let mut x = [0.0; 4];
        if let Some(first) = self.segments.first() {
            let w = ramp_up(t, 0.0, first.ramp_ticks as f64 * self.period_s);
            x = product(w, [self.offset_m, 0.0, 0.0, 0.0]);
        }
        let at = |tick: u64| tick as f64 * self.period_s;
        let i = self.segments.partition_point(|s| at(s.end_tick) <= t);
        if let Some(s) = self.segments.get(i).filter(|s| at(s.start_tick) <= t) {
            let tau = t - at(s.start_tick);
            let ramp = s.ramp_ticks as f64 * self.period_s;
            let out_at = (s.ramp_out_tick() - s.start_tick) as f64 * self.period_s;
            let w = if tau < out_at { ramp_up(tau, 0.0, ramp) } else { ramp_down(tau, out_at, ramp) };
            x = add(x, product(w, sine(s.amplitude_m, 2.0 * PI * s.frequency_hz, tau)));
        }
        state(x)
    }
}

/// `kind = "chirp"`: x_d = offset·w_lead + w(t)·a·sin φ(t) with φ = 2π·f_0·L·(e^(t/L) − 1)
/// from the end of the lead, so f(t) = f_0·e^(t/L) runs from f_0 to f_1 over `sweep_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chirp {
    p: ChirpParams,
}

impl Chirp {
    /// The profile of `p`.
    pub fn new(p: &ChirpParams) -> Self {
        Self { p: *p }
    }

    /// The setpoint at time `t_s` ≥ 0.
    pub fn at(&self, t_s: f64) -> SetpointState {
        let p = &self.p;
        let lead = if p.offset_m != 0.0 {
            product(ramp_up(t_s, 0.0, p.lead_s.max(1e-12)), [p.offset_m, 0.0, 0.0, 0.0])
        } else {
            [0.0; 4]
        };
        let t = t_s - p.lead_s;
        if t <= 0.0 || t >= p.sweep_s {
            return state(lead);
        }
        let (t_in, t_out) = (p.onset_periods / p.from_hz, p.onset_periods / p.to_hz);
        let w = if t < p.sweep_s - t_out { ramp_up(t, 0.0, t_in) } else { ramp_down(t, p.sweep_s - t_out, t_out) };
        let l = p.log_rate_s();
        let e = (t / l).exp();
        let phi = 2.0 * PI * p.from_hz * l * (e - 1.0);
        let d1 = 2.0 * PI * p.from_hz * e;
        let (d2, d3) = (d1 / l, d1 / (l * l));
        let (s, c) = phi.sin_cos();
        let a = p.amplitude_m;
        let g = [a * s, a * c * d1, a * (-s * d1 * d1 + c * d2), a * (-c * d1 * d1 * d1 - 3.0 * s * d1 * d2 + c * d3)];
        state(add(lead, product(w, g)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 500e-6;

    fn stream() -> SinestreamParams {
        SinestreamParams {
            offset_m: 0.002,
            amplitude_m: 0.001,
            frequencies_hz: vec![1.0, 7.3, 40.0],
            amplitudes_m: vec![],
            onset_periods: 2.0,
            settle_periods: 3.0,
            settle_s: 0.1,
            measure_periods: 4,
            measure_s: 0.25,
        }
    }

    /// Central differences of each derivative against the next one, and the whole
    /// profile continuous: sampled at a fine step, no jump in x_d … x_d''' anywhere.
    /// `scale`: bounds of |x_d| up to the third derivative, and of the fourth.
    fn assert_c3(f: impl Fn(f64) -> SetpointState, t_end: f64, scale: [f64; 5]) {
        let h = 1e-6;
        let v = |s: SetpointState| [s.position_m, s.velocity_m_per_s, s.acceleration_m_per_s2, s.jerk_m_per_s3];
        let mut t = h;
        let step = t_end / 20_000.0;
        let mut prev = v(f(0.0));
        while t < t_end {
            let (m, q, x) = (v(f(t - h)), v(f(t + h)), v(f(t)));
            for d in 0..3 {
                let fd = (q[d] - m[d]) / (2.0 * h);
                assert!((fd - x[d + 1]).abs() <= 1e-4 * scale[d + 1], "t = {t}: d{} {fd} vs {}", d + 1, x[d + 1]);
            }
            for d in 0..4 {
                assert!(
                    (x[d] - prev[d]).abs() <= 1.5 * scale[d + 1] * step,
                    "t = {t}: derivative {d} jumps {} → {}",
                    prev[d],
                    x[d]
                );
            }
            prev = x;
            t += step;
        }
    }

    #[test]
    fn the_ramp_is_c3_with_flat_ends() {
        assert_eq!(smoothstep7(0.0), [0.0; 4]);
        assert_eq!(smoothstep7(1.0), [1.0, 0.0, 0.0, 0.0]);
        for &s in &[1e-9, 1.0 - 1e-9] {
            let w = smoothstep7(s);
            assert!(w[1].abs() < 1e-20 && w[2].abs() < 1e-12 && w[3].abs() < 1e-6, "{s}: {w:?}");
        }
        assert!((smoothstep7(0.5)[0] - 0.5).abs() < 1e-15);
    }

    #[test]
    fn a_sine_starts_at_rest_and_is_c3() {
        let p = SineParams { offset_m: 0.001, amplitude_m: 0.001, frequency_hz: 5.0, onset_periods: 2.0 };
        let s = Sine::new(&p);
        assert_eq!(s.at(0.0), SetpointState::default());
        let w = 2.0 * PI * 5.0;
        assert_c3(|t| s.at(t), 1.0, [0.002, 0.003 * w, 0.003 * w * w, 0.003 * w.powi(3), 0.003 * w.powi(4)]);
        // after the onset: exactly offset + a·sin ωt
        let t = 0.9;
        assert!((s.at(t).position_m - (0.001 + 0.001 * (w * t).sin())).abs() < 1e-15);
    }

    #[test]
    fn a_sinestream_plays_each_segment_whole_and_is_c3() {
        let p = stream();
        let g = Sinestream::new(&p, T);
        let segs = g.segments();
        assert_eq!(segs.len(), 3);
        for (s, f) in segs.iter().zip(&p.frequencies_hz) {
            // whole periods in whole samples, close to the asked frequency
            assert!(((s.measure_ticks as f64 * T * s.frequency_hz) - s.measure_periods as f64).abs() < 1e-9);
            assert!((s.frequency_hz / f - 1.0).abs() < 0.5 / s.measure_ticks as f64 * s.measure_periods as f64 + 1e-12);
            assert!(s.measure_periods >= 4 && s.measure_ticks as f64 * T >= 0.25 - 1e-9);
            // the measurement is at full amplitude about the offset
            for k in s.measure_start_tick..s.ramp_out_tick() {
                let tau = (k - s.start_tick) as f64 * T;
                let want = 0.002 + s.amplitude_m * (2.0 * PI * s.frequency_hz * tau).sin();
                assert!((g.at(k).position_m - want).abs() < 1e-12, "tick {k}");
            }
        }
        assert_eq!(segs[1].start_tick, segs[0].end_tick);
        let w = 2.0 * PI * 40.0;
        let end = segs[2].end_tick as f64 * T;
        assert_c3(|t| g.at_time(t), end + 0.1, [0.003, 0.003 * w, 0.003 * w * w, 0.003 * w.powi(3), 0.003 * w.powi(4)]);
        // at rest at the offset after the last segment
        let last = g.at(segs[2].end_tick + 10);
        assert_eq!(last, SetpointState { position_m: 0.002, ..Default::default() });
    }

    #[test]
    fn a_chirp_sweeps_from_f0_to_f1_and_is_c3() {
        let p = ChirpParams {
            offset_m: 0.0,
            amplitude_m: 0.001,
            from_hz: 1.0,
            to_hz: 20.0,
            sweep_s: 4.0,
            onset_periods: 2.0,
            lead_s: 0.0,
            tail_s: 0.5,
        };
        let c = Chirp::new(&p);
        let w = 2.0 * PI * 20.0;
        assert_c3(|t| c.at(t), 4.6, [0.001, 0.003 * w, 0.003 * w * w, 0.003 * w.powi(3), 0.003 * w.powi(4)]);
        assert_eq!(c.at(0.0), SetpointState::default());
        assert_eq!(c.at(4.2), SetpointState::default());
        // the instantaneous frequency at mid-sweep: f_0·√(f_1/f_0)
        let l = p.log_rate_s();
        let f_mid = p.from_hz * (2.0 / l).exp();
        assert!((f_mid - 20f64.sqrt()).abs() < 1e-12);
    }
}
