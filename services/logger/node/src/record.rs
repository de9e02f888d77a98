//! The logger process's record: the core's [`Record`] writing `ticks.csv` into the output
//! folder, configured from the scenario, with this process's own line in the summary and the
//! snapshots of `hil/monitor`; and [`McapThread`], which writes `run.mcap` beside it.
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{bounded, unbounded, Receiver, RecvTimeoutError, Sender};

use hil_interfaces::monitor::{Monitor, PHASE_FINISHED, PHASE_RUNNING, PHASE_WAITING};
use hil_interfaces::RunPhase;
use hil_logger::{
    Live, LoggerProcess, McapRecorder, Record, RecordError, RecordSpec, RowSink, Sample, TickFigures, TicksCsv,
    TicksRow,
};
use hil_runtime::monotonic_ns;
use hil_scenario::{Mode, Scenario};

pub use hil_logger::Summary;

/// What the record takes from the scenario.
pub fn spec(s: &Scenario) -> RecordSpec {
    RecordSpec {
        scenario: s.name.clone(),
        realtime: s.run.mode == Mode::Realtime,
        period_us: s.timing.period_us,
        ticks_planned: s.ticks(),
        window_s: s.window_s(),
    }
}

/// What [`McapThread`] records: a received sample, or a joined row for `/hil/ticks`, with
/// the logger's time of it on the host's clock (the publish time of payloads without a
/// stamp of their own).
#[derive(Debug, Clone)]
pub enum McapItem {
    /// A sample as received.
    Sample(Sample, u64),
    /// The `/hil/ticks` figures of a row of `ticks.csv` as written.
    Row(TickFigures, u64),
}

impl McapItem {
    /// What the receiver hands over of a sample: the receive time is taken only for the
    /// payloads without a stamp of their own; service infos are not recorded (they are in
    /// `summary.json`).
    pub fn of_sample(x: Sample) -> Option<Self> {
        let now = match x {
            Sample::Info(_) => return None,
            Sample::State(_) | Sample::Status(_) => monotonic_ns(),
            _ => 0,
        };
        Some(Self::Sample(x, now))
    }
}

/// Items the queue into [`McapThread`] holds in lockstep before the senders wait (the data
/// rule: a slow logger slows the run down); in real time it is unbounded.
pub const MCAP_QUEUE: usize = 1 << 14;

/// `run.mcap`, written by a thread of its own. Encoding and compressing every sample is
/// most of the logger's CPU per tick; beside the writer of `ticks.csv` it uses the second
/// core whenever the loop leaves it free (in spinning lockstep the loop and the logger take
/// turns, so the record's cost is the longer of the two writers, not their sum). It
/// flushes every `logger.flush_ms` and at the end of the run, as `ticks.csv` does.
pub struct McapThread {
    tx: Sender<McapItem>,
    handle: JoinHandle<Result<u64, hil_node::Error>>,
}

impl McapThread {
    /// Creates `run.mcap` in `dir` and starts its thread; `None` with `logger.mcap = false`.
    pub fn start(dir: &Path, s: &Scenario) -> Result<Option<Self>, RecordError> {
        if !s.logger.mcap {
            return Ok(None);
        }
        let meta = BTreeMap::from([
            ("scenario".to_string(), s.name.clone()),
            ("mode".to_string(), s.run.mode.as_str().to_string()),
            ("period_ns".to_string(), s.timing.period_ns().to_string()),
            ("ticks_planned".to_string(), s.ticks().to_string()),
            ("log_time".to_string(), "k·T, run time (tick 0 at 0)".to_string()),
            ("publish_time".to_string(), "CLOCK_MONOTONIC of the host".to_string()),
        ]);
        let recorder = McapRecorder::create(dir, s.logger.mcap_encoding, s.timing.period_ns(), meta)?;
        let (tx, rx) = if s.run.mode == Mode::Lockstep { bounded(MCAP_QUEUE) } else { unbounded() };
        let every = Duration::from_millis(s.logger.flush_ms.max(1) as u64);
        let place = thread_placement(s);
        let handle = std::thread::Builder::new()
            .name("hil-logger-mcap".into())
            .spawn(move || {
                place();
                let recorded = record_mcap(recorder, rx, every);
                if let Err(e) = &recorded {
                    // the other threads carry on (their sends to this one fail from now on)
                    tracing::error!("logger: {}; the rest of the run is not in it", hil_interfaces::Chain(e));
                }
                recorded
            })
            .map_err(RecordError::Flush)?;
        Ok(Some(Self { tx, handle }))
    }

