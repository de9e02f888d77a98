//! The command line every service shares, and the one shape of a service's `main`.
use std::process::ExitCode;

use hil_runtime::ExitStatus;

/// The command line of every service process.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// iceoryx2 domain of the run (1–64 of A-Z a-z 0-9 _ -).
    #[arg(long)]
    pub domain: String,
}

/// How a service's run ended, as its exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// The run completed or was stopped by the user: 0.
    Clean,
    /// The run ended by a fault or a dead peer: 3.
    Fault,
    /// A stop signal ended the service before the run's end: 5.
    Stopped,
}

/// The shape of every service's `main`: with the scenario loaded (`loaded`: refused, its
/// exit code, 2), run `body` with it, and report an error as `error: <service>: …` with
/// exit 1 (4 for a full disk).
pub fn run_service<S>(
    service: &str,
    domain: &str,
    loaded: Result<S, ExitCode>,
    body: impl FnOnce(&S) -> Result<Exit, crate::Error>,
) -> ExitCode {
    let s = match loaded {
        Ok(s) => s,
        Err(code) => return code,
    };
    let ended = body(&s);
    // the last process of the domain to leave takes what is left of it in shared memory
    // (iceoryx2 leaves its own few files): a run whose launcher was killed leaves nothing
    // either; while any node of the domain lives (the launcher's, a peer's) this is refused
    // and left to the last one
    let _ = hil_interfaces::cleanup::remove(domain);
    match ended {
        Ok(Exit::Clean) => ExitStatus::Clean.into(),
        Ok(Exit::Fault) => ExitStatus::Fault.into(),
        Ok(Exit::Stopped) => ExitStatus::Stopped.into(),
        Err(e) => {
            eprintln!("error: {service}: {}", hil_interfaces::Chain(&e));
            if matches!(e, crate::Error::DiskFull { .. }) { ExitStatus::DiskFull } else { ExitStatus::Error }.into()
        }
    }
}
