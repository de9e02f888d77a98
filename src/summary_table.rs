//! The summary of a run as the launcher prints it (after `hil run`, and `hil summarize`).
use std::path::Path;

use hil_logger::Summary;

/// The share of ticks at the valve's limit from which the summary warns: a twentieth of the
/// run. A tuned servo loop touches its limits in transients; one that sits there this often
/// chatters, or its trajectory asks for more than the valve gives.
pub const SATURATION_WARNING_SHARE: f64 = 0.05;

/// Prints the tracking indices and the timing table of `v`, the record in `out`.
pub fn print_summary(v: &Summary, out: &Path) {
    let fmt = |x: Option<f64>, prec: usize| x.map_or("-".to_string(), |x| format!("{x:.prec$}"));
    println!();
    println!("run {}  mode {}  ticks {}/{}  end {}", out.display(), v.mode, v.ticks, v.ticks_planned, v.end_reason);
    let t = &v.tracking;
    println!(
        "tracking over the last {} s:  ME {} mm   mu {} mm   sigma {} mm",
        fmt(Some(t.window_s), 3),
        fmt(t.me_mm, 5),
        fmt(t.mu_mm, 5),
        fmt(t.sigma_mm, 5)
    );
    if let Some(share) = t.valve_saturated_share.filter(|s| *s > 0.0) {
        // a loop that chatters between the limits still completes: say so beside its indices
        let warn = if share >= SATURATION_WARNING_SHARE { "warning: " } else { "" };
        println!("{warn}valve command at its limit on {:.1} % of the ticks", 100.0 * share);
    }
    println!("{:<34}{:>10}{:>10}{:>10}{:>10}{:>10}", "timing (µs)", "p50", "p99", "p99.9", "max", "avg");
    let tm = &v.timing;
    let rows = tm.latency_rows();
    for (label, p) in rows {
        let Some(p) = p else {
            println!("{label:<34}{:>10}", "n/a");
            continue;
        };
        println!(
            "{label:<34}{:>10}{:>10}{:>10}{:>10}{:>10}",
            fmt(Some(p.p50), 1),
            fmt(Some(p.p99), 1),
            fmt(Some(p.p999), 1),
            fmt(Some(p.max), 1),
            fmt(Some(p.avg), 1)
        );
    }
    println!(
        "deadline misses {} (longest run {})   samples lost {}   ticks/s {}",
        tm.deadline_misses,
        tm.max_consecutive_misses,
        v.samples.lost,
        fmt(tm.ticks_per_s, 0)
    );
    println!("files: {}/summary.json, ticks.csv, run.mcap, scenario.toml, report.html", out.display());
}
