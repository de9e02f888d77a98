//! The record of a run on disk: `run.mcap` read back by independent readers, the flush
//! bound when the logger is killed, and `hil summarize` of the partial record.
mod common;

use std::collections::HashMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::*;

/// Real-time runs of this file one at a time (two cores).
static SERIAL: Mutex<()> = Mutex::new(());

/// Every message of `run.mcap` (a file without its end is read up to its last whole chunk),
/// decoded along its schema whatever the encoding.
fn mcap_messages(path: &Path) -> Vec<(String, u64, u64, serde_json::Value)> {
    let bytes = std::fs::read(path).unwrap();
    let opts = mcap::read::Options::IgnoreEndMagic.into();
    mcap::MessageStream::new_with_options(&bytes, opts)
        .unwrap()
        .map_while(|m| m.ok())
        .map(|m| {
            let schema = &m.channel.schema.as_ref().unwrap().data;
            let v = hil_logger::read_message(&m.channel.message_encoding, schema, &m.data).unwrap();
            (m.channel.topic.clone(), m.log_time, m.publish_time, v)
        })
        .collect()
}

fn by_tick<'a>(
    msgs: &'a [(String, u64, u64, serde_json::Value)],
    topic: &str,
    filter: impl Fn(&serde_json::Value) -> bool,
) -> HashMap<u64, &'a serde_json::Value> {
    msgs.iter().filter(|m| m.0 == topic && filter(&m.3)).map(|m| (m.3["tick"].as_u64().unwrap(), &m.3)).collect()
}

/// Where the mcap Python package is: `HIL_MCAP_PYTHON` (set by .ci/run), else none.
fn python_with_mcap() -> Option<String> {
    let py = std::env::var("HIL_MCAP_PYTHON").ok().filter(|p| !p.is_empty());
    let ci = std::env::var("CI").is_ok_and(|v| v == "true");
    match py {
        Some(p) => Some(p),
        None if ci => panic!("CI=true but HIL_MCAP_PYTHON (the venv with the mcap package, see .ci/run) is not set"),
        None => {
            eprintln!("SKIPPED the Python cross-check of run.mcap: HIL_MCAP_PYTHON is not set (.ci/run sets it)");
            None
        }
    }
}

/// The independent reader: the `mcap` package, and `mcap-ros2-support`'s CDR decoder for
/// the `ros2msg` schemas. argv: run folder, period in ns, the encoding expected.
const PY_CHECK: &str = r#"
import csv, json, math, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
d, period, encoding = sys.argv[1], int(sys.argv[2]), sys.argv[3]
rows = list(csv.DictReader(open(d + "/ticks.csv")))
ros2 = DecoderFactory()
decoders = {}
def decode(schema, channel, message):
    if encoding == "json":
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema", channel.topic
        m = json.loads(message.data)
        assert set(m) == set(json.loads(schema.data)["properties"]), channel.topic
        return m
    assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg", channel.topic
    if schema.id not in decoders:
        decoders[schema.id] = ros2.decoder_for(channel.message_encoding, schema)
    m = decoders[schema.id](message.data)
    # NaN stands for no value in CDR, as null does in JSON
    return {k: None if isinstance(getattr(m, k), float) and math.isnan(getattr(m, k)) else getattr(m, k)
            for k in m.__slots__}
