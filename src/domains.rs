//! `hil domains`: the runs alive on this host, one line each, with their state (from the
//! logger's `hil/monitor` snapshot) and their processes (from iceoryx2's node list).
use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use hil_interfaces::monitor::{host_domains, list_nodes, monitor_reader, Monitor, PHASE_FINISHED, PHASE_WAITING};
use hil_interfaces::{Domain, EndReason};

/// Names of the nodes of observers (this command, the progress line, the monitor, `hil
/// tune`, `hil target`): they do not make a domain a run.
pub const OBSERVERS: [&str; 5] = ["domains", "progress", "monitor", "tune", "target"];

/// What is known of one domain.
pub struct DomainState {
    /// Its name.
    pub name: String,
    /// Services whose process is alive.
    pub alive: Vec<String>,
    /// Services whose process died without cleaning up.
    pub dead: Vec<String>,
    /// The newest snapshot of its logger, if any.
    pub monitor: Option<Monitor>,
}

/// State of one domain; `wait` is how long to wait for the logger's next snapshot.
pub fn inspect(name: &str, wait: Duration) -> Option<DomainState> {
    // nothing of the domain in shared memory: no run, and joining it would leave its
    // node-management file behind (a typo'd domain name must not litter /dev/shm)
    if hil_interfaces::cleanup::inspect(name).files.is_empty() {
        return None;
    }
    let d = Domain::open(name, "domains", false).ok()?;
    let nodes = list_nodes(&d)?;
    let keep = |alive: bool| -> Vec<String> {
        let mut v: Vec<String> = nodes
            .iter()
            .filter(|(n, a)| *a == alive && !OBSERVERS.contains(&n.as_str()))
            .map(|(n, _)| n.clone())
            .collect();
        v.sort();
        v
    };
    let (alive, dead) = (keep(true), keep(false));
    let mut monitor = None;
    if !alive.is_empty() {
        if let Ok(r) = monitor_reader(&d, false) {
            let until = Instant::now() + wait;
            while Instant::now() < until && monitor.is_none() {
                while let Ok(Some(m)) = r.next() {
                    monitor = Some(m);
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    Some(DomainState { name: name.into(), alive, dead, monitor })
}

/// The state column of a domain.
pub fn state_of(s: &DomainState) -> String {
    match &s.monitor {
        None if s.alive.is_empty() => "stale (no process alive)".into(),
        None => "starting (no logger snapshot)".into(),
        Some(m) if m.phase == PHASE_FINISHED => {
            format!("finished ({})", EndReason::from_wire(m.end_reason).map_or("unknown", EndReason::key))
        }
        Some(m) if m.phase == PHASE_WAITING => "waiting for tick 0".into(),
        Some(m) => format!("running ({})", if m.realtime == 1 { "realtime" } else { "lockstep" }),
    }
}

/// `hil domains [--all]`.
pub fn run(all: bool) -> anyhow::Result<ExitCode> {
    let names = host_domains();
    let mut out = std::io::stdout().lock();
    // a closed pipe (`hil domains | head`) ends the listing, it is not an error
    macro_rules! println {
        ($($t:tt)*) => {
            if writeln!(out, $($t)*).is_err() {
                return Ok(ExitCode::SUCCESS);
            }
        };
    }
    println!("{:<40} {:<28} {:>16} {:>8}  processes", "domain", "state", "tick/planned", "misses");
    let mut shown = 0;
    for name in names {
        let Some(s) = inspect(&name, Duration::from_millis(300)) else { continue };
        if s.alive.is_empty() && !all {
            continue;
        }
        shown += 1;
        let (ticks, misses) = s.monitor.as_ref().map_or(("-".into(), "-".into()), |m| {
            (format!("{}/{}", m.ticks, m.ticks_planned), m.deadline_misses.to_string())
        });
        let mut procs = s.alive.join(" ");
        if !s.dead.is_empty() {
            procs += &format!("  dead: {}", s.dead.join(" "));
        }
        println!("{:<40} {:<28} {:>16} {:>8}  {}", s.name, state_of(&s), ticks, misses, procs);
    }
    if all {
        // what runs left in shared memory without a service of theirs (`hil clean` lists the
        // same): shown without joining, which would leave one more file behind
        let listed = host_domains();
        for d in hil_interfaces::cleanup::scan().into_iter().filter(|d| !listed.contains(&d.domain)) {
            shown += 1;
            let state = if d.alive_nodes > 0 {
                format!("in use ({} nodes, no service)", d.alive_nodes)
            } else {
                format!("stale ({} files left)", d.files.len())
            };
            println!("{:<40} {:<28} {:>16} {:>8}  (none)", d.domain, state, "-", "-");
        }
    }
    if shown == 0 {
        println!("(no run alive on this host{})", if all { "" } else { "; --all also lists stale domains" });
    }
    Ok(ExitCode::SUCCESS)
}
