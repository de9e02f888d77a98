//! Foreign processes against a running run: any service may be replaced by a process of
//! someone else's making, so what the stack refuses is tested from outside it.
//!
//! * a second publisher on a one-publisher service is refused by iceoryx2, named, and the
//!   run goes on undisturbed;
//! * a process of another user (`nobody`, when the tests run as root) cannot open the run's
//!   services at all, so it cannot publish a command into it;
//! * a peer of another contract version is refused at start-up in one line naming both
//!   versions and the attribute, not with iceoryx2's raw error;
//! * `hil run --external NAME` leaves one service to a process started by hand, records the
//!   run as usual, and names the outsider when it never comes.
mod common;

use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::*;
use hil_interfaces::*;

/// The real-time runs of this file one at a time: two at once on a 2-core host share the
/// CPUs with each other's early-wake spins and miss their deadlines for reasons that are not
/// the intruder's.
static SERIAL: Mutex<()> = Mutex::new(());

/// Starts `hil run` in real time for `secs` in a fresh domain; returns (launcher, domain, out)
/// once the plant is ticking.
fn start_run(tag: &str, secs: &str) -> (std::process::Child, String, std::path::PathBuf) {
    let (domain, out) = (unique_domain(tag), out_dir(tag));
    let launcher = Command::new(HIL)
        .args(["run", "--domain", &domain, "--out"])
        .arg(&out)
        // what is tested is that the intruder does not disturb the run, not the host's
        // real-time quality: tolerate a 200 ms host stall (a loaded 2-core machine)
        .args(["--duration", secs, "--set", "timing.max_consecutive_misses=400"])
        .args(rt_priority())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    // the logger's snapshots say when tick 0 has passed (only opened once it published)
    let watcher = Domain::open(&domain, "watcher", false).unwrap();
    let mut reader = None;
    loop {
        assert!(t.elapsed() < Duration::from_secs(20), "{tag}: the run did not start");
        std::thread::sleep(Duration::from_millis(50));
        if reader.is_none() {
            reader = hil_interfaces::monitor::monitor_reader(&watcher, false).ok();
        }
        let mut running = false;
        if let Some(r) = &reader {
            while let Ok(Some(m)) = r.next() {
                running |= m.phase == hil_interfaces::monitor::PHASE_RUNNING && m.ticks > 100;
            }
        }
        if running {
            break;
        }
    }
    (launcher, domain, out)
}

#[test]
fn a_second_publisher_on_a_one_publisher_service_is_refused_and_the_run_goes_on() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (launcher, domain, out) = start_run("pub2", "3");
    {
        let intruder = Domain::open(&domain, "intruder", false).expect("joins the domain");
        let counts = pubsub_counts(&intruder.topic(&topic::COMMAND).unwrap());
        assert_eq!(counts.0, 1, "the controller publishes commands ({counts:?})");
        for (name, r) in [
            ("hil/command", intruder.publisher(&topic::COMMAND).map(|_| ())),
            ("hil/sensor", intruder.publisher(&topic::SENSOR).map(|_| ())),
            ("hil/setpoint", intruder.publisher(&topic::SETPOINT).map(|_| ())),
        ] {
            let e = r.err().unwrap_or_else(|| panic!("a second publisher on {name} was admitted"));
            let e = Chain(&e).to_string();
            println!("{name}: {e}");
            assert!(e.contains("publisher") && e.contains(name), "{name}: not named: {e}");
            assert!(e.contains("ExceedsMaxSupportedPublishers"), "{name}: the reason is named: {e}");
        }
    } // the intruder leaves the domain before the run ends
    let o = launcher.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    assert_eq!(s["end_reason"], "completed");
    assert_eq!(s["ticks"], s["ticks_planned"]);
    assert_eq!(s["samples"]["lost"], 0, "the run was not disturbed");
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty());
}

const NOBODY: libc::uid_t = 65534;

