//! `hil bench`: latency and jitter of the control loop beside baselines measured in the same
//! run, with the same priority, pinning and wait strategy.
//!
//! 1. timer baselines — a bare loop on absolute 2 kHz deadlines: this host's wake-up limit,
//!    woken at t_k and woken `timing.wake_early_us` early, and its miss share (the wake-ups
//!    that leave less than the IPC round trip before t_k + τ_io, [`host`]), which the stack's
//!    deadline misses are judged against;
//! 2. IPC baselines — two bare processes ping-ponging a sensor-sized and a command-sized
//!    sample over the stack's own services: paced with wake-up events, and spinning back to
//!    back (the floor of `timing.lockstep_wait = "spin"`);
//! 3. the four-process stack in real time, with a monitor attached, and with early wake-ups
//!    of 0, 50 and 150 µs;
//! 4. the stack in lockstep, blocking, with a monitor attached, and spinning;
//! 5. the compute limit — the same cores stepped in one thread without IPC — and the
//!    logger's cost per tick with `run.mcap` off, in CDR and in JSON;
//! 6. scale — lockstep at T = 500, 250, 100 µs (the same physics per tick) and real time at
//!    T = 100 µs, beside the host's limit at that T.
//!
//! This module holds the command line and the orchestration; the baselines and the report
//! live in the submodules.
pub mod host;
mod ipc;
mod logger;
mod report;
mod timer;
mod udp;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use hil_logger::{LatencyStats, McapEncoding, Percentiles, Summary, TimingSummary};
use hil_runtime::RtRequest;
use hil_scenario::{Mode, Scenario, WaitStrategy};
use serde::Serialize;

pub use ipc::peer;
use report::{BenchResult, EarlyWake, Figure, Ratio, Scale};

use crate::exit::invalid;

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
    /// Ticks of the lockstep and compute-limit measurements (1000 ..= 100000000).
    #[arg(long, default_value_t = 100_000, value_parser = clap::value_parser!(u64).range(1000..=100_000_000))]
    pub ticks: u64,
    /// Pinning of every measured process.
    #[arg(long, value_enum, default_value_t = Pin::None)]
    pub pin: Pin,
    /// SCHED_FIFO priority (0: the default scheduler, up to 99); with a priority, memory is
    /// locked too. Default: the scenario's default, `realtime.priority = "auto"`.
    #[arg(long, value_parser = clap::value_parser!(u32).range(0..=99))]
    pub priority: Option<u32>,
    /// Wait strategy of the controller. Default: the scenario's default,
    /// `timing.controller_wait = "auto"`.
    #[arg(long, value_enum)]
    pub wait: Option<Wait>,
    /// Half-width of the spin window with `--wait spin`, in µs (1 ..= 250).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=250))]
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

/// A goal a ratio of the table is judged against.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Goal {
    /// The value is at most this.
    AtMost(f64),
    /// The value is at least this.
    AtLeast(f64),
    /// The value is above this.
    Above(f64),
    /// The value is exactly this.
    Exactly(f64),
}

impl Goal {
    /// The goal as the table shows it (`≤ 1.5`).
    fn text(self) -> String {
        match self {
            Goal::AtMost(t) => format!("≤ {t}"),
            Goal::AtLeast(t) => format!("≥ {t}"),
            Goal::Above(t) => format!("> {t}"),
            Goal::Exactly(t) => format!("{t}"),
        }
    }

    /// Whether `v` meets it.
    fn met(self, v: f64) -> bool {
        match self {
            Goal::AtMost(t) => v <= t,
            Goal::AtLeast(t) => v >= t,
            Goal::Above(t) => v > t,
            Goal::Exactly(t) => v == t,
        }
    }
}

/// The goals of the bench's ratios: what the stack is expected to achieve beside its
/// baselines on any host.
struct Targets {
    /// The plant's wake-up lateness p99 in the stack over the bare timer's p99: the stack
    /// adds little to the host's own wake-up limit.
    wake_p99_vs_timer: Goal,
    /// The real-time loop latency p50 over the bare IPC round trip p50.
    loop_p50_vs_ipc: Goal,
    /// The share of deadline misses with the default early wake-up.
    miss_fraction: Goal,
    /// The stack's share of deadline misses over the bare timer's miss share
    /// ([`host::HostLimit`]), at 2 kHz with the defaults.
    misses_vs_timer: Goal,
    /// The same at T = 100 µs (τ_io = 20 µs), with the defaults for that T.
    misses_vs_timer_fast: Goal,
    /// Lockstep wall time per tick over (IPC round trip p50 + compute per tick).
    lockstep_vs_limit: Goal,
    /// Spinning lockstep ticks per second.
    spinning_ticks_per_s: Goal,
    /// Spinning lockstep wall time per tick over (spinning IPC round trip p50 + compute).
    spinning_vs_limit: Goal,
    /// The logger's CPU per tick with the full record (ticks.csv + run.mcap in CDR) over the
    /// compute per tick: the record costs less than the loop it records.
    logger_vs_compute: Goal,
    /// Lockstep ticks per second over the compute limit's.
    lockstep_vs_compute: Goal,
    /// Deadline misses with a monitor attached minus without: a dashboard costs nothing.
    monitor_extra_misses: Goal,
    /// Loop latency p99 with a monitor attached over without.
    monitor_loop_p99: Goal,
    /// Lockstep ticks per second with a monitor attached over without.
    monitor_lockstep_rate: Goal,
    /// Monitor snapshots read in both monitored runs: the monitor sees the run.
    monitor_snapshots: Goal,
    /// Heap allocations per tick of the loop's services (plant, controller, trajectory).
    allocations_per_tick: Goal,
    /// The controller's extra heap allocations per run-time gain change: iceoryx2's for the
    /// request received and answered (≤ 3, `interfaces/tests/alloc_probe.rs`) and for the
    /// `hil/params` sample (1); the decoding and the swap allocate none
    /// (`tests/allocation.rs`).
    allocations_per_change: Goal,
}

