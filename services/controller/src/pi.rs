//! PI and velocity-feed-forward PI (VFPI, eq. 30) of Section IV.B.
use crate::params::PiGains;
use crate::{limit_output, Measurement, Output, Reference};

/// u = −(k_p·z_1 + k_i·∫z_1 dt) [+ k_f·ẋ_d for VFPI], z_1 = x_1 − x_1d.
///
/// The paper prints eq. (30) as u = k_p·z_1 + k_i∫z_1 + k_f·ẋ_d; with z_1 = x_1 − x_1d
/// and a valve that extends the piston for u > 0 the feedback must be negative, so the
/// feedback terms carry a minus sign here (the feed-forward does not).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pi {
    gains: PiGains,
    feed_forward: bool,
    valve_limit_v: f64,
    period_s: f64,
    /// ∫z_1 dt by the left rectangle rule at T.
    integral: f64,
}

impl Pi {
    /// PI (`feed_forward = false`) or VFPI (`true`).
    pub fn new(gains: PiGains, feed_forward: bool, valve_limit_v: f64, period_s: f64) -> Self {
        Self { gains, feed_forward, valve_limit_v, period_s, integral: 0.0 }
    }

    /// One step at tick k (the integral holds the samples 0..k−1).
    pub fn update(&mut self, m: &Measurement, r: &Reference) -> (f64, Output) {
        let z1 = m.position_m - r.position_m;
        let mut u = -(self.gains.kp_v_per_m * z1 + self.gains.ki_v_per_m_s * self.integral);
        if self.feed_forward {
            u += self.gains.kf_v_s_per_m * r.velocity_m_per_s;
        }
        self.integral += self.period_s * z1;
        (u, limit_output(u, self.valve_limit_v))
    }

    /// ∫z_1 dt so far.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Sets ∫z_1 dt (for linearisation).
    pub fn set_integral(&mut self, v: f64) {
        self.integral = v;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pi_and_vfpi_match_hand_computation() {
        let t = 500e-6;
        let g = PiGains::default();
        let m = |x: f64| Measurement { position_m: x, velocity_m_per_s: 0.0, p1_pa: 5e6, p2_pa: 5e6 };
        let r = Reference { position_m: 0.001, velocity_m_per_s: 0.05, acceleration_m_per_s2: 0.0, jerk_m_per_s3: 0.0 };
        let (mut pi, mut vfpi) = (Pi::new(g, false, 10.0, t), Pi::new(g, true, 10.0, t));
        // tick 0: z1 = −0.0002 → u = −8000·(−0.0002) = 1.6 V; VFPI adds 28·0.05 = 1.4 V
        let (u, _) = pi.update(&m(0.0008), &r);
        assert!((u - 1.6).abs() < 1e-12, "{u}");
        let (u, _) = vfpi.update(&m(0.0008), &r);
        assert!((u - 3.0).abs() < 1e-12, "{u}");
        // tick 1: z1 = 0.0005, ∫ = 500e-6·(−0.0002) = −1e-7 → u = −(4 + 2000·(−1e-7)) = −3.9998
        let (u, _) = pi.update(&m(0.0015), &r);
        assert!((u + 3.9998).abs() < 1e-12, "{u}");
        let (u, out) = vfpi.update(&m(0.0015), &r);
        assert!((u - (-3.9998 + 1.4)).abs() < 1e-12, "{u}");
        assert!(!out.saturated);
        // saturation
        let (u, out) = pi.update(&m(0.01), &r);
        assert!(u < -10.0 && out.valve_voltage_v == -10.0 && out.saturated);
        assert!((pi.integral() - t * (-0.0002 + 0.0005 + 0.009)).abs() < 1e-15);
    }
}
