//! The bench's result: the printed table, `bench.json`, `bench.csv` and `report.html`.
use std::path::Path;

use anyhow::{anyhow, Context};
use hil_logger::{Percentiles, ServiceReport, Summary};
use serde::Serialize;

use super::host::HostLimit;
use super::{Pin, Wait};
use crate::report::{esc, exceedance_chart, page};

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
    /// SCHED_FIFO priority asked for (the default resolved).
    pub priority: u32,
    /// Wait strategy.
    pub wait: Wait,
    /// Spin half-width.
    pub spin_us: u32,
    /// Seconds per real-time measurement.
    pub seconds: f64,
    /// Ticks of lockstep and compute.
    pub ticks: u64,
    /// The host's limit at 2 kHz: the timer's miss share the stack is judged against.
    pub host_limit: Option<HostLimit>,
    /// What the baselines' threads/processes were granted: (priority, cpu, mlockall).
    pub baseline_granted: (u32, Option<usize>, bool),
    /// The table.
    pub figures: Vec<Figure>,
    /// Lockstep ticks per second (blocking waits).
    pub lockstep_ticks_per_s: Option<f64>,
    /// Lockstep ticks per second with `timing.lockstep_wait = "spin"`.
    pub lockstep_spin_ticks_per_s: Option<f64>,
    /// Real time with early wake-ups of 0, 50, 150 µs.
    pub early_wake: Vec<EarlyWake>,
    /// Lockstep (and real time) at T = 500, 250, 100 µs.
    pub scale: Vec<Scale>,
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
    #[serde(serialize_with = "as_json_value")]
    pub services_realtime: Option<Vec<ServiceReport>>,
    /// The services of the lockstep run.
    #[serde(serialize_with = "as_json_value")]
    pub services_lockstep: Option<Vec<ServiceReport>>,
}

/// One real-time run with `timing.wake_early_us` = `wake_early_us`.
#[derive(Debug, Clone, Serialize)]
pub struct EarlyWake {
    /// w.
    pub wake_early_us: u32,
    /// w/T: the share of one CPU the spin to t_k costs.
    pub cpu_cost: f64,
    /// Ticks run.
    pub ticks: Option<u64>,
    /// Deadline misses.
    pub deadline_misses: Option<u64>,
    /// Misses / ticks.
    pub miss_fraction: Option<f64>,
    /// Misses where the plant itself woke after t_k + τ_io.
    pub misses_plant_late: Option<u64>,
    /// The plant's wake-up lateness after t_k.
    pub wake_lateness_us: Option<Percentiles>,
    /// Sensor → command.
    pub loop_latency_us: Option<Percentiles>,
}

impl EarlyWake {
    /// The line of a run (`None`: the run left no summary).
    pub fn of(w: u32, period_ns: u64, s: Option<&Summary>) -> Self {
        Self {
            wake_early_us: w,
            cpu_cost: w as f64 * 1000.0 / period_ns as f64,
            ticks: s.map(|s| s.ticks),
            deadline_misses: s.map(|s| s.timing.deadline_misses),
            miss_fraction: s.filter(|s| s.ticks > 0).map(|s| s.timing.deadline_misses as f64 / s.ticks as f64),
            misses_plant_late: s.map(|s| s.timing.misses_plant_late),
            wake_lateness_us: s.and_then(|s| s.timing.wake_lateness_us),
            loop_latency_us: s.and_then(|s| s.timing.loop_latency_us),
        }
    }
}

/// The stack at one period T with the same physics per tick.
#[derive(Debug, Clone, Serialize)]
pub struct Scale {
    /// T.
    pub period_us: u32,
    /// Lockstep wall time per tick.
    pub lockstep_us_per_tick: Option<f64>,
    /// The plant's physics per tick in lockstep.
    pub plant_compute_us: Option<Percentiles>,
    /// Real time at this T, where measured.
    pub realtime: Option<EarlyWake>,
    /// The host's limit at this T, where measured apart from the 2 kHz one.
    pub host_limit: Option<HostLimit>,
}

impl Scale {
    /// The line of the runs at `period_us`; `realtime`: the early wake-up used and the run,
    /// `None` when real time was not measured at this T.
    pub fn of(
        period_us: u32,
        lockstep: Option<&Summary>,
        realtime: Option<(u32, Option<&Summary>)>,
        host_limit: Option<HostLimit>,
    ) -> Self {
        Self {
            period_us,
            lockstep_us_per_tick: lockstep.and_then(|s| s.timing.ticks_per_s).map(|t| 1e6 / t),
            plant_compute_us: lockstep.and_then(|s| s.timing.plant_compute_us),
            realtime: realtime.map(|(w, r)| EarlyWake::of(w, period_us as u64 * 1000, r)),
            host_limit,
        }
    }
}

