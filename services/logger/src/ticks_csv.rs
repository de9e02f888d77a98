//! The record writer: rows of `ticks.csv`, and where they go.
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use hil_interfaces::sensor_status;
use serde::{Deserialize, Serialize};

use crate::error::RecordError;
use crate::join::Tick;

/// File name of the per-tick record.
pub const TICKS_CSV: &str = "ticks.csv";

/// One row of `ticks.csv`. Every float is written in the shortest form that reads back
/// to the same bits, so two runs can be compared bit for bit from their CSV files. The
/// columns are those of the table of output files in docs/src/record.md. Every statistic of the summary
/// but the wall-clock tick rate follows from the rows alone, so a record whose logger died
/// can be summarised again from the file ([`crate::rebuild`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// Plant wake-to-wake period minus T (real time only; signed).
    pub period_error_us: Option<f64>,
    /// Sensor k published → controller woke.
    pub stage_sensor_to_controller_us: Option<f64>,
    /// Controller woke → command k published.
    pub stage_controller_us: Option<f64>,
    /// Command k published → plant received it.
    pub stage_command_to_plant_us: Option<f64>,
    /// Plant physics time of tick k.
    pub plant_compute_us: Option<f64>,
}

impl TicksRow {
    /// The row of joined tick `t`; wake-up lateness and period error only exist in real
    /// time, the latter against `prev_wake_ns`, the plant's wake-up of the previous row.
    pub fn of(t: &Tick, period_ns: u64, realtime: bool, prev_wake_ns: Option<u64>) -> Self {
        let us = |ns: i64| ns as f64 / 1000.0;
        let cmd = t.command;
        let peer = t.plant_tm.filter(|tm| tm.peer_mono_ns != 0);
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
            period_error_us: t
                .plant_tm
                .zip(prev_wake_ns)
                .filter(|_| realtime)
                .map(|(tm, prev)| us(tm.wake_mono_ns as i64 - prev as i64 - period_ns as i64)),
            stage_sensor_to_controller_us: cmd
                .zip(t.sensor)
                .map(|(c, s)| us(c.sensor_received_mono_ns as i64 - s.published_mono_ns as i64)),
            stage_controller_us: cmd.map(|c| us(c.published_mono_ns as i64 - c.sensor_received_mono_ns as i64)),
            stage_command_to_plant_us: cmd
                .zip(peer)
                .map(|(c, tm)| us(tm.peer_mono_ns as i64 - c.published_mono_ns as i64)),
            plant_compute_us: t.plant_tm.map(|tm| tm.compute_ns as f64 / 1000.0),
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

/// `ticks.csv`: a header, then one line per row as it is released. Rows wait in a buffer
/// until [`RowSink::flush`], which the logger calls at least every `logger.flush_ms`.
pub struct TicksCsv<W: Write> {
    csv: csv::Writer<W>,
}

impl TicksCsv<BufWriter<File>> {
    /// Creates `ticks.csv` in `dir`.
    pub fn create(dir: &Path) -> Result<Self, RecordError> {
        let path = dir.join(TICKS_CSV);
        let file = File::create(&path).map_err(|source| RecordError::Create { path, source })?;
        Ok(Self::new(BufWriter::with_capacity(1 << 16, file)))
    }
}

impl<W: Write> TicksCsv<W> {
    /// Rows written to `w`.
    pub fn new(w: W) -> Self {
        Self { csv: csv::WriterBuilder::new().buffer_capacity(1 << 16).from_writer(w) }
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
