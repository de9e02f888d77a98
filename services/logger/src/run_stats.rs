//! The statistics of a run, fed one joined tick at a time in tick order: tracking indices,
//! deadline misses and the timing histograms. Bounded state whatever the run length.
use hil_interfaces::plant_status;

use crate::join::Tick;
use crate::stats::{LatencyStats, RunLength, Tracking};
use crate::summary::{RecordSpec, TimingSummary, TrackingSummary};
use crate::ticks_csv::TicksRow;

/// Streaming statistics over the rows of a run.
#[derive(Debug, Clone)]
pub struct RunStats {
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
    first_wake: Option<u64>,
    last_done: Option<u64>,
    valve_limit_v: f64,
    /// Ticks with an applied command, and those at the limit.
    commanded: u64,
    saturated: u64,
}

impl RunStats {
    /// Empty statistics for a run of `spec`.
    pub fn new(spec: &RecordSpec) -> Self {
        Self {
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
            first_wake: None,
            last_done: None,
            valve_limit_v: spec.valve_limit_v,
            commanded: 0,
            saturated: 0,
        }
    }

    /// Accounts for the next row (rows must come in tick order: the window depends on it).
    /// Everything but the tick rate is taken from the row, so the statistics of a record
    /// are the same whether taken live or read back from `ticks.csv`.
    pub fn add_row(&mut self, r: &TicksRow) {
        self.plant_late += r.plant_status.is_some_and(|s| s & plant_status::PLANT_LATE != 0) as u64;
        self.misses.push(r.deadline_miss != 0);
        if let Some(u) = r.u_applied_v {
            self.commanded += 1;
            // (the clamp returns the limit itself; a relative margin for one read back)
            self.saturated += (u.abs() >= self.valve_limit_v * (1.0 - 1e-9)) as u64;
        }
        if let Some(z) = r.z1_m {
            self.whole_run.push(z);
            if r.tick >= self.window_start_tick {
                self.window.push(z);
            }
        }
        let rec = |s: &mut LatencyStats, v: Option<f64>| {
            if let Some(us) = v {
                s.record_us(us);
            }
        };
        rec(&mut self.lateness, r.wake_lateness_us);
        rec(&mut self.period_error, r.period_error_us.map(f64::abs));
        rec(&mut self.plant_compute, r.plant_compute_us);
        rec(&mut self.loop_latency, r.loop_latency_us);
        rec(&mut self.compute, r.controller_compute_us);
        rec(&mut self.stage_sensor_to_controller, r.stage_sensor_to_controller_us);
        rec(&mut self.stage_controller, r.stage_controller_us);
        rec(&mut self.stage_command_to_plant, r.stage_command_to_plant_us);
    }

    /// Accounts for the wall-clock span of joined tick `t` (the tick rate of the summary).
    pub fn add_wall(&mut self, t: &Tick) {
        if let Some(tm) = t.plant_tm {
            self.first_wake.get_or_insert(tm.wake_mono_ns);
            self.last_done = Some(tm.done_mono_ns);
        }
    }

    /// Deadline misses so far and the longest run of them.
    pub fn misses(&self) -> RunLength {
        self.misses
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
            valve_saturated_share: (self.commanded > 0).then(|| self.saturated as f64 / self.commanded as f64),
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
