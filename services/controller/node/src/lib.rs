//! The controller process: woken by sensor sample k, it takes setpoint k (published ahead
//! by the trajectory), runs the control law and publishes command k. The bookkeeping
//! (setpoint ring, skips, velocity source) is [`ControllerCycle`]'s; the loop is the
//! harness's ([`hil_node::run_woken`]).
use std::process::ExitCode;

use hil_controller::{controller_telemetry, spin_window, ControllerCycle, InputLimits, RetuneRefused};
use hil_interfaces::*;
use hil_node::{run_service, run_woken, Cx, Error, Flow, Node, NodeArgs, RunWatch, WaitPlan, Woken};
use hil_runtime::monotonic_ns;
use hil_scenario::ScenarioArgs;
use hil_scenario::{Mode, WaitStrategy};

/// Command line of the controller process.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-controller", about = "Controller process of the HIL stack")]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
}

/// Entry point shared by `hil-controller` and `hil controller`.
pub fn main(args: Args) -> ExitCode {
    run_service("controller", &args.node.domain, args.scenario.load_or_report(), |s| {
        let mut node = Node::join(ServiceId::Controller, &args.node.domain, &s.settings())?;
        let d = &node.domain;
        let waker = d.waker(ServiceId::Controller)?;
        let mut task = Task {
            cycle: ControllerCycle::new(&s.controller, &s.model, s.timing.period_s())
                .with_input_limits(input_limits(s)),
            sensors: d.subscriber(&topic::SENSOR, LOOP_BUFFER)?,
            setpoints: d.subscriber(&topic::SETPOINT, SETPOINT_BUFFER)?,
            telemetry: d.publisher(&topic::TELEMETRY)?,
            plant: d.notifier(ServiceId::Plant, WakeReason::Preroll)?,
            commands: d.publisher(&topic::COMMAND)?.notifying(d.notifier(ServiceId::Plant, WakeReason::Command)?),
            wait: Wait::of(s),
            period_ns: s.timing.period_ns(),
            next_tick: 0,
            warned: false,
            usage_start: (None, None),
            limits: input_limits(s),
            tunes: d.server(&rpc::TUNE_CONTROLLER)?,
            params: d.publisher(&topic::PARAMS)?,
            tuning: None,
            period_s: s.timing.period_s(),
        };
        tracing::info!("controller: {:?}", s.controller.kind);
        let ended = run_woken(&mut node, &waker, &mut task)?;
        if let (Some(at), Some((ack, request))) = (task.cycle.cancel_retune(), task.tuning.take()) {
            let why = format!("the run ended before tick {at}");
            tracing::warn!("controller: tune {} refused: {why}", ack.request_id);
            let _ = request.answer(TuneAck::refused(ack.request_id, &why));
        }
        // a sample still pending at the end was never answered: reported with the skipped
        if let Some((sample, woke)) = task.cycle.finish() {
            let tm = controller_telemetry(&sample, woke, monotonic_ns(), 0, 0, task.cycle.skipped());
            let _ = task.telemetry.publish(tm);
        }
        node.report(task.cycle.answered().saturating_sub(1), task.usage_start);
        tracing::info!("controller: answered {} ticks, skipped {}", task.cycle.answered(), task.cycle.skipped());
        Ok(ended.exit())
    })
}

/// How the controller waits for sample k, from the scenario once.
#[derive(Debug, Clone, Copy)]
enum Wait {
    /// Block on the listener.
    Block,
    /// Real time, `timing.controller_wait = "spin"`: a window around the sample's due time.
    Window { spin_ns: u64 },
    /// Lockstep, `timing.lockstep_wait = "spin"`: poll for up to `spin_ns`, then block.
    Poll { spin_ns: u64 },
}

impl Wait {
    fn of(s: &hil_scenario::Scenario) -> Self {
        let spin_ns = s.timing.spin_us as u64 * 1000;
        match s.run.mode {
            Mode::Lockstep if s.timing.lockstep_wait == WaitStrategy::Spin => Wait::Poll { spin_ns },
            Mode::Realtime if s.timing.controller_wait == WaitStrategy::Spin => Wait::Window { spin_ns },
            _ => Wait::Block,
        }
    }
}

struct Task {
    cycle: ControllerCycle,
    sensors: Inbox<SensorSample>,
    setpoints: Inbox<Setpoint>,
    commands: Outbox<Command>,
    telemetry: Outbox<Telemetry>,
    plant: Notify,
    wait: Wait,
    period_ns: u64,
    next_tick: u64,
    warned: bool,
    usage_start: (Option<u64>, Option<u64>),
    limits: InputLimits,
    tunes: Requests<TuneRequest, TuneAck>,
    params: Outbox<TuneAck>,
    /// The answer to the scheduled change and its request, answered once it took effect.
    tuning: Option<(TuneAck, Request<TuneRequest, TuneAck>)>,
    period_s: f64,
}

