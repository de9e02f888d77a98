//! The loop of a service woken by others (controller, trajectory, logger), written once:
//! wait, take the run's announcements, warm the ports on RUNNING, hand the wake-up to the
//! task, and end on FINISHED, on a stop signal, on a start-up time-out (naming the peer) or
//! when the plant falls silent. [`WokenLoop`] is generic over its ports ([`WokenPorts`]:
//! the iceoryx2 listener and subscriptions of a run, [`run_woken`]; in-memory ones in the
//! tests) and its clock, so its rules are unit-tested without a process.
use std::time::Duration;

use hil_interfaces::*;
use hil_runtime::{Clock, MonotonicClock};

use crate::{
    lockstep_silence_is_death, process_liveness, silence_is_death, Error, Liveness, Mode, Node, PeerTable,
    PlantSilence, RunSettings, Spinner,
};

/// The run's lifecycle as the plant announced it on `hil/run_status`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunWatch {
    /// The RUNNING announcement, once seen.
    pub running: Option<RunStatus>,
    /// The FINISHED announcement, once seen.
    pub finished: Option<RunStatus>,
    /// The plant's process id, from its [`Ready`] (for the liveness probe of a silence).
    pub plant_pid: Option<u32>,
}

impl RunWatch {
    /// Takes one announcement of the plant's.
    pub fn take(&mut self, st: RunStatus) {
        match st.phase() {
            Some(RunPhase::Running) => self.running = Some(st),
            Some(RunPhase::Finished) => self.finished = Some(st),
            None => {}
        }
    }
}

/// What the loop of a woken service needs from the rest of the run.
pub trait WokenPorts {
    /// Blocks until a wake-up comes, at most `timeout`.
    fn wait(&mut self, timeout: Duration) -> Wakes;
    /// The wake-ups pending now, without blocking.
    fn poll(&mut self) -> Wakes;
    /// Takes the plant's new announcements into `run` (and every service's pid).
    fn update(&mut self, run: &mut RunWatch) -> Result<(), Error>;
    /// Before RUNNING: keeps this service's Ready reaching a plant that starts later.
    fn refresh_ready(&mut self) {}
    /// Whether SIGINT or SIGTERM asked the process to stop.
    fn stopping(&self) -> bool;
    /// The state of the plant's process, asked once its silence has reached the limit.
    fn plant_liveness(&self, run: &RunWatch) -> Liveness;
}

/// How a woken service waits for its next wake-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitPlan {
    /// Block on the listener.
    Block,
    /// Block until `open_ns`, then poll [`Woken::sample_waiting`] until `close_ns`, then
    /// take what the listener has: a bounded spin, never an unbounded one.
    SpinWindow {
        /// When polling starts (CLOCK_MONOTONIC).
        open_ns: u64,
        /// When it stops.
        close_ns: u64,
    },
    /// Poll [`Woken::sample_waiting`], yielding the CPU every [`SPIN_POLLS_PER_YIELD`]
    /// polls (and taking the listener's wake-ups then), until a sample is there or
    /// `until_ns`, then block on the listener (spinning lockstep). A sample found counts as
    /// a tick.
    Poll {
        /// When to give up and let the loop check its time-outs.
        until_ns: u64,
    },
}

/// What a wake-up hands to the task.
pub struct Cx<'a> {
    /// When the wait returned.
    pub now_ns: u64,
    /// Why the process was woken (empty: a time-out).
    pub wakes: Wakes,
    /// The run's phase.
    pub run: &'a RunWatch,
    /// A stop signal arrived.
    pub stopping: bool,
}

impl Cx<'_> {
    /// The run is over for a service that has nothing left to drain: FINISHED or a stop.
    pub fn over(&self) -> bool {
        self.run.finished.is_some() || self.stopping
    }
}

/// Whether the task wants more wake-ups.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep going.
    Continue,
    /// Done: leave the loop.
    Done,
}

/// How the loop of a woken service ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Ended {
    /// The task was done (normally: after the plant's FINISHED).
    Done,
    /// A stop signal ended it before the plant's FINISHED: it leaves the run, which goes on
    /// without it until a peer misses it.
    Stopped,
    /// The plant published no tick for `silence_ms` while the run was on: it is dead.
    PlantSilent {
        /// How long it was silent.
        silence_ms: u64,
    },
}

