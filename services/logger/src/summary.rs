//! `summary.json`: what a run measured. Serialised by the logger, read back (typed) by the
//! launcher, `hil compare` and `hil bench`; field names are the file's format.
use hil_interfaces::{EndReason, ServiceId, ServiceInfo};
use serde::{Deserialize, Serialize};

use crate::stats::{Percentiles, TrackingIndices};

/// What a record needs to know of its scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSpec {
    /// Scenario name.
    pub scenario: String,
    /// Real time (wake-up lateness and period error are measured) or lockstep.
    pub realtime: bool,
    /// Sample period T in µs.
    pub period_us: u32,
    /// Ticks the scenario asks for.
    pub ticks_planned: u64,
    /// Window of the tracking indices: the last `window_s` of the planned run.
    pub window_s: f64,
    /// The valve command's limit, ± V: the smaller of the controller's and the plant's.
    pub valve_limit_v: f64,
}

impl RecordSpec {
    /// T in ns.
    pub fn period_ns(&self) -> u64 {
        self.period_us as u64 * 1000
    }

    /// `mode` of the summary.
    pub fn mode(&self) -> &'static str {
        if self.realtime {
            "realtime"
        } else {
            "lockstep"
        }
    }

    /// First tick of the window, counted back from the planned end (T in s as the scenario
    /// computes it, so the rounding is the same).
    pub fn window_start_tick(&self) -> u64 {
        let window_ticks = (self.window_s / (self.period_us as f64 * 1e-6)).round() as u64;
        self.ticks_planned.saturating_sub(window_ticks)
    }
}

/// The logger process itself, for its own line in `services`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoggerProcess {
    /// Process id.
    pub pid: u32,
    /// Resident memory, if known.
    pub resident_bytes: Option<u64>,
}

/// Per-topic sample accounting.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TopicCounts {
    /// Samples received.
    pub received: u64,
    /// Ticks never received.
    pub lost: u64,
}

/// `samples` of the summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SampleCounts {
    /// Samples lost in transport over all per-tick topics (ticks never received, less the
    /// commands the controller never sent).
    pub lost: u64,
    /// Ticks the controller skipped because sample k+1 superseded k before it could answer
    /// (real time, after a late wake-up); those commands were never sent.
    pub commands_not_sent: u64,
    /// Per topic.
    pub sensor: TopicCounts,
    /// Per topic.
    pub setpoint: TopicCounts,
    /// Per topic.
    pub command: TopicCounts,
    /// Per topic.
    pub plant_state: TopicCounts,
    /// Plant telemetry.
    pub plant_telemetry: TopicCounts,
}

/// `tracking` of the summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingSummary {
    /// Window over which the indices are taken: the last `window_s` of the run.
    pub window_s: f64,
    /// eq. (31)
    pub me_mm: Option<f64>,
    /// eq. (32)
    pub mu_mm: Option<f64>,
    /// eq. (33)
    pub sigma_mm: Option<f64>,
    /// Samples in the window.
    pub samples: usize,
    /// The indices over the whole run.
    pub whole_run: Option<TrackingIndices>,
    /// Share of the ticks whose applied command sat at the valve's limit (± `valve_limit_v`),
    /// over the whole run: a loop that chatters between the limits (gains forced past the
    /// gain check) completes with its indices, and this says what its valve went through.
    #[serde(default)]
    pub valve_saturated_share: Option<f64>,
}

/// `timing` of the summary (µs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimingSummary {
    /// Commands that missed t_k + τ_io.
    pub deadline_misses: u64,
    /// Longest run of consecutive misses.
    pub max_consecutive_misses: u64,
    /// Misses the plant caused itself: it woke so late that it published sensor k after
    /// t_k + τ_io (those do not count towards the dead-peer limit).
    pub misses_plant_late: u64,
    /// Plant wake-up lateness after t_k (real time only).
    pub wake_lateness_us: Option<Percentiles>,
    /// Error of the plant's wake-to-wake period against T (real time only).
    pub period_error_us: Option<Percentiles>,
    /// Sensor k published → command k received by the plant.
    pub loop_latency_us: Option<Percentiles>,
    /// Controller compute time of the control law.
    pub controller_compute_us: Option<Percentiles>,
    /// Stage: sensor published → controller woke.
    pub stage_sensor_to_controller_us: Option<Percentiles>,
    /// Stage: controller woke → command published.
    pub stage_controller_us: Option<Percentiles>,
    /// Stage: command published → plant received.
    pub stage_command_to_plant_us: Option<Percentiles>,
    /// Plant physics time per tick.
    pub plant_compute_us: Option<Percentiles>,
    /// Ticks per second of wall time over the run.
    pub ticks_per_s: Option<f64>,
}

