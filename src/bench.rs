//! `hil bench`: latency and jitter of the control loop beside baselines measured in the same
//! run, with the same priority, pinning and wait strategy.
//!
//! 1. timer baseline — a bare loop on absolute 2 kHz deadlines: this host's wake-up limit;
//! 2. IPC baseline — two bare processes ping-ponging a sensor-sized and a command-sized
//!    sample over the stack's own services and wake-up events;
//! 3. the four-process stack in real time;
//! 4. the stack in lockstep;
//! 5. the compute limit — the same cores stepped in one thread without IPC.
use std::path::{Path, PathBuf};
use std::process::{ExitCode, Stdio};
use std::time::Duration;

use hil_interfaces::*;
use hil_logger::{LatencyStats, Percentiles};
use hil_runtime::{apply_realtime, monotonic_ns, sleep_until_ns, RtRequest};
use hil_scenario::{Mode, Scenario, WaitStrategy};
use serde::Serialize;

use crate::report::{esc, line_chart, page, Series};

type Error = Box<dyn std::error::Error + Send + Sync>;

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
}

const PERIOD_NS: u64 = 500_000;
const STOP_TICK: u64 = u64::MAX;

fn layout(pin: Pin) -> [Option<usize>; 4] {
    match pin {
        Pin::None => [None; 4],
        Pin::One => [Some(0); 4],
        Pin::Split => [Some(0), Some(0), Some(1), Some(1)],
    }
}

/// One figure of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    /// What was measured.
    pub name: String,
    /// Its distribution in µs.
    pub us: Option<Percentiles>,
}

/// A ratio against its target.
#[derive(Debug, Clone, Serialize)]
pub struct Ratio {
    /// What is compared.
    pub name: String,
    /// Measured value.
    pub value: Option<f64>,
    /// The goal, as text.
    pub target: String,
    /// Whether the goal is met.
    pub met: Option<bool>,
}

/// `bench.json`.
#[derive(Debug, Clone, Serialize)]
pub struct BenchResult {
    /// Settings.
    pub pin: Pin,
    /// SCHED_FIFO priority asked for.
    pub priority: u32,
    /// Wait strategy.
    pub wait: Wait,
    /// Spin half-width.
    pub spin_us: u32,
    /// Seconds per real-time measurement.
    pub seconds: f64,
    /// Ticks of lockstep and compute.
    pub ticks: u64,
    /// What the baselines' threads/processes were granted: (priority, cpu, mlockall).
    pub baseline_granted: (u32, Option<usize>, bool),
    /// The table.
    pub figures: Vec<Figure>,
    /// Lockstep ticks per second.
    pub lockstep_ticks_per_s: Option<f64>,
    /// Compute-limit ticks per second.
    pub compute_ticks_per_s: f64,
    /// IPC cost per tick in lockstep: 1/lockstep − 1/compute, µs.
    pub lockstep_ipc_us_per_tick: Option<f64>,
    /// IPC baseline round trips that got no answer within 5 ms.
    pub ipc_unanswered: u64,
    /// Deadline misses of the real-time stack run.
    pub stack_deadline_misses: Option<u64>,
    /// Ratios against the targets.
    pub ratios: Vec<Ratio>,
    /// The services of the real-time run (granted settings, allocations, RSS).
    pub services_realtime: serde_json::Value,
    /// The services of the lockstep run.
    pub services_lockstep: serde_json::Value,
}

fn stats(values_us: &[f64]) -> Option<Percentiles> {
    let mut s = LatencyStats::default();
    for v in values_us {
        s.record_ns((v * 1000.0).round() as i64);
    }
    s.percentiles_us()
}

/// `hil bench`.
pub fn run(a: &Args) -> ExitCode {
    hil_runtime::exit_code("bench", bench(a).map(|()| ExitCode::SUCCESS))
}

