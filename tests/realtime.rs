//! Real-time runs. Kept in their own test binary (cargo runs test binaries one after the
//! other) and serialised by a lock, so the timing-sensitive runs do not compete with each
//! other for the two cores.
mod common;

use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::*;

static SERIAL: Mutex<()> = Mutex::new(());

/// First tick at which the real-time run departed from the lockstep schedule: a deadline
/// miss at the plant or a tick the controller skipped (no command).
fn first_departure(rows: &[std::collections::HashMap<String, String>]) -> usize {
    rows.iter().position(|r| r["deadline_miss"] == "1" || r["u_v"].is_empty()).unwrap_or(rows.len())
}

#[test]
fn realtime_without_misses_is_bit_identical_to_lockstep() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // τ_io = 300 µs leaves the loop room on a loaded machine and is still well inside the
    // stable range (the sampled loop degrades from about 400 µs on).
    // SCHED_FIFO where permitted (refused: one warning, the run goes on without it)
    let common = [
        "--duration",
        "2",
        "--set",
        "timing.io_delay_us=300",
        "--set",
        "sensor.ideal=false",
        "--set",
        "realtime.priority=80",
    ];
    let lock = out_dir("bitL");
    let o = hil_run(&lock, &[&["--mode", "lockstep"][..], &common[..]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let lrows = ticks(&lock);
    assert_eq!(lrows.len(), 4000);

    // A shared machine (a VM: wake-up spikes of up to ~2 ms here) may cause a miss early;
    // try up to ten real-time runs (about 2.5 s each) for a clean prefix of at least 200
    // ticks (100 ms), and always compare whatever prefix each run had.
    let mut best = 0;
    for attempt in 0..10 {
        let rt = out_dir("bitR");
        let o = hil_run(&rt, &[&["--mode", "realtime"][..], &common[..]].concat());
        let s = summary(&rt);
        assert_eq!(s["mode"], "realtime");
        let rrows = ticks(&rt);
        let n = first_departure(&rrows);
        for (i, (a, b)) in lrows.iter().zip(&rrows).take(n).enumerate() {
            for c in DETERMINISTIC {
                assert_eq!(a[c], b[c], "attempt {attempt}: tick {i} column {c} differs before any miss");
            }
        }
        if n < rrows.len() {
            // after a miss the streams must differ (the held command changes the physics)
            let differs = lrows.iter().zip(&rrows).skip(n).any(|(a, b)| a["x_m"] != b["x_m"]);
            assert!(differs, "a miss at tick {n} left no trace in the plant state");
        } else {
            assert!(o.status.success(), "{}", stderr(&o));
        }
        println!(
            "attempt {attempt}: identical for the first {n} of {} ticks (misses {})",
            rrows.len(),
            s["timing"]["deadline_misses"]
        );
        best = best.max(n);
        if best >= 200 {
            break;
        }
    }
    assert!(best >= 200, "no real-time run kept 200 ticks without a miss (best {best}); the machine is overloaded");
}

#[test]
fn ctrl_c_stops_every_service_cleanly_and_keeps_the_record() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = out_dir("sigint");
    let domain = unique_domain("sigint");
    let mut child = Command::new(HIL)
        // a host stall must not end the run as "dead peer": this test is about Ctrl-C
        .args(["run", "--domain", &domain, "--duration", "60", "--set", "timing.max_consecutive_misses=100000"])
        .args(rt_priority())
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    // SAFETY: kill(2) on our child.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(20), "hil did not stop after SIGINT");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "exit {status}");
    let s = summary(&out);
    assert_eq!(s["end_reason"], "interrupted");
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    let n = s["ticks"].as_u64().unwrap();
    assert!(n > 500 && n < 120_000, "{n} ticks");
    assert_eq!(ticks(&out).len() as u64, n, "every tick run is in ticks.csv");
    assert_eq!(s["samples"]["lost"], 0, "{}", s["samples"]);
}

