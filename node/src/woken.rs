//! The loop of a service woken by others (controller, trajectory, logger): wait, drain the
//! run status, warm the ports on RUNNING, hand the wake-up to the task, and end on FINISHED,
//! on a stop signal, on a start-up time-out (naming the peer) or when the plant falls silent.
use std::time::Duration;

use hil_interfaces::*;
use hil_runtime::monotonic_ns;

use crate::{
    lockstep_silence_is_death, process_liveness, silence_is_death, Error, Liveness, Mode, Node, PlantSilence, RunWatch,
    Spinner,
};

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
    /// The plant published no tick for `silence_ms` while the run was on: it is dead.
    PlantSilent {
        /// How long it was silent.
        silence_ms: u64,
    },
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

/// The loop of a woken service. Call it once the task's ports exist: it subscribes to the
/// run status, announces [`Ready`], and runs until the task is done. Before RUNNING it
/// gives up after `timing.startup_timeout_ms` naming the plant; once running, a plant that
/// gives no sign of life (a tick or a pre-roll slot) for `timing.plant_silence_ms` in real
/// time, `timing.watchdog_ms` + 0.5 s in lockstep, is dead (killed, or stopped); a
/// wake-up of this service's own that came late by half that limit (a host stall) restarts
/// the count instead ([`PlantSilence`]).
pub fn run_woken<T: Woken>(node: &mut Node, waker: &Waker, task: &mut T) -> Result<Ended, Error> {
    let mut run = RunWatch::new(&node.domain)?;
    node.ready()?;
    let t = &node.settings.timing;
    let silence_ns = match node.settings.mode {
        Mode::Realtime => t.plant_silence_ms as u64 * 1_000_000,
        // the plant itself waits up to the watchdog for a command: give it the time to
        // name a dead controller before the others take the silence for the plant's death
        Mode::Lockstep => (t.watchdog_ms as u64 + 500) * 1_000_000,
    };
    let started = monotonic_ns();
    let mut silence = PlantSilence::new(silence_ns, started);
    // blocked no longer than the judge needs to tell its own stall from the plant's silence
    let poll = task.poll_interval().min(Duration::from_nanos(silence.poll_ns()));
    // spinning: the wake-ups that came with a sample are read after the sample is answered,
    // off the loop's critical path (each read is a system call), and count for the next turn
    let mut deferred = Wakes::default();
    loop {
        // a sample answered straight out of the spin: the wake-ups are read afterwards
        let mut answered_from_spin = false;
        let mut wakes = match task.wait_plan(&run) {
            WaitPlan::SpinWindow { open_ns, close_ns } if run.running.is_some() => {
                let now = monotonic_ns();
                let mut w =
                    if now < open_ns { waker.wait(Duration::from_nanos(open_ns - now)) } else { Wakes::default() };
                while !task.sample_waiting() && monotonic_ns() < close_ns {
                    std::hint::spin_loop();
                }
                let p = waker.poll();
                for r in WakeReason::ALL {
                    if p.contains(r) {
                        w.insert(r);
                    }
                }
                w
            }
            // a wake-up read after the last answer (the run's end, say) is handled first
            WaitPlan::Poll { .. } if deferred.without(WakeReason::Tick).any() => Wakes::default(),
            WaitPlan::Poll { until_ns } if run.running.is_some() => {
                let mut spinner = Spinner::default();
                loop {
                    if task.sample_waiting() {
                        answered_from_spin = true;
                        let mut w = Wakes::default();
                        w.insert(WakeReason::Tick);
                        break w;
                    }
                    if !spinner.pause() {
                        continue;
                    }
                    let w = waker.poll();
                    if w.any() || node.stopping() {
                        break w;
                    }
                    if monotonic_ns() >= until_ns {
                        // nothing within the spin: block as usual
                        break waker.wait(poll);
                    }
                }
            }
            // before RUNNING: keep the Ready announcement reaching a plant that starts later
            _ if run.running.is_none() => {
                node.refresh_ready();
                waker.wait(Duration::from_millis(2))
            }
            _ => waker.wait(poll),
        };
        wakes.merge(std::mem::take(&mut deferred));
        let now = monotonic_ns();
        if run.poll(&node.peers)? {
            task.warm();
            silence.restart(now);
        }
        let heard = wakes.contains(WakeReason::Tick) || wakes.contains(WakeReason::Preroll);
        let cx = Cx { now_ns: now, wakes, run: &run, stopping: node.stopping() };
        let flow = task.on_wake(&cx)?;
        if flow == Flow::Done {
            return Ok(Ended::Done);
        }
        if answered_from_spin {
            deferred = waker.poll();
        }
        if run.running.is_none() && !cx.stopping && now - started > node.startup_timeout_ns() {
            return Err(Error::Startup {
                domain: node.domain.name().into(),
                ms: t.startup_timeout_ms,
                waiting_for: "the plant to announce RUNNING".into(),
            });
        }
        let silent = silence.judge(now, heard).filter(|_| run.running.is_some() && run.finished.is_none());
        // past the limit, ask the host: a plant whose process still runs is starved, not dead
        let liveness = silent.map(|_| run.plant_pid.map_or(Liveness::Unknown, process_liveness));
        if let (Some(silent_ns), Some(l)) = (silent, liveness) {
            let dead = match node.settings.mode {
                Mode::Realtime => silence_is_death(silent_ns, silence_ns, l),
                Mode::Lockstep => lockstep_silence_is_death(silent_ns, silence_ns, l),
            };
            if dead {
                let silence_ms = silent_ns / 1_000_000;
                let why = match l {
                    Liveness::Alive => "its process still runs: hung, or starved of CPU",
                    Liveness::Gone => "its process is gone",
                    Liveness::Stopped => "its process is stopped",
                    Liveness::Unknown => "its process is not known",
                };
                tracing::error!(
                    "{}: no tick from the plant for {silence_ms} ms ({why}): the plant is dead",
                    node.id.name()
                );
                return Ok(Ended::PlantSilent { silence_ms });
            }
        }
    }
}
