//! The plant process. It owns the sample clock: at t_k = t_0 + k·T it samples the emulated
//! cylinder and publishes sensor sample k, integrates [t_k, t_k + τ_io) with command k−1,
//! waits for command k until t_k + τ_io (real time) or until it arrives (lockstep, with a
//! watchdog), integrates the rest of the period with it, and publishes its true state and
//! timing. A missed command holds k−1 for the whole period and is counted; too many in a
//! row, a non-finite value or a controller fault drive the valve to 0 V and end the run.

use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

use hil_interfaces::*;
use hil_plant::{Plant, Sensors, AT_LOWER_STOP, AT_UPPER_STOP};
use hil_runtime::{apply_realtime, monotonic_ns, shutdown_flag, MonotonicClock, Pacer, RtRequest};
use hil_scenario::{Mode, Scenario, ScenarioArgs};

/// Command line of the plant process.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-plant", about = "Plant process of the HIL stack (emulated cylinder and servo valve)")]
pub struct Args {
    /// iceoryx2 domain of the run (1–64 of A-Z a-z 0-9 _ -).
    #[arg(long)]
    pub domain: String,
    /// Do not wait for a logger before tick 0.
    #[arg(long)]
    pub no_logger: bool,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
}

/// Entry point shared by `hil-plant` and `hil plant`.
pub fn main(args: Args) -> ExitCode {
    args.scenario.run_service("plant", |s| {
        run(&args, s).map(|reason| match reason {
            end_reason::COMPLETED | end_reason::INTERRUPTED => ExitCode::SUCCESS,
            reason => {
                tracing::error!("plant: run aborted ({})", reason_name(reason));
                ExitCode::from(3)
            }
        })
    })
}

/// Human name of an [`end_reason`].
pub fn reason_name(reason: u32) -> &'static str {
    match reason {
        end_reason::COMPLETED => "completed",
        end_reason::INTERRUPTED => "interrupted",
        end_reason::DEAD_PEER => "dead peer (command missing)",
        end_reason::NON_FINITE => "non-finite value or controller fault",
        _ => "unknown",
    }
}

