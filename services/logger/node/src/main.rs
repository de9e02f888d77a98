//! `hil-logger --domain NAME --out DIR [--scenario FILE]`: the logger process alone.
use clap::Parser;

fn main() -> std::process::ExitCode {
    hil_runtime::init_logging();
    hil_logger_node::main(hil_logger_node::Args::parse())
}
