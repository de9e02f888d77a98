//! The command-line selection of a scenario, shared by the launcher and every service.
use std::process::ExitCode;

use crate::{Scenario, ScenarioError};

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
        // both: the option would replace the --set before its value is checked
        for (option, given, key) in
            [("--mode", self.mode.is_some(), "run.mode"), ("--duration", self.duration.is_some(), "run.duration_s")]
        {
            if given && self.set.iter().any(|s| s.split('=').next().is_some_and(|k| k.trim() == key)) {
                return Err(ScenarioError::Parse {
                    key: key.into(),
                    message: format!("given twice, as {option} and as --set {key}=…: give one"),
                });
            }
        }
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
    /// Its `"auto"` values are resolved here ([`crate::resolve_auto`]: a service started by
    /// hand chooses as the launcher would; a launched one reads the launcher's numbers).
    pub fn load_or_report(&self) -> Result<Scenario, ExitCode> {
        let s = self.load().map_err(|e| {
            eprintln!("error: {e}");
            hil_node::ExitStatus::Invalid
        })?;
        let (s, warnings) = crate::resolve_auto(&s);
        for w in warnings {
            eprintln!("warning: {w}");
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_given_as_an_option_and_as_a_set_is_refused() {
        let args = |mode: Option<&str>, set: &[&str]| ScenarioArgs {
            scenario: None,
            mode: mode.map(String::from),
            duration: None,
            set: set.iter().map(|s| s.to_string()).collect(),
        };
        let e = args(Some("lockstep"), &["run.mode=x"]).load().unwrap_err().to_string();
        assert_eq!(e, "scenario key 'run.mode': given twice, as --mode and as --set run.mode=…: give one");
        assert!(args(Some("lockstep"), &["run.duration_s=2"]).load().is_ok());
        assert!(args(None, &["run.mode=\"lockstep\""]).load().is_ok());
    }
}
