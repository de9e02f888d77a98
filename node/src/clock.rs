//! The clock owner's process: its iceoryx2 ports ([`OwnerPorts`] over a run's domain), the
//! start-up barrier, and [`run_clock_owner`] — set-up, then the one loop ([`OwnerLoop`]) on
//! CLOCK_MONOTONIC, then the drain. What a tick *decides* lives in the task ([`ClockTask`],
//! e.g. `hil_plant::PlantCycle`); the rules of the loop live in [`OwnerLoop`].
use std::time::Duration;

use hil_interfaces::monitor::monitor_reader;
use hil_interfaces::*;
use hil_runtime::{monotonic_ns, Clock, MonotonicClock};

use crate::{
    process_liveness, taken, Awaited, Barrier, ClockTask, CommandWait, Error, Followers, Liveness, LoopEvent, Mode,
    Node, OwnerLoop, OwnerPorts, Taken, WaitStrategy,
};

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

/// The clock owner's ports over a run's iceoryx2 domain.
struct IpcOwner<'n> {
    node: &'n Node,
    commands: Inbox<Command>,
    waker: Waker,
    sensor: Outbox<SensorSample>,
    state: Outbox<PlantState>,
    telemetry: Outbox<Telemetry>,
    status: Outbox<RunStatus>,
    controller: Notify,
    /// The trajectory's and the logger's: woken once command k is in (or missed), and in
    /// lockstep only as often as they need ([`crate::FollowerSchedule`]): they are not on
    /// the critical path, so their wake-ups do not compete with the controller's.
    followers: [Notify; 2],
    /// Real time: the logger's `hil/monitor` snapshots are its sign of life (read, never
    /// waited for). (In lockstep a stalled logger slows the run down by design.)
    logger_life: Option<Inbox<hil_interfaces::monitor::Monitor>>,
    /// How long to poll for command k before blocking ([`command_spin_ns`]).
    spin_ns: Option<u64>,
    /// What sensor k says of that poll (`SensorSample::spin_us`): spinning lockstep only,
    /// where the poll starts after the publish and lasts `spin_ns` (in real time it ends at
    /// t_k + τ_io, which the sample does not know).
    spin_hint_us: u32,
    /// (publish time, `spin_us`) of the last command taken: whether the controller still
    /// polls when sensor k+1 goes out ([`still_polling`]).
    controller_polls: (u64, u32),
    /// The latest command dropped as late ([`OwnerPorts::late_command`]).
    late: Option<Command>,
    usage_start: (Option<u64>, Option<u64>),
}

