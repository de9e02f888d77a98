//! `run.mcap`: every sample of a run in the format Foxglove and PlotJuggler open.
//!
//! One channel per topic (`/hil/sensor`, `/hil/setpoint`, `/hil/command`,
//! `/hil/plant_state`, `/hil/telemetry`, `/hil/run_status`, `/hil/params`: one message per
//! key of every accepted parameter change, at its tick) plus `/hil/ticks`, what the
//! logger derives from each joined tick (tracking error, lateness and latency ready to plot). Messages are CDR with a
//! `ros2msg` schema per channel (the binary encoding ROS 2 records and both viewers decode),
//! or JSON with a JSON schema (`logger.mcap_encoding`); both are written from one field
//! list per payload, so they carry the same fields. Log time is the sample's time of validity k·T on a run-time
//! base (tick 0 at 0 ns); publish time is the host's CLOCK_MONOTONIC stamp of the sample
//! (its `published_mono_ns`, a telemetry's `done_mono_ns`; the logger's receive time for
//! payloads without one: plant state and run status). The file is streamed in chunks, one
//! chunk per flush, each written whole, so a record whose logger was killed is readable up
//! to its last flushed chunk (only the index at the end of the file is missing).
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use hil_interfaces::{
    Command, EndReason, PlantState, RunPhase, RunStatus, SensorSample, ServiceId, Setpoint, Telemetry,
};

use crate::error::RecordError;
use crate::join::Sample;
use crate::pieces::Pieces;
use crate::ticks_csv::TicksRow;

/// File name of the recording.
pub const RUN_MCAP: &str = "run.mcap";

/// The channels of `run.mcap`, in channel-id order (ids 1…).
pub const CHANNELS: [&str; 8] = [
    "/hil/sensor",
    "/hil/setpoint",
    "/hil/command",
    "/hil/plant_state",
    "/hil/telemetry",
    "/hil/run_status",
    "/hil/ticks",
    "/hil/params",
];

pub use hil_scenario::McapEncoding;

/// The type of a message field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ty {
    U,
    F,
    B,
    S,
}

/// Where a payload's field list goes: a schema, a CDR or a JSON message. One list per
/// payload ([`Payload::fields`]) makes all three, so they always carry the same fields; the
/// encoders are generic, so a message compiles to plain stores, no list built per message.
trait Fields {
    fn u(&mut self, name: &'static str, v: u64, desc: &'static str);
    fn f(&mut self, name: &'static str, v: f64, desc: &'static str);
    fn b(&mut self, name: &'static str, v: bool, desc: &'static str);
    fn s(&mut self, name: &'static str, v: &str, desc: &'static str);
}

/// A payload of `run.mcap`: its fields in message order.
trait Payload {
    fn fields(&self, o: &mut impl Fields);
}

// Booleans and strings come last in every payload: CDR aligns each number to its size, so
// a byte in between would cost seven bytes of padding.

impl Payload for SensorSample {
    fn fields(&self, o: &mut impl Fields) {
        let x = self;
        o.u("tick", x.tick, "tick index k");
        o.u("sample_time_ns", x.sample_time_ns, "time of validity k·T [ns of run time]");
        o.f("position_m", x.position_m, "measured piston position x_p [m]");
        o.f("p1_pa", x.p1_pa, "measured pressure of chamber 1 [Pa]");
        o.f("p2_pa", x.p2_pa, "measured pressure of chamber 2 [Pa]");
        o.f("velocity_m_per_s", x.velocity_m_per_s, "measured velocity [m/s], valid only with velocity_valid");
        o.u("status", x.status as u64, "status bits (interfaces/README.md)");
        o.u("published_mono_ns", x.published_mono_ns, "CLOCK_MONOTONIC publish time [ns]");
        o.b(
            "velocity_valid",
            x.status & hil_interfaces::sensor_status::VELOCITY_VALID != 0,
            "status bit 0: the velocity is measured",
        );
    }
}

impl Payload for Setpoint {
    fn fields(&self, o: &mut impl Fields) {
        let x = self;
        o.u("tick", x.tick, "tick index k");
        o.u("sample_time_ns", x.sample_time_ns, "time of validity k·T [ns of run time]");
        o.f("position_m", x.position_m, "desired position x_d [m]");
        o.f("velocity_m_per_s", x.velocity_m_per_s, "desired velocity [m/s]");
        o.f("acceleration_m_per_s2", x.acceleration_m_per_s2, "desired acceleration [m/s²]");
        o.f("jerk_m_per_s3", x.jerk_m_per_s3, "desired jerk [m/s³]");
        o.u("status", x.status as u64, "status bits");
        o.u("published_mono_ns", x.published_mono_ns, "CLOCK_MONOTONIC publish time [ns]");
        o.b("finished", x.status & hil_interfaces::setpoint_status::FINISHED != 0, "last setpoint of the profile");
    }
}

impl Payload for Command {
    fn fields(&self, o: &mut impl Fields) {
        let x = self;
        o.u("tick", x.tick, "tick k of the sensor sample answered");
        o.f("valve_voltage_v", x.valve_voltage_v, "servo-valve voltage u [V]");
        o.u("status", x.status as u64, "status bits");
        o.f("compute_us", x.compute_ns as f64 / 1000.0, "control law time [µs]");
        o.u("compute_ns", x.compute_ns, "control law time [ns]");
        o.u("sensor_received_mono_ns", x.sensor_received_mono_ns, "when the controller woke for sensor k [ns]");
        o.u("published_mono_ns", x.published_mono_ns, "CLOCK_MONOTONIC publish time [ns]");
        o.b("saturated", x.status & hil_interfaces::command_status::SATURATED != 0, "u was clipped to the valve range");
    }
}

impl Payload for PlantState {
    fn fields(&self, o: &mut impl Fields) {
        let x = self;
        o.u("tick", x.tick, "tick index k");
        o.u("sample_time_ns", x.sample_time_ns, "k·T [ns of run time]");
        o.f("position_m", x.position_m, "true piston position [m]");
        o.f("velocity_m_per_s", x.velocity_m_per_s, "true piston velocity [m/s]");
        o.f("p1_pa", x.p1_pa, "true P1 [Pa]");
        o.f("p2_pa", x.p2_pa, "true P2 [Pa]");
        o.f("applied_voltage_v", x.applied_voltage_v, "voltage acting over [t_k + τ_io, t_k+1) [V]");
        o.u("status", x.status as u64, "status bits");
        o.b(
            "deadline_miss",
            x.status & hil_interfaces::plant_status::DEADLINE_MISS != 0,
            "command k missed t_k + τ_io",
        );
    }
}

