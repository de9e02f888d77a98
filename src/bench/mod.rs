//! `hil bench`: latency and jitter of the control loop beside baselines measured in the same
//! run, with the same priority, pinning and wait strategy.
//!
//! 1. timer baselines — a bare loop on absolute 2 kHz deadlines: this host's wake-up limit,
//!    woken at t_k and woken `timing.wake_early_us` early;
//! 2. IPC baselines — two bare processes ping-ponging a sensor-sized and a command-sized
//!    sample over the stack's own services: paced with wake-up events, and spinning back to
//!    back (the floor of `timing.lockstep_wait = "spin"`);
//! 3. the four-process stack in real time, with a monitor attached, and with early wake-ups
//!    of 0, 50 and 150 µs;
//! 4. the stack in lockstep, blocking, with a monitor attached, and spinning;
//! 5. the compute limit — the same cores stepped in one thread without IPC — and the
//!    logger's cost per tick with `run.mcap` off, in CDR and in JSON;
//! 6. scale — lockstep at T = 500, 250, 100 µs (the same physics per tick) and real time at
//!    T = 100 µs.
//!
//! This module holds the command line and the orchestration; the baselines and the report
//! live in the submodules.
mod ipc;
mod logger;
mod report;
mod timer;
mod udp;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use hil_logger::{LatencyStats, Percentiles, Summary, TimingSummary};
use hil_runtime::RtRequest;
use hil_scenario::{Mode, Scenario, WaitStrategy};
use serde::Serialize;

pub use ipc::peer;
use report::{figure, BenchResult, EarlyWake, Figure, Ratio, Scale};

use crate::exit::invalid;

/// Figures the ratios pick by name.
const TIMER: &str = "timer baseline: wake-up lateness";
const IPC: &str = "IPC baseline: round trip 64 B → 48 B";
const RT_WAKE: &str = "stack RT: plant wake-up lateness";
const RT_LOOP: &str = "stack RT: loop latency sensor→command";
const RT_MON_WAKE: &str = "stack RT + monitor: plant wake-up lateness";
const RT_MON_LOOP: &str = "stack RT + monitor: loop latency sensor→command";
const IPC_SPIN: &str = "IPC baseline spinning, back to back";
const IPC_PAIR: &str = "IPC baseline, both on one CPU";
const UDP: &str = "bare UDP round trip on loopback";
const LS_UDP: &str = "stack lockstep through UDP: wall time per tick";
const LOGGER_CPU: &str = "logger: CPU per tick, ";

/// The early wake-ups compared (`timing.wake_early_us`).
const EARLY_WAKES_US: [u32; 3] = [0, 50, 150];
/// The periods of the scale lines (µs).
const SCALE_PERIODS_US: [u32; 3] = [500, 250, 100];

/// Pinning layouts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Pin {
    /// No pinning.
    None,
    /// Every process on CPU 0.
    One,
    /// Plant and controller on CPU 0, trajectory and logger on CPU 1.
    Split,
}

/// Wait strategy of the controller (and of the IPC baseline's answering side).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Wait {
    /// Block on the iceoryx2 listener.
    Block,
    /// Bounded spin around the expected arrival, then block.
    Spin,
}

/// Command line of `hil bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Length of each real-time measurement (timer, IPC, stack) in seconds.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Ticks of the lockstep and compute-limit measurements.
    #[arg(long, default_value_t = 100_000)]
    pub ticks: u64,
    /// Pinning of every measured process.
    #[arg(long, value_enum, default_value_t = Pin::None)]
    pub pin: Pin,
    /// SCHED_FIFO priority (0: the default scheduler); with a priority, memory is locked too.
    #[arg(long, default_value_t = 0)]
    pub priority: u32,
    /// Wait strategy of the controller.
    #[arg(long, value_enum, default_value_t = Wait::Block)]
    pub wait: Wait,
    /// Half-width of the spin window with `--wait spin`, in µs.
    #[arg(long, default_value_t = 50)]
    pub spin_us: u32,
    /// Output folder (default: runs/bench-<id>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// The answering side of the IPC baseline (a separate process).
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    /// Domain of the baseline.
    #[arg(long)]
    pub domain: String,
    /// CPU, −1 for none.
    #[arg(long, default_value_t = -1, allow_negative_numbers = true)]
    pub cpu: i32,
    /// SCHED_FIFO priority.
    #[arg(long, default_value_t = 0)]
    pub priority: u32,
    /// Spin window half-width in µs; 0 blocks.
    #[arg(long, default_value_t = 0)]
    pub spin_us: u32,
    /// Period of the pinging side in µs (for the spin window).
    #[arg(long, default_value_t = 500)]
    pub period_us: u32,
    /// Poll without blocking and answer without a wake-up (the spinning ping-pong).
    #[arg(long)]
    pub busy: bool,
}

