//! `hil-trajectory --domain NAME [--scenario FILE] [--set k=v]…`: the trajectory process alone.
use clap::Parser;

fn main() -> std::process::ExitCode {
    hil_runtime::init_logging();
    hil_trajectory_node::main(hil_trajectory_node::Args::parse())
}
