//! The frequency response analyser's arithmetic, pure: Fourier coefficients over whole
//! periods (stepped sines) and the discrete-time Fourier transform of a record from rest to
//! rest (chirp).
//!
//! Over a window of N samples spanning exactly M periods, the coefficient of harmonic h,
//! Y_h = (2/N)·Σ y_k·e^(−j2π·h·M·k/N), sees nothing of a constant, of the other harmonics,
//! or of any component periodic in the window at another bin: the correlation of a
//! frequency response analyser, which rejects harmonics exactly and white noise as 1/√N.
use std::f64::consts::PI;

use nalgebra::Complex;

/// Harmonics summed into [`Periodic::coherence`] and [`Periodic::distortion`].
pub const HARMONICS: u32 = 10;

/// What one signal's window shows at the excitation frequency.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Periodic {
    /// Y_1: the fundamental's amplitude and phase (y ≈ |Y_1|·cos(ωt + arg Y_1)).
    pub fundamental: Complex<f64>,
    /// The share of the window's AC power (mean removed) at the fundamental and its
    /// harmonics 2 … [`HARMONICS`]: 1 for a clean periodic response; transients, noise and
    /// anything not locked to the excitation lower it.
    pub coherence: f64,
    /// √(Σ_(h=2…H) |Y_h|²)/|Y_1|: the total harmonic distortion.
    pub distortion: f64,
}

/// The table e^(−j2π·m/N), m = 0 … N − 1.
fn twiddles(n: usize) -> Vec<Complex<f64>> {
    (0..n).map(|m| Complex::from_polar(1.0, -2.0 * PI * m as f64 / n as f64)).collect()
}

/// Y_h of `y` whose N samples span `periods` whole periods (angles exact: reduced mod N).
fn coefficient(y: &[f64], periods: u32, h: u32, table: &[Complex<f64>]) -> Complex<f64> {
    let n = y.len();
    let step = (h as usize * periods as usize) % n;
    let mut m = 0usize;
    let mut sum = Complex::new(0.0, 0.0);
    for &v in y {
        sum += table[m] * v;
        m += step;
        if m >= n {
            m -= n;
        }
    }
    sum * (2.0 / n as f64)
}

/// The window `y` (N samples, exactly `periods` periods of the excitation).
pub fn periodic(y: &[f64], periods: u32) -> Periodic {
    let n = y.len();
    let table = twiddles(n);
    let y1 = coefficient(y, periods, 1, &table);
    let mut harmonic_power = 0.0;
    let mut periodic_power = y1.norm_sqr() / 2.0;
    for h in 2..=HARMONICS {
        // a bin at or past Nyquist is not a harmonic of its own
        if 2 * (h as usize) * (periods as usize) >= n {
            break;
        }
        let p = coefficient(y, periods, h, &table).norm_sqr() / 2.0;
        harmonic_power += p;
        periodic_power += p;
    }
    let mean = y.iter().sum::<f64>() / n as f64;
    let ac = y.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
    Periodic {
        fundamental: y1,
        coherence: if ac > 0.0 { (periodic_power / ac).min(1.0) } else { 0.0 },
        distortion: if y1.norm() > 0.0 { (2.0 * harmonic_power).sqrt() / y1.norm() } else { f64::INFINITY },
    }
}

/// Σ y_k·e^(−jω·k·T) at `frequency_hz` for samples `period_s` apart.
pub fn dtft(y: &[f64], frequency_hz: f64, period_s: f64) -> Complex<f64> {
    let step = Complex::from_polar(1.0, -2.0 * PI * frequency_hz * period_s);
    // the rotation renormalised every 1024 samples keeps its modulus at 1 to rounding
    let mut rot = Complex::new(1.0, 0.0);
    let mut sum = Complex::new(0.0, 0.0);
    for (k, &v) in y.iter().enumerate() {
        if k % 1024 == 0 {
            rot = Complex::from_polar(1.0, -2.0 * PI * frequency_hz * period_s * k as f64);
        }
        sum += rot * v;
        rot *= step;
    }
    sum
}

