//! The four-process stack end to end, in lockstep (fast, and independent of machine load).
mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

#[test]
fn circ_tracks_the_nominal_plant_across_processes() {
    let out = out_dir("track");
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "10", "--set", "sensor.ideal=true"]);
    assert!(o.status.success(), "hil run failed: {}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["mode"], "lockstep");
    assert_eq!(s["end_reason"], "completed");
    assert_eq!(s["ticks"], 20000);
    assert_eq!(s["samples"]["lost"], 0, "{}", s["samples"]);
    assert_eq!(s["timing"]["deadline_misses"], 0);
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    assert_eq!(s["tracking"]["window_s"], 4.0);
    let me = s["tracking"]["me_mm"].as_f64().unwrap();
    assert!(me < 0.01, "ME {me} mm is not well under 0.01 mm");
    assert!(me > 0.0);
    let rows = ticks(&out);
    assert_eq!(rows.len(), 20000);
    for col in ["tick", "t_s", "x_d_m", "x_m", "x_meas_m", "p1_pa", "p2_pa", "u_v", "z1_m", "deadline_miss"] {
        assert!(rows[0].contains_key(col), "ticks.csv lacks {col}");
    }
    // the recorded ME is the max |x_meas − x_d| over the last 4 s of ticks.csv
    let me_csv = rows[12000..].iter().map(|r| (f(r, "x_meas_m") - f(r, "x_d_m")).abs()).fold(0.0, f64::max) * 1e3;
    assert!((me_csv - me).abs() < 1e-9, "{me_csv} vs {me}");
    assert!(out.join("scenario.toml").exists());
}

#[test]
fn lockstep_runs_are_bit_identical_whatever_the_wait_and_lead() {
    // realistic sensors: seeded noise must repeat exactly too
    let args = ["--mode", "lockstep", "--duration", "2", "--set", "sensor.ideal=false"];
    let a = out_dir("detA");
    let oa = hil_run(&a, &args);
    assert!(oa.status.success(), "{}", stderr(&oa));
    let ra = ticks(&a);
    assert_eq!(ra.len(), 4000);
    // the same run again, spinning with the trajectory woken every tick, and blocking with
    // half the default (and longest) lead: only when things happen changes, never what
    for (tag, extra) in [
        ("detB", &[][..]),
        ("detSpin", &["--set", "timing.lockstep_wait=spin", "--set", "timing.lockstep_lead_ticks=1"][..]),
        ("detLead", &["--set", "timing.lockstep_lead_ticks=256"][..]),
    ] {
        let b = out_dir(tag);
        let ob = hil_run(&b, &[&args[..], extra].concat());
        assert!(ob.status.success(), "{tag}: {}", stderr(&ob));
        let rb = ticks(&b);
        assert_eq!(ra.len(), rb.len(), "{tag}");
        for (x, y) in ra.iter().zip(&rb) {
            for c in DETERMINISTIC {
                assert_eq!(x[c], y[c], "{tag}: tick {} column {c}", x["tick"]);
            }
        }
        assert_eq!(summary(&b)["samples"]["lost"], 0, "{tag}");
    }
    // noise really is on: the measured pressure is not the true one
    assert!(ra.iter().any(|r| r["p1_pa"] != r["p1_true_pa"]));
    assert!(ra.iter().all(|r| r["v_meas_m_per_s"].is_empty()), "no velocity sensor when not ideal");
}

