//! The harness every service process runs in, so the service crates only say what they do
//! per tick or wake-up (copper-rs style: the runtime owns the loop, a task implements
//! [`ClockTask`] or [`Woken::on_wake`]). It knows the contract (`hil-interfaces`) and the
//! runtime, nothing of the services:
//!
//! * the loops, each written once, generic over its ports and a clock
//!   (`hil_runtime::Clock`): [`OwnerLoop`] (the clock owner's: pre-roll, tick, finish; its
//!   rules are unit-tested on [`MemoryPorts`]) and [`WokenLoop`] (the woken services'), run in
//!   a process by [`run_clock_owner`] and [`run_woken`] over the iceoryx2 ports, and in one
//!   thread by `hil-sim`;
//! * the clock owner's contract: [`ClockTask`], [`Arrival`], [`TickResult`], [`LoggerWatch`];
//! * the loop's own parameter blocks, [`Mode`], [`TimingParams`], [`RealtimeParams`], and
//!   what a process needs of a scenario, [`RunSettings`];
//! * [`NodeArgs`] and [`run_service`], the one shape of a service's `main` (exit statuses:
//!   `hil_runtime::ExitStatus` — 0 clean, 1 error, 2 refused input, 3 a fault, 4 disk full, 5 stopped by a signal before the run's end);
//! * [`Node`]: the process's membership in a run — its domain, settings, real-time request
//!   (one rule for all services, [`rt_request`]) and its end-of-loop report;
//! * the lifecycle: an explicit start-up barrier (every service announces [`Ready`] once
//!   its ports exist; the clock owner waits for the peers it needs, [`Barrier`]) instead of
//!   counting ports, and the run status ([`RunWatch`]: RUNNING / FINISHED).

mod args;
mod clock;
mod followers;
mod memory;
mod owner;
mod settings;
mod silence;
mod stall;
mod task;
mod woken;

pub use args::*;
pub use clock::*;
pub use followers::*;
/// The exit status of every service process (one table, `hil_runtime::ExitStatus`).
pub use hil_runtime::ExitStatus;
pub use memory::*;
pub use owner::*;
pub use settings::*;
pub use silence::*;
pub use stall::*;
pub use task::*;
pub use woken::*;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use hil_interfaces::*;
use hil_runtime::{apply_realtime, monotonic_ns, shutdown_flag, RtGranted, RtRequest};

/// Any error, boxed (the cause kept as the source).
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

impl Error {
    /// The service's own work `what` failed for `source`.
    pub fn service(what: impl Into<String>, source: impl Into<BoxError>) -> Self {
        Error::Service { what: what.into(), source: source.into() }
    }
}

/// What can end a service with an error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A port could not be opened or used.
    #[error(transparent)]
    Port(#[from] hil_interfaces::Error),
    /// A peer did not show up in time.
    #[error("domain '{domain}': still waiting after {ms} ms (timing.startup_timeout_ms) for {waiting_for}")]
    Startup {
        /// Domain.
        domain: String,
        /// The time-out.
        ms: u32,
        /// Who is missing.
        waiting_for: String,
    },
    /// The service's own work failed: what it was doing, and why.
    #[error("{what}")]
    Service {
        /// What failed (e.g. `cannot create runs/x`).
        what: String,
        /// Why.
        #[source]
        source: BoxError,
    },
    /// One of the service's threads panicked.
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    /// The record could not be written: the disk (or the quota) is full. Exit code
    /// `ExitStatus::DiskFull`, so the launcher names the cause.
    #[error("{what}: the disk is full")]
    DiskFull {
        /// What could not be written.
        what: String,
        /// The write's own error.
        #[source]
        source: BoxError,
    },
}

/// The real-time request of a service: SCHED_FIFO `realtime.priority` for the loop's two
/// processes (plant, controller), one less for the trajectory and two less for the logger
/// (the controller waits for the trajectory's setpoints; a logger thread at the trajectory's
/// priority, writing a chunk, held it off its CPU for 17 ms in a soak: SCHED_FIFO does not
/// preempt an equal priority, so that stall became 20 misses in a row); the CPU of
/// `realtime.cpu_<service>` (−1: none); `mlockall` for all but the logger, whose record
/// buffers grow with the run; in lockstep the trajectory and logger in the background class
/// (nice 19, not SCHED_IDLE: on a host whose cores other programs keep busy SCHED_IDLE gets
/// next to no CPU, and a starved logger holds a lockstep run up), see [`FollowerSchedule`].
pub fn rt_request(id: ServiceId, r: &RealtimeParams, mode: Mode) -> RtRequest {
    // in lockstep the trajectory and logger run when the loop's processes block, never
    // in their place
    let background = mode == Mode::Lockstep && matches!(id, ServiceId::Trajectory | ServiceId::Logger);
    let fifo = r.fifo_priority();
    let (priority, cpu, lock_memory) = match id {
        ServiceId::Plant => (fifo, r.cpu_plant, r.lock_memory),
        ServiceId::Controller => (fifo, r.cpu_controller, r.lock_memory),
        ServiceId::Trajectory => (fifo.saturating_sub(1), r.cpu_trajectory, r.lock_memory),
        ServiceId::Logger => (fifo.saturating_sub(2), r.cpu_logger, false),
    };
    RtRequest { priority, cpu: usize::try_from(cpu).ok(), lock_memory, background }
}

