//! The record writer: rows of `ticks.csv`, and where they go.
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use hil_interfaces::sensor_status;
use serde::{Deserialize, Serialize};

use crate::error::RecordError;
use crate::join::Tick;
use crate::pieces::Pieces;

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

/// The header line of `ticks.csv`: the fields of [`TicksRow`] in order.
const HEADER: &str = "tick,t_s,x_d_m,v_d_m_per_s,a_d_m_per_s2,j_d_m_per_s3,x_m,v_m_per_s,x_meas_m,v_meas_m_per_s,\
p1_pa,p2_pa,p1_true_pa,p2_true_pa,u_v,u_applied_v,z1_m,deadline_miss,sensor_status,command_status,plant_status,\
wake_lateness_us,loop_latency_us,controller_compute_us,period_error_us,stage_sensor_to_controller_us,\
stage_controller_us,stage_command_to_plant_us,plant_compute_us\n";

/// Bytes of rows gathered before they go to the destination in one write.
const BATCH: usize = 1 << 16;

/// `ticks.csv`: a header, then one line per row as it is released, exactly as the `csv`
/// crate serialises a [`TicksRow`] (integers in decimal, floats in `ryu`'s shortest form
/// that reads back to the same bits, `None` empty; no field ever needs quoting) but formatted
/// straight into one reused buffer: serde's and the `csv` crate's machinery per field were
/// most of the cost of a row. Rows wait in the buffer until [`RowSink::flush`], which the
/// logger calls at least every `logger.flush_ms`.
pub struct TicksCsv<W: Write> {
    w: W,
    buf: Vec<u8>,
    /// The header goes out with the first row (as the `csv` crate writes it): a record
    /// without rows stays empty.
    header_due: bool,
}

impl TicksCsv<BufWriter<Pieces<File>>> {
    /// Creates `ticks.csv` in `dir`.
    pub fn create(dir: &Path) -> Result<Self, RecordError> {
        let path = dir.join(TICKS_CSV);
        let file = File::create(&path).map_err(|source| RecordError::Create { path, source })?;
        Ok(Self::new(BufWriter::with_capacity(1 << 16, Pieces(file))))
    }
}

impl<W: Write> TicksCsv<W> {
    /// Rows written to `w`.
    pub fn new(w: W) -> Self {
        Self { w, buf: Vec::with_capacity(BATCH + 1024), header_due: true }
    }

    /// Flushes and returns the destination.
    pub fn into_inner(mut self) -> Result<W, RecordError> {
        self.flush()?;
        Ok(self.w)
    }
}

/// Appends the fields of a row, each followed by a comma.
struct Line<'a> {
    buf: &'a mut Vec<u8>,
    ints: itoa::Buffer,
    shortest: zmij::Buffer,
    floats: ryu::Buffer,
}

/// Appends `v` exactly as `ryu` formats it (the `csv` crate's form). Żmij finds the same
/// shortest digits in half the instructions and lays them out as `ryu` does wherever
/// `ryu` writes no exponent (1e-5 ≤ |v| < 1e16, and 0); elsewhere (an exponent: Żmij
/// writes `e+16` for `ryu`'s `e16`, and the non-finite values) `ryu` itself writes it.
#[inline(always)]
fn put_float(buf: &mut Vec<u8>, shortest: &mut zmij::Buffer, floats: &mut ryu::Buffer, v: f64) {
    let a = v.abs();
    if a < 1e16 && (a >= 1e-5 || a == 0.0) {
        buf.extend_from_slice(shortest.format_finite(v).as_bytes());
    } else if v.is_finite() {
        // straight into the line, not through ryu's own buffer and a copy
        buf.reserve(25);
        let n = buf.len();
        // SAFETY: ryu writes at most 24 bytes for a finite f64, and 25 are reserved past
        // `n`; `set_len` covers exactly the bytes it wrote
        unsafe {
            let wrote = ryu::raw::format64(v, buf.as_mut_ptr().add(n));
            buf.set_len(n + wrote);
        }
    } else {
        buf.extend_from_slice(floats.format(v).as_bytes());
    }
}

impl Line<'_> {
    #[inline(always)]
    fn int(&mut self, v: u64) {
        self.buf.extend_from_slice(self.ints.format(v).as_bytes());
        self.buf.push(b',');
    }
    #[inline(always)]
    fn float(&mut self, v: f64) {
        put_float(self.buf, &mut self.shortest, &mut self.floats, v);
        self.buf.push(b',');
    }
    #[inline(always)]
    fn opt_float(&mut self, v: Option<f64>) {
        match v {
            Some(v) => self.float(v),
            None => self.buf.push(b','),
        }
    }
    #[inline(always)]
    fn opt_int(&mut self, v: Option<u32>) {
        match v {
            Some(v) => self.int(v as u64),
            None => self.buf.push(b','),
        }
    }
}