/// Why a foreign-user test cannot run here, if it cannot.
fn nobody_unavailable() -> Option<String> {
    // SAFETY: plain getters.
    if unsafe { libc::geteuid() } != 0 {
        return Some("the tests do not run as root (cannot switch to another user)".into());
    }
    let passwd = std::fs::read_to_string("/etc/passwd").unwrap_or_default();
    if !passwd.lines().any(|l| l.split(':').nth(2) == Some(&NOBODY.to_string())) {
        return Some("there is no user nobody (uid 65534)".into());
    }
    None
}

/// The helper the foreign-user test runs as `nobody`: joins the domain in
/// `HIL_FOREIGN_DOMAIN` and tries to publish a command; prints what happened.
#[test]
#[ignore = "a helper run by another test as user nobody"]
fn foreign_user_helper() {
    let domain = std::env::var("HIL_FOREIGN_DOMAIN").expect("run by foreign_user_cannot_publish_a_command");
    // SAFETY: plain getter.
    println!("FOREIGN uid {}", unsafe { libc::geteuid() });
    println!("FOREIGN root {}", hil_interfaces::host_config().global.root_path());
    let outcome = match Domain::open(&domain, "foreign", false) {
        Err(e) => format!("refused: {e}"),
        Ok(d) => match d.publisher(&topic::COMMAND) {
            Err(e) => format!("refused: {e}"),
            Ok(p) => match p.publish(hil_interfaces::Command { valve_voltage_v: 9.9, ..Default::default() }) {
                Err(e) => format!("refused: {e}"),
                Ok(()) => "published".into(),
            },
        },
    };
    println!("FOREIGN {outcome}");
}

/// A copy of the test binary that user `nobody` can execute: a fresh folder (mode 0755) in
/// the system's temporary directory holding the file (mode 0755); removed on drop.
struct NobodysCopy {
    dir: std::path::PathBuf,
    exe: std::path::PathBuf,
}

impl NobodysCopy {
    fn of(exe: &std::path::Path) -> Result<Self, String> {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(unique_domain("nobody-helper"));
        std::fs::create_dir(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let copy = Self { exe: dir.join("foreign-helper"), dir };
        let everyone = |p: &std::path::Path| std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o755));
        everyone(&copy.dir).map_err(|e| format!("cannot open {} to everyone: {e}", copy.dir.display()))?;
        std::fs::copy(exe, &copy.exe).map_err(|e| format!("cannot copy the test binary: {e}"))?;
        everyone(&copy.exe).map_err(|e| format!("cannot make {} executable: {e}", copy.exe.display()))?;
        // every folder above the copy must be enterable by others too
        let closed = copy
            .dir
            .ancestors()
            .skip(1)
            .find(|a| std::fs::metadata(a).map_or(true, |m| m.permissions().mode() & 0o001 == 0));
        match closed {
            Some(a) => Err(format!("{} cannot be entered by other users", a.display())),
            None => Ok(copy),
        }
    }
}

