//! `hil-plant --domain NAME [--scenario FILE] [--set k=v]…`: the plant process alone.
use clap::Parser;

fn main() -> std::process::ExitCode {
    hil_runtime::init_logging();
    hil_plant_node::main(hil_plant_node::Args::parse())
}