impl Ended {
    /// The service's exit for this end: 0 done, 5 stopped by a signal, 3 the plant dead.
    pub fn exit(self) -> crate::Exit {
        match self {
            Ended::Done => crate::Exit::Clean,
            Ended::Stopped => crate::Exit::Stopped,
            Ended::PlantSilent { .. } => crate::Exit::Fault,
        }
    }
}

/// A service woken by others: the harness owns its loop ([`run_woken`]).
pub trait Woken {
    /// Establishes every connection of the task's ports (called once, on RUNNING).
    fn warm(&self);
    /// One wake-up: drain the inputs, act, and say whether to go on.
    fn on_wake(&mut self, cx: &Cx) -> Result<Flow, Error>;
    /// How to wait for the next wake-up.
    fn wait_plan(&self, _run: &RunWatch) -> WaitPlan {
        WaitPlan::Block
    }
    /// For [`WaitPlan::SpinWindow`]: whether the awaited sample is there.
    fn sample_waiting(&self) -> bool {
        true
    }
    /// Longest block on the listener (the loop also checks stop signals and time-outs).
    fn poll_interval(&self) -> Duration {
        Duration::from_millis(100)
    }
}

/// The loop of a woken service (see the module): set-up ([`WokenLoop::new`]), then one turn
/// per wake-up ([`WokenLoop::turn`]) until the task is done or the run is over for it.
#[derive(Debug, Clone)]
pub struct WokenLoop {
    id: ServiceId,
    mode: Mode,
    domain: String,
    startup_timeout_ms: u32,
    started_ns: u64,
    silence_ns: u64,
    silence: PlantSilence,
    run: RunWatch,
    /// Spinning: the wake-ups that came with a sample are read after the sample is
    /// answered, off the loop's critical path (each read is a system call), and count for
    /// the next turn.
    deferred: Wakes,
}

impl WokenLoop {
    /// The loop of service `id` in domain `domain` of a run with `settings`, started at
    /// `now_ns`. Before RUNNING it gives up after `timing.startup_timeout_ms` naming the
    /// plant; once running, a plant that gives no sign of life (a tick or a pre-roll slot)
    /// for `timing.plant_silence_ms` in real time, `timing.watchdog_ms` + 0.5 s in lockstep,
    /// is dead (killed, or stopped); a wake-up of this service's own that came late by half
    /// that limit (a host stall) restarts the count instead ([`PlantSilence`]).
    pub fn new(id: ServiceId, settings: &RunSettings, domain: &str, now_ns: u64) -> Self {
        let t = &settings.timing;
        let silence_ns = match settings.mode {
            Mode::Realtime => t.plant_silence_ms as u64 * 1_000_000,
            // the plant itself waits up to the watchdog for a command: give it the time to
            // name a dead controller before the others take the silence for the plant's death
            Mode::Lockstep => (t.watchdog_ms as u64 + 500) * 1_000_000,
        };
        Self {
            id,
            mode: settings.mode,
            domain: domain.into(),
            startup_timeout_ms: t.startup_timeout_ms,
            started_ns: now_ns,
            silence_ns,
            silence: PlantSilence::new(silence_ns, now_ns),
            run: RunWatch::default(),
            deferred: Wakes::default(),
        }
    }

    /// The run as announced so far.
    pub fn run_watch(&self) -> &RunWatch {
        &self.run
    }

    /// Runs turns until the task is done or the plant is dead.
    pub fn run<P: WokenPorts, C: Clock, T: Woken>(
        &mut self,
        ports: &mut P,
        clock: &mut C,
        task: &mut T,
    ) -> Result<Ended, Error> {
        loop {
            if let Some(ended) = self.turn(ports, clock, task)? {
                return Ok(ended);
            }
        }
    }