impl OwnerPorts for IpcOwner<'_> {
    fn send_sensor(&mut self, mut sample: SensorSample) -> Result<(), Error> {
        sample.spin_us = self.spin_hint_us;
        self.sensor.publish(sample)?;
        let (published, spin_us) = std::mem::take(&mut self.controller_polls);
        if !still_polling(published, spin_us, monotonic_ns()) {
            self.controller.notify();
        }
        Ok(())
    }

    fn await_command<C: Clock>(&mut self, k: u64, wait: CommandWait, clock: &mut C) -> Result<Awaited, Error> {
        let due = match wait {
            CommandWait::Until { due_ns } => due_ns,
            CommandWait::Watchdog { watchdog_ns } => clock.now_ns() + watchdog_ns,
        };
        let awaited = await_command(self.node, &self.commands, &self.waker, k, due, self.spin_ns, &mut self.late)?;
        if let Awaited::Command { command, .. } = &awaited {
            self.controller_polls = (command.published_mono_ns, command.spin_us);
        }
        Ok(awaited)
    }

    fn late_command(&mut self) -> Option<Command> {
        self.late.take()
    }

    fn peer_liveness(&self) -> Liveness {
        // the controller's process — or another peer's, which the controller may be
        // waiting for (the trajectory's setpoint)
        let controller = self.node.peers.pid(ServiceId::Controller).map_or(Liveness::Unknown, process_liveness);
        std::iter::once(controller)
            .chain(self.node.peers.others(ServiceId::Plant).map(|(_, pid)| process_liveness(pid)))
            .find(|l| *l != Liveness::Alive)
            .unwrap_or(Liveness::Alive)
    }

    fn event(&mut self, event: LoopEvent<'_>) {
        match event {
            LoopEvent::SendFailed { tick, error } => {
                tracing::error!("plant: {} at tick {tick}: ending the run", Chain(error))
            }
            LoopEvent::FromTheFuture { tick, command_tick } => tracing::error!(
                "plant: a command for tick {command_tick} arrived while waiting for tick {tick}: not the contract"
            ),
            LoopEvent::Starved { tick, silent_ms } => tracing::warn!(
                "plant: no command {tick} for {silent_ms} ms (timing.watchdog_ms); the controller's process still \
                 runs, so it is starved of CPU (a busy host): waiting"
            ),
            LoopEvent::GivenUp { who, how, stall_ms } => tracing::error!(
                "plant: a subscriber of the data topics took no sample for {stall_ms} ms (logger.stall_ms): the {} \
                 process {}",
                who.name(),
                match how {
                    Liveness::Stopped => "is stopped",
                    Liveness::Gone => "is gone",
                    Liveness::Alive => "still runs but took nothing for 20 times as long: hung",
                    Liveness::Unknown => "is not known to run",
                }
            ),
            LoopEvent::LoggerSilent { silent_ms, stall_ms } => tracing::error!(
                "plant: the logger has published nothing for {silent_ms} ms (logger.stall_ms = {stall_ms}): stopped \
                 or stalled"
            ),
            LoopEvent::Fault { tick, detail, end } => tracing::error!(
                "plant: fault at tick {tick}: {}; valve forced to 0 V ({})",
                detail.describe(),
                end.describe()
            ),
            LoopEvent::BackendReport(r) => tracing::info!("plant: {r}"),
            LoopEvent::Finished { reason, ticks, misses } => tracing::info!(
                "plant: {} after {ticks} ticks, {misses} deadline misses; valve at 0 V",
                reason.describe()
            ),
        }
    }

    fn wake_followers(&mut self, due: Followers) {
        if due.trajectory {
            self.followers[0].notify();
        }
        if due.logger {
            self.followers[1].notify();
        }
    }

    fn given_up(&self) -> Option<(ServiceId, Liveness)> {
        // Lockstep: the data topics are lossless, so a subscriber held stopped (the logger)
        // would block every send for ever; one that took no sample for `logger.stall_ms`
        // and whose process is stopped or gone was given up instead (`Node::join`).
        self.node.delivery_given_up().then(|| self.node.peers.lost().unwrap_or((ServiceId::Logger, Liveness::Unknown)))
    }

    fn logger_heard(&mut self) -> Result<Option<bool>, Error> {
        match &self.logger_life {
            Some(life) => Ok(Some(life.drain(|_| {})? > 0)),
            None => Ok(None),
        }
    }

    fn send_tick<C: Clock>(
        &mut self,
        state: &PlantState,
        mut telemetry: Telemetry,
        clock: &mut C,
    ) -> Result<(), Error> {
        self.state.publish(*state)?;
        telemetry.done_mono_ns = clock.now_ns();
        self.telemetry.publish(telemetry)?;
        Ok(())
    }

    fn announce(&mut self, status: &RunStatus) -> Result<(), Error> {
        self.status.publish(*status)?;
        for n in [&self.controller, &self.followers[0], &self.followers[1]] {
            n.notify_with(WakeReason::RunStatus);
        }
        Ok(())
    }

    fn stopping(&self) -> bool {
        self.node.stopping()
    }

    fn preroll_wake(&mut self) {
        for n in [&self.controller, &self.followers[0], &self.followers[1]] {
            n.notify_with(WakeReason::Preroll);
        }
    }

    fn preroll_settle<C: Clock>(&mut self, until_ns: u64, clock: &mut C) -> Result<(), Error> {
        let now = clock.now_ns();
        if now < until_ns {
            self.waker.wait(Duration::from_nanos(until_ns - now));
        }
        self.commands.drain(|_| {})?;
        Ok(())
    }

    fn ticked(&mut self, k: u64) {
        if k == 0 {
            self.usage_start = hil_runtime::usage_snapshot();
        }
    }

    fn finishing(&mut self, ticks: u64) {
        self.node.report(ticks.saturating_sub(1), self.usage_start);
    }
}

/// Runs the clock owner's process with `task` until the run ends; returns why it ended.
/// `peers` are the services the run needs before tick 0 (the start-up barrier).
pub fn run_clock_owner(node: &mut Node, task: &mut impl ClockTask, peers: &[ServiceId]) -> Result<EndReason, Error> {
    // set-up: every port, then Ready, then the barrier
    let d = &node.domain;
    let commands = d.subscriber(&topic::COMMAND, LOOP_BUFFER)?;
    let waker = d.waker(ServiceId::Plant)?;
    let mut barrier = Barrier::new(d)?;
    let sensor = d.publisher(&topic::SENSOR)?;
    let state = d.publisher(&topic::PLANT_STATE)?;
    let telemetry = d.publisher(&topic::TELEMETRY)?;
    let status = d.publisher(&topic::RUN_STATUS)?;
    let controller = d.notifier(ServiceId::Controller, WakeReason::Tick)?;
    let followers =
        [d.notifier(ServiceId::Trajectory, WakeReason::Tick)?, d.notifier(ServiceId::Logger, WakeReason::Tick)?];
    let settings = node.settings;
    // real time: a logger silent for `logger.stall_ms` is lost
    let watch_logger = settings.mode == Mode::Realtime && peers.contains(&ServiceId::Logger);
    let logger_life = if watch_logger { Some(monitor_reader(d, true)?) } else { None };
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
            tracing::warn!("plant: {}", Chain(&e));
        }
    }
    warm_up(&[&sensor, &state, &telemetry, &status, &commands, &controller, &followers[0], &followers[1]]);
    if let Some(m) = &logger_life {
        m.warm();
    }
    let t = &settings.timing;
    let mut ports = IpcOwner {
        node,
        commands,
        waker,
        sensor,
        state,
        telemetry,
        status,
        controller,
        followers,
        logger_life,
        spin_ns: command_spin_ns(settings.mode, t),
        spin_hint_us: sensor_spin_hint_us(settings.mode, t),
        controller_polls: (0, 0),
        late: None,
        usage_start: (None, None),
    };

    // the loop
    let mut owner = OwnerLoop::new(&settings, task.paced_by_device(), monotonic_ns());
    let outcome = owner.run(&mut ports, &mut MonotonicClock, task)?;

    // drain: keep the shared memory alive until the logger (the one subscriber that must
    // drain every sample) has left on FINISHED, at most 5 s, not at all when it is the one
    // lost: a stopped or dead peer's subscription does not hold the plant up.
    let states = node.domain.topic(&topic::PLANT_STATE)?;
    let until = monotonic_ns() + 5_000_000_000;
    while !outcome.logger_lost && monotonic_ns() < until && pubsub_counts(&states).1 > 0 {
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(outcome.reason)
}