fn bench(a: &Args) -> Result<(), String> {
    if !(a.seconds.is_finite() && (0.1..=3600.0).contains(&a.seconds)) {
        return Err(format!("--seconds {}: allowed 0.1 ..= 3600", a.seconds));
    }
    if !(1000..=100_000_000).contains(&a.ticks) {
        return Err(format!("--ticks {}: allowed 1000 ..= 100000000", a.ticks));
    }
    if a.priority > 99 {
        return Err(format!("--priority {}: allowed 0 ..= 99", a.priority));
    }
    if !(1..=250).contains(&a.spin_us) {
        return Err(format!("--spin-us {}: allowed 1 ..= 250", a.spin_us));
    }
    let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
    if a.pin == Pin::Split && ncpu < 2 {
        return Err("--pin split needs two CPUs".into());
    }
    let cpus = layout(a.pin);
    let lock = a.priority > 0;
    let out =
        a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(format!("bench-{}", crate::launch::fresh_domain())));
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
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

    eprintln!("[1/5] timer baseline");
    let rt_plant = RtRequest { priority: a.priority, cpu: cpus[0], lock_memory: lock };
    let (timer, granted) = timer_baseline(n, rt_plant);

    eprintln!("[2/5] IPC baseline");
    let spin = if a.wait == Wait::Spin { a.spin_us } else { 0 };
    let (rtt, unanswered) = ipc_baseline(n, rt_plant, cpus[1], a.priority, spin)?;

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

    eprintln!("[3/5] stack, real time");
    let mut rt = base.clone();
    rt.name = "bench-realtime".into();
    rt.run.mode = Mode::Realtime;
    rt.run.duration_s = a.seconds;
    let rt_dir = out.join("realtime");
    let rt_out = crate::launch::launch(&rt, &rt_dir, &crate::launch::fresh_domain(), true)?;
    let rt_sum = rt_out.summary.unwrap_or(serde_json::Value::Null);

    eprintln!("[4/5] stack, lockstep");
    let mut ls = base.clone();
    ls.name = "bench-lockstep".into();
    ls.run.mode = Mode::Lockstep;
    ls.run.duration_s = a.ticks as f64 * PERIOD_NS as f64 * 1e-9;
    let ls_out = crate::launch::launch(&ls, &out.join("lockstep"), &crate::launch::fresh_domain(), true)?;
    let ls_sum = ls_out.summary.unwrap_or(serde_json::Value::Null);

    eprintln!("[5/5] compute limit");
    let compute_tps = compute_limit(a.ticks, rt_plant);

    let pct = |v: &serde_json::Value, key: &str| -> Option<Percentiles> {
        let p = &v["timing"][key];
        let g = |k: &str| p[k].as_f64();
        Some(Percentiles {
            avg: g("avg")?,
            min: g("min")?,
            p50: g("p50")?,
            p95: g("p95")?,
            p99: g("p99")?,
            p999: g("p999")?,
            max: g("max")?,
            count: p["count"].as_u64()?,
        })
    };
    let single = |us: f64| Percentiles { avg: us, min: us, p50: us, p95: us, p99: us, p999: us, max: us, count: 1 };
    let ls_tps = ls_sum["timing"]["ticks_per_s"].as_f64();
    let figures = vec![
        Figure { name: "timer baseline: wake-up lateness".into(), us: stats(&timer) },
        Figure { name: "IPC baseline: round trip 64 B → 48 B".into(), us: stats(&rtt) },
        Figure { name: "stack RT: plant wake-up lateness".into(), us: pct(&rt_sum, "wake_lateness_us") },
        Figure { name: "stack RT: loop latency sensor→command".into(), us: pct(&rt_sum, "loop_latency_us") },
        Figure {
            name: "stack RT:   sensor → controller woke".into(),
            us: pct(&rt_sum, "stage_sensor_to_controller_us"),
        },
        Figure { name: "stack RT:   controller woke → command".into(), us: pct(&rt_sum, "stage_controller_us") },
        Figure { name: "stack RT:   command → plant received".into(), us: pct(&rt_sum, "stage_command_to_plant_us") },
        Figure { name: "stack RT: controller compute".into(), us: pct(&rt_sum, "controller_compute_us") },
        Figure { name: "stack RT: plant physics".into(), us: pct(&rt_sum, "plant_compute_us") },
        Figure { name: "stack lockstep: wall time per tick".into(), us: ls_tps.map(|t| single(1e6 / t)) },
        Figure { name: "compute limit: wall time per tick".into(), us: Some(single(1e6 / compute_tps)) },
    ];
    let p = |i: usize| figures[i].us;
    let ratio = |name: &str, v: Option<f64>, target: &str, ok: &dyn Fn(f64) -> bool| Ratio {
        name: name.into(),
        value: v,
        target: target.into(),
        met: v.map(ok),
    };
    let allocs = |svc: &str| -> Option<f64> {
        rt_sum["services"].as_array()?.iter().find(|s| s["service"] == svc)?["allocations_per_tick"].as_f64()
    };
    let ratios = vec![
        ratio(
            "stack wake-up lateness p99 / timer baseline p99",
            p(2).zip(p(0)).map(|(s, t)| s.p99 / t.p99),
            "≤ 1.5",
            &|r| r <= 1.5,
        ),
        ratio(
            "stack loop latency p50 / IPC round trip p50",
            p(3).zip(p(1)).map(|(s, t)| s.p50 / t.p50),
            "≤ 1.5",
            &|r| r <= 1.5,
        ),
        ratio("lockstep ticks per second", ls_tps, "≥ 100000", &|t| t >= 100_000.0),
        ratio("lockstep / compute limit", ls_tps.map(|t| t / compute_tps), "≥ 0.25", &|r| r >= 0.25),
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
        compute_ticks_per_s: compute_tps,
        lockstep_ipc_us_per_tick: ls_tps.map(|t| 1e6 / t - 1e6 / compute_tps),
        ipc_unanswered: unanswered,
        stack_deadline_misses: rt_sum["timing"]["deadline_misses"].as_u64(),
        ratios,
        services_realtime: rt_sum["services"].clone(),
        services_lockstep: ls_sum["services"].clone(),
    };
    print_result(&result);
    write_files(&out, &result, &timer, &rtt, &rt_dir)?;
    Ok(())
}

