//! The clock owner's loop, written once: pre-roll, then per tick — pace to t_k, sample and
//! send, wait for command k, judge it, finish the period, send the state and timing — and at
//! the end the safe state and FINISHED. It is generic over its ports ([`OwnerPorts`]: the
//! iceoryx2 ports of a run, `run_clock_owner`; the in-process peers of `hil-sim`; the
//! open-loop commands of `hil bridge check`) and over its clock (CLOCK_MONOTONIC, or
//! `hil_runtime::FakeClock`), so the rules of a tick — a command from the future, a late or
//! missing one, the plant's own lateness, a given-up subscriber, a silent logger, the miss
//! limits, a device without a reading, the end stop — are the same code in every one of
//! them, and are unit-tested here without a process.
//!
//! What a tick *decides* lives in the task ([`ClockTask`]); this loop only moves samples
//! and reads the clock. It allocates nothing per tick and logs nothing itself: what it has
//! to say goes to the ports as a [`LoopEvent`] (the process logs it).
use hil_interfaces::{
    Command, EndReason, FaultDetail, PlantState, RunPhase, RunStatus, SensorSample, ServiceId, Telemetry,
};
use hil_runtime::{Clock, Pacer};

use crate::{
    lockstep_silence_is_death, overrun_cause, Arrival, ClockTask, Error, FollowerSchedule, Followers, Liveness,
    LoggerWatch, MissStamps, Mode, RunSettings,
};

/// How the loop waits for command k.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandWait {
    /// Real time: until t_k + τ_io (CLOCK_MONOTONIC, ns); then it is a miss.
    Until {
        /// t_k + τ_io.
        due_ns: u64,
    },
    /// Lockstep: for up to `watchdog_ns`; the loop then asks the host whether the peer is
    /// dead (a miss, hence a dead peer) or starved (it waits on).
    Watchdog {
        /// `timing.watchdog_ms` in ns.
        watchdog_ns: u64,
    },
}

/// What the wait for command k found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Awaited {
    /// Command k, received at `received_ns`. (Older commands are late answers to ticks
    /// already counted as missed: the ports drop them.)
    Command {
        /// The command.
        command: Command,
        /// When it was taken.
        received_ns: u64,
    },
    /// A command for a later tick came first: not the contract.
    FromTheFuture(u64),
    /// None in time ([`CommandWait`]).
    Missed,
    /// A stop signal came while waiting: tick k is not completed and not counted.
    Interrupted,
}

/// What a command taken while waiting for command k is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Taken {
    /// Command k.
    ThisTick,
    /// A late answer to a tick already counted as missed: dropped.
    Late,
    /// A command for a tick not yet sampled: not the contract.
    FromTheFuture,
}

/// Sorts a command for `command_tick` taken while the loop waits for command `k` (every
/// port's wait uses this rule).
#[inline]
pub fn taken(command_tick: u64, k: u64) -> Taken {
    match command_tick.cmp(&k) {
        core::cmp::Ordering::Equal => Taken::ThisTick,
        core::cmp::Ordering::Less => Taken::Late,
        core::cmp::Ordering::Greater => Taken::FromTheFuture,
    }
}

/// What the loop has to say about the run: the process logs it, the in-process loop and
/// the tests keep quiet or keep it.
#[derive(Debug)]
pub enum LoopEvent<'a> {
    /// A send failed at run time at tick `tick`: the run ends as a dead peer.
    SendFailed {
        /// The tick.
        tick: u64,
        /// The failure.
        error: &'a Error,
    },
    /// A command for `command_tick` came while the loop waited for `tick`.
    FromTheFuture {
        /// The tick waited for.
        tick: u64,
        /// The command's.
        command_tick: u64,
    },
    /// Lockstep: no command `tick` for `silent_ms` (`timing.watchdog_ms` and more), but
    /// the peers' processes still run: they are starved of CPU, and waited for.
    Starved {
        /// The tick waited for.
        tick: u64,
        /// How long so far.
        silent_ms: u64,
    },
    /// A subscriber a stalled lossless send gave up (lockstep).
    GivenUp {
        /// Whom.
        who: ServiceId,
        /// What the host says of its process.
        how: Liveness,
        /// `logger.stall_ms`.
        stall_ms: u32,
    },
    /// The logger silent for `logger.stall_ms` (real time).
    LoggerSilent {
        /// How long.
        silent_ms: u64,
        /// `logger.stall_ms`.
        stall_ms: u32,
    },
    /// Tick `tick` ended the run with a fault; the valve is at 0 V.
    Fault {
        /// The tick.
        tick: u64,
        /// The cause.
        detail: FaultDetail,
        /// The end reason.
        end: EndReason,
    },
    /// The backend's counters at the end of the run.
    BackendReport(&'a str),
    /// The run is over.
    Finished {
        /// Why.
        reason: EndReason,
        /// Ticks completed.
        ticks: u64,
        /// Deadline misses.
        misses: u64,
    },
}

