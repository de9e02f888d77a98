//! `interfaces/README.md` is the protocol document for writers of foreign peers: its tables
//! are checked here against the code. Every UDP frame table (offset, type, unit, field) is
//! checked on a frame encoded with distinct values, the tables must tile each frame exactly,
//! the status and flag bits are the constants' values, and the `fault_detail` and end reason
//! lists are `FaultDetail::ALL` and `EndReason::ALL`, row for row.
use hil_interfaces::device::*;
use hil_interfaces::{EndReason, FaultDetail};

const README: &str = include_str!("../README.md");

/// The cells of the first table under the heading that starts with `heading` (the header
/// row and the separator left out; `\|` inside a cell is a literal `|`, back-ticks dropped).
fn table(heading: &str) -> Vec<Vec<String>> {
    let mut lines =
        README.lines().skip_while(|l| !(l.starts_with('#') && l.trim_start_matches('#').trim().starts_with(heading)));
    assert!(lines.next().is_some(), "README.md has no heading '{heading}'");
    let rows: Vec<Vec<String>> = lines
        .take_while(|l| !l.starts_with('#'))
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let inner = l.trim().trim_start_matches('|').trim_end_matches('|').replace("\\|", "\u{0}");
            inner.split('|').map(|c| c.replace('\u{0}', "|").replace('`', "").trim().to_string()).collect()
        })
        .collect();
    assert!(rows.len() > 2, "'{heading}': no table");
    rows.into_iter().skip(2).collect()
}

/// What a frame's field holds: its type, unit and the value it must have in the test frame.
#[derive(Debug, Clone, PartialEq)]
enum Value {
    Bytes(Vec<u8>),
    U16(u16),
    U32(u32),
    I32(i32),
    U64(u64),
    F64(f64),
}

impl Value {
    fn type_name(&self) -> String {
        match self {
            Value::Bytes(b) => format!("u8[{}]", b.len()),
            Value::U16(_) => "u16".into(),
            Value::U32(_) => "u32".into(),
            Value::I32(_) => "i32".into(),
            Value::U64(_) => "u64".into(),
            Value::F64(_) => "f64".into(),
        }
    }
    fn len(&self) -> usize {
        match self {
            Value::Bytes(b) => b.len(),
            Value::U16(_) => 2,
            Value::U32(_) | Value::I32(_) => 4,
            Value::U64(_) | Value::F64(_) => 8,
        }
    }
    /// The same kind of value read from `b` at `at`.
    fn read(&self, b: &[u8], at: usize) -> Value {
        let s = &b[at..at + self.len()];
        match self {
            Value::Bytes(_) => Value::Bytes(s.to_vec()),
            Value::U16(_) => Value::U16(u16::from_le_bytes(s.try_into().unwrap())),
            Value::U32(_) => Value::U32(u32::from_le_bytes(s.try_into().unwrap())),
            Value::I32(_) => Value::I32(i32::from_le_bytes(s.try_into().unwrap())),
            Value::U64(_) => Value::U64(u64::from_le_bytes(s.try_into().unwrap())),
            Value::F64(_) => Value::F64(f64::from_le_bytes(s.try_into().unwrap())),
        }
    }
}

/// Checks the README's table of a frame against `bytes`, the frame encoded from the values
/// of `fields` (field name, unit, value).
fn check_frame(heading: &str, kind: u16, size: usize, bytes: &[u8], fields: &[(&str, &str, Value)]) {
    let h = format!("(kind {kind}, {size} bytes)");
    let line = README.lines().find(|l| l.starts_with("### ") && l.trim_start_matches('#').trim().starts_with(heading));
    assert!(line.is_some_and(|l| l.ends_with(&h)), "the heading of '{heading}' must end with {h}: {line:?}");
    assert_eq!(bytes.len(), size, "{heading}: the encoded length");
    let rows = table(heading);
    let mut next = 0;
    let mut named = Vec::new();
    for row in &rows {
        let [offset, ty, unit, field, _meaning] = &row[..] else { panic!("{heading}: a row of 5 cells: {row:?}") };
        let offset: usize = offset.parse().unwrap_or_else(|_| panic!("{heading}: offset '{offset}'"));
        assert_eq!(offset, next, "{heading}: '{field}' at {offset}, the previous field ended at {next}");
        let (_, want_unit, value) = fields
            .iter()
            .find(|(n, _, v)| n == field && (*n != "reserved" || v.type_name() == *ty))
            .unwrap_or_else(|| panic!("{heading}: '{field}' ({ty}) is not a field of the frame"));
        assert_eq!(ty, &value.type_name(), "{heading}: the type of '{field}'");
        assert_eq!(unit, want_unit, "{heading}: the unit of '{field}'");
        assert_eq!(&value.read(bytes, offset), value, "{heading}: the bytes of '{field}' at offset {offset}");
        next = offset + value.len();
        named.push(field.as_str());
    }
    assert_eq!(next, size, "{heading}: the rows end at {next}, the frame has {size} bytes");
    assert_eq!(named.len(), fields.len(), "{heading}: every field has its row: {named:?}");
}