fn timer_baseline(n: u64, rt: RtRequest) -> (Vec<f64>, (u32, Option<usize>, bool)) {
    std::thread::spawn(move || {
        let g = apply_realtime("bench timer", rt);
        let t0 = monotonic_ns() + 20_000_000;
        let mut late = Vec::with_capacity(n as usize);
        for k in 0..n {
            let d = t0 + k * PERIOD_NS;
            sleep_until_ns(d);
            late.push((monotonic_ns() - d) as f64 / 1000.0);
        }
        (late, g.as_tuple())
    })
    .join()
    .expect("timer thread")
}

/// The pinging side (this process, placed like the plant) against `hil bench-peer` (placed
/// like the controller), over the stack's own services in a fresh domain.
fn ipc_baseline(
    n: u64,
    rt: RtRequest,
    peer_cpu: Option<usize>,
    priority: u32,
    spin_us: u32,
) -> Result<(Vec<f64>, u64), String> {
    let domain = crate::launch::fresh_domain();
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut peer = std::process::Command::new(exe)
        .args([
            "bench-peer",
            "--domain",
            &domain,
            "--priority",
            &priority.to_string(),
            "--spin-us",
            &spin_us.to_string(),
        ])
        .args(["--cpu", &peer_cpu.map_or(-1, |c| c as i32).to_string()])
        .stdout(Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot start the IPC peer: {e}"))?;
    let result = std::thread::spawn(move || ping(&domain, n, rt)).join().map_err(|_| "ping thread panicked")?;
    let _ = peer.kill();
    let _ = peer.wait();
    result.map_err(|e| e.to_string())
}

fn ping(domain: &str, n: u64, rt: RtRequest) -> Result<(Vec<f64>, u64), Error> {
    apply_realtime("bench ping", rt);
    let d = Domain::open(domain, "ping", false)?;
    let sub = d.subscriber(&topic::COMMAND, LOOP_BUFFER)?;
    let waker = d.waker(ServiceId::Plant)?;
    let publ = d.publisher(&topic::SENSOR)?.notifying(d.notifier(ServiceId::Controller, WakeReason::Tick)?);
    let (commands, wake_peer) = (d.topic(&topic::COMMAND)?, d.event(ServiceId::Controller)?);
    let until = monotonic_ns() + 10_000_000_000;
    while !(pubsub_counts(&commands).0 >= 1 && listener_count(&wake_peer) >= 1) {
        if monotonic_ns() > until {
            return Err("the IPC peer did not appear within 10 s".into());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    warm_up(&[&publ, &sub]);
    let warm = 100;
    let t0 = monotonic_ns() + 10_000_000;
    let mut rtt = Vec::with_capacity(n as usize);
    let mut unanswered = 0;
    for k in 0..n + warm {
        let due = t0 + k * PERIOD_NS;
        sleep_until_ns(due);
        let published = monotonic_ns();
        publ.send(SensorSample::bare(k, published))?;
        let deadline = published + 5_000_000;
        let mut answered = false;
        'wait: loop {
            while let Some(c) = sub.next()? {
                if c.tick == k {
                    answered = true;
                    break 'wait;
                }
            }
            let now = monotonic_ns();
            if now >= deadline {
                break;
            }
            waker.wait(Duration::from_nanos(deadline - now));
        }
        if k >= warm {
            if answered {
                rtt.push((monotonic_ns() - published) as f64 / 1000.0);
            } else {
                unanswered += 1;
            }
        }
    }
    let _ = publ.send(SensorSample::bare(STOP_TICK, monotonic_ns()));
    Ok((rtt, unanswered))
}

/// `hil bench-peer`: answers every sensor-sized sample with a command-sized one.
pub fn peer(a: &PeerArgs) -> ExitCode {
    hil_runtime::exit_code("bench peer", peer_loop(a).map(|()| ExitCode::SUCCESS))
}

fn peer_loop(a: &PeerArgs) -> Result<(), Error> {
    apply_realtime(
        "bench peer",
        RtRequest { priority: a.priority, cpu: usize::try_from(a.cpu).ok(), lock_memory: a.priority > 0 },
    );
    let d = Domain::open(&a.domain, "pong", false)?;
    let waker = d.waker(ServiceId::Controller)?;
    let sub = d.subscriber(&topic::SENSOR, LOOP_BUFFER)?;
    let publ = d.publisher(&topic::COMMAND)?.notifying(d.notifier(ServiceId::Plant, WakeReason::Command)?);
    let spin = a.spin_us as u64 * 1000;
    let period = a.period_us as u64 * 1000;
    let mut expected: Option<u64> = None;
    let idle_until = monotonic_ns() + 60_000_000_000;
    loop {
        match expected {
            // the same bounded spin-then-block as the controller's
            Some(due) if spin > 0 => {
                let open = due.saturating_sub(spin);
                let now = monotonic_ns();
                if now < open {
                    waker.wait(Duration::from_nanos(open - now));
                }
                while !sub.has_samples() && monotonic_ns() < open + 2 * spin {
                    std::hint::spin_loop();
                }
                waker.poll();
            }
            _ => {
                waker.wait(Duration::from_millis(100));
            }
        }
        while let Some(s) = sub.next()? {
            if s.tick == STOP_TICK {
                return Ok(());
            }
            let woke = monotonic_ns();
            publ.send(Command {
                tick: s.tick,
                valve_voltage_v: 0.0,
                status: 0,
                reserved: 0,
                compute_ns: 0,
                sensor_received_mono_ns: woke,
                published_mono_ns: monotonic_ns(),
            })?;
            expected = Some(s.published_mono_ns + period);
        }
        if monotonic_ns() > idle_until {
            return Err("no stop sample within 60 s".into());
        }
    }
}

fn compute_limit(ticks: u64, rt: RtRequest) -> f64 {
    std::thread::spawn(move || {
        apply_realtime("bench compute", rt);
        let cfg = hil_sim::SimConfig::from(&Scenario::default());
        let mut sim = hil_sim::Sim::new(cfg);
        let t0 = monotonic_ns();
        let mut acc = 0.0;
        for _ in 0..ticks {
            acc += sim.step().u_v;
        }
        std::hint::black_box(acc);
        ticks as f64 / ((monotonic_ns() - t0) as f64 * 1e-9)
    })
    .join()
    .expect("compute thread")
}

fn print_result(r: &BenchResult) {
    println!();
    println!(
        "bench: pin {:?}, priority {} (baselines granted: priority {}, cpu {:?}, mlockall {}), wait {:?}",
        r.pin, r.priority, r.baseline_granted.0, r.baseline_granted.1, r.baseline_granted.2, r.wait
    );
    println!(
        "{:<42}{:>9}{:>9}{:>9}{:>9}{:>9}{:>9}{:>9}",
        "figure (µs)", "avg", "p50", "p95", "p99", "p99.9", "min", "max"
    );
    for f in &r.figures {
        match f.us {
            Some(p) if p.count > 1 => println!(
                "{:<42}{:>9.2}{:>9.2}{:>9.2}{:>9.2}{:>9.2}{:>9.2}{:>9.2}",
                f.name, p.avg, p.p50, p.p95, p.p99, p.p999, p.min, p.max
            ),
            Some(p) => println!("{:<42}{:>9.3}", f.name, p.avg),
            None => println!("{:<42}{:>9}", f.name, "n/a"),
        }
    }
    println!(
        "lockstep {} ticks/s, compute limit {:.0} ticks/s, IPC cost per lockstep tick {} µs; IPC baseline unanswered {}; stack deadline misses {}",
        r.lockstep_ticks_per_s.map_or("n/a".into(), |t| format!("{t:.0}")),
        r.compute_ticks_per_s,
        r.lockstep_ipc_us_per_tick.map_or("n/a".into(), |t| format!("{t:.2}")),
        r.ipc_unanswered,
        r.stack_deadline_misses.map_or("n/a".into(), |m| m.to_string())
    );
    println!("{:<50}{:>12}{:>10}", "ratio / figure", "measured", "target");
    for q in &r.ratios {
        let v = q.value.map_or("n/a".into(), |v| if v >= 1000.0 { format!("{v:.0}") } else { format!("{v:.3}") });
        let met = match q.met {
            Some(true) => "met",
            Some(false) => "NOT met",
            None => "not measured",
        };
        println!("{:<50}{:>12}{:>10}  {met}", q.name, v, q.target);
    }
    if let Some(svcs) = r.services_realtime.as_array() {
        for s in svcs {
            println!(
                "  {:<11} priority {} cpu {} mlockall {}  RSS {:.1} MiB  allocations/tick {}",
                s["service"].as_str().unwrap_or("?"),
                s["priority"],
                s["cpu"],
                s["lock_memory"],
                s["resident_mib_end"].as_f64().unwrap_or(0.0),
                s["allocations_per_tick"].as_f64().map_or("n/a".into(), |v| format!("{v:.3}"))
            );
        }
    }
}

/// log10 of the exceedance P(X > x), as a figure series (decimated by the chart).
fn exceedance(name: &str, values: &[f64]) -> Series {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len() as f64;
    let points = v.iter().enumerate().map(|(i, &x)| (x, ((n - i as f64) / n).log10())).collect();
    Series { name: name.into(), points }
}

fn column(dir: &Path, col: &str) -> Vec<f64> {
    let Ok(mut r) = csv::Reader::from_path(dir.join("ticks.csv")) else { return Vec::new() };
    let Some(i) = r.headers().ok().and_then(|h| h.iter().position(|x| x == col)) else { return Vec::new() };
    r.records().filter_map(|x| x.ok()).filter_map(|x| x.get(i).and_then(|v| v.parse().ok())).collect()
}

fn write_files(out: &Path, r: &BenchResult, timer: &[f64], rtt: &[f64], rt_dir: &Path) -> Result<(), String> {
    std::fs::write(out.join("bench.json"), serde_json::to_string_pretty(r).map_err(|e| e.to_string())? + "\n")
        .map_err(|e| format!("bench.json: {e}"))?;
    let mut w = csv::Writer::from_path(out.join("bench.csv")).map_err(|e| format!("bench.csv: {e}"))?;
    w.write_record(["figure", "avg_us", "p50_us", "p95_us", "p99_us", "p999_us", "min_us", "max_us", "count"])
        .map_err(|e| e.to_string())?;
    for f in &r.figures {
        let p = f.us;
        let c = |g: fn(&Percentiles) -> f64| p.map_or(String::new(), |p| g(&p).to_string());
        w.write_record([
            f.name.clone(),
            c(|p| p.avg),
            c(|p| p.p50),
            c(|p| p.p95),
            c(|p| p.p99),
            c(|p| p.p999),
            c(|p| p.min),
            c(|p| p.max),
            p.map_or(String::new(), |p| p.count.to_string()),
        ])
        .map_err(|e| e.to_string())?;
    }
    w.flush().map_err(|e| e.to_string())?;
    let mut body = format!(
        "<p>pin {:?}, priority {}, wait {:?}, {} s per real-time stage, {} ticks lockstep/compute.</p><table><tr><th>figure (µs)</th><th>avg</th><th>p50</th><th>p95</th><th>p99</th><th>p99.9</th><th>min</th><th>max</th></tr>",
        r.pin, r.priority, r.wait, r.seconds, r.ticks
    );
    for f in &r.figures {
        body += &format!("<tr><td>{}</td>", esc(&f.name));
        match f.us {
            Some(p) => {
                for v in [p.avg, p.p50, p.p95, p.p99, p.p999, p.min, p.max] {
                    body += &format!("<td>{v:.2}</td>");
                }
            }
            None => body += "<td colspan=\"7\">n/a</td>",
        }
        body += "</tr>";
    }
    body += "</table><table><tr><th>ratio / figure</th><th>measured</th><th>target</th><th></th></tr>";
    for q in &r.ratios {
        body += &format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(&q.name),
            q.value.map_or("n/a".into(), |v| format!("{v:.3}")),
            esc(&q.target),
            match q.met {
                Some(true) => "met",
                Some(false) => "not met",
                None => "not measured",
            }
        );
    }
    body += "</table>";
    body += &line_chart(
        "Wake-up lateness: timer baseline vs the plant in the stack",
        "lateness [µs]",
        "log10 P(lateness > x)",
        &[exceedance("timer baseline", timer), exceedance("stack plant", &column(rt_dir, "wake_lateness_us"))],
    )?;
    body += &line_chart(
        "Round trip: IPC baseline vs the stack's sensor→command latency",
        "latency [µs]",
        "log10 P(latency > x)",
        &[exceedance("IPC baseline", rtt), exceedance("stack loop latency", &column(rt_dir, "loop_latency_us"))],
    )?;
    std::fs::write(out.join("report.html"), page("hil bench", &body)).map_err(|e| format!("report.html: {e}"))?;
    println!("files: {}/bench.json, bench.csv, report.html", out.display());
    Ok(())
}
