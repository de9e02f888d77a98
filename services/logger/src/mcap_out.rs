//! `run.mcap`: every sample of a run in the format Foxglove and PlotJuggler open.
//!
//! One channel per topic (`/hil/sensor`, `/hil/setpoint`, `/hil/command`,
//! `/hil/plant_state`, `/hil/telemetry`, `/hil/run_status`) plus `/hil/ticks`, the rows of
//! `ticks.csv` (tracking error, lateness and latency ready to plot). Messages are JSON, each
//! channel has a JSON schema. Log time is the sample's time of validity k·T on a run-time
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

/// A JSON value of a message field.
#[derive(Debug, Clone, Copy)]
enum Val {
    U(u64),
    F(f64),
    B(bool),
    S(&'static str),
}

type Field = (&'static str, Val, &'static str);

fn sensor(x: &SensorSample) -> [Field; 9] {
    use Val::*;
    [
        ("tick", U(x.tick), "tick index k"),
        ("sample_time_ns", U(x.sample_time_ns), "time of validity k·T [ns of run time]"),
        ("position_m", F(x.position_m), "measured piston position x_p [m]"),
        ("p1_pa", F(x.p1_pa), "measured pressure of chamber 1 [Pa]"),
        ("p2_pa", F(x.p2_pa), "measured pressure of chamber 2 [Pa]"),
        ("velocity_m_per_s", F(x.velocity_m_per_s), "measured velocity [m/s], valid only with velocity_valid"),
        (
            "velocity_valid",
            B(x.status & hil_interfaces::sensor_status::VELOCITY_VALID != 0),
            "status bit 0: the velocity is measured",
        ),
        ("status", U(x.status as u64), "status bits (interfaces/README.md)"),
        ("published_mono_ns", U(x.published_mono_ns), "CLOCK_MONOTONIC publish time [ns]"),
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
        ("finished", B(x.status & hil_interfaces::setpoint_status::FINISHED != 0), "last setpoint of the profile"),
        ("status", U(x.status as u64), "status bits"),
        ("published_mono_ns", U(x.published_mono_ns), "CLOCK_MONOTONIC publish time [ns]"),
    ]
}

fn command(x: &Command) -> [Field; 8] {
    use Val::*;
    [
        ("tick", U(x.tick), "tick k of the sensor sample answered"),
        ("valve_voltage_v", F(x.valve_voltage_v), "servo-valve voltage u [V]"),
        ("saturated", B(x.status & hil_interfaces::command_status::SATURATED != 0), "u was clipped to the valve range"),
        ("status", U(x.status as u64), "status bits"),
        ("compute_us", F(x.compute_ns as f64 / 1000.0), "control law time [µs]"),
        ("compute_ns", U(x.compute_ns), "control law time [ns]"),
        ("sensor_received_mono_ns", U(x.sensor_received_mono_ns), "when the controller woke for sensor k [ns]"),
        ("published_mono_ns", U(x.published_mono_ns), "CLOCK_MONOTONIC publish time [ns]"),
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
        (
            "deadline_miss",
            B(x.status & hil_interfaces::plant_status::DEADLINE_MISS != 0),
            "command k missed t_k + τ_io",
        ),
        ("status", U(x.status as u64), "status bits"),
    ]
}

fn telemetry(x: &Telemetry) -> [Field; 12] {
    use Val::*;
    let late = x.wake_mono_ns as i64 - x.deadline_mono_ns as i64;
    [
        ("tick", U(x.tick), "tick index k"),
        ("service", S(ServiceId::from_wire(x.service).map_or("unknown", ServiceId::name)), "sender"),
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
            "wake-up after the deadline [µs], null without one",
        ),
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
        ("phase", S(phase), "running or finished"),
        ("phase_id", U(x.phase as u64), "wire value"),
        ("reason", S(EndReason::from_wire(x.reason).map_or("unknown", EndReason::key)), "why the run ended"),
        ("reason_id", U(x.reason as u64), "wire value"),
        ("t0_mono_ns", U(x.t0_mono_ns), "CLOCK_MONOTONIC time of tick 0"),
        ("period_ns", U(x.period_ns), "T"),
        ("ticks", U(x.ticks), "running: ticks planned; finished: ticks run"),
        ("deadline_misses", U(x.deadline_misses), "misses so far"),
        ("valve_voltage_v", F(x.valve_voltage_v), "voltage the plant holds from now on"),
    ]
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

fn schema(title: &str, description: &str, fields: &[Field]) -> String {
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

fn ticks_schema() -> String {
    let row = serde_json::to_value(TicksRow::of(&Default::default(), 1, true, None)).expect("a row serialises");
    let props: serde_json::Map<String, serde_json::Value> = row
        .as_object()
        .expect("a row is an object")
        .keys()
        .map(|k| {
            let ty = match k.as_str() {
                "tick" | "deadline_miss" => serde_json::json!("integer"),
                "sensor_status" | "command_status" | "plant_status" => serde_json::json!(["integer", "null"]),
                _ => serde_json::json!(["number", "null"]),
            };
            (k.clone(), serde_json::json!({ "type": ty, "description": "column of ticks.csv (README)" }))
        })
        .collect();
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "hil::TicksRow",
        "description": "One joined tick, the row of ticks.csv",
        "type": "object",
        "properties": props,
    })
    .to_string()
}