/// The goals [`ratios`] judges against.
const TARGETS: Targets = Targets {
    wake_p99_vs_timer: Goal::AtMost(1.5),
    loop_p50_vs_ipc: Goal::AtMost(1.5),
    miss_fraction: Goal::AtMost(0.005),
    misses_vs_timer: Goal::AtMost(1.5),
    misses_vs_timer_fast: Goal::AtMost(2.0),
    lockstep_vs_limit: Goal::AtMost(1.3),
    spinning_ticks_per_s: Goal::AtLeast(100_000.0),
    spinning_vs_limit: Goal::AtMost(2.0),
    logger_vs_compute: Goal::AtMost(1.0),
    lockstep_vs_compute: Goal::AtLeast(0.25),
    monitor_extra_misses: Goal::AtMost(0.0),
    monitor_loop_p99: Goal::AtMost(1.2),
    monitor_lockstep_rate: Goal::AtLeast(0.9),
    monitor_snapshots: Goal::Above(0.0),
    allocations_per_tick: Goal::Exactly(0.0),
    allocations_per_change: Goal::AtMost(4.0),
};

/// A ratio against its goal.
fn ratio(name: &str, value: Option<f64>, goal: Goal) -> Ratio {
    Ratio { name: name.into(), value, target: goal.text(), met: value.map(|v| goal.met(v)) }
}

/// A ratio reported without a goal.
fn reported(name: &str, value: Option<f64>) -> Ratio {
    Ratio { name: name.into(), value, target: "reported".into(), met: None }
}

/// What every stage shares: the command line and where its runs go.
struct Bench<'a> {
    a: &'a Args,
    out: PathBuf,
    /// The baselines' (and compute limit's) real-time request: the plant's.
    rt_plant: RtRequest,
    /// The stack's real-time scenario with its automatic settings resolved (priority, the
    /// controller's wait), as the launcher resolves them: what the baselines copy.
    resolved: Scenario,
    /// Real-time iterations of a baseline: `--seconds` at T.
    n: u64,
    /// The default `timing.wake_early_us`.
    w_default: u32,
}

impl Bench<'_> {
    /// Runs `s` into `out/dir` in a fresh domain: its summary, if the logger left one.
    fn launch(&self, s: &Scenario, dir: &str) -> anyhow::Result<Option<Summary>> {
        Ok(crate::launch::launch(s, &self.out.join(dir), &crate::launch::fresh_domain(), true)?.summary)
    }

    /// Runs `s` into `out/dir` while the law's gains change every 100 ms (k₁ and k₂ ±5 %,
    /// alternating; the request `hil tune` sends, without its checks): its summary and the
    /// changes that took effect.
    fn launch_tuned(&self, s: &Scenario, dir: &str) -> anyhow::Result<(Option<Summary>, u64)> {
        let domain = crate::launch::fresh_domain();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let base = s.controller;
        let tuner = {
            let (domain, stop) = (domain.clone(), stop.clone());
            std::thread::spawn(move || tune_every_100_ms(&domain, &base, &stop))
        };
        let summary = crate::launch::launch(s, &self.out.join(dir), &domain, true);
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let applied = tuner.join().unwrap_or(0);
        // what the launcher could not remove while the tuner was still in the domain
        let _ = hil_interfaces::cleanup::remove(&domain);
        Ok((summary?.summary, applied))
    }

    /// Runs `s` into `out/dir` with a headless monitor attached: its summary and the
    /// snapshots the monitor read.
    fn launch_monitored(&self, s: &Scenario, dir: &str) -> anyhow::Result<(Option<Summary>, u64)> {
        let domain = crate::launch::fresh_domain();
        let reader = crate::monitor::Headless::attach(&domain, std::time::Duration::from_millis(50));
        let summary = crate::launch::launch(s, &self.out.join(dir), &domain, true)?.summary;
        Ok((summary, reader.detach()))
    }
}

/// Until `stop`: a change of the running law's first two gains every 100 ms (±5 % of
/// `base`'s, alternating), each waited for; the number that took effect.
fn tune_every_100_ms(
    domain: &str,
    base: &hil_controller::ControllerParams,
    stop: &std::sync::atomic::AtomicBool,
) -> u64 {
    use hil_interfaces::{rpc, tune_key, Domain, TuneRequest};
    use std::sync::atomic::Ordering::Relaxed;
    let mut keys = Vec::new();
    base.each_gain(|k, v| keys.push((format!("controller.{}.{k}", base.kind.section()), v)));
    let (Some(d), true) = (Domain::open(domain, "tune", false).ok(), keys.len() >= 2) else { return 0 };
    let Ok(client) = d.client(&rpc::TUNE_CONTROLLER) else { return 0 };
    let mut applied = 0;
    let mut n = 0u64;
    while !stop.load(Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(100));
        let scale = if n.is_multiple_of(2) { 1.05 } else { 1.0 };
        let mut req = TuneRequest { request_id: n + 1, count: 2, ..Default::default() };
        for (i, (k, v)) in keys.iter().take(2).enumerate() {
            (req.keys[i], req.values[i]) = (tune_key(k), v * scale);
        }
        let Ok(pending) = client.ask(req) else { continue };
        match (pending.servers(), n) {
            // the controller has left: the run is ending, and its domain must be left to
            // the launcher's clean-up
            (0, 1..) => break,
            (0, 0) => continue,
            _ => {}
        }
        n += 1;
        let until = std::time::Instant::now() + std::time::Duration::from_millis(100);
        while std::time::Instant::now() < until && !stop.load(Relaxed) {
            match pending.answer() {
                Ok(Some(ack)) => {
                    applied += ack.accepted as u64;
                    break;
                }
                Ok(None) => std::thread::sleep(std::time::Duration::from_millis(1)),
                Err(_) => break,
            }
        }
    }
    applied
}

