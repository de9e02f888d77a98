//! The command line every service shares, and the one shape of a service's `main`.
use std::process::ExitCode;

use hil_scenario::{Scenario, ScenarioError};

/// Command-line selection of a scenario, shared by the launcher and every service binary.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ScenarioArgs {
    /// Scenario TOML file (default: the built-in `nominal` scenario).
    #[arg(long, value_name = "FILE.toml")]
    pub scenario: Option<std::path::PathBuf>,
    /// Pacing mode, overrides `run.mode`.
    #[arg(long, value_parser = ["realtime", "lockstep"])]
    pub mode: Option<String>,
    /// Run length in seconds, overrides `run.duration_s`.
    #[arg(long, value_name = "S")]
    pub duration: Option<String>,
    /// Override one value: dotted key of the scenario TOML, e.g. `timing.io_delay_us=0`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ScenarioArgs {
    /// Loads and validates the scenario these arguments select.
    pub fn load(&self) -> Result<Scenario, ScenarioError> {
        let mut sets = self.set.clone();
        if let Some(m) = &self.mode {
            sets.push(format!("run.mode=\"{m}\""));
        }
        if let Some(d) = &self.duration {
            sets.push(format!("run.duration_s={d}"));
        }
        Scenario::load(self.scenario.as_deref(), &sets)
    }

    /// As [`ScenarioArgs::load`] for a command line: a refused scenario is printed as
    /// `error: …` and becomes exit code 2.
    pub fn load_or_report(&self) -> Result<Scenario, ExitCode> {
        self.load().map_err(|e| {
            eprintln!("error: {e}");
            ExitCode::from(crate::EXIT_INVALID)
        })
    }
}

/// The command line of every service process.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// iceoryx2 domain of the run (1–64 of A-Z a-z 0-9 _ -).
    #[arg(long)]
    pub domain: String,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
}

/// How a service's run ended, as its exit code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// The run completed or was stopped by the user: 0.
    Clean,
    /// The run ended by a fault or a dead peer: 3.
    Fault,
}

/// The shape of every service's `main`: load the scenario (refused: exit 2), run `body`
/// with it, and report an error as `error: <service>: …` with exit 1.
pub fn run_service(
    service: &str,
    args: &ScenarioArgs,
    body: impl FnOnce(&Scenario) -> Result<Exit, crate::Error>,
) -> ExitCode {
    let s = match args.load_or_report() {
        Ok(s) => s,
        Err(code) => return code,
    };
    match body(&s) {
        Ok(Exit::Clean) => ExitCode::from(crate::EXIT_CLEAN),
        Ok(Exit::Fault) => ExitCode::from(crate::EXIT_FAULT),
        Err(e) => {
            eprintln!("error: {service}: {e}");
            ExitCode::from(if matches!(e, crate::Error::DiskFull(_)) {
                crate::EXIT_DISK_FULL
            } else {
                crate::EXIT_ERROR
            })
        }
    }
}