#[test]
fn retargeting_a_running_ruckig_scenario_across_processes() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = out_dir("retarget");
    let domain = unique_domain("retarget");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/point-to-point.toml");
    let mut run = Command::new(HIL)
        .args(["run", "--scenario", scenario, "--duration", "3", "--domain", &domain])
        .args(["--set", "timing.max_consecutive_misses=100000"])
        .args(rt_priority())
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    let target = |args: &[&str]| Command::new(HIL).args(["target", "--domain", &domain]).args(args).output().unwrap();
    // refused before it is sent: outside the stroke, and a zero limit; the motion continues
    let o = target(&["0.1"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("trajectory.target_m: 0.1 is out of range"), "{}", stderr(&o));
    assert!(stderr(&o).contains("stroke"), "{}", stderr(&o));
    let o = target(&["0.01", "--limits", "0,1,1"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("trajectory.max_velocity_m_per_s: 0 is out of range"), "{}", stderr(&o));
    // accepted, from the setpoint tick it names
    let o = target(&["0.015"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let said = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(said.contains("accepted"), "{said}");
    let at: u64 = said.rsplit("setpoint tick ").next().unwrap().trim().parse().unwrap();
    let status = run.wait().unwrap();
    assert!(status.success(), "{status}");
    let rows = ticks(&out);
    assert_eq!(rows.len(), 6000);
    let last = rows.last().unwrap();
    assert_eq!(f(last, "x_d_m"), 0.015, "the retarget replaced the program");
    assert_eq!(f(last, "v_d_m_per_s"), 0.0);
    // continuous in position, velocity and acceleration at every tick, and within the limits
    let (t, vmax, amax, jmax) = (500e-6, 0.1, 1.0, 50.0);
    for w in rows.windows(2) {
        let d = |c: &str| (f(&w[1], c) - f(&w[0], c)).abs();
        assert!(d("x_d_m") <= vmax * t * (1.0 + 1e-9), "x_d jumps at tick {}", w[1]["tick"]);
        assert!(d("v_d_m_per_s") <= amax * t * (1.0 + 1e-9), "v_d jumps at tick {}", w[1]["tick"]);
        assert!(d("a_d_m_per_s2") <= jmax * t * (1.0 + 1e-9) + 1e-12, "a_d jumps at tick {}", w[1]["tick"]);
        assert!(f(&w[1], "v_d_m_per_s").abs() <= vmax * (1.0 + 1e-9));
        assert!(f(&w[1], "j_d_m_per_s3").abs() <= jmax * (1.0 + 1e-9));
    }
    // the first waypoint was reached before the retarget
    assert!(rows.iter().any(|r| f(r, "x_d_m") == 0.02));
    // recorded at its tick, and the real-time record re-simulates with it: bit for bit, or
    // up to its first deadline miss
    let csv = std::fs::read_to_string(out.join("params.csv")).unwrap();
    let row: Vec<&str> = csv.lines().nth(1).expect("one change recorded").split(',').collect();
    assert_eq!((row[0], row[1], row[3]), (at.to_string().as_str(), "trajectory.target_m", "0.015"), "{csv}");
    assert_eq!(csv.lines().count(), 2, "{csv}");
    let o = Command::new(HIL).args(["replay", "--closed-loop"]).arg(&out).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert_eq!(o.status.code(), Some(0), "{text}{}", stderr(&o));
    assert!(text.contains(&format!("applying the recorded parameter changes at ticks {at}")), "{text}");
    assert!(text.contains("identical"), "{text}");
    // no run listening: a clear error
    let o = target(&["0.01"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no run alive"), "{}", stderr(&o));
    let left = hil_interfaces::cleanup::inspect(&domain).files;
    assert!(left.is_empty(), "the run and the tools asking it leave nothing behind: {left:?}");
}

#[test]
fn bench_measures_every_figure_beside_its_baseline() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = out_dir("bench");
    let o = Command::new(HIL)
        .args(["bench", "--seconds", "0.5", "--ticks", "4000", "--pin", "split"])
        // where SCHED_FIFO can be had (a busy host needs it for the real-time stages), with
        // blocking waits: a spinning controller at SCHED_FIFO holds its CPU from the logger
        .args(if rt_priority().is_empty() {
            vec!["--wait", "spin"]
        } else {
            vec!["--priority", "80", "--wait", "block"]
        })
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("timer baseline") && text.contains("IPC baseline") && text.contains("compute limit"),
        "{text}"
    );
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    let figures = v["figures"].as_array().unwrap();
    assert_eq!(
        figures.len(),
        26,
        "with the monitor-attached runs, spinning lockstep, the bridge, the logger and their baselines"
    );
    for f in &figures[..9] {
        let p = &f["us"];
        assert!(p["count"].as_u64().unwrap() > 100, "{f}");
        assert!(
            p["min"].as_f64().unwrap() <= p["p50"].as_f64().unwrap()
                && p["p50"].as_f64().unwrap() <= p["max"].as_f64().unwrap(),
            "{f}"
        );
    }
    assert!(v["compute_ticks_per_s"].as_f64().unwrap() > v["lockstep_ticks_per_s"].as_f64().unwrap());
    assert_eq!(v["ratios"].as_array().unwrap().len(), 23);
    // the tuned real-time stage: its gain changes took effect and are judged per change
    let ratio = |name: &str| v["ratios"].as_array().unwrap().iter().find(|r| r["name"] == name).cloned();
    let changes = ratio("gain changes that took effect, every 100 ms").expect("the tuned stage's ratio");
    assert!(changes["value"].as_f64().unwrap() >= 1.0, "{changes}");
    assert!(ratio("controller heap allocations per change (tuned run − untuned, per tick × ticks)").is_some());
    // the host's limit at 2 kHz (from the timer and IPC stages) and at 10 kHz (measured apart)
    for h in [&v["host_limit"], &v["scale"][2]["host_limit"]] {
        let (wakes, late) = (h["wakes"].as_u64().unwrap(), h["late_wakes"].as_u64().unwrap());
        assert!(wakes > 100 && late <= wakes, "{h}");
        let budget = h["io_delay_us"].as_f64().unwrap() - h["ipc_rtt_p50_us"].as_f64().unwrap();
        assert!((h["budget_us"].as_f64().unwrap() - budget).abs() < 1e-9, "{h}");
    }
    assert_eq!(
        (v["host_limit"]["period_us"].as_u64(), v["scale"][2]["host_limit"]["period_us"].as_u64()),
        (Some(500), Some(100))
    );
    assert!(v["scale"][0]["host_limit"].is_null() && v["scale"][1]["host_limit"].is_null());
    // the early wake-ups side by side, each from its own run, and the three periods
    let wakes = v["early_wake"].as_array().unwrap();
    let ws: Vec<u64> = wakes.iter().map(|e| e["wake_early_us"].as_u64().unwrap()).collect();
    assert_eq!(ws, [0, 50, 150]);
    for e in wakes {
        // (a host stall may end a real-time run early: 20 misses in a row are a dead peer)
        let ticks = e["ticks"].as_u64().unwrap();
        assert!((1..=1000).contains(&ticks), "{e}");
        let measured = e["wake_lateness_us"]["count"].as_u64().unwrap();
        assert!(measured > 0 && measured <= ticks, "{e}");
        assert!(e["misses_plant_late"].as_u64().unwrap() <= e["deadline_misses"].as_u64().unwrap(), "{e}");
    }
    let scale = v["scale"].as_array().unwrap();
    let ts: Vec<u64> = scale.iter().map(|l| l["period_us"].as_u64().unwrap()).collect();
    assert_eq!(ts, [500, 250, 100]);
    assert!(scale.iter().all(|l| l["lockstep_us_per_tick"].as_f64().unwrap() > 0.0), "{scale:?}");
    assert!(scale[0]["realtime"].is_object() && scale[1]["realtime"].is_null() && scale[2]["realtime"].is_object());
    assert_eq!(scale[2]["realtime"]["ticks"], 5000, "0.5 s at 10 kHz, misses never end it");
    assert!(v["ratios"].as_array().unwrap().iter().all(|r| r["value"].is_number()), "{}", v["ratios"]);
    // every service reported its granted placement (split: plant and controller on CPU 0)
    let svcs = v["services_realtime"].as_array().unwrap();
    let cpu = |name: &str| svcs.iter().find(|s| s["service"] == name).map(|s| s["cpu"].clone());
    assert_eq!(cpu("plant"), Some(serde_json::json!(0)));
    assert_eq!(cpu("controller"), Some(serde_json::json!(0)));
    assert_eq!(cpu("trajectory"), Some(serde_json::json!(1)));
    let csv = std::fs::read_to_string(out.join("bench.csv")).unwrap();
    assert_eq!(csv.lines().count(), 27);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(html.matches("<svg").count(), 2);
}

#[test]
fn host_limit_measures_the_timer_against_the_round_trip_of_the_scenario() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let run = |extra: &[&str]| Command::new(HIL).arg("host-limit").args(extra).output().unwrap();
    let child = Command::new(HIL)
        .arg("host-limit")
        .args(["--seconds", "0.3", "--json", "--set", "timing.period_us=250"])
        .args(["--set", "timing.io_delay_us=50", "--set", "timing.wake_early_us=100"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // its IPC baseline's domain is named for its pid (`launch::fresh_domain`)
    let prefix = format!("run{}x", child.id());
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let left: Vec<String> =
        hil_interfaces::cleanup::scan().into_iter().map(|d| d.domain).filter(|d| d.starts_with(&prefix)).collect();
    assert!(left.is_empty(), "the baseline's peer and services leave nothing behind: {left:?}");
    let h: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((h["period_us"].as_u64(), h["io_delay_us"].as_u64()), (Some(250), Some(50)));
    assert_eq!(h["wakes"], 1200, "0.3 s at 4 kHz");
    let (p50, budget) = (h["ipc_rtt_p50_us"].as_f64().unwrap(), h["budget_us"].as_f64().unwrap());
    assert!(p50 > 0.0 && (budget - (50.0 - p50)).abs() < 1e-9, "{h}");
    let share = h["late_wakes"].as_f64().unwrap() / 1200.0;
    assert!((h["timer_miss_share"].as_f64().unwrap() - share).abs() < 1e-12, "{h}");
    // bad input: the option and its range named, exit 2, nothing measured
    for (bad, named) in [(&["--seconds", "0"][..], "--seconds"), (&["--set", "timing.period_us=7"][..], "period_us")] {
        let o = run(bad);
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
        assert!(stderr(&o).contains(named), "{bad:?}: {}", stderr(&o));
    }
}