/// One line of `ticks.csv`. The row is taken apart field by field, so a field added to
/// [`TicksRow`] cannot be forgotten here (nor, through the test against the `csv` crate,
/// in [`HEADER`]).
fn put_row(buf: &mut Vec<u8>, r: &TicksRow) {
    let TicksRow {
        tick,
        t_s,
        x_d_m,
        v_d_m_per_s,
        a_d_m_per_s2,
        j_d_m_per_s3,
        x_m,
        v_m_per_s,
        x_meas_m,
        v_meas_m_per_s,
        p1_pa,
        p2_pa,
        p1_true_pa,
        p2_true_pa,
        u_v,
        u_applied_v,
        z1_m,
        deadline_miss,
        sensor_status,
        command_status,
        plant_status,
        wake_lateness_us,
        loop_latency_us,
        controller_compute_us,
        period_error_us,
        stage_sensor_to_controller_us,
        stage_controller_us,
        stage_command_to_plant_us,
        plant_compute_us,
    } = *r;
    let mut l = Line { buf, ints: itoa::Buffer::new(), shortest: zmij::Buffer::new(), floats: ryu::Buffer::new() };
    l.int(tick);
    l.float(t_s);
    for v in [
        x_d_m,
        v_d_m_per_s,
        a_d_m_per_s2,
        j_d_m_per_s3,
        x_m,
        v_m_per_s,
        x_meas_m,
        v_meas_m_per_s,
        p1_pa,
        p2_pa,
        p1_true_pa,
        p2_true_pa,
        u_v,
        u_applied_v,
        z1_m,
    ] {
        l.opt_float(v);
    }
    l.int(deadline_miss as u64);
    for v in [sensor_status, command_status, plant_status] {
        l.opt_int(v);
    }
    for v in [
        wake_lateness_us,
        loop_latency_us,
        controller_compute_us,
        period_error_us,
        stage_sensor_to_controller_us,
        stage_controller_us,
        stage_command_to_plant_us,
        plant_compute_us,
    ] {
        l.opt_float(v);
    }
    // the last comma ends the line instead
    if let Some(last) = l.buf.last_mut() {
        *last = b'\n';
    }
}

impl<W: Write> RowSink for TicksCsv<W> {
    fn write(&mut self, row: &TicksRow) -> Result<(), RecordError> {
        if std::mem::take(&mut self.header_due) {
            self.buf.extend_from_slice(HEADER.as_bytes());
        }
        put_row(&mut self.buf, row);
        if self.buf.len() >= BATCH {
            self.w.write_all(&self.buf)?;
            self.buf.clear();
        }
        Ok(())
    }
    fn flush(&mut self) -> Result<(), RecordError> {
        self.w.write_all(&self.buf)?;
        self.buf.clear();
        Ok(self.w.flush()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows with every kind of value a field can hold: none, NaN, ±∞, −0, the extremes,
    /// long and short floats, large integers.
    fn odd_rows() -> Vec<TicksRow> {
        let mut rows = vec![];
        let floats = [
            0.1,
            -0.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e-300,
            5e-324,
            f64::MAX,
            1.0 / 3.0,
            1e16,
            123456.0,
        ];
        for (i, &f) in floats.iter().enumerate() {
            let mut r = TicksRow::of(&Default::default(), 500_000, i % 2 == 0, Some(3));
            r.tick = u64::MAX - i as u64;
            r.t_s = f;
            r.x_d_m = Some(f * 2.0);
            r.v_meas_m_per_s = (i % 3 != 0).then_some(-f);
            r.p1_pa = Some(1e7 / (i as f64 + 3.0));
            r.z1_m = Some(f);
            r.deadline_miss = (i % 2) as u8;
            r.sensor_status = (i % 2 == 0).then_some(u32::MAX);
            r.command_status = Some(i as u32);
            r.stage_controller_us = Some(0.7 + i as f64);
            r.plant_compute_us = (i % 4 != 0).then_some(f);
            rows.push(r);
        }
        rows
    }

    #[test]
    fn floats_are_written_as_ryu_writes_them() {
        let (mut z, mut r) = (zmij::Buffer::new(), ryu::Buffer::new());
        let check = |v: f64, z: &mut zmij::Buffer, r: &mut ryu::Buffer| {
            let mut got = vec![];
            put_float(&mut got, z, r, v);
            assert_eq!(std::str::from_utf8(&got).unwrap(), ryu::Buffer::new().format(v), "{:#x}", v.to_bits());
        };
        // the edges of the fixed notation, each side of them, and the odd values
        let edges = [1e-5, 1e16, 0.0, 1e-300, 5e-324, f64::MAX, f64::MIN_POSITIVE, f64::NAN, f64::INFINITY, 1.0];
        for e in edges {
            let mut v = e;
            for _ in 0..64 {
                for x in [v, -v, v.next_up(), v.next_down(), -v.next_up()] {
                    check(x, &mut z, &mut r);
                }
                v = v.next_up();
            }
        }
        // every exponent, random mantissas (a fixed xorshift: the test is the same each run)
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..2_000_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            check(f64::from_bits(x), &mut z, &mut r);
        }
        // and the decimal values of a record: short and long, µs and Pa
        for i in 0..200_000u64 {
            check(i as f64 * 1e-3, &mut z, &mut r);
            check(5e6 + i as f64 / 7.0, &mut z, &mut r);
        }
    }

    #[test]
    fn rows_are_written_byte_for_byte_as_the_csv_crate_serialises_them() {
        let rows = odd_rows();
        let mut want = csv::Writer::from_writer(vec![]);
        for r in &rows {
            want.serialize(r).unwrap();
        }
        let want = want.into_inner().unwrap();
        let mut got = TicksCsv::new(vec![]);
        for r in &rows {
            got.write(r).unwrap();
        }
        let got = got.into_inner().unwrap();
        assert_eq!(String::from_utf8(got).unwrap(), String::from_utf8(want).unwrap());
        // a record without rows is empty, as the csv crate leaves it
        assert!(TicksCsv::new(vec![]).into_inner().unwrap().is_empty());
    }
}