impl Payload for Telemetry {
    fn fields(&self, o: &mut impl Fields) {
        let x = self;
        let late = x.wake_mono_ns as i64 - x.deadline_mono_ns as i64;
        o.u("tick", x.tick, "tick index k");
        o.u("service_id", x.service as u64, "sender's wire id");
        o.u("status", x.status as u64, "sender's status bits");
        o.u("deadline_mono_ns", x.deadline_mono_ns, "plant in real time: t_k; else 0");
        o.u("wake_mono_ns", x.wake_mono_ns, "when the service woke for this tick");
        o.u("peer_mono_ns", x.peer_mono_ns, "plant: command k arrived (0: missed); controller: sensor k's stamp");
        o.u("done_mono_ns", x.done_mono_ns, "when the service finished the tick");
        o.f("compute_us", x.compute_ns as f64 / 1000.0, "pure computation time [µs]");
        o.u("compute_ns", x.compute_ns, "pure computation time [ns]");
        o.u("misses_total", x.misses_total, "plant: misses so far; controller: ticks skipped so far");
        o.f(
            "wake_lateness_us",
            if x.deadline_mono_ns != 0 { late as f64 / 1000.0 } else { f64::NAN },
            "wake-up after the deadline [µs]; NaN (CDR) or null (JSON) without one",
        );
        o.s("service", ServiceId::from_wire(x.service).map_or("unknown", ServiceId::name), "sender");
    }
}

impl Payload for RunStatus {
    fn fields(&self, o: &mut impl Fields) {
        let x = self;
        let phase = match x.phase() {
            Some(RunPhase::Running) => "running",
            Some(RunPhase::Finished) => "finished",
            None => "unknown",
        };
        o.u("phase_id", x.phase as u64, "wire value");
        o.u("reason_id", x.reason as u64, "wire value");
        o.u("t0_mono_ns", x.t0_mono_ns, "CLOCK_MONOTONIC time of tick 0");
        o.u("period_ns", x.period_ns, "T");
        o.u("ticks", x.ticks, "running: ticks planned; finished: ticks run");
        o.u("deadline_misses", x.deadline_misses, "misses so far");
        o.f("valve_voltage_v", x.valve_voltage_v, "voltage the plant holds from now on");
        o.s("phase", phase, "running or finished");
        o.s("reason", EndReason::from_wire(x.reason).map_or("unknown", EndReason::key), "why the run ended");
    }
}

/// `/hil/ticks`: what the logger derives from the join of a tick — the tracking error, the
/// lateness and the loop latency with its stages. The raw values of `ticks.csv`'s row are
/// on their own channels already (and repeating them would cost every tick's recording a
/// fifth more), so they are not repeated here. Small and `Copy`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickFigures {
    tick: u64,
    z1_m: Option<f64>,
    wake_lateness_us: Option<f64>,
    loop_latency_us: Option<f64>,
    period_error_us: Option<f64>,
    stage_sensor_to_controller_us: Option<f64>,
    stage_controller_us: Option<f64>,
    stage_command_to_plant_us: Option<f64>,
}

impl From<&TicksRow> for TickFigures {
    fn from(r: &TicksRow) -> Self {
        Self {
            tick: r.tick,
            z1_m: r.z1_m,
            wake_lateness_us: r.wake_lateness_us,
            loop_latency_us: r.loop_latency_us,
            period_error_us: r.period_error_us,
            stage_sensor_to_controller_us: r.stage_sensor_to_controller_us,
            stage_controller_us: r.stage_controller_us,
            stage_command_to_plant_us: r.stage_command_to_plant_us,
        }
    }
}

impl Payload for TickFigures {
    fn fields(&self, o: &mut impl Fields) {
        let r = self;
        let v = |v: Option<f64>| v.unwrap_or(f64::NAN);
        o.u("tick", r.tick, "tick index k");
        o.f("z1_m", v(r.z1_m), "tracking error z1 = x − x_d [m], measured position");
        o.f("wake_lateness_us", v(r.wake_lateness_us), "plant woke after t_k [µs], real time only");
        o.f("loop_latency_us", v(r.loop_latency_us), "sensor k published → command k received [µs]");
        o.f("period_error_us", v(r.period_error_us), "plant wake-to-wake period − T [µs], real time only");
        o.f(
            "stage_sensor_to_controller_us",
            v(r.stage_sensor_to_controller_us),
            "sensor k published → controller woke [µs]",
        );
        o.f("stage_controller_us", v(r.stage_controller_us), "controller woke → command k published [µs]");
        o.f(
            "stage_command_to_plant_us",
            v(r.stage_command_to_plant_us),
            "command k published → plant received it [µs]",
        );
    }
}

/// `/hil/params`: one key of an accepted parameter change (`hil tune`), the same row as
/// `params.csv`'s.
struct ParamMessage<'a> {
    tick: u64,
    key: &'a str,
    old: f64,
    new: f64,
    request_id: u64,
}

impl Payload for ParamMessage<'_> {
    fn fields(&self, o: &mut impl Fields) {
        o.u("tick", self.tick, "the first tick computed with the new value");
        o.s("key", self.key, "scenario key (controller.circ.k1)");
        o.f("old", self.old, "value before");
        o.f("new", self.new, "value from tick on");
        o.u("request_id", self.request_id, "the change's request (who in params.csv: tune/<request_id>)");
    }
}

/// A payload's field list itself: names, types, descriptions (for the schemas).
#[derive(Default)]
struct FieldList(Vec<(&'static str, Ty, &'static str)>);

impl FieldList {
    fn of(p: &impl Payload) -> Self {
        let mut l = Self::default();
        p.fields(&mut l);
        l
    }
}

impl Fields for FieldList {
    fn u(&mut self, name: &'static str, _: u64, desc: &'static str) {
        self.0.push((name, Ty::U, desc));
    }
    fn f(&mut self, name: &'static str, _: f64, desc: &'static str) {
        self.0.push((name, Ty::F, desc));
    }
    fn b(&mut self, name: &'static str, _: bool, desc: &'static str) {
        self.0.push((name, Ty::B, desc));
    }
    fn s(&mut self, name: &'static str, _: &str, desc: &'static str) {
        self.0.push((name, Ty::S, desc));
    }
}

/// Plain CDR, little endian, appended to a buffer: the 4-byte encapsulation header (CDR_LE),
/// then each field aligned to its own size counted from the end of the header, as ROS 2
/// writes a message (booleans one byte; strings a `uint32` length with the NUL, the bytes,
/// the NUL).
struct Cdr<'a> {
    buf: &'a mut Vec<u8>,
    /// Where the body (after the header) starts in `buf`.
    body: usize,
}

