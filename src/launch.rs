//! Starting, supervising and stopping the four service processes of one run.
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use hil_logger::Summary;
use hil_scenario::Scenario;
use hil_scenario::ScenarioArgs;

use crate::exit::{invalid, ExitStatus};
use crate::summary_table::print_summary;
use crate::supervise::{describe_exit, Failure, Group};

/// How a run went.
pub struct Outcome {
    /// Every service exited cleanly and the logger wrote its summary.
    pub ok: bool,
    /// `summary.json`, if written.
    pub summary: Option<Summary>,
    /// The process that died and how, if one did.
    pub failure: Option<Failure>,
    /// The external service never joined the run (`hil run --external`).
    pub outsider_missing: bool,
}

/// A fresh domain name: never shared by two runs on one host.
pub fn fresh_domain() -> String {
    use std::sync::atomic::AtomicU32;
    static N: AtomicU32 = AtomicU32::new(0);
    let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos());
    format!("run{}x{:x}n{}", std::process::id(), nanos % (1u128 << 48), N.fetch_add(1, Ordering::SeqCst))
}

/// `runs/<time>-<scenario>-<mode>`, created here and so this run's alone: two runs started in
/// the same second get `…-2`, `…-3` (a folder shared by two loggers is two records spliced).
fn claim_default_out(s: &Scenario) -> anyhow::Result<PathBuf> {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let safe: String =
        s.name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
    claim_in(Path::new("runs"), &format!("{secs}-{safe}-{}", s.run.mode.as_str()))
}

/// `runs/base`, or the first free of `runs/base-2`, `runs/base-3`…, created.
fn claim_in(runs: &Path, base: &str) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(runs).with_context(|| format!("cannot create {}", runs.display()))?;
    for n in 1u32.. {
        let dir = runs.join(if n == 1 { base.to_string() } else { format!("{base}-{n}") });
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("cannot create {}", dir.display())),
        }
    }
    unreachable!("a free name among 2³² of them")
}

/// The files of a run's record: a run into a folder holding any of them would overwrite that
/// record, and mix what it does not rewrite (a params.csv of changes it never took, which a
/// later `hil tune` and `hil replay` would read as this run's) into the new one.
pub const RUN_RECORD_FILES: [&str; 5] = ["summary.json", "ticks.csv", "run.mcap", "params.csv", "scenario.toml"];

/// Refuses an output folder that holds a record already (any of `files`), naming them: what
/// is recorded is never lost to a mistyped `--out`.
pub fn refuse_a_record_in(dir: &Path, files: &[&str], what: &str) -> anyhow::Result<()> {
    let found: Vec<&str> = files.iter().copied().filter(|f| dir.join(f).exists()).collect();
    if found.is_empty() {
        return Ok(());
    }
    Err(invalid(format!(
        "--out {}: holds {what} already ({}); a new one would overwrite it: choose another --out, or remove that folder",
        dir.display(),
        found.join(", ")
    )))
}

/// Refuses a domain where services of a run are alive: the new run's services could not join
/// its ports, and would fail as a fault after its logger had emptied `--out`. A tool attached
/// to the domain (a monitor waiting for the run) is no run.
fn refuse_a_live_domain(domain: &str, external: Option<&str>) -> anyhow::Result<()> {
    let mut live = hil_interfaces::cleanup::live_services(domain);
    live.retain(|s| Some(*s) != external);
    if live.is_empty() {
        return Ok(());
    }
    Err(invalid(format!(
        "--domain {domain}: in use by a live run (its {} alive; `hil domains` lists it): choose another, or leave \
         --domain out for a fresh one",
        live.join(", ")
    )))
}

