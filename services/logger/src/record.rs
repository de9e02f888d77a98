//! The record of a run: samples in, rows out to a [`RowSink`] as soon as they are final,
//! statistics accumulated on the way, the [`Summary`] at the end. Nothing grows with the
//! length of the run but what the sink keeps, so a sink may stream and flush at will.
use hil_interfaces::{EndReason, RunPhase, RunStatus, ServiceId, ServiceInfo};

use crate::error::RecordError;
use crate::join::{Join, Sample, TickTopic};
use crate::run_stats::RunStats;
use crate::stats::SequenceTracker;
use crate::summary::{end_reason_name, Failure, SampleCounts, ServiceReport, Summary, TopicCounts};
// the record's inputs live with the summary they describe (so neither module needs this one)
pub use crate::summary::{LoggerProcess, RecordSpec};
use crate::ticks_csv::{RowSink, TicksRow};
use crate::tuning::Tuning;

/// Joins samples into rows, writes them to `S` and accumulates the statistics.
pub struct Record<S: RowSink> {
    spec: RecordSpec,
    join: Join,
    stats: RunStats,
    sink: S,
    finished: Option<RunStatus>,
    controller_skipped: u64,
    infos: Vec<ServiceInfo>,
    rows: u64,
    last_wake: Option<u64>,
    last_row: Option<TicksRow>,
    plant_silent_ms: Option<u64>,
    tuning: Tuning,
}

impl<S: RowSink> Record<S> {
    /// An empty record of a run of `spec`, writing to `sink`.
    pub fn new(spec: RecordSpec, sink: S) -> Self {
        Self {
            stats: RunStats::new(&spec),
            spec,
            join: Join::default(),
            sink,
            finished: None,
            controller_skipped: 0,
            infos: Vec::new(),
            rows: 0,
            last_wake: None,
            last_row: None,
            plant_silent_ms: None,
            tuning: Tuning::default(),
        }
    }

    /// Takes one sample; writes the rows it makes final.
    pub fn push(&mut self, sample: Sample) -> Result<(), RecordError> {
        if !self.join.push(&sample) {
            match sample {
                // the controller counts the ticks it skipped (sample k+1 superseded k)
                Sample::Telemetry(x) if x.service == (ServiceId::Controller as u32) => {
                    self.controller_skipped = self.controller_skipped.max(x.misses_total);
                }
                Sample::Info(x) => self.infos.push(x),
                Sample::Status(x) if x.phase() == Some(RunPhase::Finished) => self.finished = Some(x),
                Sample::PlantSilent { silence_ms } => self.plant_silent_ms = Some(silence_ms),
                Sample::Params(ack) => self.tuning.add_change(&ack),
                _ => {}
            }
        }
        self.write_ready()
    }

    fn write_ready(&mut self) -> Result<(), RecordError> {
        while let Some(t) = self.join.pop_ready() {
            let row = TicksRow::of(&t, self.spec.period_ns(), self.spec.realtime, self.last_wake);
            if let Some(tm) = t.plant_tm {
                self.last_wake = Some(tm.wake_mono_ns);
            }
            self.stats.add_row(&row);
            self.stats.add_wall(&t);
            self.tuning.add_row(row.tick, row.z1_m);
            self.sink.write(&row)?;
            self.rows += 1;
            self.last_row = Some(row);
        }
        Ok(())
    }

    /// Pushes the rows written so far out of the sink's buffers.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.sink.flush()
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// The sink.
    pub fn sink(&self) -> &S {
        &self.sink
    }

    /// The sink, to write beside the rows (the logger's MCAP recording).
    pub fn sink_mut(&mut self) -> &mut S {
        &mut self.sink
    }

    /// What the record was made for.
    pub fn spec(&self) -> &RecordSpec {
        &self.spec
    }

    /// The statistics so far.
    pub fn stats(&self) -> &RunStats {
        &self.stats
    }

    /// The newest row written.
    pub fn last_row(&self) -> Option<&TicksRow> {
        self.last_row.as_ref()
    }

    /// The plant's end of run, once received.
    pub fn finished(&self) -> Option<RunStatus> {
        self.finished
    }

