//! The loop of the clock owner (the plant, or a DAQ bridge in its place): start-up barrier,
//! RUNNING, pre-roll, then per tick — pace to t_k, sample and publish, wait for command k
//! until t_k + τ_io (real time) or its arrival (lockstep, watchdog), judge it, finish the
//! period, publish the state and timing — and at the end the safe state and FINISHED.
//! What a tick *decides* lives in the task ([`ClockTask`], e.g. `hil_plant::PlantCycle`);
//! this loop only moves samples and reads the clock.
use std::time::Duration;

use hil_interfaces::monitor::monitor_reader;
use hil_interfaces::*;
use hil_plant::{Arrival, LoggerWatch, PlantCycle, PlantIo, TickResult};
use hil_runtime::{monotonic_ns, MonotonicClock, Pacer};
use hil_scenario::{Mode, WaitStrategy};

use crate::{lockstep_silence_is_death, process_liveness, Barrier, Error, FollowerSchedule, Liveness, Node};

/// Spinning lockstep: polls of the subscriber between two yields of the CPU.
pub const SPIN_POLLS_PER_YIELD: u32 = 64;

/// The pause between two polls of a spinning wait: a spin-loop hint, and every
/// [`SPIN_POLLS_PER_YIELD`]-th time a yield of the CPU, so a small host is not starved.
#[derive(Debug, Default, Clone, Copy)]
pub struct Spinner {
    polls: u32,
}

impl Spinner {
    /// One pause; `true` when it yielded (the moment for the slower checks of a wait).
    #[inline]
    pub fn pause(&mut self) -> bool {
        self.polls = self.polls.wrapping_add(1);
        if self.polls.is_multiple_of(SPIN_POLLS_PER_YIELD) {
            std::thread::yield_now();
            true
        } else {
            std::hint::spin_loop();
            false
        }
    }
}

/// The decisions of one tick of the clock owner (pure; see `hil_plant::PlantCycle`).
pub trait ClockTask {
    /// Reads the sensors at t_k (`published_mono_ns` is stamped by the loop); `None`: no
    /// reading for tick k (a DAQ bridge's lost frame), the tick is completed as a miss.
    fn sample(&mut self, k: u64) -> Option<SensorSample>;
    /// [t_k, t_k + τ_io) with command k−1.
    fn first_segment(&mut self);
    /// Judges command k and finishes the period.
    fn complete(&mut self, arrival: &Arrival) -> TickResult;
    /// A throw-away step for the pre-roll.
    fn rehearse(&self);
    /// Deadline misses so far.
    fn misses(&self) -> u64;
    /// The valve voltage of the safe state.
    fn safe_voltage_v(&self) -> f64;
    /// The device's frames define t_k: the loop does not pace itself (`plant.clock`).
    fn paced_by_device(&self) -> bool {
        false
    }
    /// The end of the run: the valve to its safe state for good (a bridge's last frame).
    fn shutdown(&mut self) {}
    /// The backend's counters for the end-of-run log line, if it has any.
    fn report(&self) -> Option<String> {
        None
    }
}

impl<Io: PlantIo> ClockTask for PlantCycle<Io> {
    fn sample(&mut self, k: u64) -> Option<SensorSample> {
        PlantCycle::sample(self, k)
    }
    fn paced_by_device(&self) -> bool {
        self.io().paced_by_device()
    }
    fn shutdown(&mut self) {
        self.io_mut().shutdown()
    }
    fn report(&self) -> Option<String> {
        self.io().report()
    }
    fn first_segment(&mut self) {
        PlantCycle::first_segment(self)
    }
    fn complete(&mut self, arrival: &Arrival) -> TickResult {
        PlantCycle::complete(self, arrival)
    }
    fn rehearse(&self) {
        PlantCycle::rehearse(self)
    }
    fn misses(&self) -> u64 {
        PlantCycle::misses(self)
    }
    fn safe_voltage_v(&self) -> f64 {
        PlantCycle::safe_voltage_v(self)
    }
}

enum Awaited {
    Command(Command, u64),
    FromTheFuture(u64),
    Missed,
    Interrupted,
}