impl<'a> Cdr<'a> {
    fn start(buf: &'a mut Vec<u8>) -> Self {
        buf.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
        let body = buf.len();
        Self { buf, body }
    }

    #[inline(always)]
    fn put<const N: usize>(&mut self, bytes: [u8; N]) {
        let pad = (N - (self.buf.len() - self.body) % N) % N;
        self.buf.extend_from_slice(&[0; 8][..pad]);
        self.buf.extend_from_slice(&bytes);
    }
}

impl Fields for Cdr<'_> {
    #[inline(always)]
    fn u(&mut self, _: &'static str, v: u64, _: &'static str) {
        self.put(v.to_le_bytes());
    }
    #[inline(always)]
    fn f(&mut self, _: &'static str, v: f64, _: &'static str) {
        self.put(v.to_le_bytes());
    }
    #[inline(always)]
    fn b(&mut self, _: &'static str, v: bool, _: &'static str) {
        self.buf.push(v as u8);
    }
    #[inline(always)]
    fn s(&mut self, _: &'static str, v: &str, _: &'static str) {
        self.put((v.len() as u32 + 1).to_le_bytes());
        self.buf.extend_from_slice(v.as_bytes());
        self.buf.push(0);
    }
}

/// A JSON object appended to a buffer, numbers as serde_json writes them (the shortest
/// text that reads back to the same bits; NaN → null).
struct Json<'a> {
    buf: &'a mut Vec<u8>,
    first: bool,
}

impl<'a> Json<'a> {
    fn start(buf: &'a mut Vec<u8>) -> Self {
        buf.push(b'{');
        Self { buf, first: true }
    }

    fn key(&mut self, name: &str) {
        if !std::mem::take(&mut self.first) {
            self.buf.push(b',');
        }
        self.buf.push(b'"');
        self.buf.extend_from_slice(name.as_bytes());
        self.buf.extend_from_slice(b"\":");
    }

    fn end(self) {
        self.buf.push(b'}');
    }
}

impl Fields for Json<'_> {
    fn u(&mut self, name: &'static str, v: u64, _: &'static str) {
        self.key(name);
        self.buf.extend_from_slice(itoa::Buffer::new().format(v).as_bytes());
    }
    fn f(&mut self, name: &'static str, v: f64, _: &'static str) {
        self.key(name);
        let _ = serde_json::to_writer(&mut *self.buf, &v);
    }
    fn b(&mut self, name: &'static str, v: bool, _: &'static str) {
        self.key(name);
        self.buf.extend_from_slice(if v { b"true" } else { b"false" });
    }
    fn s(&mut self, name: &'static str, v: &str, _: &'static str) {
        self.key(name);
        let _ = serde_json::to_writer(&mut *self.buf, v);
    }
}

/// The `ros2msg` definition of a payload: one field a line, its description as a comment.
fn msg_schema(description: &str, fields: &FieldList) -> String {
    let mut text = format!("# {description}\n");
    for (name, ty, desc) in &fields.0 {
        let ty = match ty {
            Ty::U => "uint64",
            Ty::F => "float64",
            Ty::B => "bool",
            Ty::S => "string",
        };
        text += &format!("{ty} {name} # {desc}\n");
    }
    text
}

fn json_schema(title: &str, description: &str, fields: &FieldList) -> String {
    let props: serde_json::Map<String, serde_json::Value> = fields
        .0
        .iter()
        .map(|(name, ty, desc)| {
            let ty = match ty {
                Ty::U => serde_json::json!("integer"),
                Ty::F => serde_json::json!(["number", "null"]),
                Ty::B => serde_json::json!("boolean"),
                Ty::S => serde_json::json!("string"),
            };
            (name.to_string(), serde_json::json!({ "type": ty, "description": desc }))
        })
        .collect();
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
    })
    .to_string()
}

/// The MCAP format's record opcodes and magic (mcap.dev/spec).
mod op {
    pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// Little-endian record fields appended to a buffer.
trait Put {
    fn u16(&mut self, v: u16);
    fn u32(&mut self, v: u32);
    fn u64(&mut self, v: u64);
    /// A string: its `uint32` byte length, then the bytes.
    fn str(&mut self, s: &str);
    /// One record: the opcode, its `uint64` length, then what `body` appends.
    fn record(&mut self, opcode: u8, body: impl FnOnce(&mut Self));
}

impl Put for Vec<u8> {
    fn u16(&mut self, v: u16) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.extend_from_slice(&v.to_le_bytes());
    }
    fn str(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.extend_from_slice(s.as_bytes());
    }
    fn record(&mut self, opcode: u8, body: impl FnOnce(&mut Self)) {
        let at = self.len();
        self.push(opcode);
        self.u64(0);
        body(self);
        let len = (self.len() - at - 9) as u64;
        self[at + 1..at + 9].copy_from_slice(&len.to_le_bytes());
    }
}

/// A map field: its `uint32` byte length, then the entries `each` appends.
fn put_map(buf: &mut Vec<u8>, each: impl FnOnce(&mut Vec<u8>)) {
    let at = buf.len();
    buf.u32(0);
    each(buf);
    let len = (buf.len() - at - 4) as u32;
    buf[at..at + 4].copy_from_slice(&len.to_le_bytes());
}

/// The file as written so far: every byte goes through [`Out::emit`], which keeps the
/// offset of the next record and the CRC of the data section.
struct Out<W: Write> {
    w: W,
    pos: u64,
    crc: crc32fast::Hasher,
}

impl<W: Write> Out<W> {
    fn emit(&mut self, bytes: &[u8]) -> Result<(), RecordError> {
        self.w.write_all(bytes).map_err(RecordError::Mcap)?;
        self.crc.update(bytes);
        self.pos += bytes.len() as u64;
        Ok(())
    }
}

/// What the summary says of one chunk written (its Chunk Index record).
struct ChunkIndex {
    start_time: u64,
    end_time: u64,
    offset: u64,
    length: u64,
    /// (channel id, offset of its Message Index record).
    message_indexes: Vec<(u16, u64)>,
    message_index_length: u64,
    compressed_size: u64,
    uncompressed_size: u64,
}

/// Uncompressed bytes at which a chunk is finished between two flushes: it bounds the
/// logger's memory (the chunk and its compressed copy), and a larger one compresses no
/// better (zstd's window at level 1 is smaller).
const CHUNK_BYTES: usize = 1 << 20;

/// zstd's level of the chunks, each compressed in one call (the `mcap` crate's writer
/// streams message by message, and the per-write overhead of that was most of its cost).
/// Most of a message is float mantissas zstd cannot shrink: level −1 compresses a chunk
/// of a default run 1.2× as fast as level 1 (566 against 466 MB/s) into 3 % more bytes,
/// and took 5 % off the logger's CPU per tick (4.08 against 4.30 µs, `hil bench`'s writer,
/// alternating runs); −3 saves more CPU for a 17 % larger file.
const ZSTD_LEVEL: i32 = -1;

