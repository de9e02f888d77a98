//! The streaming statistics a record is made of: the paper's tracking indices (eqs 31–33),
//! latency histograms, per-topic sequence-gap accounting and run lengths. Each takes one
//! value at a time and keeps a bounded state, so a record never buffers its run.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// ME, μ, σ of eqs (31)–(33) over a set of tracking errors z_1(i).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackingIndices {
    /// M_E = max |z_1(i)| in mm (eq. 31).
    pub me_mm: f64,
    /// μ = mean |z_1(i)| in mm (eq. 32).
    pub mu_mm: f64,
    /// σ = sqrt(mean (|z_1(i)| − μ)²) in mm (eq. 33).
    pub sigma_mm: f64,
    /// N, the number of samples.
    pub samples: usize,
}

impl TrackingIndices {
    /// The indices of `errors_m` (metres in, millimetres out), two-pass as eqs (31)–(33) read;
    /// `None` when empty. A record uses the streaming [`Tracking`] instead.
    pub fn of(errors_m: &[f64]) -> Option<Self> {
        if errors_m.is_empty() {
            return None;
        }
        let n = errors_m.len() as f64;
        let me = errors_m.iter().fold(0.0f64, |m, z| m.max(z.abs()));
        let mu = errors_m.iter().map(|z| z.abs()).sum::<f64>() / n;
        let var = errors_m.iter().map(|z| (z.abs() - mu).powi(2)).sum::<f64>() / n;
        Some(Self { me_mm: me * 1e3, mu_mm: mu * 1e3, sigma_mm: var.sqrt() * 1e3, samples: errors_m.len() })
    }
}

/// ME, μ, σ of eqs (31)–(33) accumulated one error at a time, so a record of any length
/// holds no buffer of errors: a running max (ME), a running left-to-right sum (μ, the same
/// additions as [`TrackingIndices::of`], hence the same bits) and Welford's update of the
/// spread of |z| (σ, equal to the two-pass value to rounding, ~1e-15 relative).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Tracking {
    samples: usize,
    max: f64,
    sum: f64,
    mean: f64,
    m2: f64,
}

impl Tracking {
    /// Feeds one tracking error z_1(i) in metres. A non-finite one (a NaN sensor sample,
    /// which ends the run) is no measurement of the tracking and is left out, so the indices
    /// stay numbers.
    pub fn push(&mut self, z_m: f64) {
        if !z_m.is_finite() {
            return;
        }
        let a = z_m.abs();
        self.samples += 1;
        self.max = self.max.max(a);
        self.sum += a;
        let d = a - self.mean;
        self.mean += d / self.samples as f64;
        self.m2 += d * (a - self.mean);
    }

    /// The indices so far (millimetres); `None` before the first error.
    pub fn indices(&self) -> Option<TrackingIndices> {
        if self.samples == 0 {
            return None;
        }
        let n = self.samples as f64;
        Some(TrackingIndices {
            me_mm: self.max * 1e3,
            mu_mm: self.sum / n * 1e3,
            sigma_mm: (self.m2 / n).sqrt() * 1e3,
            samples: self.samples,
        })
    }
}

/// Percentiles of a latency distribution in µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Mean.
    pub avg: f64,
    /// Smallest.
    pub min: f64,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
    pub max: f64,
    /// Number of values.
    pub count: u64,
}

/// A latency histogram in nanoseconds (1 ns … 100 s, 3 significant digits).
#[derive(Debug, Clone)]
pub struct LatencyStats {
    hist: Histogram<u64>,
    negatives: u64,
}

impl Default for LatencyStats {
    fn default() -> Self {
        Self { hist: Histogram::new_with_bounds(1, 100_000_000_000, 3).expect("valid bounds"), negatives: 0 }
    }
}

impl LatencyStats {
    /// Records a value in ns; negative values (clock readings out of order) are clamped to 0
    /// and counted.
    pub fn record_ns(&mut self, ns: i64) {
        if ns < 0 {
            self.negatives += 1;
        }
        self.hist.saturating_record(ns.max(1) as u64);
    }

    /// Records a value given in µs (as `ticks.csv` holds it: exactly ns / 1000, so the
    /// nanoseconds come back exactly).
    pub fn record_us(&mut self, us: f64) {
        self.record_ns((us * 1000.0).round() as i64);
    }

    /// Forgets every value (no allocation).
    pub fn reset(&mut self) {
        self.hist.reset();
        self.negatives = 0;
    }

    /// The value at quantile `q` and the largest, in µs; `None` when empty.
    pub fn quantile_us(&self, q: f64) -> Option<f64> {
        (!self.hist.is_empty()).then(|| self.hist.value_at_quantile(q) as f64 / 1000.0)
    }

    /// Values recorded below zero.
    pub fn negatives(&self) -> u64 {
        self.negatives
    }

