//! The trajectory process: keeps setpoints k … k + lead published ahead of the plant's
//! tick k ([`SetpointPlan`]), and answers on-line target requests. Every setpoint is the
//! generator at exactly t = k·T, whatever the wall time.
use std::process::ExitCode;

use hil_interfaces::*;
use hil_node::{run_service, run_woken, Cx, Ended, Error, Exit, Flow, Node, NodeArgs, Woken};
use hil_runtime::monotonic_ns;
use hil_scenario::ScenarioArgs;
use hil_trajectory::{batch_telemetry, retarget, Generator, MotionBounds, SetpointPlan};

/// Command line of the trajectory process.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-trajectory", about = "Trajectory process of the HIL stack")]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
}

/// Entry point shared by `hil-trajectory` and `hil trajectory`.
pub fn main(args: Args) -> ExitCode {
    run_service("trajectory", args.scenario.load_or_report(), |s| {
        let mut node = Node::join(ServiceId::Trajectory, &args.node.domain, &s.settings())?;
        let d = &node.domain;
        let bounds = s.motion_bounds();
        let lead = s.setpoint_lead_ticks();
        let mut task = Task {
            generator: Generator::new(&s.trajectory, s.timing.period_s(), &bounds),
            bounds,
            plan: SetpointPlan::new(lead, s.ticks()),
            period_ns: s.timing.period_ns(),
            targets: d.subscriber(&topic::TARGET, 16)?,
            acks: d.publisher(&topic::TARGET_ACK)?,
            // woken every lead/2 ticks in lockstep, where a full buffer would hold the plant up
            sensors: d.subscriber(&topic::SENSOR, 2 * lead as usize + LOOP_BUFFER)?,
            telemetry: d.publisher(&topic::TELEMETRY)?,
            setpoints: d
                .publisher(&topic::SETPOINT)?
                .notifying(d.notifier(ServiceId::Controller, WakeReason::Setpoint)?),
            batches: 0,
            usage_start: (None, None),
        };
        let waker = d.waker(ServiceId::Trajectory)?;
        let ended = run_woken(&mut node, &waker, &mut task)?;
        // loop ticks: the setpoints generated after the first batch
        let first_batch = lead + 1;
        node.report(task.plan.next_tick().saturating_sub(first_batch), task.usage_start);
        tracing::info!("trajectory: published {} setpoints", task.plan.next_tick());
        Ok(if ended == Ended::Done { Exit::Clean } else { Exit::Fault })
    })
}

struct Task {
    generator: Generator,
    bounds: MotionBounds,
    plan: SetpointPlan,
    period_ns: u64,
    targets: Inbox<TargetRequest>,
    acks: Outbox<TargetAck>,
    sensors: Inbox<SensorSample>,
    setpoints: Outbox<Setpoint>,
    telemetry: Outbox<Telemetry>,
    batches: u64,
    usage_start: (Option<u64>, Option<u64>),
}

impl Woken for Task {
    fn warm(&self) {
        warm_up(&[&self.sensors, &self.setpoints, &self.telemetry]);
    }

    fn on_wake(&mut self, cx: &Cx) -> Result<Flow, Error> {
        if cx.run.running.is_some() {
            self.plan.on_running();
        }
        while let Some(req) = self.targets.next()? {
            let ack = retarget(&mut self.generator, &req, &self.bounds, self.plan.next_tick());
            match ack.accepted {
                1 => tracing::info!(
                    "trajectory: retarget {} to {} m from tick {}",
                    req.request_id,
                    req.position_m,
                    ack.effective_tick
                ),
                _ => tracing::warn!(
                    "trajectory: retarget {} refused: {}; the motion continues",
                    req.request_id,
                    ack.reason()
                ),
            }
            let _ = self.acks.publish(ack);
        }
        let plan = &mut self.plan;
        self.sensors.drain(|s| plan.on_tick(s.tick))?;
        let due = self.plan.take_due();
        if !due.is_empty() {
            let (first, c0) = (due.start, monotonic_ns());
            for k in due {
                let x = self.generator.sample(k);
                let mut sp = self.plan.setpoint(k, &x, self.period_ns);
                sp.published_mono_ns = monotonic_ns();
                self.setpoints.publish(sp)?;
            }
            let compute_ns = monotonic_ns() - c0;
            self.setpoints.send_notifications();
            self.batches += 1;
            if self.batches == 1 {
                self.usage_start = hil_runtime::usage_snapshot();
            }
            let _ = self.telemetry.publish(batch_telemetry(first, cx.now_ns, compute_ns, monotonic_ns()));
        }
        Ok(if cx.over() { Flow::Done } else { Flow::Continue })
    }
}
