//! `hil clean`: what dead runs left in shared memory and iceoryx2's directory, and removing
//! it; and the sweep every `hil` command starts with.
use std::process::ExitCode;
use std::time::Duration;

use hil_interfaces::cleanup::{remove, scan, DomainResources};
use hil_runtime::ExitStatus;

/// A domain with no live node and no file touched for this long is stale (a run that is
/// just starting creates files before its first node is registered).
const QUIET: Duration = Duration::from_secs(10);

/// Command line of `hil clean`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Remove what is listed (default: only list).
    #[arg(long)]
    pub yes: bool,
}

fn state(d: &DomainResources) -> &'static str {
    if d.alive_nodes > 0 {
        "alive"
    } else if d.inaccessible_nodes > 0 {
        "another user's"
    } else if d.is_stale(QUIET) {
        "stale"
    } else {
        "starting"
    }
}

/// Lists every domain's resources; with `--yes` removes the stale ones. Live runs (a node
/// alive, started by the launcher or by hand) are never touched.
pub fn run(a: &Args) -> ExitCode {
    let domains = scan();
    if domains.is_empty() {
        println!("nothing of any hil domain on this host");
        return ExitCode::SUCCESS;
    }
    println!("{:<44}{:>8}{:>8}{:>8}{:>12}  state", "domain", "alive", "dead", "files", "bytes");
    let mut failed = false;
    for d in &domains {
        println!(
            "{:<44}{:>8}{:>8}{:>8}{:>12}  {}",
            d.domain,
            d.alive_nodes,
            d.dead_nodes,
            d.files.len(),
            d.bytes,
            state(d)
        );
        if a.yes && d.is_stale(QUIET) {
            if let Err(e) = remove(&d.domain) {
                eprintln!("hil clean: {e}");
                failed = true;
            }
        }
    }
    if !a.yes {
        println!("(a dry run: `hil clean --yes` removes the stale domains)");
    }
    if failed {
        ExitStatus::Error.into()
    } else {
        ExitCode::SUCCESS
    }
}

/// Removes the stale domains quietly (what every `hil` command does first).
pub fn sweep() {
    for d in scan().into_iter().filter(|d| d.is_stale(QUIET)) {
        if let Err(e) = remove(&d.domain) {
            tracing::debug!("sweep: {e}");
        }
    }
}
