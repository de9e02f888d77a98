//! Joining samples by tick into rows, `ticks.csv`, and the run summary.
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use hil_interfaces::*;
use hil_logger::{LatencyStats, Percentiles, RunLength, SequenceTracker, TrackingIndices};
use hil_scenario::{Mode, Scenario};
use serde::Serialize;

use crate::Sample;

type Error = Box<dyn std::error::Error + Send + Sync>;

/// Topic indices of the per-topic accounting (`seq`, `newest`).
const SENSOR: usize = 0;
const SETPOINT: usize = 1;
const COMMAND: usize = 2;
const STATE: usize = 3;
const PLANT_TELEMETRY: usize = 4;

/// Most rows held back waiting for samples (a dead publisher must not grow memory).
const MAX_PENDING_ROWS: usize = 65_536;

#[derive(Debug, Default, Clone, Copy)]
struct Partial {
    sensor: Option<SensorSample>,
    setpoint: Option<Setpoint>,
    command: Option<Command>,
    state: Option<PlantState>,
    plant_tm: Option<Telemetry>,
}

impl Partial {
    /// Whether row `tick` can be written: each topic delivers its ticks in order, so a
    /// sample that is missing while its topic has already delivered a later tick will
    /// never come (a late command still arrives before the next one and lands in its row).
    fn is_final(&self, tick: u64, newest: &[Option<u64>; 5]) -> bool {
        let have = [
            self.sensor.is_some(),
            self.setpoint.is_some(),
            self.command.is_some(),
            self.state.is_some(),
            self.plant_tm.is_some(),
        ];
        have.iter().zip(newest).all(|(&h, n)| h || n.is_some_and(|n| n > tick))
    }
}

/// One row of `ticks.csv`. Every float is written in the shortest form that reads back
/// to the same bits, so two runs can be compared bit for bit from their CSV files.
#[derive(Debug, Serialize)]
struct Row {
    tick: u64,
    t_s: f64,
    x_d_m: Option<f64>,
    v_d_m_per_s: Option<f64>,
    a_d_m_per_s2: Option<f64>,
    j_d_m_per_s3: Option<f64>,
    x_m: Option<f64>,
    v_m_per_s: Option<f64>,
    x_meas_m: Option<f64>,
    v_meas_m_per_s: Option<f64>,
    p1_pa: Option<f64>,
    p2_pa: Option<f64>,
    p1_true_pa: Option<f64>,
    p2_true_pa: Option<f64>,
    u_v: Option<f64>,
    u_applied_v: Option<f64>,
    z1_m: Option<f64>,
    deadline_miss: u8,
    sensor_status: Option<u32>,
    command_status: Option<u32>,
    plant_status: Option<u32>,
    wake_lateness_us: Option<f64>,
    loop_latency_us: Option<f64>,
    controller_compute_us: Option<f64>,
}

/// Per-topic sample accounting.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TopicCounts {
    /// Samples received.
    pub received: u64,
    /// Ticks never received.
    pub lost: u64,
}

/// `samples` of the summary.
#[derive(Debug, Clone, Default, Serialize)]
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
#[derive(Debug, Clone, Serialize)]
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
}

/// `timing` of the summary (µs).
#[derive(Debug, Clone, Serialize)]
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

/// Contents of `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// Ticks the plant ran.
    pub ticks: u64,
    /// Ticks the scenario asked for.
    pub ticks_planned: u64,
    /// Why the run ended (`completed`, `interrupted`, `dead_peer`, `non_finite`, `unknown`).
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
}

/// One service's end-of-run report.
#[derive(Debug, Clone, Serialize)]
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
}

impl ServiceReport {
    fn of(i: &ServiceInfo) -> Self {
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
        }
    }
}

