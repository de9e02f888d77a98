//! The progress line of `hil run`: ticks, elapsed/planned run time, misses so far and the
//! current |z1|, read from the logger's `hil/monitor` snapshots (safe overflow, so the loop
//! never waits for this reader). Only when stderr is a terminal.
use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use hil_interfaces::monitor::{monitor_reader, Monitor, PHASE_FINISHED, PHASE_WAITING};
use hil_interfaces::Domain;

/// A running progress line; [`Progress::stop`] clears it.
pub struct Progress {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<()>,
}

/// Starts the line for the run in `domain`, unless stderr is not a terminal.
pub fn start(domain: &str) -> Option<Progress> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let domain = domain.to_string();
    let handle = std::thread::Builder::new().name("hil-progress".into()).spawn(move || show(&domain, &flag)).ok()?;
    Some(Progress { stop, handle })
}

impl Progress {
    /// Stops and clears the line.
    pub fn stop(self) {
        self.stop.store(true, Ordering::SeqCst);
        let _ = self.handle.join();
    }
}

/// One line of text for a snapshot (short: the services' own log lines, which may follow
/// it on the terminal, overwrite it from column 0).
pub fn line(m: &Monitor) -> String {
    let t = m.period_ns as f64 * 1e-9;
    if m.phase == PHASE_WAITING {
        return "hil: waiting for tick 0".into();
    }
    let z1 = if m.z1_m.is_finite() { format!("{:.4} mm", m.z1_m.abs() * 1e3) } else { "-".into() };
    format!(
        "hil: tick {}/{} {:.1}/{:.1} s misses {} |z1| {z1}{}",
        m.ticks,
        m.ticks_planned,
        m.ticks as f64 * t,
        m.ticks_planned as f64 * t,
        m.deadline_misses,
        if m.phase == PHASE_FINISHED { " end" } else { "" }
    )
}

fn show(domain: &str, stop: &AtomicBool) {
    let mut err = std::io::stderr();
    let mut reader = None;
    let mut last: Option<Monitor> = None;
    while !stop.load(Ordering::SeqCst) {
        if reader.is_none() {
            // the services create the domain; until then, nothing to show
            reader = Domain::open(domain, "progress", false)
                .ok()
                .and_then(|d| monitor_reader(&d, true).ok().map(|r| (d, r)));
        }
        if let Some((_, r)) = &reader {
            while let Ok(Some(m)) = r.next() {
                last = Some(m);
            }
        }
        if let Some(m) = &last {
            // the cursor goes back to column 0: a log line of a service overwrites the line
            let _ = write!(err, "\r\x1b[2K{}\r", line(m));
            let _ = err.flush();
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    if last.is_some() {
        let _ = write!(err, "\r\x1b[2K");
        let _ = err.flush();
    }
}
