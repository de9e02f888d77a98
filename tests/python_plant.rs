//! A plant in another language: `examples/python/plant.py`, written from the wire contract
//! alone, is the clock owner of a lockstep run with the Rust controller, trajectory and
//! logger — started by hand, or by `hil run --external plant`. Needs the iceoryx2 Python
//! package (`HIL_PYTHON`, set by .ci/run).
mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use common::*;

/// The Python interpreter with the iceoryx2 package: `HIL_PYTHON` (set by .ci/run), else none.
fn python_with_iceoryx2() -> Option<String> {
    let py = std::env::var("HIL_PYTHON").ok().filter(|p| !p.is_empty());
    let ci = std::env::var("CI").is_ok_and(|v| v == "true");
    match py {
        Some(p) => Some(p),
        None if ci => panic!("CI=true but HIL_PYTHON (the venv with the iceoryx2 package, see .ci/run) is not set"),
        None => {
            eprintln!("SKIPPED the Python plant: HIL_PYTHON is not set (.ci/run sets it to a venv with iceoryx2)");
            None
        }
    }
}

/// The processes of one run and its domain: dropped (also when an assertion fails), it
/// kills whatever it started that is still running and removes the domain's files.
struct Run {
    domain: String,
    children: Vec<(&'static str, Child)>,
}

impl Run {
    /// Waits for every process, at most `timeout` in all; `None` for one still running.
    fn wait_all(&mut self, timeout: Duration) -> Vec<(&'static str, Option<ExitStatus>)> {
        let until = Instant::now() + timeout;
        self.children
            .iter_mut()
            .map(|(name, c)| loop {
                if let Some(s) = c.try_wait().unwrap() {
                    break (*name, Some(s));
                }
                if Instant::now() > until {
                    break (*name, None);
                }
                std::thread::sleep(Duration::from_millis(20));
            })
            .collect()
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            if c.try_wait().ok().flatten().is_none() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
        let _ = hil_interfaces::cleanup::remove(&self.domain);
    }
}

/// Processes whose command line holds `--domain <domain>`, whatever their executable.
fn processes_in(domain: &str) -> Vec<String> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(raw) = std::fs::read(e.path().join("cmdline")) else { continue };
        let args: Vec<&[u8]> = raw.split(|b| *b == 0).collect();
        if args.windows(2).any(|w| w[0] == b"--domain" && w[1] == domain.as_bytes()) {
            v.push(String::from_utf8_lossy(&raw).replace('\0', " "));
        }
    }
    v
}

fn plant_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/plant.py")
}

/// What a finished run left: its output folder and the services' stderr.
struct Record {
    out: PathBuf,
    logs: String,
}

/// One lockstep run of `seconds` with the Python plant (plus `plant_args`) as the clock
/// owner; asserts that every process ended cleanly on its own and released its ports.
fn run_with_python_plant(python: &str, seconds: &str, plant_args: &[&str]) -> Record {
    let domain = unique_domain("py");
    let out = out_dir("pyplant");
    std::fs::create_dir_all(&out).unwrap();
    // one scenario file for every process, the Python plant included
    let o = Command::new(HIL).args(["scenario", "--mode", "lockstep", "--duration", seconds]).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let scenario = out.join("scenario.toml");
    std::fs::write(&scenario, &o.stdout).unwrap();

    let mut run = Run { domain: domain.clone(), children: Vec::new() };
    let log = |name: &str| std::fs::File::create(out.join(format!("{name}.log"))).unwrap();
    for name in ["logger", "controller", "trajectory"] {
        let mut c = Command::new(HIL);
        c.arg(name).args(["--domain", &domain, "--scenario"]).arg(&scenario);
        if name == "logger" {
            c.arg("--out").arg(&out);
        }
        c.stdout(Stdio::null()).stderr(log(name));
        run.children.push((name, c.spawn().unwrap()));
    }
    let started = Instant::now();
    let plant = Command::new(python)
        .arg(plant_script())
        .args(["--domain", &domain, "--scenario"])
        .arg(&scenario)
        .args(plant_args)
        .stdout(Stdio::null())
        .stderr(log("plant"))
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {python}: {e}"));
    run.children.push(("plant", plant));

    let ended = run.wait_all(Duration::from_secs(120));
    eprintln!("python plant run of {seconds} s: {:.2} s wall", started.elapsed().as_secs_f64());
    let logs = ["plant", "controller", "trajectory", "logger"]
        .map(|n| format!("--- {n}:\n{}", std::fs::read_to_string(out.join(format!("{n}.log"))).unwrap_or_default()))
        .join("\n");
    for (name, status) in &ended {
        assert!(status.is_some_and(|s| s.success()), "{name} ended {status:?}\n{logs}");
    }
    // every process left on its own and released its ports: of the domain only iceoryx2's
    // per-domain id counter (`…global_mgmt`, left by an all-Rust run too) may remain
    assert!(processes_in(&domain).is_empty(), "left running: {:?}", processes_in(&domain));
    let left = hil_interfaces::cleanup::inspect(&domain);
    let segments: Vec<_> = left.files.iter().filter(|p| !p.to_string_lossy().ends_with(".global_mgmt")).collect();
    assert!(segments.is_empty(), "shared memory left by the run: {segments:?}");
    remove_domain(&domain);
    Record { out, logs }
}

