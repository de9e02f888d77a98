//! The figures of the last second of a run, for the `hil/monitor` topic: tick rate,
//! lateness and latency percentiles, misses and the largest tracking error, over one-second
//! windows of wall time. Bounded state (two histograms, reset in place).
use hil_interfaces::monitor::Monitor;

use crate::stats::LatencyStats;
use crate::ticks_csv::TicksRow;

const WINDOW_NS: u64 = 1_000_000_000;

#[derive(Debug, Clone, Default)]
struct Window {
    start_ns: u64,
    ticks: u64,
    misses: u64,
    z1_abs_max_m: f64,
    lateness: LatencyStats,
    latency: LatencyStats,
}

/// The figures of one window.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Figures {
    tick_rate_hz: f64,
    misses: u64,
    z1_abs_max_m: f64,
    lateness_us: [f64; 3],
    latency_us: [f64; 3],
}

impl Window {
    fn figures(&self, now_ns: u64) -> Figures {
        let span = now_ns.saturating_sub(self.start_ns).max(1) as f64 * 1e-9;
        let q = |s: &LatencyStats| [0.5, 0.99, 1.0].map(|p| s.quantile_us(p).unwrap_or(f64::NAN));
        Figures {
            tick_rate_hz: self.ticks as f64 / span,
            misses: self.misses,
            z1_abs_max_m: if self.ticks > 0 { self.z1_abs_max_m } else { f64::NAN },
            lateness_us: q(&self.lateness),
            latency_us: q(&self.latency),
        }
    }
}

/// Rows in, [`Monitor`] snapshots out.
#[derive(Debug, Clone, Default)]
pub struct Live {
    current: Option<Window>,
    last: Option<Figures>,
}

impl Live {
    fn rotate(&mut self, now_ns: u64) {
        let w = self.current.get_or_insert_with(|| Window { start_ns: now_ns, ..Window::default() });
        if now_ns.saturating_sub(w.start_ns) >= WINDOW_NS {
            self.last = Some(w.figures(now_ns));
            w.start_ns = now_ns;
            w.ticks = 0;
            w.misses = 0;
            w.z1_abs_max_m = 0.0;
            w.lateness.reset();
            w.latency.reset();
        }
    }

    /// Takes the row written at wall time `now_ns`.
    pub fn add(&mut self, row: &TicksRow, now_ns: u64) {
        self.rotate(now_ns);
        let w = self.current.as_mut().expect("rotate creates the window");
        w.ticks += 1;
        w.misses += row.deadline_miss as u64;
        if let Some(z) = row.z1_m {
            w.z1_abs_max_m = w.z1_abs_max_m.max(z.abs());
        }
        if let Some(l) = row.wake_lateness_us {
            w.lateness.record_us(l);
        }
        if let Some(l) = row.loop_latency_us {
            w.latency.record_us(l);
        }
    }

    /// `base` with the figures of the last completed second (of the current one before a
    /// second has passed) filled in.
    pub fn snapshot(&mut self, mut base: Monitor, now_ns: u64) -> Monitor {
        self.rotate(now_ns);
        let f = match self.last {
            Some(f) => f,
            None => self.current.as_ref().expect("rotate creates the window").figures(now_ns),
        };
        base.tick_rate_hz = f.tick_rate_hz;
        base.recent_misses = f.misses;
        base.z1_abs_max_m = f.z1_abs_max_m;
        base.lateness_us = f.lateness_us;
        base.latency_us = f.latency_us;
        base
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(tick: u64, z: f64, late: f64, miss: bool) -> TicksRow {
        let mut r = TicksRow::of(&Default::default(), 500_000, true, None);
        r.tick = tick;
        r.z1_m = Some(z);
        r.wake_lateness_us = Some(late);
        r.loop_latency_us = Some(2.0 * late);
        r.deadline_miss = miss as u8;
        r
    }

    #[test]
    fn figures_cover_the_last_completed_second() {
        let mut live = Live::default();
        // first second: 2000 rows, lateness 1..2000 µs, one miss
        for k in 0..2000u64 {
            live.add(&row(k, -1e-5 * (k % 7) as f64, (k + 1) as f64, k == 10), k * 500_000);
        }
        let partial = live.snapshot(Monitor::empty(), 999_999_999);
        assert_eq!(partial.recent_misses, 1);
        assert!((partial.tick_rate_hz - 2000.0).abs() < 1.0, "{partial:?}");
        // the next row opens the second window: the first becomes "the last second"
        live.add(&row(2000, 0.0, 5.0, false), 1_000_000_000);
        let m = live.snapshot(Monitor::empty(), 1_100_000_000);
        assert_eq!(m.recent_misses, 1);
        assert!((m.z1_abs_max_m - 6e-5).abs() < 1e-12);
        assert!((m.lateness_us[0] - 1000.0).abs() < 2.0 && (m.lateness_us[2] - 2000.0).abs() < 2.0, "{m:?}");
        assert!((m.latency_us[1] - 2.0 * 1980.0).abs() < 10.0, "{m:?}");
        // the run stopped: the window of the one row closes, then windows are empty
        let idle = live.snapshot(Monitor::empty(), 3_000_000_000);
        assert_eq!(idle.recent_misses, 0);
        assert!(idle.tick_rate_hz < 1.0 && (idle.lateness_us[0] - 5.0).abs() < 0.01, "{idle:?}");
        let idle = live.snapshot(Monitor::empty(), 4_100_000_000);
        assert!(idle.tick_rate_hz == 0.0 && idle.lateness_us[0].is_nan() && idle.z1_abs_max_m.is_nan());
    }
}
