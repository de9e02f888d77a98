//! `hil summarize DIR`: summary.json and report.html of a record whose logger did not finish
//! (killed, crashed), rebuilt from the `ticks.csv` on disk. The launcher does the same when a
//! run ends without the logger's summary.
use std::fs::File;
use std::io::BufReader;
use std::path::Path;
use std::process::ExitCode;

use anyhow::{anyhow, Context};
use hil_logger::{Summary, PARTIAL, TICKS_CSV};
use hil_scenario::Scenario;

/// The scenario a record was made with (its `scenario.toml`).
pub fn scenario_of(dir: &Path) -> anyhow::Result<Scenario> {
    let path = dir.join("scenario.toml");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    Scenario::from_toml(&text).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Rebuilds `summary.json` from `ticks.csv` (end reason `partial`) and writes it.
pub fn rebuild(dir: &Path) -> anyhow::Result<Summary> {
    let s = scenario_of(dir)?;
    let path = dir.join(TICKS_CSV);
    let file = File::open(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let summary = hil_logger::rebuild(BufReader::new(file), &hil_logger_node::spec(&s), |_| {})
        .with_context(|| format!("cannot read {}", path.display()))?;
    let text = serde_json::to_string_pretty(&summary)? + "\n";
    std::fs::write(dir.join("summary.json"), text).context("cannot write summary.json")?;
    Ok(summary)
}

/// `hil summarize`: 0 written, 1 the record cannot be read. A complete summary (the logger's
/// own) is kept unless `force`; the report is written again either way.
pub fn run(dir: &Path, force: bool) -> anyhow::Result<ExitCode> {
    let existing = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Summary>(&t).ok())
        .filter(|s| s.end_reason != PARTIAL);
    let summary = match existing {
        Some(s) if !force => {
            eprintln!("hil: {} holds the logger's own summary (kept; --force rebuilds it)", dir.display());
            s
        }
        _ => {
            let s = rebuild(dir)?;
            eprintln!("hil: rebuilt {} from {} rows of ticks.csv", dir.join("summary.json").display(), s.ticks);
            s
        }
    };
    crate::launch::print_summary(&summary, dir);
    let toml = scenario_of(dir).map(|s| s.to_toml()).unwrap_or_default();
    crate::report::write_run_report(dir, &summary, &toml).map_err(|e| anyhow!("cannot write report.html: {e}"))?;
    println!("report: {}", dir.join("report.html").display());
    Ok(ExitCode::SUCCESS)
}