/// Tracking error x_meas − x_d of every tick as (RMS, max |·|) in mm, after checking the
/// record is complete and the loop followed a moving target.
fn tracking_mm(r: &Record, ticks_planned: u64) -> (f64, f64) {
    let s = summary(&r.out);
    assert_eq!(s["end_reason"], "completed", "{}", r.logs);
    // ticks planned = round(duration / T), and every one of them ran and was recorded
    assert_eq!(s["ticks_planned"], ticks_planned);
    assert_eq!(s["ticks"], ticks_planned);
    assert_eq!(s["samples"]["lost"], 0, "{}", s["samples"]);
    assert_eq!(s["timing"]["deadline_misses"], 0);
    assert_eq!(s["final_valve_voltage_v"], 0.0, "the plant's last act is 0 V");
    let services: Vec<&str> = s["services"].as_array().unwrap().iter().filter_map(|x| x["service"].as_str()).collect();
    assert!(services.contains(&"plant"), "the plant's hil/service_info did not reach the logger: {services:?}");

    let rows = ticks(&r.out);
    assert_eq!(rows.len() as u64, ticks_planned);
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(f(row, "tick"), i as f64, "ticks.csv is not contiguous");
    }
    // a moving target, and a piston that followed it (not both resting at 0)
    let max_abs = |col: &str| rows.iter().map(|r| f(r, col).abs()).fold(0.0, f64::max);
    assert!(max_abs("x_d_m") > 0.015, "setpoint hardly moved: {}", max_abs("x_d_m"));
    assert!(max_abs("x_m") > 0.015, "piston hardly moved: {}", max_abs("x_m"));
    let z: Vec<f64> = rows.iter().map(|r| f(r, "x_meas_m") - f(r, "x_d_m")).collect();
    assert!(z.iter().all(|e| e.is_finite()));
    let rms = (z.iter().map(|e| e * e).sum::<f64>() / z.len() as f64).sqrt() * 1e3;
    let max = z.iter().fold(0.0, |m: f64, e| m.max(e.abs())) * 1e3;
    eprintln!("python plant: tracking RMS {rms:.5} mm, max {max:.5} mm, ME {} mm", s["tracking"]["me_mm"]);
    (rms, max)
}

const FALLBACK_WARNING: &str = "no VELOCITY_VALID";

#[test]
fn a_python_plant_closes_the_loop_in_lockstep() {
    let Some(python) = python_with_iceoryx2() else { return };
    let r = run_with_python_plant(&python, "4", &[]);
    let (rms, max) = tracking_mm(&r, 8000);
    // CIRC on the nominal cylinder tracks to a few µm; an open or mis-signed loop is off by mm
    assert!(rms < 0.005 && max < 0.01, "RMS {rms} mm, max {max} mm");
    // the plant flags its velocity valid, so the controller used it
    assert!(!r.logs.contains(FALLBACK_WARNING), "{}", r.logs);
}

#[test]
fn a_plant_without_velocity_makes_the_controller_warn_once_and_estimate() {
    let Some(python) = python_with_iceoryx2() else { return };
    let r = run_with_python_plant(&python, "2", &["--no-velocity"]);
    let (rms, max) = tracking_mm(&r, 4000);
    // the controller's own estimate closes the loop too, if less tightly
    assert!(rms < 0.05 && max < 0.1, "RMS {rms} mm, max {max} mm");
    assert_eq!(r.logs.matches(FALLBACK_WARNING).count(), 1, "{}", r.logs);
}

/// `hil run --external plant` with the Python plant: the launcher starts controller,
/// trajectory and logger, waits for the plant to join (it is started with the domain and
/// the scenario the launcher printed), and records the run as usual; the launcher's own
/// summary and report follow, and nothing is left behind.
#[test]
fn hil_run_with_an_external_python_plant_records_the_run() {
    let Some(python) = python_with_iceoryx2() else { return };
    let (domain, out) = (unique_domain("pyext"), out_dir("pyext"));
    let mut run = Run { domain: domain.clone(), children: Vec::new() };
    let launcher = Command::new(HIL)
        .args(["run", "--external", "plant", "--mode", "lockstep", "--duration", "2", "--domain", &domain, "--out"])
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let scenario = out.join("scenario.toml");
    let t = Instant::now();
    while !scenario.exists() {
        assert!(t.elapsed() < Duration::from_secs(30), "no {}", scenario.display());
        std::thread::sleep(Duration::from_millis(10));
    }
    let plant = Command::new(&python)
        .arg(plant_script())
        .args(["--domain", &domain, "--scenario"])
        .arg(&scenario)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {python}: {e}"));
    run.children.push(("plant", plant));
    let o = launcher.wait_with_output().unwrap();
    let ended = run.wait_all(Duration::from_secs(30));
    let plant = run.children.pop().unwrap().1.wait_with_output().unwrap();
    let logs = format!(
        "--- launcher:\n{}\n--- plant:\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&plant.stderr)
    );
    assert_eq!(o.status.code(), Some(0), "{logs}");
    assert!(ended[0].1.is_some_and(|s| s.success()), "the plant ended {:?}\n{logs}", ended[0].1);
    assert!(logs.contains("the external plant joined"), "{logs}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("report:"), "the launcher's summary and report: {stdout}");
    let (rms, max) = tracking_mm(&Record { out: out.clone(), logs: logs.clone() }, 4000);
    assert!(rms < 0.005 && max < 0.01, "RMS {rms} mm, max {max} mm");
    assert!(processes_in(&domain).is_empty(), "left running: {:?}", processes_in(&domain));
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty(), "the launcher removes the domain's files");
}
