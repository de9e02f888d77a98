//! The run's live summary, for dashboards: `hil/monitor`.
//!
//! The logger already receives every sample of a run; every 100 ms (at most `logger.flush_ms`) it publishes
//! one [`Monitor`] sample with the figures of the last second. The topic has safe overflow,
//! one history sample and is written only by the logger (never by a process of the loop),
//! so any number of readers — `hil run`'s progress line, `hil monitor`, `hil domains` — can
//! attach to a running domain without being waited for: a slow or stopped reader loses its
//! oldest sample, nobody blocks. Readers must not subscribe to the data topics, which are
//! lossless in lockstep (their publishers retry until every subscriber took the sample).
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use crate::ports::{Domain, Error, PubSubQos, TopicSpec};

/// Service name of the live summary.
pub const MONITOR_NAME: &str = "hil/monitor";

/// [`Monitor::phase`]: the logger is up, no tick recorded yet.
pub const PHASE_WAITING: u32 = 0;
/// [`Monitor::phase`]: ticks are being recorded.
pub const PHASE_RUNNING: u32 = 1;
/// [`Monitor::phase`]: the plant announced the end of the run (see `end_reason`).
pub const PHASE_FINISHED: u32 = 2;

/// One snapshot of a run, published by the logger every 100 ms (or `logger.flush_ms` if shorter).
/// Percentiles and rates are over the last completed second of wall time (the current
/// partial second before the first one completes); they are `NaN` when nothing was measured.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("hil::Monitor")]
pub struct Monitor {
    /// Counts up by one per published snapshot.
    pub sequence: u64,
    /// CLOCK_MONOTONIC time of publication.
    pub published_mono_ns: u64,
    /// Process id of the logger.
    pub logger_pid: u64,
    /// [`PHASE_WAITING`], [`PHASE_RUNNING`] or [`PHASE_FINISHED`].
    pub phase: u32,
    /// `EndReason` wire value once finished, else 0.
    pub end_reason: u32,
    /// 1 real time, 0 lockstep.
    pub realtime: u32,
    /// Zero.
    pub reserved: u32,
    /// Sample period T.
    pub period_ns: u64,
    /// Ticks the scenario asks for.
    pub ticks_planned: u64,
    /// Rows recorded so far (the newest recorded tick + 1); in the snapshot of a finished
    /// run, the plant's tick count (the record's last rows are written as the logger closes).
    pub ticks: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Longest run of consecutive misses so far.
    pub max_consecutive_misses: u64,
    /// Misses in the last second.
    pub recent_misses: u64,
    /// Samples lost in transport so far (sequence gaps, before the end-of-run accounting).
    pub samples_lost: u64,
    /// Recorded ticks per second of wall time over the last second.
    pub tick_rate_hz: f64,
    /// Tracking error z1 of the newest recorded tick (NaN if it has none).
    pub z1_m: f64,
    /// Largest |z1| over the last second.
    pub z1_abs_max_m: f64,
    /// Plant wake-up lateness over the last second (real time only): p50, p99, max in µs.
    pub lateness_us: [f64; 3],
    /// Loop latency sensor → command over the last second: p50, p99, max in µs.
    pub latency_us: [f64; 3],
}

impl Monitor {
    /// A snapshot with nothing measured yet.
    pub const fn empty() -> Self {
        Self {
            sequence: 0,
            published_mono_ns: 0,
            logger_pid: 0,
            phase: PHASE_WAITING,
            end_reason: 0,
            realtime: 0,
            reserved: 0,
            period_ns: 0,
            ticks_planned: 0,
            ticks: 0,
            deadline_misses: 0,
            max_consecutive_misses: 0,
            recent_misses: 0,
            samples_lost: 0,
            tick_rate_hz: f64::NAN,
            z1_m: f64::NAN,
            z1_abs_max_m: f64::NAN,
            lateness_us: [f64::NAN; 3],
            latency_us: [f64::NAN; 3],
        }
    }
}

/// Buffer of a reader of `hil/monitor` (and the service's largest).
pub const MONITOR_BUFFER: usize = 4;