/// Everything the clock owner's loop exchanges with the rest of the run.
pub trait OwnerPorts {
    /// Sends sensor sample k (stamped) and wakes the controller. An error (a send that
    /// failed at run time) ends the run as a dead peer, through the safe state.
    fn send_sensor(&mut self, sample: SensorSample) -> Result<(), Error>;
    /// Waits for command k as `wait` says, sorting what comes by [`taken`].
    fn await_command<C: Clock>(&mut self, k: u64, wait: CommandWait, clock: &mut C) -> Result<Awaited, Error>;
    /// Lockstep, once the watchdog ran out: what the host says of the processes command k
    /// waits on (the controller's, and the peers it may wait for itself) — the first that
    /// is not alive, else [`Liveness::Alive`]. Unknown by default: a silent peer is dead.
    fn peer_liveness(&self) -> Liveness {
        Liveness::Unknown
    }
    /// Something the loop has to say (see [`LoopEvent`]); nothing by default.
    fn event(&mut self, _event: LoopEvent<'_>) {}
    /// Wakes the services off the critical path that are due ([`FollowerSchedule`]).
    fn wake_followers(&mut self, due: Followers);
    /// Lockstep: a subscriber that a stalled lossless send gave up, and why.
    fn given_up(&self) -> Option<(ServiceId, Liveness)> {
        None
    }
    /// Real time: the latest command that came after its tick had been counted as missed
    /// (a late answer [`taken`] drops), handed out once: its stamps tell the controller's
    /// share of a streak of misses. None by default.
    fn late_command(&mut self) -> Option<Command> {
        None
    }
    /// Real time: whether the logger gave a sign of life since the last tick; `None` when
    /// it is not watched (lockstep, or a run without a logger).
    fn logger_heard(&mut self) -> Result<Option<bool>, Error> {
        Ok(None)
    }
    /// Sends the completed tick: the state, then the telemetry (its `done_mono_ns` stamped
    /// after the state went out).
    fn send_tick<C: Clock>(&mut self, state: &PlantState, telemetry: Telemetry, clock: &mut C) -> Result<(), Error>;
    /// Announces the run's phase (RUNNING, FINISHED) to every service.
    fn announce(&mut self, status: &RunStatus) -> Result<(), Error>;
    /// Whether SIGINT or SIGTERM asked the run to stop.
    fn stopping(&self) -> bool {
        false
    }
    /// A pre-roll slot opens: wake every service for an empty round.
    fn preroll_wake(&mut self) {}
    /// The pre-roll slot closes at `until_ns`: wait for the controller's answer until then
    /// and drop it.
    fn preroll_settle<C: Clock>(&mut self, _until_ns: u64, _clock: &mut C) -> Result<(), Error> {
        Ok(())
    }
    /// Tick `k` went out (the process takes its usage snapshot after tick 0).
    fn ticked(&mut self, _k: u64) {}
    /// The run is over after `ticks` ticks, the valve safe; called before FINISHED.
    fn finishing(&mut self, _ticks: u64) {}
}

/// How one tick ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// On to the next tick.
    Next,
    /// The run ends, for this reason.
    End(EndReason),
}

/// How the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outcome {
    /// Why.
    pub reason: EndReason,
    /// Ticks completed.
    pub ticks: u64,
    /// Deadline misses.
    pub misses: u64,
    /// The logger was given up for silence (nobody is left to drain the record).
    pub logger_lost: bool,
}

/// The clock owner's loop over a run's settings (see the module).
#[derive(Debug, Clone)]
pub struct OwnerLoop {
    lockstep: bool,
    device_clock: bool,
    ticks: u64,
    period_ns: u64,
    tau_ns: u64,
    watchdog_ns: u64,
    early_ns: u64,
    start_delay_ns: u64,
    stall_ms: u32,
    t0_ns: u64,
    pacer: Pacer,
    schedule: FollowerSchedule,
    logger_watch: LoggerWatch,
    done: u64,
    logger_lost: bool,
    /// Real time: the stamps of the last miss counted towards the limit.
    last_miss: MissStamps,
    /// When sensor k was published, at `k % PUBLISHED_RING` (for a late command's stamps).
    published_ns: [u64; PUBLISHED_RING],
}

/// How many ticks back a late command's sensor sample is remembered.
const PUBLISHED_RING: usize = 64;

impl OwnerLoop {
    /// The loop of a run with `settings`, set up at `now_ns`. `paced_by_device`: the task's
    /// device frames define t_k (`plant.clock = "external"`, real time only). Tick 0 is
    /// due at once in lockstep, `timing.start_delay_ms` from now in real time.
    pub fn new(settings: &RunSettings, paced_by_device: bool, now_ns: u64) -> Self {
        let t = &settings.timing;
        let lockstep = settings.mode == Mode::Lockstep;
        let period_ns = t.period_ns();
        let early_ns = t.wake_early_us as u64 * 1000;
        let start_delay_ns = t.start_delay_ms as u64 * 1_000_000;
        let t0_ns = now_ns + if lockstep { 0 } else { start_delay_ns };
        Self {
            lockstep,
            device_clock: !lockstep && paced_by_device,
            ticks: settings.ticks,
            period_ns,
            tau_ns: t.io_delay_us as u64 * 1000,
            watchdog_ns: t.watchdog_ms as u64 * 1_000_000,
            early_ns,
            start_delay_ns,
            stall_ms: settings.logger_stall_ms,
            t0_ns,
            pacer: Pacer::new(t0_ns, period_ns).with_early_wake(early_ns),
            schedule: if lockstep {
                FollowerSchedule::lockstep(t.lockstep_lead_ticks as u64)
            } else {
                FollowerSchedule::realtime(t.setpoint_lead_ticks as u64, period_ns)
            },
            logger_watch: LoggerWatch::new(settings.logger_stall_ms),
            done: 0,
            logger_lost: false,
            last_miss: MissStamps::default(),
            published_ns: [0; PUBLISHED_RING],
        }
    }