/// `hil run`: 0 completed, 2 refused before start, 3 the run failed, 1 it could not be run
/// (also: the `external` service never joined).
pub fn run(
    args: &ScenarioArgs,
    out: Option<PathBuf>,
    domain: Option<String>,
    force: bool,
    external: Option<&'static str>,
) -> anyhow::Result<ExitCode> {
    let scenario = args.load().map_err(|e| invalid(e.to_string()))?;
    let check = crate::gains::preflight(&scenario, force).map_err(|e| invalid(e.to_string()))?;
    say!("hil: {check}");
    let domain = domain.unwrap_or_else(fresh_domain);
    hil_interfaces::validate_domain(&domain).map_err(|e| invalid(e.to_string()))?;
    // (an outsider may have joined the domain before the launcher: it is awaited there)
    refuse_a_live_domain(&domain, external)?;
    check_cpus(&scenario, &allowed_cpus()).map_err(invalid)?;
    let claimed = out.as_ref().is_none_or(|dir| !dir.exists());
    let out = match out {
        Some(dir) => {
            // an outside logger started first has opened its files in the folder already
            let files: &[&str] = if external == Some("logger") { &[] } else { &RUN_RECORD_FILES };
            refuse_a_record_in(&dir, files, "a run's record")?;
            // created now: a folder that cannot be is said so, not measured for free space
            std::fs::create_dir_all(&dir).with_context(|| format!("cannot create --out {}", dir.display()))?;
            dir
        }
        None => claim_default_out(&scenario)?,
    };
    if let Err(e) = check_room(&out, record_bytes(&scenario), force) {
        if claimed {
            let _ = std::fs::remove_dir(&out);
        }
        return Err(e);
    }
    let outcome = launch_with(&scenario, &out, &domain, false, external)?;
    if outcome.outsider_missing {
        return Ok(ExitStatus::Error.into());
    }
    if let Some(f) = &outcome.failure {
        record_failure(&out, f);
    }
    if let Some(summary) = &outcome.summary {
        print_summary(summary, &out);
        if let Some(f) = &outcome.failure {
            println!("failed: the {} process {}", f.process, f.how);
        }
        match crate::report::write_run_report(&out, summary, &scenario.to_toml()) {
            Ok(()) => println!("report: {}", out.join("report.html").display()),
            Err(e) => say!("hil: cannot write report.html: {:#}", anyhow::Error::from(e)),
        }
    }
    Ok(if outcome.ok { ExitCode::SUCCESS } else { ExitStatus::Fault.into() })
}

/// The estimated size of a run's record (`hil_logger::record_size_estimate_bytes`).
pub fn record_bytes(s: &Scenario) -> u64 {
    hil_logger::record_size_estimate_bytes(s.ticks(), s.logger.mcap.then_some(s.logger.mcap_encoding))
}

/// Free bytes for an unprivileged writer on the file system that holds `path` (or, for a
/// folder still to be made, its nearest existing parent), if the system says.
pub fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let abs = std::path::absolute(path).ok()?;
    let existing = abs.ancestors().find(|a| a.exists())?;
    let c = std::ffi::CString::new(existing.as_os_str().as_bytes()).ok()?;
    // SAFETY: a NUL-terminated path and a statvfs for the call to fill.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return None;
    }
    Some((st.f_bavail as u64).saturating_mul(st.f_frsize as u64))
}

/// Refuses (exit 2) an output folder whose file system has less free space than `need`
/// bytes, naming both figures, unless `force`; a free space the system does not tell is
/// no reason to refuse.
pub fn check_room(out: &Path, need: u64, force: bool) -> anyhow::Result<()> {
    let Some(free) = free_bytes(out) else { return Ok(()) };
    if free >= need {
        return Ok(());
    }
    let mib = |b: u64| b as f64 / 1048576.0;
    let text = format!(
        "{}: {:.1} MiB free, the record needs about {:.1} MiB (ticks.csv, run.mcap and report at the measured \
         bytes per tick; logger.mcap = false or a shorter run needs less)",
        out.display(),
        mib(free),
        mib(need)
    );
    if force {
        say!("hil: warning: {text}; running anyway (--force)");
        return Ok(());
    }
    Err(invalid(format!("{text}; --force runs anyway")))
}