    /// Where the samples and rows go.
    pub fn sender(&self) -> Sender<McapItem> {
        self.tx.clone()
    }

    /// Waits for the thread to write the last items and the index (once every sender is
    /// gone); the messages written.
    pub fn finish(self) -> Result<u64, hil_node::Error> {
        drop(self.tx);
        self.handle.join().map_err(|_| hil_node::Error::Panicked("run.mcap"))?
    }
}

/// Where a writer thread of the logger runs: on `realtime.cpu_logger` when the scenario
/// pins the logger (the process's own pinning reaches only the thread that asks for it);
/// else off the CPU of the loop's pair when they share one (the launcher's placement), as
/// the writers' tables (zstd's above all) would evict the loop's caches in each of its
/// pauses. To be called by the thread itself.
pub fn thread_placement(s: &Scenario) -> impl FnOnce() + Send + 'static {
    let r = &s.realtime;
    let pinned = usize::try_from(r.cpu_logger).ok();
    let pair = (r.cpu_plant >= 0 && r.cpu_plant == r.cpu_controller).then_some(r.cpu_plant as usize);
    move || match (pinned, pair) {
        (Some(c), _) => {
            hil_runtime::pin_thread(c);
        }
        (None, Some(c)) => {
            hil_runtime::avoid_cpu(c);
        }
        (None, None) => {}
    }
}

fn record_mcap(
    mut recorder: McapRecorder<BufWriter<File>>,
    rx: Receiver<McapItem>,
    every: Duration,
) -> Result<u64, hil_node::Error> {
    let mut next_flush = Instant::now() + every;
    loop {
        // one wait and one look at the clock per batch of what is queued, not per message
        let mut end_of_run = match rx.recv_deadline(next_flush) {
            Ok(item) => write_item(&mut recorder, item)?,
            Err(RecvTimeoutError::Timeout) => false,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        for item in rx.try_iter().take(MCAP_QUEUE) {
            end_of_run |= write_item(&mut recorder, item)?;
        }
        let now = Instant::now();
        if end_of_run || now >= next_flush {
            recorder.flush().map_err(crate::record_error)?;
            next_flush = now + every;
        }
    }
    let messages = recorder.messages();
    recorder.finish().map_err(crate::record_error)?;
    Ok(messages)
}

/// Records one item; `true` at the plant's end of run (time to flush).
fn write_item(recorder: &mut McapRecorder<BufWriter<File>>, item: McapItem) -> Result<bool, hil_node::Error> {
    match item {
        McapItem::Sample(x, now) => {
            recorder.write(&x, now).map_err(crate::record_error)?;
            Ok(matches!(x, Sample::Status(st) if st.phase() == Some(RunPhase::Finished)))
        }
        McapItem::Row(f, now) => recorder.write_figures(&f, now).map(|_| false).map_err(crate::record_error),
    }
}

/// Where the rows go: `ticks.csv`, `run.mcap` (`/hil/ticks`, through [`McapThread`]) and the
/// live figures.
pub struct Files {
    csv: TicksCsv<BufWriter<File>>,
    mcap: Option<Sender<McapItem>>,
    live: Live,
}

impl RowSink for Files {
    fn write(&mut self, row: &TicksRow) -> Result<(), RecordError> {
        let now = monotonic_ns();
        self.csv.write(row)?;
        if let Some(m) = &self.mcap {
            // the thread only stops when this sender is gone, or on its own error (reported)
            let _ = m.send(McapItem::Row(TickFigures::from(row), now));
        }
        self.live.add(row, now);
        Ok(())
    }
    fn flush(&mut self) -> Result<(), RecordError> {
        self.csv.flush()
    }
}

/// `ticks.csv` of a run folder and the statistics for `summary.json`; rows also go to
/// `run.mcap` when given its thread's sender.
pub struct TickWriter(Record<Files>);

impl TickWriter {
    /// Creates `ticks.csv` in `dir`; rows also go to `mcap`.
    pub fn create(dir: &Path, s: &Scenario, mcap: Option<Sender<McapItem>>) -> Result<Self, RecordError> {
        let csv = TicksCsv::create(dir)?;
        Ok(Self(Record::new(spec(s), Files { csv, mcap, live: Live::default() })))
    }

    /// Takes one sample.
    pub fn push(&mut self, sample: Sample) -> Result<(), RecordError> {
        self.0.push(sample)
    }

    /// Pushes everything recorded so far to the files.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.0.flush()
    }

    /// The live figures now.
    pub fn snapshot(&mut self, sequence: u64) -> Monitor {
        let now = monotonic_ns();
        let sp = spec_of(&self.0);
        let misses = self.0.stats().misses();
        let finished = self.0.finished();
        let base = Monitor {
            sequence,
            published_mono_ns: now,
            logger_pid: std::process::id() as u64,
            phase: match (finished, self.0.rows()) {
                (Some(_), _) => PHASE_FINISHED,
                (None, 0) => PHASE_WAITING,
                _ => PHASE_RUNNING,
            },
            end_reason: finished.map_or(0, |f| f.reason),
            realtime: sp.0 as u32,
            period_ns: sp.1,
            ticks_planned: sp.2,
            ticks: self.0.last_row().map_or(0, |r| r.tick + 1),
            deadline_misses: misses.total,
            max_consecutive_misses: misses.longest,
            samples_lost: self.0.lost_so_far(),
            z1_m: self.0.last_row().and_then(|r| r.z1_m).unwrap_or(f64::NAN),
            ..Monitor::empty()
        };
        self.0.sink_mut().live.snapshot(base, now)
    }

    /// Writes the remaining rows, flushes the files and returns the summary.
    pub fn finish(self) -> Result<Summary, RecordError> {
        let me = LoggerProcess { pid: std::process::id(), resident_bytes: hil_runtime::resident_bytes() };
        let (summary, _files) = self.0.finish(me)?;
        Ok(summary)
    }
}