    /// t_0 (CLOCK_MONOTONIC of the loop's clock).
    pub fn t0_ns(&self) -> u64 {
        self.t0_ns
    }

    /// Ticks completed so far.
    pub fn ticks_done(&self) -> u64 {
        self.done
    }

    /// The run status announced for `phase`.
    fn status(&self, phase: RunPhase, reason: EndReason, ticks: u64, misses: u64, valve_voltage_v: f64) -> RunStatus {
        RunStatus {
            phase: phase as u32,
            reason: reason as u32,
            t0_mono_ns: self.t0_ns,
            period_ns: self.period_ns,
            ticks,
            deadline_misses: misses,
            valve_voltage_v,
        }
    }

    /// The whole run: RUNNING, the pre-roll, every tick until the last or an end, then the
    /// valve to its safe state for good and FINISHED with the reason.
    pub fn run<P: OwnerPorts, C: Clock, T: ClockTask>(
        &mut self,
        ports: &mut P,
        clock: &mut C,
        task: &mut T,
    ) -> Result<Outcome, Error> {
        ports.announce(&self.status(RunPhase::Running, EndReason::None, self.ticks, 0, 0.0))?;
        self.preroll(ports, clock, task)?;
        let mut reason = EndReason::Completed;
        for k in 0..self.ticks {
            if let Step::End(r) = self.tick(k, ports, clock, task)? {
                reason = r;
                break;
            }
        }
        self.finish(reason, ports, task)
    }

    /// Real time on the loop's own timer: empty slots on the real schedule up to t_0, each
    /// waking every service and waiting for the controller's answer, with a throw-away step:
    /// at tick 0 every process is already in its periodic rhythm with warm caches. (None in
    /// lockstep, or when a device's frames define t_k.)
    pub fn preroll<P: OwnerPorts, C: Clock, T: ClockTask>(
        &self,
        ports: &mut P,
        clock: &mut C,
        task: &mut T,
    ) -> Result<(), Error> {
        if self.lockstep || self.device_clock {
            return Ok(());
        }
        let slots = (self.start_delay_ns / self.period_ns).saturating_sub(1);
        let preroll = Pacer::new(self.t0_ns - slots * self.period_ns, self.period_ns).with_early_wake(self.early_ns);
        for i in 0..slots {
            let (deadline, _) = preroll.wait_for(clock, i);
            ports.preroll_wake();
            task.rehearse();
            ports.preroll_settle(deadline + self.tau_ns, clock)?;
        }
        Ok(())
    }

    /// Tick k.
    pub fn tick<P: OwnerPorts, C: Clock, T: ClockTask>(
        &mut self,
        k: u64,
        ports: &mut P,
        clock: &mut C,
        task: &mut T,
    ) -> Result<Step, Error> {
        if ports.stopping() {
            return Ok(Step::End(EndReason::Interrupted));
        }
        // an external device clock: its frame k (read in `sample`) is t_k
        let (mut deadline, mut wake) =
            if self.lockstep || self.device_clock { (0, clock.now_ns()) } else { self.pacer.wait_for(clock, k) };
        let (arrival, received_at, mut compute) = match task.sample(k) {
            // no reading for tick k (a bridge's lost frame, or its device lost): nothing to
            // answer; the valve holds (or goes safe) and the tick counts as the plant's miss
            None => {
                let c0 = clock.now_ns();
                if self.device_clock {
                    (deadline, wake) = (c0, c0);
                }
                task.first_segment();
                (Arrival::Missed { plant_late: true }, 0, clock.now_ns() - c0)
            }
            Some(mut sample) => {
                let published = clock.now_ns();
                if self.device_clock {
                    (deadline, wake) = (published, published);
                }
                sample.published_mono_ns = published;
                self.published_ns[k as usize % PUBLISHED_RING] = published;
                // a send that fails at run time (a subscriber died inside a blocked lossless
                // send) must not skip the safe state: it ends the run like a dead peer
                if let Err(e) = ports.send_sensor(sample) {
                    ports.event(LoopEvent::SendFailed { tick: k, error: &e });
                    return Ok(Step::End(EndReason::DeadPeer));
                }
                let c0 = clock.now_ns();
                task.first_segment();
                let compute = clock.now_ns() - c0;
                let due_ns = deadline + self.tau_ns;
                let awaited = if self.lockstep {
                    self.await_lockstep(k, ports, clock)?
                } else {
                    ports.await_command(k, CommandWait::Until { due_ns }, clock)?
                };
                match awaited {
                    Awaited::Command { command, received_ns } => (Arrival::Command(command), received_ns, compute),
                    Awaited::Missed => {
                        let plant_late = !self.lockstep && published >= due_ns;
                        if !plant_late {
                            self.last_miss = MissStamps {
                                tau_ns: self.tau_ns,
                                plant_wake_late_ns: wake.saturating_sub(deadline),
                                plant_publish_late_ns: published.saturating_sub(deadline),
                                controller: None,
                            };
                        }
                        (Arrival::Missed { plant_late }, 0, compute)
                    }
                    Awaited::FromTheFuture(tick) => {
                        ports.event(LoopEvent::FromTheFuture { tick: k, command_tick: tick });
                        (Arrival::Invalid(FaultDetail::CommandFromTheFuture), 0, compute)
                    }
                    Awaited::Interrupted => return Ok(Step::End(EndReason::Interrupted)),
                }
            }
        };
        let due = self.schedule.after_tick(k, clock.now_ns());
        ports.wake_followers(due);
        let arrival = self.overrides(arrival, ports, clock)?;
        let c1 = clock.now_ns();
        let mut r = task.complete(&arrival);
        compute += clock.now_ns() - c1;
        self.name_an_overrun(k, &arrival, &mut r, ports);
        let telemetry = Telemetry {
            tick: r.state.tick,
            service: ServiceId::Plant as u32,
            status: r.state.status,
            deadline_mono_ns: deadline,
            wake_mono_ns: wake,
            peer_mono_ns: received_at,
            done_mono_ns: 0,
            compute_ns: compute,
            misses_total: task.misses(),
        };
        let sent = ports.send_tick(&r.state, telemetry, clock);
        self.done = k + 1;
        if let Err(e) = sent {
            ports.event(LoopEvent::SendFailed { tick: k, error: &e });
            return Ok(Step::End(r.end.unwrap_or(EndReason::DeadPeer)));
        }
        ports.ticked(k);
        if let Some(end) = r.end {
            let detail = FaultDetail::from_wire(r.state.fault_detail).unwrap_or(FaultDetail::None);
            ports.event(LoopEvent::Fault { tick: k, detail, end });
            self.logger_lost = detail == FaultDetail::LoggerSilent;
            return Ok(Step::End(end));
        }
        Ok(Step::Next)
    }

