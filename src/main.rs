//! `hil`: the launcher of the HIL stack.
//!
//! `hil run` validates a scenario, then starts the four services as independent processes
//! in a fresh iceoryx2 domain (this same executable, re-invoked as `hil logger|controller|
//! trajectory|plant`, so a `cargo run` always has them built), waits for the run, and prints
//! the summary the logger wrote. `hil scenario` prints the effective scenario as TOML.

/// `eprintln!` in one write(2): the launcher's lines share a pipe with its services' logs,
/// and an unbuffered `eprintln!` writes each piece of its format apart, so a service's line
/// could land inside one of the launcher's (a line a user or a test looks for, cut in two).
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let line = format!("{}\n", format_args!($($t)*));
        let _ = std::io::stderr().write_all(line.as_bytes());
    }};
}

mod bench;
mod bridge_check;
mod clean;
mod compare;
mod domains;
mod exit;
mod fit;
mod freqresp;
mod gains;
mod jobs;
mod launch;
mod monitor;
mod progress;
mod replay;
mod report;
mod summarize;
mod summary_table;
mod supervise;
mod sweep;
mod target;
mod tune;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use hil_runtime::ExitStatus;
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

/// `hil bridge …`
#[derive(Debug, Subcommand)]
enum BridgeCommand {
    /// Read every channel with the valve at 0 V (counts and SI), optionally one open-loop
    /// pulse (`--step VOLTS --ms N`): sign check and valve null offset.
    Check(bridge_check::Args),
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scenario through the four-process stack and print its summary.
    Run {
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Output folder (default: runs/<time>-<scenario>-<mode>, one per run); refused if it
        /// holds a record already.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// iceoryx2 domain to use (default: a fresh one per run).
        #[arg(long)]
        domain: Option<String>,
        /// Run even if the gain check predicts an unstable sampled loop, or the output
        /// folder has less free space than the record's estimated size.
        #[arg(long)]
        force: bool,
        /// Leave this service to a process started by someone else (e.g. a plant in
        /// another language): start the others, wait for it to join within
        /// `timing.startup_timeout_ms`, record the run as usual.
        #[arg(long, value_enum, value_name = "SERVICE")]
        external: Option<External>,
    },
    /// Rerun the paper's comparison: 5 controllers × 3 trajectories, Tables 2–4 side by side.
    #[command(mut_arg("scenario", |a| a.help("Scenario TOML file (default: the built-in `realistic` preset)")))]
    Compare {
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Run lengths of the 0.5 Hz, 1 Hz and 0.1 Hz trajectories in s (default 10,8,20).
        #[arg(long, value_delimiter = ',')]
        durations: Option<Vec<f64>>,
        /// The controllers to compare, by `controller.kind` (default: the paper's five,
        /// rfc,pi,flc,vfpi,circ); any registered law, e.g. `circ,pi,pdff`.
        #[arg(long, value_delimiter = ',', value_name = "KIND,…")]
        controllers: Option<Vec<String>>,
        /// Runs at a time (default: the number of CPUs; half of them with `--wait spin`,
        /// where every run keeps two CPUs busy).
        #[arg(long)]
        jobs: Option<usize>,
        /// How plant and controller wait for each other (`timing.lockstep_wait`; default:
        /// the scenario's, `block`). `spin` polls: faster on an otherwise idle host.
        #[arg(long, value_enum)]
        wait: Option<LockstepWait>,
        /// Output folder (default: runs/compare-<id>).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Run even if a gain check predicts an unstable sampled loop, or the output folder
        /// has less free space than the records' estimated size.
        #[arg(long)]
        force: bool,
    },
    /// Fit plant options (any numeric scenario keys, within bounds) to target indices —
    /// Tables 2–4 by default — by running the loop in process; writes the fitted scenario.
    Fit(fit::Args),
    /// Measure the frequency response of the closed loop and the plant (stepped sines or a
    /// chirp through the processes), beside the linearised sampled loop's.
    Freqresp(freqresp::Args),
    /// Robustness sweep: controllers × trajectories × axes over scenario keys (grids, random
    /// draws, Latin hypercube), in process on every core, or emitted for Slurm/Kubernetes.
    Sweep(sweep::Args),
    /// Check the gains: Theorem 1 (Λ of eq. 29, β of eq. 26) and the sampled-data loop,
    /// linearised from the law's own step.
    CheckGains {
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// δ1,δ2,δ3 of Assumption 2, to check β against eq. (26).
        #[arg(long, value_delimiter = ',', value_name = "D1,D2,D3")]
        delta: Option<Vec<f64>>,
        /// Check all five controllers on this scenario.
        #[arg(long)]
        all: bool,
        /// Print the result as JSON (an object; with --all an array of them) instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Rebuild summary.json and report.html of a record from its ticks.csv (a run whose
    /// logger did not finish: end_reason "partial").
    Summarize {
        /// The run's output folder.
        dir: PathBuf,
        /// Rebuild even if the folder holds the logger's own complete summary.
        #[arg(long)]
        force: bool,
    },
    /// Terminal dashboard of a running domain (reads the logger's hil/monitor topic only).
    Monitor(monitor::Args),
    /// List the runs alive on this host, with their state and processes.
    Domains {
        /// Also list domains whose processes are all gone (stale shared memory).
        #[arg(long)]
        all: bool,
    },
    /// Print the effective scenario (defaults, file and overrides) as TOML.
    Scenario {
        #[command(flatten)]
        scenario: ScenarioArgs,
    },
    /// Latency and jitter of the loop beside same-run baselines (timer, IPC, compute).
    Bench(bench::Args),
    /// The answering side of the bench's IPC baseline.
    #[command(hide = true)]
    BenchPeer(bench::PeerArgs),
    /// This host's own deadline-miss share for a scenario's timing: how often a bare timer,
    /// woken early as the plant is, wakes too late to leave time for the IPC round trip.
    HostLimit(bench::host::Args),
    /// List what runs left in shared memory; `--yes` removes the stale (never a live run).
    Clean(clean::Args),
    /// Send a new target to the trajectory of a running Ruckig scenario.
    Target(target::Args),
    /// Change the running law's gains of a live run, all keys at one tick.
    Tune(tune::Args),
    /// Replay a record through the controller (open loop) or the whole loop in lockstep
    /// (`--closed-loop`) and compare bit for bit; `--controller`/`--set`: a what-if.
    Replay(replay::Args),
    /// DAQ-bridge commissioning.
    #[command(subcommand)]
    Bridge(BridgeCommand),
    /// The plant process (see `hil-plant --help`).
    Plant(hil_plant_node::Args),
    /// An emulated I/O device for the DAQ bridge (`plant.io = "udp"`): the cylinder behind
    /// UDP, with seeded network faults.
    Device(hil_plant_node::device::Args),
    /// The controller process.
    Controller(hil_controller_node::Args),
    /// The trajectory process.
    Trajectory(hil_trajectory_node::Args),
    /// The logger process.
    Logger(hil_logger_node::Args),
}

fn check_gains(args: &ScenarioArgs, delta: Option<Vec<f64>>, all: bool, json: bool) -> ExitCode {
    let s = match args.load_or_report() {
        Ok(s) => s,
        Err(code) => return code,
    };
    let delta = match delta.as_deref() {
        Some([a, b, c]) if [a, b, c].iter().all(|v| v.is_finite() && **v >= 0.0) => Some([*a, *b, *c]),
        Some(d) => {
            eprintln!("error: --delta: expected three non-negative numbers δ1,δ2,δ3, got {d:?}");
            return ExitStatus::Invalid.into();
        }
        None => None,
    };
    let kinds = if all { hil_controller::ControllerKind::REGISTERED.to_vec() } else { vec![s.controller.kind] };
    let mut stable = true;
    let mut refused = false;
    let mut checks = Vec::new();
    for k in kinds {
        let mut sk = s.clone();
        sk.controller.kind = k;
        // a law the check cannot linearise is named; the others are still checked
        let c = match gains::check_scenario(&sk, delta) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("error: {e}");
                refused = true;
                continue;
            }
        };
        if !json {
            gains::print_report(&sk, &c);
        }
        stable &= c.stable && c.lambda_positive_definite != Some(false);
        checks.push(c);
    }
    if json && (all || !checks.is_empty()) {
        let text = if all { serde_json::to_string_pretty(&checks) } else { serde_json::to_string_pretty(&checks[0]) };
        println!("{}", text.expect("a gain check serialises"));
    }
    if refused {
        ExitStatus::Invalid.into()
    } else if stable {
        ExitCode::SUCCESS
    } else {
        ExitStatus::Fault.into()
    }
}

