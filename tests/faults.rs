//! The fault matrix: every service × {SIGKILL, SIGSTOP} × {real time, lockstep}, and SIGTERM
//! to a service other than the plant (it leaves the run: exit 5), at a seeded random moment of a run started by `hil run`. Each case checks that the launcher
//! exits with 3 naming the process and how it failed, that no process and nothing of the
//! domain is left, that the valve ended at 0 V wherever the plant lived, that the record
//! holds the run up to the fault, and that a new run works right after.
mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

/// One case; `seed` picks the moment (printed, so a failure can be rerun). Returns false
/// when the run had already ended (a host stall on a loaded machine can end a real-time
/// run as a dead peer before the fault is injected): the case is then run again.
fn case(victim: &str, signal: i32, mode: &str, seed: u64) -> bool {
    let delay_ms = 700 + (seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407) >> 33) % 900;
    let (domain, out) = (unique_domain(&format!("f{victim}")), out_dir(&format!("f{victim}")));
    let tag = format!("{victim} signal {signal} {mode} after {delay_ms} ms (seed {seed})");
    println!("case: {tag}");
    let mut launcher = Command::new(HIL)
        .args(["run", "--domain", &domain, "--out"])
        .arg(&out)
        // (lockstep runs ~80 000 ticks/s here: 600 s of run time outlast the fault)
        .args(["--mode", mode, "--duration", "600", "--set", "timing.watchdog_ms=500"])
        .args(if mode == "realtime" { rt_priority() } else { Vec::new() })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // the fault comes during the run: a busy host may take long to start one
    wait_for_ticks(&domain, 10, Duration::from_secs(60));
    std::thread::sleep(Duration::from_millis(delay_ms));
    let pids = pids_of(&domain, Some(victim));
    if pids.is_empty() {
        let _ = launcher.wait();
        println!("{tag}: the run had ended before the fault; again");
        return false;
    }
    assert_eq!(pids.len(), 1, "{tag}: the {victim} process ({pids:?})");
    // SAFETY: kill(2) on a process of this test's run.
    unsafe { libc::kill(pids[0], signal) };
    let killed = Instant::now();
    let status = loop {
        if let Some(s) = launcher.try_wait().unwrap() {
            break s;
        }
        assert!(killed.elapsed() < Duration::from_secs(90), "{tag}: the launcher did not exit");
        std::thread::sleep(Duration::from_millis(20));
    };
    let took = killed.elapsed();
    let o = launcher.wait_with_output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    println!("{tag}: launcher exit {status} {:.2} s after the signal", took.as_secs_f64());
    assert_eq!(status.code(), Some(3), "{tag}\n{stderr}");
    // (the launcher's end-of-run limits count time without progress: on a busy host a
    // starved logger still writing the record holds it longer)
    assert!(took < Duration::from_secs(60), "{tag}: took {took:?}");
    let how = match signal {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "stopped on a signal (SIGINT, SIGTERM or SIGHUP) before the end of the run",
        _ => "stopped",
    };
    assert!(
        stderr.contains(&format!("the {victim} process")) && stderr.contains(how),
        "{tag}: cause not named\n{stderr}"
    );
    assert!(pids_of(&domain, None).is_empty(), "{tag}: processes left: {:?}", pids_of(&domain, None));
    let left = hil_interfaces::cleanup::inspect(&domain);
    assert!(left.files.is_empty(), "{tag}: shared memory left {:?}", left.files);
    // wherever the plant lives, its last act is 0 V, and it ends by itself (never killed)
    let plant_lives = victim != "plant";
    if plant_lives {
        assert!(!stderr.contains("hil: plant killed"), "{tag}: the plant was killed\n{stderr}");
        assert!(stderr.contains("valve at 0 V"), "{tag}: the plant did not announce 0 V\n{stderr}");
    }
    if victim != "logger" {
        let s = summary(&out);
        assert_eq!(s["failure"]["process"], victim, "{tag}");
        if plant_lives {
            assert_eq!(s["final_valve_voltage_v"], 0.0, "{tag}: the plant's last act is 0 V");
            assert_eq!(s["end_reason"], "dead_peer", "{tag}");
            assert!(stdout.contains(&format!("failed: the {victim} process")), "{tag}\n{stdout}");
        }
        let rows = ticks(&out);
        assert!(rows.len() as u64 >= s["ticks"].as_u64().unwrap().saturating_sub(1), "{tag}: record incomplete");
        assert!(!rows.is_empty(), "{tag}");
    } else if plant_lives {
        // the launcher's summary of the record: the logger named, the plant's last act 0 V
        let s = summary(&out);
        assert_eq!(s["failure"]["process"], "logger", "{tag}");
        assert_eq!(s["final_valve_voltage_v"], 0.0, "{tag}: the plant's last act is 0 V");
        if signal == libc::SIGSTOP {
            // the stalled logger is the plant's to judge: after logger.stall_ms, named (in
            // lockstep: its lossless sends to the full logger gave up)
            if mode == "realtime" {
                assert!(stderr.contains("plant: the logger has published nothing"), "{tag}\n{stderr}");
            } else {
                // lockstep: whichever sender the full logger holds back first decides — the
                // plant's own send gives up and names the logger, or the held controller or
                // trajectory leaves the plant without command k until its watchdog; either
                // way the plant ends the run itself at 0 V and the record names the logger
                // (asserted above)
                assert!(
                    (stderr.contains("plant: a subscriber of the data topics took no sample")
                        && stderr.contains("the logger process is stopped"))
                        || stderr.contains("command missing (dead or stopped peer)"),
                    "{tag}\n{stderr}"
                );
            }
        }
    }
    true
}

