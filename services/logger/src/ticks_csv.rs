//! The record writer: rows of `ticks.csv`, and where they go.
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use hil_interfaces::sensor_status;
use serde::Serialize;

use crate::error::RecordError;
use crate::join::Tick;

/// File name of the per-tick record.
pub const TICKS_CSV: &str = "ticks.csv";

/// One row of `ticks.csv`. Every float is written in the shortest form that reads back
/// to the same bits, so two runs can be compared bit for bit from their CSV files. The
/// columns are those of the README's table of output files.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TicksRow {
    pub tick: u64,
    pub t_s: f64,
    pub x_d_m: Option<f64>,
    pub v_d_m_per_s: Option<f64>,
    pub a_d_m_per_s2: Option<f64>,
    pub j_d_m_per_s3: Option<f64>,
    pub x_m: Option<f64>,
    pub v_m_per_s: Option<f64>,
    pub x_meas_m: Option<f64>,
    pub v_meas_m_per_s: Option<f64>,
    pub p1_pa: Option<f64>,
    pub p2_pa: Option<f64>,
    pub p1_true_pa: Option<f64>,
    pub p2_true_pa: Option<f64>,
    pub u_v: Option<f64>,
    pub u_applied_v: Option<f64>,
    pub z1_m: Option<f64>,
    pub deadline_miss: u8,
    pub sensor_status: Option<u32>,
    pub command_status: Option<u32>,
    pub plant_status: Option<u32>,
    pub wake_lateness_us: Option<f64>,
    pub loop_latency_us: Option<f64>,
    pub controller_compute_us: Option<f64>,
}

impl TicksRow {
    /// The row of joined tick `t`; wake-up lateness only exists in real time.
    pub fn of(t: &Tick, period_ns: u64, realtime: bool) -> Self {
        Self {
            tick: t.tick,
            t_s: (t.tick * period_ns) as f64 * 1e-9,
            x_d_m: t.setpoint.map(|d| d.position_m),
            v_d_m_per_s: t.setpoint.map(|d| d.velocity_m_per_s),
            a_d_m_per_s2: t.setpoint.map(|d| d.acceleration_m_per_s2),
            j_d_m_per_s3: t.setpoint.map(|d| d.jerk_m_per_s3),
            x_m: t.state.map(|s| s.position_m),
            v_m_per_s: t.state.map(|s| s.velocity_m_per_s),
            x_meas_m: t.sensor.map(|s| s.position_m),
            v_meas_m_per_s: t
                .sensor
                .filter(|s| s.status & sensor_status::VELOCITY_VALID != 0)
                .map(|s| s.velocity_m_per_s),
            p1_pa: t.sensor.map(|s| s.p1_pa),
            p2_pa: t.sensor.map(|s| s.p2_pa),
            p1_true_pa: t.state.map(|s| s.p1_pa),
            p2_true_pa: t.state.map(|s| s.p2_pa),
            u_v: t.command.map(|c| c.valve_voltage_v),
            u_applied_v: t.state.map(|s| s.applied_voltage_v),
            z1_m: t.z1_m(),
            deadline_miss: t.deadline_miss() as u8,
            sensor_status: t.sensor.map(|s| s.status),
            command_status: t.command.map(|c| c.status),
            plant_status: t.state.map(|s| s.status),
            wake_lateness_us: t.wake_lateness_ns().filter(|_| realtime).map(|ns| ns as f64 / 1000.0),
            loop_latency_us: t.loop_latency_ns().map(|ns| ns as f64 / 1000.0),
            controller_compute_us: t.command.map(|c| c.compute_ns as f64 / 1000.0),
        }
    }
}

/// Where the rows of a record go, in tick order. `flush` pushes the rows written so far to
/// the destination, so a streamed record can be made durable at any point of a run.
pub trait RowSink {
    /// Writes one row.
    fn write(&mut self, row: &TicksRow) -> Result<(), RecordError>;
    /// Pushes the rows written so far out of any buffer.
    fn flush(&mut self) -> Result<(), RecordError>;
}

/// Rows kept in memory (tests, in-process consumers).
impl RowSink for Vec<TicksRow> {
    fn write(&mut self, row: &TicksRow) -> Result<(), RecordError> {
        self.push(row.clone());
        Ok(())
    }
    fn flush(&mut self) -> Result<(), RecordError> {
        Ok(())
    }
}

/// `ticks.csv`: a header, then one line per row as it is released.
pub struct TicksCsv<W: Write> {
    csv: csv::Writer<W>,
}

impl TicksCsv<BufWriter<File>> {
    /// Creates `ticks.csv` in `dir`.
    pub fn create(dir: &Path) -> Result<Self, RecordError> {
        let path = dir.join(TICKS_CSV);
        let file = File::create(&path).map_err(|source| RecordError::Create { path, source })?;
        Ok(Self::new(BufWriter::with_capacity(1 << 20, file)))
    }
}

impl<W: Write> TicksCsv<W> {
    /// Rows written to `w`.
    pub fn new(w: W) -> Self {
        Self { csv: csv::Writer::from_writer(w) }
    }

    /// Flushes and returns the destination.
    pub fn into_inner(self) -> Result<W, RecordError> {
        self.csv.into_inner().map_err(|e| RecordError::Flush(e.into_error()))
    }
}

impl<W: Write> RowSink for TicksCsv<W> {
    fn write(&mut self, row: &TicksRow) -> Result<(), RecordError> {
        Ok(self.csv.serialize(row)?)
    }
    fn flush(&mut self) -> Result<(), RecordError> {
        Ok(self.csv.flush()?)
    }
}
