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

/// Rebuilds `summary.json` from `ticks.csv` (end reason `partial`) and writes it; a
/// `run.mcap` without its index (the logger was killed) gets one (see [`repair_mcap`]).
pub fn rebuild(dir: &Path) -> anyhow::Result<Summary> {
    match repair_mcap(dir) {
        Ok(Some(n)) => {
            eprintln!("hil: run.mcap had no index (its writer was killed); rewrote its {n} messages with one")
        }
        Ok(None) => {}
        Err(e) => eprintln!("hil: run.mcap left as it is: {e:#}"),
    }
    let s = scenario_of(dir)?;
    let path = dir.join(TICKS_CSV);
    let file = File::open(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let changes = match std::fs::read_to_string(dir.join(hil_logger::params::PARAMS_CSV)) {
        Ok(text) => hil_logger::params::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?,
        Err(_) => Vec::new(),
    };
    let mut summary = hil_logger::rebuild(BufReader::new(file), &hil_logger_node::spec(&s), &changes, |_| {})
        .with_context(|| format!("cannot read {}", path.display()))?;
    // what the launcher knew of an earlier rebuild (who failed, the valve's last act) stays
    if let Some(before) = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Summary>(&t).ok())
        .filter(|b| b.end_reason == PARTIAL)
    {
        summary.failure = summary.failure.or(before.failure);
        summary.final_valve_voltage_v = summary.final_valve_voltage_v.or(before.final_valve_voltage_v);
    }
    let text = serde_json::to_string_pretty(&summary)? + "\n";
    // whole or not at all (a full disk leaves no empty summary.json behind)
    hil_logger::write_atomically(&dir.join("summary.json"), text.as_bytes()).context("cannot write summary.json")?;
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
    crate::summary_table::print_summary(&summary, dir);
    let toml = scenario_of(dir).map(|s| s.to_toml()).unwrap_or_default();
    crate::report::write_run_report(dir, &summary, &toml).context("cannot write report.html")?;
    println!("report: {}", dir.join("report.html").display());
    Ok(ExitCode::SUCCESS)
}

/// Rewrites a `run.mcap` that ends without its summary (index, footer): every message of its
/// whole chunks goes into a complete file, so every viewer opens it indexed. Returns the
/// messages kept, `None` when the file is complete or absent.
pub fn repair_mcap(dir: &Path) -> anyhow::Result<Option<u64>> {
    let path = dir.join(hil_logger::RUN_MCAP);
    let Ok(bytes) = std::fs::read(&path) else { return Ok(None) };
    if matches!(mcap::Summary::read(&bytes), Ok(Some(_))) {
        return Ok(None);
    }
    let tmp = dir.join("run.mcap.repairing");
    let repaired = (|| -> anyhow::Result<u64> {
        let out = std::io::BufWriter::new(File::create(&tmp).context("cannot create run.mcap.repairing")?);
        let mut w = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("hil summarize ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .create(out)?;
        let mut n = 0u64;
        let opts = mcap::read::Options::IgnoreEndMagic.into();
        // the messages of every whole chunk; the torn last one (if any) ends the stream
        for m in mcap::MessageStream::new_with_options(&bytes, opts)?.map_while(|m| m.ok()) {
            w.write(&m)?;
            n += 1;
        }
        w.finish()?;
        let out = w.into_inner();
        out.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        Ok(n)
    })();
    let n = match repaired {
        Ok(n) => n,
        Err(e) => {
            // a failed repair (a full disk) leaves the torn original as it was, and no
            // half-written copy beside it
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    std::fs::rename(&tmp, &path).context("cannot replace run.mcap")?;
    Ok(Some(n))
}