    /// Real time: the task ends the run as a dead peer on `timing.max_consecutive_misses`
    /// in a row; with every peer's process alive and running that is not what happened.
    /// The run then ends as [`EndReason::Overrun`], the fault detail naming the late stage
    /// from the stamps of the last miss ([`overrun_cause`]). A gone, stopped or unknown peer
    /// stays a dead peer.
    /// The controller's stamps come from the latest late command of the streak, if one came.
    fn name_an_overrun<P: OwnerPorts>(&self, k: u64, arrival: &Arrival, r: &mut crate::TickResult, ports: &mut P) {
        let late = ports.late_command();
        let dead_peer = r.end == Some(EndReason::DeadPeer) && r.state.fault_detail == FaultDetail::DeadPeer as u32;
        if self.lockstep || !dead_peer || !matches!(arrival, Arrival::Missed { .. }) {
            return;
        }
        if ports.peer_liveness() == Liveness::Alive {
            let mut stamps = self.last_miss;
            if let Some(c) = late.filter(|c| k.saturating_sub(c.tick) < PUBLISHED_RING as u64) {
                let sensor_at = self.published_ns[c.tick as usize % PUBLISHED_RING];
                stamps.controller = Some(crate::ControllerStamps {
                    tick: c.tick,
                    woke_after_sensor_ns: c.sensor_received_mono_ns.saturating_sub(sensor_at),
                    compute_ns: c.compute_ns,
                });
            }
            let cause = overrun_cause(&stamps);
            r.state.fault_detail = cause as u32;
            r.end = Some(cause.end_reason());
        }
    }

    /// Lockstep: command k, waited for up to the watchdog at a time. When it has run out,
    /// the host is asked about the peers ([`OwnerPorts::peer_liveness`]): one gone, stopped or
    /// unknown is dead (a miss, hence a dead peer); while every one still runs they are
    /// starved of CPU (a busy host, or a send held back by a starved logger) and waited
    /// for, up to twenty watchdogs ([`lockstep_silence_is_death`]).
    fn await_lockstep<P: OwnerPorts, C: Clock>(&self, k: u64, ports: &mut P, clock: &mut C) -> Result<Awaited, Error> {
        let started = clock.now_ns();
        loop {
            let awaited = ports.await_command(k, CommandWait::Watchdog { watchdog_ns: self.watchdog_ns }, clock)?;
            if awaited != Awaited::Missed {
                return Ok(awaited);
            }
            let silent_ns = clock.now_ns() - started;
            if lockstep_silence_is_death(silent_ns, self.watchdog_ns, ports.peer_liveness()) {
                return Ok(Awaited::Missed);
            }
            ports.event(LoopEvent::Starved { tick: k, silent_ms: silent_ns / 1_000_000 });
        }
    }

    /// A lost peer overrides whatever command k was: a subscriber a stalled lossless send
    /// gave up (lockstep: a stopped or gone process, or one hung for 20 limits; a starved
    /// one was waited for), or a logger silent for `logger.stall_ms` (real time).
    fn overrides<P: OwnerPorts, C: Clock>(
        &mut self,
        arrival: Arrival,
        ports: &mut P,
        clock: &mut C,
    ) -> Result<Arrival, Error> {
        if let Some((who, how)) = ports.given_up() {
            ports.event(LoopEvent::GivenUp { who, how, stall_ms: self.stall_ms });
            return Ok(if who == ServiceId::Logger {
                LoggerWatch::fault()
            } else {
                Arrival::PeerLost(FaultDetail::DeadPeer)
            });
        }
        if let Some(heard) = ports.logger_heard()? {
            if let Some(silent_ns) = self.logger_watch.judge(clock.now_ns(), heard) {
                ports.event(LoopEvent::LoggerSilent { silent_ms: silent_ns / 1_000_000, stall_ms: self.stall_ms });
                return Ok(LoggerWatch::fault());
            }
        }
        Ok(arrival)
    }