    /// Samples lost in transport so far (sequence gaps between received ticks).
    pub fn lost_so_far(&self) -> u64 {
        let all: u64 = TickTopic::ALL.iter().map(|&t| self.join.sequence(t).lost).sum();
        all - self.controller_skipped.min(self.join.sequence(TickTopic::Command).lost)
    }

    /// Writes the remaining rows, flushes the sink and returns the summary and the sink.
    pub fn finish(mut self, logger: LoggerProcess) -> Result<(Summary, S), RecordError> {
        // the plant's own count; without its end of run, the newest plant tick
        let ticks = self.finished.map_or(self.join.newest(TickTopic::PlantState).map_or(0, |t| t + 1), |f| f.ticks);
        // A run that did not complete: interrupted (every service got the stop signal at
        // once, and the controller may leave a few ticks before the plant notices it), a dead
        // or stopped controller the plant held the command for until its limit, a fault, a
        // plant gone: the commands missing after the controller's last one were never sent,
        // not lost in transport (a replay then checks the ticks it answered)
        if self.finished.is_none_or(|f| f.reason != EndReason::Completed as u32) {
            let answered = self.join.newest(TickTopic::Command).map_or(0, |t| t + 1);
            self.controller_skipped += ticks.saturating_sub(answered);
        }
        self.join.close(ticks);
        self.write_ready()?;
        self.sink.flush()?;
        let mut services: Vec<ServiceReport> = self.infos.iter().map(ServiceReport::of).collect();
        services.sort_by_key(|r| r.service.clone());
        services.push(ServiceReport::logger(logger, self.rows));
        let summary = Summary {
            scenario: self.spec.scenario.clone(),
            mode: self.spec.mode().into(),
            ticks,
            ticks_planned: self.spec.ticks_planned,
            // without the plant's end of run, what the logger itself saw, if anything
            end_reason: match (self.finished, self.plant_silent_ms) {
                (None, Some(_)) => EndReason::DeadPeer.key(),
                (f, _) => end_reason_name(f.map(|f| f.reason)),
            }
            .into(),
            failure: self.plant_silent_ms.filter(|_| self.finished.is_none()).map(|ms| Failure {
                process: "plant".into(),
                how: format!(
                    "published nothing for {ms} ms after tick {} (the logger took it for dead)",
                    ticks.saturating_sub(1)
                ),
            }),
            final_valve_voltage_v: self.finished.map(|f| f.valve_voltage_v),
            tracking: self.stats.tracking(),
            timing: self.stats.timing(ticks),
            samples: self.sample_counts(),
            services,
            tuning: self.tuning.finish(),
        };
        Ok((summary, self.sink))
    }

