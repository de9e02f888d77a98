//! The box filter that makes a jerk-limited Ruckig motion jerk-continuous (Assumption 1).
//!
//! **Construction.** The smoothed setpoint is the raw motion x convolved with a unit-area box
//! of width τ_s = N·T:
//!
//! x_s(t) = (1/τ_s)·∫_{t−τ_s}^{t} x dt, so x_s^(n)(t) = (x^(n−1)(t) − x^(n−1)(t − τ_s))/τ_s
//! for n = 1 … 4.
//!
//! The raw motion is C² with bounded, piecewise-constant jerk (Ruckig), and before t = 0 it is
//! at rest at its start. Hence:
//! * x_s is C³: x_s''' = (a(t) − a(t − τ_s))/τ_s is continuous because a is; the snap
//!   (j(t) − j(t − τ_s))/τ_s is bounded by 2·j_max/τ_s (piecewise constant).
//! * every limit still holds: v_s, a_s, j_s are window means of v, a, j, so
//!   |v_s| ≤ v_max, |a_s| ≤ a_max, |j_s| ≤ j_max, and x_s stays inside the stroke.
//! * between two ticks x_s''' changes by at most 2·j_max·T/τ_s (two jerk-bounded changes of
//!   a over one period, divided by τ_s) instead of stepping by up to 2·j_max, so CIRC's
//!   feed-forward α̇_2c (eq. 15) and with it u (eq. 16) no longer step.
//! * a target reached at rest at t_f is reached by x_s at t_f + τ_s, and then held exactly.
//!
//! **Exactness at the ticks.** With τ_s a whole number N of periods, t − τ_s is a tick, so
//! v_s, a_s and j_s are exact differences of raw samples kept in a ring. x_s needs
//! ∫ x over each period: the caller supplies it exactly, split at the profile's phase
//! boundaries so that each piece is one cubic (Simpson's rule is exact on it). Only
//! floating-point rounding remains. The ring holds N + 1 samples and N period means,
//! allocated at construction: nothing allocates per tick.

use crate::SetpointState;

/// One raw sample at a tick: x, ẋ, ẍ.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Raw {
    x: f64,
    v: f64,
    a: f64,
}

/// The moving-average state over the last N periods.
#[derive(Debug, Clone)]
pub struct BoxSmoother {
    /// Raw samples k − N … k, oldest at `head` (ring of N + 1).
    samples: Vec<Raw>,
    /// Mean of x over each of the last N periods (ring of N, oldest at `head_mean`).
    means: Vec<f64>,
    head: usize,
    head_mean: usize,
    /// τ_s = N·T.
    width_s: f64,
}

impl BoxSmoother {
    /// A smoother over `periods` ≥ 1 periods of `period_s`, with the raw motion at rest at
    /// `start_m` for all t ≤ 0.
    pub fn new(periods: usize, period_s: f64, start_m: f64) -> Self {
        assert!(periods >= 1, "a box of at least one period");
        Self {
            samples: vec![Raw { x: start_m, v: 0.0, a: 0.0 }; periods + 1],
            means: vec![start_m; periods],
            head: 0,
            head_mean: 0,
            width_s: periods as f64 * period_s,
        }
    }

    /// τ_s in seconds.
    pub fn width_s(&self) -> f64 {
        self.width_s
    }

    /// The smoothed setpoint at the newest tick (at tick 0: the start, at rest).
    pub fn output(&self) -> SetpointState {
        let n = self.means.len();
        let newest = self.samples[(self.head + n) % (n + 1)];
        let oldest = self.samples[self.head];
        // x_s = x_k − mean(x_k − m_i): exactly x_k when the last N periods held x_k still
        let deficit: f64 = self.means.iter().map(|m| newest.x - m).sum::<f64>() / n as f64;
        SetpointState {
            position_m: newest.x - deficit,
            velocity_m_per_s: (newest.x - oldest.x) / self.width_s,
            acceleration_m_per_s2: (newest.v - oldest.v) / self.width_s,
            jerk_m_per_s3: (newest.a - oldest.a) / self.width_s,
        }
    }

    /// Takes the raw sample of the next tick and the mean of x over the period that ended
    /// there, and returns the smoothed setpoint of that tick.
    pub fn push(&mut self, raw: &SetpointState, period_mean_m: f64) -> SetpointState {
        let n = self.means.len();
        self.samples[self.head] = Raw { x: raw.position_m, v: raw.velocity_m_per_s, a: raw.acceleration_m_per_s2 };
        self.head = (self.head + 1) % (n + 1);
        self.means[self.head_mean] = period_mean_m;
        self.head_mean = (self.head_mean + 1) % n;
        self.output()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_value_is_reproduced_exactly_and_a_cubic_is_averaged_exactly() {
        let t = 0.5e-3;
        let mut s = BoxSmoother::new(3, t, 0.0123);
        assert_eq!(s.output(), SetpointState { position_m: 0.0123, ..Default::default() });
        for _ in 0..5 {
            assert_eq!(s.push(&SetpointState { position_m: 0.0123, ..Default::default() }, 0.0123).position_m, 0.0123);
        }
        // x = c·t³ from t = 0: the box mean over [t_k − 3T, t_k] is known in closed form
        let c = 7.0;
        let mut s = BoxSmoother::new(3, t, 0.0);
        let big = |u: f64| c * u.max(0.0).powi(4) / 4.0;
        for k in 1..=10 {
            let (t0, t1) = ((k - 1) as f64 * t, k as f64 * t);
            let raw = SetpointState {
                position_m: c * t1.powi(3),
                velocity_m_per_s: 3.0 * c * t1 * t1,
                acceleration_m_per_s2: 6.0 * c * t1,
                jerk_m_per_s3: 6.0 * c,
            };
            let out = s.push(&raw, (big(t1) - big(t0)) / t);
            let want = (big(t1) - big(t1 - 3.0 * t)) / (3.0 * t);
            assert!((out.position_m - want).abs() < 1e-18, "k {k}: {} vs {want}", out.position_m);
            let v_want = (c * t1.powi(3) - c * (t1 - 3.0 * t).max(0.0).powi(3)) / (3.0 * t);
            assert!((out.velocity_m_per_s - v_want).abs() < 1e-15);
        }
    }
}