/// Through a JSON value, so the keys keep the alphabetical order bench.json always had.
fn as_json_value<S: serde::Serializer>(v: &Option<Vec<ServiceReport>>, s: S) -> Result<S::Ok, S::Error> {
    serde_json::to_value(v).map_err(serde::ser::Error::custom)?.serialize(s)
}

pub fn print_result(r: &BenchResult) {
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
    println!();
    println!("real time, the clock owner woken w early (timing.wake_early_us), the bare timer beside it above:");
    println!(
        "{:>6}{:>10}{:>8}{:>9}{:>10}{:>12}{:>14}{:>14}",
        "w µs", "CPU w/T", "ticks", "misses", "miss %", "plant-late", "late p50 µs", "late p99 µs"
    );
    for e in &r.early_wake {
        print_wake_line(&format!("{:>6}", e.wake_early_us), e);
    }
    println!();
    println!("scale: the same physics per tick at T = 500, 250, 100 µs (τ_io = T/5):");
    println!("{:>6}{:>18}{:>12}{:>18}", "T µs", "lockstep µs/tick", "T / tick", "plant physics p50");
    for l in &r.scale {
        let per = l.lockstep_us_per_tick;
        println!(
            "{:>6}{:>18}{:>12}{:>18}",
            l.period_us,
            per.map_or("n/a".into(), |v| format!("{v:.2}")),
            per.map_or("n/a".into(), |v| format!("{:.1}×", l.period_us as f64 / v)),
            l.plant_compute_us.map_or("n/a".into(), |p| format!("{:.2}", p.p50))
        );
    }
    println!("real time at T:");
    for l in &r.scale {
        if let Some(e) = &l.realtime {
            print_wake_line(&format!("T {:>4} w {:>3}", l.period_us, e.wake_early_us), e);
        }
    }
    println!();
    println!("the host's limit (the bare timer woken early; a wake-up later than the budget leaves no time for the round trip):");
    let limits = r.host_limit.iter().chain(r.scale.iter().filter_map(|l| l.host_limit.as_ref()));
    for h in limits {
        println!("  {}", h.line());
    }
    println!();
    println!("{:<50}{:>12}{:>10}", "ratio / figure", "measured", "target");
    for q in &r.ratios {
        let v = q.value.map_or("n/a".into(), |v| if v >= 1000.0 { format!("{v:.0}") } else { format!("{v:.3}") });
        let met = match (q.met, q.value) {
            (Some(true), _) => "met",
            (Some(false), _) => "NOT met",
            (None, Some(_)) => "",
            (None, None) => "not measured",
        };
        println!("{:<50}{:>12}{:>10}  {met}", q.name, v, q.target);
    }
    for s in r.services_realtime.iter().flatten() {
        println!(
            "  {:<11} priority {} cpu {} mlockall {}  RSS {:.1} MiB  allocations/tick {}",
            s.service,
            s.priority,
            // as the JSON value reads
            s.cpu.map_or("null".into(), |c| c.to_string()),
            s.lock_memory,
            s.resident_mib_end,
            s.allocations_per_tick.map_or("n/a".into(), |v| format!("{v:.3}"))
        );
    }
}

fn print_wake_line(label: &str, e: &EarlyWake) {
    let n = |v: Option<u64>| v.map_or("n/a".into(), |v| v.to_string());
    let pct = |p: Option<Percentiles>, f: fn(&Percentiles) -> f64| p.map_or("n/a".into(), |p| format!("{:.1}", f(&p)));
    println!(
        "{label}{:>10}{:>8}{:>9}{:>10}{:>12}{:>14}{:>14}",
        format!("{:.0} %", e.cpu_cost * 100.0),
        n(e.ticks),
        n(e.deadline_misses),
        e.miss_fraction.map_or("n/a".into(), |f| format!("{:.3}", f * 100.0)),
        n(e.misses_plant_late),
        pct(e.wake_lateness_us, |p| p.p50),
        pct(e.wake_lateness_us, |p| p.p99)
    );
}

fn column(dir: &Path, col: &str) -> Vec<f64> {
    let Ok(mut r) = csv::Reader::from_path(dir.join("ticks.csv")) else { return Vec::new() };
    let Some(i) = r.headers().ok().and_then(|h| h.iter().position(|x| x == col)) else { return Vec::new() };
    r.records().filter_map(|x| x.ok()).filter_map(|x| x.get(i).and_then(|v| v.parse().ok())).collect()
}