seen = {}
statuses = []
with open(d + "/run.mcap", "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        m = decode(schema, channel, message)
        if channel.topic == "/hil/run_status":
            statuses.append((m["phase"], m["reason"]))
        if channel.topic == "/hil/telemetry" and m["service"] != "plant":
            continue
        if "tick" in m:
            assert message.log_time == m["tick"] * period, (channel.topic, message.log_time, m["tick"])
            seen.setdefault(channel.topic, {})[m["tick"]] = m
cols = {"/hil/sensor": [("position_m", "x_meas_m"), ("p1_pa", "p1_pa"), ("p2_pa", "p2_pa")],
        "/hil/setpoint": [("position_m", "x_d_m"), ("velocity_m_per_s", "v_d_m_per_s")],
        "/hil/command": [("valve_voltage_v", "u_v")],
        "/hil/plant_state": [("position_m", "x_m"), ("applied_voltage_v", "u_applied_v"), ("p1_pa", "p1_true_pa")],
        "/hil/ticks": [("z1_m", "z1_m"), ("loop_latency_us", "loop_latency_us"), ("stage_controller_us", "stage_controller_us")],
        "/hil/telemetry": []}
for topic, pairs in cols.items():
    got = seen.get(topic, {})
    for r in rows:
        k = int(r["tick"])
        assert k in got, (topic, k)
        for a, b in pairs:
            v = got[k][a]
            assert (v is None and r[b] == "") or v == float(r[b]), (topic, k, a, v, r[b])
        # the flags come last in a payload: a misaligned field before them would show here
        if topic == "/hil/sensor":
            assert got[k]["velocity_valid"] == bool(int(r["sensor_status"]) & 1), (k, got[k], r["sensor_status"])
        if topic == "/hil/plant_state":
            assert got[k]["deadline_miss"] == (r["deadline_miss"] == "1"), (k, got[k])
assert statuses == [("running", "none"), ("finished", "completed")], statuses
print("checked", len(rows), "ticks of", len(cols), "topics in", encoding)
"#;

#[test]
fn run_mcap_holds_every_tick_of_every_topic_as_ticks_csv_has_it() {
    // the default encoding (CDR), then JSON
    for (encoding, set) in [("cdr", None), ("json", Some("logger.mcap_encoding=json"))] {
        let out = out_dir(&format!("mcap-{encoding}"));
        let mut args = vec!["--mode", "lockstep", "--duration", "1", "--set", "sensor.ideal=false"];
        args.extend(set.iter().flat_map(|s| ["--set", *s]));
        let o = hil_run(&out, &args);
        assert!(o.status.success(), "{}", stderr(&o));
        // not a terminal: no progress line
        assert!(!stderr(&o).contains("\x1b[2K"), "{}", stderr(&o));
        check_recording(&out, encoding);
    }

    // the flush interval and the encoding are validated like every key
    let o = hil_run(&out_dir("flush0"), &["--set", "logger.flush_ms=0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("logger.flush_ms"), "{}", stderr(&o));
    let o = hil_run(&out_dir("xml"), &["--set", "logger.mcap_encoding=xml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("mcap_encoding") && stderr(&o).contains("cdr"), "{}", stderr(&o));

    // and off when asked
    let out2 = out_dir("nomcap");
    let o = hil_run(&out2, &["--mode", "lockstep", "--duration", "0.2", "--set", "logger.mcap=false"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!out2.join("run.mcap").exists() && out2.join("ticks.csv").exists());
}

/// Pid of the `service` process of `domain` (the launcher starts it as `hil SERVICE --domain D`).
fn service_pid(service: &str, domain: &str) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else { continue };
        let args: Vec<String> = cmd.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).to_string()).collect();
        if args.get(1).is_some_and(|a| a == service) && args.windows(2).any(|w| w[0] == "--domain" && w[1] == domain) {
            return Some(pid);
        }
    }
    None
}

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[test]
fn a_killed_logger_loses_at_most_one_flush_interval_and_the_record_is_summarised() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = out_dir("kill");
    let domain = unique_domain("kill");
    let child = Command::new(HIL)
        .args(["run", "--domain", &domain, "--duration", "5", "--set", "timing.max_consecutive_misses=100000"])
        .args(rt_priority())
        .args(["--set", "logger.flush_ms=100", "--out"])
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // tick 0's RunStatus is in the first flushed chunk of run.mcap: t0 on the host's clock
    let t = Instant::now();
    let t0 = loop {
        assert!(t.elapsed() < Duration::from_secs(20), "the run did not start");
        std::thread::sleep(Duration::from_millis(50));
        if !out.join("run.mcap").exists() {
            continue;
        }
        let m = mcap_messages(&out.join("run.mcap"));
        if let Some(s) = m.iter().find(|m| m.0 == "/hil/run_status" && m.3["phase"] == "running") {
            break s.3["t0_mono_ns"].as_u64().unwrap();
        }
    };
    let pid = service_pid("logger", &domain).expect("the logger process");
    // kill it 1.5 s into the run
    let kill_at = t0 + 1_500_000_000;
    while monotonic_ns() < kill_at {
        std::thread::sleep(Duration::from_millis(1));
    }
    // SAFETY: kill(2) on a process of this test's run.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let killed_ns = monotonic_ns();
    let tick_at_kill = (killed_ns - t0) / 500_000;
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(3), "the run failed (its logger died): {}", stderr(&o));
    assert!(stderr(&o).contains("rebuilt it from ticks.csv"), "{}", stderr(&o));

    let rows = ticks(&out);
    let kept = rows.len() as u64;
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r["tick"], i.to_string(), "rows are every tick from 0");
    }
    let flush_ticks = 100_000_000 / 500_000;
    let lost = tick_at_kill.saturating_sub(kept);
    eprintln!(
        "killed at tick {tick_at_kill}, ticks.csv keeps {kept}: {lost} ticks lost (flush interval {flush_ticks} ticks)"
    );
    assert!(kept + flush_ticks + 10 >= tick_at_kill, "kept {kept} rows of {tick_at_kill}");
    assert!(kept <= tick_at_kill + 2, "nothing recorded after the kill");

    // the launcher summarised what is on disk
    let s = summary(&out);
    assert_eq!(s["end_reason"], "partial");
    assert_eq!(s["ticks"].as_u64().unwrap(), kept);
    assert!(s["timing"]["wake_lateness_us"]["count"].as_u64().unwrap() == kept);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<h2>Timing</h2>") && html.contains("partial"));
    // run.mcap kept every flushed chunk, and the launcher gave it back its index
    assert!(stderr(&o).contains("rewrote its"), "{}", stderr(&o));
    let m = mcap_messages(&out.join("run.mcap"));
    let sensors = m.iter().filter(|m| m.0 == "/hil/sensor").count() as u64;
    assert!(sensors + flush_ticks + 10 >= tick_at_kill, "{sensors} sensor messages");
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "indexed again");
    if let Some(py) = python_with_mcap() {
        let script = "import sys\nfrom mcap.reader import make_reader\nn = sum(1 for _ in make_reader(open(sys.argv[1], 'rb')).iter_messages())\nprint(n)";
        let o = Command::new(py).arg("-c").arg(script).arg(out.join("run.mcap")).output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(String::from_utf8_lossy(&o.stdout).trim().parse::<usize>().unwrap(), m.len());
    }

    // and `hil summarize` does the same by hand
    std::fs::remove_file(out.join("summary.json")).unwrap();
    std::fs::remove_file(out.join("report.html")).unwrap();
    let o = Command::new(HIL).arg("summarize").arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(summary(&out)["ticks"].as_u64().unwrap(), kept);
    assert!(out.join("report.html").exists());
    // a complete summary is kept
    let done = out_dir("summ");
    let o = hil_run(&done, &["--mode", "lockstep", "--duration", "0.2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = Command::new(HIL).arg("summarize").arg(&done).output().unwrap();
    assert!(o.status.success() && stderr(&o).contains("kept"), "{}", stderr(&o));
    assert_eq!(summary(&done)["end_reason"], "completed");
}

#[test]
fn the_logger_memory_stays_flat_over_a_long_lockstep_run() {
    let out = out_dir("flat");
    // 120 000 ticks; the logger's resident memory at the end is that of a short run
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "60"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&out);
    let rss = |s: &serde_json::Value| {
        s["services"].as_array().unwrap().iter().find(|x| x["service"] == "logger").unwrap()["resident_mib_end"]
            .as_f64()
            .unwrap()
    };
    let short = out_dir("flat_short");
    let o = hil_run(&short, &["--mode", "lockstep", "--duration", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (long, small) = (rss(&s), rss(&summary(&short)));
    eprintln!("logger resident memory: {long:.1} MiB after 120000 ticks, {small:.1} MiB after 4000");
    assert!(long < small + 48.0, "{long} MiB vs {small} MiB");
}

#[test]
fn a_killed_plant_leaves_every_tick_it_ran_in_the_record() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = out_dir("killplant");
    let domain = unique_domain("killplant");
    let child = Command::new(HIL)
        .args(["run", "--domain", &domain, "--duration", "5", "--set", "timing.max_consecutive_misses=100000"])
        .args(rt_priority())
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    let t0 = loop {
        assert!(t.elapsed() < Duration::from_secs(20), "the run did not start");
        std::thread::sleep(Duration::from_millis(50));
        if !out.join("run.mcap").exists() {
            continue;
        }
        let m = mcap_messages(&out.join("run.mcap"));
        if let Some(s) = m.iter().find(|m| m.0 == "/hil/run_status" && m.3["phase"] == "running") {
            break s.3["t0_mono_ns"].as_u64().unwrap();
        }
    };
    let pid = service_pid("plant", &domain).expect("the plant process");
    while monotonic_ns() < t0 + 1_500_000_000 {
        std::thread::sleep(Duration::from_millis(1));
    }
    // SAFETY: kill(2) on a process of this test's run.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let tick_at_kill = (monotonic_ns() - t0) / 500_000;
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let rows = ticks(&out);
    let kept = rows.len() as u64;
    eprintln!("plant killed at tick {tick_at_kill}, ticks.csv keeps {kept}");
    // the logger lives on: every tick the plant ran is in the record
    // (a loaded host lets the plant fall behind the wall clock: it had run up to ~100 ms fewer)
    assert!(kept + 200 >= tick_at_kill && kept <= tick_at_kill + 2, "kept {kept} of {tick_at_kill}");
    let s = summary(&out);
    assert_eq!(s["ticks"].as_u64().unwrap(), kept);
    // the plant never announced its end: the logger says what it saw (a dead peer), and the
    // launcher, which saw the plant die, names it and how
    assert_eq!(s["end_reason"], "dead_peer");
    assert_eq!(s["final_valve_voltage_v"], serde_json::Value::Null, "the logger cannot know the valve");
    assert_eq!(s["failure"]["process"], "plant", "{s}");
    assert_eq!(s["failure"]["how"], "killed by signal 9 (SIGKILL)", "{s}");
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "the logger finished run.mcap");
}