    /// The last act: the valve to its safe state (0 V), announced with the end of the run.
    pub fn finish<P: OwnerPorts, T: ClockTask>(
        &mut self,
        reason: EndReason,
        ports: &mut P,
        task: &mut T,
    ) -> Result<Outcome, Error> {
        task.shutdown();
        if let Some(r) = task.report() {
            ports.event(LoopEvent::BackendReport(&r));
        }
        ports.finishing(self.done);
        let misses = task.misses();
        ports.announce(&self.status(RunPhase::Finished, reason, self.done, misses, task.safe_voltage_v()))?;
        ports.event(LoopEvent::Finished { reason, ticks: self.done, misses });
        Ok(Outcome { reason, ticks: self.done, misses, logger_lost: self.logger_lost })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{MemoryPorts, Reply, Sent, TickResult};
    use hil_interfaces::{plant_status, RunPhase};
    use hil_runtime::FakeClock;

    const T_NS: u64 = 500_000;
    const TAU_NS: u64 = 100_000;

    /// What the loop asked of the task, in order.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Call {
        Sample(u64),
        FirstSegment,
        Complete(Arrival),
        Rehearse,
        Shutdown,
    }

    /// A task that records the loop's calls. It reads a sample every tick but `no_reading`,
    /// applies every command, holds on a miss (ending the run on one when `end_on_miss`)
    /// and, like the plant, ends the run on a broken contract or a lost peer.
    #[derive(Default)]
    struct Recorder {
        calls: std::cell::RefCell<Vec<Call>>,
        no_reading: Vec<u64>,
        end_on_miss: bool,
        /// With `end_on_miss`: the miss that ends the run (0 and 1: the first).
        misses_to_end: u64,
        tick: u64,
        misses: u64,
    }

    impl Recorder {
        fn calls(&self) -> Vec<Call> {
            self.calls.borrow().clone()
        }
        fn completed(&self) -> Vec<Arrival> {
            self.calls().into_iter().filter_map(|c| if let Call::Complete(a) = c { Some(a) } else { None }).collect()
        }
    }

    impl ClockTask for Recorder {
        fn sample(&mut self, k: u64) -> Option<SensorSample> {
            self.calls.borrow_mut().push(Call::Sample(k));
            self.tick = k;
            (!self.no_reading.contains(&k)).then_some(SensorSample { tick: k, ..Default::default() })
        }
        fn first_segment(&mut self) {
            self.calls.borrow_mut().push(Call::FirstSegment);
        }
        fn complete(&mut self, arrival: &Arrival) -> TickResult {
            self.calls.borrow_mut().push(Call::Complete(*arrival));
            let (status, detail) = match *arrival {
                Arrival::Command(_) => (0, None),
                Arrival::Missed { plant_late } => {
                    self.misses += 1;
                    let late = if plant_late { plant_status::PLANT_LATE } else { 0 };
                    let end = self.end_on_miss && self.misses >= self.misses_to_end;
                    (plant_status::DEADLINE_MISS | late, end.then_some(FaultDetail::DeadPeer))
                }
                Arrival::Invalid(d) | Arrival::PeerLost(d) => (plant_status::FAULT, Some(d)),
            };
            let state = PlantState {
                tick: self.tick,
                status,
                fault_detail: detail.map_or(0, |d| d as u32),
                applied_voltage_v: if let Arrival::Command(c) = arrival { c.valve_voltage_v } else { 0.0 },
                ..Default::default()
            };
            TickResult { state, end: detail.map(FaultDetail::end_reason) }
        }
        fn rehearse(&self) {
            self.calls.borrow_mut().push(Call::Rehearse);
        }
        fn misses(&self) -> u64 {
            self.misses
        }
        fn safe_voltage_v(&self) -> f64 {
            0.0
        }
        fn shutdown(&mut self) {
            self.calls.borrow_mut().push(Call::Shutdown);
        }
    }

    fn settings(mode: Mode, ticks: u64) -> RunSettings {
        let mut s = RunSettings { mode, ticks, logger_stall_ms: 200, ..Default::default() };
        s.timing.period_us = (T_NS / 1000) as u32;
        s.timing.io_delay_us = (TAU_NS / 1000) as u32;
        s.timing.wake_early_us = 0;
        s
    }

    fn run<R: FnMut(&SensorSample) -> Reply>(
        s: &RunSettings,
        ports: &mut MemoryPorts<R>,
        clock: &mut FakeClock,
        task: &mut Recorder,
    ) -> Outcome {
        let mut owner = OwnerLoop::new(s, false, clock.peek_ns());
        owner.run(ports, clock, task).expect("in-memory ports do not fail")
    }

    fn cmd(k: u64, u_v: f64) -> Arrival {
        Arrival::Command(Command { tick: k, valve_voltage_v: u_v, ..Default::default() })
    }

