//! A summary rebuilt from the `ticks.csv` on disk, for a record whose logger did not finish
//! (killed, crashed, power cut after the last flush): `hil summarize`.
use std::io::Read;

use crate::error::RecordError;
use crate::params::ParamChange;
use crate::run_stats::RunStats;
use crate::stats::SequenceTracker;
use crate::summary::{RecordSpec, SampleCounts, Summary, TopicCounts};
use crate::ticks_csv::TicksRow;
use crate::tuning::Tuning;

/// `end_reason` of a summary rebuilt from the rows on disk: the record may end before the
/// run did, and how the run ended is not known.
pub const PARTIAL: &str = "partial";

/// The summary of the rows of `ticks.csv` read from `csv`: the same tracking indices, miss
/// counts and timing percentiles the logger would have written for these rows (the tick
/// rate, the services' reports and the final valve voltage are not in the rows and stay
/// empty). `end_reason` is [`PARTIAL`], `ticks` the rows read. A torn last line (the process
/// died in the middle of writing it) is ignored; `rows` is called with each row read.
/// `changes` are the run's `params.csv` (its `tuning`).
pub fn rebuild<R: Read>(
    csv: R,
    spec: &RecordSpec,
    changes: &[ParamChange],
    mut rows: impl FnMut(&TicksRow),
) -> Result<Summary, RecordError> {
    let mut reader = csv::ReaderBuilder::new().from_reader(CompleteLines::new(csv));
    let mut stats = RunStats::new(spec);
    let mut tuning = Tuning::default();
    tuning.add_recorded(changes);
    // per topic: sensor, setpoint, command, plant state, plant telemetry
    let mut seq = [SequenceTracker::default(); 5];
    let mut ticks = 0u64;
    for row in reader.deserialize::<TicksRow>() {
        let row = row?;
        let present = [
            row.sensor_status.is_some(),
            row.x_d_m.is_some(),
            row.command_status.is_some(),
            row.plant_status.is_some(),
            row.plant_compute_us.is_some(),
        ];
        for (s, p) in seq.iter_mut().zip(present) {
            if p {
                s.observe(row.tick);
            }
        }
        stats.add_row(&row);
        tuning.add_row(row.tick, row.z1_m);
        rows(&row);
        ticks = row.tick + 1;
    }
    if ticks > 0 {
        for s in seq.iter_mut() {
            s.close(ticks - 1);
        }
    }
    let c = |s: &SequenceTracker| TopicCounts { received: s.received, lost: s.lost };
    Ok(Summary {
        scenario: spec.scenario.clone(),
        mode: spec.mode().into(),
        ticks,
        ticks_planned: spec.ticks_planned,
        end_reason: PARTIAL.into(),
        failure: None,
        final_valve_voltage_v: None,
        tracking: stats.tracking(),
        timing: stats.timing(0),
        samples: SampleCounts {
            lost: seq.iter().map(|s| s.lost).sum(),
            commands_not_sent: 0,
            sensor: c(&seq[0]),
            setpoint: c(&seq[1]),
            command: c(&seq[2]),
            plant_state: c(&seq[3]),
            plant_telemetry: c(&seq[4]),
        },
        services: Vec::new(),
        tuning: tuning.finish(),
    })
}

/// The bytes of `R` up to its last line end: a line the writer did not finish (the process
/// died in the middle of it) is dropped rather than read as a shorter number.
struct CompleteLines<R> {
    inner: R,
    buf: Vec<u8>,
    start: usize,
    ready: usize,
    eof: bool,
}

impl<R: Read> CompleteLines<R> {
    fn new(inner: R) -> Self {
        Self { inner, buf: Vec::new(), start: 0, ready: 0, eof: false }
    }
}

impl<R: Read> Read for CompleteLines<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        while self.start == self.ready {
            if self.eof {
                return Ok(0);
            }
            self.buf.drain(..self.start);
            self.ready -= self.start;
            self.start = 0;
            let old = self.buf.len();
            self.buf.resize(old + (1 << 16), 0);
            let n = self.inner.read(&mut self.buf[old..])?;
            self.buf.truncate(old + n);
            self.eof = n == 0;
            if let Some(i) = self.buf.iter().rposition(|&b| b == b'\n') {
                self.ready = i + 1;
            }
        }
        let n = out.len().min(self.ready - self.start);
        out[..n].copy_from_slice(&self.buf[self.start..self.start + n]);
        self.start += n;
        Ok(n)
    }
}
