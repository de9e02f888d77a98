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
//! and reads the clock. It allocates nothing per tick.
use hil_interfaces::{
    Command, EndReason, FaultDetail, PlantState, RunPhase, RunStatus, SensorSample, ServiceId, Telemetry,
};
use hil_runtime::{Clock, Pacer};

use crate::{Arrival, ClockTask, Error, FollowerSchedule, Followers, Liveness, LoggerWatch, Mode, RunSettings};

/// How the loop waits for command k.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandWait {
    /// Real time: until t_k + τ_io (CLOCK_MONOTONIC, ns); then it is a miss.
    Until {
        /// t_k + τ_io.
        due_ns: u64,
    },
    /// Lockstep: until it arrives. After `watchdog_ns` of silence the ports decide whether
    /// the peer is dead (a miss, hence a dead peer) or starved (wait on).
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

/// Everything the clock owner's loop exchanges with the rest of the run.
pub trait OwnerPorts {
    /// Sends sensor sample k (stamped) and wakes the controller. An error (a send that
    /// failed at run time) ends the run as a dead peer, through the safe state.
    fn send_sensor(&mut self, sample: SensorSample) -> Result<(), Error>;
    /// Waits for command k as `wait` says.
    fn await_command<C: Clock>(&mut self, k: u64, wait: CommandWait, clock: &mut C) -> Result<Awaited, Error>;
    /// Wakes the services off the critical path that are due ([`FollowerSchedule`]).
    fn wake_followers(&mut self, due: Followers);
    /// Lockstep: a subscriber that a stalled lossless send gave up, and why.
    fn given_up(&self) -> Option<(ServiceId, Liveness)> {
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
}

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
                FollowerSchedule::every_tick()
            },
            logger_watch: LoggerWatch::new(settings.logger_stall_ms),
            done: 0,
            logger_lost: false,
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
                // a send that fails at run time (a subscriber died inside a blocked lossless
                // send) must not skip the safe state: it ends the run like a dead peer
                if let Err(e) = ports.send_sensor(sample) {
                    tracing::error!("plant: {e} at tick {k}: ending the run");
                    return Ok(Step::End(EndReason::DeadPeer));
                }
                let c0 = clock.now_ns();
                task.first_segment();
                let compute = clock.now_ns() - c0;
                let due_ns = deadline + self.tau_ns;
                let wait = if self.lockstep {
                    CommandWait::Watchdog { watchdog_ns: self.watchdog_ns }
                } else {
                    CommandWait::Until { due_ns }
                };
                match ports.await_command(k, wait, clock)? {
                    Awaited::Command { command, received_ns } => (Arrival::Command(command), received_ns, compute),
                    Awaited::Missed => {
                        (Arrival::Missed { plant_late: !self.lockstep && published >= due_ns }, 0, compute)
                    }
                    Awaited::FromTheFuture(tick) => {
                        tracing::error!(
                            "plant: a command for tick {tick} arrived while waiting for tick {k}: not the contract"
                        );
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
        let r = task.complete(&arrival);
        compute += clock.now_ns() - c1;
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
            tracing::error!("plant: {e} at tick {k}: ending the run");
            return Ok(Step::End(r.end.unwrap_or(EndReason::DeadPeer)));
        }
        ports.ticked(k);
        if let Some(end) = r.end {
            let detail = FaultDetail::from_wire(r.state.fault_detail).unwrap_or(FaultDetail::None);
            tracing::error!(
                "plant: fault at tick {k}: {}; valve forced to 0 V ({})",
                detail.describe(),
                end.describe()
            );
            self.logger_lost = detail == FaultDetail::LoggerSilent;
            return Ok(Step::End(end));
        }
        Ok(Step::Next)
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
            tracing::error!(
                "plant: a subscriber of the data topics took no sample for {} ms (logger.stall_ms): the {} process {}",
                self.stall_ms,
                who.name(),
                match how {
                    Liveness::Stopped => "is stopped",
                    Liveness::Gone => "is gone",
                    Liveness::Alive => "still runs but took nothing for 20 times as long: hung",
                    Liveness::Unknown => "is not known to run",
                }
            );
            return Ok(if who == ServiceId::Logger {
                LoggerWatch::fault()
            } else {
                Arrival::PeerLost(FaultDetail::DeadPeer)
            });
        }
        if let Some(heard) = ports.logger_heard()? {
            if let Some(silent_ns) = self.logger_watch.judge(clock.now_ns(), heard) {
                tracing::error!(
                    "plant: the logger has published nothing for {} ms (logger.stall_ms = {}): stopped or stalled",
                    silent_ns / 1_000_000,
                    self.stall_ms
                );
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
            tracing::info!("plant: {r}");
        }
        ports.finishing(self.done);
        let misses = task.misses();
        ports.announce(&self.status(RunPhase::Finished, reason, self.done, misses, task.safe_voltage_v()))?;
        tracing::info!(
            "plant: {} after {} ticks, {misses} deadline misses; valve at 0 V",
            reason.describe(),
            self.done
        );
        Ok(Outcome { reason, ticks: self.done, misses, logger_lost: self.logger_lost })
    }
}