    #[test]
    fn a_tick_is_sample_first_segment_then_the_command_and_the_state_goes_out_after_the_sample() {
        let (s, mut clock, mut task) = (settings(Mode::Lockstep, 3), FakeClock::at(1_000), Recorder::default());
        let mut ports = MemoryPorts::new(|x: &SensorSample| Reply::at_once(x.tick as f64));
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!(out, Outcome { reason: EndReason::Completed, ticks: 3, misses: 0, logger_lost: false });
        use Call::*;
        #[rustfmt::skip]
        let expected = vec![
            Sample(0), FirstSegment, Complete(cmd(0, 0.0)),
            Sample(1), FirstSegment, Complete(cmd(1, 1.0)),
            Sample(2), FirstSegment, Complete(cmd(2, 2.0)),
            Shutdown,
        ];
        assert_eq!(task.calls(), expected);
        let kinds: Vec<String> = ports
            .sent
            .iter()
            .map(|s| match s {
                Sent::Status(st) => format!("{:?}", st.phase().unwrap()),
                Sent::Sensor(x) => format!("sensor {}", x.tick),
                Sent::Tick(st, tm) => format!("tick {} {}", st.tick, tm.tick),
            })
            .collect();
        let expected = ["Running", "sensor 0", "tick 0 0", "sensor 1", "tick 1 1", "sensor 2", "tick 2 2", "Finished"];
        assert_eq!(kinds, expected);
        let fin = ports.finished().unwrap();
        assert_eq!((fin.ticks, fin.deadline_misses, fin.valve_voltage_v), (3, 0, 0.0));
        assert_eq!(EndReason::from_wire(fin.reason), Some(EndReason::Completed));
        // lockstep: no pre-roll, and the trajectory woken only at half its lead
        assert_eq!(ports.preroll_slots, 0);
        assert_eq!(ports.woken.iter().filter(|w| w.trajectory).count(), 1);
    }

    #[test]
    fn a_command_from_the_future_is_invalid_input_and_ends_the_run() {
        let (s, mut clock, mut task) = (settings(Mode::Lockstep, 10), FakeClock::at(0), Recorder::default());
        let mut ports = MemoryPorts::new(
            |x: &SensorSample| if x.tick == 1 { Reply::FromTheFuture(5) } else { Reply::at_once(0.5) },
        );
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!(task.completed(), vec![cmd(0, 0.5), Arrival::Invalid(FaultDetail::CommandFromTheFuture)]);
        assert_eq!((out.reason, out.ticks), (EndReason::InvalidInput, 2));
        assert_eq!(ports.end_reason(), Some(EndReason::InvalidInput));
        assert_eq!(ports.states()[1].fault_detail, FaultDetail::CommandFromTheFuture as u32);
    }

    #[test]
    fn in_real_time_a_command_after_t_k_plus_tau_is_a_miss_judged_at_the_deadline() {
        let (s, mut clock, mut task) = (settings(Mode::Realtime, 4), FakeClock::at(0), Recorder::default());
        let mut ports = MemoryPorts::new(|x: &SensorSample| Reply::Command {
            u_v: 1.0,
            after_ns: if x.tick == 2 { TAU_NS + 1 } else { TAU_NS - 1 },
        });
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!(
            task.completed(),
            vec![cmd(0, 1.0), cmd(1, 1.0), Arrival::Missed { plant_late: false }, cmd(3, 1.0)]
        );
        assert_eq!((out.reason, out.ticks, out.misses), (EndReason::Completed, 4, 1));
        // paced on the real schedule: t_k = t0 + k·T, sample k sent at t_k, the command
        // taken τ_io − 1 ns later, the late one given up at t_k + τ_io exactly
        let t0 = s.timing.start_delay_ms as u64 * 1_000_000;
        for (k, tm) in ports.telemetry().iter().enumerate() {
            let t_k = t0 + k as u64 * T_NS;
            assert_eq!((tm.deadline_mono_ns, tm.wake_mono_ns), (t_k, t_k), "tick {k}");
            if k == 2 {
                assert_eq!((tm.peer_mono_ns, tm.done_mono_ns), (0, t_k + TAU_NS));
            } else {
                assert_eq!(tm.peer_mono_ns, t_k + TAU_NS - 1, "tick {k}");
            }
        }
        // the pre-roll filled the start delay with empty slots, each with a rehearsal
        let slots = (t0 / T_NS) - 1;
        assert_eq!(ports.preroll_slots, slots);
        assert_eq!(task.calls().iter().filter(|c| **c == Call::Rehearse).count() as u64, slots);
    }

