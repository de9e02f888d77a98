//! A device in another language: `examples/python/device.py`, written from the protocol
//! documents alone, is the DAQ bridge's device in a lockstep `hil run` — on loopback, with
//! `plant.io.emulate = false` so the launcher leaves the address to it. Its cylinder is the
//! emulated one, stepped in the same order, so the run is the emulated device's, bit for bit;
//! and its own fault state ends the run as `device_fault`. Needs Python ≥ 3.11 (the standard
//! library only): `HIL_PYTHON`, set by .ci/run.
mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

/// The Python interpreter: `HIL_PYTHON` (set by .ci/run), else none.
fn python() -> Option<String> {
    let py = std::env::var("HIL_PYTHON").ok().filter(|p| !p.is_empty());
    let ci = std::env::var("CI").is_ok_and(|v| v == "true");
    match py {
        Some(p) => Some(p),
        None if ci => panic!("CI=true but HIL_PYTHON (the venv of .ci/run) is not set"),
        None => {
            eprintln!("SKIPPED the Python device: HIL_PYTHON is not set (.ci/run sets it)");
            None
        }
    }
}

fn device_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/device.py")
}

/// The device process: killed when dropped (also when an assertion fails).
struct Device(Child);

impl Drop for Device {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

impl Device {
    /// Waits for the device to end on its own (after the bridge's SAFE); its exit code.
    fn wait(&mut self, timeout: Duration) -> Option<i32> {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(s) = self.0.try_wait().unwrap() {
                return s.code();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

/// A scenario for a device at `addr` (a free loopback port), lockstep, `seconds` long.
fn scenario(dir: &Path, addr: &str, emulate: bool, seconds: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let file = dir.join("device-scenario.toml");
    let text = format!(
        "[run]\nmode = \"lockstep\"\nduration_s = {seconds}\n\n[plant.io]\nkind = \"udp\"\naddr = \"{addr}\"\nemulate = {emulate}\n"
    );
    std::fs::write(&file, text).unwrap();
    file
}

fn free_loopback_port() -> String {
    let probe = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    probe.local_addr().unwrap().to_string()
}

/// One lockstep run through the Python device (`device_args` added to its command line):
/// the run's output folder, its stderr, and the device's exit code.
fn run_through_python(python: &str, tag: &str, seconds: &str, device_args: &[&str]) -> (PathBuf, String, Option<i32>) {
    let out = out_dir(tag);
    let addr = free_loopback_port();
    let file = scenario(&out.with_extension("in"), &addr, false, seconds);
    let log = std::fs::File::create(out.with_extension("device.log")).unwrap();
    let mut device = Device(
        Command::new(python)
            .arg(device_script())
            .arg("--scenario")
            .arg(&file)
            .args(device_args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {python}: {e}")),
    );
    // it listens before the bridge's first trigger (a trigger before is retried anyway)
    std::thread::sleep(Duration::from_millis(300));
    let started = Instant::now();
    let o = hil_run(&out, &["--scenario", file.to_str().unwrap()]);
    eprintln!("{tag}: {seconds} s lockstep through the Python device: {:.2} s wall", started.elapsed().as_secs_f64());
    let code = device.wait(Duration::from_secs(10));
    let dlog = std::fs::read_to_string(out.with_extension("device.log")).unwrap_or_default();
    let e = format!("{}\n--- device.py:\n{dlog}", stderr(&o));
    assert!(!e.contains("device: listening"), "the launcher started its own emulator: {e}");
    (out, e, code)
}

#[test]
fn a_python_device_on_loopback_closes_the_loop_and_matches_the_emulated_device() {
    let Some(python) = python() else { return };
    let (out, e, code) = run_through_python(&python, "pydev", "1.5", &[]);
    let s = summary(&out);
    assert_eq!(s["end_reason"], "completed", "{e}");
    assert_eq!((s["ticks"].as_u64(), s["ticks_planned"].as_u64()), (Some(3000), Some(3000)), "{e}");
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    assert_eq!(code, Some(0), "the device leaves on the bridge's SAFE: {e}");
    let line = e.lines().find(|l| l.contains("udp bridge to")).expect("the bridge's report").to_string();
    println!("{line}");
    assert!(line.contains(" 3000 frames"), "{line}");

    // the same scenario with the launcher's emulated device
    let emulated = out_dir("pydev_emulated");
    let file = scenario(&emulated.with_extension("in"), "127.0.0.1:0", true, "1.5");
    let o = hil_run(&emulated, &["--scenario", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (ra, rb) = (ticks(&out), ticks(&emulated));
    assert_eq!(ra.len(), rb.len());
    let moved = ra.iter().map(|r| f(r, "x_m").abs()).fold(0.0, f64::max);
    assert!(moved > 0.015, "the piston followed the trajectory: {moved} m");
    for (k, (x, y)) in ra.iter().zip(&rb).enumerate() {
        for c in DETERMINISTIC {
            assert_eq!(x[c], y[c], "tick {k}, column {c}");
        }
    }
}

#[test]
fn a_python_devices_own_fault_ends_the_run_as_device_fault_at_0v() {
    let Some(python) = python() else { return };
    let (out, e, code) = run_through_python(&python, "pydev_fault", "1", &["--fault-after-tick", "400"]);
    let s = summary(&out);
    assert_eq!(s["end_reason"], "device_fault", "{e}");
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    assert_eq!(s["ticks"], 402, "frame 401 is the first flagged: {e}");
    assert!(e.contains("the device reported its own fault state"), "{e}");
    assert_eq!(code, Some(0), "{e}");
}
