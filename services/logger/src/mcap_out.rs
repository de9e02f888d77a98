//! `run.mcap`: every sample of a run in the format Foxglove and PlotJuggler open.
//!
//! One channel per topic (`/hil/sensor`, `/hil/setpoint`, `/hil/command`,
//! `/hil/plant_state`, `/hil/telemetry`, `/hil/run_status`) plus `/hil/ticks`, what the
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
use mcap::records::MessageHeader;
use mcap::write::NoSeek;

use crate::error::RecordError;
use crate::join::Sample;
use crate::ticks_csv::TicksRow;

/// File name of the recording.
pub const RUN_MCAP: &str = "run.mcap";

/// The channels of `run.mcap`, in channel-id order (ids 1…).
pub const CHANNELS: [&str; 7] = [
    "/hil/sensor",
    "/hil/setpoint",
    "/hil/command",
    "/hil/plant_state",
    "/hil/telemetry",
    "/hil/run_status",
    "/hil/ticks",
];

pub use hil_scenario::McapEncoding;

/// The value of a message field.
#[derive(Debug, Clone, Copy)]
enum Val {
    U(u64),
    F(f64),
    B(bool),
    S(&'static str),
}

type Field = (&'static str, Val, &'static str);

// Booleans and strings come last in every payload: CDR aligns each number to its size, so
// a byte in between would cost seven bytes of padding.

fn sensor(x: &SensorSample) -> [Field; 9] {
    use Val::*;
    [
        ("tick", U(x.tick), "tick index k"),
        ("sample_time_ns", U(x.sample_time_ns), "time of validity k·T [ns of run time]"),
        ("position_m", F(x.position_m), "measured piston position x_p [m]"),
        ("p1_pa", F(x.p1_pa), "measured pressure of chamber 1 [Pa]"),
        ("p2_pa", F(x.p2_pa), "measured pressure of chamber 2 [Pa]"),
        ("velocity_m_per_s", F(x.velocity_m_per_s), "measured velocity [m/s], valid only with velocity_valid"),
        ("status", U(x.status as u64), "status bits (interfaces/README.md)"),
        ("published_mono_ns", U(x.published_mono_ns), "CLOCK_MONOTONIC publish time [ns]"),
        (
            "velocity_valid",
            B(x.status & hil_interfaces::sensor_status::VELOCITY_VALID != 0),
            "status bit 0: the velocity is measured",
        ),
    ]
}

fn setpoint(x: &Setpoint) -> [Field; 9] {
    use Val::*;
    [
        ("tick", U(x.tick), "tick index k"),
        ("sample_time_ns", U(x.sample_time_ns), "time of validity k·T [ns of run time]"),
        ("position_m", F(x.position_m), "desired position x_d [m]"),
        ("velocity_m_per_s", F(x.velocity_m_per_s), "desired velocity [m/s]"),
        ("acceleration_m_per_s2", F(x.acceleration_m_per_s2), "desired acceleration [m/s²]"),
        ("jerk_m_per_s3", F(x.jerk_m_per_s3), "desired jerk [m/s³]"),
        ("status", U(x.status as u64), "status bits"),
        ("published_mono_ns", U(x.published_mono_ns), "CLOCK_MONOTONIC publish time [ns]"),
        ("finished", B(x.status & hil_interfaces::setpoint_status::FINISHED != 0), "last setpoint of the profile"),
    ]
}

fn command(x: &Command) -> [Field; 8] {
    use Val::*;
    [
        ("tick", U(x.tick), "tick k of the sensor sample answered"),
        ("valve_voltage_v", F(x.valve_voltage_v), "servo-valve voltage u [V]"),
        ("status", U(x.status as u64), "status bits"),
        ("compute_us", F(x.compute_ns as f64 / 1000.0), "control law time [µs]"),
        ("compute_ns", U(x.compute_ns), "control law time [ns]"),
        ("sensor_received_mono_ns", U(x.sensor_received_mono_ns), "when the controller woke for sensor k [ns]"),
        ("published_mono_ns", U(x.published_mono_ns), "CLOCK_MONOTONIC publish time [ns]"),
        ("saturated", B(x.status & hil_interfaces::command_status::SATURATED != 0), "u was clipped to the valve range"),
    ]
}

fn plant_state(x: &PlantState) -> [Field; 9] {
    use Val::*;
    [
        ("tick", U(x.tick), "tick index k"),
        ("sample_time_ns", U(x.sample_time_ns), "k·T [ns of run time]"),
        ("position_m", F(x.position_m), "true piston position [m]"),
        ("velocity_m_per_s", F(x.velocity_m_per_s), "true piston velocity [m/s]"),
        ("p1_pa", F(x.p1_pa), "true P1 [Pa]"),
        ("p2_pa", F(x.p2_pa), "true P2 [Pa]"),
        ("applied_voltage_v", F(x.applied_voltage_v), "voltage acting over [t_k + τ_io, t_k+1) [V]"),
        ("status", U(x.status as u64), "status bits"),
        (
            "deadline_miss",
            B(x.status & hil_interfaces::plant_status::DEADLINE_MISS != 0),
            "command k missed t_k + τ_io",
        ),
    ]
}

fn telemetry(x: &Telemetry) -> [Field; 12] {
    use Val::*;
    let late = x.wake_mono_ns as i64 - x.deadline_mono_ns as i64;
    [
        ("tick", U(x.tick), "tick index k"),
        ("service_id", U(x.service as u64), "sender's wire id"),
        ("status", U(x.status as u64), "sender's status bits"),
        ("deadline_mono_ns", U(x.deadline_mono_ns), "plant in real time: t_k; else 0"),
        ("wake_mono_ns", U(x.wake_mono_ns), "when the service woke for this tick"),
        ("peer_mono_ns", U(x.peer_mono_ns), "plant: command k arrived (0: missed); controller: sensor k's stamp"),
        ("done_mono_ns", U(x.done_mono_ns), "when the service finished the tick"),
        ("compute_us", F(x.compute_ns as f64 / 1000.0), "pure computation time [µs]"),
        ("compute_ns", U(x.compute_ns), "pure computation time [ns]"),
        ("misses_total", U(x.misses_total), "plant: misses so far; controller: ticks skipped so far"),
        (
            "wake_lateness_us",
            F(if x.deadline_mono_ns != 0 { late as f64 / 1000.0 } else { f64::NAN }),
            "wake-up after the deadline [µs]; NaN (CDR) or null (JSON) without one",
        ),
        ("service", S(ServiceId::from_wire(x.service).map_or("unknown", ServiceId::name)), "sender"),
    ]
}

fn run_status(x: &RunStatus) -> [Field; 9] {
    use Val::*;
    let phase = match x.phase() {
        Some(RunPhase::Running) => "running",
        Some(RunPhase::Finished) => "finished",
        None => "unknown",
    };
    [
        ("phase_id", U(x.phase as u64), "wire value"),
        ("reason_id", U(x.reason as u64), "wire value"),
        ("t0_mono_ns", U(x.t0_mono_ns), "CLOCK_MONOTONIC time of tick 0"),
        ("period_ns", U(x.period_ns), "T"),
        ("ticks", U(x.ticks), "running: ticks planned; finished: ticks run"),
        ("deadline_misses", U(x.deadline_misses), "misses so far"),
        ("valve_voltage_v", F(x.valve_voltage_v), "voltage the plant holds from now on"),
        ("phase", S(phase), "running or finished"),
        ("reason", S(EndReason::from_wire(x.reason).map_or("unknown", EndReason::key)), "why the run ended"),
    ]
}

/// `/hil/ticks`: what the logger derives from the join of a tick — the tracking error, the
/// lateness and the loop latency with its stages. The raw values of `ticks.csv`'s row are
/// on their own channels already (and repeating them would cost every tick's recording a
/// fifth more), so they are not repeated here. Small and `Copy`, so a row reaches a
/// recording thread without an allocation.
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

fn ticks_row(r: &TickFigures) -> [Field; 8] {
    use Val::*;
    let o = |v: Option<f64>| F(v.unwrap_or(f64::NAN));
    [
        ("tick", U(r.tick), "tick index k"),
        ("z1_m", o(r.z1_m), "tracking error z1 = x − x_d [m], measured position"),
        ("wake_lateness_us", o(r.wake_lateness_us), "plant woke after t_k [µs], real time only"),
        ("loop_latency_us", o(r.loop_latency_us), "sensor k published → command k received [µs]"),
        ("period_error_us", o(r.period_error_us), "plant wake-to-wake period − T [µs], real time only"),
        (
            "stage_sensor_to_controller_us",
            o(r.stage_sensor_to_controller_us),
            "sensor k published → controller woke [µs]",
        ),
        ("stage_controller_us", o(r.stage_controller_us), "controller woke → command k published [µs]"),
        ("stage_command_to_plant_us", o(r.stage_command_to_plant_us), "command k published → plant received it [µs]"),
    ]
}

/// Plain CDR, little endian: the 4-byte encapsulation header (CDR_LE), then each field
/// aligned to its own size counted from the end of the header, as ROS 2 writes a message
/// (booleans one byte; strings a `uint32` length with the NUL, the bytes, the NUL).
fn write_cdr(buf: &mut Vec<u8>, fields: &[Field]) {
    fn put<const N: usize>(buf: &mut Vec<u8>, bytes: [u8; N]) {
        let pad = (N - (buf.len() - 4) % N) % N;
        buf.extend_from_slice(&[0; 8][..pad]);
        buf.extend_from_slice(&bytes);
    }
    buf.clear();
    buf.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
    for (_, v, _) in fields {
        match *v {
            Val::U(u) => put(buf, u.to_le_bytes()),
            Val::F(f) => put(buf, f.to_le_bytes()),
            Val::B(b) => buf.push(b as u8),
            Val::S(s) => {
                put(buf, (s.len() as u32 + 1).to_le_bytes());
                buf.extend_from_slice(s.as_bytes());
                buf.push(0);
            }
        }
    }
}

/// The `ros2msg` definition of a payload: one field a line, its description as a comment.
fn msg_schema(description: &str, fields: &[Field]) -> String {
    let mut text = format!("# {description}\n");
    for (name, v, desc) in fields {
        let ty = match v {
            Val::U(_) => "uint64",
            Val::F(_) => "float64",
            Val::B(_) => "bool",
            Val::S(_) => "string",
        };
        text += &format!("{ty} {name} # {desc}\n");
    }
    text
}

fn write_json(buf: &mut Vec<u8>, fields: &[Field]) {
    buf.clear();
    buf.push(b'{');
    for (i, (name, v, _)) in fields.iter().enumerate() {
        if i > 0 {
            buf.push(b',');
        }
        buf.push(b'"');
        buf.extend_from_slice(name.as_bytes());
        buf.extend_from_slice(b"\":");
        match *v {
            Val::U(u) => {
                let _ = write!(buf, "{u}");
            }
            // serde_json writes the shortest text that reads back to the same bits; NaN → null
            Val::F(f) => {
                let _ = serde_json::to_writer(&mut *buf, &f);
            }
            Val::B(b) => buf.extend_from_slice(if b { b"true" } else { b"false" }),
            Val::S(s) => {
                let _ = serde_json::to_writer(&mut *buf, s);
            }
        }
    }
    buf.push(b'}');
}

fn json_schema(title: &str, description: &str, fields: &[Field]) -> String {
    let props: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|(name, v, desc)| {
            let ty = match v {
                Val::U(_) => serde_json::json!("integer"),
                Val::F(_) => serde_json::json!(["number", "null"]),
                Val::B(_) => serde_json::json!("boolean"),
                Val::S(_) => serde_json::json!("string"),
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

/// Streams the samples of a run into an MCAP file.
pub struct McapRecorder<W: Write> {
    writer: mcap::Writer<NoSeek<W>>,
    encoding: McapEncoding,
    period_ns: u64,
    sequence: [u32; CHANNELS.len()],
    buf: Vec<u8>,
    messages: u64,
}

impl McapRecorder<BufWriter<File>> {
    /// Creates `run.mcap` in `dir`.
    pub fn create(
        dir: &Path,
        encoding: McapEncoding,
        period_ns: u64,
        metadata: BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        let path = dir.join(RUN_MCAP);
        let file = File::create(&path).map_err(|source| RecordError::Create { path, source })?;
        Self::new(BufWriter::with_capacity(1 << 16, file), encoding, period_ns, metadata)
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
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("hil-logger ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            // zstd's fastest level; level 1, the negative levels and lz4 cost the same CPU per
            // tick here (the per-write overhead of streaming compression dominates), and
            // level 1 makes the smallest file
            .compression_level(1)
            // in this thread: zstd's worker threads cost more in hand-offs and cross-CPU
            // wake-ups than they save (`hil bench`'s logger stage: 7.0 against 5.8 µs/tick)
            .compression_threads(0)
            // a chunk is finished at every flush; this only bounds one in memory
            .chunk_size(Some(8 << 20))
            // chunks are buffered and written whole, never patched in place afterwards
            .disable_seeking(true)
            .create(NoSeek::new(w))?;
        let none = BTreeMap::new();
        // (name, description, fields of a zero sample): the schema follows from the fields
        let row = TicksRow::of(&Default::default(), 1, true, None);
        let payloads: [(&str, &str, &[Field]); CHANNELS.len()] = [
            (
                "SensorSample",
                "Sample of the sensors at t_k (plant → controller, trajectory, logger)",
                &sensor(&SensorSample::bare(0, 0)),
            ),
            ("Setpoint", "Desired motion at t_k (trajectory → controller, logger)", &setpoint(&zero_setpoint())),
            ("Command", "Valve command answering sensor k (controller → plant, logger)", &command(&zero_command())),
            ("PlantState", "The emulated plant's true state at t_k (plant → logger)", &plant_state(&zero_state())),
            ("Telemetry", "Per-tick timing of one service (every service → logger)", &telemetry(&zero_telemetry())),
            ("RunStatus", "Run lifecycle (plant → everyone)", &run_status(&zero_status())),
            (
                "TicksRow",
                "What the logger derives from one joined tick (a subset of ticks.csv)",
                &ticks_row(&TickFigures::from(&row)),
            ),
        ];
        let (message_encoding, schema_encoding) = encoding.names();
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
            let schema_id = writer.add_schema(&name, schema_encoding, data.as_bytes())?;
            let id = writer.add_channel(schema_id, CHANNELS[i], message_encoding, &none)?;
            debug_assert_eq!(id as usize, i + 1, "channel ids are 1… in CHANNELS order");
        }
        writer.write_metadata(&mcap::records::Metadata { name: "hil".into(), metadata })?;
        Ok(Self {
            writer,
            encoding,
            period_ns,
            sequence: [0; CHANNELS.len()],
            buf: Vec::with_capacity(1024),
            messages: 0,
        })
    }

    fn encode(&mut self, fields: &[Field]) {
        match self.encoding {
            McapEncoding::Cdr => write_cdr(&mut self.buf, fields),
            McapEncoding::Json => write_json(&mut self.buf, fields),
        }
    }

    fn put(&mut self, channel: usize, log_time: u64, publish_time: u64) -> Result<(), RecordError> {
        self.sequence[channel] += 1;
        let header =
            MessageHeader { channel_id: channel as u16 + 1, sequence: self.sequence[channel], log_time, publish_time };
        self.writer.write_to_known_channel(&header, &self.buf)?;
        self.messages += 1;
        Ok(())
    }

    /// Records one received sample; `now_mono_ns` is the publish time of payloads that carry
    /// no stamp of their own. Service infos are not recorded (they are in `summary.json`).
    pub fn write(&mut self, sample: &Sample, now_mono_ns: u64) -> Result<(), RecordError> {
        let period_ns = self.period_ns;
        let kt = move |tick: u64| tick.saturating_mul(period_ns);
        let (channel, log_time, publish_time) = match sample {
            Sample::Sensor(x) => {
                self.encode(&sensor(x));
                (0, kt(x.tick), x.published_mono_ns)
            }
            Sample::Setpoint(x) => {
                self.encode(&setpoint(x));
                (1, kt(x.tick), x.published_mono_ns)
            }
            Sample::Command(x) => {
                self.encode(&command(x));
                (2, kt(x.tick), x.published_mono_ns)
            }
            Sample::State(x) => {
                self.encode(&plant_state(x));
                (3, kt(x.tick), now_mono_ns)
            }
            Sample::Telemetry(x) => {
                self.encode(&telemetry(x));
                (4, kt(x.tick), x.done_mono_ns)
            }
            Sample::Status(x) => {
                self.encode(&run_status(x));
                let at = if x.phase() == Some(RunPhase::Finished) { kt(x.ticks) } else { 0 };
                (5, at, now_mono_ns)
            }
            Sample::Info(_) | Sample::PlantSilent { .. } => return Ok(()),
        };
        self.put(channel, log_time, publish_time)
    }

    /// Records one row of `ticks.csv` on `/hil/ticks`.
    pub fn write_row(&mut self, row: &TicksRow, now_mono_ns: u64) -> Result<(), RecordError> {
        self.write_figures(&TickFigures::from(row), now_mono_ns)
    }

    /// Records the `/hil/ticks` figures of one row.
    pub fn write_figures(&mut self, f: &TickFigures, now_mono_ns: u64) -> Result<(), RecordError> {
        self.encode(&ticks_row(f));
        self.put(6, f.tick.saturating_mul(self.period_ns), now_mono_ns)
    }

    /// Messages recorded so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Finishes the current chunk and pushes it to the file.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        Ok(self.writer.flush()?)
    }

    /// Writes the index and the footer and returns the destination.
    pub fn finish(mut self) -> Result<W, RecordError> {
        self.writer.finish()?;
        let mut w = self.writer.into_inner().into_inner();
        w.flush()?;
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
        reserved: 0,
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
    }

    #[test]
    fn the_ticks_channel_has_columns_of_ticks_csv_in_their_order() {
        let row = TicksRow::of(&Default::default(), 1, true, None);
        let mut csv = csv::Writer::from_writer(vec![]);
        csv.serialize(&row).unwrap();
        let text = String::from_utf8(csv.into_inner().unwrap()).unwrap();
        let mut header = text.lines().next().unwrap().split(',');
        for (name, _, _) in ticks_row(&TickFigures::from(&row)) {
            assert!(header.any(|h| h == name), "{name}: not a later column of ticks.csv");
        }
    }

    #[test]
    fn cdr_aligns_each_field_to_its_size_after_the_header() {
        let mut buf = vec![];
        write_cdr(
            &mut buf,
            &[("a", Val::B(true), ""), ("b", Val::U(2), ""), ("c", Val::S("ab"), ""), ("d", Val::F(1.0), "")],
        );
        let mut want = vec![0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0];
        want.extend_from_slice(&2u64.to_le_bytes());
        want.extend_from_slice(&[3, 0, 0, 0, b'a', b'b', 0, 0]);
        want.extend_from_slice(&1.0f64.to_le_bytes());
        // bool at 0; u64 at 8; string length at 16, bytes 20..23; f64 at 24
        assert_eq!(buf, want);
    }
}