/// `run.mcap` of a 1 s lockstep run in `out` against its `ticks.csv`, with the crate's reader
/// and with the Python one.
fn check_recording(out: &Path, encoding: &str) {
    let rows = ticks(out);
    assert_eq!(rows.len(), 2000);
    let msgs = mcap_messages(&out.join("run.mcap"));
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a finished recording has its index");
    assert!(!summary.chunk_indexes.is_empty());
    assert!(summary.channels.values().all(|c| c.message_encoding == encoding), "{encoding}");
    let sensor = by_tick(&msgs, "/hil/sensor", |_| true);
    let setpoint = by_tick(&msgs, "/hil/setpoint", |_| true);
    let command = by_tick(&msgs, "/hil/command", |_| true);
    let state = by_tick(&msgs, "/hil/plant_state", |_| true);
    let plant_tm = by_tick(&msgs, "/hil/telemetry", |m| m["service"] == "plant");
    let row_msgs = by_tick(&msgs, "/hil/ticks", |_| true);
    let num = |v: &serde_json::Value| v.as_f64().map(|x| x.to_string()).unwrap_or_default();
    let csvnum = |s: &str| s.parse::<f64>().map(|x| x.to_string()).unwrap_or_default();
    for r in &rows {
        let k: u64 = r["tick"].parse().unwrap();
        for (topic, m) in [
            ("sensor", &sensor),
            ("setpoint", &setpoint),
            ("command", &command),
            ("plant_state", &state),
            ("telemetry", &plant_tm),
            ("ticks", &row_msgs),
        ] {
            assert!(m.contains_key(&k), "{encoding}: tick {k} missing on {topic}");
        }
        assert_eq!(num(&sensor[&k]["position_m"]), csvnum(&r["x_meas_m"]), "tick {k}");
        assert_eq!(num(&setpoint[&k]["position_m"]), csvnum(&r["x_d_m"]), "tick {k}");
        assert_eq!(num(&command[&k]["valve_voltage_v"]), csvnum(&r["u_v"]), "tick {k}");
        assert_eq!(num(&state[&k]["position_m"]), csvnum(&r["x_m"]), "tick {k}");
        assert_eq!(num(&row_msgs[&k]["z1_m"]), csvnum(&r["z1_m"]), "tick {k}");
        assert_eq!(num(&row_msgs[&k]["loop_latency_us"]), csvnum(&r["loop_latency_us"]), "tick {k}");
    }
    // log time k·T on a run-time base, publish time the sample's monotonic stamp
    let s1 = msgs.iter().find(|m| m.0 == "/hil/sensor" && m.3["tick"] == 1).unwrap();
    assert_eq!(s1.1, 500_000);
    assert_eq!(s1.2, s1.3["published_mono_ns"].as_u64().unwrap());
    let fin = msgs.iter().find(|m| m.0 == "/hil/run_status" && m.3["phase"] == "finished").unwrap();
    assert_eq!((fin.1, fin.3["reason"].as_str()), (2000 * 500_000, Some("completed")));
    // sensor.ideal = false: the velocity is not measured, and no flag may be misread
    assert!(sensor.values().all(|m| m["velocity_valid"] == false), "{encoding}");
    assert!(state.values().all(|m| m["deadline_miss"] == false), "{encoding}: lockstep misses nothing");

    if let Some(py) = python_with_mcap() {
        let o = Command::new(py).arg("-c").arg(PY_CHECK).arg(out).arg("500000").arg(encoding).output().unwrap();
        assert!(o.status.success(), "python mcap reader: {}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
        assert!(String::from_utf8_lossy(&o.stdout).contains("checked 2000 ticks"));
    }
}