#[test]
fn bad_values_are_refused_before_any_process_starts() {
    for (set, key) in [
        ("timing.io_delay_us=0", "timing.io_delay_us"),
        ("plant.stroke_max_m=0.044", "plant.stroke_max_m"),
        ("model.mass_kg=nan", "model.mass_kg"),
        ("controller.circ.k1=-5", "controller.circ.k1"),
        ("sensor.pressure_bits=1", "sensor.pressure_bits"),
        ("plant.no_such_thing=1", "no_such_thing"),
        ("run.duration_s=\"ten\"", "run.duration_s"),
    ] {
        let out = out_dir("bad");
        let o = hil_run(&out, &["--set", set]);
        assert_eq!(o.status.code(), Some(2), "{set}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(key), "{set}: message does not name {key}: {e}");
        assert!(!out.exists(), "{set}: output folder created for a refused run");
    }
    let o = Command::new(HIL).args(["run", "--mode", "warp"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("lockstep"));
}

#[test]
fn scenario_prints_the_effective_toml_which_reads_back() {
    let o = Command::new(HIL)
        .args(["scenario", "--set", "run.duration_s=3", "--set", "timing.io_delay_us=50"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(text.contains("duration_s = 3.0") && text.contains("io_delay_us = 50"), "{text}");
    let file = out_dir("scn").with_extension("toml");
    std::fs::write(&file, &text).unwrap();
    let o2 = Command::new(HIL).args(["scenario", "--scenario"]).arg(&file).output().unwrap();
    assert_eq!(String::from_utf8(o2.stdout).unwrap(), text);
}

/// Each service started by hand in its own process, as a user would in four terminals.
fn start_alone(domain: &str, out: &std::path::Path, extra: &[&str]) -> Vec<(&'static str, std::process::Child)> {
    let mut v = Vec::new();
    for name in ["logger", "controller", "trajectory", "plant"] {
        let mut c = Command::new(HIL);
        c.arg(name)
            .args(["--domain", domain, "--mode", "lockstep"])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        if name == "logger" {
            c.arg("--out").arg(out);
        }
        v.push((name, c.spawn().unwrap()));
    }
    v
}

fn wait(child: &mut std::process::Child, timeout: Duration) -> Option<std::process::ExitStatus> {
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

#[test]
fn services_run_alone_in_separate_processes() {
    let (domain, out) = (unique_domain("alone"), out_dir("alone"));
    let mut procs = start_alone(&domain, &out, &["--duration", "1"]);
    for (name, p) in procs.iter_mut() {
        let st = wait(p, Duration::from_secs(60)).unwrap_or_else(|| panic!("{name} did not finish"));
        assert!(st.success(), "{name}: {st}");
    }
    let s = summary(&out);
    assert_eq!(s["ticks"], 2000);
    assert_eq!(s["end_reason"], "completed");
    assert_eq!(s["samples"]["lost"], 0);
    remove_domain(&domain);
}

#[test]
fn a_dead_controller_drives_the_valve_to_0v_and_is_recorded() {
    dead_controller("dead", &[]);
}

#[test]
fn a_dead_controller_is_noticed_in_spinning_lockstep_too() {
    dead_controller("deadspin", &["--set", "timing.lockstep_wait=spin"]);
}

fn dead_controller(tag: &str, extra: &[&str]) {
    let (domain, out) = (unique_domain(tag), out_dir(tag));
    let args = [&["--duration", "600", "--set", "timing.watchdog_ms=300"][..], extra].concat();
    let mut procs = start_alone(&domain, &out, &args);
    // let it run (past tick 200: a busy host may take long to start it), then kill the
    // controller without warning
    wait_for_ticks(&domain, 200, Duration::from_secs(30));
    let (_, ctrl) = &mut procs[1];
    assert!(ctrl.try_wait().unwrap().is_none(), "controller ended early");
    ctrl.kill().unwrap();
    let _ = ctrl.wait();
    let plant = wait(&mut procs[3].1, Duration::from_secs(20)).expect("plant noticed the dead peer");
    assert_eq!(plant.code(), Some(3), "plant exit status {plant}");
    let logger = wait(&mut procs[0].1, Duration::from_secs(20)).expect("logger finished");
    assert!(logger.success());
    let _ = wait(&mut procs[2].1, Duration::from_secs(10));
    let s = summary(&out);
    assert_eq!(s["end_reason"], "dead_peer");
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    let rows = ticks(&out);
    assert_eq!(rows.len() as u64, s["ticks"].as_u64().unwrap(), "every tick up to the fault is recorded");
    let last = rows.last().unwrap();
    // the plant notices the dead controller by its watchdog (the last tick a miss) or, when
    // one of its sends was held back by a logger starved on a busy host at that moment, by
    // the host's word on that stalled send (the controller's process gone): a fault either way
    println!("last tick: deadline_miss {}", last["deadline_miss"]);
    assert_eq!(f(last, "u_applied_v"), 0.0);
    let status: u32 = last["plant_status"].parse().unwrap();
    assert!(status & 8 != 0, "FAULT bit in the last plant status {status}");
    assert!(rows.len() > 100);
    remove_domain(&domain);
}

#[test]
fn a_nan_reading_is_a_fault_not_a_silent_continuation() {
    let out = out_dir("nan");
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "2", "--set", "faults.sensor_nan_at_tick=1000"]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["end_reason"], "non_finite");
    assert_eq!(s["ticks"], 1001);
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    let rows = ticks(&out);
    assert_eq!(rows.len(), 1001);
    let r = &rows[1000];
    assert_eq!(r["x_meas_m"], "NaN");
    assert_eq!(f(r, "u_v"), 0.0);
    assert_eq!(f(r, "u_applied_v"), 0.0);
    assert!(r["command_status"].parse::<u32>().unwrap() & 2 != 0, "FAULT_NON_FINITE flagged");
    // before the fault the valve was driven
    assert!(f(&rows[999], "u_v") != 0.0);
}

#[test]
fn a_plant_without_peers_gives_up_with_a_clear_message() {
    let domain = unique_domain("lonely");
    let o = Command::new(HIL)
        .args(["plant", "--domain", &domain, "--mode", "lockstep", "--set", "timing.startup_timeout_ms=300"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains("controller, trajectory, logger") && e.contains("timing.startup_timeout_ms"), "{e}");
    remove_domain(&domain);
}

#[test]
fn concurrent_runs_in_their_own_domains_do_not_interfere() {
    let (a, b) = (out_dir("parA"), out_dir("parB"));
    let ta = std::thread::spawn({
        let a = a.clone();
        move || hil_run(&a, &["--mode", "lockstep", "--duration", "3", "--set", "trajectory.frequency_hz=1"])
    });
    let ob = hil_run(&b, &["--mode", "lockstep", "--duration", "2", "--set", "trajectory.amplitude_m=0.01"]);
    let oa = ta.join().unwrap();
    assert!(oa.status.success() && ob.status.success(), "{} {}", stderr(&oa), stderr(&ob));
    let (sa, sb) = (summary(&a), summary(&b));
    assert_eq!((sa["ticks"].as_u64(), sb["ticks"].as_u64()), (Some(6000), Some(4000)));
    assert_eq!((sa["samples"]["lost"].as_u64(), sb["samples"]["lost"].as_u64()), (Some(0), Some(0)));
    // each logger recorded its own trajectory
    let peak = |rows: &[std::collections::HashMap<String, String>]| {
        rows.iter().map(|r| f(r, "x_d_m").abs()).fold(0.0, f64::max)
    };
    assert!(peak(&ticks(&b)) < 0.0101 && peak(&ticks(&a)) > 0.015);
}

#[test]
fn gains_predicted_unstable_are_refused_unless_forced() {
    // PI at k_p = 8000 V/m on the nominal plant: unstable at rest (a limit cycle)
    let out = out_dir("unstable");
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "0.5", "--set", "controller.kind=pi"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("predicted unstable") && e.contains("--force") && e.contains("controller.kind = pi"), "{e}");
    assert!(!out.exists());
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "0.5", "--set", "controller.kind=pi", "--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = Command::new(HIL).args(["check-gains", "--set", "controller.kind=pi"]).output().unwrap();
    assert_eq!(o.status.code(), Some(3));
    let o = Command::new(HIL).args(["check-gains", "--delta", "1,2,3"]).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("positive definite") && text.contains("eq. (26)") && text.contains("stable"), "{text}");
}

/// CIRC with the paper's gains at τ_io = 0 is stable (its slowest mode is the real pole
/// e^(−11.3·T) of s² + k_3·s + k_r): the check says so, lists the modes, and the run starts.
#[test]
fn the_undelayed_nominal_loop_passes_and_the_check_lists_its_modes() {
    let args = ["check-gains", "--mode", "lockstep", "--set", "timing.io_delay_us=0"];
    let o = Command::new(HIL).args(args).arg("--json").output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["stable"], true);
    let rho = v["spectral_radius"].as_f64().unwrap();
    assert!((rho - 0.99436).abs() < 1e-4, "{rho}");
    let (lo, hi) = (v["stable_scale_min"].as_f64().unwrap(), v["stable_scale_max"].as_f64().unwrap());
    assert!(lo < 1.0 && (hi / 1.64 - 1.0).abs() < 0.03, "{lo} {hi}");
    let modes = v["modes"].as_array().unwrap();
    assert_eq!(modes[0]["magnitude"].as_f64(), Some(rho));
    assert_eq!(modes[0]["dominant_states"][0]["state"], "integral");
    assert!(modes.iter().all(|m| m["frequency_hz"].is_number() && m["damping_ratio"].is_number()));
    let o = Command::new(HIL).args(args).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("modes") && text.contains("integral 87 %"), "{text}");
    let o = Command::new(HIL).args(["check-gains", "--all", "--json"]).output().unwrap();
    let all: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // every registered law: the paper's five, RFC-I and the example PD-FF
    assert_eq!(all.as_array().map(Vec::len), Some(hil_controller::ControllerKind::REGISTERED.len()));
    assert_eq!(o.status.code(), Some(3), "PI and VFPI are unstable on the nominal plant");
    let out = out_dir("undelayed");
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "0.5", "--set", "timing.io_delay_us=0"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn a_run_writes_a_self_contained_report() {
    let out = out_dir("report");
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    // tracking (4), timing: over time, latency stages, compute (lockstep: no wake-up clock)
    assert_eq!(html.matches("<svg").count(), 7);
    assert!(html.contains("<h2>Timing</h2>") && html.contains("deadline misses"));
    assert!(
        !html.contains("<script") && !html.contains("src=\"http") && !html.contains("href=\"http"),
        "needs no network"
    );
    assert!(html.contains("Position tracking") && html.contains("Control input"));
}

#[test]
fn compare_reproduces_the_three_tables_across_processes() {
    let out = out_dir("compare");
    let o = Command::new(HIL).args(["compare", "--durations", "4,2,10", "--out"]).arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    for t in ["Table 2", "Table 3", "Table 4"] {
        assert!(stdout.contains(t), "{stdout}");
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("compare.json")).unwrap()).unwrap();
    let tables = v["tables"].as_array().unwrap();
    assert_eq!(tables.len(), 3);
    for t in tables {
        let cells = t["cells"].as_array().unwrap();
        assert_eq!(cells.len(), 5);
        for c in cells {
            assert_eq!(c["end_reason"], "completed", "{c}");
            assert_eq!(c["samples_lost"], 0);
            assert!(c["me_mm"].as_f64().unwrap() > 0.0 && c["mu_mm"].as_f64().unwrap() <= c["me_mm"].as_f64().unwrap());
            assert!(c["scenario"].as_str().unwrap().contains("mode = \"lockstep\""));
        }
        // every run had its own folder with its own record
        let dirs: std::collections::HashSet<_> =
            cells.iter().map(|c| c["out_dir"].as_str().unwrap().to_string()).collect();
        assert_eq!(dirs.len(), 5);
    }
    // the two fast profiles: CIRC has the smallest mean error, as in the paper
    for t in &tables[..2] {
        let best = t["cells"]
            .as_array()
            .unwrap()
            .iter()
            .min_by(|a, b| a["mu_mm"].as_f64().partial_cmp(&b["mu_mm"].as_f64()).unwrap())
            .unwrap();
        assert_eq!(best["controller"], "CIRC", "{}", t["profile"]);
    }
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(html.matches("<svg").count(), 12);
}

#[test]
fn the_point_to_point_preset_runs_with_every_controller() {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/point-to-point.toml");
    let mut me = std::collections::HashMap::new();
    for kind in ["circ", "flc", "rfc", "pi", "vfpi"] {
        let out = out_dir("p2p");
        let set = format!("controller.kind={kind}");
        let o = hil_run(&out, &["--scenario", scenario, "--mode", "lockstep", "--duration", "2", "--set", &set]);
        assert!(o.status.success(), "{kind}: {}", stderr(&o));
        let s = summary(&out);
        assert_eq!(s["end_reason"], "completed", "{kind}");
        assert_eq!(s["samples"]["lost"], 0, "{kind}");
        // the moves are in the record: the first waypoint is reached by the setpoint
        assert!(ticks(&out).iter().any(|r| f(r, "x_d_m") == 0.02), "{kind}");
        me.insert(kind, s["tracking"]["me_mm"].as_f64().unwrap());
    }
    // CIRC tracks the moves best on the realistic plant
    let circ = me["circ"];
    assert!(me.values().all(|&v| v >= circ), "{me:?}");
}