/// The back-pressure judge of service `me`'s lossless sends (see [`Node::join`]): asks the
/// host about every announced peer once a send has waited `limit`, warns once per
/// `limit` of a starved wait, and records a peer it gives up.
fn stall_judge(me: ServiceId, limit: Duration, stop: Arc<AtomicBool>, peers: Arc<PeerTable>) -> StallJudge {
    let limit_ns = limit.as_nanos() as u64;
    // the wait last warned about, in limits (a new wait starts from 0 again)
    let warned = Arc::new(AtomicU64::new(0));
    Arc::new(move |waited: Duration| {
        let waited_ns = waited.as_nanos() as u64;
        let stopping = stop.load(Ordering::SeqCst);
        if waited_ns < limit_ns || stopping {
            warned.store(0, Ordering::Relaxed);
            return stalled_send_verdict(waited_ns, limit_ns, stopping, []).0;
        }
        let lives = peers.others(me).map(|(id, pid)| (id, process_liveness(pid)));
        let (verdict, lost) = stalled_send_verdict(waited_ns, limit_ns, false, lives);
        match lost {
            Some((id, how)) => peers.mark_lost(id, how),
            None => {
                let limits = waited_ns / limit_ns.max(1);
                if warned.swap(limits, Ordering::Relaxed) != limits {
                    tracing::warn!(
                        "{}: a subscriber (the logger, most likely) has taken no sample for {} ms; every peer's \
                         process still runs, so it is starved of CPU (a busy host): waiting",
                        me.name(),
                        waited_ns / 1_000_000
                    );
                }
            }
        }
        verdict
    })
}

/// One process's membership in a run.
pub struct Node {
    /// Which service this is.
    pub id: ServiceId,
    /// The run's domain.
    pub domain: Domain,
    /// What the harness needs of the run's scenario.
    pub settings: RunSettings,
    stop: Arc<AtomicBool>,
    granted: RtGranted,
    ready: Option<Outbox<Ready>>,
    info: Option<Outbox<ServiceInfo>>,
    delivery: Option<Arc<DeliveryWatch>>,
    /// The pids the run's services announced ([`Ready`]), and a peer given up.
    pub peers: Arc<PeerTable>,
}

impl Node {
    /// Joins `domain` as service `id`. The data topics are lossless in lockstep; there a
    /// send that has waited `logger.stall_ms` for one full subscriber asks the host about
    /// the peers ([`stalled_send_verdict`]): a stopped or gone one is given up instead of
    /// blocking for ever ([`Node::delivery_given_up`]), a starved one is waited for (with a
    /// warning, and the wait counted: [`Node::delivery`]).
    pub fn join(id: ServiceId, domain: &str, settings: &RunSettings) -> Result<Self, Error> {
        let stop = shutdown_flag();
        let lockstep = settings.mode == Mode::Lockstep;
        let mut domain = Domain::open(domain, id.name(), lockstep)?;
        let peers = Arc::new(PeerTable::default());
        let delivery = lockstep.then(|| {
            let limit = Duration::from_millis(settings.logger_stall_ms as u64);
            domain.judge_stalled_sends(limit, stall_judge(id, limit, stop.clone(), peers.clone()))
        });
        Ok(Self {
            id,
            domain,
            settings: *settings,
            stop,
            granted: RtGranted::default(),
            ready: None,
            info: None,
            delivery,
            peers,
        })
    }

    /// Lockstep: whether a send of this process gave a subscriber up (see [`Node::join`]).
    pub fn delivery_given_up(&self) -> bool {
        self.delivery.as_ref().is_some_and(|w| w.given_up())
    }

    /// Lockstep: what this process's sends waited for full subscribers.
    pub fn delivery(&self) -> Option<&DeliveryWatch> {
        self.delivery.as_deref()
    }

    /// Whether SIGINT or SIGTERM asked the process to stop.
    #[inline]
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// Call once every port exists: applies the real-time settings, then announces
    /// [`Ready`] and wakes the plant. Peers that join later still see it (history).
    pub fn ready(&mut self) -> Result<(), Error> {
        if self.id != ServiceId::Logger {
            self.info = Some(self.domain.publisher(&topic::SERVICE_INFO)?);
        }
        let req = rt_request(self.id, &self.settings.realtime, self.settings.mode);
        self.granted = apply_realtime(self.id.name(), req);
        tracing::info!(
            "{}: domain {} mode {} granted {:?}",
            self.id.name(),
            self.domain.name(),
            self.settings.mode.as_str(),
            self.granted
        );
        let outbox =
            self.domain.publisher(&topic::READY)?.notifying(self.domain.notifier(ServiceId::Plant, WakeReason::Ready)?);
        outbox.send(Ready { service: self.id as u32, pid: std::process::id(), published_mono_ns: monotonic_ns() })?;
        self.ready = Some(outbox);
        Ok(())
    }