    /// One turn: wait as the task's plan says, take the announcements, hand the wake-up to
    /// the task, then judge the time-outs. `Some` when the loop is over.
    pub fn turn<P: WokenPorts, C: Clock, T: Woken>(
        &mut self,
        ports: &mut P,
        clock: &mut C,
        task: &mut T,
    ) -> Result<Option<Ended>, Error> {
        // blocked no longer than the judge needs to tell its own stall from the plant's silence
        let poll = task.poll_interval().min(Duration::from_nanos(self.silence.poll_ns()));
        let (mut wakes, answered_from_spin) = self.wait(ports, clock, task, poll);
        wakes.merge(std::mem::take(&mut self.deferred));
        let now = clock.now_ns();
        let was_running = self.run.running.is_some();
        ports.update(&mut self.run)?;
        if !was_running && self.run.running.is_some() {
            task.warm();
            self.silence.restart(now);
        }
        let heard = wakes.contains(WakeReason::Tick) || wakes.contains(WakeReason::Preroll);
        let cx = Cx { now_ns: now, wakes, run: &self.run, stopping: ports.stopping() };
        if task.on_wake(&cx)? == Flow::Done {
            let stopped = cx.stopping && self.run.finished.is_none();
            return Ok(Some(if stopped { Ended::Stopped } else { Ended::Done }));
        }
        let stopping = cx.stopping;
        if answered_from_spin {
            self.deferred = ports.poll();
        }
        if self.run.running.is_none() && !stopping && now - self.started_ns > self.startup_timeout_ms as u64 * 1_000_000
        {
            return Err(Error::Startup {
                domain: self.domain.clone(),
                ms: self.startup_timeout_ms,
                waiting_for: "the plant to announce RUNNING".into(),
            });
        }
        let on = self.run.running.is_some() && self.run.finished.is_none();
        let Some(silent_ns) = self.silence.judge(now, heard).filter(|_| on) else {
            return Ok(None);
        };
        // past the limit, ask the host: a plant whose process still runs is starved, not dead
        let l = ports.plant_liveness(&self.run);
        let dead = match self.mode {
            Mode::Realtime => silence_is_death(silent_ns, self.silence_ns, l),
            Mode::Lockstep => lockstep_silence_is_death(silent_ns, self.silence_ns, l),
        };
        if !dead {
            return Ok(None);
        }
        let silence_ms = silent_ns / 1_000_000;
        let why = match l {
            Liveness::Alive => "its process still runs: hung, or starved of CPU",
            Liveness::Gone => "its process is gone",
            Liveness::Stopped => "its process is stopped",
            Liveness::Unknown => "its process is not known",
        };
        tracing::error!("{}: no tick from the plant for {silence_ms} ms ({why}): the plant is dead", self.id.name());
        Ok(Some(Ended::PlantSilent { silence_ms }))
    }

    /// Waits for the next wake-up as the task's plan says; `true` with it when a sample was
    /// found by spinning (its wake-ups are read after the answer).
    fn wait<P: WokenPorts, C: Clock, T: Woken>(
        &self,
        ports: &mut P,
        clock: &mut C,
        task: &mut T,
        poll: Duration,
    ) -> (Wakes, bool) {
        let run = &self.run;
        match task.wait_plan(run) {
            WaitPlan::SpinWindow { open_ns, close_ns } if run.running.is_some() => {
                let mut w = Wakes::default();
                // Block until the window opens. A wake-up before it that brings nothing
                // (the notification of a sample the last window already took: the spin
                // sees a sample before its notification is posted) blocks again: spinning
                // from there would poll the whole period, at SCHED_FIFO a CPU held for
                // good, and RT throttling then stops the loop for tens of ms.
                loop {
                    let now = clock.now_ns();
                    if now >= open_ns || task.sample_waiting() {
                        break;
                    }
                    let got = ports.wait(Duration::from_nanos(open_ns - now).min(poll));
                    w.merge(got);
                    if got.without(WakeReason::Tick).any() || ports.stopping() || clock.now_ns() - now >= poll_ns(poll)
                    {
                        // the run's news, or the loop's own time-outs to judge: not the sample
                        return (w, false);
                    }
                }
                while !task.sample_waiting() && clock.now_ns() < close_ns {
                    clock.spin_pause();
                }
                // the window closed without the sample (a late plant): block until it comes
                w.merge(if task.sample_waiting() { ports.poll() } else { ports.wait(poll) });
                (w, false)
            }
            // a wake-up read after the last answer (the run's end, say) is handled first
            WaitPlan::Poll { .. } if self.deferred.without(WakeReason::Tick).any() => (Wakes::default(), false),
            WaitPlan::Poll { until_ns } if run.running.is_some() => {
                let mut spinner = Spinner::default();
                loop {
                    if task.sample_waiting() {
                        let mut w = Wakes::default();
                        w.insert(WakeReason::Tick);
                        return (w, true);
                    }
                    clock.spin_pause();
                    if !spinner.pause() {
                        continue;
                    }
                    let w = ports.poll();
                    if w.any() || ports.stopping() {
                        return (w, false);
                    }
                    if clock.now_ns() >= until_ns {
                        // one more look first: a peer that answered while it still saw the
                        // poll open sent no notification (`hil_interfaces::still_polling`)
                        if task.sample_waiting() {
                            let mut w = Wakes::default();
                            w.insert(WakeReason::Tick);
                            return (w, true);
                        }
                        // nothing within the spin: block as usual
                        return (ports.wait(poll), false);
                    }
                }
            }
            // before RUNNING: keep the Ready announcement reaching a plant that starts later
            _ if run.running.is_none() => {
                ports.refresh_ready();
                (ports.wait(Duration::from_millis(2)), false)
            }
            _ => (ports.wait(poll), false),
        }
    }
}