/// Y/X of a record from rest to rest at `frequency_hz`, and the magnitude-squared coherence
/// over the 2·`half_band` + 1 transform frequencies 1/(N·T) apart around it (frequency
/// smoothing: 1 when Y = H·X with H flat over that band, lower with noise).
pub fn transfer(x: &[f64], y: &[f64], frequency_hz: f64, period_s: f64, half_band: i32) -> (Complex<f64>, f64) {
    let df = 1.0 / (x.len() as f64 * period_s);
    let (xc, yc) = (dtft(x, frequency_hz, period_s), dtft(y, frequency_hz, period_s));
    let (mut sxy, mut sxx, mut syy) = (Complex::new(0.0, 0.0), 0.0, 0.0);
    for i in -half_band..=half_band {
        let f = frequency_hz + i as f64 * df;
        let (a, b) = if i == 0 { (xc, yc) } else { (dtft(x, f, period_s), dtft(y, f, period_s)) };
        sxy += b * a.conj();
        sxx += a.norm_sqr();
        syy += b.norm_sqr();
    }
    let coherence = if sxx > 0.0 && syy > 0.0 { sxy.norm_sqr() / (sxx * syy) } else { 0.0 };
    (yc / xc, coherence)
}

/// 20·log10 |h|.
pub fn gain_db(h: Complex<f64>) -> f64 {
    20.0 * h.norm().log10()
}

/// arg h in degrees, in (−180, 180].
pub fn phase_deg(h: Complex<f64>) -> f64 {
    h.arg().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    const T: f64 = 500e-6;

    /// H = 0.7·e^(−j·50°) at f with harmonics 2 and 3 (20 % and 10 %) and white noise of
    /// 2 % of the amplitude: the fundamental is recovered within 0.05 dB and 0.3°.
    #[test]
    fn whole_periods_reject_harmonics_and_noise() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let noise = Normal::new(0.0, 0.02).unwrap();
        for &(f, periods) in &[(0.5, 4u32), (7.93, 4), (63.0, 16), (200.0, 40)] {
            let (f, n) = hil_trajectory::whole_sample_frequency(f, periods, T);
            let (gain, phase) = (0.7, -50f64.to_radians());
            let w = 2.0 * PI * f;
            let k0 = 1234.0; // the window starts mid-run: the ratio does not care
            let x: Vec<f64> = (0..n).map(|k| 0.003 + (w * (k0 + k as f64) * T).sin()).collect();
            let y: Vec<f64> = (0..n)
                .map(|k| {
                    let t = (k0 + k as f64) * T;
                    -0.1 + gain * (w * t + phase).sin()
                        + 0.2 * (2.0 * w * t + 0.3).sin()
                        + 0.1 * (3.0 * w * t).cos()
                        + noise.sample(&mut rng)
                })
                .collect();
            let (px, py) = (periodic(&x, periods), periodic(&y, periods));
            let h = py.fundamental / px.fundamental;
            let (db, deg) = (gain_db(h) - 20.0 * gain.log10(), phase_deg(h) - phase.to_degrees());
            assert!(db.abs() < 0.05 && deg.abs() < 0.3, "{f} Hz: {db:.4} dB, {deg:.4}°");
            assert!((px.coherence - 1.0).abs() < 1e-9 && px.distortion < 1e-9, "{px:?}");
            // harmonics counted as distortion (√(0.2² + 0.1²)/0.7 = 0.319) where they fit
            if 2 * 3 * periods < n as u32 {
                assert!((py.distortion - 0.3194).abs() < 0.01, "{f} Hz: {py:?}");
            }
            assert!(py.coherence > 0.9 && py.coherence < 1.0, "{f} Hz: {py:?}");
        }
    }

    /// A first-order lag y_(k+1) = a·y_k + (1 − a)·x_k, H(z) = (1 − a)/(z − a), driven from rest
    /// to rest by a burst: the transform ratio is H at every frequency.
    #[test]
    fn a_record_from_rest_to_rest_gives_the_exact_ratio() {
        let a = 0.98;
        let n = 40_000;
        let x: Vec<f64> = (0..n)
            .map(|k| {
                let t = k as f64 * T;
                if t < 10.0 {
                    (PI * t / 10.0).sin().powi(4) * (2.0 * PI * (1.0 + 3.0 * t) * t).sin()
                } else {
                    0.0
                }
            })
            .collect();
        let mut y = vec![0.0; n];
        for k in 0..n - 1 {
            y[k + 1] = a * y[k] + (1.0 - a) * x[k];
        }
        for &f in &[0.7, 3.0, 11.0, 25.0] {
            let (h, coh) = transfer(&x, &y, f, T, 4);
            let z = Complex::from_polar(1.0, 2.0 * PI * f * T);
            let exact = Complex::new(1.0 - a, 0.0) / (z - a);
            assert!((gain_db(h) - gain_db(exact)).abs() < 0.01, "{f}: {h} vs {exact}");
            assert!((phase_deg(h) - phase_deg(exact)).abs() < 0.05, "{f}: {h} vs {exact}");
            assert!(coh > 0.99, "{f}: {coh}");
        }
    }
}
