//! The trajectory process: keeps setpoints k … k + lead published ahead of the plant's
//! tick k, so the controller finds setpoint k waiting when sensor sample k wakes it. Every
//! setpoint is the generator sampled at exactly t = k·T, whatever the wall time.

use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

use hil_interfaces::*;
use hil_runtime::{apply_realtime, monotonic_ns, shutdown_flag, RtRequest};
use hil_scenario::{Mode, Scenario, ScenarioArgs};

/// Command line of the trajectory process.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-trajectory", about = "Trajectory process of the HIL stack")]
pub struct Args {
    /// iceoryx2 domain of the run.
    #[arg(long)]
    pub domain: String,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
}

/// Entry point shared by `hil-trajectory` and `hil trajectory`.
pub fn main(args: Args) -> ExitCode {
    args.scenario.run_service("trajectory", |s| run(&args, s).map(|()| ExitCode::SUCCESS))
}

fn run(args: &Args, s: &Scenario) -> Result<(), Error> {
    let stop = shutdown_flag();
    let domain = Domain::open(&args.domain, "trajectory", s.run.mode == Mode::Lockstep)?;
    let sensor_topic = domain.topic::<SensorSample>(names::SENSOR)?;
    let setpoint_topic = domain.topic::<Setpoint>(names::SETPOINT)?;
    let telemetry_topic = domain.topic::<Telemetry>(names::TELEMETRY)?;
    let status_topic = domain.topic::<RunStatus>(names::RUN_STATUS)?;
    let wake_me = domain.event(names::WAKE_TRAJECTORY)?;
    let wake_controller = domain.event(names::WAKE_CONTROLLER)?;

    let target_topic = domain.topic::<TargetRequest>(names::TARGET)?;
    let ack_topic = domain.topic::<TargetAck>(names::TARGET_ACK)?;
    let target_sub = domain.subscriber(&target_topic, names::TARGET, 16)?;
    let ack_pub = domain.publisher(&ack_topic)?;
    let listener = wake_me.listener_builder().create().map_err(|e| format!("listener: {e:?}"))?;
    let sensor_sub = domain.subscriber(&sensor_topic, names::SENSOR, LOOP_BUFFER)?;
    let status_sub = domain.subscriber(&status_topic, names::RUN_STATUS, 4)?;
    let telemetry_pub = domain.publisher(&telemetry_topic)?;
    let notifier = wake_controller.notifier_builder().create().map_err(|e| format!("notifier: {e:?}"))?;
    let setpoint_pub = domain.publisher(&setpoint_topic)?;

    let info_topic = domain.topic::<ServiceInfo>(names::SERVICE_INFO)?;
    let info_pub = domain.publisher(&info_topic)?;
    let granted = apply_realtime(
        "trajectory",
        RtRequest {
            priority: s.realtime.priority.saturating_sub(1),
            cpu: usize::try_from(s.realtime.cpu_trajectory).ok(),
            lock_memory: s.realtime.lock_memory,
        },
    );

    let period_s = s.timing.period_s();
    let period_ns = s.timing.period_ns();
    let lead = s.timing.setpoint_lead_ticks as u64;
    let ticks = s.ticks();
    let bounds = s.motion_bounds();
    let mut generator = s.trajectory.generator(period_s, &bounds);
    let mut next = 0u64;
    let mut usage_start = (None, None);
    let mut batches = 0u64;
    let mut horizon: Option<u64> = None;

    loop {
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(100));
        let woke = monotonic_ns();
        let mut finished = false;
        while let Some(st) = status_sub.receive().map_err(|e| format!("status: {e:?}"))? {
            if st.phase == run_phase::RUNNING {
                warm_up(&[&sensor_sub, &setpoint_pub, &telemetry_pub, &notifier]);
                horizon = Some(horizon.unwrap_or(0).max(lead));
            }
            finished |= st.phase == run_phase::FINISHED;
        }
        while let Some(req) = target_sub.receive().map_err(|e| format!("target: {e:?}"))? {
            let limits = (req.flags & target_flags::LIMITS_VALID != 0).then_some([
                req.max_velocity_m_per_s,
                req.max_acceleration_m_per_s2,
                req.max_jerk_m_per_s3,
            ]);
            let r = hil_trajectory::Retarget { position_m: req.position_m, limits };
            let ack = match generator.retarget(&r, &bounds) {
                Ok(()) => {
                    tracing::info!(
                        "trajectory: retarget {} to {} m (limits {limits:?}) from tick {next}",
                        req.request_id,
                        req.position_m
                    );
                    TargetAck::new(req.request_id, next, true, "")
                }
                Err(why) => {
                    tracing::warn!(
                        "trajectory: retarget {} refused: {why}; the current motion continues",
                        req.request_id
                    );
                    TargetAck::new(req.request_id, 0, false, &why)
                }
            };
            let _ = ack_pub.send_copy(ack);
        }
        let mut latest = None;
        while let Some(sample) = sensor_sub.receive().map_err(|e| format!("sensor: {e:?}"))? {
            latest = Some(sample.tick);
        }
        if let Some(k) = latest {
            horizon = Some(horizon.unwrap_or(0).max(k + lead));
        }
        if let Some(h) = horizon {
            let last = h.min(ticks.saturating_sub(1));
            if next <= last {
                let first = next;
                let c0 = monotonic_ns();
                while next <= last {
                    let x = generator.sample(next);
                    setpoint_pub
                        .send_copy(Setpoint {
                            tick: next,
                            sample_time_ns: next * period_ns,
                            position_m: x.position_m,
                            velocity_m_per_s: x.velocity_m_per_s,
                            acceleration_m_per_s2: x.acceleration_m_per_s2,
                            jerk_m_per_s3: x.jerk_m_per_s3,
                            status: if next + 1 == ticks { setpoint_status::FINISHED } else { 0 },
                            reserved: 0,
                            published_mono_ns: monotonic_ns(),
                        })
                        .map_err(|e| format!("setpoint publish: {e:?}"))?;
                    next += 1;
                }
                let compute = monotonic_ns() - c0;
                batches += 1;
                if batches == 1 {
                    usage_start = hil_runtime::usage_snapshot();
                }
                let _ = notifier.notify_with_custom_event_id(EVENT_SETPOINT);
                let _ = telemetry_pub.send_copy(Telemetry {
                    tick: first,
                    service: service_id::TRAJECTORY,
                    status: 0,
                    deadline_mono_ns: 0,
                    wake_mono_ns: woke,
                    peer_mono_ns: 0,
                    done_mono_ns: monotonic_ns(),
                    compute_ns: compute,
                    misses_total: 0,
                });
            }
        }
        if finished || stop.load(Ordering::SeqCst) {
            break;
        }
    }
    // loop ticks: the setpoints generated after the first batch
    let first_batch = s.timing.setpoint_lead_ticks as u64 + 1;
    let info = service_info(
        service_id::TRAJECTORY,
        granted.as_tuple(),
        usage_start,
        hil_runtime::usage_snapshot(),
        next.saturating_sub(first_batch),
    );
    let _ = info_pub.send_copy(info);
    tracing::info!("trajectory: published {next} setpoints");
    Ok(())
}