fn header(kind: u16, tick: u64) -> Vec<(&'static str, &'static str, Value)> {
    vec![
        ("magic", "–", Value::Bytes(MAGIC.to_vec())),
        ("version", "–", Value::U16(VERSION)),
        ("kind", "–", Value::U16(kind)),
        ("tick", "tick", Value::U64(tick)),
    ]
}

const TICK: u64 = 0x0102_0304_0506_0708;
const TRUTH: [f64; 4] = [0.0124, -0.021, 5.11e6, 4.89e6];

fn sensor_frame(channels: Channels) -> SensorFrame {
    SensorFrame {
        tick: TICK,
        status: device_status::VELOCITY_VALID | device_status::TRUTH_VALID | device_status::END_STOP_HIGH,
        device_time_ns: 0x1112_1314_1516_1718,
        channels,
        truth: TRUTH,
    }
}

fn truth_fields() -> Vec<(&'static str, &'static str, Value)> {
    vec![
        ("truth_position_m", "m", Value::F64(TRUTH[0])),
        ("truth_velocity_m_per_s", "m/s", Value::F64(TRUTH[1])),
        ("truth_p1_pa", "Pa", Value::F64(TRUTH[2])),
        ("truth_p2_pa", "Pa", Value::F64(TRUTH[3])),
    ]
}

#[test]
fn the_sensor_frame_tables_are_the_encoded_frames() {
    let mut buf = [0u8; MAX_FRAME_BYTES];
    let f = sensor_frame(Channels::Si { position_m: 0.0125, p1_pa: 5.5e6, p2_pa: 4.25e6, velocity_m_per_s: -0.0625 });
    let n = f.encode(&mut buf);
    let mut fields = header(kind::SENSOR_SI, TICK);
    fields.extend([
        ("status", "bits", Value::U32(f.status)),
        ("reserved", "–", Value::Bytes(vec![0; 4])),
        ("device_time_ns", "ns", Value::U64(f.device_time_ns)),
        ("position_m", "m", Value::F64(0.0125)),
        ("p1_pa", "Pa", Value::F64(5.5e6)),
        ("p2_pa", "Pa", Value::F64(4.25e6)),
        ("velocity_m_per_s", "m/s", Value::F64(-0.0625)),
    ]);
    fields.extend(truth_fields());
    check_frame("UDP frame: sensor, SI", kind::SENSOR_SI, SENSOR_FRAME_BYTES, &buf[..n], &fields);

    let f = sensor_frame(Channels::Counts { position: -25_000, p1: 13_107, p2: 65_535 });
    let n = f.encode(&mut buf);
    let mut fields = header(kind::SENSOR_COUNTS, TICK);
    fields.extend([
        ("status", "bits", Value::U32(f.status)),
        ("reserved", "–", Value::Bytes(vec![0; 4])),
        ("device_time_ns", "ns", Value::U64(f.device_time_ns)),
        ("position_count", "count", Value::I32(-25_000)),
        ("p1_count", "count", Value::I32(13_107)),
        ("p2_count", "count", Value::I32(65_535)),
        ("reserved", "–", Value::Bytes(vec![0; 20])),
    ]);
    fields.extend(truth_fields());
    check_frame("UDP frame: sensor, counts", kind::SENSOR_COUNTS, SENSOR_FRAME_BYTES, &buf[..n], &fields);
}