/// `poll` in ns (the longest block of one turn).
fn poll_ns(poll: Duration) -> u64 {
    poll.as_nanos().min(u64::MAX as u128) as u64
}

/// A woken service's iceoryx2 ports: its listener, and its subscriptions to the run status
/// and the Ready announcements.
struct IpcWoken<'a> {
    node: &'a Node,
    waker: &'a Waker,
    status: Inbox<RunStatus>,
    ready: Inbox<Ready>,
}

impl WokenPorts for IpcWoken<'_> {
    fn wait(&mut self, timeout: Duration) -> Wakes {
        self.waker.wait(timeout)
    }
    fn poll(&mut self) -> Wakes {
        self.waker.poll()
    }
    fn update(&mut self, run: &mut RunWatch) -> Result<(), Error> {
        take_ready(&self.ready, &self.node.peers, run)?;
        self.status.drain(|st| run.take(st))?;
        Ok(())
    }
    fn refresh_ready(&mut self) {
        self.node.refresh_ready()
    }
    fn stopping(&self) -> bool {
        self.node.stopping()
    }
    fn plant_liveness(&self, run: &RunWatch) -> Liveness {
        run.plant_pid.map_or(Liveness::Unknown, process_liveness)
    }
}

/// Takes new Ready announcements: every service's pid into `table`, the plant's into `run`.
fn take_ready(ready: &Inbox<Ready>, table: &PeerTable, run: &mut RunWatch) -> Result<(), Error> {
    ready.drain(|r| {
        if let Some(s) = ServiceId::from_wire(r.service) {
            table.set(s, r.pid);
        }
        if r.service == ServiceId::Plant as u32 {
            run.plant_pid = Some(r.pid);
        }
    })?;
    Ok(())
}