/// Streams the samples of a run into an MCAP file. Messages are encoded straight into the
/// current chunk's buffer (records as the MCAP spec lays them out); a chunk is compressed in
/// one call and written whole when finished, with its message indexes after it, and the
/// summary (schemas, channels, statistics, chunk and metadata indexes, summary offsets) at
/// the end, so readers can seek in it as in any indexed MCAP file.
pub struct McapRecorder<W: Write> {
    out: Out<W>,
    encoding: McapEncoding,
    period_ns: u64,
    sequence: [u32; CHANNELS.len()],
    counts: [u64; CHANNELS.len()],
    /// The records of the current chunk, uncompressed.
    chunk: Vec<u8>,
    /// (log time, offset in `chunk`) of each of its messages, per channel.
    index: [Vec<(u64, u64)>; CHANNELS.len()],
    /// First and last log time of the current chunk, of the whole file.
    chunk_span: Option<(u64, u64)>,
    span: Option<(u64, u64)>,
    chunks: Vec<ChunkIndex>,
    zstd: zstd::bulk::Compressor<'static>,
    packed: Vec<u8>,
    scratch: Vec<u8>,
    /// The Schema and Channel records (repeated in the summary), the Metadata Index record.
    schemas: Vec<u8>,
    channels: Vec<u8>,
    metadata_index: Vec<u8>,
    messages: u64,
}

impl McapRecorder<BufWriter<Pieces<File>>> {
    /// Creates `run.mcap` in `dir`.
    pub fn create(
        dir: &Path,
        encoding: McapEncoding,
        period_ns: u64,
        metadata: BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        let path = dir.join(RUN_MCAP);
        let file = File::create(&path).map_err(|source| RecordError::Create { path, source })?;
        Self::new(BufWriter::with_capacity(1 << 16, Pieces(file)), encoding, period_ns, metadata)
    }
}

impl<W: Write> McapRecorder<W> {
    /// A recording into `w` of a run of period `period_ns`; `metadata` (scenario name, mode…)
    /// goes into a `hil` metadata record.
    pub fn new(
        w: W,
        encoding: McapEncoding,
        period_ns: u64,
        metadata: BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        let row = TicksRow::of(&Default::default(), 1, true, None);
        // (name, description, fields of a zero sample): the schema follows from the fields
        let payloads: [(&str, &str, FieldList); CHANNELS.len()] = [
            (
                "SensorSample",
                "Sample of the sensors at t_k (plant → controller, trajectory, logger)",
                FieldList::of(&SensorSample::bare(0, 0)),
            ),
            ("Setpoint", "Desired motion at t_k (trajectory → controller, logger)", FieldList::of(&zero_setpoint())),
            (
                "Command",
                "Valve command answering sensor k (controller → plant, logger)",
                FieldList::of(&zero_command()),
            ),
            ("PlantState", "The emulated plant's true state at t_k (plant → logger)", FieldList::of(&zero_state())),
            ("Telemetry", "Per-tick timing of one service (every service → logger)", FieldList::of(&zero_telemetry())),
            ("RunStatus", "Run lifecycle (plant → everyone)", FieldList::of(&zero_status())),
            (
                "TicksRow",
                "What the logger derives from one joined tick (a subset of ticks.csv)",
                FieldList::of(&TickFigures::from(&row)),
            ),
            (
                "ParamChange",
                "One key of an accepted run-time parameter change (a row of params.csv)",
                FieldList::of(&ParamMessage { tick: 0, key: "", old: 0.0, new: 0.0, request_id: 0 }),
            ),
        ];
        let (message_encoding, schema_encoding) = encoding.names();
        let (mut schemas, mut channels) = (Vec::new(), Vec::new());
        for (i, (name, description, fields)) in payloads.iter().enumerate() {
            let (name, data) = match encoding {
                // ROS 2's type-name form package/msg/Type, which the decoders expect
                McapEncoding::Cdr => (format!("hil/msg/{name}"), msg_schema(description, fields)),
                McapEncoding::Json => {
                    let title = format!("hil::{name}");
                    let data = json_schema(&title, description, fields);
                    (title, data)
                }
            };
            // schema i+1 for channel i+1
            let id = i as u16 + 1;
            schemas.record(op::SCHEMA, |b| {
                b.u16(id);
                b.str(&name);
                b.str(schema_encoding);
                b.str(&data);
            });
            channels.record(op::CHANNEL, |b| {
                b.u16(id);
                b.u16(id);
                b.str(CHANNELS[i]);
                b.str(message_encoding);
                put_map(b, |_| {});
            });
        }
        let mut out = Out { w, pos: 0, crc: crc32fast::Hasher::new() };
        let mut head = op::MAGIC.to_vec();
        head.record(op::HEADER, |b| {
            b.str("");
            b.str(concat!("hil-logger ", env!("CARGO_PKG_VERSION")));
        });
        // schemas and channels first, outside any chunk: a reader of a file cut short (a
        // killed logger) meets them before any message
        head.extend_from_slice(&schemas);
        head.extend_from_slice(&channels);
        let metadata_at = out.pos + head.len() as u64;
        head.record(op::METADATA, |b| {
            b.str("hil");
            put_map(b, |b| {
                for (k, v) in &metadata {
                    b.str(k);
                    b.str(v);
                }
            });
        });
        let metadata_length = out.pos + head.len() as u64 - metadata_at;
        out.emit(&head)?;
        let mut metadata_index = Vec::new();
        metadata_index.record(op::METADATA_INDEX, |b| {
            b.u64(metadata_at);
            b.u64(metadata_length);
            b.str("hil");
        });
        let zstd = zstd::bulk::Compressor::new(ZSTD_LEVEL).map_err(RecordError::Mcap)?;
        Ok(Self {
            out,
            encoding,
            period_ns,
            sequence: [0; CHANNELS.len()],
            counts: [0; CHANNELS.len()],
            chunk: Vec::with_capacity(1 << 16),
            index: Default::default(),
            chunk_span: None,
            span: None,
            chunks: Vec::new(),
            zstd,
            packed: Vec::new(),
            scratch: Vec::new(),
            schemas,
            channels,
            metadata_index,
            messages: 0,
        })
    }