    /// Per-topic accounting once the join is closed; commands the controller never sent
    /// are not transport losses.
    fn sample_counts(&self) -> SampleCounts {
        let seq = |t: TickTopic| self.join.sequence(t);
        let mut command = seq(TickTopic::Command);
        let not_sent = self.controller_skipped.min(command.lost);
        command.lost -= not_sent;
        let all = [
            seq(TickTopic::Sensor),
            seq(TickTopic::Setpoint),
            command,
            seq(TickTopic::PlantState),
            seq(TickTopic::PlantTelemetry),
        ];
        let c = |s: &SequenceTracker| TopicCounts { received: s.received, lost: s.lost };
        SampleCounts {
            lost: all.iter().map(|s| s.lost).sum(),
            commands_not_sent: not_sent,
            sensor: c(&all[0]),
            setpoint: c(&all[1]),
            command: c(&all[2]),
            plant_state: c(&all[3]),
            plant_telemetry: c(&all[4]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ticks_csv::TicksCsv;
    use hil_interfaces::{
        plant_status, Command, EndReason, PlantState, RunPhase, RunStatus, SensorSample, ServiceId, ServiceInfo,
        Setpoint, Telemetry,
    };

    fn spec(ticks: u64, realtime: bool) -> RecordSpec {
        RecordSpec {
            scenario: "test".into(),
            realtime,
            period_us: 500,
            ticks_planned: ticks,
            window_s: ticks as f64 * 500e-6 / 2.0,
            valve_limit_v: 10.0,
        }
    }
    const ME: LoggerProcess = LoggerProcess { pid: 7, resident_bytes: Some(1 << 20) };

    fn sensor(tick: u64) -> Sample {
        Sample::Sensor(SensorSample {
            tick,
            sample_time_ns: tick * 500_000,
            position_m: 0.001 * tick as f64,
            p1_pa: 5e6,
            p2_pa: 5e6,
            velocity_m_per_s: 0.0,
            status: 0,
            spin_us: 0,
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
            spin_us: 0,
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
                fault_detail: 0,
            }),
            Sample::Telemetry(Telemetry {
                tick,
                service: (ServiceId::Plant as u32),
                status,
                deadline_mono_ns: 500_000 * tick,
                wake_mono_ns: 500_000 * tick + 900 + tick,
                peer_mono_ns: if miss { 0 } else { 1300 + tick },
                done_mono_ns: 500_000 * tick + 1400 + tick,
                compute_ns: 10,
                misses_total: 0,
            }),
        ]
    }
    fn controller_skipped(n: u64) -> Sample {
        Sample::Telemetry(Telemetry {
            tick: 3,
            service: (ServiceId::Controller as u32),
            status: 0,
            deadline_mono_ns: 0,
            wake_mono_ns: 0,
            peer_mono_ns: 0,
            done_mono_ns: 0,
            compute_ns: 0,
            misses_total: n,
        })
    }
    fn finished(ticks: u64) -> Sample {
        Sample::Status(RunStatus {
            phase: RunPhase::Finished as u32,
            reason: EndReason::Completed as u32,
            t0_mono_ns: 0,
            period_ns: 500_000,
            ticks,
            deadline_misses: 0,
            valve_voltage_v: 0.0,
        })
    }

    /// Every sample of ticks `0..n`, tick by tick.
    fn whole(n: u64) -> Vec<Sample> {
        let mut v = Vec::new();
        for k in 0..n {
            v.extend([setpoint(k), sensor(k), command(k)]);
            v.extend(state(k, false));
        }
        v
    }

    fn run<S: RowSink>(spec: RecordSpec, sink: S, samples: impl IntoIterator<Item = Sample>) -> (Summary, S) {
        let mut r = Record::new(spec, sink);
        for x in samples {
            r.push(x).unwrap();
        }
        r.finish(ME).unwrap()
    }

    #[test]
    fn a_late_command_still_lands_in_its_row_and_skips_are_not_losses() {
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
        order.push(controller_skipped(1));
        let (summary, csv) = run(spec(4, false), TicksCsv::new(Vec::new()), order);
        let text = String::from_utf8(csv.into_inner().unwrap()).unwrap();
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
        assert_eq!(summary.end_reason, "unknown", "no FINISHED status");
    }

    #[test]
    fn commands_after_the_controllers_last_one_in_a_run_that_did_not_complete_were_not_sent() {
        let mut order = vec![setpoint(0), setpoint(1), setpoint(2), setpoint(3)];
        for k in 0..4 {
            order.push(sensor(k));
            if k < 2 {
                order.push(command(k));
            }
            order.extend(state(k, k >= 2));
        }
        let stop = |reason: EndReason| {
            Sample::Status(RunStatus {
                phase: RunPhase::Finished as u32,
                reason: reason as u32,
                t0_mono_ns: 0,
                period_ns: 500_000,
                ticks: 4,
                deadline_misses: 2,
                valve_voltage_v: 0.0,
            })
        };
        let (s, _) =
            run(spec(4, false), TicksCsv::new(Vec::new()), [&order[..], &[stop(EndReason::Interrupted)]].concat());
        assert_eq!((s.samples.lost, s.samples.commands_not_sent), (0, 2));
        // a dead controller (the plant held its command to the limit, then ended the run)
        let (s, _) =
            run(spec(4, false), TicksCsv::new(Vec::new()), [&order[..], &[stop(EndReason::DeadPeer)]].concat());
        assert_eq!((s.samples.lost, s.samples.commands_not_sent), (0, 2));
        // in a completed run the same gap is a loss
        let (s, _) =
            run(spec(4, false), TicksCsv::new(Vec::new()), [&order[..], &[stop(EndReason::Completed)]].concat());
        assert_eq!((s.samples.lost, s.samples.commands_not_sent), (2, 0));
    }

    #[test]
    fn the_share_of_ticks_at_the_valve_limit_is_counted() {
        let mut order = vec![setpoint(0), setpoint(1), setpoint(2), setpoint(3)];
        for k in 0..4 {
            order.push(sensor(k));
            order.push(command(k));
            let mut st = state(k, false);
            if let Sample::State(x) = &mut st[0] {
                // ±10 V (the limit) on ticks 1 and 3, 9.9 V on tick 2
                x.applied_voltage_v = [0.0, 10.0, 9.9, -10.0][k as usize];
            }
            order.extend(st);
        }
        let (s, _) = run(spec(4, false), TicksCsv::new(Vec::new()), order);
        assert_eq!(s.tracking.valve_saturated_share, Some(0.5));
    }

    #[test]
    fn a_plant_the_logger_found_silent_is_named_as_the_failure_and_a_dead_peer() {
        let mut order = vec![setpoint(0), setpoint(1), sensor(0), command(0)];
        order.extend(state(0, false));
        order.push(sensor(1));
        order.extend(state(1, false));
        order.push(Sample::PlantSilent { silence_ms: 61 });
        let (summary, _) = run(spec(4, false), TicksCsv::new(Vec::new()), order.clone());
        assert_eq!((summary.ticks, summary.end_reason.as_str()), (2, "dead_peer"));
        let f = summary.failure.expect("named");
        assert_eq!(f.process, "plant");
        assert!(f.how.contains("61 ms after tick 1"), "{}", f.how);
        assert_eq!(summary.final_valve_voltage_v, None, "the logger cannot know the valve");
        // the plant's own end of run, when it came after all, is what the summary says
        order.push(finished(2));
        let (summary, _) = run(spec(4, false), TicksCsv::new(Vec::new()), order);
        assert_eq!((summary.end_reason.as_str(), summary.failure), ("completed", None));
    }

    #[test]
    fn the_header_and_columns_of_ticks_csv_are_the_documented_ones() {
        let (_, csv) = run(spec(1, false), TicksCsv::new(Vec::new()), whole(1));
        let text = String::from_utf8(csv.into_inner().unwrap()).unwrap();
        let mut lines = text.lines();
        assert_eq!(
            lines.next().unwrap(),
            "tick,t_s,x_d_m,v_d_m_per_s,a_d_m_per_s2,j_d_m_per_s3,x_m,v_m_per_s,x_meas_m,v_meas_m_per_s,\
p1_pa,p2_pa,p1_true_pa,p2_true_pa,u_v,u_applied_v,z1_m,deadline_miss,sensor_status,command_status,\
plant_status,wake_lateness_us,loop_latency_us,controller_compute_us,period_error_us,\
stage_sensor_to_controller_us,stage_controller_us,stage_command_to_plant_us,plant_compute_us"
        );
        // lockstep: no wake-up lateness; velocity not valid: empty
        assert_eq!(
            lines.next().unwrap(),
            "0,0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0,,5000000.0,5000000.0,0.0,0.0,0.0,0.0,0.0,0,0,0,0,,0.3,0.1,,0.1,0.1,0.1,0.01"
        );
    }

    #[test]
    fn rows_wait_for_every_topic_and_are_released_in_tick_order() {
        let mut r = Record::new(spec(3, false), Vec::new());
        for x in [sensor(1), setpoint(1), sensor(0), setpoint(0), command(0)] {
            r.push(x).unwrap();
        }
        assert_eq!(r.rows(), 0, "no plant state yet");
        for x in state(0, false) {
            r.push(x).unwrap();
        }
        assert_eq!(r.rows(), 1);
        // the plant's tick 1 arrives before command 1: row 1 waits for it
        for x in state(1, false) {
            r.push(x).unwrap();
        }
        assert_eq!(r.rows(), 1, "command 1 may still come");
        r.push(command(1)).unwrap();
        assert_eq!(r.sink().iter().map(|row| row.tick).collect::<Vec<_>>(), [0, 1]);
        let (s, rows) = r.finish(ME).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(s.ticks, 2, "the newest plant tick, without FINISHED");
        assert_eq!(s.samples.lost, 0);
    }

    #[test]
    fn a_topic_that_moved_on_releases_the_row_and_the_gap_is_counted() {
        // sensor 1 is lost in transport: sensor 2 tells the join it will never come
        let mut samples: Vec<Sample> =
            whole(3).into_iter().filter(|s| !matches!(s, Sample::Sensor(x) if x.tick == 1)).collect();
        samples.push(finished(3));
        let mut r = Record::new(spec(3, false), Vec::new());
        for x in samples {
            r.push(x).unwrap();
        }
        assert_eq!(r.rows(), 3, "row 1 released before the end of the run");
        let (s, rows) = r.finish(ME).unwrap();
        assert_eq!((rows[1].x_meas_m, rows[1].z1_m, rows[1].u_v), (None, None, Some(1.0)));
        assert_eq!((s.samples.lost, s.samples.sensor.lost, s.samples.sensor.received), (1, 1, 2));
        assert_eq!(s.tracking.whole_run.unwrap().samples, 2);
        assert_eq!(s.end_reason, "completed");
    }

    #[test]
    fn the_end_of_run_counts_the_missing_tail_and_drops_setpoints_ahead() {
        // the plant ran 4 ticks; the trajectory published 2 ahead; the last sensor, state and
        // telemetry never arrived
        let never = |s: &Sample| {
            matches!(TickTopic::of(s), Some((TickTopic::Sensor | TickTopic::PlantState | TickTopic::PlantTelemetry, 3)))
        };
        let mut samples: Vec<Sample> = whole(4).into_iter().filter(|s| !never(s)).collect();
        samples.extend([setpoint(4), setpoint(5), finished(4)]);
        let (s, rows) = run(spec(4, false), Vec::new(), samples);
        assert_eq!(rows.iter().map(|r| r.tick).collect::<Vec<_>>(), [0, 1, 2, 3]);
        assert_eq!(s.ticks, 4);
        assert_eq!((s.samples.sensor.lost, s.samples.plant_state.lost, s.samples.plant_telemetry.lost), (1, 1, 1));
        assert_eq!((s.samples.setpoint.received, s.samples.setpoint.lost), (6, 0));
        assert_eq!(s.samples.lost, 3);
    }

    #[test]
    fn a_sample_for_a_written_row_is_counted_but_not_joined() {
        let mut samples = whole(3);
        // command 0 again, after row 0 was written
        samples.push(command(0));
        let (s, rows) = run(spec(3, false), Vec::new(), samples);
        assert_eq!(rows.len(), 3);
        assert_eq!((s.samples.command.received, s.samples.command.lost), (4, 0));
        assert_eq!(s.samples.lost, 0);
    }

    #[test]
    fn a_dead_publisher_does_not_hold_rows_forever() {
        let n = crate::join::MAX_PENDING_ROWS as u64 + 10;
        let mut r = Record::new(spec(n, false), Vec::new());
        for k in 0..n {
            r.push(sensor(k)).unwrap();
        }
        assert_eq!(r.rows(), 10, "only the rows beyond the bound are released");
    }

    #[test]
    fn statistics_follow_the_rows() {
        // real time: wake lateness (900 + k ns) and period error (|1 ns|) exist
        let (s, rows) = run(spec(8, true), Vec::new(), whole(8).into_iter().chain([finished(8)]));
        let t = &s.timing;
        let lateness = t.wake_lateness_us.unwrap();
        assert_eq!((lateness.count, lateness.min, lateness.max), (8, 0.9, 0.907));
        assert_eq!(t.period_error_us.unwrap().count, 7);
        assert_eq!(rows[2].wake_lateness_us, Some(0.902));
        assert_eq!(t.loop_latency_us.unwrap().p50, 0.3);
        assert_eq!(t.stage_sensor_to_controller_us.unwrap().max, 0.1);
        assert_eq!(t.stage_controller_us.unwrap().max, 0.1);
        assert_eq!(t.stage_command_to_plant_us.unwrap().max, 0.1);
        assert_eq!(t.controller_compute_us.unwrap().count, 8);
        assert!(t.ticks_per_s.unwrap() > 0.0);
        // z1 = 0.001·k mm … in m; the window is the last 4 ticks (4..8)
        let tr = &s.tracking;
        assert_eq!((tr.samples, tr.whole_run.unwrap().samples), (4, 8));
        assert!((tr.me_mm.unwrap() - 7.0).abs() < 1e-12 && (tr.mu_mm.unwrap() - 5.5).abs() < 1e-12, "{tr:?}");
        assert!((tr.sigma_mm.unwrap() - 1.25f64.sqrt()).abs() < 1e-12);
        assert!((tr.whole_run.unwrap().mu_mm - 3.5).abs() < 1e-12);
        // lockstep: none of the wall-clock wake-up figures
        let (s, rows) = run(spec(8, false), Vec::new(), whole(8));
        assert!(s.timing.wake_lateness_us.is_none() && s.timing.period_error_us.is_none());
        assert!(rows.iter().all(|r| r.wake_lateness_us.is_none()));
        assert_eq!(s.mode, "lockstep");
    }

    #[test]
    fn a_summary_rebuilt_from_ticks_csv_has_the_loggers_figures() {
        // real time, a missed tick (late command), a lost sensor sample and a skipped command
        let mut samples: Vec<Sample> = Vec::new();
        for k in 0..50u64 {
            if k != 7 {
                samples.push(sensor(k));
            }
            samples.push(setpoint(k));
            if k != 20 {
                samples.push(command(k));
            }
            samples.extend(state(k, k == 20 || k == 21));
        }
        samples.push(finished(50));
        let (live, csv) = run(spec(50, true), TicksCsv::new(Vec::new()), samples);
        let bytes = csv.into_inner().unwrap();
        let mut rows = 0;
        let rebuilt = crate::rebuild(&bytes[..], &spec(50, true), &[], |_| rows += 1).unwrap();
        assert_eq!(rows, 50);
        assert_eq!(rebuilt.end_reason, crate::PARTIAL);
        assert_eq!((rebuilt.ticks, rebuilt.ticks_planned), (live.ticks, live.ticks_planned));
        assert_eq!(rebuilt.tracking, live.tracking);
        let mut timing = live.timing.clone();
        timing.ticks_per_s = None;
        assert_eq!(rebuilt.timing, timing, "every percentile from the rows alone");
        assert_eq!(rebuilt.samples.sensor, live.samples.sensor);
        assert_eq!(rebuilt.samples.plant_state, live.samples.plant_state);
        // the rows cannot tell a skipped command from a lost one
        assert_eq!(rebuilt.samples.command.lost, live.samples.command.lost + live.samples.commands_not_sent);
        // a torn last line (killed while writing) is ignored
        let cut = &bytes[..bytes.len() - 9];
        let torn = crate::rebuild(cut, &spec(50, true), &[], |_| {}).unwrap();
        assert_eq!(torn.ticks, 49);
    }

    #[test]
    fn the_window_counts_back_from_the_planned_end() {
        let mut sp = spec(20_000, false);
        sp.window_s = 4.0;
        assert_eq!(sp.window_start_tick(), 12_000);
        sp.window_s = 20.0;
        assert_eq!(sp.window_start_tick(), 0);
    }

    #[test]
    fn the_summary_reads_back_as_written() {
        let mut samples = whole(5);
        samples.push(Sample::Info(ServiceInfo {
            service: (ServiceId::Controller as u32),
            pid: 42,
            priority: 0,
            cpu: -1,
            lock_memory: 0,
            allocations_counted: 1,
            loop_ticks: 4,
            loop_allocations: 0,
            resident_bytes_start: 1 << 21,
            resident_bytes_end: 1 << 21,
            delivery_wait_ns: 0,
            delivery_long_waits: 0,
        }));
        samples.push(finished(5));
        let (s, _) = run(spec(5, true), Vec::new(), samples);
        let text = serde_json::to_string_pretty(&s).unwrap();
        let back: Summary = serde_json::from_str(&text).unwrap();
        assert_eq!(back, s);
        assert_eq!(serde_json::to_string_pretty(&back).unwrap(), text);
        assert_eq!(s.services.iter().map(|r| r.service.as_str()).collect::<Vec<_>>(), ["controller", "logger"]);
        assert_eq!((s.services[1].pid, s.services[1].loop_ticks, s.services[1].resident_mib_end), (7, 5, 1.0));
    }
}