pub fn write_files(out: &Path, r: &BenchResult, timer: &[f64], rtt: &[f64], rt_dir: &Path) -> anyhow::Result<()> {
    hil_logger::write_atomically(&out.join("bench.json"), (serde_json::to_string_pretty(r)? + "\n").as_bytes())
        .context("bench.json")?;
    let mut w = csv::Writer::from_path(out.join("bench.csv")).context("bench.csv")?;
    w.write_record(["figure", "avg_us", "p50_us", "p95_us", "p99_us", "p999_us", "min_us", "max_us", "count"])?;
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
        ])?;
    }
    w.flush()?;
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
    body += "</table><h2>Early wake-up of the clock owner (real time)</h2><table><tr><th>w [µs]</th><th>CPU w/T</th><th>ticks</th><th>misses</th><th>miss %</th><th>plant late</th><th>lateness p50 [µs]</th><th>lateness p99 [µs]</th></tr>";
    let cell = |v: Option<String>| format!("<td>{}</td>", v.unwrap_or_else(|| "n/a".into()));
    let wake_row = |label: String, e: &EarlyWake| {
        format!(
            "<tr><td>{label}</td>{}{}{}{}{}{}{}</tr>",
            cell(Some(format!("{:.0} %", e.cpu_cost * 100.0))),
            cell(e.ticks.map(|v| v.to_string())),
            cell(e.deadline_misses.map(|v| v.to_string())),
            cell(e.miss_fraction.map(|f| format!("{:.3}", f * 100.0))),
            cell(e.misses_plant_late.map(|v| v.to_string())),
            cell(e.wake_lateness_us.map(|p| format!("{:.1}", p.p50))),
            cell(e.wake_lateness_us.map(|p| format!("{:.1}", p.p99))),
        )
    };
    for e in &r.early_wake {
        body += &wake_row(e.wake_early_us.to_string(), e);
    }
    body += "</table><h2>Scale: the same physics per tick at smaller T</h2><table><tr><th>T [µs]</th><th>lockstep µs/tick</th><th>plant physics p50 [µs]</th></tr>";
    for l in &r.scale {
        body += &format!(
            "<tr><td>{}</td>{}{}</tr>",
            l.period_us,
            cell(l.lockstep_us_per_tick.map(|v| format!("{v:.2}"))),
            cell(l.plant_compute_us.map(|p| format!("{:.2}", p.p50)))
        );
    }
    body += "</table><table><tr><th>real time at T, w</th><th>CPU w/T</th><th>ticks</th><th>misses</th><th>miss %</th><th>plant late</th><th>lateness p50 [µs]</th><th>lateness p99 [µs]</th></tr>";
    for l in &r.scale {
        if let Some(e) = &l.realtime {
            body += &wake_row(format!("T {} µs, w {} µs", l.period_us, e.wake_early_us), e);
        }
    }
    body += "</table><h2>The host's limit</h2><p>The bare timer woken early as the plant is: a wake-up later than the budget (τ_io − the IPC round trip p50) leaves no time for the command; the stack's deadline misses are judged against this share.</p><ul>";
    for h in r.host_limit.iter().chain(r.scale.iter().filter_map(|l| l.host_limit.as_ref())) {
        body += &format!("<li>{}</li>", esc(&h.line()));
    }
    body += "</ul><table><tr><th>ratio / figure</th><th>measured</th><th>target</th><th></th></tr>";
    for q in &r.ratios {
        body += &format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(&q.name),
            q.value.map_or("n/a".into(), |v| format!("{v:.3}")),
            esc(&q.target),
            match (q.met, q.value) {
                (Some(true), _) => "met",
                (Some(false), _) => "not met",
                (None, Some(_)) => "",
                (None, None) => "not measured",
            }
        );
    }
    body += "</table>";
    body += &exceedance_chart(
        "Wake-up lateness: timer baseline vs the plant in the stack",
        "lateness [µs] (log)",
        &[("timer baseline", timer), ("stack plant", &column(rt_dir, "wake_lateness_us"))],
    )
    .map_err(|e| anyhow!(e))?;
    body += &exceedance_chart(
        "Round trip: IPC baseline vs the stack's sensor→command latency",
        "latency [µs] (log)",
        &[("IPC baseline", rtt), ("stack loop latency", &column(rt_dir, "loop_latency_us"))],
    )
    .map_err(|e| anyhow!(e))?;
    hil_logger::write_atomically(&out.join("report.html"), page("hil bench", &body).as_bytes())
        .context("report.html")?;
    println!("files: {}/bench.json, bench.csv, report.html", out.display());
    Ok(())
}
