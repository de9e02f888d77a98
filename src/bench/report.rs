//! The bench's result: the printed table, `bench.json`, `bench.csv` and `report.html`.
use std::path::Path;

use anyhow::{anyhow, Context};
use hil_logger::{Percentiles, ServiceReport};
use serde::Serialize;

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
    #[serde(serialize_with = "as_json_value")]
    pub services_realtime: Option<Vec<ServiceReport>>,
    /// The services of the lockstep run.
    #[serde(serialize_with = "as_json_value")]
    pub services_lockstep: Option<Vec<ServiceReport>>,
}

/// Through a JSON value, so the keys keep the alphabetical order bench.json always had.
fn as_json_value<S: serde::Serializer>(v: &Option<Vec<ServiceReport>>, s: S) -> Result<S::Ok, S::Error> {
    serde_json::to_value(v).map_err(serde::ser::Error::custom)?.serialize(s)
}

/// The distribution of the figure called `name`.
pub fn figure(figures: &[Figure], name: &str) -> Option<Percentiles> {
    figures.iter().find(|f| f.name == name).and_then(|f| f.us)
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

fn column(dir: &Path, col: &str) -> Vec<f64> {
    let Ok(mut r) = csv::Reader::from_path(dir.join("ticks.csv")) else { return Vec::new() };
    let Some(i) = r.headers().ok().and_then(|h| h.iter().position(|x| x == col)) else { return Vec::new() };
    r.records().filter_map(|x| x.ok()).filter_map(|x| x.get(i).and_then(|v| v.parse().ok())).collect()
}

pub fn write_files(out: &Path, r: &BenchResult, timer: &[f64], rtt: &[f64], rt_dir: &Path) -> anyhow::Result<()> {
    std::fs::write(out.join("bench.json"), serde_json::to_string_pretty(r)? + "\n").context("bench.json")?;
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
    std::fs::write(out.join("report.html"), page("hil bench", &body)).context("report.html")?;
    println!("files: {}/bench.json, bench.csv, report.html", out.display());
    Ok(())
}
