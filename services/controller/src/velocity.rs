//! Velocity estimate from sampled position: backward difference + first-order low-pass.

/// v_raw = (x_k − x_(k−1))/T, then v_f ← a·v_f + (1 − a)·v_raw with a = exp(−2π·f_c·T).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityEstimator {
    a: f64,
    period_s: f64,
    last_position_m: Option<f64>,
    filtered_m_per_s: f64,
}

impl VelocityEstimator {
    /// An estimator for sample period `period_s` and cut-off `cutoff_hz`.
    pub fn new(period_s: f64, cutoff_hz: f64) -> Self {
        Self {
            a: (-2.0 * core::f64::consts::PI * cutoff_hz * period_s).exp(),
            period_s,
            last_position_m: None,
            filtered_m_per_s: 0.0,
        }
    }

    /// The filter pole a.
    pub fn pole(&self) -> f64 {
        self.a
    }

    /// (last position, filtered velocity), for linearisation.
    pub fn state(&self) -> [f64; 2] {
        [self.last_position_m.unwrap_or(0.0), self.filtered_m_per_s]
    }

    /// Sets the state returned by [`VelocityEstimator::state`] (a position counts as seen).
    pub fn set_state(&mut self, s: [f64; 2]) {
        self.last_position_m = Some(s[0]);
        self.filtered_m_per_s = s[1];
    }

    /// Feeds position x_k and returns the estimate at k (0 at the first sample).
    #[inline]
    pub fn update(&mut self, position_m: f64) -> f64 {
        let raw = match self.last_position_m {
            Some(prev) => (position_m - prev) / self.period_s,
            None => 0.0,
        };
        self.last_position_m = Some(position_m);
        self.filtered_m_per_s = self.a * self.filtered_m_per_s + (1.0 - self.a) * raw;
        self.filtered_m_per_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn converges_to_a_ramp_slope_with_the_filter_pole() {
        let t = 500e-6;
        let mut e = VelocityEstimator::new(t, 1000.0);
        assert!((e.pole() - (-core::f64::consts::PI).exp()).abs() < 1e-15);
        assert_eq!(e.update(0.0), 0.0);
        // first difference of a 0.1 m/s ramp enters through (1 − a)
        let v1 = e.update(0.1 * t);
        assert!((v1 - (1.0 - e.pole()) * 0.1).abs() < 1e-12);
        let mut v = v1;
        for k in 2..50 {
            v = e.update(0.1 * t * k as f64);
        }
        assert!((v - 0.1).abs() < 1e-12, "{v}");
    }
}