fn spec_of(r: &Record<Files>) -> (bool, u64, u64) {
    let s = r.spec();
    (s.realtime, s.period_ns(), s.ticks_planned)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_mcap_gets_every_sample_but_service_infos_and_a_receive_time_only_where_it_is_the_stamp() {
        use hil_interfaces::{PlantState, SensorSample, ServiceInfo};
        let stamped = |x| match McapItem::of_sample(x) {
            Some(McapItem::Sample(_, now)) => Some(now),
            _ => None,
        };
        assert_eq!(stamped(Sample::Sensor(SensorSample::bare(1, 2))), Some(0));
        let state = PlantState {
            tick: 1,
            sample_time_ns: 0,
            position_m: 0.0,
            velocity_m_per_s: 0.0,
            p1_pa: 0.0,
            p2_pa: 0.0,
            applied_voltage_v: 0.0,
            status: 0,
            fault_detail: 0,
        };
        assert!(stamped(Sample::State(state)).is_some_and(|now| now > 0));
        let info = ServiceInfo { service: 2, pid: 1, ..Default::default() };
        assert!(McapItem::of_sample(Sample::Info(info)).is_none());
    }

    #[test]
    fn the_spec_carries_the_scenario_numbers() {
        let s =
            Scenario { run: hil_scenario::RunParams { mode: Mode::Lockstep, duration_s: 2.0 }, ..Default::default() };
        let sp = spec(&s);
        assert_eq!(
            (sp.ticks_planned, sp.period_ns(), sp.mode()),
            (s.ticks(), s.timing.period_ns(), s.run.mode.as_str())
        );
        assert_eq!(sp.window_start_tick(), s.ticks() - (s.window_s() / s.timing.period_s()).round() as u64);
        assert_eq!(spec(&Scenario::default()).mode(), Mode::Realtime.as_str());
    }
}