impl TimingSummary {
    /// The latency figures with their labels, in the order the summary table and the
    /// report show them (the stages indented under the loop latency they make up).
    pub fn latency_rows(&self) -> [(&'static str, Option<Percentiles>); 8] {
        [
            ("plant wake-up lateness", self.wake_lateness_us),
            ("plant period error |Δ|", self.period_error_us),
            ("loop latency sensor→command", self.loop_latency_us),
            ("  sensor → controller woke", self.stage_sensor_to_controller_us),
            ("  controller woke → command", self.stage_controller_us),
            ("  command → plant received", self.stage_command_to_plant_us),
            ("controller compute", self.controller_compute_us),
            ("plant physics", self.plant_compute_us),
        ]
    }
}

/// Why a run did not end as planned: which process, and how (the launcher's view of its
/// children, or the logger's own when it took the plant for dead).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Failure {
    /// `plant`, `controller`, `trajectory` or `logger`.
    pub process: String,
    /// e.g. `killed by signal 9 (SIGKILL)`, `exited with code 1`, or what the logger saw.
    pub how: String,
}

/// Contents of `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// Ticks the plant ran.
    pub ticks: u64,
    /// Ticks the scenario asked for.
    pub ticks_planned: u64,
    /// Why the run ended: an `EndReason` key (`completed`, `interrupted`, `dead_peer`,
    /// `non_finite`, `envelope`, `invalid_input`, `device_fault`, `overrun`), or `unknown`.
    pub end_reason: String,
    /// Valve voltage the plant announced it holds after the run (0 V: the safe state);
    /// absent when the plant never announced its end.
    pub final_valve_voltage_v: Option<f64>,
    /// Tracking indices.
    pub tracking: TrackingSummary,
    /// Timing figures.
    pub timing: TimingSummary,
    /// Sample accounting.
    pub samples: SampleCounts,
    /// What each service was granted and what its tick loop cost.
    pub services: Vec<ServiceReport>,
    /// The process that failed and how, when the run did not end as planned: the logger's
    /// own observation (a silent plant), replaced by the launcher's when it saw a child die;
    /// for an `overrun`, the late stage (`controller`, `plant` or `host`) with its stamps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<Failure>,
    /// The run-time parameter changes (`hil tune`) and the tracking indices between them;
    /// absent for a run never tuned.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tuning: Option<crate::tuning::TuningSummary>,
}

/// One service's end-of-run report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServiceReport {
    /// `plant`, `controller`, `trajectory` or `logger`.
    pub service: String,
    /// Process id.
    pub pid: u32,
    /// SCHED_FIFO priority granted.
    pub priority: u32,
    /// CPU pinned to, if any.
    pub cpu: Option<u32>,
    /// mlockall granted.
    pub lock_memory: bool,
    /// Ticks of the measured loop (after tick 0).
    pub loop_ticks: u64,
    /// Heap allocations in those ticks (any code in the process), if counted.
    pub loop_allocations: Option<u64>,
    /// Per tick.
    pub allocations_per_tick: Option<f64>,
    /// Resident memory after tick 0.
    pub resident_mib_start: f64,
    /// Resident memory at the end.
    pub resident_mib_end: f64,
    /// Lockstep: seconds its sends waited for a full subscriber (a slow or starved logger
    /// slows the run down by this much).
    #[serde(default)]
    pub delivery_wait_s: f64,
    /// Lockstep: sends that waited past `logger.stall_ms` for a subscriber whose process
    /// still ran (starved of CPU: a busy host), and went on waiting.
    #[serde(default)]
    pub delivery_long_waits: u64,
}

impl ServiceReport {
    /// The line of a peer, from its end-of-loop report.
    pub fn of(i: &ServiceInfo) -> Self {
        let name = ServiceId::from_wire(i.service).map_or("unknown", ServiceId::name);
        let counted = i.allocations_counted == 1;
        Self {
            service: name.into(),
            pid: i.pid,
            priority: i.priority,
            cpu: u32::try_from(i.cpu).ok(),
            lock_memory: i.lock_memory == 1,
            loop_ticks: i.loop_ticks,
            loop_allocations: counted.then_some(i.loop_allocations),
            allocations_per_tick: (counted && i.loop_ticks > 0)
                .then(|| i.loop_allocations as f64 / i.loop_ticks as f64),
            resident_mib_start: i.resident_bytes_start as f64 / 1048576.0,
            resident_mib_end: i.resident_bytes_end as f64 / 1048576.0,
            delivery_wait_s: i.delivery_wait_ns as f64 * 1e-9,
            delivery_long_waits: i.delivery_long_waits,
        }
    }

    /// The logger's own line: it has no tick loop of its own, `loop_ticks` counts the rows
    /// it wrote.
    pub fn logger(process: LoggerProcess, rows: u64) -> Self {
        let rss = process.resident_bytes.unwrap_or(0) as f64 / 1048576.0;
        Self {
            service: "logger".into(),
            pid: process.pid,
            priority: 0,
            cpu: None,
            lock_memory: false,
            loop_ticks: rows,
            loop_allocations: None,
            allocations_per_tick: None,
            resident_mib_start: rss,
            resident_mib_end: rss,
            delivery_wait_s: 0.0,
            delivery_long_waits: 0,
        }
    }
}

/// `end_reason` of the summary for the plant's `RunStatus::reason` (`None`: never announced).
pub fn end_reason_name(reason: Option<u32>) -> &'static str {
    match reason.and_then(EndReason::from_wire) {
        Some(r) if r != EndReason::None => r.key(),
        _ => "unknown",
    }
}