fn run(args: &Args, s: &Scenario) -> Result<u32, Error> {
    let stop = shutdown_flag();
    let lockstep = s.run.mode == Mode::Lockstep;
    let domain = Domain::open(&args.domain, "plant", lockstep)?;

    let sensor_topic = domain.topic::<SensorSample>(names::SENSOR)?;
    let state_topic = domain.topic::<PlantState>(names::PLANT_STATE)?;
    let telemetry_topic = domain.topic::<Telemetry>(names::TELEMETRY)?;
    let status_topic = domain.topic::<RunStatus>(names::RUN_STATUS)?;
    let command_topic = domain.topic::<Command>(names::COMMAND)?;
    let setpoint_topic = domain.topic::<Setpoint>(names::SETPOINT)?;
    let wake_plant = domain.event(names::WAKE_PLANT)?;
    let wake_controller = domain.event(names::WAKE_CONTROLLER)?;
    let wake_trajectory = domain.event(names::WAKE_TRAJECTORY)?;
    let wake_logger = domain.event(names::WAKE_LOGGER)?;

    let command_sub = domain.subscriber(&command_topic, names::COMMAND, LOOP_BUFFER)?;
    let listener = wake_plant.listener_builder().create().map_err(|e| format!("listener: {e:?}"))?;
    let sensor_pub = domain.publisher(&sensor_topic)?;
    let state_pub = domain.publisher(&state_topic)?;
    let telemetry_pub = domain.publisher(&telemetry_topic)?;
    let status_pub = domain.publisher(&status_topic)?;
    let info_topic = domain.topic::<ServiceInfo>(names::SERVICE_INFO)?;
    let info_pub = domain.publisher(&info_topic)?;
    let notify = |e: &EventService| e.notifier_builder().create().map_err(|e| format!("notifier: {e:?}"));
    let (n_ctrl, n_traj, n_log) = (notify(&wake_controller)?, notify(&wake_trajectory)?, notify(&wake_logger)?);

    let granted = apply_realtime(
        "plant",
        RtRequest {
            priority: s.realtime.priority,
            cpu: cpu(s.realtime.cpu_plant),
            lock_memory: s.realtime.lock_memory,
        },
    );
    tracing::info!("plant: domain {} mode {} granted {granted:?}", domain.name(), s.run.mode.as_str());

    // Peers: a controller (command publisher + its wake listener), a trajectory (setpoint
    // publisher + listener) and, unless told otherwise, a logger (listener + subscriber).
    let started = monotonic_ns();
    let timeout_ns = s.timing.startup_timeout_ms as u64 * 1_000_000;
    loop {
        let ctrl = pubsub_counts(&command_topic).0 >= 1 && listener_count(&wake_controller) >= 1;
        let traj = pubsub_counts(&setpoint_topic).0 >= 1 && listener_count(&wake_trajectory) >= 1;
        let log = args.no_logger || (listener_count(&wake_logger) >= 1 && pubsub_counts(&state_topic).1 >= 1);
        if ctrl && traj && log {
            break;
        }
        if stop.load(Ordering::SeqCst) {
            return Ok(end_reason::INTERRUPTED);
        }
        if monotonic_ns() - started > timeout_ns {
            let mut missing = Vec::new();
            if !ctrl {
                missing.push("controller");
            }
            if !traj {
                missing.push("trajectory");
            }
            if !log {
                missing.push("logger");
            }
            return Err(format!(
                "peers not found in domain '{}' after {} ms: {} (timing.startup_timeout_ms)",
                domain.name(),
                s.timing.startup_timeout_ms,
                missing.join(", ")
            )
            .into());
        }
        std::thread::sleep(Duration::from_millis(2));
    }

    warm_up(&[&sensor_pub, &state_pub, &telemetry_pub, &status_pub, &command_sub, &n_ctrl, &n_traj, &n_log]);
    let ticks = s.ticks();
    let period_ns = s.timing.period_ns();
    let (period_s, tau_s) = (s.timing.period_s(), s.timing.io_delay_s());
    let tau_ns = s.timing.io_delay_us as u64 * 1000;
    let watchdog_ns = s.timing.watchdog_ms as u64 * 1_000_000;
    let t0 = monotonic_ns() + if lockstep { 0 } else { s.timing.start_delay_ms as u64 * 1_000_000 };
    let announce = |phase, reason, ticks, misses, valve_voltage_v| -> Result<(), Error> {
        status_pub
            .send_copy(RunStatus {
                phase,
                reason,
                t0_mono_ns: t0,
                period_ns,
                ticks,
                deadline_misses: misses,
                valve_voltage_v,
            })
            .map_err(|e| format!("run status: {e:?}"))?;
        for n in [&n_ctrl, &n_traj, &n_log] {
            let _ = n.notify_with_custom_event_id(EVENT_RUN_STATUS);
        }
        Ok(())
    };
    announce(run_phase::RUNNING, end_reason::NONE, ticks, 0, 0.0)?;

    let mut plant = Plant::new(&s.model, &s.plant, &s.uncertainty);
    let mut sensors = Sensors::new(&s.sensor);
    let pacer = Pacer::new(t0, period_ns);
    let mut clock = MonotonicClock;
    if !lockstep {
        // Pre-roll: empty ticks on the real schedule up to t0, each waking the controller
        // and waiting for its answer, with a throw-away physics step: at tick 0 every
        // process is already in its periodic rhythm with warm caches.
        let slots = (s.timing.start_delay_ms as u64 * 1_000_000 / period_ns).saturating_sub(1);
        let preroll = Pacer::new(t0 - slots * period_ns, period_ns);
        for i in 0..slots {
            let (d, _) = preroll.wait_for(&mut clock, i);
            for n in [&n_ctrl, &n_traj, &n_log] {
                let _ = n.notify_with_custom_event_id(EVENT_PREROLL);
            }
            let mut rehearsal = plant.clone();
            rehearsal.tick(0.0, 0.0, period_s, tau_s);
            std::hint::black_box(rehearsal.state());
            let due = d + tau_ns;
            let now = monotonic_ns();
            if now < due {
                let _ = listener.timed_wait(|_| {}, Duration::from_nanos(due - now));
            }
            while command_sub.receive().map_err(|e| format!("command receive: {e:?}"))?.is_some() {}
        }
    }
    let mut u_prev = 0.0;
    let mut misses = 0u64;
    let mut consecutive = 0u32;
    let mut reason = end_reason::COMPLETED;
    let mut done = 0u64;
    let mut usage_start = (None, None);

    for k in 0..ticks {
        if stop.load(Ordering::SeqCst) {
            reason = end_reason::INTERRUPTED;
            break;
        }
        let (deadline, wake) = if lockstep { (0, monotonic_ns()) } else { pacer.wait_for(&mut clock, k) };
        let x = plant.state();
        let mut r = sensors.read(&x);
        if s.faults.sensor_nan_at_tick == Some(k) {
            r.position_m = f64::NAN;
        }
        let stop_bits = plant.end_stop();
        let mut sensor_status = 0;
        if r.velocity_m_per_s.is_some() {
            sensor_status |= sensor_status::VELOCITY_VALID;
        }
        if stop_bits & AT_LOWER_STOP != 0 {
            sensor_status |= sensor_status::END_STOP_LOW;
        }
        if stop_bits & AT_UPPER_STOP != 0 {
            sensor_status |= sensor_status::END_STOP_HIGH;
        }
        let sample_time_ns = k * period_ns;
        let published = monotonic_ns();
        sensor_pub
            .send_copy(SensorSample {
                tick: k,
                sample_time_ns,
                position_m: r.position_m,
                p1_pa: r.p1_pa,
                p2_pa: r.p2_pa,
                velocity_m_per_s: r.velocity_m_per_s.unwrap_or(0.0),
                status: sensor_status,
                reserved: 0,
                published_mono_ns: published,
            })
            .map_err(|e| format!("sensor publish: {e:?}"))?;
        // Only the controller is on the critical path: the trajectory and the logger are
        // woken once command k is in (or missed), so their wake-ups do not compete with it.
        let _ = n_ctrl.notify_with_custom_event_id(EVENT_TICK);

        let c0 = monotonic_ns();
        plant.tick_first_segment(u_prev, period_s, tau_s);
        let mut compute = monotonic_ns() - c0;

        // Command k: until t_k + τ_io in real time, until it arrives (watchdog) in lockstep.
        let due = if lockstep { monotonic_ns() + watchdog_ns } else { deadline + tau_ns };
        let mut command = None;
        let mut received_at = 0;
        'wait: loop {
            while let Some(c) = command_sub.receive().map_err(|e| format!("command receive: {e:?}"))? {
                if c.tick == k {
                    command = Some(*c);
                    received_at = monotonic_ns();
                    break 'wait;
                }
                // older ticks are late answers: dropped (the miss was already counted)
            }
            let now = monotonic_ns();
            if now >= due || stop.load(Ordering::SeqCst) {
                break;
            }
            let _ = listener.timed_wait(|_| {}, Duration::from_nanos((due - now).min(100_000_000)));
        }

        if command.is_none() && stop.load(Ordering::SeqCst) {
            // interrupted while waiting: tick k is not completed and not counted
            reason = end_reason::INTERRUPTED;
            break;
        }
        for n in [&n_traj, &n_log] {
            let _ = n.notify_with_custom_event_id(EVENT_TICK);
        }
        let mut status = stop_bits_to_plant(stop_bits);
        let u_k = match command {
            Some(c) if c.status & command_status::FAULT_NON_FINITE != 0 || !c.valve_voltage_v.is_finite() => {
                status |= plant_status::FAULT;
                reason = end_reason::NON_FINITE;
                plant.safe_voltage_v()
            }
            Some(c) => {
                consecutive = 0;
                plant.saturate(c.valve_voltage_v)
            }
            None => {
                misses += 1;
                status |= plant_status::DEADLINE_MISS;
                // A miss the plant caused itself (it published after the deadline) says
                // nothing about the peer: only the others count towards "dead peer".
                if !lockstep && published >= deadline + tau_ns {
                    status |= plant_status::PLANT_LATE;
                } else {
                    consecutive += 1;
                }
                if lockstep || consecutive >= s.timing.max_consecutive_misses {
                    status |= plant_status::FAULT;
                    reason = end_reason::DEAD_PEER;
                    plant.safe_voltage_v()
                } else {
                    u_prev
                }
            }
        };
        let c1 = monotonic_ns();
        plant.tick_second_segment(u_k, period_s, tau_s);
        compute += monotonic_ns() - c1;
        if !plant.is_finite() {
            status |= plant_status::FAULT;
            reason = end_reason::NON_FINITE;
        }
        state_pub
            .send_copy(PlantState {
                tick: k,
                sample_time_ns,
                position_m: x[0],
                velocity_m_per_s: x[1],
                p1_pa: x[2],
                p2_pa: x[3],
                applied_voltage_v: u_k,
                status,
                reserved: 0,
            })
            .map_err(|e| format!("state publish: {e:?}"))?;
        telemetry_pub
            .send_copy(Telemetry {
                tick: k,
                service: service_id::PLANT,
                status,
                deadline_mono_ns: deadline,
                wake_mono_ns: wake,
                peer_mono_ns: received_at,
                done_mono_ns: monotonic_ns(),
                compute_ns: compute,
                misses_total: misses,
            })
            .map_err(|e| format!("telemetry publish: {e:?}"))?;
        u_prev = u_k;
        done = k + 1;
        if k == 0 {
            usage_start = hil_runtime::usage_snapshot();
        }
        if status & plant_status::FAULT != 0 {
            tracing::error!("plant: fault at tick {k}: valve forced to 0 V ({})", reason_name(reason));
            break;
        }
    }

    // Last act: the valve to its safe state (0 V). The emulated plant has nothing more to
    // integrate; a DAQ bridge writes 0 V to its output here.
    let info = service_info(
        service_id::PLANT,
        granted.as_tuple(),
        usage_start,
        hil_runtime::usage_snapshot(),
        done.saturating_sub(1),
    );
    let _ = info_pub.send_copy(info);
    announce(run_phase::FINISHED, reason, done, misses, plant.safe_voltage_v())?;
    tracing::info!("plant: {} after {done} ticks, {misses} deadline misses; valve at 0 V", reason_name(reason));
    // Keep the shared memory alive until the subscribers have drained it (they leave on
    // FINISHED), at most 5 s.
    let until = monotonic_ns() + 5_000_000_000;
    while monotonic_ns() < until && (pubsub_counts(&state_topic).1 > 0 || pubsub_counts(&sensor_topic).1 > 0) {
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(reason)
}

fn stop_bits_to_plant(bits: u32) -> u32 {
    let mut s = 0;
    if bits & AT_LOWER_STOP != 0 {
        s |= plant_status::END_STOP_LOW;
    }
    if bits & AT_UPPER_STOP != 0 {
        s |= plant_status::END_STOP_HIGH;
    }
    s
}

/// −1 ⇒ no pinning.
pub fn cpu(v: i32) -> Option<usize> {
    usize::try_from(v).ok()
}
