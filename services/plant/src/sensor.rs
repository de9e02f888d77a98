//! Sensor model: what the controller sees of the plant's state.
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::physics::StateVec;
use hil_scenario::plant::SensorParams;

/// One reading of the plant's sensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// Measured position.
    pub position_m: f64,
    /// Measured P1.
    pub p1_pa: f64,
    /// Measured P2.
    pub p2_pa: f64,
    /// Measured velocity, when the sensor set has one.
    pub velocity_m_per_s: Option<f64>,
}

/// Deterministic (seeded) sensor model.
#[derive(Debug, Clone)]
pub struct Sensors {
    params: SensorParams,
    rng: ChaCha8Rng,
    noise: Normal<f64>,
    codes: f64,
}

impl Sensors {
    /// A sensor set with its noise generator seeded from `params.seed`.
    pub fn new(params: &SensorParams) -> Self {
        Self {
            params: *params,
            rng: ChaCha8Rng::seed_from_u64(params.seed),
            noise: Normal::new(0.0, params.pressure_noise_std_pa.max(0.0)).expect("validated std"),
            codes: ((1u64 << params.pressure_bits) - 1) as f64,
        }
    }

    /// Samples the true state.
    pub fn read(&mut self, s: &StateVec) -> Reading {
        if self.params.ideal {
            return Reading { position_m: s[0], p1_pa: s[2], p2_pa: s[3], velocity_m_per_s: Some(s[1]) };
        }
        let res = self.params.position_resolution_m;
        let p1 = s[2] + self.noise.sample(&mut self.rng);
        let p2 = s[3] + self.noise.sample(&mut self.rng);
        Reading {
            position_m: (s[0] / res).round() * res,
            p1_pa: self.adc(p1),
            p2_pa: self.adc(p2),
            velocity_m_per_s: None,
        }
    }

    /// Quantises a pressure to the ADC's code (clamped to its range) and back to Pa.
    fn adc(&self, p_pa: f64) -> f64 {
        let lsb = self.params.pressure_range_pa / self.codes;
        (p_pa / lsb).round().clamp(0.0, self.codes) * lsb
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ideal_passes_the_truth() {
        let mut s = Sensors::new(&SensorParams::default());
        let r = s.read(&[0.0123456789, 0.05, 5e6, 4e6]);
        assert_eq!(r, Reading { position_m: 0.0123456789, p1_pa: 5e6, p2_pa: 4e6, velocity_m_per_s: Some(0.05) });
    }

    #[test]
    fn realistic_quantises_and_adds_seeded_noise() {
        let p = SensorParams { ideal: false, ..Default::default() };
        let (mut a, mut b) = (Sensors::new(&p), Sensors::new(&p));
        let lsb = 20e6 / 65535.0;
        let mut sum = 0.0;
        let mut sq = 0.0;
        let n = 20000;
        for _ in 0..n {
            let ra = a.read(&[0.01234567, 0.0, 5e6, 5e6]);
            assert_eq!(ra, b.read(&[0.01234567, 0.0, 5e6, 5e6]), "same seed, same noise");
            assert!((ra.position_m - 0.0123457).abs() < 1e-12);
            assert!(ra.velocity_m_per_s.is_none());
            let code = ra.p1_pa / lsb;
            assert!((code - code.round()).abs() < 1e-6, "on an ADC code");
            sum += ra.p1_pa - 5e6;
            sq += (ra.p1_pa - 5e6).powi(2);
        }
        let std = (sq / n as f64 - (sum / n as f64).powi(2)).sqrt();
        assert!((std - 2e3).abs() < 100.0, "noise std {std}");
        // clamped to the ADC range
        let r = a.read(&[0.0, 0.0, 25e6, -1e6]);
        assert_eq!(r.p1_pa, 20e6);
        assert_eq!(r.p2_pa, 0.0);
    }
}
