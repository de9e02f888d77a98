//! `hil-controller --domain NAME [--scenario FILE] [--set k=v]…`: the controller process alone.
use clap::Parser;

fn main() -> std::process::ExitCode {
    hil_runtime::init_logging();
    hil_controller_node::main(hil_controller_node::Args::parse())
}
