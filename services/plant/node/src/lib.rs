//! The plant process: the emulated cylinder ([`PlantCycle`]) as the clock owner of a run.
//! The loop — pacing, the timing contract, misses, faults, the safe state — is the
//! harness's ([`hil_node::run_clock_owner`]); what a tick decides is the plant core's.
use std::process::ExitCode;

use hil_interfaces::ServiceId;
use hil_node::{run_clock_owner, run_service, Exit, Node, NodeArgs};
use hil_plant::{CycleConfig, IoBackend, PlantCycle};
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
    run_service("plant", args.scenario.load_or_report(), |s| {
        let mut node = Node::join(ServiceId::Plant, &args.node.domain, &s.settings())?;
        let mut peers = vec![ServiceId::Controller, ServiceId::Trajectory];
        if !args.no_logger {
            peers.push(ServiceId::Logger);
        }
        let reason = match s.plant.io {
            IoBackend::Sim => run_clock_owner(&mut node, &mut cycle(s), &peers)?,
            IoBackend::Udp => {
                let io = udp::UdpIo::open(s)
                    .map_err(|e| hil_node::Error::service(format!("plant.device.bind {}", s.plant.device.bind), e))?;
                let mut bridge = PlantCycle::with_io(io, s.plant.valve_limit_v, &s.model, CycleConfig::of_scenario(s));
                run_clock_owner(&mut node, &mut bridge, &peers)?
            }
        };
        if reason.is_clean() {
            Ok(Exit::Clean)
        } else {
            tracing::error!("plant: run aborted ({})", reason.describe());
            Ok(Exit::Fault)
        }
    })
}

/// The emulated plant of a scenario.
pub fn cycle(s: &Scenario) -> PlantCycle {
    PlantCycle::new(&s.model, &s.plant, &s.uncertainty, &s.sensor, CycleConfig::of_scenario(s))
}