fn seed() -> u64 {
    std::env::var("HIL_FAULT_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
    })
}

fn matrix(mode: &str) {
    let base = seed();
    println!("fault matrix {mode}: HIL_FAULT_SEED={base}");
    for (i, victim) in ["plant", "controller", "trajectory", "logger"].into_iter().enumerate() {
        // SIGTERM stops the plant cleanly (the run's end, `sigterm_and_sighup_are_clean_stops`);
        // any other service it takes out of the run, which must then name it
        let signals: &[i32] = if victim == "plant" {
            &[libc::SIGKILL, libc::SIGSTOP]
        } else {
            &[libc::SIGKILL, libc::SIGSTOP, libc::SIGTERM]
        };
        for (j, &signal) in signals.iter().enumerate() {
            let seed = base.wrapping_add((i * 3 + j) as u64 * 1000);
            assert!(
                (0..3).any(|r| case(victim, signal, mode, seed + r)),
                "{victim} {signal} {mode}: three runs ended early"
            );
        }
    }
    // and a run right after works
    let out = out_dir("after");
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "0.5"]);
    assert!(o.status.success(), "{}", common::stderr(&o));
}

#[test]
fn every_service_killed_or_stopped_in_real_time_ends_the_run_cleanly() {
    matrix("realtime");
}

#[test]
fn every_service_killed_or_stopped_in_lockstep_ends_the_run_cleanly() {
    matrix("lockstep");
}

#[test]
fn sigterm_and_sighup_are_clean_stops() {
    for signal in [libc::SIGTERM, libc::SIGHUP] {
        assert!((0..3).any(|_| clean_stop(signal)), "signal {signal}: three runs ended early");
    }
}

/// One SIGTERM/SIGHUP case; false when the run had ended before the signal (a host stall
/// of 10 ms, `timing.max_consecutive_misses`, on a loaded machine): then it is run again.
fn clean_stop(signal: i32) -> bool {
    let (domain, out) = (unique_domain("term"), out_dir("term"));
    let mut launcher = Command::new(HIL)
        .args(["run", "--domain", &domain, "--out"])
        .arg(&out)
        .args(["--duration", "60", "--set", "timing.max_consecutive_misses=100000"])
        .args(rt_priority())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1200));
    // the plant alone: it stops at a tick boundary, at 0 V, and the run ends cleanly
    let plant = pids_of(&domain, Some("plant"));
    if plant.is_empty() {
        let _ = launcher.wait();
        println!("signal {signal}: the run had ended before the signal ({}); again", summary(&out)["end_reason"]);
        return false;
    }
    // SAFETY: kill(2) on a process of this test's run.
    unsafe { libc::kill(plant[0], signal) };
    let status = launcher.wait().unwrap();
    assert_eq!(status.code(), Some(0), "signal {signal}");
    let s = summary(&out);
    assert_eq!(s["end_reason"], "interrupted", "signal {signal}");
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    assert_eq!(ticks(&out).len() as u64, s["ticks"].as_u64().unwrap());
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty());
    true
}

