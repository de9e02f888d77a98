//! `hil freqresp` through the four processes: the amplitude cut keeps the valve and the
//! envelope inside their limits, the files carry the documented names, a lockstep sweep is
//! deterministic to the byte, a real-time sweep completes, and bad input is refused.
mod common;

use std::process::Command;

use common::{out_dir, stderr, HIL};

/// One sweep at a time: each runs `--jobs` process sets, and the real-time one must not
/// share the two cores with three lockstep sweeps.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn freqresp(out: &std::path::Path, args: &[&str]) -> std::process::Output {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    Command::new(HIL).arg("freqresp").args(args).arg("--out").arg(out).output().expect("hil runs")
}

fn json(out: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("freqresp.json")).unwrap()).unwrap()
}

const LOW_VALVE: [&str; 12] = [
    "--points",
    "6",
    "--from",
    "2",
    "--to",
    "80",
    "--amplitude-mm",
    "1",
    "--set",
    "plant.valve_limit_v=2",
    "--set",
    "controller.valve_limit_v=2",
];

#[test]
fn a_low_valve_limit_cuts_the_amplitude_and_nothing_goes_beyond() {
    let out = out_dir("freqresp_cut");
    let o = freqresp(&out, &LOW_VALVE);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&out);
    let points = v["points"].as_array().unwrap();
    assert_eq!(points.len(), 6 * 5, "six frequencies × five quantities");
    for p in points {
        for key in [
            "controller",
            "quantity",
            "frequency_hz",
            "amplitude_mm",
            "gain_db",
            "phase_deg",
            "coherence",
            "distortion",
            "model_gain_db",
            "model_phase_deg",
        ] {
            assert!(p.get(key).is_some(), "{key} missing in {p}");
        }
        assert_eq!(p["controller"], "circ");
        assert_eq!(p["status"], "measured", "{p}");
        // at most half the valve's 2 V, and inside 80 % of the envelope's speed
        assert!(p["peak_u_v"].as_f64().unwrap() <= 1.0, "{p}");
        assert!(p["peak_velocity_m_per_s"].as_f64().unwrap() < 0.8 * 0.5, "{p}");
    }
    let closed: Vec<&serde_json::Value> = points.iter().filter(|p| p["quantity"] == "closed_loop").collect();
    let amps: Vec<f64> = closed.iter().map(|p| p["amplitude_mm"].as_f64().unwrap()).collect();
    // 1 mm at the low end; cut above, monotonically, with the reason recorded
    assert_eq!(amps[0], 1.0, "{amps:?}");
    assert!(amps[5] < 0.2, "{amps:?}");
    assert!(amps.windows(2).all(|w| w[1] <= w[0]), "{amps:?}");
    assert!(closed[5]["amplitude_cut"].as_str().unwrap().contains("model"), "{}", closed[5]);
    let f = &v["figures"][0];
    for key in ["controller", "bandwidth_hz", "phase90_hz", "peak_db", "peak_hz", "dc_gain_db"] {
        assert!(f.get(key).is_some(), "{key} missing in {f}");
    }
    assert!(f["dc_gain_db"].as_f64().unwrap().abs() < 0.1, "{f}");
    assert!(v["hydraulic_natural_frequency_hz"].as_f64().unwrap() > 100.0);
    let csv = std::fs::read_to_string(out.join("freqresp.csv")).unwrap();
    assert!(csv.starts_with("controller,quantity,frequency_hz,"), "{csv}");
    assert_eq!(csv.lines().count(), 1 + 30);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("T = X/X_d: magnitude") && html.contains("Figures"));

    // the same lockstep sweep again: the same bytes
    let again = out_dir("freqresp_again");
    let o = freqresp(&again, &LOW_VALVE);
    assert!(o.status.success(), "{}", stderr(&o));
    for file in ["freqresp.json", "freqresp.csv", "report.html"] {
        assert!(std::fs::read(out.join(file)).unwrap() == std::fs::read(again.join(file)).unwrap(), "{file} differs");
    }
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&again);
}

#[test]
fn a_real_time_sweep_and_two_controllers_complete() {
    let out = out_dir("freqresp_rt");
    let mut args =
        vec!["--mode", "realtime", "--points", "3", "--from", "2", "--to", "20", "--controllers", "circ,rfc"];
    args.extend(common::rt_priority());
    let o = freqresp(&out, &args);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&out);
    assert_eq!(v["mode"], "realtime");
    let points = v["points"].as_array().unwrap();
    assert_eq!(points.len(), 2 * 3 * 5);
    for p in points.iter().filter(|p| p["quantity"] == "closed_loop") {
        assert_eq!(p["status"], "measured", "{p}");
        // beside the model as in lockstep where the host kept the deadlines (a missed tick
        // holds the previous command; a busy host may miss many)
        let run = common::summary(&out.join(p["run"].as_str().unwrap()));
        let misses = run["timing"]["deadline_misses"].as_f64().unwrap() / run["ticks"].as_f64().unwrap();
        if misses < 0.02 {
            assert!(p["diff_db"].as_f64().unwrap().abs() < 1.0, "{p}");
        } else {
            println!("{} misses {:.2} %: {p}", p["run"], 100.0 * misses);
        }
    }
    assert_eq!(v["figures"].as_array().unwrap().len(), 2);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_input_is_refused_naming_the_option() {
    let out = out_dir("freqresp_bad");
    for (args, needle) in [
        (vec!["--to", "500"], "--to"),
        (vec!["--from", "10", "--to", "5"], "--to"),
        (vec!["--points", "0"], "--points"),
        (vec!["--amplitude-mm=-1"], "--amplitude-mm"),
        (vec!["--max-valve-fraction", "1.5"], "--max-valve-fraction"),
        (vec!["--duration", "3"], "--duration"),
        (vec!["--controllers", "nope"], "--controllers"),
    ] {
        let o = freqresp(&out, &args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
    assert!(!out.exists(), "nothing written for a refused sweep");
    // the profiles themselves, as scenario keys
    let o = Command::new(HIL)
        .args(["scenario", "--set", "trajectory.kind=\"sinestream\"", "--set", "trajectory.amplitude_m=0.001"])
        .args(["--set", "trajectory.frequencies_hz=[1, 2]", "--set", "trajectory.amplitudes_m=[0.001]"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("trajectory.amplitudes_m"), "{}", stderr(&o));
    let o = Command::new(HIL)
        .args(["scenario", "--set", "trajectory.kind=\"sine\"", "--set", "trajectory.amplitude_m=0.01"])
        .args(["--set", "trajectory.frequency_hz=50"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("trajectory.amplitude_m") && stderr(&o).contains("peak speed"), "{}", stderr(&o));
}

#[test]
fn a_sweep_runs_through_the_daq_bridge() {
    let out = out_dir("freqresp_udp");
    let o = freqresp(&out, &["--points", "2", "--from", "2", "--to", "20", "--set", "plant.io=\"udp\""]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&out);
    for p in v["points"].as_array().unwrap().iter().filter(|p| p["quantity"] == "closed_loop") {
        assert_eq!(p["status"], "measured", "{p}");
        assert!(p["diff_db"].as_f64().unwrap().abs() < 0.5, "{p}");
    }
    let scenario = std::fs::read_to_string(out.join("circ/part0/scenario.toml")).unwrap();
    assert!(scenario.contains("udp"), "{scenario}");
    let _ = std::fs::remove_dir_all(&out);
}