impl Drop for NobodysCopy {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[test]
fn a_process_of_another_user_cannot_publish_a_command() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(why) = nobody_unavailable() {
        println!("skipped: {why}");
        return;
    }
    // The test binary lives in the clone's target folder, which `nobody` may not be able to
    // enter (a clone in a 0700 folder, or under root's home): run a copy of it from a
    // folder of its own that everyone may enter, with `/` as the working directory.
    let helper = match NobodysCopy::of(&std::env::current_exe().unwrap()) {
        Ok(h) => h,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    let (launcher, domain, out) = start_run("nobody", "3");
    let mut cmd = Command::new(&helper.exe);
    cmd.args(["--ignored", "--exact", "foreign_user_helper", "--nocapture", "--test-threads=1"])
        .current_dir("/")
        // the run's own iceoryx2 root: what is tested is that its permissions keep the
        // intruder out (left to itself, it would take a root of its own: another world)
        .env(hil_interfaces::ROOT_ENV, hil_interfaces::host_config().global.root_path().to_string())
        .env("HIL_FOREIGN_DOMAIN", &domain)
        .env("HOME", "/");
    // SAFETY: setgroups/setgid/setuid are async-signal-safe; nothing else runs in the child.
    unsafe {
        cmd.pre_exec(|| {
            if libc::setgroups(0, std::ptr::null()) != 0 || libc::setgid(NOBODY) != 0 || libc::setuid(NOBODY) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let o = match cmd.output() {
        Ok(o) => o,
        Err(e) => {
            // e.g. a temporary folder mounted noexec
            let _ = launcher.wait_with_output();
            println!("skipped: the helper could not be started as nobody from {}: {e}", helper.exe.display());
            return;
        }
    };
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    if !text.contains("FOREIGN uid") {
        // e.g. a shared library of the test binary that nobody may not read
        let _ = launcher.wait_with_output();
        println!("skipped: the helper did not run as nobody: {}", String::from_utf8_lossy(&o.stderr));
        return;
    }
    println!("{text}");
    assert!(text.contains(&format!("FOREIGN uid {NOBODY}")), "{text}");
    let ours = format!("FOREIGN root {}", hil_interfaces::host_config().global.root_path());
    assert!(text.lines().any(|l| l == ours), "the helper tried the run's own root:\n{text}");
    assert!(text.contains("FOREIGN refused"), "a process of user nobody published into the run:\n{text}");
    let o = launcher.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    assert_eq!(s["end_reason"], "completed");
    // the intruder's command of exactly 9.9 V never reached the plant (a controller's own
    // command may saturate the valve on a loaded host, but it is never exactly 9.9 V)
    assert!(ticks(&out).iter().all(|r| r["u_v"] != "9.9" && r["u_applied_v"] != "9.9"));
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty());
}

/// A foreign "plant" (this test) drives the real controller and trajectory processes and
/// feeds them malformed sensor samples: the controller answers each with 0 V flagged
/// `FAULT_NON_FINITE` (NaN, ±∞) or `FAULT_INPUT_RANGE` (finite but out of range; the
/// field named) — the safe path: a plant ends the run on either.
#[test]
fn a_foreign_plants_malformed_samples_are_answered_with_0v_and_named() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let domain = unique_domain("fplant");
    let spawn = |name: &str| {
        Command::new(HIL)
            .args([name, "--domain", &domain, "--mode", "lockstep", "--duration", "60"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (controller, trajectory) = (spawn("controller"), spawn("trajectory"));
    let d = Domain::open(&domain, "foreign-plant", true).unwrap();
    let commands = d.subscriber(&topic::COMMAND, LOOP_BUFFER).unwrap();
    let waker = d.waker(ServiceId::Plant).unwrap();
    let ready = d.subscriber(&topic::READY, 8).unwrap();
    let sensor = d.publisher(&topic::SENSOR).unwrap();
    let status = d.publisher(&topic::RUN_STATUS).unwrap();
    let wake = [
        d.notifier(ServiceId::Controller, WakeReason::Tick).unwrap(),
        d.notifier(ServiceId::Trajectory, WakeReason::Tick).unwrap(),
    ];
    // the start-up barrier: both announced Ready
    let (mut seen, t) = (Vec::new(), Instant::now());
    while seen.len() < 2 {
        assert!(t.elapsed() < Duration::from_secs(20), "controller and trajectory not ready: {seen:?}");
        let _ = ready.drain(|r| {
            if !seen.contains(&r.service) {
                seen.push(r.service)
            }
        });
        waker.wait(Duration::from_millis(20));
    }
    let announce = |phase: RunPhase| {
        let st = RunStatus {
            phase: phase as u32,
            reason: if phase == RunPhase::Finished { EndReason::Interrupted as u32 } else { 0 },
            t0_mono_ns: hil_runtime::monotonic_ns(),
            period_ns: 500_000,
            ticks: 120_000,
            ..Default::default()
        };
        status.publish(st).unwrap();
        wake.iter().for_each(|n| n.notify_with(WakeReason::RunStatus));
    };
    announce(RunPhase::Running);
    std::thread::sleep(Duration::from_millis(100));
    // (what, the flag, the controller's log line)
    let bad = |k: u64| match k {
        40 => {
            Some(("position NaN", command_status::FAULT_NON_FINITE, format!("non-finite input or output at tick {k}")))
        }
        50 => Some(("p1 +inf", command_status::FAULT_NON_FINITE, format!("non-finite input or output at tick {k}"))),
        60 => {
            Some(("velocity -inf", command_status::FAULT_NON_FINITE, format!("non-finite input or output at tick {k}")))
        }
        65 => {
            Some(("position 1 m", command_status::FAULT_INPUT_RANGE, format!("sensor sample {k} refused: position_m")))
        }
        70 => Some(("p2 -50 MPa", command_status::FAULT_INPUT_RANGE, format!("sensor sample {k} refused: p2_pa"))),
        _ => None,
    };
    let mut answers = Vec::new();
    for k in 0..80u64 {
        let mut s = SensorSample {
            tick: k,
            sample_time_ns: k * 500_000,
            p1_pa: 5.0e6,
            p2_pa: 5.0e6,
            status: sensor_status::VELOCITY_VALID,
            published_mono_ns: hil_runtime::monotonic_ns(),
            ..Default::default()
        };
        match k {
            40 => s.position_m = f64::NAN,
            50 => s.p1_pa = f64::INFINITY,
            60 => s.velocity_m_per_s = f64::NEG_INFINITY,
            65 => s.position_m = 1.0,
            70 => s.p2_pa = -50e6,
            _ => {}
        }
        sensor.publish(s).unwrap();
        wake.iter().for_each(|n| n.notify());
        let t = Instant::now();
        let c = loop {
            assert!(t.elapsed() < Duration::from_secs(5), "no command for tick {k}");
            if let Some(c) = commands.next().unwrap() {
                if c.tick == k {
                    break c;
                }
            }
            waker.wait(Duration::from_millis(10));
        };
        answers.push(c);
    }
    announce(RunPhase::Finished);
    let (c, tr) = (controller.wait_with_output().unwrap(), trajectory.wait_with_output().unwrap());
    let err = String::from_utf8_lossy(&c.stderr).to_string();
    drop((sensor, status, commands, waker, ready, wake));
    drop(d);
    remove_domain(&domain);
    for c in &answers {
        let faults = command_status::FAULT_NON_FINITE | command_status::FAULT_INPUT_RANGE;
        let flagged = c.status & faults != 0;
        match bad(c.tick) {
            Some((what, flag, line)) => {
                assert_eq!(c.status & faults, flag, "tick {} ({what}) not flagged as expected: {c:?}", c.tick);
                assert_eq!(c.valve_voltage_v, 0.0, "tick {} ({what}): not the safe 0 V", c.tick);
                assert!(err.contains(&line), "{what}: '{line}' not in\n{err}");
            }
            None if c.tick < 40 => {
                assert!(!flagged && c.valve_voltage_v.is_finite(), "tick {}: {c:?}", c.tick);
            }
            None => assert!(c.valve_voltage_v.is_finite(), "tick {}: {c:?}", c.tick),
        }
    }
    assert!(c.status.success(), "controller: {err}");
    assert!(tr.status.success(), "trajectory: {}", String::from_utf8_lossy(&tr.stderr));
}

/// A peer built against the contract before it was versioned (event services of 4
/// notifiers, no `hil.contract_version` attribute) started first: a Rust service refuses it
/// at start-up with one line naming both versions and the attribute (it used to die with
/// `EventOpenError(DoesNotSupportRequestedAmountOfNotifiers)`), non-zero exit.
#[test]
fn a_peer_of_another_contract_version_is_refused_in_one_line() {
    let domain = unique_domain("contract");
    let old = Domain::open(&domain, "old-plant", true).unwrap();
    let wake: Vec<_> = ServiceId::ALL
        .iter()
        .map(|s| {
            old.node()
                .service_builder(&s.wake_service().try_into().unwrap())
                .event()
                .max_listeners(8)
                .max_notifiers(4)
                .event_id_max_value(15)
                .create()
                .unwrap()
        })
        .collect();
    for service in ["controller", "trajectory", "logger", "plant"] {
        let out = out_dir("contract");
        let mut cmd = Command::new(HIL);
        cmd.args([service, "--domain", &domain, "--mode", "lockstep", "--duration", "1"]);
        if service == "logger" {
            cmd.arg("--out").arg(&out);
        }
        let o = cmd.args(["--set", "timing.startup_timeout_ms=2000"]).output().unwrap();
        let e = stderr(&o);
        println!("{service}: {e}");
        assert!(!o.status.success(), "{service}: admitted a peer of another version\n{e}");
        let lines: Vec<&str> = e.lines().filter(|l| l.contains("contract version")).collect();
        assert_eq!(lines.len(), 1, "{service}: one line\n{e}");
        assert!(
            lines[0].contains("contract version 1 (no hil.contract_version attribute)")
                && lines[0]
                    .contains(&format!("this build speaks contract version {}", hil_interfaces::CONTRACT_VERSION))
                && lines[0].contains(&format!("hil.contract_version = \"{}\"", hil_interfaces::CONTRACT_VERSION)),
            "{service}: both versions and the attribute named: {}",
            lines[0]
        );
        assert!(!e.contains("DoesNotSupportRequestedAmountOfNotifiers"), "{service}: the raw error\n{e}");
    }
    drop(wake);
    drop(old);
    remove_domain(&domain);
}

/// Starts `hil run --external <service>` with `args`; returns (launcher, domain, out) once
/// the launcher has written the run's scenario (what the outsider is started with).
fn start_external(service: &str, args: &[&str]) -> (std::process::Child, String, std::path::PathBuf) {
    let (domain, out) = (unique_domain("ext"), out_dir("ext"));
    let launcher = Command::new(HIL)
        .args(["run", "--external", service, "--domain", &domain, "--out"])
        .arg(&out)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !out.join("scenario.toml").exists() {
        assert!(t.elapsed() < Duration::from_secs(30), "no scenario.toml in {}", out.display());
        std::thread::sleep(Duration::from_millis(10));
    }
    (launcher, domain, out)
}

/// `hil run --external controller`: the launcher starts plant, trajectory and logger, the
/// test starts the controller by hand with the run's scenario; the run is recorded as
/// usual and computes what the in-process loop computes, bit for bit.
#[test]
fn a_controller_started_by_hand_joins_a_run_with_external_controller() {
    let (launcher, domain, out) = start_external("controller", &["--mode", "lockstep", "--duration", "1"]);
    let controller = Command::new(HIL)
        .args(["controller", "--domain", &domain, "--scenario"])
        .arg(out.join("scenario.toml"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = launcher.wait_with_output().unwrap();
    let c = controller.wait_with_output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{e}\ncontroller: {}", String::from_utf8_lossy(&c.stderr));
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    assert!(e.contains("waiting up to 10000 ms (timing.startup_timeout_ms) for the external controller"), "{e}");
    assert!(e.contains("the external controller joined"), "{e}");
    let s = summary(&out);
    assert_eq!(s["end_reason"], "completed");
    assert_eq!((s["ticks"].as_u64(), s["ticks_planned"].as_u64()), (Some(2000), Some(2000)));
    assert_eq!(s["samples"]["lost"], 0);
    let me = in_process_me_m(&std::fs::read_to_string(out.join("scenario.toml")).unwrap());
    let recorded = s["tracking"]["me_mm"].as_f64().unwrap();
    assert!((me * 1e3 - recorded).abs() <= 4.0 * f64::EPSILON * recorded, "{recorded} mm, in process {} mm", me * 1e3);
    assert!(pids_of(&domain, None).is_empty(), "processes left: {:?}", pids_of(&domain, None));
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty());
}

/// An external plant that never comes: the launcher stops the others once
/// `timing.startup_timeout_ms` has passed, naming the plant and the time-out, exits 1, and
/// leaves no process and no shared memory behind.
#[test]
fn an_external_plant_that_never_joins_is_named_with_the_timeout() {
    let started = Instant::now();
    let (launcher, domain, _out) =
        start_external("plant", &["--mode", "lockstep", "--duration", "1", "--set", "timing.startup_timeout_ms=1500"]);
    let o = launcher.wait_with_output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    println!("launcher exit {} after {:.2} s\n{e}", o.status, started.elapsed().as_secs_f64());
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("the external plant did not join the run within timing.startup_timeout_ms = 1500 ms"), "{e}");
    assert!(pids_of(&domain, None).is_empty(), "processes left: {:?}", pids_of(&domain, None));
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty());
}