#[test]
fn the_command_and_trigger_tables_are_the_encoded_frames() {
    let mut buf = [0u8; MAX_FRAME_BYTES];
    let c = CommandFrame {
        tick: TICK,
        flags: command_flags::SAFE,
        dac_code: -32_700,
        valve_voltage_v: -1.25,
        bridge_time_ns: 0x2122_2324_2526_2728,
    };
    let n = c.encode(&mut buf);
    let mut fields = header(kind::COMMAND, TICK);
    fields.extend([
        ("flags", "bits", Value::U32(command_flags::SAFE)),
        ("dac_code", "count", Value::I32(-32_700)),
        ("valve_voltage_v", "V", Value::F64(-1.25)),
        ("bridge_time_ns", "ns", Value::U64(c.bridge_time_ns)),
    ]);
    check_frame("UDP frame: command", kind::COMMAND, COMMAND_FRAME_BYTES, &buf[..n], &fields);

    let n = encode_trigger(TICK, &mut buf);
    check_frame("UDP frame: trigger", kind::TRIGGER, TRIGGER_FRAME_BYTES, &buf[..n], &header(kind::TRIGGER, TICK));
    assert_eq!(MAX_FRAME_BYTES, SENSOR_FRAME_BYTES, "the largest frame");
}

/// A bit table (bit, value, name, meaning) is exactly `bits`.
fn check_bits(heading: &str, bits: &[(&str, u32)]) {
    let rows = table(heading);
    let got: Vec<(String, u32)> = rows
        .iter()
        .map(|r| {
            let bit: u32 = r[0].parse().unwrap_or_else(|_| panic!("{heading}: bit '{}'", r[0]));
            let value: u32 = r[1].parse().unwrap_or_else(|_| panic!("{heading}: value '{}'", r[1]));
            assert_eq!(value, 1 << bit, "{heading}: {} is bit {bit}", r[2]);
            (r[2].clone(), value)
        })
        .collect();
    let want: Vec<(String, u32)> = bits.iter().map(|(n, v)| (n.to_string(), *v)).collect();
    assert_eq!(got, want, "{heading}");
}

#[test]
fn the_status_and_flag_bits_are_the_constants() {
    use device_status::*;
    check_bits(
        "UDP sensor frame status bits",
        &[
            ("END_STOP_LOW", END_STOP_LOW),
            ("END_STOP_HIGH", END_STOP_HIGH),
            ("VELOCITY_VALID", VELOCITY_VALID),
            ("TRUTH_VALID", TRUTH_VALID),
            ("COMMAND_MISSED", COMMAND_MISSED),
            ("DEVICE_FAULT", DEVICE_FAULT),
        ],
    );
    check_bits("UDP command frame flags", &[("SAFE", command_flags::SAFE)]);
}

/// The rows a list must have, printed on a mismatch so the README can be brought up to date.
fn check_list(heading: &str, want: Vec<Vec<String>>) {
    let got = table(heading);
    if got != want {
        let row = |r: &Vec<String>| {
            let cells: Vec<String> = r
                .iter()
                .enumerate()
                .map(|(i, c)| if i == 1 { format!("`{c}`") } else { c.replace('|', "\\|") })
                .collect();
            format!("| {} |\n", cells.join(" | "))
        };
        let text: String = want.iter().map(row).collect();
        panic!("README.md '{heading}' is not the code's list; it should read:\n{text}");
    }
}

#[test]
fn the_fault_detail_list_is_every_fault_detail() {
    let want = FaultDetail::ALL
        .iter()
        .map(|d| {
            vec![(*d as u32).to_string(), format!("{d:?}"), d.end_reason().key().to_string(), d.describe().to_string()]
        })
        .collect();
    check_list("`fault_detail` values", want);
}

#[test]
fn the_end_reason_list_is_every_end_reason() {
    let want = EndReason::ALL
        .iter()
        .map(|r| vec![(*r as u32).to_string(), r.key().to_string(), r.describe().to_string()])
        .collect();
    check_list("End reasons", want);
}