/// Joins samples into rows and accumulates the statistics.
pub struct TickWriter {
    csv: csv::Writer<BufWriter<File>>,
    pending: BTreeMap<u64, Partial>,
    next_row: u64,
    /// Newest tick received per topic (sensor, setpoint, command, state, plant telemetry).
    newest: [Option<u64>; 5],
    scenario: Scenario,
    window_start_tick: u64,
    z1_window: Vec<f64>,
    z1_all: Vec<f64>,
    seq: [SequenceTracker; 5],
    misses: RunLength,
    lateness: LatencyStats,
    period_error: LatencyStats,
    loop_latency: LatencyStats,
    compute: LatencyStats,
    stage1: LatencyStats,
    stage2: LatencyStats,
    stage3: LatencyStats,
    plant_compute: LatencyStats,
    last_wake: Option<u64>,
    first_wake: Option<u64>,
    last_done: Option<u64>,
    finished: Option<RunStatus>,
    controller_skipped: u64,
    plant_late: u64,
    infos: Vec<ServiceInfo>,
    rows: u64,
}

impl TickWriter {
    /// Creates `ticks.csv` in `dir`.
    pub fn create(dir: &Path, s: &Scenario) -> Result<Self, Error> {
        let path = dir.join("ticks.csv");
        let file = File::create(&path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let ticks = s.ticks();
        let window_ticks = (s.window_s() / s.timing.period_s()).round() as u64;
        Ok(Self {
            csv: csv::Writer::from_writer(BufWriter::with_capacity(1 << 20, file)),
            pending: BTreeMap::new(),
            next_row: 0,
            newest: [None; 5],
            scenario: s.clone(),
            window_start_tick: ticks.saturating_sub(window_ticks),
            z1_window: Vec::new(),
            z1_all: Vec::new(),
            seq: Default::default(),
            misses: RunLength::default(),
            lateness: LatencyStats::default(),
            period_error: LatencyStats::default(),
            loop_latency: LatencyStats::default(),
            compute: LatencyStats::default(),
            stage1: LatencyStats::default(),
            stage2: LatencyStats::default(),
            stage3: LatencyStats::default(),
            plant_compute: LatencyStats::default(),
            last_wake: None,
            first_wake: None,
            last_done: None,
            finished: None,
            controller_skipped: 0,
            plant_late: 0,
            infos: Vec::new(),
            rows: 0,
        })
    }

    /// Takes one sample.
    pub fn push(&mut self, sample: Sample) -> Result<(), Error> {
        match sample {
            Sample::Sensor(x) => self.join(SENSOR, x.tick, |p| p.sensor = Some(x)),
            Sample::Setpoint(x) => self.join(SETPOINT, x.tick, |p| p.setpoint = Some(x)),
            Sample::Command(x) => self.join(COMMAND, x.tick, |p| p.command = Some(x)),
            Sample::State(x) => self.join(STATE, x.tick, |p| p.state = Some(x)),
            Sample::Telemetry(x) => {
                if x.service == ServiceId::Controller as u32 {
                    self.controller_skipped = self.controller_skipped.max(x.misses_total);
                }
                if x.service == ServiceId::Plant as u32 {
                    self.join(PLANT_TELEMETRY, x.tick, |p| p.plant_tm = Some(x));
                }
            }
            Sample::Info(x) => self.infos.push(x),
            Sample::Status(x) => {
                if x.phase() == Some(RunPhase::Finished) {
                    self.finished = Some(x);
                }
            }
        }
        self.flush_ready(false)
    }

    /// Accounts for a sample of `topic` at `tick` and stores it in its row with `set`. A
    /// sample for a row already written is late: it is counted but cannot be joined.
    fn join(&mut self, topic: usize, tick: u64, set: impl FnOnce(&mut Partial)) {
        self.seq[topic].observe(tick);
        self.newest[topic] = Some(self.newest[topic].map_or(tick, |t| t.max(tick)));
        if tick >= self.next_row {
            set(self.pending.entry(tick).or_default());
        }
    }

    fn flush_ready(&mut self, all: bool) -> Result<(), Error> {
        while let Some((&tick, p)) = self.pending.first_key_value() {
            if !(all || p.is_final(tick, &self.newest) || self.pending.len() > MAX_PENDING_ROWS) {
                break;
            }
            let p = *p;
            self.pending.remove(&tick);
            self.write_row(tick, &p)?;
            self.next_row = tick + 1;
        }
        Ok(())
    }

    fn write_row(&mut self, tick: u64, p: &Partial) -> Result<(), Error> {
        let period_ns = self.scenario.timing.period_ns();
        let miss = p.state.is_some_and(|s| s.status & plant_status::DEADLINE_MISS != 0);
        self.plant_late += p.state.is_some_and(|s| s.status & plant_status::PLANT_LATE != 0) as u64;
        self.misses.push(miss);
        let z1 = match (p.sensor, p.setpoint) {
            (Some(s), Some(d)) => Some(s.position_m - d.position_m),
            _ => None,
        };
        if let Some(z) = z1 {
            self.z1_all.push(z);
            if tick >= self.window_start_tick {
                self.z1_window.push(z);
            }
        }
        let realtime = self.scenario.run.mode == Mode::Realtime;
        let mut lateness_us = None;
        let mut latency_us = None;
        if let Some(tm) = p.plant_tm {
            if realtime {
                let late = tm.wake_mono_ns as i64 - tm.deadline_mono_ns as i64;
                self.lateness.record_ns(late);
                lateness_us = Some(late as f64 / 1000.0);
                if let Some(prev) = self.last_wake {
                    let err = tm.wake_mono_ns as i64 - prev as i64 - period_ns as i64;
                    self.period_error.record_ns(err.abs());
                }
            }
            self.last_wake = Some(tm.wake_mono_ns);
            self.first_wake.get_or_insert(tm.wake_mono_ns);
            self.last_done = Some(tm.done_mono_ns);
            self.plant_compute.record_ns(tm.compute_ns as i64);
            if let (Some(s), true) = (p.sensor, tm.peer_mono_ns != 0) {
                let l = tm.peer_mono_ns as i64 - s.published_mono_ns as i64;
                self.loop_latency.record_ns(l);
                latency_us = Some(l as f64 / 1000.0);
            }
        }
        if let Some(c) = p.command {
            self.compute.record_ns(c.compute_ns as i64);
            if let Some(s) = p.sensor {
                self.stage1.record_ns(c.sensor_received_mono_ns as i64 - s.published_mono_ns as i64);
            }
            self.stage2.record_ns(c.published_mono_ns as i64 - c.sensor_received_mono_ns as i64);
            if let Some(tm) = p.plant_tm.filter(|t| t.peer_mono_ns != 0) {
                self.stage3.record_ns(tm.peer_mono_ns as i64 - c.published_mono_ns as i64);
            }
        }
        let row = Row {
            tick,
            t_s: (tick * period_ns) as f64 * 1e-9,
            x_d_m: p.setpoint.map(|d| d.position_m),
            v_d_m_per_s: p.setpoint.map(|d| d.velocity_m_per_s),
            a_d_m_per_s2: p.setpoint.map(|d| d.acceleration_m_per_s2),
            j_d_m_per_s3: p.setpoint.map(|d| d.jerk_m_per_s3),
            x_m: p.state.map(|s| s.position_m),
            v_m_per_s: p.state.map(|s| s.velocity_m_per_s),
            x_meas_m: p.sensor.map(|s| s.position_m),
            v_meas_m_per_s: p
                .sensor
                .filter(|s| s.status & sensor_status::VELOCITY_VALID != 0)
                .map(|s| s.velocity_m_per_s),
            p1_pa: p.sensor.map(|s| s.p1_pa),
            p2_pa: p.sensor.map(|s| s.p2_pa),
            p1_true_pa: p.state.map(|s| s.p1_pa),
            p2_true_pa: p.state.map(|s| s.p2_pa),
            u_v: p.command.map(|c| c.valve_voltage_v),
            u_applied_v: p.state.map(|s| s.applied_voltage_v),
            z1_m: z1,
            deadline_miss: miss as u8,
            sensor_status: p.sensor.map(|s| s.status),
            command_status: p.command.map(|c| c.status),
            plant_status: p.state.map(|s| s.status),
            wake_lateness_us: lateness_us,
            loop_latency_us: latency_us,
            controller_compute_us: p.command.map(|c| c.compute_ns as f64 / 1000.0),
        };
        self.csv.serialize(row).map_err(|e| format!("ticks.csv: {e}"))?;
        self.rows += 1;
        Ok(())
    }

    /// Writes the remaining rows, flushes `ticks.csv` and returns the summary.
    pub fn finish(mut self) -> Result<Summary, Error> {
        let ticks = self.finished.map_or(self.newest[STATE].map_or(0, |t| t + 1), |f| f.ticks);
        // setpoints the trajectory published ahead of a run that ended early are not ticks
        self.pending.retain(|&t, _| t < ticks);
        self.flush_ready(true)?;
        self.csv.flush().map_err(|e| format!("ticks.csv: {e}"))?;
        if ticks > 0 {
            for s in self.seq.iter_mut() {
                s.close(ticks - 1);
            }
        }
        // commands the controller never sent are not transport losses
        let not_sent = self.controller_skipped.min(self.seq[COMMAND].lost);
        self.seq[COMMAND].lost -= not_sent;
        let c = |s: &SequenceTracker| TopicCounts { received: s.received, lost: s.lost };
        let samples = SampleCounts {
            lost: self.seq.iter().map(|s| s.lost).sum(),
            commands_not_sent: not_sent,
            sensor: c(&self.seq[SENSOR]),
            setpoint: c(&self.seq[SETPOINT]),
            command: c(&self.seq[COMMAND]),
            plant_state: c(&self.seq[STATE]),
            plant_telemetry: c(&self.seq[PLANT_TELEMETRY]),
        };
        let window = TrackingIndices::of(&self.z1_window);
        let reason = match self.finished.and_then(|f| f.end_reason()) {
            Some(r) if r != EndReason::None => r.key(),
            _ => "unknown",
        };
        let ticks_per_s = match (self.first_wake, self.last_done) {
            (Some(a), Some(b)) if b > a && ticks > 1 => Some(ticks as f64 / ((b - a) as f64 * 1e-9)),
            _ => None,
        };
        Ok(Summary {
            scenario: self.scenario.name.clone(),
            mode: self.scenario.run.mode.as_str().into(),
            ticks,
            ticks_planned: self.scenario.ticks(),
            end_reason: reason.into(),
            final_valve_voltage_v: self.finished.map(|f| f.valve_voltage_v),
            tracking: TrackingSummary {
                window_s: self.scenario.window_s(),
                me_mm: window.map(|w| w.me_mm),
                mu_mm: window.map(|w| w.mu_mm),
                sigma_mm: window.map(|w| w.sigma_mm),
                samples: window.map_or(0, |w| w.samples),
                whole_run: TrackingIndices::of(&self.z1_all),
            },
            timing: TimingSummary {
                deadline_misses: self.misses.total,
                max_consecutive_misses: self.misses.longest,
                misses_plant_late: self.plant_late,
                wake_lateness_us: self.lateness.percentiles_us(),
                period_error_us: self.period_error.percentiles_us(),
                loop_latency_us: self.loop_latency.percentiles_us(),
                controller_compute_us: self.compute.percentiles_us(),
                stage_sensor_to_controller_us: self.stage1.percentiles_us(),
                stage_controller_us: self.stage2.percentiles_us(),
                stage_command_to_plant_us: self.stage3.percentiles_us(),
                plant_compute_us: self.plant_compute.percentiles_us(),
                ticks_per_s,
            },
            samples,
            services: {
                let mut v: Vec<ServiceReport> = self.infos.iter().map(ServiceReport::of).collect();
                v.sort_by_key(|r| r.service.clone());
                let rss = hil_runtime::resident_bytes().unwrap_or(0) as f64 / 1048576.0;
                v.push(ServiceReport {
                    service: "logger".into(),
                    pid: std::process::id(),
                    priority: 0,
                    cpu: None,
                    lock_memory: false,
                    loop_ticks: self.rows,
                    loop_allocations: None,
                    allocations_per_tick: None,
                    resident_mib_start: rss,
                    resident_mib_end: rss,
                });
                v
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor(tick: u64) -> Sample {
        Sample::Sensor(SensorSample {
            tick,
            sample_time_ns: tick * 500_000,
            position_m: 0.001 * tick as f64,
            p1_pa: 5e6,
            p2_pa: 5e6,
            velocity_m_per_s: 0.0,
            status: 0,
            reserved: 0,
            published_mono_ns: 1000 + tick,
        })
    }
    fn setpoint(tick: u64) -> Sample {
        Sample::Setpoint(Setpoint {
            tick,
            sample_time_ns: 0,
            position_m: 0.0,
            velocity_m_per_s: 0.0,
            acceleration_m_per_s2: 0.0,
            jerk_m_per_s3: 0.0,
            status: 0,
            reserved: 0,
            published_mono_ns: 0,
        })
    }
    fn command(tick: u64) -> Sample {
        Sample::Command(Command {
            tick,
            valve_voltage_v: tick as f64,
            status: 0,
            reserved: 0,
            compute_ns: 100,
            sensor_received_mono_ns: 1100 + tick,
            published_mono_ns: 1200 + tick,
        })
    }
    fn state(tick: u64, miss: bool) -> [Sample; 2] {
        let status = if miss { plant_status::DEADLINE_MISS } else { 0 };
        [
            Sample::State(PlantState {
                tick,
                sample_time_ns: 0,
                position_m: 0.0,
                velocity_m_per_s: 0.0,
                p1_pa: 0.0,
                p2_pa: 0.0,
                applied_voltage_v: 0.0,
                status,
                reserved: 0,
            }),
            Sample::Telemetry(Telemetry {
                tick,
                service: ServiceId::Plant as u32,
                status,
                deadline_mono_ns: 0,
                wake_mono_ns: 900 + tick,
                peer_mono_ns: if miss { 0 } else { 1300 + tick },
                done_mono_ns: 1400 + tick,
                compute_ns: 10,
                misses_total: 0,
            }),
        ]
    }

    #[test]
    fn a_late_command_still_lands_in_its_row_and_skips_are_not_losses() {
        let dir = std::env::temp_dir().join(format!("hil-join-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let s =
            Scenario { run: hil_scenario::RunParams { mode: Mode::Lockstep, duration_s: 0.002 }, ..Default::default() };
        let mut w = TickWriter::create(&dir, &s).unwrap();
        // tick 1 is missed by the plant; its command arrives after the plant's ticks 2 and 3;
        // the command of tick 2 is never sent (skipped by the controller).
        let mut order = vec![setpoint(0), setpoint(1), setpoint(2), setpoint(3), sensor(0), command(0)];
        order.extend(state(0, false));
        order.push(sensor(1));
        order.extend(state(1, true));
        order.push(sensor(2));
        order.extend(state(2, true));
        order.push(sensor(3));
        order.extend(state(3, false));
        order.push(command(1));
        order.push(command(3));
        order.push(Sample::Telemetry(Telemetry {
            tick: 3,
            service: ServiceId::Controller as u32,
            status: 0,
            deadline_mono_ns: 0,
            wake_mono_ns: 0,
            peer_mono_ns: 0,
            done_mono_ns: 0,
            compute_ns: 0,
            misses_total: 1,
        }));
        for x in order {
            w.push(x).unwrap();
        }
        let summary = w.finish().unwrap();
        let text = std::fs::read_to_string(dir.join("ticks.csv")).unwrap();
        let rows: Vec<Vec<&str>> = text.lines().skip(1).map(|l| l.split(',').collect()).collect();
        let u_col = text.lines().next().unwrap().split(',').position(|h| h == "u_v").unwrap();
        assert_eq!(rows.len(), 4);
        assert_eq!(rows[1][u_col], "1.0", "late command joined");
        assert_eq!(rows[2][u_col], "", "skipped command absent");
        assert_eq!(rows[3][u_col], "3.0");
        assert_eq!(summary.samples.lost, 0);
        assert_eq!(summary.samples.commands_not_sent, 1);
        assert_eq!(summary.timing.deadline_misses, 2);
        assert_eq!(summary.timing.max_consecutive_misses, 2);
        assert_eq!(summary.ticks, 4);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