/// Plant and controller only ever run in turn (the plant waits for command k, the
/// controller for sample k), so they can share one CPU, and on a VM a wake-up across CPUs
/// is an inter-processor interrupt into a halted vCPU. Measured on the development machine:
/// lockstep 14 000 ticks/s apart, 83 000 on one CPU; real time, loop latency p50 17 µs
/// instead of 32–96 µs and 0.3 % deadline misses instead of 0.8–3.5 %. So unless the
/// scenario pins either of them, both go on one CPU — the next of the allowed CPUs for
/// every run this process starts, so parallel runs (`hil compare`) spread — and the
/// effective placement is what `scenario.toml` records. The trajectory and logger stay
/// unpinned.
///
/// A spinning pair is the opposite case: each polls while the other computes, so on one
/// CPU a spinner would hold the CPU its peer needs. Spinning lockstep
/// (`timing.lockstep_wait = "spin"`) puts them on two CPUs, the next two: left to the
/// scheduler they were moved onto one CPU for hundreds of ticks at a time, each then
/// handing over only at its yield (13 µs a stage instead of 0.5–1.7 µs); 85 000 ticks/s
/// unpinned against 136 000 – 145 000 apart on the same host. A spinning controller in
/// real time stays with the scheduler: at SCHED_FIFO its wake-ups already go to the CPU
/// that runs the lower priority.
pub fn place_loop_pair(s: &Scenario) -> Scenario {
    use hil_scenario::{Mode, WaitStrategy};
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(usize::MAX);
    let mut s = s.clone();
    let r = &s.realtime;
    let cpus = allowed_cpus();
    if r.cpu_plant != -1 || r.cpu_controller != -1 || cpus.len() < 2 {
        return s;
    }
    let spinning = match s.run.mode {
        Mode::Lockstep => s.timing.lockstep_wait == WaitStrategy::Spin,
        Mode::Realtime => s.timing.controller_wait == WaitStrategy::Spin,
    };
    // a spinning pair apart takes both CPUs of a small host: only where no follower is
    // pinned (a spinner beside a pinned follower is what `Scenario::validate` refuses)
    let followers_pinned = r.cpu_trajectory != -1 || r.cpu_logger != -1;
    if spinning && (s.run.mode == Mode::Realtime || followers_pinned) {
        return s;
    }
    // the first run starts at a CPU picked by the pid, so separate launchers spread too
    let _ = NEXT.compare_exchange(usize::MAX, std::process::id() as usize, Ordering::SeqCst, Ordering::SeqCst);
    let (plant, controller) = pair_cpus(&cpus, NEXT.fetch_add(1, Ordering::SeqCst), spinning);
    s.realtime.cpu_plant = plant as i32;
    s.realtime.cpu_controller = controller as i32;
    s
}

/// The CPUs of the loop pair of the `n`-th run among `cpus` (at least one): one CPU for
/// both, or the next two for a spinning pair.
fn pair_cpus(cpus: &[usize], n: usize, apart: bool) -> (usize, usize) {
    let at = |i: usize| cpus[i % cpus.len()];
    if apart {
        (at(n.wrapping_mul(2)), at(n.wrapping_mul(2).wrapping_add(1)))
    } else {
        (at(n), at(n))
    }
}

/// Refuses a `realtime.cpu_*` this host does not let the run use (the scenario's own check
/// allows any CPU number, for a scenario written for another host): pinned there, the service
/// would run unpinned with a warning, and the run be timed as it was not set up.
fn check_cpus(s: &Scenario, allowed: &[usize]) -> Result<(), String> {
    let r = &s.realtime;
    let keys = [
        ("cpu_plant", r.cpu_plant),
        ("cpu_controller", r.cpu_controller),
        ("cpu_trajectory", r.cpu_trajectory),
        ("cpu_logger", r.cpu_logger),
    ];
    match keys.iter().find(|(_, v)| *v >= 0 && allowed.binary_search(&(*v as usize)).is_err() && !allowed.is_empty()) {
        None => Ok(()),
        Some((key, v)) => Err(format!(
            "realtime.{key}: CPU {v} is not one this host lets the run use: allowed -1 (not pinned) or {}",
            allowed.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(", ")
        )),
    }
}

/// The CPUs this process may run on.
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: cpu_set_t is plain data that sched_getaffinity fills.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect()
    }
}

/// A UDP port on `ip` that is free now (for an emulated device).
pub fn free_udp_port(ip: std::net::IpAddr) -> anyhow::Result<std::net::SocketAddr> {
    let probe = std::net::UdpSocket::bind((ip, 0)).context("no free UDP port")?;
    Ok(probe.local_addr()?)
}

/// `hil device --scenario FILE`: the emulated device of a scenario.
pub fn device_command(scenario_file: &Path) -> anyhow::Result<Command> {
    let exe = std::env::current_exe().context("cannot find the hil executable")?;
    let mut cmd = Command::new(exe);
    cmd.arg("device").arg("--scenario").arg(scenario_file);
    Ok(cmd)
}

/// Runs one scenario through the four processes in `domain`, writing into `out`. With
/// `quiet`, the services' output goes to `out/services.log` instead of the terminal.
pub fn launch(s: &Scenario, out: &Path, domain: &str, quiet: bool) -> anyhow::Result<Outcome> {
    launch_with(s, out, domain, quiet, None)
}

/// The services `hil run --external` may leave to a process started by someone else.
pub const EXTERNAL_SERVICES: [&str; 4] = ["plant", "controller", "trajectory", "logger"];

