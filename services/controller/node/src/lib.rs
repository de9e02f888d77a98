//! The controller process: woken by sensor sample k, it takes setpoint k (published ahead
//! by the trajectory), runs the control law and publishes command k. It never polls: it
//! blocks on its one wake-up listener. If setpoint k is not there when sensor k+1 arrives,
//! tick k is given up (the plant counts the miss) rather than answered with stale data.

use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

use hil_controller::{Controller, Measurement, Reference, VelocityEstimator};
use hil_interfaces::*;
use hil_runtime::{apply_realtime, monotonic_ns, shutdown_flag, RtRequest};
use hil_scenario::{Mode, Scenario, ScenarioArgs, WaitStrategy};

/// Command line of the controller process.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-controller", about = "Controller process of the HIL stack")]
pub struct Args {
    /// iceoryx2 domain of the run.
    #[arg(long)]
    pub domain: String,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
}

/// Entry point shared by `hil-controller` and `hil controller`.
pub fn main(args: Args) -> ExitCode {
    // Ok(false): the plant went silent (dead peer)
    args.scenario.run_service("controller", |s| {
        run(&args, s).map(|alive| if alive { ExitCode::SUCCESS } else { ExitCode::from(3) })
    })
}

const RING: usize = SETPOINT_BUFFER;

/// The spin window (open, close) for sensor sample `next_tick`, if the scenario asks for
/// spinning: around its due time t0 + k·T in real time, right after the last answer in
/// lockstep (where the next sample follows the command at once).
fn spin_window(s: &Scenario, t0_mono_ns: u64, next_tick: u64, last_answer_at: u64) -> Option<(u64, u64)> {
    if s.timing.controller_wait != WaitStrategy::Spin || t0_mono_ns == 0 {
        return None;
    }
    let spin = s.timing.spin_us as u64 * 1000;
    let open = match s.run.mode {
        Mode::Realtime => (t0_mono_ns + next_tick * s.timing.period_ns()).saturating_sub(spin),
        Mode::Lockstep => last_answer_at,
    };
    Some((open, open + 2 * spin))
}

