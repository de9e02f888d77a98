//! A periodic profile (arctan-sine, sine) changed while it runs (`hil tune`), C³ through the
//! change (Assumption 1).
//!
//! Both profiles are x_d = e(t)·(O + A·F(φ)) with an envelope e fixed from tick 0 (the
//! arctan-sine's (1 − e^(−t))/(π/4), the sine's onset ramp), offset O, amplitude A and
//! F = atan∘sin or sin of the phase φ. A change at t_0 does not crossfade two signals (whose
//! phases would drift apart): it moves O, A and the frequency ω themselves from the old to
//! the new values over the blend time L with the septic smoothstep w(s), s = (t − t_0)/L:
//!
//! O(t) = O_0 + ΔO·w, A(t) = A_0 + ΔA·w, φ(t) = θ_0 + ω_0·t + Δω·L·W(s), W = ∫₀ˢ w,
//!
//! so φ̇ = ω_0 + Δω·w runs from the old frequency to the new one. w', w'' and w''' vanish at
//! both ends, so x_d … x_d''' are continuous at t_0 and t_0 + L, and after the blend x_d is
//! exactly the new profile with phase θ_1 = θ_0 − Δω·(t_0 + L/2) (W(1) = 1/2).
//!
//! **Blend time.** L is one period of the lower of the two frequencies, in whole ticks
//! (rounded up): the change spreads over a full cycle. The terms the blend adds are then
//! small against the profile's own: (ΔO + ΔA)·w'/L ≤ 2.19·(|ΔO| + |ΔA|)·f_min to the speed, and A·F'·Δω·w'/L
//! ≤ 2.19·A·|Δω|·f_min to φ̈'s share of the acceleration.
//!
//! **Determinism.** Everything is a function of the old and new parameters and the tick the
//! change takes effect at, never of when it was asked for: the same change at the same
//! tick gives bit-identical setpoints (`hil replay --closed-loop`).
use core::f64::consts::{FRAC_PI_4, TAU};

use crate::sine::{product, ramp_up, smoothstep7, state};
use crate::{ArctanSine, SetpointState, Sine};

/// The profile's waveform and envelope, fixed for the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// a·atan(sin φ)·(1 − e^(−t))/(π/4).
    ArctanSine,
    /// w_onset(t)·(O + a·sin φ), the onset ramp over `onset_s` from t = 0.
    Sine {
        /// Length of the onset ramp.
        onset_s: f64,
    },
}

/// The parameters of one periodic profile in phase form: φ = ω·t + θ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wave {
    /// O (0 for the arctan-sine).
    pub offset_m: f64,
    /// A.
    pub amplitude_m: f64,
    /// ω = 2πf.
    pub omega: f64,
    /// θ, in [0, 2π).
    pub phase: f64,
}

/// What ran before a change: the profile as built at tick 0, or the result of an earlier
/// change (bit for bit what it generated, so ticks before the change are unchanged).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Before {
    /// The scenario's arctan-sine.
    ArctanSine(ArctanSine),
    /// The scenario's sine.
    Sine(Sine),
    /// The new profile of an earlier change, after its blend.
    Wave(Wave),
}

/// A change of a periodic profile from tick `from`: before it the old profile, then the
/// blend over `len` ticks, then the new profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blend {
    shape: Shape,
    before: Before,
    old: Wave,
    new: Wave,
    from: u64,
    len: u64,
    period_s: f64,
}

impl Blend {
    /// The change from `old` (what `before` generates, in phase form) to `new` (phase
    /// ignored: matched at `from`) at tick `from`, with sample period `period_s`.
    pub fn new(shape: Shape, before: Before, old: Wave, new: Wave, from: u64, period_s: f64) -> Self {
        let f_min = old.omega.min(new.omega) / TAU;
        let len = ((1.0 / (f_min * period_s)) - 1e-9).ceil().max(1.0) as u64;
        let (t0, l) = (from as f64 * period_s, len as f64 * period_s);
        let d_omega = new.omega - old.omega;
        let phase = (old.phase - d_omega * (t0 + 0.5 * l)).rem_euclid(TAU);
        Self { shape, before, old, new: Wave { phase, ..new }, from, len, period_s }
    }

    /// The first tick of the new profile (the blend's end).
    pub fn settled_tick(&self) -> u64 {
        self.from + self.len
    }

    /// The first tick of the blend.
    pub fn from_tick(&self) -> u64 {
        self.from
    }

    /// The new profile (its phase matched to the change).
    pub fn new_wave(&self) -> Wave {
        self.new
    }

    /// The sample period.
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// The profile's shape.
    pub fn shape(&self) -> Shape {
        self.shape
    }