/// Streams the samples of a run into an MCAP file.
pub struct McapRecorder<W: Write> {
    writer: mcap::Writer<NoSeek<W>>,
    period_ns: u64,
    sequence: [u32; CHANNELS.len()],
    buf: Vec<u8>,
    messages: u64,
}

impl McapRecorder<BufWriter<File>> {
    /// Creates `run.mcap` in `dir`.
    pub fn create(dir: &Path, period_ns: u64, metadata: BTreeMap<String, String>) -> Result<Self, RecordError> {
        let path = dir.join(RUN_MCAP);
        let file = File::create(&path).map_err(|source| RecordError::Create { path, source })?;
        Self::new(BufWriter::with_capacity(1 << 16, file), period_ns, metadata)
    }
}

impl<W: Write> McapRecorder<W> {
    /// A recording into `w` of a run of period `period_ns`; `metadata` (scenario name, mode…)
    /// goes into a `hil` metadata record.
    pub fn new(w: W, period_ns: u64, metadata: BTreeMap<String, String>) -> Result<Self, RecordError> {
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("hil-logger ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            // zstd's fastest level: compression was 40 % of the logger's CPU at the default
            .compression_level(1)
            // a chunk is finished at every flush; this only bounds one in memory
            .chunk_size(Some(8 << 20))
            // chunks are buffered and written whole, never patched in place afterwards
            .disable_seeking(true)
            .create(NoSeek::new(w))?;
        let none = BTreeMap::new();
        let schemas: [(&str, &str, String); CHANNELS.len()] = [
            (
                "hil::SensorSample",
                "plant → controller, trajectory, logger",
                schema("hil::SensorSample", "Sample of the sensors at t_k", &sensor(&SensorSample::bare(0, 0))),
            ),
            (
                "hil::Setpoint",
                "trajectory → controller, logger",
                schema("hil::Setpoint", "Desired motion at t_k", &setpoint(&zero_setpoint())),
            ),
            (
                "hil::Command",
                "controller → plant, logger",
                schema("hil::Command", "Valve command answering sensor k", &command(&zero_command())),
            ),
            (
                "hil::PlantState",
                "plant → logger",
                schema("hil::PlantState", "The emulated plant's true state at t_k", &plant_state(&zero_state())),
            ),
            (
                "hil::Telemetry",
                "every service → logger",
                schema("hil::Telemetry", "Per-tick timing of one service", &telemetry(&zero_telemetry())),
            ),
            (
                "hil::RunStatus",
                "plant → everyone",
                schema("hil::RunStatus", "Run lifecycle", &run_status(&zero_status())),
            ),
            ("hil::TicksRow", "logger", ticks_schema()),
        ];
        for (i, (name, _, data)) in schemas.iter().enumerate() {
            let schema_id = writer.add_schema(name, "jsonschema", data.as_bytes())?;
            let id = writer.add_channel(schema_id, CHANNELS[i], "json", &none)?;
            debug_assert_eq!(id as usize, i + 1, "channel ids are 1… in CHANNELS order");
        }
        writer.write_metadata(&mcap::records::Metadata { name: "hil".into(), metadata })?;
        Ok(Self { writer, period_ns, sequence: [0; CHANNELS.len()], buf: Vec::with_capacity(1024), messages: 0 })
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
        let kt = |tick: u64| tick.saturating_mul(self.period_ns);
        let (channel, log_time, publish_time) = match sample {
            Sample::Sensor(x) => {
                write_json(&mut self.buf, &sensor(x));
                (0, kt(x.tick), x.published_mono_ns)
            }
            Sample::Setpoint(x) => {
                write_json(&mut self.buf, &setpoint(x));
                (1, kt(x.tick), x.published_mono_ns)
            }
            Sample::Command(x) => {
                write_json(&mut self.buf, &command(x));
                (2, kt(x.tick), x.published_mono_ns)
            }
            Sample::State(x) => {
                write_json(&mut self.buf, &plant_state(x));
                (3, kt(x.tick), now_mono_ns)
            }
            Sample::Telemetry(x) => {
                write_json(&mut self.buf, &telemetry(x));
                (4, kt(x.tick), x.done_mono_ns)
            }
            Sample::Status(x) => {
                write_json(&mut self.buf, &run_status(x));
                let at = if x.phase() == Some(RunPhase::Finished) { kt(x.ticks) } else { 0 };
                (5, at, now_mono_ns)
            }
            Sample::Info(_) | Sample::PlantSilent { .. } => return Ok(()),
        };
        self.put(channel, log_time, publish_time)
    }

    /// Records one row of `ticks.csv` on `/hil/ticks`.
    pub fn write_row(&mut self, row: &TicksRow, now_mono_ns: u64) -> Result<(), RecordError> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, row).map_err(|e| RecordError::Flush(e.into()))?;
        self.put(6, row.tick.saturating_mul(self.period_ns), now_mono_ns)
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