    /// One Message record into the current chunk.
    #[inline]
    fn put(&mut self, channel: usize, log_time: u64, publish_time: u64, p: &impl Payload) -> Result<(), RecordError> {
        self.sequence[channel] += 1;
        self.counts[channel] += 1;
        self.messages += 1;
        let c = &mut self.chunk;
        let at = c.len();
        self.index[channel].push((log_time, at as u64));
        // opcode, length (patched below), channel id, sequence, log time, publish time
        let mut head = [0u8; 31];
        head[0] = op::MESSAGE;
        head[9..11].copy_from_slice(&(channel as u16 + 1).to_le_bytes());
        head[11..15].copy_from_slice(&self.sequence[channel].to_le_bytes());
        head[15..23].copy_from_slice(&log_time.to_le_bytes());
        head[23..31].copy_from_slice(&publish_time.to_le_bytes());
        c.extend_from_slice(&head);
        match self.encoding {
            McapEncoding::Cdr => p.fields(&mut Cdr::start(c)),
            McapEncoding::Json => {
                let mut j = Json::start(c);
                p.fields(&mut j);
                j.end();
            }
        }
        let len = (c.len() - at - 9) as u64;
        c[at + 1..at + 9].copy_from_slice(&len.to_le_bytes());
        let widen =
            |s: Option<(u64, u64)>| Some(s.map_or((log_time, log_time), |(a, b)| (a.min(log_time), b.max(log_time))));
        self.chunk_span = widen(self.chunk_span);
        self.span = widen(self.span);
        if c.len() >= CHUNK_BYTES {
            self.finish_chunk()?;
        }
        Ok(())
    }

    /// Compresses the current chunk and writes it, then its message indexes.
    fn finish_chunk(&mut self) -> Result<(), RecordError> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        let uncompressed_crc = crc32fast::hash(&self.chunk);
        self.packed.clear();
        self.packed.reserve(zstd::zstd_safe::compress_bound(self.chunk.len()));
        self.zstd.compress_to_buffer(&self.chunk, &mut self.packed).map_err(RecordError::Mcap)?;
        let (start_time, end_time) = self.chunk_span.take().unwrap_or((0, 0));
        let offset = self.out.pos;
        let h = &mut self.scratch;
        h.clear();
        h.push(op::CHUNK);
        h.u64(8 + 8 + 8 + 4 + 4 + 4 + 8 + self.packed.len() as u64);
        h.u64(start_time);
        h.u64(end_time);
        h.u64(self.chunk.len() as u64);
        h.u32(uncompressed_crc);
        h.str("zstd");
        h.u64(self.packed.len() as u64);
        self.out.emit(h)?;
        self.out.emit(&self.packed)?;
        let length = self.out.pos - offset;
        let index_at = self.out.pos;
        h.clear();
        let mut message_indexes = Vec::new();
        for (i, entries) in self.index.iter_mut().enumerate().filter(|(_, e)| !e.is_empty()) {
            let id = i as u16 + 1;
            message_indexes.push((id, index_at + h.len() as u64));
            h.record(op::MESSAGE_INDEX, |b| {
                b.u16(id);
                b.u32((entries.len() * 16) as u32);
                for &(t, at) in entries.iter() {
                    b.u64(t);
                    b.u64(at);
                }
            });
            entries.clear();
        }
        self.out.emit(h)?;
        self.chunks.push(ChunkIndex {
            start_time,
            end_time,
            offset,
            length,
            message_indexes,
            message_index_length: self.out.pos - index_at,
            compressed_size: self.packed.len() as u64,
            uncompressed_size: self.chunk.len() as u64,
        });
        self.chunk.clear();
        Ok(())
    }

    /// Records one received sample; `now_mono_ns` is the publish time of payloads that carry
    /// no stamp of their own. Service infos are not recorded (they are in `summary.json`).
    pub fn write(&mut self, sample: &Sample, now_mono_ns: u64) -> Result<(), RecordError> {
        let kt = |tick: u64| tick.saturating_mul(self.period_ns);
        match sample {
            Sample::Sensor(x) => self.put(0, kt(x.tick), x.published_mono_ns, x),
            Sample::Setpoint(x) => self.put(1, kt(x.tick), x.published_mono_ns, x),
            Sample::Command(x) => self.put(2, kt(x.tick), x.published_mono_ns, x),
            Sample::State(x) => self.put(3, kt(x.tick), now_mono_ns, x),
            Sample::Telemetry(x) => self.put(4, kt(x.tick), x.done_mono_ns, x),
            Sample::Status(x) => {
                let at = if x.phase() == Some(RunPhase::Finished) { kt(x.ticks) } else { 0 };
                self.put(5, at, now_mono_ns, x)
            }
            Sample::Params(ack) => {
                for (key, old, new) in ack.changes() {
                    let m = ParamMessage { tick: ack.effective_tick, key, old, new, request_id: ack.request_id };
                    self.put(7, ack.effective_tick.saturating_mul(self.period_ns), now_mono_ns, &m)?;
                }
                Ok(())
            }
            Sample::Info(_) | Sample::PlantSilent { .. } => Ok(()),
        }
    }

    /// Records one row of `ticks.csv` on `/hil/ticks`.
    pub fn write_row(&mut self, row: &TicksRow, now_mono_ns: u64) -> Result<(), RecordError> {
        self.write_figures(&TickFigures::from(row), now_mono_ns)
    }

    /// Records the `/hil/ticks` figures of one row.
    pub fn write_figures(&mut self, f: &TickFigures, now_mono_ns: u64) -> Result<(), RecordError> {
        self.put(6, f.tick.saturating_mul(self.period_ns), now_mono_ns, f)
    }

    /// Messages recorded so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Finishes the current chunk and pushes it to the file.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.finish_chunk()?;
        self.out.w.flush().map_err(RecordError::Mcap)
    }

    /// Writes the last chunk, the summary and the footer, and returns the destination.
    pub fn finish(mut self) -> Result<W, RecordError> {
        self.finish_chunk()?;
        let data_crc = self.out.crc.clone().finalize();
        let mut end = Vec::new();
        end.record(op::DATA_END, |b| b.u32(data_crc));
        self.out.emit(&end)?;
        let start = self.out.pos;
        let mut s = Vec::new();
        let mut groups: Vec<(u8, u64, u64)> = Vec::new();
        let mut group = |s: &mut Vec<u8>, opcode: u8, put: &dyn Fn(&mut Vec<u8>)| {
            let at = s.len();
            put(s);
            groups.push((opcode, start + at as u64, (s.len() - at) as u64));
        };
        group(&mut s, op::SCHEMA, &|s| s.extend_from_slice(&self.schemas));
        group(&mut s, op::CHANNEL, &|s| s.extend_from_slice(&self.channels));
        let (first, last) = self.span.unwrap_or((0, 0));
        group(&mut s, op::STATISTICS, &|s| {
            s.record(op::STATISTICS, |b| {
                b.u64(self.messages);
                b.u16(CHANNELS.len() as u16);
                b.u32(CHANNELS.len() as u32);
                b.u32(0);
                b.u32(1);
                b.u32(self.chunks.len() as u32);
                b.u64(first);
                b.u64(last);
                put_map(b, |b| {
                    for (i, &n) in self.counts.iter().enumerate().filter(|(_, n)| **n > 0) {
                        b.u16(i as u16 + 1);
                        b.u64(n);
                    }
                });
            })
        });
        if !self.chunks.is_empty() {
            group(&mut s, op::CHUNK_INDEX, &|s| {
                for c in &self.chunks {
                    s.record(op::CHUNK_INDEX, |b| {
                        b.u64(c.start_time);
                        b.u64(c.end_time);
                        b.u64(c.offset);
                        b.u64(c.length);
                        put_map(b, |b| {
                            for &(id, at) in &c.message_indexes {
                                b.u16(id);
                                b.u64(at);
                            }
                        });
                        b.u64(c.message_index_length);
                        b.str("zstd");
                        b.u64(c.compressed_size);
                        b.u64(c.uncompressed_size);
                    });
                }
            });
        }
        group(&mut s, op::METADATA_INDEX, &|s| s.extend_from_slice(&self.metadata_index));
        let offsets_at = start + s.len() as u64;
        for (opcode, at, length) in groups {
            s.record(op::SUMMARY_OFFSET, |b| {
                b.push(opcode);
                b.u64(at);
                b.u64(length);
            });
        }
        // the footer's CRC covers the summary and the footer up to the CRC itself
        s.push(op::FOOTER);
        s.u64(8 + 8 + 4);
        s.u64(start);
        s.u64(offsets_at);
        let crc = crc32fast::hash(&s);
        s.u32(crc);
        s.extend_from_slice(op::MAGIC);
        self.out.emit(&s)?;
        let mut w = self.out.w;
        w.flush().map_err(RecordError::Mcap)?;
        Ok(w)
    }
}