#[test]
fn an_envelope_breach_ends_the_run_at_0v_with_the_limit_named() {
    for (set, detail) in [("safety.position_max_m=0.005", "position"), ("safety.max_velocity_m_per_s=0.01", "velocity")]
    {
        let out = out_dir("env");
        let o = hil_run(&out, &["--mode", "lockstep", "--duration", "3", "--set", set, "--set", "sensor.ideal=false"]);
        assert_eq!(o.status.code(), Some(3), "{set}: {}", common::stderr(&o));
        let s = summary(&out);
        assert_eq!(s["end_reason"], "envelope", "{set}");
        assert_eq!(s["final_valve_voltage_v"], 0.0);
        let e = common::stderr(&o);
        assert!(e.contains(detail), "{set}: the breach is named\n{e}");
        let last = ticks(&out).pop().unwrap();
        assert_eq!(f(&last, "u_applied_v"), 0.0, "{set}");
    }
}

#[test]
fn a_stalled_logger_is_absorbed_for_stall_ms_then_the_plant_ends_the_run_at_0v() {
    let stall_ms = 1000u64;
    let (domain, out) = (unique_domain("stall"), out_dir("stall"));
    let launcher = Command::new(HIL)
        .args(["run", "--domain", &domain, "--out"])
        .arg(&out)
        .args(["--duration", "60", "--set", &format!("logger.stall_ms={stall_ms}")])
        .args(["--set", "timing.max_consecutive_misses=100000"])
        .args(rt_priority())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1200));
    // (a loaded host may take longer to start the four processes)
    let started = Instant::now();
    let (logger, plant) = loop {
        let (l, p) = (pids_of(&domain, Some("logger")), pids_of(&domain, Some("plant")));
        if (l.len() == 1 && p.len() == 1) || started.elapsed() > Duration::from_secs(10) {
            break (l, p);
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(logger.len() == 1 && plant.len() == 1, "{logger:?} {plant:?}");
    // the ticks recorded when the logger is stopped (its last snapshot: at most that many)
    let before = monitor_ticks(&domain, Duration::from_secs(10));
    // SAFETY: kill(2) on a process of this test's run.
    unsafe { libc::kill(logger[0], libc::SIGSTOP) };
    let stopped = Instant::now();
    // the plant goes on until the logger has been silent for stall_ms, then ends by itself
    while pids_of(&domain, Some("plant")).contains(&plant[0]) {
        assert!(stopped.elapsed() < Duration::from_secs(10), "the plant did not end the run");
        std::thread::sleep(Duration::from_millis(5));
    }
    let plant_ran = stopped.elapsed();
    let o = launcher.wait_with_output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    let took = stopped.elapsed();
    println!("logger stopped: the plant ended {plant_ran:?} later, the launcher {took:?} later");
    assert_eq!(o.status.code(), Some(3), "{stderr}");
    // the logger's last snapshot may be up to 100 ms older than the stop
    let ms = plant_ran.as_millis() as u64;
    assert!(ms + 150 >= stall_ms, "ended after {ms} ms, before logger.stall_ms = {stall_ms}\n{stderr}");
    assert!(ms <= stall_ms + 1500, "ended {ms} ms after the stop\n{stderr}");
    assert!(stderr.contains("plant: the logger has published nothing for"), "{stderr}");
    assert!(stderr.contains(&format!("logger.stall_ms = {stall_ms}")), "{stderr}");
    assert!(stderr.contains("valve at 0 V") && !stderr.contains("hil: plant killed"), "{stderr}");
    assert!(stdout.contains("failed: the logger process stopped"), "{stdout}");
    let s = summary(&out);
    assert_eq!(s["failure"]["process"], "logger");
    assert_eq!(s["final_valve_voltage_v"], 0.0, "the plant's last act is 0 V, in the record");
    // the logger, resumed at the end of the run, wrote its own summary (not a rebuild)
    assert_eq!(s["end_reason"], "dead_peer", "{s}");
    // the plant kept ticking through the stall: its tick count is past the ticks recorded
    // at the stop by the stall's length (the logger, resumed once the plant has ended the
    // run, then writes what its buffers held)
    let ran: u64 = stderr
        .lines()
        .filter(|l| l.contains("plant:") && l.contains("valve at 0 V"))
        .find_map(|l| l.split(" after ").nth(1)?.split(" ticks").next()?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no tick count in\n{stderr}"));
    let recorded = ticks(&out).len() as u64;
    println!("{before} ticks recorded at the stop, the plant ran {ran}, the record holds {recorded}");
    assert!(
        ran >= before + (stall_ms - 150) * 2,
        "the plant ran {ran} ticks, {before} were recorded at the stop: it did not go on through the stall"
    );
    assert!(recorded >= before, "the record lost ticks it held at the stop: {recorded} < {before}");
    assert!(pids_of(&domain, None).is_empty());
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty());
}

/// A controller held stopped (SIGSTOP) makes the plant end the run at 0 V (lockstep: its
/// watchdog); the launcher then ends the stopped child at once (SIGTERM + SIGCONT, SIGKILL
/// after a short grace) instead of after its 5 s limit: it exits within a second of the
/// plant (asserted with a generous 3 s bound on a shared host; the figure is printed).
#[test]
fn a_stopped_controller_is_ended_right_after_the_plant_ends_the_run() {
    let (domain, out) = (unique_domain("stopc"), out_dir("stopc"));
    let mut launcher = Command::new(HIL)
        .args(["run", "--domain", &domain, "--out"])
        .arg(&out)
        .args(["--mode", "lockstep", "--duration", "600", "--set", "timing.watchdog_ms=500"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_ticks(&domain, 10, Duration::from_secs(60));
    let (controller, plant) = (pids_of(&domain, Some("controller")), pids_of(&domain, Some("plant")));
    assert!(controller.len() == 1 && plant.len() == 1, "{controller:?} {plant:?}");
    // SAFETY: kill(2) on a process of this test's run.
    unsafe { libc::kill(controller[0], libc::SIGSTOP) };
    let stopped = Instant::now();
    // the plant ends the run by itself (a zombie until the launcher reaps it counts as gone)
    while hil_node::process_liveness(plant[0] as u32) != hil_node::Liveness::Gone {
        assert!(stopped.elapsed() < Duration::from_secs(30), "the plant did not end the run");
        std::thread::sleep(Duration::from_millis(2));
    }
    let plant_ended = Instant::now();
    let status = loop {
        if let Some(s) = launcher.try_wait().unwrap() {
            break s;
        }
        assert!(plant_ended.elapsed() < Duration::from_secs(60), "the launcher did not exit");
        std::thread::sleep(Duration::from_millis(5));
    };
    let after = plant_ended.elapsed();
    let o = launcher.wait_with_output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    println!(
        "controller stopped: the plant ended the run {:.3} s later, the launcher exited {:.3} s after the plant",
        (plant_ended - stopped).as_secs_f64(),
        after.as_secs_f64()
    );
    assert_eq!(status.code(), Some(3), "{stderr}");
    assert!(after < Duration::from_secs(3), "the launcher exited {after:?} after the plant\n{stderr}");
    assert!(stderr.contains("the controller process is stopped"), "{stderr}");
    assert!(stdout.contains("failed: the controller process stopped"), "{stdout}");
    let s = summary(&out);
    assert_eq!(s["end_reason"], "dead_peer");
    assert_eq!(s["failure"]["process"], "controller");
    assert_eq!(s["final_valve_voltage_v"], 0.0, "the plant's last act is 0 V");
    assert!(pids_of(&domain, None).is_empty(), "processes left: {:?}", pids_of(&domain, None));
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty());
}

/// The launcher itself killed: its services end the run (the plant at 0 V) and the last of
/// them to leave takes the domain's shared memory with it.
#[test]
fn a_killed_launcher_leaves_no_process_and_no_shared_memory() {
    let (domain, out) = (unique_domain("klaunch"), out_dir("klaunch"));
    let mut launcher = spawn_lockstep(&domain, &out, 600, &[]);
    launcher.kill().unwrap();
    let _ = launcher.wait();
    let t = Instant::now();
    loop {
        let (pids, files) = (pids_of(&domain, None), hil_interfaces::cleanup::inspect(&domain).files);
        if pids.is_empty() && files.is_empty() {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(30), "left: processes {pids:?}, files {files:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let s = summary(&out);
    assert_eq!(s["final_valve_voltage_v"], 0.0, "the plant's last act is 0 V");
}