/// T of every baseline: the stack's default 2 kHz.
const PERIOD_NS: u64 = 500_000;

fn layout(pin: Pin) -> [Option<usize>; 4] {
    match pin {
        Pin::None => [None; 4],
        Pin::One => [Some(0); 4],
        Pin::Split => [Some(0), Some(0), Some(1), Some(1)],
    }
}

fn stats(values_us: &[f64]) -> Option<Percentiles> {
    let mut s = LatencyStats::default();
    for v in values_us {
        s.record_ns((v * 1000.0).round() as i64);
    }
    s.percentiles_us()
}

/// `hil bench`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    if !(a.seconds.is_finite() && (0.1..=3600.0).contains(&a.seconds)) {
        return Err(invalid(format!("--seconds {}: allowed 0.1 ..= 3600", a.seconds)));
    }
    if !(1000..=100_000_000).contains(&a.ticks) {
        return Err(invalid(format!("--ticks {}: allowed 1000 ..= 100000000", a.ticks)));
    }
    if a.priority > 99 {
        return Err(invalid(format!("--priority {}: allowed 0 ..= 99", a.priority)));
    }
    if !(1..=250).contains(&a.spin_us) {
        return Err(invalid(format!("--spin-us {}: allowed 1 ..= 250", a.spin_us)));
    }
    let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
    if a.pin == Pin::Split && ncpu < 2 {
        return Err(invalid("--pin split needs two CPUs"));
    }
    let cpus = layout(a.pin);
    let lock = a.priority > 0;
    let out =
        a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(format!("bench-{}", crate::launch::fresh_domain())));
    std::fs::create_dir_all(&out).with_context(|| out.display().to_string())?;
    let n = (a.seconds * 1e9 / PERIOD_NS as f64).round() as u64;
    eprintln!(
        "hil bench: pin {:?}, priority {}, wait {:?}, {} s per real-time stage, {} ticks lockstep/compute, into {}",
        a.pin,
        a.priority,
        a.wait,
        a.seconds,
        a.ticks,
        out.display()
    );

    let defaults = Scenario::default().timing;
    let w_default = defaults.wake_early_us;
    eprintln!("[1/7] timer baselines");
    let rt_plant = RtRequest { priority: a.priority, cpu: cpus[0], lock_memory: lock, background: false };
    let (timer, granted) = timer::timer_baseline(n, rt_plant, 0);
    let (timer_early, _) = timer::timer_baseline(n, rt_plant, w_default as u64 * 1000);

    eprintln!("[2/7] IPC baselines");
    let spin = if a.wait == Wait::Spin { a.spin_us } else { 0 };
    let (rtt, unanswered) = ipc::ipc_baseline(n, rt_plant, cpus[1], a.priority, spin, false)?;
    let (rtt_spin, _) = ipc::ipc_baseline(a.ticks, rt_plant, cpus[1], a.priority, 0, true)?;
    // unpinned, the launcher puts plant and controller on one CPU (`launch::place_loop_pair`)
    // unless a wait spins: the same placement for the baseline the loop is judged against
    let pair_cpu = crate::launch::allowed_cpus().first().copied().filter(|_| a.pin == Pin::None);
    let rtt_pair = match pair_cpu {
        Some(c) if a.wait == Wait::Block => {
            let rt = RtRequest { cpu: Some(c), ..rt_plant };
            Some(ipc::ipc_baseline(n, rt, Some(c), a.priority, 0, false)?.0)
        }
        _ => None,
    };

    let mut base = Scenario::default();
    base.realtime.priority = a.priority;
    base.realtime.lock_memory = lock;
    let as_i = |c: Option<usize>| c.map_or(-1, |c| c as i32);
    base.realtime.cpu_plant = as_i(cpus[0]);
    base.realtime.cpu_controller = as_i(cpus[1]);
    base.realtime.cpu_trajectory = as_i(cpus[2]);
    base.realtime.cpu_logger = as_i(cpus[3]);
    base.timing.controller_wait = if a.wait == Wait::Spin { WaitStrategy::Spin } else { WaitStrategy::Block };
    base.timing.spin_us = a.spin_us;
    // measured, not judged: the bench reports misses (a busy host has many), so a run of
    // them must not end a stage early as a dead peer
    base.timing.max_consecutive_misses = 100_000;
    let launch = |s: &Scenario, dir: &str| -> anyhow::Result<Option<Summary>> {
        Ok(crate::launch::launch(s, &out.join(dir), &crate::launch::fresh_domain(), true)?.summary)
    };

    eprintln!("[3/7] stack, real time");
    let mut rt = base.clone();
    rt.name = "bench-realtime".into();
    rt.run.mode = Mode::Realtime;
    rt.run.duration_s = a.seconds;
    let rt_dir = out.join("realtime");
    let rt_sum = launch(&rt, "realtime")?;

    // the same run with a dashboard attached (what `hil monitor` does): it must cost nothing
    eprintln!("[3/7] stack, real time, monitor attached");
    let rt_mon_domain = crate::launch::fresh_domain();
    let reader = crate::monitor::Headless::attach(&rt_mon_domain, std::time::Duration::from_millis(50));
    let rt_mon = crate::launch::launch(&rt, &out.join("realtime-monitored"), &rt_mon_domain, true)?.summary;
    let rt_mon_snapshots = reader.detach();

    // the clock owner's early wake-up: w = 0, 50, 150 µs (the default's run is the one above)
    let mut early_wake = Vec::new();
    for w in EARLY_WAKES_US {
        let sum = if w == w_default {
            rt_sum.clone()
        } else {
            eprintln!("[3/7] stack, real time, timing.wake_early_us = {w}");
            let mut s = rt.clone();
            s.timing.wake_early_us = w;
            launch(&s, &format!("realtime-wake-early-{w}us"))?
        };
        early_wake.push(EarlyWake::of(w, PERIOD_NS, sum.as_ref()));
    }

    eprintln!("[4/7] stack, lockstep");
    let mut ls = base.clone();
    ls.name = "bench-lockstep".into();
    ls.run.mode = Mode::Lockstep;
    ls.run.duration_s = a.ticks as f64 * PERIOD_NS as f64 * 1e-9;
    let ls_sum = launch(&ls, "lockstep")?;
    eprintln!("[4/7] stack, lockstep, monitor attached");
    let ls_mon_domain = crate::launch::fresh_domain();
    let reader = crate::monitor::Headless::attach(&ls_mon_domain, std::time::Duration::from_millis(50));
    let ls_mon = crate::launch::launch(&ls, &out.join("lockstep-monitored"), &ls_mon_domain, true)?.summary;
    let ls_mon_snapshots = reader.detach();
    eprintln!("[4/7] stack, lockstep, timing.lockstep_wait = spin");
    let mut ls_spin = ls.clone();
    ls_spin.timing.lockstep_wait = WaitStrategy::Spin;
    let ls_spin_sum = launch(&ls_spin, "lockstep-spin")?;

    // the DAQ bridge: lockstep through UDP to the emulated device, against a bare UDP round
    // trip on loopback
    eprintln!("[5/7] DAQ bridge: bare UDP round trip, lockstep through UDP");
    let udp_rtt = udp::udp_baseline(a.ticks.min(100_000))?;
    let mut ls_udp = ls.clone();
    ls_udp.plant.io = hil_plant::IoBackend::Udp;
    ls_udp.run.duration_s = ls.run.duration_s.min(20.0);
    let ls_udp_sum = launch(&ls_udp, "lockstep-udp")?;

    eprintln!("[6/7] compute limit, the logger's cost per tick");
    let compute_tps = timer::compute_limit(a.ticks, rt_plant);
    let mut recording = Vec::new();
    for (encoding, name) in logger::RECORDINGS {
        let dir = out.join(format!("logger-{}", encoding.map_or("csv", |e| e.names().0)));
        let cost = logger::writer_cost(a.ticks, &dir, encoding)?;
        std::fs::remove_dir_all(&dir).with_context(|| dir.display().to_string())?;
        recording.push((name, cost));
    }

    // the same physics per tick (substeps per period) at T = 500, 250, 100 µs, τ_io = T/5
    let mut scale = Vec::new();
    for period_us in SCALE_PERIODS_US {
        let at = |s: &Scenario| {
            let mut s = s.clone();
            s.timing.period_us = period_us;
            s.timing.io_delay_us = period_us / 5;
            s.timing.spin_us = s.timing.spin_us.min(period_us / 2);
            s.timing.wake_early_us = s.timing.wake_early_us.min(period_us / 2);
            s.run.duration_s = s.run.duration_s * period_us as f64 * 1000.0 / PERIOD_NS as f64;
            s
        };
        let (lockstep, realtime) = if period_us as u64 * 1000 == PERIOD_NS {
            (ls_sum.clone(), Some(rt_sum.clone()))
        } else {
            eprintln!("[7/7] scale: lockstep at T = {period_us} µs");
            let l = launch(&at(&ls), &format!("lockstep-T{period_us}us"))?;
            let r = if period_us == SCALE_PERIODS_US[2] {
                eprintln!("[7/7] scale: real time at T = {period_us} µs");
                // the same run time as at 500 µs, so the same wall time
                let mut s = at(&rt);
                s.run.duration_s = a.seconds;
                Some(launch(&s, &format!("realtime-T{period_us}us"))?)
            } else {
                None
            };
            (l, r)
        };
        let w_at = w_default.min(period_us / 2);
        scale.push(Scale::of(period_us, lockstep.as_ref(), realtime.as_ref().map(|r| (w_at, r.as_ref()))));
    }

    let rt_timing = rt_sum.as_ref().map(|s| &s.timing);
    let rt_fig = |pick: fn(&TimingSummary) -> Option<Percentiles>| rt_timing.and_then(pick);
    let single = |us: f64| Percentiles { avg: us, min: us, p50: us, p95: us, p99: us, p999: us, max: us, count: 1 };
    let tps = |s: &Option<Summary>| s.as_ref().and_then(|s| s.timing.ticks_per_s);
    let ls_tps = tps(&ls_sum);
    let ls_spin_tps = tps(&ls_spin_sum);
    let fig = |name: &str, us: Option<Percentiles>| Figure { name: name.into(), us };
    let mut figures = vec![
        fig(TIMER, stats(&timer)),
        fig(&format!("timer baseline woken {w_default} µs early: lateness"), stats(&timer_early)),
        fig(IPC, stats(&rtt)),
        fig(IPC_SPIN, stats(&rtt_spin)),
        fig(RT_WAKE, rt_fig(|t| t.wake_lateness_us)),
        fig(RT_LOOP, rt_fig(|t| t.loop_latency_us)),
        fig("stack RT:   sensor → controller woke", rt_fig(|t| t.stage_sensor_to_controller_us)),
        fig("stack RT:   controller woke → command", rt_fig(|t| t.stage_controller_us)),
        fig("stack RT:   command → plant received", rt_fig(|t| t.stage_command_to_plant_us)),
        fig("stack RT: controller compute", rt_fig(|t| t.controller_compute_us)),
        fig("stack RT: plant physics", rt_fig(|t| t.plant_compute_us)),
        fig(RT_MON_WAKE, rt_mon.as_ref().and_then(|s| s.timing.wake_lateness_us)),
        fig(RT_MON_LOOP, rt_mon.as_ref().and_then(|s| s.timing.loop_latency_us)),
        fig("stack lockstep: wall time per tick", ls_tps.map(|t| single(1e6 / t))),
        fig(
            "stack lockstep + monitor: wall time per tick",
            ls_mon.as_ref().and_then(|s| s.timing.ticks_per_s).map(|t| single(1e6 / t)),
        ),
        fig("stack lockstep spin: wall time per tick", ls_spin_tps.map(|t| single(1e6 / t))),
        fig("compute limit: wall time per tick", Some(single(1e6 / compute_tps))),
        // (measured where the stack's pair shares a CPU: unpinned, blocking)
        fig(IPC_PAIR, rtt_pair.as_deref().and_then(stats)),
        fig(UDP, stats(&udp_rtt)),
        fig(LS_UDP, tps(&ls_udp_sum).map(|t| single(1e6 / t))),
    ];
    for (name, cost) in &recording {
        figures.push(fig(&format!("{LOGGER_CPU}{name}"), Some(single(cost.cpu_us))));
        figures.push(fig(&format!("logger: wall time per tick, {name}"), Some(single(cost.wall_us))));
    }
    let p = |name: &str| figure(&figures, name);
    let ratio = |name: &str, v: Option<f64>, target: &str, ok: &dyn Fn(f64) -> bool| Ratio {
        name: name.into(),
        value: v,
        target: target.into(),
        met: v.map(ok),
    };
    let allocs = |svc: &str| -> Option<f64> {
        rt_sum.as_ref()?.services.iter().find(|s| s.service == svc)?.allocations_per_tick
    };
    // the loop against the baseline placed as its plant and controller were
    let limit_us = p(IPC_PAIR).or(p(IPC)).map(|i| i.p50 + 1e6 / compute_tps);
    let default_wake = early_wake.iter().find(|e| e.wake_early_us == w_default);
    let ratios = vec![
        ratio(
            "stack wake-up lateness p99 / timer baseline p99",
            p(RT_WAKE).zip(p(TIMER)).map(|(s, t)| s.p99 / t.p99),
            "≤ 1.5",
            &|r| r <= 1.5,
        ),
        ratio(
            "stack loop latency p50 / IPC round trip p50",
            p(RT_LOOP).zip(p(IPC)).map(|(s, t)| s.p50 / t.p50),
            "≤ 1.5",
            &|r| r <= 1.5,
        ),
        ratio(
            &format!("deadline misses / ticks, wake_early_us = {w_default} (default)"),
            default_wake.and_then(|e| e.miss_fraction),
            "≤ 0.005",
            &|r| r <= 0.005,
        ),
        ratio(
            "lockstep wall time per tick / (IPC round trip p50, placed alike, + compute per tick)",
            ls_tps.zip(limit_us).map(|(t, l)| 1e6 / t / l),
            "≤ 1.3",
            &|r| r <= 1.3,
        ),
        ratio("spinning lockstep ticks per second", ls_spin_tps, "≥ 100000", &|t| t >= 100_000.0),
        // what the bridge adds per tick (one trigger → frame round trip and a command
        // datagram, through a third process) in bare UDP round trips
        // (no target: a figure to report, not a limit)
        Ratio {
            name: "(lockstep through UDP − lockstep) per tick / bare UDP round trip p50".into(),
            value: p(LS_UDP).zip(ls_tps).zip(p(UDP)).map(|((u, l), b)| (u.p50 - 1e6 / l) / b.p50),
            target: "reported".into(),
            met: None,
        },
        ratio("lockstep / compute limit", ls_tps.map(|t| t / compute_tps), "≥ 0.25", &|r| r >= 0.25),
        // what the encoding of run.mcap buys (no target: a figure to report)
        Ratio {
            name: "logger CPU per tick, run.mcap in CDR / in JSON".into(),
            value: p(&format!("{LOGGER_CPU}{}", logger::RECORDINGS[1].1))
                .zip(p(&format!("{LOGGER_CPU}{}", logger::RECORDINGS[2].1)))
                .map(|(c, j)| c.p50 / j.p50),
            target: "reported".into(),
            met: None,
        },
        ratio(
            "deadline misses with a monitor attached − without",
            rt_mon
                .as_ref()
                .zip(rt_sum.as_ref())
                .map(|(m, s)| m.timing.deadline_misses as f64 - s.timing.deadline_misses as f64),
            "≤ 0",
            &|d| d <= 0.0,
        ),
        ratio(
            "loop latency p99 with a monitor attached / without",
            p(RT_MON_LOOP).zip(p(RT_LOOP)).map(|(m, s)| m.p99 / s.p99),
            "≤ 1.2",
            &|r| r <= 1.2,
        ),
        ratio(
            "lockstep ticks per second with a monitor attached / without",
            ls_mon.as_ref().and_then(|s| s.timing.ticks_per_s).zip(ls_tps).map(|(m, s)| m / s),
            "≥ 0.9",
            &|r| r >= 0.9,
        ),
        ratio(
            "monitor snapshots read (real time + lockstep)",
            Some((rt_mon_snapshots + ls_mon_snapshots) as f64),
            "> 0",
            &|n| n > 0.0,
        ),
        ratio("plant heap allocations per tick", allocs("plant"), "0", &|v| v == 0.0),
        ratio("controller heap allocations per tick", allocs("controller"), "0", &|v| v == 0.0),
        ratio("trajectory heap allocations per tick", allocs("trajectory"), "0", &|v| v == 0.0),
    ];
    let result = BenchResult {
        pin: a.pin,
        priority: a.priority,
        wait: a.wait,
        spin_us: a.spin_us,
        seconds: a.seconds,
        ticks: a.ticks,
        baseline_granted: granted,
        figures,
        lockstep_ticks_per_s: ls_tps,
        lockstep_spin_ticks_per_s: ls_spin_tps,
        early_wake,
        scale,
        compute_ticks_per_s: compute_tps,
        lockstep_ipc_us_per_tick: ls_tps.map(|t| 1e6 / t - 1e6 / compute_tps),
        ipc_unanswered: unanswered,
        stack_deadline_misses: rt_timing.map(|t| t.deadline_misses),
        ratios,
        services_realtime: rt_sum.map(|s| s.services),
        services_lockstep: ls_sum.map(|s| s.services),
    };
    report::print_result(&result);
    report::write_files(&out, &result, &timer, &rtt, &rt_dir)?;
    Ok(ExitCode::SUCCESS)
}
