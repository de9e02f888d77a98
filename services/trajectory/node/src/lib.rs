//! The trajectory process: keeps setpoints k … k + lead published ahead of the plant's
//! tick k ([`SetpointPlan`]), and answers on-line changes (`hil tune trajectory.*`: a new
//! amplitude or frequency, or a Ruckig profile's new target and limits, `hil target`). Every setpoint is the generator at exactly t = k·T, whatever
//! the wall time; a change holds from a tick not yet published, so it never depends on when
//! it arrived, only on the tick it names.
use std::process::ExitCode;

use hil_interfaces::*;
use hil_node::{run_service, run_woken, Cx, Error, Flow, Node, NodeArgs, Woken};
use hil_runtime::monotonic_ns;
use hil_scenario::ScenarioArgs;
use hil_trajectory::{batch_telemetry, Generator, MotionBounds, Retarget, SetpointPlan, TrajectoryParams};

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
    run_service("trajectory", &args.node.domain, args.scenario.load_or_report(), |s| {
        let mut node = Node::join(ServiceId::Trajectory, &args.node.domain, &s.settings())?;
        let d = &node.domain;
        let bounds = s.motion_bounds();
        let lead = s.setpoint_lead_ticks();
        let mut task = Task {
            generator: Generator::new(&s.trajectory, s.timing.period_s(), &bounds),
            bounds,
            plan: SetpointPlan::new(lead, s.ticks()),
            period_ns: s.timing.period_ns(),
            // woken every lead/2 ticks in lockstep, where a full buffer would hold the plant up
            sensors: d.subscriber(&topic::SENSOR, 2 * lead as usize + LOOP_BUFFER)?,
            telemetry: d.publisher(&topic::TELEMETRY)?,
            setpoints: d
                .publisher(&topic::SETPOINT)?
                .notifying(d.notifier(ServiceId::Controller, WakeReason::Setpoint)?),
            batches: 0,
            told_given_up: None,
            usage_start: (None, None),
            tunes: d.server(&rpc::TUNE_TRAJECTORY)?,
            params: d.publisher(&topic::PARAMS)?,
            tuning: None,
            profile: s.trajectory.clone(),
            period_s: s.timing.period_s(),
            ticks: s.ticks(),
        };
        let waker = d.waker(ServiceId::Trajectory)?;
        let ended = run_woken(&mut node, &waker, &mut task)?;
        if let Some(s) = task.tuning.take() {
            let why = format!("the run ended before tick {}", s.at);
            tracing::warn!("trajectory: tune {} refused: {why}", s.ack.request_id);
            let _ = s.request.answer(TuneAck::refused(s.ack.request_id, &why));
        }
        // loop ticks: the setpoints generated after the first batch
        let first_batch = lead + 1;
        node.report(task.plan.next_tick().saturating_sub(first_batch), task.usage_start);
        tracing::info!("trajectory: published {} setpoints", task.plan.next_tick());
        Ok(ended.exit())
    })
}

struct Task {
    generator: Generator,
    bounds: MotionBounds,
    plan: SetpointPlan,
    period_ns: u64,
    sensors: Inbox<SensorSample>,
    setpoints: Outbox<Setpoint>,
    telemetry: Outbox<Telemetry>,
    batches: u64,
    /// The tick of the give-up the log was told of last.
    told_given_up: Option<u64>,
    usage_start: (Option<u64>, Option<u64>),
    tunes: Requests<TuneRequest, TuneAck>,
    params: Outbox<TuneAck>,
    /// The change scheduled, answered once its first setpoint is published.
    tuning: Option<Scheduled>,
    /// The profile's parameters now (with the accepted changes).
    profile: TrajectoryParams,
    period_s: f64,
    ticks: u64,
}

/// An accepted change waiting for its tick.
struct Scheduled {
    /// The first setpoint tick of the change.
    at: u64,
    /// The answer (for a retarget, its old values are filled in at `at`).
    ack: TuneAck,
    request: Request<TuneRequest, TuneAck>,
    /// A Ruckig retarget, applied just before setpoint `at` is generated (the blends of the
    /// other kinds are scheduled at once).
    retarget: Option<Retarget>,
}

