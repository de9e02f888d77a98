//! `hil-plant --domain NAME [--scenario FILE] [--set k=v]…`: the plant process alone.
use clap::Parser;

/// Counts allocations, so the services can report those of their tick loops.
#[global_allocator]
static ALLOCATOR: hil_runtime::CountingAllocator = hil_runtime::CountingAllocator;

fn main() -> std::process::ExitCode {
    hil_runtime::init_logging();
    hil_plant_node::main(hil_plant_node::Args::parse())
}