/// The controller's heap allocations in the tuned run beyond the untuned run's rate, per
/// change that took effect.
fn extra_allocations_per_change(rt: &RealtimeStage) -> Option<f64> {
    let controller = |s: &Option<Summary>| {
        let c = s.as_ref()?.services.iter().find(|s| s.service == "controller")?;
        Some((c.allocations_per_tick?, c.loop_ticks as f64))
    };
    let ((tuned, ticks), (plain, _)) = (controller(&rt.tuned)?, controller(&rt.summary)?);
    (rt.tunes > 0).then(|| (tuned - plain) * ticks / rt.tunes as f64)
}

/// Stage 1: the bare timer, woken at t_k and `w_default` early.
struct TimerStage {
    /// Wake-up lateness at t_k, µs.
    lateness: Vec<f64>,
    /// Woken early.
    lateness_early: Vec<f64>,
    /// What the baseline's thread was granted.
    granted: (u32, Option<usize>, bool),
}

fn timer_stage(b: &Bench) -> TimerStage {
    eprintln!("[1/7] timer baselines");
    let (lateness, granted) = timer::timer_baseline(b.n, b.rt_plant, 0, PERIOD_NS);
    let (lateness_early, _) = timer::timer_baseline(b.n, b.rt_plant, b.w_default as u64 * 1000, PERIOD_NS);
    TimerStage { lateness, lateness_early, granted }
}

/// The host's limit at 2 kHz from stages 1 and 2: the timer woken early as the plant is,
/// against τ_io minus the round trip placed as the loop pair is.
fn host_limit_2khz(b: &Bench, timer: &TimerStage, ipc: &IpcStage) -> Option<host::HostLimit> {
    let t = &b.resolved.timing;
    let p50 = stats(ipc.rtt_pair.as_deref().unwrap_or(&ipc.rtt))?.p50;
    host::HostLimit::of(t.period_us, t.io_delay_us, b.w_default, &timer.lateness_early, p50)
}

/// The scenario `s` as the launcher runs it: its automatic settings resolved for this host
/// (`hil_scenario::resolve_auto`), the warnings printed.
pub fn resolved(s: &Scenario) -> Scenario {
    let (r, warnings) = hil_scenario::resolve_auto(s);
    for w in warnings {
        eprintln!("hil: warning: {w}");
    }
    r
}

/// Stage 2: the IPC ping-pong.
struct IpcStage {
    /// Paced round trips, µs.
    rtt: Vec<f64>,
    /// Round trips that got no answer.
    unanswered: u64,
    /// Spinning back to back.
    rtt_spin: Vec<f64>,
    /// Both sides on the CPU the launcher gives the loop's pair (unpinned, blocking only).
    rtt_pair: Option<Vec<f64>>,
}

fn ipc_stage(b: &Bench, cpus: &[Option<usize>; 4]) -> anyhow::Result<IpcStage> {
    let a = b.a;
    eprintln!("[2/7] IPC baselines");
    let spinning = b.resolved.timing.controller_wait == WaitStrategy::Spin;
    let paced = ipc::Plan::paced(b.n, b.rt_plant, cpus[1], PERIOD_NS);
    let (rtt, unanswered) = ipc::ipc_baseline(host::like_the_loop(paced, &b.resolved))?;
    // spinning back to back, placed as the launcher places spinning lockstep's pair (two
    // CPUs, `launch::place_loop_pair`), which is judged against it
    let mut spin_lockstep = b.resolved.clone();
    (spin_lockstep.run.mode, spin_lockstep.timing.lockstep_wait) = (Mode::Lockstep, WaitStrategy::Spin);
    let apart = crate::launch::place_loop_pair(&spin_lockstep).realtime;
    let cpu = |c: i32| usize::try_from(c).ok();
    let busy = match (cpu(apart.cpu_plant), cpu(apart.cpu_controller)) {
        (Some(p), Some(c)) if a.pin == Pin::None => {
            ipc::Plan::paced(b.n, RtRequest { cpu: Some(p), ..b.rt_plant }, Some(c), PERIOD_NS)
        }
        _ => paced,
    };
    let (rtt_spin, _) = ipc::ipc_baseline(ipc::Plan { n: a.ticks, busy: true, ..busy })?;
    // unpinned, the launcher puts a blocking pair on one CPU (`launch::place_loop_pair`):
    // the same placement for the baseline the loop is judged against
    let pair_cpu = crate::launch::allowed_cpus().first().copied().filter(|_| a.pin == Pin::None);
    let rtt_pair = match pair_cpu {
        Some(c) if !spinning => {
            let rt = RtRequest { cpu: Some(c), ..b.rt_plant };
            Some(ipc::ipc_baseline(host::like_the_loop(ipc::Plan::paced(b.n, rt, Some(c), PERIOD_NS), &b.resolved))?.0)
        }
        _ => None,
    };
    Ok(IpcStage { rtt, unanswered, rtt_spin, rtt_pair })
}

