//! The DAQ bridge (`[plant.io] kind = "udp"`) against the emulated device (`hil device`), through
//! `hil run`: the loop closes through datagrams in lockstep and in real time, with either
//! clock, SI frames or raw counts, and faults on the link.
mod common;
use common::*;

/// With SI frames, a lockstep run through UDP is the `plant.io.kind = "sim"` run, bit for bit.
#[test]
fn lockstep_through_udp_with_si_frames_is_bit_identical_to_the_sim_backend() {
    let (a, b) = (out_dir("udp_si"), out_dir("sim_si"));
    let common = ["--mode", "lockstep", "--duration", "1.5"];
    let o = hil_run(&a, &[&common[..], &["--set", "plant.io=udp"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = hil_run(&b, &common);
    assert!(o.status.success(), "{}", stderr(&o));
    let (ra, rb) = (ticks(&a), ticks(&b));
    assert_eq!(ra.len(), 3000);
    assert_eq!(ra.len(), rb.len());
    for (k, (x, y)) in ra.iter().zip(&rb).enumerate() {
        for c in DETERMINISTIC {
            assert_eq!(x[c], y[c], "tick {k}, column {c}");
        }
    }
    assert_eq!(summary(&a)["end_reason"], "completed");
}

/// With raw counts the bridge calibrates; the tracking differs from the sim backend's only
/// by the quantisation of the default calibration (0.1 µm encoder, 16-bit A/D and D/A).
#[test]
fn lockstep_through_udp_with_raw_counts_tracks_within_the_quantisation() {
    let (a, b) = (out_dir("udp_counts"), out_dir("sim_counts"));
    let common = ["--mode", "lockstep", "--duration", "2", "--set", "sensor.ideal=false"];
    let o = hil_run(&a, &[&common[..], &["--set", "plant.io=udp", "--set", "plant.io.encoding=counts"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = hil_run(&b, &common);
    assert!(o.status.success(), "{}", stderr(&o));
    let (sa, sb) = (summary(&a), summary(&b));
    let idx = |s: &serde_json::Value, k: &str| s["tracking"][k].as_f64().unwrap();
    println!(
        "ME / mu / sigma: counts {} / {} / {} mm, sim {} / {} / {} mm",
        idx(&sa, "me_mm"),
        idx(&sa, "mu_mm"),
        idx(&sa, "sigma_mm"),
        idx(&sb, "me_mm"),
        idx(&sb, "mu_mm"),
        idx(&sb, "sigma_mm")
    );
    // what the bridge reads is the truth to within half an encoder count
    for r in ticks(&a).iter().skip(1) {
        let (x, x_true) = (f(r, "x_meas_m"), f(r, "x_m"));
        assert!(((x / 1e-7).round() * 1e-7 - x).abs() < 1e-12, "on an encoder count: {x}");
        assert!((x - x_true).abs() <= 0.5e-7 + 1e-12, "{x} vs {x_true}");
    }
    // the D/A's 0.3 mV steps move the loop a little: the indices stay within a few counts
    // (ME, a maximum over noisy readings) and 10 % (μ, σ) of the sim backend's
    assert!((idx(&sa, "me_mm") - idx(&sb, "me_mm")).abs() <= 5e-4, "ME");
    for k in ["mu_mm", "sigma_mm"] {
        assert!((idx(&sa, k) / idx(&sb, k) - 1.0).abs() <= 0.1, "{k}");
    }
}

/// A device that falls silent: the bridge goes safe within `plant.io.timeout_ms` (or
/// after `timing.max_consecutive_misses` ticks without a reading, if sooner) and names
/// the device.
#[test]
fn a_silent_device_ends_the_run_at_0v_with_the_cause_named() {
    let out = out_dir("udp_silent");
    let o = hil_run(
        &out,
        &[
            "--mode",
            "realtime",
            "--duration",
            "3",
            "--set",
            "plant.io=udp",
            "--set",
            "plant.io.faults.silent_after_tick=600",
            "--set",
            "plant.io.timeout_ms=50",
        ],
    );
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["end_reason"], "dead_peer");
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    let ticks = s["ticks"].as_u64().unwrap();
    // silent after tick 600: 50 ms = 100 ticks later at most, plus one for the tick in hand
    assert!((601..=702).contains(&ticks), "ended after {ticks} ticks");
    // whichever comes first: 20 ticks in a row without a reading (10 ms), or the timeout
    let e = stderr(&o);
    assert!(
        e.contains("no reading from the device for timing.max_consecutive_misses ticks in a row")
            || e.contains("the device sent no valid frame for plant.io.timeout_ms"),
        "{e}"
    );
}

/// 5 % of the datagrams lost each way, the device on its own clock: the lost ticks are
/// counted as misses without a reading, and the run completes.
#[test]
fn five_percent_loss_is_counted_and_the_run_completes() {
    let out = out_dir("udp_loss");
    let o = hil_run(
        &out,
        &[
            "--mode",
            "realtime",
            "--duration",
            "2",
            "--set",
            "plant.io=udp",
            "--set",
            "plant.io.clock=external",
            "--set",
            "plant.io.faults.loss=0.05",
            "--set",
            "plant.io.faults.duplicate=0.05",
            "--set",
            "plant.io.faults.reorder=0.02",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["end_reason"], "completed");
    let rows = ticks(&out);
    let no_reading = rows.iter().filter(|r| r["plant_status"].parse::<u32>().unwrap() & (1 << 5) != 0).count();
    println!("{no_reading} of {} ticks without a reading", rows.len());
    // 5 % of 4000 sensor frames, ± a generous margin for the seeded draw
    assert!((100..=320).contains(&no_reading), "{no_reading}");
    let e = stderr(&o);
    assert!(e.contains("replayed"), "{e}");
}

/// A device that reports its own fault (`DEVICE_FAULT` in its frames) ends the run as what
/// it is — `device_fault`, detail 51, at 0 V — not as a lost peer.
#[test]
fn a_device_fault_ends_the_run_as_device_fault_at_0v() {
    let out = out_dir("udp_device_fault");
    let o = hil_run(
        &out,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "1",
            "--set",
            "plant.io=udp",
            "--set",
            "plant.io.faults.fault_after_tick=300",
        ],
    );
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["end_reason"], "device_fault");
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    assert_eq!(s["ticks"], 302, "frame 301 is the first flagged");
    let e = stderr(&o);
    assert!(e.contains("the device reported its own fault state"), "{e}");
    assert!(e.contains("device_fault") || e.contains("the I/O device reported a fault"), "{e}");
}

/// Pids of the emulated devices (`hil device --scenario <out>/scenario.toml`) of the run
/// writing into `out`.
fn device_pids(out: &std::path::Path) -> Vec<i32> {
    let scenario = out.join("scenario.toml").to_string_lossy().to_string();
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(raw) = std::fs::read(e.path().join("cmdline")) else { continue };
        let args: Vec<String> = raw.split(|b| *b == 0).map(|a| String::from_utf8_lossy(a).to_string()).collect();
        if args.get(1).is_some_and(|a| a == "device") && args.contains(&scenario) {
            v.push(pid);
        }
    }
    v
}

/// In lockstep the bridge waits for a frame as long as the rest of the stack waits for a
/// peer (`timing.watchdog_ms`), not `plant.io.timeout_ms`: a device held up for 5 × that
/// (SIGSTOP, as a host stall would) delays the run and does not end it.
#[test]
fn a_device_held_up_in_lockstep_delays_the_run_and_does_not_end_it() {
    let out = out_dir("udp_stall");
    let domain = unique_domain("udpstall");
    let launcher = std::process::Command::new(HIL)
        .args(["run", "--domain", &domain, "--out"])
        .arg(&out)
        .args(["--mode", "lockstep", "--duration", "20", "--set", "plant.io=udp"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_ticks(&domain, 1000, std::time::Duration::from_secs(30));
    let pids = device_pids(&out);
    assert_eq!(pids.len(), 1, "one emulated device: {pids:?}");
    let held = std::time::Duration::from_millis(500);
    // SAFETY: signals to the test's own child's child
    unsafe { libc::kill(pids[0], libc::SIGSTOP) };
    std::thread::sleep(held);
    // SAFETY: as above
    unsafe { libc::kill(pids[0], libc::SIGCONT) };
    let o = launcher.wait_with_output().unwrap();
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    let s = summary(&out);
    assert_eq!(s["end_reason"], "completed");
    assert_eq!(s["ticks"], 40_000);
    let line = e.lines().find(|l| l.contains("udp bridge to")).expect("the bridge's report").to_string();
    println!("held {held:?}: {line}");
    assert!(!line.contains(" 0 retries"), "the bridge retried its trigger while the device was held: {line}");
}

/// Commissioning: every channel at 0 V in counts and SI, then a pulse each way: the sign
/// check passes and the motion follows the command; a pulse beyond the valve's range is
/// refused before anything moves.
#[test]
fn bridge_check_reads_every_channel_and_checks_the_sign_of_a_pulse() {
    for step in ["1.5", "-1.5"] {
        let o = std::process::Command::new(HIL)
            .args(["bridge", "check", "--emulate", "--step", step, "--ms", "20"])
            .args(["--set", "plant.io.encoding=counts", "--set", "sensor.ideal=false"])
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{out}{}", stderr(&o));
        println!("{out}");
        for want in ["position", "p1", "p2", "position drift at 0 V", "sign OK", "valve null offset estimate"] {
            assert!(out.contains(want), "{want}: {out}");
        }
    }
    let o = std::process::Command::new(HIL).args(["bridge", "check", "--step", "50"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("plant.valve_limit_v"), "{}", stderr(&o));
}

/// The valve's null offset shows as a creep at 0 V; the check estimates it from the creep
/// and the pulse's speed (the valve taken as linear near null): within 10 % of the
/// emulated bias either way.
#[test]
fn bridge_check_estimates_the_valve_null_offset() {
    for bias in [0.02, -0.05] {
        let o = std::process::Command::new(HIL)
            .args(["bridge", "check", "--emulate", "--step=-2", "--ms", "20"])
            .args(["--set", &format!("uncertainty.valve_null_bias_v={bias}")])
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{out}{}", stderr(&o));
        let line = out.lines().find(|l| l.starts_with("valve null offset estimate:")).expect("estimate");
        let v: f64 = line.split_whitespace().nth(4).unwrap().parse().unwrap();
        println!("bias {bias} V: {line}");
        assert!((v - bias).abs() <= 0.1 * bias.abs(), "{v} vs {bias}");
    }
}

/// Damaged datagrams (truncated, wrong version, wrong magic, random bytes) and duplicates
/// among the device's frames are counted and dropped: the lockstep run is still the sim
/// backend's, bit for bit.
#[test]
fn garbage_and_duplicates_on_the_link_are_counted_and_change_nothing() {
    let (a, b) = (out_dir("udp_garbage"), out_dir("sim_garbage"));
    let common = ["--mode", "lockstep", "--duration", "1"];
    let faults =
        ["--set", "plant.io=udp", "--set", "plant.io.faults.garbage=0.2", "--set", "plant.io.faults.duplicate=0.1"];
    let o = hil_run(&a, &[&common[..], &faults].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    let line = e.lines().find(|l| l.contains("udp bridge to")).expect("the bridge's report").to_string();
    println!("{line}");
    let count = |what: &str| -> u64 {
        let i = line.find(what).unwrap_or_else(|| panic!("{what}: {line}"));
        line[..i].trim_end().rsplit(' ').next().unwrap().parse().unwrap()
    };
    // 2000 frames: about 400 damaged (a quarter of them of version 2) and 200 duplicates
    assert!(count(" malformed") > 150, "{line}");
    assert!(count(" wrong version") > 50, "{line}");
    assert!(count(" replayed") > 100, "{line}");
    let o = hil_run(&b, &common);
    assert!(o.status.success(), "{}", stderr(&o));
    let (ra, rb) = (ticks(&a), ticks(&b));
    assert_eq!(ra.len(), rb.len());
    for (k, (x, y)) in ra.iter().zip(&rb).enumerate() {
        for c in DETERMINISTIC {
            assert_eq!(x[c], y[c], "tick {k}, column {c}");
        }
    }
}