    /// The setpoint at tick `k` (random access).
    pub fn at(&self, k: u64) -> SetpointState {
        let t = k as f64 * self.period_s;
        if k < self.from {
            return match self.before {
                Before::ArctanSine(a) => a.at(t),
                Before::Sine(s) => s.at(t),
                Before::Wave(w) => wave_at(self.shape, &w, t),
            };
        }
        if k >= self.from + self.len {
            return wave_at(self.shape, &self.new, t);
        }
        let l = self.len as f64 * self.period_s;
        let s = (k - self.from) as f64 / self.len as f64;
        let [w, w1, w2, w3] = smoothstep7(s);
        let (d1, d2, d3) = (w1 / l, w2 / (l * l), w3 / (l * l * l));
        let (o, n) = (&self.old, &self.new);
        let moved = |a: f64, b: f64| {
            let d = b - a;
            [a + d * w, d * d1, d * d2, d * d3]
        };
        let d_omega = n.omega - o.omega;
        let big_w = s.powi(5) * (7.0 - 14.0 * s + 10.0 * s * s - 2.5 * s * s * s);
        let phi = [o.phase + o.omega * t + d_omega * l * big_w, o.omega + d_omega * w, d_omega * d1, d_omega * d2];
        compose(self.shape, t, moved(o.offset_m, n.offset_m), moved(o.amplitude_m, n.amplitude_m), phi)
    }
}

/// A settled wave at time t.
pub fn wave_at(shape: Shape, w: &Wave, t: f64) -> SetpointState {
    let phi = [w.phase + w.omega * t, w.omega, 0.0, 0.0];
    compose(shape, t, [w.offset_m, 0.0, 0.0, 0.0], [w.amplitude_m, 0.0, 0.0, 0.0], phi)
}