    fn sensor_at(k: u64) -> Sample {
        Sample::Sensor(SensorSample { position_m: 1e-3 * k as f64 + 0.1, ..SensorSample::bare(k, 10_000 + k) })
    }

    fn messages(bytes: &[u8]) -> Vec<(String, u64, u64, serde_json::Value)> {
        let opts = mcap::read::Options::IgnoreEndMagic.into();
        mcap::MessageStream::new_with_options(bytes, opts)
            .unwrap()
            .map_while(|m| m.ok())
            .map(|m| {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                (m.channel.topic.clone(), m.log_time, m.publish_time, v)
            })
            .collect()
    }

    #[test]
    fn samples_read_back_with_run_time_log_times_and_a_killed_file_keeps_its_flushed_chunks() {
        let out = Shared::default();
        let mut r = McapRecorder::new(out.clone(), 500_000, BTreeMap::new()).unwrap();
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
        assert_eq!(m.len(), 4, "every flushed message of a file without its end");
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

    #[test]
    fn every_message_has_exactly_its_schemas_fields() {
        let out = Shared::default();
        let mut r = McapRecorder::new(out.clone(), 500_000, BTreeMap::new()).unwrap();
        let samples = [
            sensor_at(0),
            Sample::Setpoint(zero_setpoint()),
            Sample::Command(zero_command()),
            Sample::State(zero_state()),
            Sample::Telemetry(zero_telemetry()),
            Sample::Status(zero_status()),
        ];
        for s in &samples {
            r.write(s, 1).unwrap();
        }
        r.write_row(&TicksRow::of(&Default::default(), 500_000, false, None), 1).unwrap();
        r.finish().unwrap();
        let bytes = out.0.borrow().clone();
        let mut seen = 0;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().unwrap();
            let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let mut a: Vec<&String> = s["properties"].as_object().unwrap().keys().collect();
            let mut b: Vec<&String> = v.as_object().unwrap().keys().collect();
            a.sort();
            b.sort();
            assert_eq!(a, b, "{}", m.channel.topic);
            assert_eq!((m.channel.message_encoding.as_str(), schema.encoding.as_str()), ("json", "jsonschema"));
            seen += 1;
        }
        assert_eq!(seen, CHANNELS.len());
    }
}
