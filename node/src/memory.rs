//! In-memory ports for the clock owner's loop: the controller's side is a script (what it
//! does about each command), the logger's side a schedule of signs of life, and everything
//! the loop sends is logged in order. With `hil_runtime::FakeClock` they run the loop's
//! real code — [`crate::OwnerLoop`] — without a process, the same way every time: the loop's
//! rules are unit-tested on them (here and in `hil-plant`, with the plant's own cycle).
//!
//! The log grows with the run: these ports are for tests and short scripted runs, not for
//! the allocation-free in-process loop (`hil-sim` has its own ports).
use hil_interfaces::{Command, EndReason, PlantState, RunPhase, RunStatus, SensorSample, ServiceId, Telemetry};
use hil_runtime::Clock;

use crate::{taken, Awaited, CommandWait, Error, Followers, Liveness, LoopEvent, OwnerPorts, Taken};

/// What the controller's side does about command k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reply {
    /// Command k with this voltage, `after_ns` after the loop first waited for it. Later
    /// than the deadline (real time) it is a miss, and arrives during a later tick as a late
    /// command; later than the watchdog (lockstep), the loop asks about the peers
    /// ([`MemoryPorts::peers`]) and may wait on.
    Command {
        /// The valve voltage.
        u_v: f64,
        /// Its latency.
        after_ns: u64,
    },
    /// No command k.
    Silent,
    /// A command for this later tick instead (not the contract).
    FromTheFuture(u64),
    /// A stop signal comes while the loop waits.
    Stop,
}

impl Reply {
    /// Command k with `u_v`, at once.
    pub const fn at_once(u_v: f64) -> Self {
        Reply::Command { u_v, after_ns: 0 }
    }
}

/// What the loop sent, in order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sent {
    /// A run status (RUNNING, FINISHED).
    Status(RunStatus),
    /// Sensor sample k.
    Sensor(SensorSample),
    /// The state of a completed tick, then its telemetry.
    Tick(PlantState, Telemetry),
}

/// In-memory [`OwnerPorts`] (see the module). `R` decides the reply to each sample.
pub struct MemoryPorts<R: FnMut(&SensorSample) -> Reply> {
    reply: R,
    /// Everything sent, in order.
    pub sent: Vec<Sent>,
    /// The followers' wake-ups, one entry per tick.
    pub woken: Vec<Followers>,
    /// Pre-roll slots opened.
    pub preroll_slots: u64,
    /// From this tick on, a stalled lossless send has given this subscriber up (lockstep).
    pub give_up: Option<(u64, ServiceId, Liveness)>,
    /// Real time: the logger is watched, and gives a sign of life before every tick below
    /// this one (`None`: not watched).
    pub logger_speaks_until: Option<u64>,
    /// A stop signal is seen before this tick.
    pub stop_before: Option<u64>,
    /// What the host says of the peers once a lockstep watchdog ran out.
    pub peers: Liveness,
    /// What the loop had to say, in order (`Debug` of each [`LoopEvent`]).
    pub events: Vec<String>,
    /// Commands on their way: (arrival time, command).
    pending: Vec<(u64, Command)>,
    /// The latest late command dropped, until [`OwnerPorts::late_command`] takes it.
    late: Option<Command>,
    /// Commands carry the stamps of a controller woken at once that computed until it
    /// answered (`sensor_received_mono_ns`, `published_mono_ns`, `compute_ns`); else zeros.
    pub stamp_commands: bool,
    /// The tick the controller was last asked about.
    asked: Option<u64>,
    stopped: bool,
    tick: u64,
}

impl<R: FnMut(&SensorSample) -> Reply> MemoryPorts<R> {
    /// Ports whose controller answers each sample with `reply(sample)`.
    pub fn new(reply: R) -> Self {
        Self {
            reply,
            sent: Vec::new(),
            woken: Vec::new(),
            preroll_slots: 0,
            give_up: None,
            logger_speaks_until: None,
            stop_before: None,
            peers: Liveness::Unknown,
            events: Vec::new(),
            pending: Vec::new(),
            late: None,
            stamp_commands: false,
            asked: None,
            stopped: false,
            tick: 0,
        }
    }

    /// The states of the completed ticks, in order.
    pub fn states(&self) -> Vec<PlantState> {
        self.sent.iter().filter_map(|s| if let Sent::Tick(st, _) = s { Some(*st) } else { None }).collect()
    }

    /// The telemetry of the completed ticks, in order.
    pub fn telemetry(&self) -> Vec<Telemetry> {
        self.sent.iter().filter_map(|s| if let Sent::Tick(_, t) = s { Some(*t) } else { None }).collect()
    }