    #[test]
    fn a_sample_sent_after_the_deadline_makes_the_miss_the_plants_own() {
        // the timer wakes the loop τ_io + 20 µs late: t_k + τ_io has passed before sample k
        let (s, mut task) = (settings(Mode::Realtime, 3), Recorder::default());
        let mut clock = FakeClock::at(0).with_lateness(TAU_NS + 20_000);
        let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::Command { u_v: 1.0, after_ns: 5_000 });
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!(task.completed(), vec![Arrival::Missed { plant_late: true }; 3]);
        assert_eq!((out.reason, out.misses), (EndReason::Completed, 3));
        assert!(ports.states().iter().all(|st| st.status & plant_status::PLANT_LATE != 0));
    }

    #[test]
    fn the_miss_limit_with_every_peer_alive_is_an_overrun_naming_the_late_stage_else_a_dead_peer() {
        let late = |_: &SensorSample| Reply::Command { u_v: 1.0, after_ns: TAU_NS + 1 };
        for (peers, wake_late_ns, reason, detail) in [
            (Liveness::Alive, 0, EndReason::Overrun, FaultDetail::ControllerLate),
            // the plant's own wake-up used more than half of τ_io, and no answer came either
            (Liveness::Alive, TAU_NS / 2 + 1_000, EndReason::Overrun, FaultDetail::HostStalled),
            (Liveness::Gone, 0, EndReason::DeadPeer, FaultDetail::DeadPeer),
            (Liveness::Stopped, 0, EndReason::DeadPeer, FaultDetail::DeadPeer),
            (Liveness::Unknown, 0, EndReason::DeadPeer, FaultDetail::DeadPeer),
        ] {
            let s = settings(Mode::Realtime, 5);
            let mut task = Recorder { end_on_miss: true, ..Default::default() };
            let mut clock = FakeClock::at(0).with_lateness(wake_late_ns);
            let mut ports = MemoryPorts::new(late);
            ports.peers = peers;
            let out = run(&s, &mut ports, &mut clock, &mut task);
            assert_eq!((out.reason, out.ticks), (reason, 1), "{peers:?}");
            assert_eq!(ports.end_reason(), Some(reason), "{peers:?}");
            assert_eq!(ports.states()[0].fault_detail, detail as u32, "{peers:?}");
        }
        // the late answers of the streak show the controller quick once it had the sample
        // (it woke at once and computed 0.45 τ_io): the plant's 0.6 τ_io wake-up is the cause
        let s = settings(Mode::Realtime, 5);
        let mut task = Recorder { end_on_miss: true, misses_to_end: 3, ..Default::default() };
        let mut clock = FakeClock::at(0).with_lateness(TAU_NS * 6 / 10);
        let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::Command { u_v: 1.0, after_ns: TAU_NS * 45 / 100 });
        (ports.peers, ports.stamp_commands) = (Liveness::Alive, true);
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!((out.reason, out.ticks), (EndReason::Overrun, 3));
        assert_eq!(ports.states()[2].fault_detail, FaultDetail::PlantLate as u32);
        // lockstep: the watchdog's verdict stays a dead peer
        let s = settings(Mode::Lockstep, 5);
        let mut task = Recorder { end_on_miss: true, ..Default::default() };
        let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::Silent);
        ports.peers = Liveness::Gone;
        let out = run(&s, &mut ports, &mut FakeClock::at(0), &mut task);
        assert_eq!(out.reason, EndReason::DeadPeer);
    }

    #[test]
    fn in_lockstep_a_silent_controller_is_missed_after_the_watchdog() {
        let (s, mut clock) = (settings(Mode::Lockstep, 10), FakeClock::at(0));
        let mut task = Recorder { end_on_miss: true, ..Default::default() };
        let mut ports =
            MemoryPorts::new(|x: &SensorSample| if x.tick == 4 { Reply::Silent } else { Reply::at_once(0.0) });
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!(task.completed()[4], Arrival::Missed { plant_late: false });
        assert_eq!((out.reason, out.ticks), (EndReason::DeadPeer, 5));
        // the watchdog ran out (the wait returns just after it), and the host does not know
        // the controller: it is dead
        assert_eq!(ports.telemetry()[4].done_mono_ns, s.timing.watchdog_ms as u64 * 1_000_000 + 1);
        assert!(!ports.events.iter().any(|e| e.starts_with("Starved")), "{:?}", ports.events);
    }

    #[test]
    fn commands_are_sorted_against_the_tick_waited_for() {
        assert_eq!(taken(7, 7), Taken::ThisTick);
        assert_eq!(taken(6, 7), Taken::Late);
        assert_eq!(taken(0, 7), Taken::Late);
        assert_eq!(taken(8, 7), Taken::FromTheFuture);
    }

    #[test]
    fn a_late_command_arriving_during_the_next_tick_is_dropped_and_that_ticks_applied() {
        let (s, mut clock, mut task) = (settings(Mode::Realtime, 5), FakeClock::at(0), Recorder::default());
        let mut ports = MemoryPorts::new(|x: &SensorSample| Reply::Command {
            u_v: x.tick as f64,
            after_ns: if x.tick == 2 { TAU_NS + 50_000 } else { 1_000 },
        });
        run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!(
            task.completed(),
            vec![cmd(0, 0.0), cmd(1, 1.0), Arrival::Missed { plant_late: false }, cmd(3, 3.0), cmd(4, 4.0)]
        );
        assert_eq!(
            ports.events.iter().filter(|e| e.starts_with("dropped")).collect::<Vec<_>>(),
            ["dropped the late command 2"]
        );
    }

    #[test]
    fn in_lockstep_a_starved_controller_is_waited_for_and_its_command_applied() {
        let (s, mut clock, mut task) = (settings(Mode::Lockstep, 3), FakeClock::at(0), Recorder::default());
        let watchdog = s.timing.watchdog_ms as u64 * 1_000_000;
        let mut ports = MemoryPorts::new(move |x: &SensorSample| Reply::Command {
            u_v: 1.0,
            after_ns: if x.tick == 1 { 3 * watchdog + watchdog / 2 } else { 0 },
        });
        ports.peers = Liveness::Alive;
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!(out.reason, EndReason::Completed);
        assert_eq!(task.completed(), vec![cmd(0, 1.0), cmd(1, 1.0), cmd(2, 1.0)]);
        let starved: Vec<&String> = ports.events.iter().filter(|e| e.starts_with("Starved")).collect();
        assert_eq!(starved.len(), 3, "one warning per watchdog: {starved:?}");
        assert_eq!(ports.telemetry()[1].peer_mono_ns, 3 * watchdog + watchdog / 2);
    }

    #[test]
    fn in_lockstep_a_controller_that_runs_but_stays_silent_is_dead_after_twenty_watchdogs() {
        let (s, mut clock) = (settings(Mode::Lockstep, 3), FakeClock::at(0));
        let mut task = Recorder { end_on_miss: true, ..Default::default() };
        let mut ports =
            MemoryPorts::new(|x: &SensorSample| if x.tick == 1 { Reply::Silent } else { Reply::at_once(1.0) });
        ports.peers = Liveness::Alive;
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!((out.reason, out.ticks), (EndReason::DeadPeer, 2));
        assert_eq!(task.completed()[1], Arrival::Missed { plant_late: false });
        let watchdog = s.timing.watchdog_ms as u64 * 1_000_000;
        // waits of a watchdog (+1 ns) each: past 20 watchdogs at the 20th
        assert_eq!(ports.events.iter().filter(|e| e.starts_with("Starved")).count(), 19);
        assert_eq!(ports.telemetry()[1].done_mono_ns, 20 * (watchdog + 1));
    }

    #[test]
    fn a_given_up_subscriber_overrides_the_command() {
        for (who, detail) in
            [(ServiceId::Logger, FaultDetail::LoggerSilent), (ServiceId::Trajectory, FaultDetail::DeadPeer)]
        {
            let (s, mut clock, mut task) = (settings(Mode::Lockstep, 10), FakeClock::at(0), Recorder::default());
            let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::at_once(2.0));
            ports.give_up = Some((3, who, Liveness::Stopped));
            let out = run(&s, &mut ports, &mut clock, &mut task);
            let done = task.completed();
            assert_eq!(done.len(), 4, "{who:?}");
            assert_eq!(done[3], Arrival::PeerLost(detail), "{who:?}: whatever command 3 was");
            assert_eq!((out.reason, out.ticks), (EndReason::DeadPeer, 4));
            assert_eq!(out.logger_lost, who == ServiceId::Logger, "nobody waits for a lost logger to drain");
        }
    }

    #[test]
    fn a_logger_silent_for_stall_ms_is_lost_at_the_tick_the_limit_is_reached() {
        let (s, mut clock, mut task) = (settings(Mode::Realtime, 1000), FakeClock::at(0), Recorder::default());
        let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::at_once(0.0));
        ports.logger_speaks_until = Some(10);
        let out = run(&s, &mut ports, &mut clock, &mut task);
        // last heard at t_9; 200 ms = 400 periods later, at tick 409, it is lost
        assert_eq!((out.reason, out.ticks, out.logger_lost), (EndReason::DeadPeer, 410, true));
        assert_eq!(task.completed()[409], Arrival::PeerLost(FaultDetail::LoggerSilent));
        assert!(task.completed()[..409].iter().all(|a| matches!(a, Arrival::Command(_))));
    }

    #[test]
    fn a_tick_without_a_reading_sends_nothing_and_is_the_plants_miss() {
        let (s, mut clock) = (settings(Mode::Lockstep, 3), FakeClock::at(0));
        let mut task = Recorder { no_reading: vec![1], ..Default::default() };
        let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::at_once(1.0));
        run(&s, &mut ports, &mut clock, &mut task);
        use Call::*;
        #[rustfmt::skip]
        let expected = vec![
            Sample(0), FirstSegment, Complete(cmd(0, 1.0)),
            Sample(1), FirstSegment, Complete(Arrival::Missed { plant_late: true }),
            Sample(2), FirstSegment, Complete(cmd(2, 1.0)),
            Shutdown,
        ];
        assert_eq!(task.calls(), expected);
        let sensors: Vec<u64> =
            ports.sent.iter().filter_map(|s| if let Sent::Sensor(x) = s { Some(x.tick) } else { None }).collect();
        assert_eq!(sensors, [0, 2], "no sample for tick 1, and no wait for its command");
        assert_eq!(ports.states().len(), 3, "the tick is still completed and recorded");
    }

    #[test]
    fn a_stop_signal_ends_the_run_interrupted_and_the_tick_it_came_in_is_not_counted() {
        let (s, mut clock, mut task) = (settings(Mode::Lockstep, 10), FakeClock::at(0), Recorder::default());
        let mut ports =
            MemoryPorts::new(|x: &SensorSample| if x.tick == 2 { Reply::Stop } else { Reply::at_once(1.0) });
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!((out.reason, out.ticks), (EndReason::Interrupted, 2));
        assert_eq!(task.calls().last(), Some(&Call::Shutdown));
        assert_eq!(task.completed().len(), 2);
        let fin = ports.finished().unwrap();
        assert_eq!((fin.ticks, fin.phase()), (2, Some(RunPhase::Finished)));
        // a stop seen between ticks: the next one does not start
        let (mut clock, mut task) = (FakeClock::at(0), Recorder::default());
        let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::at_once(1.0));
        ports.stop_before = Some(3);
        let out = run(&s, &mut ports, &mut clock, &mut task);
        assert_eq!((out.reason, out.ticks), (EndReason::Interrupted, 3));
        assert!(!task.calls().contains(&Call::Sample(3)));
    }
}