/// The scenario every stack stage starts from: the bench's priority, pinning and wait (the
/// scenario's defaults where not given, resolved by the launcher of each run).
fn base_scenario(a: &Args, cpus: &[Option<usize>; 4]) -> Scenario {
    let mut base = Scenario::default();
    if let Some(p) = a.priority {
        base.realtime.priority = p;
        base.realtime.lock_memory = p > 0;
    }
    let as_i = |c: Option<usize>| c.map_or(-1, |c| c as i32);
    base.realtime.cpu_plant = as_i(cpus[0]);
    base.realtime.cpu_controller = as_i(cpus[1]);
    base.realtime.cpu_trajectory = as_i(cpus[2]);
    base.realtime.cpu_logger = as_i(cpus[3]);
    match a.wait {
        Some(Wait::Spin) => base.timing.controller_wait = WaitStrategy::Spin,
        Some(Wait::Block) => base.timing.controller_wait = WaitStrategy::Block,
        None => {}
    }
    base.timing.spin_us = a.spin_us;
    // measured, not judged: the bench reports misses (a busy host has many), so a run of
    // them must not end a stage early as a dead peer
    base.timing.max_consecutive_misses = 100_000;
    base
}

/// Stage 3: the stack in real time.
struct RealtimeStage {
    /// Its scenario.
    scenario: Scenario,
    /// The run.
    summary: Option<Summary>,
    /// The same run with a monitor attached.
    monitored: Option<Summary>,
    /// Snapshots that monitor read.
    snapshots: u64,
    /// The same run with the gains changed every 100 ms.
    tuned: Option<Summary>,
    /// Changes that took effect in it.
    tunes: u64,
    /// The runs with each early wake-up.
    early_wake: Vec<EarlyWake>,
}

fn realtime_stage(b: &Bench, base: &Scenario) -> anyhow::Result<RealtimeStage> {
    eprintln!("[3/7] stack, real time");
    let mut rt = base.clone();
    rt.name = "bench-realtime".into();
    rt.run.mode = Mode::Realtime;
    rt.run.duration_s = b.a.seconds;
    let summary = b.launch(&rt, "realtime")?;

    // the same run with a dashboard attached (what `hil monitor` does): it must cost nothing
    eprintln!("[3/7] stack, real time, monitor attached");
    let (monitored, snapshots) = b.launch_monitored(&rt, "realtime-monitored")?;

    // the same run tuned every 100 ms (`hil tune`'s request): the loop must not notice
    eprintln!("[3/7] stack, real time, gains changed every 100 ms");
    let (tuned, tunes) = b.launch_tuned(&rt, "realtime-tuned")?;

    // the clock owner's early wake-up: w = 0, 50, 150 µs (the default's run is the one above)
    let mut early_wake = Vec::new();
    for w in EARLY_WAKES_US {
        let sum = if w == b.w_default {
            summary.clone()
        } else {
            eprintln!("[3/7] stack, real time, timing.wake_early_us = {w}");
            let mut s = rt.clone();
            s.timing.wake_early_us = w;
            b.launch(&s, &format!("realtime-wake-early-{w}us"))?
        };
        early_wake.push(EarlyWake::of(w, PERIOD_NS, sum.as_ref()));
    }
    Ok(RealtimeStage { scenario: rt, summary, monitored, snapshots, tuned, tunes, early_wake })
}

/// Stage 4: the stack in lockstep.
struct LockstepStage {
    /// Its scenario.
    scenario: Scenario,
    /// The run, blocking.
    summary: Option<Summary>,
    /// The same run with a monitor attached.
    monitored: Option<Summary>,
    /// Snapshots that monitor read.
    snapshots: u64,
    /// The run with `timing.lockstep_wait = "spin"`.
    spinning: Option<Summary>,
}

fn lockstep_stage(b: &Bench, base: &Scenario) -> anyhow::Result<LockstepStage> {
    eprintln!("[4/7] stack, lockstep");
    let mut ls = base.clone();
    ls.name = "bench-lockstep".into();
    ls.run.mode = Mode::Lockstep;
    ls.run.duration_s = b.a.ticks as f64 * PERIOD_NS as f64 * 1e-9;
    let summary = b.launch(&ls, "lockstep")?;
    eprintln!("[4/7] stack, lockstep, monitor attached");
    let (monitored, snapshots) = b.launch_monitored(&ls, "lockstep-monitored")?;
    eprintln!("[4/7] stack, lockstep, timing.lockstep_wait = spin");
    let mut ls_spin = ls.clone();
    ls_spin.timing.lockstep_wait = WaitStrategy::Spin;
    let spinning = b.launch(&ls_spin, "lockstep-spin")?;
    Ok(LockstepStage { scenario: ls, summary, monitored, snapshots, spinning })
}

/// Stage 5: the DAQ bridge.
struct BridgeStage {
    /// Bare UDP round trips on loopback, µs.
    udp_rtt: Vec<f64>,
    /// Lockstep through UDP to the emulated device.
    lockstep_udp: Option<Summary>,
}

fn bridge_stage(b: &Bench, ls: &Scenario) -> anyhow::Result<BridgeStage> {
    // the DAQ bridge: lockstep through UDP to the emulated device, against a bare UDP round
    // trip on loopback
    eprintln!("[5/7] DAQ bridge: bare UDP round trip, lockstep through UDP");
    let udp_rtt = udp::udp_baseline(b.a.ticks.min(100_000))?;
    let mut ls_udp = ls.clone();
    ls_udp.plant.io = hil_plant::IoParams::Udp(Default::default());
    ls_udp.run.duration_s = ls.run.duration_s.min(20.0);
    let lockstep_udp = b.launch(&ls_udp, "lockstep-udp")?;
    Ok(BridgeStage { udp_rtt, lockstep_udp })
}