/// e(t)·(O + A·F(φ)) and its three derivatives, from those of O, A and φ.
fn compose(shape: Shape, t: f64, o: [f64; 4], a: [f64; 4], phi: [f64; 4]) -> SetpointState {
    let (s, c) = phi[0].sin_cos();
    // F and its derivatives in φ
    let f = match shape {
        Shape::ArctanSine => {
            let g = 1.0 + s * s;
            [
                s.atan(),
                c / g,
                -s / g - 2.0 * s * c * c / (g * g),
                -c / g + 2.0 * s * s * c / (g * g) - 2.0 * (c * c * c - 2.0 * s * s * c) / (g * g)
                    + 8.0 * s * s * c * c * c / (g * g * g),
            ]
        }
        Shape::Sine { .. } => [s, c, -s, -c],
    };
    // F(φ(t)) in t (Faà di Bruno)
    let (p1, p2, p3) = (phi[1], phi[2], phi[3]);
    let fp = [f[0], f[1] * p1, f[2] * p1 * p1 + f[1] * p2, f[3] * p1 * p1 * p1 + 3.0 * f[2] * p1 * p2 + f[1] * p3];
    let af = product(a, fp);
    let inner = [o[0] + af[0], o[1] + af[1], o[2] + af[2], o[3] + af[3]];
    let envelope = match shape {
        Shape::ArctanSine => {
            let e = (-t).exp() / FRAC_PI_4;
            [1.0 / FRAC_PI_4 - e, e, -e, e]
        }
        Shape::Sine { onset_s } => ramp_up(t, 0.0, onset_s),
    };
    state(product(envelope, inner))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SineParams;

    const T: f64 = 500e-6;

    fn v(s: SetpointState) -> [f64; 4] {
        [s.position_m, s.velocity_m_per_s, s.acceleration_m_per_s2, s.jerk_m_per_s3]
    }

    /// Over ticks `range` of `at`: each derivative matches the central difference of the one
    /// below it (the signal has that derivative: no jump), and no signal steps between two
    /// ticks by more than `rate[d]`·T (a bound on its own derivative).
    fn assert_c3(at: impl Fn(u64) -> SetpointState, range: core::ops::Range<u64>, rate: [f64; 4]) {
        let mut prev = v(at(range.start - 1));
        for k in range {
            let (m, x, q) = (v(at(k - 1)), v(at(k)), v(at(k + 1)));
            for d in 0..3 {
                let fd = (q[d] - m[d]) / (2.0 * T);
                // the central difference's error: h²/6 times the next-but-one derivative
                let tol = rate[d + 1] * T + 1e-9 * rate[d];
                assert!((fd - x[d + 1]).abs() <= tol, "tick {k}: d{} {fd} vs {}", d + 1, x[d + 1]);
            }
            for d in 0..4 {
                assert!((x[d] - prev[d]).abs() <= rate[d] * T, "tick {k}: signal {d} steps {} → {}", prev[d], x[d]);
            }
            prev = x;
        }
    }

    #[test]
    fn an_arctan_sine_changes_amplitude_and_frequency_c3_and_then_is_the_new_profile() {
        let (a0, f0, a1, f1) = (0.02, 0.5, 0.015, 1.0);
        let old = ArctanSine::new(a0, f0);
        let from = 7_321;
        let w0 = Wave { offset_m: 0.0, amplitude_m: a0, omega: TAU * f0, phase: 0.0 };
        let w1 = Wave { offset_m: 0.0, amplitude_m: a1, omega: TAU * f1, phase: 0.0 };
        let b = Blend::new(Shape::ArctanSine, Before::ArctanSine(old), w0, w1, from, T);
        assert_eq!(b.settled_tick(), from + 4000, "one period of 0.5 Hz");
        for k in [0, 1, 5000, from - 1] {
            assert_eq!(b.at(k), old.at(k as f64 * T), "tick {k}: the old profile, bit for bit");
        }
        // the settled wave is the arctan-sine itself (θ = 0: the old one)
        for k in [100, 3_000, from] {
            let (x, y) = (v(wave_at(Shape::ArctanSine, &w0, k as f64 * T)), v(old.at(k as f64 * T)));
            for d in 0..4 {
                assert!((x[d] - y[d]).abs() <= 1e-12 * 0.02 * (TAU * 0.5f64 * 4.0).powi(d as i32), "{k}: {x:?} {y:?}");
            }
        }
        // bounds of the derivatives up to the 4th: those of the larger, faster profile
        // (|F^(n)| ≤ 1, 2, 4, 8 for F = atan∘sin), doubled for the blend's own terms
        let (k, w) = (2.0 * a0 / FRAC_PI_4, TAU * f1);
        let rate = [k * w, 2.0 * k * w * w, 4.0 * k * w.powi(3), 8.0 * k * w.powi(4)];
        assert_c3(|k| b.at(k), from - 50..b.settled_tick() + 50, rate);
        // after the blend: exactly the new profile, a phase-shifted arctan-sine of (a1, f1)
        let shifted = |k: u64| {
            let t = k as f64 * T;
            let n = b.new_wave();
            a1 / FRAC_PI_4 * (n.omega * t + n.phase).sin().atan() * (1.0 - (-t).exp())
        };
        for k in b.settled_tick()..b.settled_tick() + 4000 {
            assert_eq!(b.at(k), wave_at(Shape::ArctanSine, &b.new_wave(), k as f64 * T));
            assert!((b.at(k).position_m - shifted(k)).abs() < 1e-15, "tick {k}");
        }
        let peak = (b.settled_tick()..b.settled_tick() + 2000).map(|k| b.at(k).position_m.abs()).fold(0.0, f64::max);
        assert!((peak - a1).abs() < 0.01 * a1, "the new amplitude (the envelope still 0.4 % short): {peak}");
        // the blend stays within the larger profile's reach
        let most = (from..b.settled_tick()).map(|k| b.at(k).position_m.abs()).fold(0.0, f64::max);
        assert!(most <= a0 + 1e-12, "{most}");
    }

    #[test]
    fn a_sine_changes_offset_amplitude_and_frequency_c3() {
        let p = SineParams { offset_m: 0.001, amplitude_m: 0.002, frequency_hz: 5.0, onset_periods: 2.0 };
        let old = Sine::new(&p);
        let shape = Shape::Sine { onset_s: 0.4 };
        let w0 = Wave { offset_m: 0.001, amplitude_m: 0.002, omega: TAU * 5.0, phase: 0.0 };
        let w1 = Wave { offset_m: -0.002, amplitude_m: 0.001, omega: TAU * 3.0, phase: 0.0 };
        // a change during the onset keeps the onset ramp
        for from in [500, 3_001] {
            let b = Blend::new(shape, Before::Sine(old), w0, w1, from, T);
            assert_eq!(b.settled_tick(), from + 667, "one period of 3 Hz, whole ticks");
            assert_eq!(b.at(from - 1), old.at((from - 1) as f64 * T));
            let w = TAU * 5.0;
            let rate = [0.01 * w, 0.01 * w * w, 0.01 * w.powi(3), 0.01 * w.powi(4)];
            assert_c3(|k| b.at(k), from - 20..b.settled_tick() + 20, rate);
            let n = b.new_wave();
            for k in b.settled_tick()..b.settled_tick() + 1000 {
                let t = k as f64 * T;
                let want = -0.002 + 0.001 * (n.omega * t + n.phase).sin();
                assert!((b.at(k).position_m - want).abs() < 1e-15, "tick {k}");
            }
        }
    }

    #[test]
    fn the_same_change_at_the_same_tick_is_bit_identical_and_an_unchanged_wave_stays() {
        let w0 = Wave { offset_m: 0.0, amplitude_m: 0.02, omega: TAU * 0.5, phase: 0.0 };
        let old = ArctanSine::new(0.02, 0.5);
        let w1 = Wave { amplitude_m: 0.01, ..w0 };
        let a = Blend::new(Shape::ArctanSine, Before::ArctanSine(old), w0, w1, 12_345, T);
        let b = Blend::new(Shape::ArctanSine, Before::ArctanSine(old), w0, w1, 12_345, T);
        for k in 12_000..20_000 {
            assert_eq!(a.at(k), b.at(k));
        }
        // the same frequency: the phase carries over unchanged
        assert_eq!(a.new_wave().phase, 0.0);
    }
}