/// Runs the clock owner's loop with `task` until the run ends; returns why it ended.
/// `peers` are the services the run needs before tick 0 (the start-up barrier).
pub fn run_clock_owner(node: &mut Node, task: &mut impl ClockTask, peers: &[ServiceId]) -> Result<EndReason, Error> {
    let d = &node.domain;
    let commands = d.subscriber(&topic::COMMAND, LOOP_BUFFER)?;
    let waker = d.waker(ServiceId::Plant)?;
    let mut barrier = Barrier::new(d)?;
    let sensor = d.publisher(&topic::SENSOR)?;
    let state = d.publisher(&topic::PLANT_STATE)?;
    let telemetry = d.publisher(&topic::TELEMETRY)?;
    let status = d.publisher(&topic::RUN_STATUS)?;
    let controller = d.notifier(ServiceId::Controller, WakeReason::Tick)?;
    // The trajectory and the logger are woken once command k is in (or missed), and in
    // lockstep only as often as they need ([`FollowerSchedule`]): they are not on the
    // critical path, so their wake-ups do not compete with the controller's.
    let followers =
        [d.notifier(ServiceId::Trajectory, WakeReason::Tick)?, d.notifier(ServiceId::Logger, WakeReason::Tick)?];
    // Real time: the logger's `hil/monitor` snapshots are its sign of life (read, never
    // waited for); silent for `logger.stall_ms`, it is lost. (In lockstep a stalled logger
    // slows the run down by design.)
    let watch_logger = node.scenario.run.mode == Mode::Realtime && peers.contains(&ServiceId::Logger);
    let logger_life = if watch_logger { Some(monitor_reader(d, true)?) } else { None };
    let mut logger_watch = LoggerWatch::new(node.scenario.logger.stall_ms);
    node.ready()?;
    if !barrier.wait(node, &waker, peers)? {
        return Ok(EndReason::Interrupted);
    }
    // every peer's run watch exists now: hand them the plant's Ready (its pid, for the
    // liveness probe of a silence) from the history
    node.refresh_ready();
    // every port of the run exists now: no publisher may have missed a subscriber
    // (best effort: a service whose subscriber slots are all taken cannot be probed)
    let d = &node.domain;
    for r in [
        d.rescan_publishers(&topic::SENSOR),
        d.rescan_publishers(&topic::SETPOINT),
        d.rescan_publishers(&topic::COMMAND),
        d.rescan_publishers(&topic::PLANT_STATE),
        d.rescan_publishers(&topic::TELEMETRY),
    ] {
        if let Err(e) = r {
            tracing::warn!("plant: {e}");
        }
    }
    warm_up(&[&sensor, &state, &telemetry, &status, &commands, &controller, &followers[0], &followers[1]]);
    if let Some(m) = &logger_life {
        m.warm();
    }

    let s = &node.scenario;
    let lockstep = s.run.mode == Mode::Lockstep;
    // spinning lockstep: poll for command k for up to `timing.spin_us`, then block
    let spin_ns = (lockstep && s.timing.lockstep_wait == WaitStrategy::Spin).then_some(s.timing.spin_us as u64 * 1000);
    let mut schedule = if lockstep {
        FollowerSchedule::lockstep(s.timing.lockstep_lead_ticks as u64)
    } else {
        FollowerSchedule::every_tick()
    };
    let ticks = s.ticks();
    let period_ns = s.timing.period_ns();
    let early_ns = s.timing.wake_early_us as u64 * 1000;
    let tau_ns = s.timing.io_delay_us as u64 * 1000;
    let watchdog_ns = s.timing.watchdog_ms as u64 * 1_000_000;
    let t0 = monotonic_ns() + if lockstep { 0 } else { s.timing.start_delay_ms as u64 * 1_000_000 };
    let everyone = [&controller, &followers[0], &followers[1]];
    let announce = |phase: RunPhase, reason: EndReason, ticks, misses, valve_voltage_v| -> Result<(), Error> {
        let st = RunStatus {
            phase: phase as u32,
            reason: reason as u32,
            t0_mono_ns: t0,
            period_ns,
            ticks,
            deadline_misses: misses,
            valve_voltage_v,
        };
        status.publish(st)?;
        everyone.iter().for_each(|n| n.notify_with(WakeReason::RunStatus));
        Ok(())
    };
    announce(RunPhase::Running, EndReason::None, ticks, 0, 0.0)?;

    let mut clock = MonotonicClock;
    let device_clock = !lockstep && task.paced_by_device();
    if !lockstep && !device_clock {
        // Pre-roll: empty slots on the real schedule up to t0, each waking every service and
        // waiting for the controller's answer, with a throw-away step: at tick 0 every
        // process is already in its periodic rhythm with warm caches.
        let slots = (s.timing.start_delay_ms as u64 * 1_000_000 / period_ns).saturating_sub(1);
        let preroll = Pacer::new(t0 - slots * period_ns, period_ns).with_early_wake(early_ns);
        for i in 0..slots {
            let (deadline, _) = preroll.wait_for(&mut clock, i);
            everyone.iter().for_each(|n| n.notify_with(WakeReason::Preroll));
            task.rehearse();
            let now = monotonic_ns();
            if now < deadline + tau_ns {
                waker.wait(Duration::from_nanos(deadline + tau_ns - now));
            }
            commands.drain(|_| {})?;
        }
    }

    let pacer = Pacer::new(t0, period_ns).with_early_wake(early_ns);
    let mut reason = EndReason::Completed;
    let mut done = 0u64;
    let mut usage_start = (None, None);
    let mut logger_lost = false;
    for k in 0..ticks {
        if node.stopping() {
            reason = EndReason::Interrupted;
            break;
        }
        // an external device clock: its frame k (read in `sample`) is t_k
        let (mut deadline, mut wake) =
            if lockstep || device_clock { (0, monotonic_ns()) } else { pacer.wait_for(&mut clock, k) };
        let (arrival, received_at, mut compute) = match task.sample(k) {
            // no reading for tick k (a bridge's lost frame, or its device lost): nothing to
            // answer; the valve holds (or goes safe) and the tick counts as the plant's miss
            None => {
                let c0 = monotonic_ns();
                if device_clock {
                    (deadline, wake) = (c0, c0);
                }
                task.first_segment();
                (Arrival::Missed { plant_late: true }, 0, monotonic_ns() - c0)
            }
            Some(mut sample) => {
                let published = monotonic_ns();
                if device_clock {
                    (deadline, wake) = (published, published);
                }
                sample.published_mono_ns = published;
                // a send that fails at run time (a subscriber died inside a blocked lossless
                // send) must not skip the safe state: it ends the run like a dead peer
                if let Err(e) = sensor.publish(sample) {
                    tracing::error!("plant: {e} at tick {k}: ending the run");
                    reason = EndReason::DeadPeer;
                    break;
                }
                controller.notify();
                let c0 = monotonic_ns();
                task.first_segment();
                let compute = monotonic_ns() - c0;

                let awaited = if lockstep {
                    await_command_lockstep(node, &commands, &waker, k, watchdog_ns, spin_ns)?
                } else {
                    await_command(node, &commands, &waker, k, deadline + tau_ns, spin_ns)?
                };
                match awaited {
                    Awaited::Command(c, at) => (Arrival::Command(c), at, compute),
                    Awaited::Missed => {
                        (Arrival::Missed { plant_late: !lockstep && published >= deadline + tau_ns }, 0, compute)
                    }
                    Awaited::FromTheFuture(tick) => {
                        tracing::error!(
                            "plant: a command for tick {tick} arrived while waiting for tick {k}: not the contract"
                        );
                        (Arrival::Invalid(FaultDetail::CommandFromTheFuture), 0, compute)
                    }
                    // interrupted while waiting: tick k is not completed and not counted
                    Awaited::Interrupted => {
                        reason = EndReason::Interrupted;
                        break;
                    }
                }
            }
        };
        let due_followers = schedule.after_tick(k, monotonic_ns());
        if due_followers.trajectory {
            followers[0].notify();
        }
        if due_followers.logger {
            followers[1].notify();
        }
        // Lockstep: the data topics are lossless, so a subscriber held stopped (the logger)
        // would block every send for ever; one that took no sample for `logger.stall_ms`
        // and whose process is stopped or gone was given up instead (`Node::join`), and the
        // run ends. (One whose process still runs is starved, and was waited for.)
        let arrival = if node.delivery_given_up() {
            let (who, how) = node.peers.lost().unwrap_or((ServiceId::Logger, Liveness::Unknown));
            tracing::error!(
                "plant: a subscriber of the data topics took no sample for {} ms (logger.stall_ms): the {} process {}",
                s.logger.stall_ms,
                who.name(),
                match how {
                    Liveness::Stopped => "is stopped",
                    Liveness::Gone => "is gone",
                    Liveness::Alive => "still runs but took nothing for 20 times as long: hung",
                    Liveness::Unknown => "is not known to run",
                }
            );
            if who == ServiceId::Logger {
                LoggerWatch::fault()
            } else {
                Arrival::PeerLost(FaultDetail::DeadPeer)
            }
        } else {
            arrival
        };
        let arrival = match &logger_life {
            Some(life) => {
                let heard = life.drain(|_| {})? > 0;
                match logger_watch.judge(monotonic_ns(), heard) {
                    Some(silent_ns) => {
                        tracing::error!(
                            "plant: the logger has published nothing for {} ms (logger.stall_ms = {}): stopped or stalled",
                            silent_ns / 1_000_000,
                            s.logger.stall_ms
                        );
                        LoggerWatch::fault()
                    }
                    None => arrival,
                }
            }
            None => arrival,
        };
        let c1 = monotonic_ns();
        let r = task.complete(&arrival);
        compute += monotonic_ns() - c1;
        let sent = publish_tick(&state, &telemetry, &r, (deadline, wake, received_at, compute), task.misses());
        done = k + 1;
        if let Err(e) = sent {
            tracing::error!("plant: {e} at tick {k}: ending the run");
            reason = r.end.unwrap_or(EndReason::DeadPeer);
            break;
        }
        if k == 0 {
            usage_start = hil_runtime::usage_snapshot();
        }
        if let Some(end) = r.end {
            let detail = FaultDetail::from_wire(r.state.fault_detail).unwrap_or(FaultDetail::None);
            tracing::error!(
                "plant: fault at tick {k}: {}; valve forced to 0 V ({})",
                detail.describe(),
                end.describe()
            );
            reason = end;
            logger_lost = detail == FaultDetail::LoggerSilent;
            break;
        }
    }

    // Last act: the valve to its safe state (0 V), announced with the end of the run.
    task.shutdown();
    if let Some(r) = task.report() {
        tracing::info!("plant: {r}");
    }
    node.report(done.saturating_sub(1), usage_start);
    announce(RunPhase::Finished, reason, done, task.misses(), task.safe_voltage_v())?;
    tracing::info!("plant: {} after {done} ticks, {} deadline misses; valve at 0 V", reason.describe(), task.misses());
    // Keep the shared memory alive until the logger (the one subscriber that must drain
    // every sample) has left on FINISHED, at most 5 s, not at all when it is the one lost: a
    // stopped or dead peer's subscription does not hold the plant up.
    let states = node.domain.topic(&topic::PLANT_STATE)?;
    let until = monotonic_ns() + 5_000_000_000;
    while !logger_lost && monotonic_ns() < until && pubsub_counts(&states).1 > 0 {
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(reason)
}

/// The plant's record of a completed tick: its state, then its telemetry (deadline, wake,
/// command received, compute), in that order.
fn publish_tick(
    state: &Outbox<PlantState>,
    telemetry: &Outbox<Telemetry>,
    r: &TickResult,
    (deadline, wake, received_at, compute): (u64, u64, u64, u64),
    misses: u64,
) -> Result<(), hil_interfaces::Error> {
    state.publish(r.state)?;
    telemetry.publish(Telemetry {
        tick: r.state.tick,
        service: ServiceId::Plant as u32,
        status: r.state.status,
        deadline_mono_ns: deadline,
        wake_mono_ns: wake,
        peer_mono_ns: received_at,
        done_mono_ns: monotonic_ns(),
        compute_ns: compute,
        misses_total: misses,
    })
}

/// Command k: until `due`, or until a stop signal. Older commands are late answers to ticks
/// already counted as missed: dropped. `spin_ns`: first poll the subscriber for that long
/// (yielding the CPU every [`SPIN_POLLS_PER_YIELD`] polls), then block on the listener.
fn await_command(
    node: &Node,
    commands: &Inbox<Command>,
    waker: &Waker,
    k: u64,
    due: u64,
    spin_ns: Option<u64>,
) -> Result<Awaited, Error> {
    let spin_until = spin_ns.map_or(0, |s| monotonic_ns() + s);
    let mut spinner = Spinner::default();
    loop {
        while let Some(c) = commands.next()? {
            if c.tick == k {
                return Ok(Awaited::Command(c, monotonic_ns()));
            }
            if c.tick > k {
                return Ok(Awaited::FromTheFuture(c.tick));
            }
        }
        if node.stopping() {
            return Ok(Awaited::Interrupted);
        }
        let now = monotonic_ns();
        if now < spin_until {
            spinner.pause();
            continue;
        }
        if now >= due {
            return Ok(Awaited::Missed);
        }
        waker.wait(Duration::from_nanos((due - now).min(100_000_000)));
    }
}

/// Lockstep: command k until the watchdog (`watchdog_ns` from now) has run out with the
/// controller's process — or another peer's, which the controller may be waiting for (the
/// trajectory's setpoint) — gone, stopped or unknown ([`lockstep_silence_is_death`]);
/// while every one still runs the controller is starved (a busy host, or its own send held
/// back by a starved logger): the wait goes on, with a warning each watchdog period.
fn await_command_lockstep(
    node: &Node,
    commands: &Inbox<Command>,
    waker: &Waker,
    k: u64,
    watchdog_ns: u64,
    spin_ns: Option<u64>,
) -> Result<Awaited, Error> {
    let started = monotonic_ns();
    loop {
        let awaited = await_command(node, commands, waker, k, monotonic_ns() + watchdog_ns, spin_ns)?;
        if !matches!(awaited, Awaited::Missed) {
            return Ok(awaited);
        }
        let silent_ns = monotonic_ns() - started;
        let controller = node.peers.pid(ServiceId::Controller).map_or(Liveness::Unknown, process_liveness);
        let others = node.peers.others(ServiceId::Plant).map(|(_, pid)| process_liveness(pid));
        if std::iter::once(controller).chain(others).any(|l| lockstep_silence_is_death(silent_ns, watchdog_ns, l)) {
            return Ok(Awaited::Missed);
        }
        tracing::warn!(
            "plant: no command {k} for {} ms (timing.watchdog_ms); the controller's process still runs, so it is \
             starved of CPU (a busy host): waiting",
            silent_ns / 1_000_000
        );
    }
}