/// Stage 6: the compute limit and the logger's cost.
struct ComputeStage {
    /// Ticks per second of the cores stepped in one thread.
    ticks_per_s: f64,
    /// The logger's cost per tick for each of [`logger::RECORDINGS`], in its order.
    recording: Vec<(Option<McapEncoding>, &'static str, logger::WriterCost)>,
}

fn compute_stage(b: &Bench) -> anyhow::Result<ComputeStage> {
    eprintln!("[6/7] compute limit, the logger's cost per tick");
    let ticks_per_s = timer::compute_limit(b.a.ticks, b.rt_plant);
    let mut recording = Vec::new();
    for (encoding, name) in logger::RECORDINGS {
        let dir = b.out.join(format!("logger-{}", encoding.map_or("csv", |e| e.names().0)));
        let cost = logger::writer_cost(b.a.ticks, &dir, encoding)?;
        std::fs::remove_dir_all(&dir).with_context(|| dir.display().to_string())?;
        recording.push((encoding, name, cost));
    }
    Ok(ComputeStage { ticks_per_s, recording })
}

/// Stage 7: the same physics per tick (substeps per period) at T = 500, 250, 100 µs,
/// τ_io = T/5; the runs at 500 µs are those of stages 3 and 4.
fn scale_stage(b: &Bench, rt: &RealtimeStage, ls: &LockstepStage) -> anyhow::Result<Vec<Scale>> {
    let mut scale = Vec::new();
    for period_us in SCALE_PERIODS_US {
        let at = |s: &Scenario| {
            let mut s = s.clone();
            s.timing.period_us = period_us;
            s.timing.io_delay_us = period_us / 5;
            // a window of ±T/4 at most, as an automatic spin has it (with `--wait spin` too):
            // wider, a spinning controller holds its CPU for the whole period at 10 kHz
            s.timing.spin_us = hil_scenario::auto_spin_us(s.timing.spin_us, period_us);
            s.timing.wake_early_us = s.timing.wake_early_us.min(period_us / 2);
            s.run.duration_s = s.run.duration_s * period_us as f64 * 1000.0 / PERIOD_NS as f64;
            s
        };
        let (lockstep, realtime) = if period_us as u64 * 1000 == PERIOD_NS {
            (ls.summary.clone(), Some((rt.summary.clone(), None)))
        } else {
            eprintln!("[7/7] scale: lockstep at T = {period_us} µs");
            let l = b.launch(&at(&ls.scenario), &format!("lockstep-T{period_us}us"))?;
            let r = if period_us == SCALE_PERIODS_US[2] {
                // the same run time as at 500 µs, so the same wall time
                let mut s = at(&rt.scenario);
                s.run.duration_s = b.a.seconds;
                eprintln!("[7/7] scale: the host's limit at T = {period_us} µs");
                let h = host::measure(&resolved(&s), b.a.seconds)?;
                eprintln!("[7/7] host limit: {}", h.line());
                eprintln!("[7/7] scale: real time at T = {period_us} µs");
                Some((b.launch(&s, &format!("realtime-T{period_us}us"))?, Some(h)))
            } else {
                None
            };
            (l, r)
        };
        let w_at = b.w_default.min(period_us / 2);
        let host_limit = realtime.as_ref().and_then(|r| r.1);
        let realtime = realtime.as_ref().map(|r| (w_at, r.0.as_ref()));
        scale.push(Scale::of(period_us, lockstep.as_ref(), realtime, host_limit));
    }
    Ok(scale)
}

/// The figures of the table, each under its own name (the table's rows in [`Figures::table`]).
struct Figures {
    timer: Option<Percentiles>,
    timer_early: Option<Percentiles>,
    ipc: Option<Percentiles>,
    ipc_spin: Option<Percentiles>,
    rt_wake: Option<Percentiles>,
    rt_loop: Option<Percentiles>,
    rt_sensor_to_controller: Option<Percentiles>,
    rt_controller: Option<Percentiles>,
    rt_command_to_plant: Option<Percentiles>,
    rt_controller_compute: Option<Percentiles>,
    rt_plant_physics: Option<Percentiles>,
    rt_monitored_wake: Option<Percentiles>,
    rt_monitored_loop: Option<Percentiles>,
    lockstep_tick: Option<Percentiles>,
    lockstep_monitored_tick: Option<Percentiles>,
    lockstep_spin_tick: Option<Percentiles>,
    compute_tick: Option<Percentiles>,
    /// (measured where the stack's pair shares a CPU: unpinned, blocking)
    ipc_pair: Option<Percentiles>,
    udp: Option<Percentiles>,
    lockstep_udp_tick: Option<Percentiles>,
    /// The logger's CPU and wall time per tick for each recording.
    logger: Vec<(Option<McapEncoding>, &'static str, Percentiles, Percentiles)>,
}

/// A figure of a single value.
fn single(us: f64) -> Percentiles {
    Percentiles { avg: us, min: us, p50: us, p95: us, p99: us, p999: us, max: us, count: 1 }
}

/// Lockstep ticks per second of a run.
fn ticks_per_s(s: &Option<Summary>) -> Option<f64> {
    s.as_ref().and_then(|s| s.timing.ticks_per_s)
}

impl Figures {
    fn of(
        timer: &TimerStage,
        ipc: &IpcStage,
        rt: &RealtimeStage,
        ls: &LockstepStage,
        bridge: &BridgeStage,
        compute: &ComputeStage,
    ) -> Self {
        let rt_fig =
            |pick: fn(&TimingSummary) -> Option<Percentiles>| rt.summary.as_ref().and_then(|s| pick(&s.timing));
        let per_tick = |s: &Option<Summary>| ticks_per_s(s).map(|t| single(1e6 / t));
        Figures {
            timer: stats(&timer.lateness),
            timer_early: stats(&timer.lateness_early),
            ipc: stats(&ipc.rtt),
            ipc_spin: stats(&ipc.rtt_spin),
            rt_wake: rt_fig(|t| t.wake_lateness_us),
            rt_loop: rt_fig(|t| t.loop_latency_us),
            rt_sensor_to_controller: rt_fig(|t| t.stage_sensor_to_controller_us),
            rt_controller: rt_fig(|t| t.stage_controller_us),
            rt_command_to_plant: rt_fig(|t| t.stage_command_to_plant_us),
            rt_controller_compute: rt_fig(|t| t.controller_compute_us),
            rt_plant_physics: rt_fig(|t| t.plant_compute_us),
            rt_monitored_wake: rt.monitored.as_ref().and_then(|s| s.timing.wake_lateness_us),
            rt_monitored_loop: rt.monitored.as_ref().and_then(|s| s.timing.loop_latency_us),
            lockstep_tick: per_tick(&ls.summary),
            lockstep_monitored_tick: per_tick(&ls.monitored),
            lockstep_spin_tick: per_tick(&ls.spinning),
            compute_tick: Some(single(1e6 / compute.ticks_per_s)),
            ipc_pair: ipc.rtt_pair.as_deref().and_then(stats),
            udp: stats(&bridge.udp_rtt),
            lockstep_udp_tick: per_tick(&bridge.lockstep_udp),
            logger: compute.recording.iter().map(|(e, n, c)| (*e, *n, single(c.cpu_us), single(c.wall_us))).collect(),
        }
    }

