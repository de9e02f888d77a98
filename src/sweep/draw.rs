//! The draws of a sweep: grid points, uniform, truncated-normal and choice draws, one at a
//! time or as a Latin hypercube. Pure: the same seed gives the same values on every run.

/// splitmix64: a small, fully specified generator (the values must not change with a
/// crate's version, a sweep file's seed names its cases for good).
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A stream for `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.0)
    }

    /// Uniform in [0, 1), 53 bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in 0..n (n > 0), without the modulo bias that matters for small n.
    pub fn below(&mut self, n: usize) -> usize {
        ((self.unit() * n as f64) as usize).min(n - 1)
    }
}

/// The splitmix64 finaliser: a seed for a case from (sweep seed, sample).
pub fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A random axis' distribution.
#[derive(Debug, Clone, PartialEq)]
pub enum Dist {
    /// Uniform on [lo, hi].
    Uniform { lo: f64, hi: f64 },
    /// Normal(mean, sd) truncated to [min, max].
    Normal { mean: f64, sd: f64, min: f64, max: f64 },
    /// One of the values, equally likely.
    Choice(Vec<f64>),
}

/// Why a distribution cannot be drawn from (the caller names the key).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DrawError {
    /// Bounds not finite or not increasing.
    #[error("bounds must be finite with lo < hi, got [{0}, {1}]")]
    Bounds(f64, f64),
    /// sd not positive or mean not finite.
    #[error("normal needs a finite mean and sd > 0, got mean {0}, sd {1}")]
    Normal(f64, f64),
    /// The truncation leaves (almost) no probability.
    #[error("normal(mean {mean}, sd {sd}) has probability {mass:.1e} within [{min}, {max}]: no draw is possible")]
    Impossible { mean: f64, sd: f64, min: f64, max: f64, mass: f64 },
    /// An empty or non-finite choice.
    #[error("choice needs at least one finite value")]
    Choice,
}

/// Below this probability within the bounds a truncated normal is refused.
const MIN_MASS: f64 = 1e-6;

impl Dist {
    /// Checks that values can be drawn.
    pub fn check(&self) -> Result<(), DrawError> {
        match self {
            Dist::Uniform { lo, hi } => bounds(*lo, *hi),
            Dist::Normal { mean, sd, min, max } => {
                bounds(*min, *max)?;
                if !(mean.is_finite() && sd.is_finite() && *sd > 0.0) {
                    return Err(DrawError::Normal(*mean, *sd));
                }
                let mass = phi((max - mean) / sd) - phi((min - mean) / sd);
                if mass < MIN_MASS {
                    return Err(DrawError::Impossible { mean: *mean, sd: *sd, min: *min, max: *max, mass });
                }
                Ok(())
            }
            Dist::Choice(v) if v.is_empty() || v.iter().any(|x| !x.is_finite()) => Err(DrawError::Choice),
            Dist::Choice(_) => Ok(()),
        }
    }

    /// The value at the probability u ∈ [0, 1) (the inverse CDF; within the bounds).
    pub fn at(&self, u: f64) -> f64 {
        match self {
            Dist::Uniform { lo, hi } => (lo + u * (hi - lo)).clamp(*lo, *hi),
            Dist::Normal { mean, sd, min, max } => {
                let (a, b) = (phi((min - mean) / sd), phi((max - mean) / sd));
                let p = (a + u * (b - a)).clamp(1e-300, 1.0 - 1e-16);
                (mean + sd * phi_inv(p)).clamp(*min, *max)
            }
            Dist::Choice(v) => v[((u * v.len() as f64) as usize).min(v.len() - 1)],
        }
    }

    /// The smallest and largest values a draw can take: every one must be a valid scenario
    /// value, drawn or not.
    pub fn extremes(&self) -> Vec<f64> {
        match self {
            Dist::Uniform { lo, hi } => vec![*lo, *hi],
            Dist::Normal { min, max, .. } => vec![*min, *max],
            Dist::Choice(v) => v.clone(),
        }
    }
}

fn bounds(lo: f64, hi: f64) -> Result<(), DrawError> {
    if lo.is_finite() && hi.is_finite() && lo < hi {
        Ok(())
    } else {
        Err(DrawError::Bounds(lo, hi))
    }
}

/// `samples` points of the unit cube of `dims` dimensions: independent uniforms, or a Latin
/// hypercube (each dimension cut into `samples` equal strata, each stratum hit once, the
/// strata paired at random), drawn from `rng`.
pub fn unit_points(samples: usize, dims: usize, latin: bool, rng: &mut Rng) -> Vec<Vec<f64>> {
    let mut points = vec![vec![0.0; dims]; samples];
    if latin {
        for d in 0..dims {
            let mut strata: Vec<usize> = (0..samples).collect();
            for i in (1..samples).rev() {
                strata.swap(i, rng.below(i + 1));
            }
            for (p, s) in points.iter_mut().zip(strata) {
                p[d] = (s as f64 + rng.unit()) / samples as f64;
            }
        }
    } else {
        for p in &mut points {
            for x in p.iter_mut() {
                *x = rng.unit();
            }
        }
    }
    points
}

/// `points` grid values over [lo, hi], both ends included, evenly spaced or (log) evenly
/// spaced in ln.
pub fn grid(lo: f64, hi: f64, points: usize, log: bool) -> Vec<f64> {
    (0..points)
        .map(|i| {
            if i == 0 {
                lo
            } else if i + 1 == points {
                hi
            } else {
                let t = i as f64 / (points - 1) as f64;
                let v = if log { (lo.ln() + t * (hi.ln() - lo.ln())).exp() } else { lo + t * (hi - lo) };
                // twelve significant digits: 0.5, not 0.5000000000000001, in the rows
                format!("{v:.11e}").parse().expect("a formatted float parses")
            }
        })
        .collect()
}

/// The standard normal CDF Φ, from erfc (relative error below 1.2e-7, W. H. Press et al.'s
/// Chebyshev fit): precise enough for the truncation, and the drawn values are what the
/// rows record.
pub fn phi(x: f64) -> f64 {
    0.5 * erfc(-x / std::f64::consts::SQRT_2)
}

fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.26551223
        + t * (1.00002368
            + t * (0.37409196
                + t * (0.09678418
                    + t * (-0.18628806
                        + t * (0.27886807
                            + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// Φ⁻¹ by P. J. Acklam's rational approximation (relative error below 1.2e-9), p ∈ (0, 1).
pub fn phi_inv(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] =
        [-5.447609879822406e1, 1.615858368580409e2, -1.556989798598866e2, 6.680131188771972e1, -1.328068155288572e1];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [7.784695709041462e-3, 3.224671290700398e-1, 2.445134137142996, 3.754408661907416];
    let low = 0.02425;
    if p < low {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - low {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -phi_inv(1.0 - p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generator_is_fixed_by_its_seed() {
        let a: Vec<u64> = (0..4).scan(Rng::new(7), |r, _| Some(r.next_u64())).collect();
        let b: Vec<u64> = (0..4).scan(Rng::new(7), |r, _| Some(r.next_u64())).collect();
        assert_eq!(a, b);
        assert_ne!(a, (0..4).scan(Rng::new(8), |r, _| Some(r.next_u64())).collect::<Vec<_>>());
        // splitmix64's published first output for seed 0
        assert_eq!(Rng::new(0).next_u64(), 0xE220_A839_7B1D_CDAF);
        let mut r = Rng::new(1);
        assert!((0..10_000).all(|_| (0.0..1.0).contains(&r.unit())));
    }

    #[test]
    fn grids_include_both_ends() {
        assert_eq!(grid(-0.2, 0.2, 5, false), vec![-0.2, -0.1, 0.0, 0.1, 0.2]);
        let g = grid(0.25, 4.0, 5, true);
        assert_eq!((g.len(), g[0], g[4]), (5, 0.25, 4.0));
        assert_eq!(g, vec![0.25, 0.5, 1.0, 2.0, 4.0]);
        assert_eq!(grid(0.0, 1.0, 4, false)[1], 0.333333333333);
    }

    #[test]
    fn a_latin_hypercube_hits_every_stratum_once() {
        let pts = unit_points(40, 3, true, &mut Rng::new(3));
        assert_eq!(pts.len(), 40);
        for d in 0..3 {
            let mut strata: Vec<usize> = pts.iter().map(|p| (p[d] * 40.0) as usize).collect();
            strata.sort();
            assert_eq!(strata, (0..40).collect::<Vec<_>>(), "dimension {d}");
        }
        assert_eq!(pts, unit_points(40, 3, true, &mut Rng::new(3)));
        assert_ne!(pts, unit_points(40, 3, true, &mut Rng::new(4)));
        let ind = unit_points(40, 3, false, &mut Rng::new(3));
        assert!(ind.iter().flatten().all(|x| (0.0..1.0).contains(x)));
    }

    #[test]
    fn draws_stay_within_bounds_and_follow_the_distribution() {
        let n = Dist::Normal { mean: 0.0, sd: 0.1, min: -0.3, max: 0.3 };
        n.check().unwrap();
        let pts = unit_points(20_000, 1, false, &mut Rng::new(5));
        let v: Vec<f64> = pts.iter().map(|p| n.at(p[0])).collect();
        assert!(v.iter().all(|x| (-0.3..=0.3).contains(x)));
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
        // sd of N(0, 0.1) truncated at ±3σ: 0.0986
        assert!(mean.abs() < 0.003 && (sd - 0.0986).abs() < 0.002, "{mean} {sd}");
        // one-sided truncation: every draw above the bound
        let tail = Dist::Normal { mean: 0.0, sd: 1.0, min: 2.0, max: 10.0 };
        assert!(pts.iter().take(500).all(|p| (2.0..=10.0).contains(&tail.at(p[0]))));
        let u = Dist::Uniform { lo: -0.2, hi: 0.2 };
        assert_eq!((u.at(0.0), u.at(0.5)), (-0.2, 0.0));
        let c = Dist::Choice(vec![1.0, 2.0, 3.0]);
        assert_eq!((c.at(0.0), c.at(0.34), c.at(0.999)), (1.0, 2.0, 3.0));
        assert!((phi(1.959963984540054) - 0.975).abs() < 1e-7);
        assert!((phi_inv(0.975) - 1.959963984540054).abs() < 1e-8);
    }

    #[test]
    fn impossible_draws_are_refused() {
        let far = Dist::Normal { mean: 0.0, sd: 0.01, min: 0.5, max: 0.6 };
        assert!(matches!(far.check(), Err(DrawError::Impossible { .. })));
        assert_eq!(Dist::Uniform { lo: 0.2, hi: 0.2 }.check(), Err(DrawError::Bounds(0.2, 0.2)));
        assert_eq!(Dist::Normal { mean: 0.0, sd: 0.0, min: -1.0, max: 1.0 }.check(), Err(DrawError::Normal(0.0, 0.0)));
        assert_eq!(Dist::Choice(vec![]).check(), Err(DrawError::Choice));
        assert_eq!(Dist::Choice(vec![f64::NAN]).check(), Err(DrawError::Choice));
    }
}