    /// The FINISHED announcement, if the run got there.
    pub fn finished(&self) -> Option<RunStatus> {
        self.sent.iter().rev().find_map(|s| match s {
            Sent::Status(st) if st.phase() == Some(RunPhase::Finished) => Some(*st),
            _ => None,
        })
    }

    /// The reason of the FINISHED announcement.
    pub fn end_reason(&self) -> Option<EndReason> {
        self.finished().and_then(|st| EndReason::from_wire(st.reason))
    }
}

impl<R: FnMut(&SensorSample) -> Reply> OwnerPorts for MemoryPorts<R> {
    fn send_sensor(&mut self, sample: SensorSample) -> Result<(), Error> {
        self.tick = sample.tick;
        self.sent.push(Sent::Sensor(sample));
        Ok(())
    }

    fn await_command<C: Clock>(&mut self, k: u64, wait: CommandWait, clock: &mut C) -> Result<Awaited, Error> {
        let now = clock.now_ns();
        if self.asked != Some(k) {
            self.asked = Some(k);
            if let Some(Sent::Sensor(sample)) = self.sent.last().copied() {
                let command = |tick, u_v| Command { tick, valve_voltage_v: u_v, ..Default::default() };
                match (self.reply)(&sample) {
                    Reply::Command { u_v, after_ns } => {
                        let mut c = command(k, u_v);
                        if self.stamp_commands {
                            (c.sensor_received_mono_ns, c.published_mono_ns) = (now, now + after_ns);
                            c.compute_ns = after_ns;
                        }
                        self.pending.push((now + after_ns, c))
                    }
                    Reply::FromTheFuture(tick) => self.pending.push((now, command(tick, 0.0))),
                    Reply::Silent => {}
                    Reply::Stop => {
                        self.stopped = true;
                        return Ok(Awaited::Interrupted);
                    }
                }
            }
        }
        // a real wait returns after its deadline, never at it
        let until = match wait {
            CommandWait::Until { due_ns } => due_ns,
            CommandWait::Watchdog { watchdog_ns } => now + watchdog_ns + 1,
        };
        // what arrives by then, in order of arrival, sorted as every port sorts it
        self.pending.sort_by_key(|(at, _)| *at);
        while let Some(&(at, command)) = self.pending.first().filter(|(at, _)| *at <= until) {
            self.pending.remove(0);
            clock.spin_until_ns(at);
            match taken(command.tick, k) {
                Taken::ThisTick => return Ok(Awaited::Command { command, received_ns: at.max(now) }),
                Taken::FromTheFuture => return Ok(Awaited::FromTheFuture(command.tick)),
                Taken::Late => {
                    self.late = Some(command);
                    self.events.push(format!("dropped the late command {}", command.tick))
                }
            }
        }
        clock.spin_until_ns(until);
        Ok(Awaited::Missed)
    }

    fn peer_liveness(&self) -> Liveness {
        self.peers
    }

    fn late_command(&mut self) -> Option<Command> {
        self.late.take()
    }

    fn event(&mut self, event: LoopEvent<'_>) {
        self.events.push(format!("{event:?}"));
    }

    fn wake_followers(&mut self, due: Followers) {
        self.woken.push(due);
    }

    fn given_up(&self) -> Option<(ServiceId, Liveness)> {
        self.give_up.filter(|(from, ..)| self.tick >= *from).map(|(_, who, how)| (who, how))
    }

    fn logger_heard(&mut self) -> Result<Option<bool>, Error> {
        Ok(self.logger_speaks_until.map(|until| self.tick < until))
    }

    fn send_tick<C: Clock>(
        &mut self,
        state: &PlantState,
        mut telemetry: Telemetry,
        clock: &mut C,
    ) -> Result<(), Error> {
        telemetry.done_mono_ns = clock.now_ns();
        self.sent.push(Sent::Tick(*state, telemetry));
        Ok(())
    }

    fn announce(&mut self, status: &RunStatus) -> Result<(), Error> {
        self.sent.push(Sent::Status(*status));
        Ok(())
    }

    fn stopping(&self) -> bool {
        self.stopped || self.stop_before.is_some_and(|k| self.next_tick() >= k)
    }

    fn preroll_wake(&mut self) {
        self.preroll_slots += 1;
    }
}

impl<R: FnMut(&SensorSample) -> Reply> MemoryPorts<R> {
    /// The tick the loop is about to start: one past the last completed.
    fn next_tick(&self) -> u64 {
        self.sent
            .iter()
            .rev()
            .find_map(|s| if let Sent::Tick(st, _) = s { Some(st.tick + 1) } else { None })
            .unwrap_or(0)
    }
}