    /// Delivers the [`Ready`] announcement to subscribers that joined since: iceoryx2 hands
    /// a publisher's history to a new subscriber only when that publisher next updates its
    /// connections, so a service waiting for RUNNING calls this while it waits.
    pub fn refresh_ready(&self) {
        if let Some(r) = &self.ready {
            r.warm();
        }
    }

    /// What the OS granted of the real-time request.
    pub fn granted(&self) -> RtGranted {
        self.granted
    }

    /// Publishes this service's [`ServiceInfo`] for the logger (best effort): the
    /// measured loop ran `loop_ticks` ticks from `usage_start` (a
    /// `hil_runtime::usage_snapshot()` taken after its first tick) to now.
    pub fn report(&self, loop_ticks: u64, usage_start: (Option<u64>, Option<u64>)) {
        let info = service_info(
            self.id,
            self.granted.as_tuple(),
            usage_start,
            hil_runtime::usage_snapshot(),
            loop_ticks,
            self.delivery(),
        );
        if let Some(p) = &self.info {
            let _ = p.publish(info);
        }
    }

    /// `timing.startup_timeout_ms` in ns.
    pub fn startup_timeout_ns(&self) -> u64 {
        self.settings.timing.startup_timeout_ms as u64 * 1_000_000
    }
}

/// The start-up barrier seen from the clock owner: who has announced [`Ready`].
pub struct Barrier {
    inbox: Inbox<Ready>,
    seen: Vec<ServiceId>,
}

impl Barrier {
    /// Subscribes to the announcements (create it with the other ports, before waiting).
    pub fn new(domain: &Domain) -> Result<Self, Error> {
        Ok(Self { inbox: domain.subscriber(&topic::READY, 8)?, seen: Vec::new() })
    }

    /// Takes the announcements that arrived (their pids into `table`); returns the services
    /// of `peers` still missing.
    pub fn missing(&mut self, peers: &[ServiceId], table: &PeerTable) -> Result<Vec<ServiceId>, Error> {
        let seen = &mut self.seen;
        self.inbox.drain(|r| {
            if let Some(s) = ServiceId::from_wire(r.service) {
                table.set(s, r.pid);
                if !seen.contains(&s) {
                    seen.push(s);
                }
            }
        })?;
        Ok(peers.iter().copied().filter(|p| !self.seen.contains(p)).collect())
    }

    /// Waits until every one of `peers` is ready: `Ok(true)`, or `Ok(false)` when a stop
    /// signal came first; after `timing.startup_timeout_ms` an error names the missing.
    pub fn wait(&mut self, node: &Node, waker: &Waker, peers: &[ServiceId]) -> Result<bool, Error> {
        let until = monotonic_ns() + node.startup_timeout_ns();
        loop {
            let missing = self.missing(peers, &node.peers)?;
            if missing.is_empty() {
                return Ok(true);
            }
            if node.stopping() {
                return Ok(false);
            }
            if monotonic_ns() > until {
                let names: Vec<&str> = missing.iter().map(|s| s.name()).collect();
                return Err(Error::Startup {
                    domain: node.domain.name().into(),
                    ms: node.settings.timing.startup_timeout_ms,
                    waiting_for: names.join(", "),
                });
            }
            waker.wait(Duration::from_millis(20));
        }
    }
}

/// The state of process `pid` on this host, from `/proc/<pid>/stat` (iceoryx2 runs on one
/// host, so the plant's pid from its [`Ready`] is ours to look up).
pub fn process_liveness(pid: u32) -> Liveness {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // the state is the first field after the command name's closing parenthesis
        Ok(stat) => match stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().next()) {
            Some("Z" | "X" | "x") => Liveness::Gone,
            Some("T" | "t") => Liveness::Stopped,
            Some(_) => Liveness::Alive,
            None => Liveness::Unknown,
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Liveness::Gone,
        Err(_) => Liveness::Unknown,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_error_names_its_cause_once_in_its_chain() {
        let full = std::io::Error::other("No space left on device");
        let e = Error::DiskFull { what: "the record".into(), source: full.into() };
        assert_eq!(Chain(&e).to_string(), "the record: the disk is full: No space left on device");
        let e = Error::service("cannot create runs/x", std::io::Error::other("Permission denied"));
        assert_eq!(Chain(&e).to_string(), "cannot create runs/x: Permission denied");
    }
}