/// Returns Ok(false) when the plant went silent (dead peer).
fn run(args: &Args, s: &Scenario) -> Result<bool, Error> {
    let stop = shutdown_flag();
    let domain = Domain::open(&args.domain, "controller", s.run.mode == Mode::Lockstep)?;
    let sensor_topic = domain.topic::<SensorSample>(names::SENSOR)?;
    let setpoint_topic = domain.topic::<Setpoint>(names::SETPOINT)?;
    let command_topic = domain.topic::<Command>(names::COMMAND)?;
    let telemetry_topic = domain.topic::<Telemetry>(names::TELEMETRY)?;
    let status_topic = domain.topic::<RunStatus>(names::RUN_STATUS)?;
    let wake_me = domain.event(names::WAKE_CONTROLLER)?;
    let wake_plant = domain.event(names::WAKE_PLANT)?;

    let listener = wake_me.listener_builder().create().map_err(|e| format!("listener: {e:?}"))?;
    let sensor_sub = domain.subscriber(&sensor_topic, names::SENSOR, LOOP_BUFFER)?;
    let setpoint_sub = domain.subscriber(&setpoint_topic, names::SETPOINT, SETPOINT_BUFFER)?;
    let status_sub = domain.subscriber(&status_topic, names::RUN_STATUS, 4)?;
    let telemetry_pub = domain.publisher(&telemetry_topic)?;
    let info_topic = domain.topic::<ServiceInfo>(names::SERVICE_INFO)?;
    let info_pub = domain.publisher(&info_topic)?;
    let plant_notifier = wake_plant.notifier_builder().create().map_err(|e| format!("notifier: {e:?}"))?;
    // created last: the plant takes a command publisher as "controller present"
    let command_pub = domain.publisher(&command_topic)?;

    let granted = apply_realtime(
        "controller",
        RtRequest {
            priority: s.realtime.priority,
            cpu: usize::try_from(s.realtime.cpu_controller).ok(),
            lock_memory: s.realtime.lock_memory,
        },
    );
    tracing::info!("controller: {:?} in domain {} granted {granted:?}", s.controller.kind, domain.name());

    let period_s = s.timing.period_s();
    let mut controller = Controller::new(&s.controller, &s.model, period_s);
    let mut velocity = VelocityEstimator::new(period_s, s.controller.velocity.filter_cutoff_hz);
    let mut ring: [Option<Setpoint>; RING] = [None; RING];
    let mut pending: Option<(SensorSample, u64)> = None;
    let mut given_up = 0u64;
    let mut seen_upto = 0u64;
    let (mut t0_mono_ns, mut next_tick, mut last_answer_at) = (0u64, 0u64, 0u64);
    let mut answered = 0u64;
    let mut usage_start = (None, None);
    let mut last_sensor_at = monotonic_ns();
    let mut running = false;
    let silence_ns =
        s.timing.watchdog_ms as u64 * 1_000_000 + if s.run.mode == Mode::Realtime { 1_000_000_000 } else { 0 };

    loop {
        let mut preroll = false;
        match spin_window(s, t0_mono_ns, next_tick, last_answer_at) {
            // bounded spin-then-block: block until the window opens, then poll the sensor
            // subscriber until the sample is there or the window closes
            Some((open, close)) if running => {
                let now = monotonic_ns();
                if now < open {
                    let _ = listener.timed_wait(|e| preroll |= e.id == EVENT_PREROLL, Duration::from_nanos(open - now));
                }
                while !sensor_sub.has_samples().unwrap_or(true) && monotonic_ns() < close {
                    std::hint::spin_loop();
                }
                let _ = listener.try_wait(|e| preroll |= e.id == EVENT_PREROLL);
            }
            _ => {
                let _ = listener.timed_wait(|e| preroll |= e.id == EVENT_PREROLL, Duration::from_millis(100));
            }
        }
        let woke = monotonic_ns();
        if preroll {
            // rehearse the tick's path without data: the law on a throw-away copy, and the
            // notification back to the plant
            let mut rehearsal = controller.clone();
            std::hint::black_box(rehearsal.update(
                &Measurement { position_m: 0.0, velocity_m_per_s: 0.0, p1_pa: 5e6, p2_pa: 5e6 },
                &Reference::default(),
            ));
            let _ = plant_notifier.notify_with_custom_event_id(EVENT_PREROLL);
        }
        let mut finished = false;
        while let Some(st) = status_sub.receive().map_err(|e| format!("status: {e:?}"))? {
            if st.phase == run_phase::RUNNING {
                t0_mono_ns = st.t0_mono_ns;
            }
            if st.phase == run_phase::RUNNING && !running {
                warm_up(&[&sensor_sub, &setpoint_sub, &command_pub, &telemetry_pub, &plant_notifier]);
            }
            running |= st.phase == run_phase::RUNNING;
            finished |= st.phase == run_phase::FINISHED;
        }
        while let Some(sp) = setpoint_sub.receive().map_err(|e| format!("setpoint: {e:?}"))? {
            ring[(sp.tick as usize) % RING] = Some(*sp);
        }
        while let Some(sample) = sensor_sub.receive().map_err(|e| format!("sensor: {e:?}"))? {
            // ticks overwritten in our buffer before we woke (a stall longer than the buffer)
            // were never seen: they are skipped too
            if sample.tick > seen_upto {
                given_up += sample.tick - seen_upto;
            }
            seen_upto = seen_upto.max(sample.tick + 1);
            if let Some((old, _)) = pending {
                if sample.tick > old.tick {
                    // the plant has moved on: answering k now would only be dropped as late
                    given_up += 1;
                    tracing::debug!(
                        "controller: sensor {} superseded by {} before it could be answered; skipped",
                        old.tick,
                        sample.tick
                    );
                }
            }
            pending = Some((*sample, woke));
            last_sensor_at = woke;
        }
        if let Some((sample, woke_at)) = pending {
            if let Some(sp) = ring[(sample.tick as usize) % RING].filter(|sp| sp.tick == sample.tick) {
                let v_est = velocity.update(sample.position_m);
                let v = if s.controller.velocity.use_sensor && sample.status & sensor_status::VELOCITY_VALID != 0 {
                    sample.velocity_m_per_s
                } else {
                    v_est
                };
                let m = Measurement {
                    position_m: sample.position_m,
                    velocity_m_per_s: v,
                    p1_pa: sample.p1_pa,
                    p2_pa: sample.p2_pa,
                };
                let r = Reference {
                    position_m: sp.position_m,
                    velocity_m_per_s: sp.velocity_m_per_s,
                    acceleration_m_per_s2: sp.acceleration_m_per_s2,
                    jerk_m_per_s3: sp.jerk_m_per_s3,
                };
                let c0 = monotonic_ns();
                let out = controller.update(&m, &r);
                let compute = monotonic_ns() - c0;
                let mut status = 0;
                if out.saturated {
                    status |= command_status::SATURATED;
                }
                if out.non_finite {
                    status |= command_status::FAULT_NON_FINITE;
                    tracing::error!("controller: non-finite input or output at tick {}: commanding 0 V", sample.tick);
                }
                let published = monotonic_ns();
                command_pub
                    .send_copy(Command {
                        tick: sample.tick,
                        valve_voltage_v: out.valve_voltage_v,
                        status,
                        reserved: 0,
                        compute_ns: compute,
                        sensor_received_mono_ns: woke_at,
                        published_mono_ns: published,
                    })
                    .map_err(|e| format!("command publish: {e:?}"))?;
                let _ = plant_notifier.notify_with_custom_event_id(EVENT_COMMAND);
                let _ = telemetry_pub.send_copy(Telemetry {
                    tick: sample.tick,
                    service: service_id::CONTROLLER,
                    status,
                    deadline_mono_ns: 0,
                    wake_mono_ns: woke_at,
                    peer_mono_ns: sample.published_mono_ns,
                    done_mono_ns: monotonic_ns(),
                    compute_ns: compute,
                    misses_total: given_up,
                });
                answered += 1;
                next_tick = sample.tick + 1;
                last_answer_at = monotonic_ns();
                if answered == 1 {
                    usage_start = hil_runtime::usage_snapshot();
                }
                pending = None;
            }
        }
        if finished || stop.load(Ordering::SeqCst) {
            break;
        }
        if running && monotonic_ns() - last_sensor_at > silence_ns {
            tracing::error!("controller: no sensor sample for {} ms: plant is dead", silence_ns / 1_000_000);
            return Ok(false);
        }
    }
    // A sample still pending at the end (interrupted mid-tick) was never answered: it is
    // reported with the skipped ones, in a last telemetry record.
    if let Some((sample, woke_at)) = pending {
        given_up += 1;
        let _ = telemetry_pub.send_copy(Telemetry {
            tick: sample.tick,
            service: service_id::CONTROLLER,
            status: 0,
            deadline_mono_ns: 0,
            wake_mono_ns: woke_at,
            peer_mono_ns: sample.published_mono_ns,
            done_mono_ns: monotonic_ns(),
            compute_ns: 0,
            misses_total: given_up,
        });
    }
    let info = service_info(
        service_id::CONTROLLER,
        granted.as_tuple(),
        usage_start,
        hil_runtime::usage_snapshot(),
        answered.saturating_sub(1),
    );
    let _ = info_pub.send_copy(info);
    tracing::info!("controller: answered {answered} ticks, skipped {given_up} (superseded or pending at the end)");
    Ok(true)
}
