//! The plant process: the emulated cylinder ([`PlantCycle`]) as the clock owner of a run.
//! The loop — pacing, the timing contract, misses, faults, the safe state — is the
//! harness's ([`hil_node::run_clock_owner`]); what a tick decides is the plant core's.
use std::process::ExitCode;

use hil_interfaces::{EndReason, ServiceId};
use hil_node::{run_clock_owner, run_service, Exit, Node, NodeArgs};
use hil_plant::{CycleConfig, Emulation, IoParams, PlantCycle, PlantIo, SimIo};
use hil_scenario::Scenario;
use hil_scenario::ScenarioArgs;

pub mod device;
pub mod udp;

/// Command line of the plant process.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-plant", about = "Plant process of the HIL stack (emulated cylinder and servo valve)")]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Do not wait for a logger before tick 0.
    #[arg(long)]
    pub no_logger: bool,
}

/// Entry point shared by `hil-plant` and `hil plant`.
pub fn main(args: Args) -> ExitCode {
    run_service("plant", &args.node.domain, args.scenario.load_or_report(), |s| {
        let mut node = Node::join(ServiceId::Plant, &args.node.domain, &s.settings())?;
        let mut peers = vec![ServiceId::Controller, ServiceId::Trajectory];
        if !args.no_logger {
            peers.push(ServiceId::Logger);
        }
        let reason = run_backend(s, &mut node, &peers)?;
        if reason.is_clean() {
            Ok(Exit::Clean)
        } else {
            tracing::error!("plant: run aborted ({})", reason.describe());
            Ok(Exit::Fault)
        }
    })
}

/// Runs the clock owner over the backend `plant.io` selects: the process's list of
/// backends, a line each (the scenario's list is `hil_scenario::device::IoParams`).
fn run_backend(s: &Scenario, node: &mut Node, peers: &[ServiceId]) -> Result<EndReason, hil_node::Error> {
    match &s.plant.io {
        IoParams::Sim(p) => run_over::<SimIo>(p, s, node, peers),
        IoParams::Udp(p) => run_over::<udp::UdpIo>(p, s, node, peers),
    }
}

/// The backend's lifecycle around the run: configured from its block, activated as the
/// process enters its loop, deactivated (safe output) by the loop's end whatever ended it.
fn run_over<Io: PlantIo + Emulation>(
    params: &Io::Params,
    s: &Scenario,
    node: &mut Node,
    peers: &[ServiceId],
) -> Result<EndReason, hil_node::Error> {
    let context = |e: hil_plant::IoError| hil_node::Error::service(format!("plant.io ({})", s.plant.io.kind()), e);
    let mut cycle = PlantCycle::<Io>::configure(params, s).map_err(context)?;
    cycle.activate().map_err(context)?;
    let reason = run_clock_owner(node, &mut cycle, peers);
    cycle.deactivate();
    reason
}

/// The emulated plant of a scenario.
pub fn cycle(s: &Scenario) -> PlantCycle {
    PlantCycle::new(&s.model, &s.plant, &s.uncertainty, &s.sensor, CycleConfig::of_scenario(s))
}
