//! The logger process's record: the core's [`Record`] writing `ticks.csv` into the output
//! folder, configured from the scenario, with this process's own line in the summary.
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use hil_logger::{LoggerProcess, Record, RecordError, RecordSpec, Sample, TicksCsv};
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

/// `ticks.csv` of a run folder and the statistics for `summary.json`.
pub struct TickWriter(Record<TicksCsv<BufWriter<File>>>);

impl TickWriter {
    /// Creates `ticks.csv` in `dir`.
    pub fn create(dir: &Path, s: &Scenario) -> Result<Self, RecordError> {
        Ok(Self(Record::new(spec(s), TicksCsv::create(dir)?)))
    }

    /// Takes one sample.
    pub fn push(&mut self, sample: Sample) -> Result<(), RecordError> {
        self.0.push(sample)
    }

    /// Writes the remaining rows, flushes `ticks.csv` and returns the summary.
    pub fn finish(self) -> Result<Summary, RecordError> {
        let me = LoggerProcess { pid: std::process::id(), resident_bytes: hil_runtime::resident_bytes() };
        Ok(self.0.finish(me)?.0)
    }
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