impl Task {
    /// Schedules a requested change (validated here, once per request, off the tick) from
    /// `max(at_tick, first setpoint not yet generated)`, or answers its refusal.
    fn on_tune(&mut self, request: Request<TuneRequest, TuneAck>) {
        let req = *request.payload();
        let next = self.plan.next_tick();
        let from = req.at_tick.max(next);
        let refused = if self.tuning.is_some() {
            Some("another change is waiting for its tick".to_string())
        } else if req.at_tick != 0 && req.at_tick < next {
            Some(format!("tick {} is published already (next {next})", req.at_tick))
        } else if from >= self.ticks {
            Some(format!("the run ends before tick {from} (ticks 0–{})", self.ticks.saturating_sub(1)))
        } else if next < self.generator.settled_tick() {
            Some(format!("the previous change blends until tick {}", self.generator.settled_tick()))
        } else {
            None
        };
        if let Some(why) = refused {
            return self.refuse(request, &why);
        }
        let entries = req.entries();
        let mut ack = TuneAck { accepted: 1, effective_tick: from, ..TuneAck::refused(req.request_id, "") };
        let retarget = match self.generator.aim_now() {
            // a Ruckig retarget: range-checked now, applied (and its old values read) at `from`
            Some((_, limits)) => match hil_trajectory::tune::retargeted(limits, &self.bounds, entries) {
                Ok(r) => {
                    for (i, (key, value)) in req.entries().enumerate() {
                        (ack.keys[i], ack.new[i]) = (tune_key(key), value);
                    }
                    ack.count = req.count.min(TUNE_KEYS as u32);
                    Some(r)
                }
                Err(why) => return self.refuse(request, &why),
            },
            None => {
                let tuned = hil_trajectory::tune::tuned(&self.profile, &self.bounds, self.period_s, entries);
                let changes = match tuned.and_then(|(p, changes)| {
                    self.generator.retune(&p, from).map_err(|e| e.to_string())?;
                    self.profile = p;
                    Ok(changes)
                }) {
                    Ok(changes) => changes,
                    Err(why) => return self.refuse(request, &why),
                };
                ack.count = changes.len() as u32;
                for (i, c) in changes.iter().enumerate() {
                    (ack.keys[i], ack.old[i], ack.new[i]) = (tune_key(&c.key), c.old, c.new);
                }
                tracing::info!(
                    "trajectory: tune {} from tick {from}, the new profile exact from tick {}",
                    req.request_id,
                    self.generator.settled_tick()
                );
                None
            }
        };
        self.tuning = Some(Scheduled { at: from, ack, request, retarget });
    }

    fn refuse(&mut self, request: Request<TuneRequest, TuneAck>, why: &str) {
        let id = request.payload().request_id;
        tracing::warn!("trajectory: tune {id} refused: {why}; the profile runs on");
        let _ = request.answer(TuneAck::refused(id, why));
    }

    /// Applies the scheduled retarget just before setpoint `k` is generated, if it is due:
    /// the answer's old values are the motion's aim then. Refused when the new limits cannot
    /// hold from the motion of that tick (the motion then continues unchanged).
    fn retarget_at(&mut self, k: u64) {
        let Some(s) = self.tuning.as_mut().filter(|s| s.at == k && s.retarget.is_some()) else { return };
        let r = s.retarget.take().expect("just checked");
        let before = self.generator.aim_now().expect("a retarget is scheduled for a Ruckig profile only");
        match self.generator.retarget(&r, &self.bounds) {
            Ok(()) => {
                for i in 0..s.ack.count as usize {
                    let key = tune_key_str(&s.ack.keys[i]);
                    s.ack.old[i] = hil_trajectory::tune::retarget_old(key, before).unwrap_or(f64::NAN);
                }
                tracing::info!("trajectory: retarget {} to {} m from tick {k}", s.ack.request_id, r.position_m);
            }
            Err(why) => {
                let s = self.tuning.take().expect("just matched");
                // the tick first: a long value cuts the reason's tail, not the tick
                self.refuse(s.request, &format!("at tick {k}: trajectory.{why}"));
            }
        }
    }

    /// Says once, as it happens, that a Ruckig move had no profile and the setpoint holds
    /// (a run that stops short of its waypoints is no surprise in the log).
    fn tell_given_up(&mut self) {
        let given_up = self.generator.gave_up();
        if let Some((k, target_m)) = given_up.filter(|(k, _)| self.told_given_up != Some(*k)) {
            self.told_given_up = Some(k);
            let at_m = self.generator.aim_now().map_or(f64::NAN, |(x, _)| x);
            tracing::warn!(
                "trajectory: no jerk-limited profile to {target_m} m inside the stroke from tick {k}: \
                 the setpoint holds at {at_m} m until a retarget"
            );
        }
    }

    /// Answers the scheduled change once its first setpoint is published, and records it.
    fn answer_tuned(&mut self) {
        if self.tuning.as_ref().is_some_and(|s| self.plan.next_tick() > s.at) {
            if let Some(Scheduled { ack, request, .. }) = self.tuning.take() {
                let _ = self.params.publish(ack);
                let _ = request.answer(ack);
                tracing::info!("trajectory: tune {} took effect at tick {}", ack.request_id, ack.effective_tick);
            }
        }
    }
}

impl Woken for Task {
    fn warm(&self) {
        warm_up(&[&self.sensors, &self.setpoints, &self.telemetry, &self.tunes, &self.params]);
    }

    fn on_wake(&mut self, cx: &Cx) -> Result<Flow, Error> {
        if cx.run.running.is_some() {
            self.plan.on_running();
        }
        while let Some(request) = self.tunes.next()? {
            self.on_tune(request);
        }
        let plan = &mut self.plan;
        self.sensors.drain(|s| plan.on_tick(s.tick))?;
        let due = self.plan.take_due();
        if !due.is_empty() {
            let (first, c0) = (due.start, monotonic_ns());
            for k in due {
                self.retarget_at(k);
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
            self.answer_tuned();
            self.tell_given_up();
        }
        Ok(if cx.over() { Flow::Done } else { Flow::Continue })
    }
}