    /// Percentiles in µs, `None` when nothing was recorded.
    pub fn percentiles_us(&self) -> Option<Percentiles> {
        let h = &self.hist;
        if h.is_empty() {
            return None;
        }
        let us = |v: u64| v as f64 / 1000.0;
        Some(Percentiles {
            avg: h.mean() / 1000.0,
            min: us(h.min()),
            p50: us(h.value_at_quantile(0.50)),
            p95: us(h.value_at_quantile(0.95)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
            count: h.len(),
        })
    }
}

/// Counts samples lost on one topic from its tick sequence (ticks must arrive increasing).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SequenceTracker {
    next: Option<u64>,
    /// Ticks never seen between the first and the last received one.
    pub lost: u64,
    /// Samples whose tick was not above the previous one.
    pub out_of_order: u64,
    /// Samples received.
    pub received: u64,
}

impl SequenceTracker {
    /// Accounts for a sample of tick `tick`.
    pub fn observe(&mut self, tick: u64) {
        self.received += 1;
        match self.next {
            Some(n) if tick < n => self.out_of_order += 1,
            Some(n) => {
                self.lost += tick - n;
                self.next = Some(tick + 1);
            }
            None => self.next = Some(tick + 1),
        }
    }

    /// Accounts for ticks missing at the end: `expected_last` should have been seen.
    pub fn close(&mut self, expected_last: u64) {
        match self.next {
            Some(n) if expected_last + 1 > n => self.lost += expected_last + 1 - n,
            None => self.lost += expected_last + 1,
            _ => {}
        }
        self.next = Some(expected_last + 1);
    }
}

/// Longest run of consecutive `true` values.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunLength {
    current: u64,
    /// Longest run so far.
    pub longest: u64,
    /// Total `true` values.
    pub total: u64,
}

impl RunLength {
    /// Feeds one value.
    pub fn push(&mut self, hit: bool) {
        if hit {
            self.current += 1;
            self.total += 1;
            self.longest = self.longest.max(self.current);
        } else {
            self.current = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_follow_eqs_31_to_33() {
        let z = [0.001, -0.002, 0.003, -0.004];
        let t = TrackingIndices::of(&z).unwrap();
        assert!((t.me_mm - 4.0).abs() < 1e-12);
        assert!((t.mu_mm - 2.5).abs() < 1e-12);
        // |z| − μ = −1.5, −0.5, 0.5, 1.5 → σ² = (2.25 + 0.25 + 0.25 + 2.25)/4 = 1.25
        assert!((t.sigma_mm - 1.25f64.sqrt()).abs() < 1e-12);
        assert!(TrackingIndices::of(&[]).is_none());
    }

    #[test]
    fn streaming_indices_equal_the_two_pass_ones() {
        // a tracking-error-like signal: a sine with an offset and a little "noise"
        let z: Vec<f64> =
            (0..40_000).map(|i| 1e-4 * (i as f64 * 0.003).sin() + 2e-5 + 1e-7 * ((i * 7919) % 13) as f64).collect();
        let mut t = Tracking::default();
        assert!(t.indices().is_none());
        for &x in &z {
            t.push(x);
        }
        let (s, r) = (t.indices().unwrap(), TrackingIndices::of(&z).unwrap());
        assert_eq!(
            (s.me_mm.to_bits(), s.mu_mm.to_bits(), s.samples),
            (r.me_mm.to_bits(), r.mu_mm.to_bits(), r.samples)
        );
        assert!((s.sigma_mm - r.sigma_mm).abs() <= 1e-12 * r.sigma_mm, "{s:?} vs {r:?}");
        // as the compare tables print them
        for (a, b) in [(s.me_mm, r.me_mm), (s.mu_mm, r.mu_mm), (s.sigma_mm, r.sigma_mm)] {
            assert_eq!(format!("{a:.4}"), format!("{b:.4}"));
        }
        let mut one = Tracking::default();
        one.push(-0.003);
        assert_eq!(one.indices().unwrap(), TrackingIndices::of(&[-0.003]).unwrap());
    }

    #[test]
    fn gaps_and_runs_are_counted() {
        let mut s = SequenceTracker::default();
        for t in [0, 1, 2, 5, 6, 6, 9] {
            s.observe(t);
        }
        assert_eq!((s.lost, s.out_of_order, s.received), (4, 1, 7));
        s.close(11);
        assert_eq!(s.lost, 6);
        let mut never = SequenceTracker::default();
        never.close(9);
        assert_eq!(never.lost, 10);
        let mut r = RunLength::default();
        for h in [true, false, true, true, true, false, true] {
            r.push(h);
        }
        assert_eq!((r.longest, r.total), (3, 5));
    }

    #[test]
    fn percentiles_in_microseconds() {
        let mut l = LatencyStats::default();
        for v in 1..=1000 {
            l.record_ns(v * 1000);
        }
        l.record_ns(-5);
        let p = l.percentiles_us().unwrap();
        assert!((p.p50 - 500.0).abs() < 1.0 && (p.p99 - 990.0).abs() < 1.0 && (p.max - 1000.0).abs() < 1.0, "{p:?}");
        assert_eq!(l.negatives(), 1);
        assert_eq!(p.count, 1001);
    }
}