    /// The rows of the table (bench.json's `figures`, bench.csv), in their order.
    fn table(&self, w_default: u32) -> Vec<Figure> {
        let fig = |name: &str, us: Option<Percentiles>| Figure { name: name.into(), us };
        let mut rows = vec![
            fig("timer baseline: wake-up lateness", self.timer),
            fig(&format!("timer baseline woken {w_default} µs early: lateness"), self.timer_early),
            fig("IPC baseline: round trip 64 B → 48 B", self.ipc),
            fig("IPC baseline spinning, back to back", self.ipc_spin),
            fig("stack RT: plant wake-up lateness", self.rt_wake),
            fig("stack RT: loop latency sensor→command", self.rt_loop),
            fig("stack RT:   sensor → controller woke", self.rt_sensor_to_controller),
            fig("stack RT:   controller woke → command", self.rt_controller),
            fig("stack RT:   command → plant received", self.rt_command_to_plant),
            fig("stack RT: controller compute", self.rt_controller_compute),
            fig("stack RT: plant physics", self.rt_plant_physics),
            fig("stack RT + monitor: plant wake-up lateness", self.rt_monitored_wake),
            fig("stack RT + monitor: loop latency sensor→command", self.rt_monitored_loop),
            fig("stack lockstep: wall time per tick", self.lockstep_tick),
            fig("stack lockstep + monitor: wall time per tick", self.lockstep_monitored_tick),
            fig("stack lockstep spin: wall time per tick", self.lockstep_spin_tick),
            fig("compute limit: wall time per tick", self.compute_tick),
            fig("IPC baseline, both on one CPU", self.ipc_pair),
            fig("bare UDP round trip on loopback", self.udp),
            fig("stack lockstep through UDP: wall time per tick", self.lockstep_udp_tick),
        ];
        for (_, name, cpu, wall) in &self.logger {
            rows.push(fig(&format!("logger: CPU per tick, {name}"), Some(*cpu)));
            rows.push(fig(&format!("logger: wall time per tick, {name}"), Some(*wall)));
        }
        rows
    }