/// QoS of `hil/monitor`: one publisher (the logger), up to 16 readers, safe overflow always,
/// one sample of history so a reader that attaches sees the newest snapshot at once.
pub const MONITOR_QOS: PubSubQos = PubSubQos {
    name: MONITOR_NAME,
    max_publishers: 1,
    max_subscribers: 16,
    subscriber_max_buffer_size: MONITOR_BUFFER,
    history_size: 1,
    safe_overflow_always: true,
};

/// The live summary topic.
pub const MONITOR: TopicSpec<Monitor> = TopicSpec::new(MONITOR_QOS);

/// The logger's publisher of `hil/monitor`: it never blocks, whatever the domain's data
/// rule (a full reader loses its oldest snapshot).
pub struct MonitorOutbox {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, Monitor, ()>,
}

impl MonitorOutbox {
    /// Creates the publisher.
    pub fn create(domain: &Domain) -> Result<Self, Error> {
        let publisher = domain
            .topic(&MONITOR)?
            .publisher_builder()
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| Error::port("publisher", MONITOR_NAME, e))?;
        Ok(Self { publisher })
    }

    /// Publishes one snapshot (a failure only costs this snapshot).
    pub fn publish(&self, m: Monitor) {
        let _ = self.publisher.send_copy(m);
    }
}

/// Names of the iceoryx2 nodes of a domain, with whether each one's process is alive
/// (`false`: it died without cleaning up). `None` when the domain cannot be read.
pub fn list_nodes(domain: &Domain) -> Option<Vec<(String, bool)>> {
    let mut out = Vec::new();
    Node::<ipc::Service>::list(domain.node().config(), |state| {
        match state {
            NodeState::Alive(v) => {
                out.push((v.details().as_ref().map_or(String::new(), |d| d.name().to_string()), true))
            }
            NodeState::Dead(v) => {
                out.push((v.details().as_ref().map_or(String::new(), |d| d.name().to_string()), false))
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .ok()?;
    Some(out)
}

/// The domains that have services on this host (alive or left behind by dead processes),
/// from the names of iceoryx2's service files: `hil_<domain>_<40 hex digits>.service`.
pub fn host_domains() -> Vec<String> {
    let root = crate::ports::host_config().global.root_path().to_string();
    let mut out: Vec<String> = std::fs::read_dir(std::path::Path::new(&root).join("services"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let rest = name.strip_prefix("hil_")?.strip_suffix(".service")?;
            let (domain, hash) = rest.rsplit_once('_')?;
            (hash.len() == 40 && hash.bytes().all(|b| b.is_ascii_hexdigit()) && crate::validate_domain(domain).is_ok())
                .then(|| domain.to_string())
        })
        .collect();
    out.sort();
    out.dedup();
    out
}

/// A reader of `hil/monitor`; `create = false` only opens a service that exists already
/// (so listing domains creates nothing in them).
pub fn monitor_reader(domain: &Domain, create: bool) -> Result<crate::Inbox<Monitor>, Error> {
    if !create {
        let name: ServiceName =
            MONITOR_NAME.try_into().map_err(|e| Error::open_service(MONITOR_NAME, domain.name(), e))?;
        let exists = ipc::Service::does_exist(&name, domain.node().config(), MessagingPattern::PublishSubscribe)
            .unwrap_or(false);
        if !exists {
            return Err(Error::Service {
                service: MONITOR_NAME,
                domain: domain.name().into(),
                detail: "no logger has published in this domain".into(),
            });
        }
    }
    domain.subscriber(&MONITOR, MONITOR_BUFFER)
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, size_of};

    #[test]
    fn the_monitor_layout_is_the_documented_one() {
        assert_eq!((size_of::<Monitor>(), align_of::<Monitor>()), (168, 8));
        assert_eq!(core::mem::offset_of!(Monitor, tick_rate_hz), 96);
        assert_eq!(core::mem::offset_of!(Monitor, latency_us), 144);
        const { assert!(MONITOR_QOS.safe_overflow_always, "a reader must never be waited for") };
    }
}