/// Counts allocations, so the services can report those of their tick loops.
#[global_allocator]
static ALLOCATOR: hil_runtime::CountingAllocator = hil_runtime::CountingAllocator;

/// `hil run --external`: the service left to an outside process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum External {
    /// The clock owner (a plant or DAQ bridge of another making).
    Plant,
    /// The controller.
    Controller,
    /// The trajectory.
    Trajectory,
    /// The logger (start it with `--out` the run's folder).
    Logger,
}

impl External {
    fn name(self) -> &'static str {
        match self {
            External::Plant => "plant",
            External::Controller => "controller",
            External::Trajectory => "trajectory",
            External::Logger => "logger",
        }
    }
}

/// `hil compare --wait`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum LockstepWait {
    /// Block on the iceoryx2 listeners.
    Block,
    /// Poll the subscribers, yielding the CPU every few polls.
    Spin,
}

fn main() -> ExitCode {
    hil_runtime::init_logging();
    let cli = Cli::parse();
    // what dead runs left behind goes first (never a live run's: see `hil clean`)
    if matches!(
        cli.command,
        Command::Run { .. }
            | Command::Compare { .. }
            | Command::Bench(_)
            | Command::Fit(_)
            | Command::Freqresp(_)
            | Command::Sweep(_)
    ) {
        clean::sweep();
    }
    match cli.command {
        Command::Run { scenario, out, domain, force, external } => {
            exit::code(None, launch::run(&scenario, out, domain, force, external.map(External::name)))
        }
        Command::Compare { scenario, durations, controllers, jobs, wait, out, force } => {
            let durations = durations.unwrap_or_else(|| compare::PROFILES.iter().map(|p| p.duration_s).collect());
            let wait = wait.map(|w| match w {
                LockstepWait::Block => hil_scenario::WaitStrategy::Block,
                LockstepWait::Spin => hil_scenario::WaitStrategy::Spin,
            });
            let controllers = match compare::controllers(controllers.as_deref()) {
                Ok(c) => c,
                Err(e) => return exit::code(None, Err(e)),
            };
            exit::code(None, compare::run(&scenario, &controllers, &durations, jobs, wait, out, force))
        }
        Command::Fit(a) => exit::code(Some("fit"), fit::run(&a)),
        Command::Freqresp(a) => exit::code(Some("freqresp"), freqresp::run(&a)),
        Command::Sweep(a) => exit::code(Some("sweep"), sweep::run(&a)),
        Command::CheckGains { scenario, delta, all, json } => check_gains(&scenario, delta, all, json),
        // as written: "auto" stays "auto" (a run chooses it, and records the choice)
        Command::Scenario { scenario } => match scenario.load() {
            Ok(s) => {
                print!("{}", s.to_toml());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitStatus::Invalid.into()
            }
        },
        Command::Target(a) => exit::code(None, target::run(&a)),
        Command::Tune(a) => exit::code(None, tune::run(&a)),
        Command::Replay(a) => exit::code(Some("replay"), replay::run(&a)),
        Command::Clean(a) => clean::run(&a),
        Command::Summarize { dir, force } => exit::code(Some("summarize"), summarize::run(&dir, force)),
        Command::Monitor(a) => exit::code(Some("monitor"), monitor::run(&a)),
        Command::Domains { all } => exit::code(Some("domains"), domains::run(all)),
        Command::Bench(a) => exit::code(Some("bench"), bench::run(&a)),
        Command::BenchPeer(a) => bench::peer(&a),
        Command::HostLimit(a) => exit::code(Some("host-limit"), bench::host::run(&a)),
        Command::Plant(a) => hil_plant_node::main(a),
        Command::Device(a) => hil_plant_node::device::main(a),
        Command::Bridge(BridgeCommand::Check(a)) => exit::code(Some("bridge check"), bridge_check::run(&a)),
        Command::Controller(a) => hil_controller_node::main(a),
        Command::Trajectory(a) => hil_trajectory_node::main(a),
        Command::Logger(a) => hil_logger_node::main(a),
    }
}