    /// The logger's CPU per tick with `encoding`'s recording.
    fn logger_cpu(&self, encoding: McapEncoding) -> Option<Percentiles> {
        self.logger.iter().find(|(e, ..)| *e == Some(encoding)).map(|(_, _, cpu, _)| *cpu)
    }
}

/// The ratios of the table against [`TARGETS`].
fn ratios(
    f: &Figures,
    b: &Bench,
    rt: &RealtimeStage,
    ls: &LockstepStage,
    compute: &ComputeStage,
    host_limit: Option<&host::HostLimit>,
    scale: &[Scale],
) -> Vec<Ratio> {
    let t = &TARGETS;
    let compute_tps = compute.ticks_per_s;
    let ls_tps = ticks_per_s(&ls.summary);
    let allocs = |svc: &str| -> Option<f64> {
        rt.summary.as_ref()?.services.iter().find(|s| s.service == svc)?.allocations_per_tick
    };
    // the loop against the baseline placed as its plant and controller were
    let limit_us = f.ipc_pair.or(f.ipc).map(|i| i.p50 + 1e6 / compute_tps);
    let default_wake = rt.early_wake.iter().find(|e| e.wake_early_us == b.w_default);
    let fast = scale.iter().find(|l| l.period_us == SCALE_PERIODS_US[2]);
    let fast_share = fast.and_then(|l| l.realtime.as_ref()?.miss_fraction);
    vec![
        ratio(
            "deadline misses / ticks over the timer's miss share (defaults)",
            default_wake.and_then(|e| e.miss_fraction).zip(host_limit).map(|(m, h)| h.stack_over_timer(m)),
            t.misses_vs_timer,
        ),
        ratio(
            &format!(
                "deadline misses / ticks over the timer's miss share at T = {} µs (defaults)",
                SCALE_PERIODS_US[2]
            ),
            fast_share.zip(fast.and_then(|l| l.host_limit)).map(|(m, h)| h.stack_over_timer(m)),
            t.misses_vs_timer_fast,
        ),
        ratio(
            "stack wake-up lateness p99 / timer baseline p99",
            f.rt_wake.zip(f.timer).map(|(s, t)| s.p99 / t.p99),
            t.wake_p99_vs_timer,
        ),
        ratio(
            "stack loop latency p50 / IPC round trip p50",
            f.rt_loop.zip(f.ipc).map(|(s, t)| s.p50 / t.p50),
            t.loop_p50_vs_ipc,
        ),
        ratio(
            &format!("deadline misses / ticks, wake_early_us = {} (default)", b.w_default),
            default_wake.and_then(|e| e.miss_fraction),
            t.miss_fraction,
        ),
        ratio(
            "lockstep wall time per tick / (IPC round trip p50, placed alike, + compute per tick)",
            ls_tps.zip(limit_us).map(|(t, l)| 1e6 / t / l),
            t.lockstep_vs_limit,
        ),
        ratio("spinning lockstep ticks per second", ticks_per_s(&ls.spinning), t.spinning_ticks_per_s),
        ratio(
            "spinning lockstep wall time per tick / (spinning IPC round trip p50 + compute per tick)",
            ticks_per_s(&ls.spinning).zip(f.ipc_spin).map(|(t, i)| 1e6 / t / (i.p50 + 1e6 / compute_tps)),
            t.spinning_vs_limit,
        ),
        ratio(
            "logger CPU per tick, ticks.csv + run.mcap CDR / compute per tick",
            f.logger_cpu(McapEncoding::Cdr).map(|c| c.p50 / (1e6 / compute_tps)),
            t.logger_vs_compute,
        ),
        // what the bridge adds per tick (one trigger → frame round trip and a command
        // datagram, through a third process) in bare UDP round trips
        // (no target: a figure to report, not a limit)
        reported(
            "(lockstep through UDP − lockstep) per tick / bare UDP round trip p50",
            f.lockstep_udp_tick.zip(ls_tps).zip(f.udp).map(|((u, l), b)| (u.p50 - 1e6 / l) / b.p50),
        ),
        ratio("lockstep / compute limit", ls_tps.map(|t| t / compute_tps), t.lockstep_vs_compute),
        // what the encoding of run.mcap buys (no target: a figure to report)
        reported(
            "logger CPU per tick, run.mcap in CDR / in JSON",
            f.logger_cpu(McapEncoding::Cdr).zip(f.logger_cpu(McapEncoding::Json)).map(|(c, j)| c.p50 / j.p50),
        ),
        ratio(
            "deadline misses with a monitor attached − without",
            rt.monitored
                .as_ref()
                .zip(rt.summary.as_ref())
                .map(|(m, s)| m.timing.deadline_misses as f64 - s.timing.deadline_misses as f64),
            t.monitor_extra_misses,
        ),
        ratio(
            "loop latency p99 with a monitor attached / without",
            f.rt_monitored_loop.zip(f.rt_loop).map(|(m, s)| m.p99 / s.p99),
            t.monitor_loop_p99,
        ),
        ratio(
            "lockstep ticks per second with a monitor attached / without",
            ticks_per_s(&ls.monitored).zip(ls_tps).map(|(m, s)| m / s),
            t.monitor_lockstep_rate,
        ),
        ratio(
            "monitor snapshots read (real time + lockstep)",
            Some((rt.snapshots + ls.snapshots) as f64),
            t.monitor_snapshots,
        ),
        ratio(
            "loop latency p99 with the gains changed every 100 ms / without",
            rt.tuned.as_ref().and_then(|s| s.timing.loop_latency_us).zip(f.rt_loop).map(|(m, s)| m.p99 / s.p99),
            t.monitor_loop_p99,
        ),
        ratio(
            "deadline misses with the gains changed every 100 ms − without",
            rt.tuned
                .as_ref()
                .zip(rt.summary.as_ref())
                .map(|(m, s)| m.timing.deadline_misses as f64 - s.timing.deadline_misses as f64),
            t.monitor_extra_misses,
        ),
        ratio("gain changes that took effect, every 100 ms", Some(rt.tunes as f64), t.monitor_snapshots),
        ratio(
            "controller heap allocations per change (tuned run − untuned, per tick × ticks)",
            extra_allocations_per_change(rt),
            t.allocations_per_change,
        ),
        ratio("plant heap allocations per tick", allocs("plant"), t.allocations_per_tick),
        ratio("controller heap allocations per tick", allocs("controller"), t.allocations_per_tick),
        ratio("trajectory heap allocations per tick", allocs("trajectory"), t.allocations_per_tick),
    ]
}

/// `hil bench`: the seven stages, then the table and its files.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    // (--ticks, --priority and --spin-us are range-checked by clap; a float range is not)
    if !(a.seconds.is_finite() && (0.1..=3600.0).contains(&a.seconds)) {
        return Err(invalid(format!("--seconds {}: allowed 0.1 ..= 3600", a.seconds)));
    }
    let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
    if a.pin == Pin::Split && ncpu < 2 {
        return Err(invalid("--pin split needs two CPUs"));
    }
    let cpus = layout(a.pin);
    let out =
        a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(format!("bench-{}", crate::launch::fresh_domain())));
    std::fs::create_dir_all(&out).with_context(|| out.display().to_string())?;
    let base = base_scenario(a, &cpus);
    let resolved = resolved(&base);
    let r = &resolved.realtime;
    let wait = if resolved.timing.controller_wait == WaitStrategy::Spin { Wait::Spin } else { Wait::Block };
    eprintln!(
        "hil bench: pin {:?}, priority {}{}, wait {:?}{}, {} s per real-time stage, {} ticks lockstep/compute, into {}",
        a.pin,
        r.priority,
        if a.priority.is_none() { " (realtime.priority default)" } else { "" },
        wait,
        if a.wait.is_none() { " (timing.controller_wait default)" } else { "" },
        a.seconds,
        a.ticks,
        out.display()
    );
    let b = Bench {
        a,
        rt_plant: RtRequest { priority: r.priority, cpu: cpus[0], lock_memory: r.lock_memory, background: false },
        n: (a.seconds * 1e9 / PERIOD_NS as f64).round() as u64,
        w_default: Scenario::default().timing.wake_early_us,
        out,
        resolved: resolved.clone(),
    };