impl Task {
    /// Schedules a requested change (validated off the tick) or answers its refusal.
    fn on_tune(&mut self, request: Request<TuneRequest, TuneAck>) {
        let req = *request.payload();
        let refuse = |why: String| {
            tracing::warn!("controller: tune {} refused: {why}; the gains stay", req.request_id);
            TuneAck::refused(req.request_id, &why)
        };
        let at = (req.at_tick != 0).then_some(req.at_tick);
        let ack = match hil_controller::tune::apply(self.cycle.params(), self.period_s, &req) {
            Err(why) => refuse(why),
            Ok((params, ack)) => match self.cycle.retune(at, params) {
                Err(RetuneRefused::Past { next }) => {
                    refuse(format!("tick {} is answered already (next {next})", req.at_tick))
                }
                Err(RetuneRefused::Pending) => refuse("another change is waiting for its tick".into()),
                Err(RetuneRefused::OtherLaw) => refuse("the law cannot change while running".into()),
                Ok(()) => {
                    self.tuning = Some((ack, request));
                    return;
                }
            },
        };
        let _ = request.answer(ack);
    }
}

/// The input range of the controller: the stroke ± 1 mm (the end stops are rigid; sensor
/// noise and resolution stay far below), pressures within [P_r, P_s] widened by twice
/// `safety.pressure_margin_pa` (so an emulated plant's own envelope always fires first).
pub fn input_limits(s: &hil_scenario::Scenario) -> InputLimits {
    let margin = 2.0 * s.safety.pressure_margin_pa;
    InputLimits {
        position_m: (s.plant.stroke_min_m - 1e-3, s.plant.stroke_max_m + 1e-3),
        pressure_pa: (s.model.return_pressure_pa - margin, s.model.supply_pressure_pa + margin),
    }
}

impl Woken for Task {
    fn warm(&self) {
        warm_up(&[
            &self.sensors,
            &self.setpoints,
            &self.commands,
            &self.telemetry,
            &self.plant,
            &self.tunes,
            &self.params,
        ]);
    }

    fn wait_plan(&self, run: &RunWatch) -> WaitPlan {
        match (self.wait, run.running) {
            (Wait::Poll { spin_ns }, _) => WaitPlan::Poll { until_ns: monotonic_ns() + spin_ns },
            (Wait::Window { spin_ns }, Some(st)) => {
                let (open_ns, close_ns) = spin_window(st.t0_mono_ns, self.next_tick, self.period_ns, spin_ns);
                WaitPlan::SpinWindow { open_ns, close_ns }
            }
            _ => WaitPlan::Block,
        }
    }

    fn sample_waiting(&self) -> bool {
        // a sample, or the setpoint a pending sample waits for
        self.sensors.has_samples() || (self.cycle.pending().is_some() && self.setpoints.has_samples())
    }

    fn on_wake(&mut self, cx: &Cx) -> Result<Flow, Error> {
        if cx.wakes.contains(WakeReason::Preroll) {
            // rehearse the tick's path without data, and answer the plant
            self.cycle.rehearse();
            self.plant.notify();
        }
        while let Some(request) = self.tunes.next()? {
            self.on_tune(request);
        }
        let cycle = &mut self.cycle;
        self.setpoints.drain(|sp| cycle.on_setpoint(sp))?;
        self.sensors.drain(|s| {
            cycle.on_sensor(s, cx.now_ns);
        })?;
        if let Some((sample, woke)) = self.cycle.pending() {
            let c0 = monotonic_ns();
            if let Some(mut command) = self.cycle.answer() {
                command.compute_ns = monotonic_ns() - c0;
                command.published_mono_ns = monotonic_ns();
                // the poll for sensor k+1 starts after this publish and lasts `spin_ns`
                command.spin_us = match self.wait {
                    Wait::Poll { spin_ns } => (spin_ns / 1000) as u32,
                    _ => 0,
                };
                self.commands.publish(command)?;
                // a plant that still polls for this command finds it without being woken
                if !still_polling(sample.published_mono_ns, sample.spin_us, monotonic_ns()) {
                    self.commands.send_notifications();
                }
                if command.status & command_status::FAULT_NON_FINITE != 0 {
                    tracing::error!("controller: non-finite input or output at tick {}: commanding 0 V", sample.tick);
                }
                if let Some(f) = self.cycle.rejected() {
                    let l = self.limits;
                    tracing::error!(
                        "controller: sensor sample {} refused: {} out of range (position {:?} m, pressures {:?} Pa): commanding 0 V",
                        sample.tick,
                        f.field(),
                        l.position_m,
                        l.pressure_pa
                    );
                }
                let (status, skipped) = (command.status, self.cycle.skipped());
                let tm = controller_telemetry(&sample, woke, monotonic_ns(), status, command.compute_ns, skipped);
                let _ = self.telemetry.publish(tm);
                self.next_tick = sample.tick + 1;
                if let Some(tick) = self.cycle.take_retuned() {
                    if let Some((mut ack, request)) = self.tuning.take() {
                        ack.effective_tick = tick;
                        let _ = self.params.publish(ack);
                        let _ = request.answer(ack);
                        tracing::debug!("controller: tune {} took effect at tick {tick}", ack.request_id);
                    }
                }
                if self.cycle.answered() == 1 {
                    self.usage_start = hil_runtime::usage_snapshot();
                }
                // once per run: a plant without a velocity sensor is legitimate, but the
                // scenario asked for the sensor's velocity and the law now runs on another
                if !self.warned && self.cycle.velocity_fallbacks() > 0 {
                    self.warned = true;
                    tracing::warn!(
                        "controller: sensor sample {} carries no VELOCITY_VALID although controller.velocity.use_sensor = true: \
                         using the controller's own velocity estimate from here on (warned once)",
                        sample.tick
                    );
                }
            }
        }
        Ok(if cx.over() { Flow::Done } else { Flow::Continue })
    }
}