/// How long the plant polls for command k before it blocks on the listener: spinning lockstep
/// up to `timing.spin_us`; in real time with a spinning controller up to τ_io, i.e. until the
/// command is due — a spinning pair, where the plant's own wake-up (tens of µs on a VM) would
/// otherwise eat τ_io (20 µs at 10 kHz); else not at all.
pub fn command_spin_ns(mode: Mode, t: &crate::TimingParams) -> Option<u64> {
    match mode {
        Mode::Lockstep => (t.lockstep_wait == WaitStrategy::Spin).then_some(t.spin_us as u64 * 1000),
        Mode::Realtime => (t.controller_wait == WaitStrategy::Spin).then_some(t.io_delay_us as u64 * 1000),
    }
}

/// What the plant writes in `SensorSample::spin_us`: `timing.spin_us` in spinning lockstep,
/// where its poll for the command starts at the publish and lasts that long; 0 elsewhere (in
/// real time the poll ends at t_k + τ_io, which the sample does not carry), so the controller
/// always notifies.
pub fn sensor_spin_hint_us(mode: Mode, t: &crate::TimingParams) -> u32 {
    if mode == Mode::Lockstep && t.lockstep_wait == WaitStrategy::Spin {
        t.spin_us
    } else {
        0
    }
}

/// Command k: until `due`, or until a stop signal. Older commands are late answers to ticks
/// already counted as missed: dropped (the latest kept in `late`). `spin_ns`: first poll the subscriber for that long
/// (yielding the CPU every [`SPIN_POLLS_PER_YIELD`] polls), then block on the listener.
fn await_command(
    node: &Node,
    commands: &Inbox<Command>,
    waker: &Waker,
    k: u64,
    due: u64,
    spin_ns: Option<u64>,
    late: &mut Option<Command>,
) -> Result<Awaited, Error> {
    let spin_until = spin_ns.map_or(0, |s| (monotonic_ns() + s).min(due));
    let mut spinner = Spinner::default();
    // one more look once the poll is over, before blocking: a controller that answered while
    // it still saw the poll open sent no notification (`still_polling`)
    let mut looked_after_poll = spin_ns.is_none();
    loop {
        while let Some(c) = commands.next()? {
            match taken(c.tick, k) {
                Taken::ThisTick => return Ok(Awaited::Command { command: c, received_ns: monotonic_ns() }),
                Taken::FromTheFuture => return Ok(Awaited::FromTheFuture(c.tick)),
                Taken::Late => *late = Some(c),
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
        // (past `due` a command is late however it came: real time's poll ends there)
        if now < due && !std::mem::replace(&mut looked_after_poll, true) {
            continue;
        }
        if now >= due {
            return Ok(Awaited::Missed);
        }
        waker.wait(Duration::from_nanos((due - now).min(100_000_000)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plant_polls_for_the_command_only_beside_a_spinning_peer() {
        let mut t = crate::TimingParams::default();
        assert_eq!(command_spin_ns(Mode::Realtime, &t), None);
        assert_eq!(command_spin_ns(Mode::Lockstep, &t), None);
        t.controller_wait = WaitStrategy::Spin;
        assert_eq!(command_spin_ns(Mode::Realtime, &t), Some(t.io_delay_us as u64 * 1000));
        assert_eq!(command_spin_ns(Mode::Lockstep, &t), None, "lockstep follows lockstep_wait");
        t.lockstep_wait = WaitStrategy::Spin;
        assert_eq!(command_spin_ns(Mode::Lockstep, &t), Some(t.spin_us as u64 * 1000));
    }

    #[test]
    fn the_sensor_says_how_long_the_plant_polls_only_in_spinning_lockstep() {
        let mut t = crate::TimingParams { controller_wait: WaitStrategy::Spin, ..Default::default() };
        assert_eq!(sensor_spin_hint_us(Mode::Realtime, &t), 0, "a real-time poll ends at the due time");
        assert_eq!(sensor_spin_hint_us(Mode::Lockstep, &t), 0);
        t.lockstep_wait = WaitStrategy::Spin;
        assert_eq!(sensor_spin_hint_us(Mode::Lockstep, &t), t.spin_us);
        assert_eq!(sensor_spin_hint_us(Mode::Realtime, &t), 0);
    }
}