/// [`launch`], with the service `external` (one of [`EXTERNAL_SERVICES`]) left to a process
/// of someone else's making: the launcher starts the others, waits for the outsider's
/// `Ready` within `timing.startup_timeout_ms` (else stops the run, naming it), and records
/// the run as usual; an outside plant's exit is the end of the run.
pub fn launch_with(
    s: &Scenario,
    out: &Path,
    domain: &str,
    quiet: bool,
    external: Option<&'static str>,
) -> anyhow::Result<Outcome> {
    check_cpus(s, &allowed_cpus()).map_err(invalid)?;
    // the host's defaults ("auto") chosen once, recorded in scenario.toml as numbers
    let (resolved, warnings) = hil_scenario::resolve_auto(s);
    let auto_line = hil_scenario::describe_auto(s, &resolved);
    let mut placed = place_loop_pair(&resolved);
    // the emulated device: asked for (`plant.io.emulate`, the default) at a loopback address
    let emulated = placed.plant.io.udp_mut().filter(|u| u.emulated());
    let emulate = emulated.is_some();
    if let Some(udp) = emulated.filter(|u| u.addr.port() == 0) {
        // a free port for this run's emulated device (parallel runs each get their own)
        udp.addr = free_udp_port(udp.addr.ip())?;
    }
    let s = &placed;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let scenario_file = out.join("scenario.toml");
    hil_logger::write_atomically(&scenario_file, s.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", scenario_file.display()))?;
    // room kept for the end of the run: a disk that fills during it still takes the
    // launcher's summary.json (rebuilt from what was flushed, with the failure named)
    let reserve = Reserve::make(out);
    let exe = std::env::current_exe().context("cannot find the hil executable")?;
    let stop = hil_runtime::shutdown_flag();
    let log = if quiet {
        Some(File::create(out.join("services.log")).context("services.log")?)
    } else {
        say!(
            "hil: running '{}' ({}, {} s, {} ticks) in domain {domain}, output {}",
            s.name,
            s.run.mode.as_str(),
            s.run.duration_s,
            s.ticks(),
            out.display()
        );
        if let Some(line) = &auto_line {
            say!("hil: {line}");
        }
        None
    };
    // (quiet runs are a caller's batch: `hil compare`, `hil bench`; the caller says it once)
    for w in warnings.iter().filter(|_| !quiet) {
        say!("hil: warning: {w}");
    }

    let out_str = out.to_string_lossy().to_string();
    // one iceoryx2 root for every process of the run, chosen here once
    let root = hil_interfaces::host_config().global.root_path().to_string();
    let mut group = Group::new();
    // the outsider's announcement is looked for from before the others start, so the
    // launcher's time-out runs out no later than theirs
    let outsider = match external {
        Some(name) => Some(ReadyWatch::open(domain, name, s)?),
        None => None,
    };
    if let (Some(w), false) = (&outsider, quiet) {
        let more = if w.name == "logger" { format!(" --out {}", out.display()) } else { String::new() };
        say!(
            "hil: waiting up to {} ms (timing.startup_timeout_ms) for the external {}: start it with --domain \
             {domain} --scenario {}{more}",
            s.timing.startup_timeout_ms,
            w.name,
            scenario_file.display()
        );
    }
    if emulate {
        // the emulated device first: it must listen before the bridge's first trigger
        let mut cmd = device_command(&scenario_file)?;
        if let Some(f) = &log {
            cmd.stdout(Stdio::from(f.try_clone()?)).stderr(Stdio::from(f.try_clone()?));
        }
        group.spawn("device", cmd).context("cannot start the emulated device")?;
    }
    for (name, extra) in
        [("logger", vec!["--out", out_str.as_str()]), ("controller", vec![]), ("trajectory", vec![]), ("plant", vec![])]
    {
        if external == Some(name) {
            continue;
        }
        let mut cmd = Command::new(&exe);
        cmd.arg(name).arg("--domain").arg(domain).arg("--scenario").arg(&scenario_file).args(extra);
        cmd.env(hil_interfaces::ROOT_ENV, &root);
        if let Some(f) = &log {
            cmd.stdout(Stdio::from(f.try_clone()?)).stderr(Stdio::from(f.try_clone()?));
        }
        // an error here drops the group, which kills what was started
        group.spawn(name, cmd).with_context(|| format!("cannot start the {name} process"))?;
    }
    // a stalled logger is the plant's to judge (logger.stall_ms; in lockstep counted from
    // when its buffers are full); step in only after that
    group.allow_stopped("logger", Duration::from_millis(s.logger.stall_ms as u64 + 2000));
    let progress = if quiet { None } else { crate::progress::start(domain) };
    let mut watch = outsider;
    let outside = watch.as_mut().map(|w| w.outsider());
    let ended = group.supervise("plant", outside, &stop, quiet);
    if let Some(p) = progress {
        p.stop();
    }
    if let Some(w) = watch.take() {
        w.wait_gone(quiet);
    }
    // every process of the run is gone: what it left in shared memory goes too
    if let Err(e) = hil_interfaces::cleanup::remove(domain) {
        say!("hil: {e}");
    }
    drop(reserve);
    let summary_path = out.join("summary.json");
    let mut summary = match std::fs::read_to_string(&summary_path) {
        Ok(text) => match serde_json::from_str::<Summary>(&text) {
            Ok(summary) => Some(summary),
            Err(e) => {
                say!("hil: {} does not read back: {e}", summary_path.display());
                None
            }
        },
        // the logger is gone: summarise the rows it flushed (end_reason "partial")
        Err(_) => match crate::summarize::rebuild(out) {
            Ok(summary) => {
                say!("hil: the logger wrote no summary; rebuilt it from ticks.csv ({} rows)", summary.ticks);
                Some(summary)
            }
            Err(e) => {
                say!("hil: no summary was written ({}): {e:#}", summary_path.display());
                None
            }
        },
    };
    // a plant that exited by itself (0 or 3) announced FINISHED at 0 V first (an announcement
    // that fails is exit 1): its last act is known where the logger did not see it (a summary
    // rebuilt from ticks.csv, or written by a logger stopped before the plant's end)
    let plant_orderly = ended.statuses.iter().any(|(n, st)| *n == "plant" && crate::supervise::orderly(*st));
    if let Some(v) = summary.as_mut().filter(|v| plant_orderly && v.final_valve_voltage_v.is_none()) {
        v.final_valve_voltage_v = Some(0.0);
        if let Ok(text) = serde_json::to_string_pretty(&*v) {
            let _ = hil_logger::write_atomically(&summary_path, (text + "\n").as_bytes());
        }
    }
    // (a service that left on a stop signal is either named as the failure below, or
    // followed the launcher's own stop)
    let fine = |s: &std::process::ExitStatus| s.success() || crate::supervise::stopped_by_signal(*s);
    let all_ok = ended.statuses.iter().all(|(_, s)| fine(s));
    if !all_ok && !quiet {
        for (name, s) in ended.statuses.iter().filter(|(_, s)| !fine(s)) {
            say!("hil: {name} {}", describe_exit(name, *s));
        }
    }
    // a child that died is named by the launcher; else what the logger saw, if anything;
    // else, for an overrun, the late stage from the record's stamps
    let named = ended.failure.is_some();
    let overrun = summary.as_ref().filter(|s| s.end_reason == hil_interfaces::EndReason::Overrun.key());
    let failure = ended
        .failure
        .or_else(|| summary.as_ref().and_then(|s| s.failure.clone()))
        .or_else(|| overrun.and_then(|_| overrun_failure(out, s.timing.io_delay_us)));
    // a failure the launcher named (a child stopped at the end, then ended cleanly) fails
    // the run even where every exit status was clean
    let ok = all_ok && summary.is_some() && !named;
    Ok(Outcome { ok, summary, failure, outsider_missing: ended.outsider_missing })
}

/// `failure` of an overrun (`end_reason` `overrun`): the streak of misses at the end of
/// `ticks.csv`, and the late stage named by the plant's rule ([`hil_node::overrun_cause`])
/// from the plant's stamps of the last miss and the controller's median answer in the
/// streak, which the record kept (the plant drops a late command unread).
fn overrun_failure(out: &Path, tau_us: u32) -> Option<Failure> {
    let text = std::fs::read_to_string(out.join("ticks.csv")).ok()?;
    let header: Vec<&str> = text.lines().next()?.split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let (miss, wake, woke, compute, tick) = (
        col("deadline_miss")?,
        col("wake_lateness_us")?,
        col("stage_sensor_to_controller_us")?,
        col("controller_compute_us")?,
        col("tick")?,
    );
    // newest first; the header is the last line read backwards, and is no miss
    let rows: Vec<Vec<&str>> = text.lines().rev().map(|l| l.split(',').collect()).collect();
    let num = |r: &Vec<&str>, c: usize| r.get(c).and_then(|v| v.parse::<f64>().ok());
    let streak: Vec<&Vec<&str>> = rows.iter().take_while(|r| r.get(miss) == Some(&"1")).collect();
    let last = streak.first()?;
    // the controller's typical answer within the streak, however late: the median wake-up
    // (the last tick's answer is often the run's end, not the streak's rule)
    let mut answers: Vec<&&Vec<&str>> = streak.iter().filter(|r| num(r, woke).is_some()).collect();
    answers.sort_by(|a, b| num(a, woke).partial_cmp(&num(b, woke)).unwrap_or(std::cmp::Ordering::Equal));
    let answer = answers.get(answers.len() / 2);
    let us = |v: f64| (v.max(0.0) * 1000.0) as u64;
    let plant_late_ns = num(last, wake).map_or(0, us);
    let m = hil_node::MissStamps {
        tau_ns: tau_us as u64 * 1000,
        plant_wake_late_ns: plant_late_ns,
        plant_publish_late_ns: plant_late_ns,
        controller: answer.map(|r| hil_node::ControllerStamps {
            tick: num(r, tick).unwrap_or(0.0) as u64,
            woke_after_sensor_ns: num(r, woke).map_or(0, us),
            compute_ns: num(r, compute).map_or(0, us),
        }),
    };
    Some(describe_overrun(streak.len(), num(last, tick).unwrap_or(0.0) as u64, &m))
}

/// The text of an overrun's `failure`, e.g. "20 deadline misses in a row, every process
/// alive: the controller late — woke 310 µs after sensor 1234, compute 2 µs".
fn describe_overrun(misses: usize, last_tick: u64, m: &hil_node::MissStamps) -> Failure {
    use hil_interfaces::FaultDetail;
    let cause = hil_node::overrun_cause(m);
    let us = |ns: u64| format!("{:.0} µs", ns as f64 / 1000.0);
    let controller = match m.controller {
        Some(c) => format!(
            "the controller woke {} after sensor {} and computed {}",
            us(c.woke_after_sensor_ns),
            c.tick,
            us(c.compute_ns)
        ),
        // (the controller answers a sample only with the trajectory's setpoint for its tick)
        None => "no answer of the controller's came within the streak (it waits for the trajectory's setpoint of \
                 each tick: a late trajectory shows so)"
            .to_string(),
    };
    let plant = format!("the plant woke {} after t_k (tick {last_tick})", us(m.plant_wake_late_ns));
    let (process, stage) = match cause {
        FaultDetail::ControllerLate => ("controller", format!("the controller late — {controller}; {plant}")),
        FaultDetail::PlantLate => {
            ("plant", format!("the plant late — {plant}, of τ_io = {}; {controller}", us(m.tau_ns)))
        }
        _ => ("host", format!("every stage late, the host stalled — {plant}; {controller}")),
    };
    Failure { process: process.into(), how: format!("{misses} deadline misses in a row, every process alive: {stage}") }
}

/// The launcher's look-out for an external service: a subscriber of `hil/ready` in the
/// run's domain (opened before the others start), and the outsider's pid once announced.
struct ReadyWatch {
    name: &'static str,
    id: hil_interfaces::ServiceId,
    inbox: hil_interfaces::Inbox<hil_interfaces::Ready>,
    pid: Option<u32>,
    deadline: std::time::Instant,
    timeout_ms: u32,
    // the node goes last: the subscriber lives in it
    _domain: hil_interfaces::Domain,
}

impl ReadyWatch {
    fn open(domain: &str, name: &'static str, s: &Scenario) -> anyhow::Result<Self> {
        let id = hil_interfaces::ServiceId::ALL
            .into_iter()
            .find(|i| i.name() == name)
            .ok_or_else(|| invalid(format!("--external {name}: expected one of {}", EXTERNAL_SERVICES.join(", "))))?;
        let lossless = s.run.mode == hil_scenario::Mode::Lockstep;
        let d = hil_interfaces::Domain::open(domain, "launcher", lossless)
            .map_err(|e| anyhow::anyhow!("{}", hil_interfaces::Chain(&e)))?;
        let inbox = d
            .subscriber(&hil_interfaces::topic::READY, 4)
            .map_err(|e| anyhow::anyhow!("{}", hil_interfaces::Chain(&e)))?;
        let timeout_ms = s.timing.startup_timeout_ms;
        let deadline = std::time::Instant::now() + Duration::from_millis(timeout_ms as u64);
        Ok(Self { name, id, inbox, pid: None, deadline, timeout_ms, _domain: d })
    }

    /// The outsider's pid, once it announced `Ready`.
    fn find(&mut self) -> Option<u32> {
        let (id, pid) = (self.id as u32, &mut self.pid);
        let _ = self.inbox.drain(|r| {
            if r.service == id {
                *pid = Some(r.pid);
            }
        });
        self.pid
    }

    fn outsider(&mut self) -> crate::supervise::Outsider<'_> {
        let (name, deadline, timeout_ms) = (self.name, self.deadline, self.timeout_ms);
        crate::supervise::Outsider { name, find: Box::new(move || self.find()), deadline, timeout_ms }
    }

    /// Waits (at most 5 s) for the outsider to leave the domain, so that what the run left
    /// in shared memory can go.
    fn wait_gone(self, quiet: bool) {
        let Some(pid) = self.pid else { return };
        let until = std::time::Instant::now() + Duration::from_secs(5);
        while hil_node::process_liveness(pid) != hil_node::Liveness::Gone && std::time::Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
        }
        if hil_node::process_liveness(pid) != hil_node::Liveness::Gone && !quiet {
            say!("hil: the external {} (pid {pid}) is still running", self.name);
        }
    }
}

