//! The statistics of a run, fed one joined tick at a time in tick order: tracking indices,
//! deadline misses and the timing histograms. Bounded state whatever the run length.
use crate::join::Tick;
use crate::record::RecordSpec;
use crate::stats::{LatencyStats, RunLength, Tracking};
use crate::summary::{TimingSummary, TrackingSummary};

/// Streaming statistics over the rows of a run.
#[derive(Debug, Clone)]
pub struct RunStats {
    realtime: bool,
    period_ns: u64,
    window_s: f64,
    window_start_tick: u64,
    window: Tracking,
    whole_run: Tracking,
    misses: RunLength,
    plant_late: u64,
    lateness: LatencyStats,
    period_error: LatencyStats,
    loop_latency: LatencyStats,
    compute: LatencyStats,
    stage_sensor_to_controller: LatencyStats,
    stage_controller: LatencyStats,
    stage_command_to_plant: LatencyStats,
    plant_compute: LatencyStats,
    last_wake: Option<u64>,
    first_wake: Option<u64>,
    last_done: Option<u64>,
}

impl RunStats {
    /// Empty statistics for a run of `spec`.
    pub fn new(spec: &RecordSpec) -> Self {
        Self {
            realtime: spec.realtime,
            period_ns: spec.period_ns(),
            window_s: spec.window_s,
            window_start_tick: spec.window_start_tick(),
            window: Tracking::default(),
            whole_run: Tracking::default(),
            misses: RunLength::default(),
            plant_late: 0,
            lateness: LatencyStats::default(),
            period_error: LatencyStats::default(),
            loop_latency: LatencyStats::default(),
            compute: LatencyStats::default(),
            stage_sensor_to_controller: LatencyStats::default(),
            stage_controller: LatencyStats::default(),
            stage_command_to_plant: LatencyStats::default(),
            plant_compute: LatencyStats::default(),
            last_wake: None,
            first_wake: None,
            last_done: None,
        }
    }

    /// Accounts for the next row (rows must come in tick order: the period error and the
    /// window depend on it).
    pub fn add(&mut self, t: &Tick) {
        self.plant_late += t.plant_late() as u64;
        self.misses.push(t.deadline_miss());
        if let Some(z) = t.z1_m() {
            self.whole_run.push(z);
            if t.tick >= self.window_start_tick {
                self.window.push(z);
            }
        }
        if let Some(tm) = t.plant_tm {
            // wake-up timing is only defined against a real clock
            if self.realtime {
                self.lateness.record_ns(tm.wake_mono_ns as i64 - tm.deadline_mono_ns as i64);
                if let Some(prev) = self.last_wake {
                    let err = tm.wake_mono_ns as i64 - prev as i64 - self.period_ns as i64;
                    self.period_error.record_ns(err.abs());
                }
            }
            self.last_wake = Some(tm.wake_mono_ns);
            self.first_wake.get_or_insert(tm.wake_mono_ns);
            self.last_done = Some(tm.done_mono_ns);
            self.plant_compute.record_ns(tm.compute_ns as i64);
            if let Some(l) = t.loop_latency_ns() {
                self.loop_latency.record_ns(l);
            }
        }
        if let Some(c) = t.command {
            self.compute.record_ns(c.compute_ns as i64);
            if let Some(s) = t.sensor {
                self.stage_sensor_to_controller
                    .record_ns(c.sensor_received_mono_ns as i64 - s.published_mono_ns as i64);
            }
            self.stage_controller.record_ns(c.published_mono_ns as i64 - c.sensor_received_mono_ns as i64);
            if let Some(tm) = t.plant_tm.filter(|t| t.peer_mono_ns != 0) {
                self.stage_command_to_plant.record_ns(tm.peer_mono_ns as i64 - c.published_mono_ns as i64);
            }
        }
    }

    /// `tracking` of the summary: the window (eqs 31–33) and the whole run.
    pub fn tracking(&self) -> TrackingSummary {
        let window = self.window.indices();
        TrackingSummary {
            window_s: self.window_s,
            me_mm: window.map(|w| w.me_mm),
            mu_mm: window.map(|w| w.mu_mm),
            sigma_mm: window.map(|w| w.sigma_mm),
            samples: window.map_or(0, |w| w.samples),
            whole_run: self.whole_run.indices(),
        }
    }

    /// `timing` of the summary, for a run of `ticks` ticks.
    pub fn timing(&self, ticks: u64) -> TimingSummary {
        let ticks_per_s = match (self.first_wake, self.last_done) {
            (Some(a), Some(b)) if b > a && ticks > 1 => Some(ticks as f64 / ((b - a) as f64 * 1e-9)),
            _ => None,
        };
        TimingSummary {
            deadline_misses: self.misses.total,
            max_consecutive_misses: self.misses.longest,
            misses_plant_late: self.plant_late,
            wake_lateness_us: self.lateness.percentiles_us(),
            period_error_us: self.period_error.percentiles_us(),
            loop_latency_us: self.loop_latency.percentiles_us(),
            controller_compute_us: self.compute.percentiles_us(),
            stage_sensor_to_controller_us: self.stage_sensor_to_controller.percentiles_us(),
            stage_controller_us: self.stage_controller.percentiles_us(),
            stage_command_to_plant_us: self.stage_command_to_plant.percentiles_us(),
            plant_compute_us: self.plant_compute.percentiles_us(),
            ticks_per_s,
        }
    }
}