    let timer = timer_stage(&b);
    let ipc = ipc_stage(&b, &cpus)?;
    let host_limit = host_limit_2khz(&b, &timer, &ipc);
    if let Some(h) = &host_limit {
        eprintln!("[2/7] host limit: {}", h.line());
    }
    let rt = realtime_stage(&b, &base)?;
    let ls = lockstep_stage(&b, &base)?;
    let bridge = bridge_stage(&b, &ls.scenario)?;
    let compute = compute_stage(&b)?;
    let scale = scale_stage(&b, &rt, &ls)?;

    let figures = Figures::of(&timer, &ipc, &rt, &ls, &bridge, &compute);
    let ratios = ratios(&figures, &b, &rt, &ls, &compute, host_limit.as_ref(), &scale);
    let ls_tps = ticks_per_s(&ls.summary);
    let compute_tps = compute.ticks_per_s;
    let result = BenchResult {
        pin: a.pin,
        priority: b.rt_plant.priority,
        wait,
        host_limit,
        spin_us: a.spin_us,
        seconds: a.seconds,
        ticks: a.ticks,
        baseline_granted: timer.granted,
        figures: figures.table(b.w_default),
        lockstep_ticks_per_s: ls_tps,
        lockstep_spin_ticks_per_s: ticks_per_s(&ls.spinning),
        early_wake: rt.early_wake,
        scale,
        compute_ticks_per_s: compute_tps,
        lockstep_ipc_us_per_tick: ls_tps.map(|t| 1e6 / t - 1e6 / compute_tps),
        ipc_unanswered: ipc.unanswered,
        stack_deadline_misses: rt.summary.as_ref().map(|s| s.timing.deadline_misses),
        ratios,
        services_realtime: rt.summary.map(|s| s.services),
        services_lockstep: ls.summary.map(|s| s.services),
    };
    report::print_result(&result);
    report::write_files(&b.out, &result, &timer.lateness, &ipc.rtt, &b.out.join("realtime"))?;
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goals_read_and_judge_as_the_table_always_showed_them() {
        let texts = [
            TARGETS.wake_p99_vs_timer,
            TARGETS.miss_fraction,
            TARGETS.misses_vs_timer,
            TARGETS.misses_vs_timer_fast,
            TARGETS.lockstep_vs_limit,
            TARGETS.spinning_ticks_per_s,
            TARGETS.spinning_vs_limit,
            TARGETS.logger_vs_compute,
            TARGETS.lockstep_vs_compute,
            TARGETS.monitor_extra_misses,
            TARGETS.monitor_loop_p99,
            TARGETS.monitor_lockstep_rate,
            TARGETS.monitor_snapshots,
            TARGETS.allocations_per_tick,
        ]
        .map(Goal::text);
        assert_eq!(
            texts,
            [
                "≤ 1.5",
                "≤ 0.005",
                "≤ 1.5",
                "≤ 2",
                "≤ 1.3",
                "≥ 100000",
                "≤ 2",
                "≤ 1",
                "≥ 0.25",
                "≤ 0",
                "≤ 1.2",
                "≥ 0.9",
                "> 0",
                "0"
            ]
        );
        assert!(Goal::AtMost(1.5).met(1.5) && !Goal::AtMost(1.5).met(1.6));
        assert!(Goal::AtLeast(0.9).met(0.9) && !Goal::AtLeast(0.9).met(0.8));
        assert!(Goal::Above(0.0).met(1.0) && !Goal::Above(0.0).met(0.0));
        assert!(Goal::Exactly(0.0).met(0.0) && !Goal::Exactly(0.0).met(0.5));
    }

    #[test]
    fn out_of_range_options_are_refused_by_the_command_line() {
        use clap::Parser;
        #[derive(Debug, Parser)]
        struct Cli {
            #[command(flatten)]
            bench: Args,
        }
        for bad in [["--ticks", "999"], ["--priority", "100"], ["--spin-us", "0"], ["--spin-us", "251"]] {
            let e = Cli::try_parse_from(std::iter::once("bench").chain(bad)).unwrap_err();
            assert!(e.to_string().contains(bad[0]), "{bad:?}: {e}");
        }
        let ok = Cli::try_parse_from(["bench", "--ticks", "1000", "--priority", "99", "--spin-us", "250"]).unwrap();
        assert_eq!((ok.bench.ticks, ok.bench.priority, ok.bench.spin_us), (1000, Some(99), 250));
    }
}
