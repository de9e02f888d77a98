//! `hil`: the launcher of the HIL stack.
//!
//! `hil run` validates a scenario, then starts the four services as independent processes
//! in a fresh iceoryx2 domain (this same executable, re-invoked as `hil logger|controller|
//! trajectory|plant`, so a `cargo run` always has them built), waits for the run, and prints
//! the summary the logger wrote. `hil scenario` prints the effective scenario as TOML.

mod launch;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use hil_scenario::ScenarioArgs;

#[derive(Debug, Parser)]
#[command(
    name = "hil",
    version,
    about = "Electro-hydraulic servo HIL stack: CIRC on an emulated cylinder over iceoryx2"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scenario through the four-process stack and print its summary.
    Run {
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Output folder (default: runs/<time>-<scenario>-<mode>).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// iceoryx2 domain to use (default: a fresh one per run).
        #[arg(long)]
        domain: Option<String>,
    },
    /// Print the effective scenario (defaults, file and overrides) as TOML.
    Scenario {
        #[command(flatten)]
        scenario: ScenarioArgs,
    },
    /// The plant process (see `hil-plant --help`).
    Plant(hil_plant_node::Args),
    /// The controller process.
    Controller(hil_controller_node::Args),
    /// The trajectory process.
    Trajectory(hil_trajectory_node::Args),
    /// The logger process.
    Logger(hil_logger_node::Args),
}

fn main() -> ExitCode {
    hil_runtime::init_logging();
    match Cli::parse().command {
        Command::Run {
            scenario,
            out,
            domain,
        } => launch::run(&scenario, out, domain),
        Command::Scenario { scenario } => match scenario.load() {
            Ok(s) => {
                print!("{}", s.to_toml());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Command::Plant(a) => hil_plant_node::main(a),
        Command::Controller(a) => hil_controller_node::main(a),
        Command::Trajectory(a) => hil_trajectory_node::main(a),
        Command::Logger(a) => hil_logger_node::main(a),
    }
}