fn zero_setpoint() -> Setpoint {
    Setpoint {
        tick: 0,
        sample_time_ns: 0,
        position_m: 0.0,
        velocity_m_per_s: 0.0,
        acceleration_m_per_s2: 0.0,
        jerk_m_per_s3: 0.0,
        status: 0,
        reserved: 0,
        published_mono_ns: 0,
    }
}
fn zero_command() -> Command {
    Command {
        tick: 0,
        valve_voltage_v: 0.0,
        status: 0,
        spin_us: 0,
        compute_ns: 0,
        sensor_received_mono_ns: 0,
        published_mono_ns: 0,
    }
}
fn zero_state() -> PlantState {
    PlantState {
        tick: 0,
        sample_time_ns: 0,
        position_m: 0.0,
        velocity_m_per_s: 0.0,
        p1_pa: 0.0,
        p2_pa: 0.0,
        applied_voltage_v: 0.0,
        status: 0,
        fault_detail: 0,
    }
}
fn zero_telemetry() -> Telemetry {
    Telemetry {
        tick: 0,
        service: 0,
        status: 0,
        deadline_mono_ns: 0,
        wake_mono_ns: 0,
        peer_mono_ns: 0,
        done_mono_ns: 0,
        compute_ns: 0,
        misses_total: 0,
    }
}
fn zero_status() -> RunStatus {
    RunStatus { phase: 0, reason: 0, t0_mono_ns: 0, period_ns: 0, ticks: 0, deadline_misses: 0, valve_voltage_v: 0.0 }
}

