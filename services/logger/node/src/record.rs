//! The logger process's record: the core's [`Record`] writing `ticks.csv` and `run.mcap`
//! into the output folder, configured from the scenario, with this process's own line in the
//! summary and the snapshots of `hil/monitor`.
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use hil_interfaces::monitor::{Monitor, PHASE_FINISHED, PHASE_RUNNING, PHASE_WAITING};
use hil_logger::{
    Live, LoggerProcess, McapRecorder, Pieces, Record, RecordError, RecordSpec, RowSink, Sample, TicksCsv, TicksRow,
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
        valve_limit_v: s.controller.valve_limit_v.min(s.plant.valve_limit_v),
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

/// Where the rows go: `ticks.csv`, `run.mcap` (`/hil/ticks`) and the live figures.
pub struct Files {
    csv: TicksCsv<BufWriter<Pieces<File>>>,
    mcap: Option<McapRecorder<BufWriter<Pieces<File>>>>,
    live: Live,
}

impl RowSink for Files {
    fn write(&mut self, row: &TicksRow) -> Result<(), RecordError> {
        let now = monotonic_ns();
        self.csv.write(row)?;
        if let Some(m) = &mut self.mcap {
            m.write_row(row, now)?;
        }
        self.live.add(row, now);
        Ok(())
    }
    fn flush(&mut self) -> Result<(), RecordError> {
        self.csv.flush()?;
        match &mut self.mcap {
            Some(m) => m.flush(),
            None => Ok(()),
        }
    }
}

/// `ticks.csv` of a run folder, `run.mcap` beside it (with `logger.mcap`) and the statistics
/// for `summary.json`. Both files are written by the one thread that joins the samples: a
/// second thread for `run.mcap` cost a channel hand-off per sample and row, more than the
/// encoding itself once chunks are compressed whole.
pub struct TickWriter(Record<Files>, std::path::PathBuf);

impl TickWriter {
    /// Creates `ticks.csv` in `dir`, and `run.mcap` with `logger.mcap`.
    pub fn create(dir: &Path, s: &Scenario) -> Result<Self, RecordError> {
        let csv = TicksCsv::create(dir)?;
        let mcap = if s.logger.mcap {
            let meta = BTreeMap::from([
                ("scenario".to_string(), s.name.clone()),
                ("mode".to_string(), s.run.mode.as_str().to_string()),
                ("period_ns".to_string(), s.timing.period_ns().to_string()),
                ("ticks_planned".to_string(), s.ticks().to_string()),
                ("log_time".to_string(), "k·T, run time (tick 0 at 0)".to_string()),
                ("publish_time".to_string(), "CLOCK_MONOTONIC of the host".to_string()),
            ]);
            Some(McapRecorder::create(dir, s.logger.mcap_encoding, s.timing.period_ns(), meta)?)
        } else {
            None
        };
        Ok(Self(Record::new(spec(s), Files { csv, mcap, live: Live::default() }), dir.to_path_buf()))
    }

    /// Takes one sample, received at `received_ns` (CLOCK_MONOTONIC: the publish time in
    /// `run.mcap` of the payloads without a stamp of their own, plant state and run status).
    pub fn push(&mut self, sample: Sample, received_ns: u64) -> Result<(), RecordError> {
        if let Sample::Params(ack) = &sample {
            // at once and whole: the next `hil tune` checks against the changes so far
            hil_logger::params::append(&self.1, ack).map_err(RecordError::Params)?;
        }
        if let Some(m) = &mut self.0.sink_mut().mcap {
            m.write(&sample, received_ns)?;
        }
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
        let (summary, files) = self.0.finish(me)?;
        if let Some(m) = files.mcap {
            m.finish()?;
        }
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