/// The loop of a woken service in its process. Call it once the task's ports exist: it
/// subscribes to the run status (with history: a late joiner sees the current phase),
/// announces [`Ready`], and runs [`WokenLoop`] until the task is done.
pub fn run_woken<T: Woken>(node: &mut Node, waker: &Waker, task: &mut T) -> Result<Ended, Error> {
    let status = node.domain.subscriber(&topic::RUN_STATUS, 4)?;
    let ready = node.domain.subscriber(&topic::READY, 4)?;
    node.ready()?;
    let mut clock = MonotonicClock;
    let mut woken = WokenLoop::new(node.id, &node.settings, node.domain.name(), clock.now_ns());
    let mut ports = IpcWoken { node, waker, status, ready };
    woken.run(&mut ports, &mut clock, task)
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;
    use std::rc::Rc;

    use super::*;

    const MS: u64 = 1_000_000;

    /// A fake clock the ports share: a wait lets its whole time-out pass.
    #[derive(Clone, Default)]
    struct Shared(Rc<Cell<u64>>);

    impl Clock for Shared {
        fn now_ns(&mut self) -> u64 {
            self.0.get()
        }
        fn sleep_until_ns(&mut self, d: u64) {
            self.0.set(self.0.get().max(d));
        }
        fn spin_pause(&mut self) {
            self.0.set(self.0.get() + 100);
        }
    }

    /// In-memory ports: the plant announces RUNNING at `running_at`, ticks every 0.5 ms
    /// until `ticks_until`, announces FINISHED at `finished_at`; its process is `plant`.
    struct Script {
        clock: Shared,
        running_at: Option<u64>,
        ticks_until: u64,
        finished_at: Option<u64>,
        plant: Liveness,
        polled: u32,
    }

    impl Script {
        fn ticking(clock: &Shared, until_ns: u64) -> Self {
            Script {
                clock: clock.clone(),
                running_at: Some(0),
                ticks_until: until_ns,
                finished_at: None,
                plant: Liveness::Gone,
                polled: 0,
            }
        }
    }

    impl WokenPorts for Script {
        fn wait(&mut self, timeout: Duration) -> Wakes {
            let now = self.clock.0.get();
            let mut w = Wakes::default();
            if now < self.ticks_until {
                // the next tick comes within the period
                self.clock.0.set(now + (500_000u64).min(timeout.as_nanos() as u64));
                w.insert(WakeReason::Tick);
            } else {
                self.clock.0.set(now + timeout.as_nanos() as u64);
            }
            w
        }
        fn poll(&mut self) -> Wakes {
            self.polled += 1;
            Wakes::default()
        }
        fn update(&mut self, run: &mut RunWatch) -> Result<(), Error> {
            let now = self.clock.0.get();
            let status = |phase: RunPhase| RunStatus { phase: phase as u32, ..Default::default() };
            if self.running_at.is_some_and(|t| now >= t) && run.running.is_none() {
                run.take(status(RunPhase::Running));
                run.plant_pid = Some(1);
            }
            if self.finished_at.is_some_and(|t| now >= t) {
                run.take(status(RunPhase::Finished));
            }
            Ok(())
        }
        fn stopping(&self) -> bool {
            false
        }
        fn plant_liveness(&self, _: &RunWatch) -> Liveness {
            self.plant
        }
    }

    /// A task that counts its wake-ups and leaves on FINISHED.
    #[derive(Default)]
    struct Counter {
        warmed: Cell<u32>,
        ticks: u32,
    }

    impl Woken for Counter {
        fn warm(&self) {
            self.warmed.set(self.warmed.get() + 1);
        }
        fn on_wake(&mut self, cx: &Cx) -> Result<Flow, Error> {
            self.ticks += cx.wakes.contains(WakeReason::Tick) as u32;
            Ok(if cx.run.finished.is_some() { Flow::Done } else { Flow::Continue })
        }
    }

    fn settings(mode: Mode) -> RunSettings {
        let mut s = RunSettings { mode, ..Default::default() };
        s.timing.plant_silence_ms = 50;
        s.timing.watchdog_ms = 2000;
        s.timing.startup_timeout_ms = 1000;
        s
    }

    fn run(s: &RunSettings, ports: &mut Script, task: &mut Counter) -> Result<Ended, Error> {
        let mut clock = ports.clock.clone();
        WokenLoop::new(ServiceId::Controller, s, "test", clock.now_ns()).run(ports, &mut clock, task)
    }

    #[test]
    fn finished_is_handed_to_the_task_and_ends_the_loop() {
        let clock = Shared::default();
        let mut ports = Script { finished_at: Some(20 * MS), ..Script::ticking(&clock, 20 * MS) };
        let mut task = Counter::default();
        assert_eq!(run(&settings(Mode::Realtime), &mut ports, &mut task).unwrap(), Ended::Done);
        assert_eq!(task.ticks, 40, "one wake-up per tick of the 20 ms");
        assert_eq!(task.warmed.get(), 1, "the ports are warmed once, on RUNNING");
        assert_eq!(clock.0.get(), 20 * MS);
    }

    #[test]
    fn a_plant_whose_process_is_gone_is_dead_one_silence_limit_after_its_last_tick() {
        let clock = Shared::default();
        let mut ports = Script::ticking(&clock, 10 * MS);
        let ended = run(&settings(Mode::Realtime), &mut ports, &mut Counter::default()).unwrap();
        // last tick at 10 ms; blocked a quarter limit (12.5 ms) at a time, the loop judges
        // at 22.5, 35, 47.5, 60 (silent 50 ms: not past the limit) and 72.5 ms
        assert_eq!(ended, Ended::PlantSilent { silence_ms: 62 });
        assert_eq!(clock.0.get(), 72_500_000);
    }

    #[test]
    fn a_plant_that_still_runs_is_starved_and_waited_for_twenty_limits() {
        for (mode, limit_ms) in [(Mode::Realtime, 50), (Mode::Lockstep, 2500)] {
            let clock = Shared::default();
            let mut ports = Script { plant: Liveness::Alive, ..Script::ticking(&clock, 10 * MS) };
            let ended = run(&settings(mode), &mut ports, &mut Counter::default()).unwrap();
            let Ended::PlantSilent { silence_ms } = ended else { panic!("{ended:?}") };
            let twenty = 20 * limit_ms;
            assert!((twenty..=twenty + limit_ms / 4 + 1).contains(&silence_ms), "{mode:?}: {silence_ms} ms");
        }
    }

    #[test]
    fn a_stall_of_the_judge_itself_is_no_evidence() {
        // the service is woken once after 40 ms (a host stall longer than half the limit):
        // that wake-up restarts the count instead of judging
        let clock = Shared::default();
        let mut ports = Script::ticking(&clock, 0);
        let s = settings(Mode::Realtime);
        let mut woken = WokenLoop::new(ServiceId::Logger, &s, "test", 0);
        let mut task = Counter::default();
        let mut c = clock.clone();
        assert_eq!(woken.turn(&mut ports, &mut c, &mut task).unwrap(), None);
        clock.0.set(clock.0.get() + 40 * MS);
        assert_eq!(woken.turn(&mut ports, &mut c, &mut task).unwrap(), None, "restarted, not judged");
        let ended = woken.run(&mut ports, &mut c, &mut task).unwrap();
        assert!(matches!(ended, Ended::PlantSilent { silence_ms } if silence_ms > 50));
        assert!(clock.0.get() > 40 * MS + 50 * MS);
    }

    #[test]
    fn before_running_the_start_up_time_out_names_the_plant() {
        let clock = Shared::default();
        let mut ports = Script { running_at: None, ..Script::ticking(&clock, 0) };
        let err = run(&settings(Mode::Realtime), &mut ports, &mut Counter::default()).unwrap_err();
        let Error::Startup { ms, waiting_for, .. } = &err else { panic!("{err}") };
        assert_eq!((*ms, waiting_for.as_str()), (1000, "the plant to announce RUNNING"));
        assert!(clock.0.get() > 1000 * MS && clock.0.get() <= 1003 * MS, "{} ns", clock.0.get());
    }

    /// A task that waits by `plan` and whose sample is there when `waiting`, or from the
    /// time `arrives` names on its clock (sent with no notification: its sender saw the
    /// poll still open, `hil_interfaces::still_polling`).
    struct Spinner {
        plan: WaitPlan,
        waiting: bool,
        ticks: u32,
        arrives: Option<(Shared, u64)>,
    }

    impl Woken for Spinner {
        fn warm(&self) {}
        fn on_wake(&mut self, cx: &Cx) -> Result<Flow, Error> {
            self.ticks += cx.wakes.contains(WakeReason::Tick) as u32;
            Ok(Flow::Continue)
        }
        fn wait_plan(&self, _: &RunWatch) -> WaitPlan {
            self.plan
        }
        fn sample_waiting(&self) -> bool {
            self.waiting || self.arrives.as_ref().is_some_and(|(clock, at)| clock.0.get() >= *at)
        }
    }

    #[test]
    fn a_spin_window_blocks_until_it_opens_polls_until_it_closes_then_takes_the_listener() {
        let clock = Shared::default();
        let mut ports = Script::ticking(&clock, 0);
        let mut c = clock.clone();
        let s = settings(Mode::Realtime);
        let mut woken = WokenLoop::new(ServiceId::Controller, &s, "test", 0);
        let mut task = Spinner { plan: WaitPlan::Block, waiting: false, ticks: 0, arrives: None };
        // before RUNNING the plan is not used: a short wait, then RUNNING is seen
        woken.turn(&mut ports, &mut c, &mut task).unwrap();
        assert!(woken.run_watch().running.is_some());
        let t = clock.0.get();
        task.plan = WaitPlan::SpinWindow { open_ns: t + MS, close_ns: t + MS + 200_000 };
        let polled = ports.polled;
        assert_eq!(woken.turn(&mut ports, &mut c, &mut task).unwrap(), None);
        let poll = 50 * MS / 4;
        assert_eq!(clock.0.get(), t + MS + 200_000 + poll, "blocked to the opening, spun to the close, then blocked");
        assert_eq!(ports.polled, polled, "the listener is blocked on, not polled");
        // a sample there at the close: the listener is read once, nothing blocked on
        task.waiting = true;
        let (t, polled) = (clock.0.get(), ports.polled);
        task.plan = WaitPlan::SpinWindow { open_ns: t, close_ns: t + 200_000 };
        woken.turn(&mut ports, &mut c, &mut task).unwrap();
        assert_eq!((clock.0.get(), ports.polled), (t, polled + 1));
    }

    #[test]
    fn a_stale_notification_before_the_window_blocks_again_instead_of_spinning_the_period() {
        // the plant ticks every 0.5 ms, but each notification is of a sample already taken
        let clock = Shared::default();
        let mut ports = Script::ticking(&clock, 100 * MS);
        let mut c = clock.clone();
        let s = settings(Mode::Realtime);
        let mut woken = WokenLoop::new(ServiceId::Controller, &s, "test", 0);
        let mut task = Spinner { plan: WaitPlan::Block, waiting: false, ticks: 0, arrives: None };
        woken.turn(&mut ports, &mut c, &mut task).unwrap();
        let t = clock.0.get();
        // the window opens 1.2 ms on: two stale wake-ups come before it
        task.plan = WaitPlan::SpinWindow { open_ns: t + 1_200_000, close_ns: t + 1_300_000 };
        let spun = Rc::new(Cell::new(0u64));
        let mut counting = Counting { clock: clock.clone(), spun: spun.clone() };
        woken.turn(&mut ports, &mut counting, &mut task).unwrap();
        // 100 µs of window at 100 ns a pause; spinning from the first stale wake-up would be 1.1 ms
        assert!(spun.get() <= 1_001, "{} pauses", spun.get());
        assert!(clock.0.get() >= t + 1_300_000, "the window was spun to its close");
    }

    /// The shared clock, counting the pauses of a spin.
    struct Counting {
        clock: Shared,
        spun: Rc<Cell<u64>>,
    }

    impl Clock for Counting {
        fn now_ns(&mut self) -> u64 {
            self.clock.now_ns()
        }
        fn sleep_until_ns(&mut self, d: u64) {
            self.clock.sleep_until_ns(d)
        }
        fn spin_pause(&mut self) {
            self.spun.set(self.spun.get() + 1);
            self.clock.spin_pause()
        }
    }

    #[test]
    fn a_sample_found_by_polling_is_answered_first_and_its_wake_ups_read_after() {
        let clock = Shared::default();
        let mut ports = Script::ticking(&clock, 0);
        let mut c = clock.clone();
        let s = settings(Mode::Lockstep);
        let mut woken = WokenLoop::new(ServiceId::Controller, &s, "test", 0);
        let mut task = Spinner { plan: WaitPlan::Block, waiting: true, ticks: 0, arrives: None };
        woken.turn(&mut ports, &mut c, &mut task).unwrap();
        let (t, polled) = (clock.0.get(), ports.polled);
        task.plan = WaitPlan::Poll { until_ns: t + MS };
        woken.turn(&mut ports, &mut c, &mut task).unwrap();
        assert_eq!(task.ticks, 1, "the sample counts as a tick");
        assert_eq!(clock.0.get(), t, "found before the first pause");
        assert_eq!(ports.polled, polled + 1, "the listener is read after the answer");
        // nothing waiting: polled until `until_ns`, then the listener is blocked on
        task.waiting = false;
        let t = clock.0.get();
        task.plan = WaitPlan::Poll { until_ns: t + 100_000 };
        woken.turn(&mut ports, &mut c, &mut task).unwrap();
        assert!(clock.0.get() > t + 100_000, "spun to until_ns, then blocked");
    }

    #[test]
    fn a_sample_that_comes_as_the_poll_ends_is_looked_for_once_more_before_blocking() {
        let clock = Shared::default();
        let mut ports = Script::ticking(&clock, 0);
        let mut c = clock.clone();
        let s = settings(Mode::Lockstep);
        let mut woken = WokenLoop::new(ServiceId::Controller, &s, "test", 0);
        let mut task = Spinner { plan: WaitPlan::Block, waiting: false, ticks: 0, arrives: None };
        woken.turn(&mut ports, &mut c, &mut task).unwrap();
        // the poll looks at the clock every 64 pauses of 100 ns: it ends at the 64th, and the
        // sample lands between the look at the 63rd and that clock read
        let t = clock.0.get();
        task.plan = WaitPlan::Poll { until_ns: t + 6_400 };
        task.arrives = Some((clock.clone(), t + 6_350));
        woken.turn(&mut ports, &mut c, &mut task).unwrap();
        assert_eq!(task.ticks, 1, "taken, not left to a notification that never comes");
        assert_eq!(clock.0.get(), t + 6_400, "nothing blocked on");
    }
}