/// Why [`read_message`] cannot read a message back.
#[derive(Debug, thiserror::Error)]
pub enum ReadMessageError {
    /// A JSON message that does not parse.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// A schema (or a string field) that is not UTF-8.
    #[error(transparent)]
    Utf8(#[from] std::str::Utf8Error),
    /// A CDR message without the little-endian CDR header.
    #[error("not CDR little endian")]
    NotCdrLittleEndian,
    /// The message ends before the fields of its schema.
    #[error("message shorter than its schema")]
    Short,
    /// A schema line that is not `TYPE NAME`.
    #[error("schema line {0:?}")]
    SchemaLine(String),
    /// A string field without its terminating NUL.
    #[error("string {0}: not ended by a NUL")]
    Unterminated(String),
    /// A field type the recorder does not write.
    #[error("type {ty} of {name}: not one the recorder writes")]
    FieldType {
        /// The type.
        ty: String,
        /// The field.
        name: String,
    },
    /// Bytes left after the last field of the schema.
    #[error("{0} bytes after the last field")]
    Trailing(usize),
    /// A message encoding other than `json` and `cdr`.
    #[error("message encoding {0:?}")]
    Encoding(String),
}

/// One message of `run.mcap` read back as a JSON object, whichever its encoding (the
/// inverse of this recorder, for tests and scripts; not a general ROS 2 reader: it knows
/// only the types the recorder writes and wants no byte after the last field): a CDR
/// message is read along its `ros2msg` schema, NaN becomes `null` as in the JSON encoding.
pub fn read_message(message_encoding: &str, schema: &[u8], data: &[u8]) -> Result<serde_json::Value, ReadMessageError> {
    match message_encoding {
        "json" => Ok(serde_json::from_slice(data)?),
        "cdr" => {
            let text = std::str::from_utf8(schema)?;
            if data.get(..4) != Some(&[0x00, 0x01, 0x00, 0x00][..]) {
                return Err(ReadMessageError::NotCdrLittleEndian);
            }
            let (body, mut at) = (&data[4..], 0usize);
            let mut take = |n: usize, align: bool| -> Result<&[u8], ReadMessageError> {
                if align {
                    at = at.div_ceil(n) * n;
                }
                let b = body.get(at..at + n).ok_or(ReadMessageError::Short)?;
                at += n;
                Ok(b)
            };
            let mut out = serde_json::Map::new();
            for line in text.lines().map(|l| l.split('#').next().unwrap_or("").trim()).filter(|l| !l.is_empty()) {
                let (ty, name) = line.split_once(' ').ok_or_else(|| ReadMessageError::SchemaLine(line.into()))?;
                let u64_at = |b: &[u8]| u64::from_le_bytes(b.try_into().expect("8 bytes"));
                let v = match ty {
                    "uint64" => serde_json::json!(u64_at(take(8, true)?)),
                    "float64" => serde_json::json!(f64::from_bits(u64_at(take(8, true)?))),
                    "bool" => serde_json::json!(take(1, false)?[0] != 0),
                    "string" => {
                        let n = u32::from_le_bytes(take(4, true)?.try_into().expect("4 bytes")) as usize;
                        let b = take(n, false)?;
                        let Some((0, text)) = b.split_last() else {
                            return Err(ReadMessageError::Unterminated(name.into()));
                        };
                        serde_json::json!(std::str::from_utf8(text)?)
                    }
                    _ => return Err(ReadMessageError::FieldType { ty: ty.into(), name: name.into() }),
                };
                out.insert(name.trim().to_string(), v);
            }
            if at != body.len() {
                return Err(ReadMessageError::Trailing(body.len() - at));
            }
            Ok(serde_json::Value::Object(out))
        }
        other => Err(ReadMessageError::Encoding(other.into())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::RefCell;
    use std::rc::Rc;

    #[derive(Clone, Default)]
    struct Shared(Rc<RefCell<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.borrow_mut().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    const BOTH: [McapEncoding; 2] = [McapEncoding::Cdr, McapEncoding::Json];

    fn sensor_at(k: u64) -> Sample {
        Sample::Sensor(SensorSample { position_m: 1e-3 * k as f64 + 0.1, ..SensorSample::bare(k, 10_000 + k) })
    }

    fn messages(bytes: &[u8]) -> Vec<(String, u64, u64, serde_json::Value)> {
        let opts = mcap::read::Options::IgnoreEndMagic.into();
        mcap::MessageStream::new_with_options(bytes, opts)
            .unwrap()
            .map_while(|m| m.ok())
            .map(|m| {
                let schema = m.channel.schema.as_ref().unwrap();
                let v = read_message(&m.channel.message_encoding, &schema.data, &m.data).unwrap();
                (m.channel.topic.clone(), m.log_time, m.publish_time, v)
            })
            .collect()
    }

    #[test]
    fn samples_read_back_with_run_time_log_times_and_a_killed_file_keeps_its_flushed_chunks() {
        for enc in BOTH {
            let out = Shared::default();
            let mut r = McapRecorder::new(out.clone(), enc, 500_000, BTreeMap::new()).unwrap();
            for k in 0..3 {
                r.write(&sensor_at(k), 0).unwrap();
            }
            r.write(&Sample::Status(RunStatus { phase: 2, reason: 1, ticks: 3, ..zero_status() }), 77).unwrap();
            r.flush().unwrap();
            let flushed = out.0.borrow().len();
            // not flushed: lost with the process
            r.write(&sensor_at(3), 0).unwrap();
            let killed = out.0.borrow()[..flushed].to_vec();
            let m = messages(&killed);
            assert_eq!(m.len(), 4, "{enc:?}: every flushed message of a file without its end");
            assert_eq!((m[1].0.as_str(), m[1].1, m[1].2), ("/hil/sensor", 500_000, 10_001));
            assert_eq!(m[2].3["position_m"].as_f64().unwrap().to_bits(), (1e-3 * 2.0 + 0.1f64).to_bits());
            assert_eq!(
                (m[3].0.as_str(), m[3].1, m[3].3["reason"].as_str()),
                ("/hil/run_status", 1_500_000, Some("completed"))
            );
            r.finish().unwrap();
            let whole = out.0.borrow().clone();
            let all: Vec<_> = mcap::MessageStream::new(&whole).unwrap().collect::<Result<_, _>>().unwrap();
            assert_eq!(all.len(), 5);
            let summary = mcap::Summary::read(&whole).unwrap().expect("an index at the end");
            assert_eq!(summary.channels.len(), CHANNELS.len());
        }
    }

    /// An accepted change of one key (a key string of its own, a value 0.1 + 0.2).
    fn params_ack() -> hil_interfaces::TuneAck {
        let mut a =
            hil_interfaces::TuneAck { accepted: 1, effective_tick: 9, request_id: 5, count: 1, ..Default::default() };
        (a.keys[0], a.old[0], a.new[0]) = (hil_interfaces::tune_key("controller.circ.k1"), 1800.0, 0.1 + 0.2);
        a
    }

    /// Samples with every kind of field, odd values (NaN, −0, a string, 1e-300) among them.
    fn one_of_each() -> (Vec<Sample>, TicksRow) {
        let tm = Telemetry { tick: 7, service: ServiceId::Controller as u32, compute_ns: 1234, ..zero_telemetry() };
        let samples = vec![
            sensor_at(0),
            Sample::Setpoint(Setpoint { jerk_m_per_s3: -3.5e-300, status: 1, ..zero_setpoint() }),
            Sample::Command(Command { valve_voltage_v: f64::NAN, status: 3, compute_ns: 999, ..zero_command() }),
            Sample::State(PlantState { p1_pa: 1.0e7 / 3.0, status: 1, ..zero_state() }),
            Sample::Telemetry(tm),
            Sample::Status(RunStatus { phase: 2, reason: 4, valve_voltage_v: -0.0, ..zero_status() }),
            Sample::Params(Box::new(params_ack())),
        ];
        let mut row = TicksRow::of(&Default::default(), 500_000, false, None);
        row.z1_m = Some(0.012345678901234567);
        row.loop_latency_us = Some(4.25);
        (samples, row)
    }

    fn record(enc: McapEncoding) -> Vec<u8> {
        let out = Shared::default();
        let mut r = McapRecorder::new(out.clone(), enc, 500_000, BTreeMap::new()).unwrap();
        let (samples, row) = one_of_each();
        for s in &samples {
            r.write(s, 1).unwrap();
        }
        r.write_row(&row, 1).unwrap();
        r.finish().unwrap();
        let bytes = out.0.borrow().clone();
        bytes
    }

    #[test]
    fn every_message_has_exactly_its_schemas_fields_in_either_encoding() {
        for enc in BOTH {
            let bytes = record(enc);
            let mut seen = 0;
            for m in mcap::MessageStream::new(&bytes).unwrap() {
                let m = m.unwrap();
                let schema = m.channel.schema.as_ref().unwrap();
                let mut a: Vec<String> = match enc {
                    McapEncoding::Json => {
                        let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                        s["properties"].as_object().unwrap().keys().cloned().collect()
                    }
                    McapEncoding::Cdr => std::str::from_utf8(&schema.data)
                        .unwrap()
                        .lines()
                        .filter(|l| !l.starts_with('#'))
                        .map(|l| l.split_whitespace().nth(1).unwrap().to_string())
                        .collect(),
                };
                let v = read_message(&m.channel.message_encoding, &schema.data, &m.data).unwrap();
                let mut b: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
                a.sort();
                b.sort();
                assert_eq!(a, b, "{enc:?} {}", m.channel.topic);
                assert_eq!((m.channel.message_encoding.as_str(), schema.encoding.as_str()), enc.names());
                seen += 1;
            }
            assert_eq!(seen, CHANNELS.len());
        }
    }

    #[test]
    fn both_encodings_carry_the_same_values_to_the_bit() {
        let [cdr, json] = BOTH.map(|e| messages(&record(e)));
        assert_eq!(cdr.len(), CHANNELS.len());
        // serde_json's Value compares numbers exactly; NaN and missing statuses are null in both
        assert_eq!(cdr, json);
        let by = |t: &str| cdr.iter().find(|m| m.0 == t).unwrap().3.clone();
        assert_eq!(by("/hil/telemetry")["service"], "controller");
        assert!(by("/hil/command")["valve_voltage_v"].is_null());
        assert_eq!(by("/hil/ticks")["loop_latency_us"], 4.25);
        assert!(by("/hil/ticks")["stage_controller_us"].is_null());
        assert_eq!(by("/hil/ticks")["z1_m"].as_f64().unwrap().to_bits(), 0.012345678901234567f64.to_bits());
        assert_eq!(by("/hil/setpoint")["jerk_m_per_s3"].as_f64().unwrap().to_bits(), (-3.5e-300f64).to_bits());
        // (Value's == cannot tell −0 from 0)
        for m in [&cdr, &json] {
            let st = &m.iter().find(|m| m.0 == "/hil/run_status").unwrap().3;
            assert_eq!(st["valve_voltage_v"].as_f64().unwrap().to_bits(), (-0.0f64).to_bits());
            assert_eq!(
                (st["phase"].as_str(), st["reason"].as_str()),
                (Some("finished"), EndReason::from_wire(4).map(EndReason::key))
            );
        }
        let sp = by("/hil/setpoint");
        assert_eq!((sp["finished"].as_bool(), by("/hil/command")["saturated"].as_bool()), (Some(true), Some(true)));
        let p = by("/hil/params");
        assert_eq!(
            (p["tick"].as_u64(), p["key"].as_str(), p["request_id"].as_u64()),
            (Some(9), Some("controller.circ.k1"), Some(5))
        );
        assert_eq!(p["new"].as_f64().unwrap().to_bits(), (0.1f64 + 0.2).to_bits());
    }

    #[test]
    fn the_ticks_channel_has_columns_of_ticks_csv_in_their_order() {
        let row = TicksRow::of(&Default::default(), 1, true, None);
        let mut csv = csv::Writer::from_writer(vec![]);
        csv.serialize(&row).unwrap();
        let text = String::from_utf8(csv.into_inner().unwrap()).unwrap();
        let mut header = text.lines().next().unwrap().split(',');
        for (name, _, _) in FieldList::of(&TickFigures::from(&row)).0 {
            assert!(header.any(|h| h == name), "{name}: not a later column of ticks.csv");
        }
    }

    #[test]
    fn cdr_aligns_each_field_to_its_size_after_the_header() {
        struct Mixed;
        impl Payload for Mixed {
            fn fields(&self, o: &mut impl Fields) {
                o.b("a", true, "");
                o.u("b", 2, "");
                o.s("c", "ab", "");
                o.f("d", 1.0, "");
            }
        }
        // behind bytes of the chunk already there: alignment counts from the message's header
        let mut buf = vec![9; 3];
        Mixed.fields(&mut Cdr::start(&mut buf));
        let mut want = vec![9, 9, 9, 0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0];
        want.extend_from_slice(&2u64.to_le_bytes());
        want.extend_from_slice(&[3, 0, 0, 0, b'a', b'b', 0, 0]);
        want.extend_from_slice(&1.0f64.to_le_bytes());
        // bool at 0; u64 at 8; string length at 16, bytes 20..23; f64 at 24
        assert_eq!(buf, want);
    }

    /// Every record of `bytes` through the crate's strictest reader: data-section, summary
    /// and chunk CRCs checked, each record parsed.
    fn validate(bytes: &[u8]) -> Vec<u8> {
        use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
        let opts = LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_emit_chunks(true);
        let mut r = LinearReader::new_with_options(opts);
        let (mut fed, mut ops) = (0, vec![]);
        while let Some(e) = r.next_event() {
            match e.unwrap() {
                LinearReadEvent::ReadRequest(n) => {
                    let n = n.min(bytes.len() - fed);
                    r.insert(n).copy_from_slice(&bytes[fed..fed + n]);
                    r.notify_read(n);
                    fed += n;
                }
                LinearReadEvent::Record { data, opcode } => {
                    mcap::parse_record(opcode, data).unwrap();
                    ops.push(opcode);
                }
            }
        }
        ops
    }

    #[test]
    fn the_file_passes_every_check_of_the_mcap_reader_and_its_indexes_find_each_message() {
        for enc in BOTH {
            let out = Shared::default();
            let mut r =
                McapRecorder::new(out.clone(), enc, 500_000, BTreeMap::from([("a".into(), "b".into())])).unwrap();
            let (samples, row) = one_of_each();
            // three chunks: two flushes, the end
            for k in 0..30u64 {
                r.write(&sensor_at(k), 5).unwrap();
                if k % 10 == 9 {
                    for s in &samples {
                        r.write(s, k).unwrap();
                    }
                    r.write_row(&row, k).unwrap();
                    r.flush().unwrap();
                }
            }
            r.finish().unwrap();
            let bytes = out.0.borrow().clone();
            let ops = validate(&bytes);
            assert_eq!(ops.iter().filter(|&&o| o == op::CHUNK).count(), 3, "{enc:?}");
            assert_eq!(ops.last(), Some(&op::FOOTER));
            let summary = mcap::Summary::read(&bytes).unwrap().expect("indexed");
            let stats = summary.stats.as_ref().unwrap();
            assert_eq!((stats.message_count, stats.chunk_count, stats.metadata_count), (30 + 3 * 8, 3, 1));
            assert_eq!(stats.channel_message_counts[&1], 30 + 3, "one_of_each has a sensor sample too");
            assert_eq!((stats.message_start_time, stats.message_end_time), (0, 29 * 500_000));
            assert_eq!(summary.channels.len(), CHANNELS.len());
            let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
            assert_eq!((meta.name.as_str(), meta.metadata["a"].as_str()), ("hil", "b"));
            let mut seen = 0;
            for chunk in &summary.chunk_indexes {
                for (channel, entries) in summary.read_message_indexes(&bytes, chunk).unwrap() {
                    for e in entries {
                        let m = summary.seek_message(&bytes, chunk, &e).unwrap();
                        assert_eq!((m.channel.id, m.log_time), (channel.id, e.log_time));
                        seen += 1;
                    }
                }
            }
            assert_eq!(seen, stats.message_count);
            // the streaming reader agrees, message for message
            assert_eq!(mcap::MessageStream::new(&bytes).unwrap().count() as u64, seen);
        }
    }
}
