//! The paper's test trajectories: x_d = a·atan(sin ωt)·(1 − e^(−t))/(π/4), ω = 2πf.
//!
//! The paper writes the normalisation as 0.7854; we use π/4 exactly, so the steady
//! amplitude is exactly a (the difference is 0.0005 %).
use crate::SetpointState;

/// Analytic x_d, ẋ_d, ẍ_d, x_d''' of the arctan-sine family.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArctanSine {
    amplitude_m: f64,
    gain: f64,
    omega: f64,
}

impl ArctanSine {
    /// Amplitude `amplitude_m`, frequency `frequency_hz`.
    pub fn new(amplitude_m: f64, frequency_hz: f64) -> Self {
        Self {
            amplitude_m,
            gain: amplitude_m / core::f64::consts::FRAC_PI_4,
            omega: 2.0 * core::f64::consts::PI * frequency_hz,
        }
    }

    /// a.
    pub fn amplitude_m(&self) -> f64 {
        self.amplitude_m
    }

    /// ω = 2πf.
    pub fn omega(&self) -> f64 {
        self.omega
    }

    /// The setpoint at time `t_s` (t ≥ 0).
    pub fn at(&self, t_s: f64) -> SetpointState {
        let w = self.omega;
        let (s, c) = (w * t_s).sin_cos();
        let g = 1.0 + s * s;
        // f = atan(sin ωt) and its derivatives
        let f = s.atan();
        let f1 = w * c / g;
        let f2 = -w * w * s / g - 2.0 * w * w * s * c * c / (g * g);
        let w3 = w * w * w;
        let f3 = -w3 * c / g + 2.0 * w3 * s * s * c / (g * g) - 2.0 * w3 * (c * c * c - 2.0 * s * s * c) / (g * g)
            + 8.0 * w3 * s * s * c * c * c / (g * g * g);
        // h = 1 − e^(−t) and its derivatives
        let e = (-t_s).exp();
        let (h, h1, h2, h3) = (1.0 - e, e, -e, e);
        let k = self.gain;
        SetpointState {
            position_m: k * f * h,
            velocity_m_per_s: k * (f1 * h + f * h1),
            acceleration_m_per_s2: k * (f2 * h + 2.0 * f1 * h1 + f * h2),
            jerk_m_per_s3: k * (f3 * h + 3.0 * f2 * h1 + 3.0 * f1 * h2 + f * h3),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PAPER_PROFILES;

    #[test]
    fn derivatives_match_finite_differences() {
        for (a, f) in PAPER_PROFILES {
            let p = ArctanSine::new(a, f);
            let h = 1e-5;
            for i in 0..200 {
                let t = 0.05 + i as f64 * 0.0517 / f;
                let (m, q) = (p.at(t - h), p.at(t + h));
                let x = p.at(t);
                let scale = |v: f64| v.abs().max(1e-3 * a * (2.0 * core::f64::consts::PI * f).powi(3));
                let d1 = (q.position_m - m.position_m) / (2.0 * h);
                let d2 = (q.velocity_m_per_s - m.velocity_m_per_s) / (2.0 * h);
                let d3 = (q.acceleration_m_per_s2 - m.acceleration_m_per_s2) / (2.0 * h);
                assert!(
                    (d1 - x.velocity_m_per_s).abs() < 1e-6 * scale(d1),
                    "v at t={t}: {d1} vs {}",
                    x.velocity_m_per_s
                );
                assert!(
                    (d2 - x.acceleration_m_per_s2).abs() < 1e-6 * scale(d2),
                    "a at t={t}: {d2} vs {}",
                    x.acceleration_m_per_s2
                );
                assert!((d3 - x.jerk_m_per_s3).abs() < 1e-5 * scale(d3), "j at t={t}: {d3} vs {}", x.jerk_m_per_s3);
            }
        }
    }

    #[test]
    fn starts_at_rest_and_reaches_the_amplitude() {
        let p = ArctanSine::new(0.02, 0.5);
        let s0 = p.at(0.0);
        assert_eq!(s0.position_m, 0.0);
        assert_eq!(s0.velocity_m_per_s, 0.0);
        // peak of a later period: sin = 1 at t = 0.5 + 2n s
        let peak = p.at(10.5).position_m;
        assert!((peak - 0.02 * (1.0 - (-10.5f64).exp())).abs() < 1e-12, "{peak}");
    }
}