/// A file of [`Reserve::BYTES`] in the output folder for the length of a run, removed before
/// the launcher writes or rebuilds `summary.json`: the room that write needs even when the
/// logger filled the disk.
struct Reserve(Option<PathBuf>);

impl Reserve {
    /// Room for a rebuilt `summary.json` (about 4 kB) and its temporary copy, with margin.
    const BYTES: usize = 64 * 1024;

    fn make(out: &Path) -> Self {
        let path = out.join(".summary-reserve");
        let made = std::fs::write(&path, vec![0u8; Self::BYTES]).and_then(|()| File::open(&path)?.sync_all());
        match made {
            Ok(()) => Self(Some(path)),
            Err(_) => {
                let _ = std::fs::remove_file(&path);
                Self(None)
            }
        }
    }
}

impl Drop for Reserve {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Adds `failure` (which process died, and how) to `summary.json`, where the logger left one.
fn record_failure(out: &Path, f: &Failure) {
    let path = out.join("summary.json");
    let Some(mut v) =
        std::fs::read_to_string(&path).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
    else {
        return;
    };
    v["failure"] = serde_json::json!(f);
    if let Ok(text) = serde_json::to_string_pretty(&v) {
        if let Err(e) = hil_logger::write_atomically(&path, (text + "\n").as_bytes()) {
            say!("hil: cannot add the failure to {}: {e}", path.display());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_the_host_does_not_offer_is_refused_naming_the_key_and_the_cpus() {
        let mut s = Scenario::default();
        assert_eq!(check_cpus(&s, &[0, 1]), Ok(()));
        s.realtime.cpu_logger = 1;
        assert_eq!(check_cpus(&s, &[0, 1]), Ok(()));
        s.realtime.cpu_controller = 99;
        assert_eq!(
            check_cpus(&s, &[0, 1]),
            Err("realtime.cpu_controller: CPU 99 is not one this host lets the run use: allowed -1 (not pinned) or 0, 1"
                .into())
        );
        // a CPU outside this process's affinity (a cpuset) is refused as well
        s.realtime.cpu_controller = 0;
        assert!(check_cpus(&s, &[2, 3]).unwrap_err().starts_with("realtime.cpu_controller: CPU 0 "));
    }

    #[test]
    fn runs_started_in_the_same_second_claim_a_folder_each() {
        let runs = std::env::temp_dir().join(fresh_domain());
        let got: Vec<PathBuf> = (0..3).map(|_| claim_in(&runs, "1797949382-nominal-lockstep").unwrap()).collect();
        let names: Vec<String> = got.iter().map(|d| d.file_name().unwrap().to_string_lossy().into()).collect();
        assert_eq!(
            names,
            ["1797949382-nominal-lockstep", "1797949382-nominal-lockstep-2", "1797949382-nominal-lockstep-3"]
        );
        assert!(got.iter().all(|d| d.is_dir()));
        std::fs::remove_dir_all(&runs).unwrap();
    }

    #[test]
    fn an_output_folder_with_a_record_is_refused_naming_its_files() {
        let dir = std::env::temp_dir().join(fresh_domain());
        assert!(refuse_a_record_in(&dir, &RUN_RECORD_FILES, "a run's record").is_ok(), "a folder not there yet");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        assert!(refuse_a_record_in(&dir, &RUN_RECORD_FILES, "a run's record").is_ok(), "other files are no record");
        std::fs::write(dir.join("params.csv"), "tick,key,old,new,who\n").unwrap();
        let e = refuse_a_record_in(&dir, &RUN_RECORD_FILES, "a run's record").unwrap_err().to_string();
        assert!(e.ends_with("holds a run's record already (params.csv); a new one would overwrite it: choose another --out, or remove that folder"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_blocking_pair_shares_a_cpu_and_a_spinning_pair_gets_two() {
        let cpus = [0, 1, 2];
        assert_eq!((0..4).map(|n| pair_cpus(&cpus, n, false)).collect::<Vec<_>>(), [(0, 0), (1, 1), (2, 2), (0, 0)]);
        assert_eq!((0..3).map(|n| pair_cpus(&cpus, n, true)).collect::<Vec<_>>(), [(0, 1), (2, 0), (1, 2)]);
        assert!((0..8).all(|n| {
            let (p, c) = pair_cpus(&[4, 7], n, true);
            p != c
        }));
    }

    #[test]
    fn spinning_lockstep_puts_the_pair_apart_and_a_spinning_controller_in_real_time_is_left_alone() {
        use hil_scenario::{Mode, WaitStrategy};
        if allowed_cpus().len() < 2 {
            return;
        }
        let mut s = Scenario::default();
        s.run.mode = Mode::Lockstep;
        let r = place_loop_pair(&s).realtime;
        assert!(r.cpu_plant >= 0 && r.cpu_plant == r.cpu_controller, "{r:?}");
        s.timing.lockstep_wait = WaitStrategy::Spin;
        let r = place_loop_pair(&s).realtime;
        assert!(r.cpu_plant >= 0 && r.cpu_controller >= 0 && r.cpu_plant != r.cpu_controller, "{r:?}");
        assert_eq!((r.cpu_trajectory, r.cpu_logger), (-1, -1), "the followers stay unpinned");
        s.run.mode = Mode::Realtime;
        s.timing.controller_wait = WaitStrategy::Spin;
        let r = place_loop_pair(&s).realtime;
        assert_eq!((r.cpu_plant, r.cpu_controller), (-1, -1));
        // a pinning of the scenario's own is kept, and a pinned follower keeps a spinning
        // pair unpinned
        s.run.mode = Mode::Lockstep;
        s.realtime.cpu_trajectory = 0;
        let r = place_loop_pair(&s).realtime;
        assert_eq!((r.cpu_plant, r.cpu_controller), (-1, -1));
        assert!(place_loop_pair(&s).validate().is_ok());
        s.realtime.cpu_trajectory = -1;
        s.realtime.cpu_controller = 0;
        assert_eq!(place_loop_pair(&s).realtime.cpu_plant, -1);
    }

    #[test]
    fn an_overruns_failure_names_the_late_stage_with_its_numbers() {
        let dir = std::env::temp_dir().join(format!("hil-overrun-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let header = "tick,deadline_miss,wake_lateness_us,stage_sensor_to_controller_us,controller_compute_us";
        let rows = [
            "1231,0,0.1,5.0,0.1",
            "1232,1,0.1,290.0,1.0",
            "1233,1,0.1,,",
            "1234,1,0.2,310.4,2.0",
            "1235,1,0.1,909.0,5.0",
            "1236,1,0.1,,",
        ];
        std::fs::write(dir.join("ticks.csv"), format!("{header}\n{}\n", rows.join("\n"))).unwrap();
        let f = overrun_failure(&dir, 100).unwrap();
        assert_eq!(f.process, "controller");
        assert!(
            f.how.starts_with("5 deadline misses in a row, every process alive: the controller late")
                && f.how.contains("woke 310 µs after sensor 1234")
                && f.how.contains("computed 2 µs"),
            "{}",
            f.how
        );
        // the plant's own wake-up 80 µs late, the controller quick once it had the sample
        let rows = ["1,1,80.0,3.0,1.0", "2,1,80.0,,"];
        std::fs::write(dir.join("ticks.csv"), format!("{header}\n{}\n", rows.join("\n"))).unwrap();
        let f = overrun_failure(&dir, 100).unwrap();
        assert!(f.process == "plant" && f.how.contains("the plant late — the plant woke 80 µs"), "{}", f.how);
        // nothing missed at the end: no overrun to describe
        std::fs::write(dir.join("ticks.csv"), format!("{header}\n1,0,0.1,3.0,1.0\n")).unwrap();
        assert_eq!(overrun_failure(&dir, 100), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
