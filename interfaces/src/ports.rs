//! Service names, QoS and the per-run domain, defined once for every process.
use core::fmt::Debug;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::wire::ServiceInfo;

/// Error type of the port helpers.
pub type Error = Box<dyn std::error::Error + Send + Sync>;

/// Event id: sensor sample k was published (plant → controller, trajectory, logger).
pub const EVENT_TICK: EventId = EventId::new(1);
/// Event id: a new [`RunStatus`] was published (plant → everyone).
pub const EVENT_RUN_STATUS: EventId = EventId::new(2);
/// Event id: new setpoints were published (trajectory → controller).
pub const EVENT_SETPOINT: EventId = EventId::new(3);
/// Event id: command k was published (controller → plant).
pub const EVENT_COMMAND: EventId = EventId::new(4);
/// Event id: a target request was published (any tool → trajectory).
pub const EVENT_TARGET: EventId = EventId::new(6);
/// Event id: a pre-roll slot before tick 0 (plant → controller, and its answer back).
/// Nothing is published; it keeps the wake-up path warm so tick 0 is as fast as any.
pub const EVENT_PREROLL: EventId = EventId::new(5);

/// Service names inside a run's domain.
///
/// Data travels on publish-subscribe services. Wake-ups travel on one event service per
/// *waiting* process (`hil/wake/<process>`), so every process blocks on exactly one
/// listener, whoever notifies it; the event id says why it was woken.
pub mod names {
    /// [`super::SensorSample`], plant → controller, logger.
    pub const SENSOR: &str = "hil/sensor";
    /// [`super::Setpoint`], trajectory → controller, logger.
    pub const SETPOINT: &str = "hil/setpoint";
    /// [`super::Command`], controller → plant, logger.
    pub const COMMAND: &str = "hil/command";
    /// [`super::PlantState`], plant → logger (simulation only).
    pub const PLANT_STATE: &str = "hil/plant_state";
    /// [`super::Telemetry`], every service → logger.
    pub const TELEMETRY: &str = "hil/telemetry";
    /// [`super::RunStatus`], plant → everyone, with history.
    pub const RUN_STATUS: &str = "hil/run_status";
    /// [`super::ServiceInfo`], plant, controller, trajectory → logger, at the end of a run.
    pub const SERVICE_INFO: &str = "hil/service_info";
    /// [`super::TargetRequest`], any tool → trajectory.
    pub const TARGET: &str = "hil/target";
    /// [`super::TargetAck`], trajectory → the requesting tool.
    pub const TARGET_ACK: &str = "hil/target_ack";
    /// Event service the plant waits on (notified with [`super::EVENT_COMMAND`]).
    pub const WAKE_PLANT: &str = "hil/wake/plant";
    /// Event service the controller waits on ([`super::EVENT_TICK`], [`super::EVENT_SETPOINT`],
    /// [`super::EVENT_RUN_STATUS`]).
    pub const WAKE_CONTROLLER: &str = "hil/wake/controller";
    /// Event service the trajectory waits on ([`super::EVENT_TICK`], [`super::EVENT_RUN_STATUS`]).
    pub const WAKE_TRAJECTORY: &str = "hil/wake/trajectory";
    /// Event service the logger waits on ([`super::EVENT_TICK`], [`super::EVENT_RUN_STATUS`]).
    pub const WAKE_LOGGER: &str = "hil/wake/logger";
}

/// Largest subscriber buffer of the logged topics: 8192 samples = 4.1 s at 2 kHz.
pub const LOG_BUFFER: usize = 8192;
/// Buffer of the controller's sensor and command subscribers of the plant.
pub const LOOP_BUFFER: usize = 8;
/// Buffer of the controller's setpoint subscriber (must exceed the setpoint lead).
pub const SETPOINT_BUFFER: usize = 32;
/// Largest allowed setpoint lead (ticks the trajectory may run ahead of the plant).
pub const MAX_SETPOINT_LEAD: u64 = 16;

/// QoS of one publish-subscribe service (see the table in `interfaces/README.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubQos {
    /// Service name within the domain.
    pub name: &'static str,
    /// Most publishers the service admits.
    pub max_publishers: usize,
    /// Most subscribers the service admits.
    pub max_subscribers: usize,
    /// Largest buffer a subscriber may ask for.
    pub subscriber_max_buffer_size: usize,
    /// Samples kept for late subscribers.
    pub history_size: usize,
    /// `true`: always overwrite the oldest sample when a subscriber is full (never block the
    /// publisher). For the data topics this is `!lossless`, see [`Domain::open`].
    pub safe_overflow_always: bool,
}

/// The QoS table of every publish-subscribe service.
pub const QOS: [PubSubQos; 9] = [
    PubSubQos {
        name: names::SENSOR,
        max_publishers: 1,
        max_subscribers: 4,
        subscriber_max_buffer_size: LOG_BUFFER,
        history_size: 0,
        safe_overflow_always: false,
    },
    PubSubQos {
        name: names::SETPOINT,
        max_publishers: 1,
        max_subscribers: 4,
        subscriber_max_buffer_size: LOG_BUFFER,
        history_size: 0,
        safe_overflow_always: false,
    },
    PubSubQos {
        name: names::COMMAND,
        max_publishers: 1,
        max_subscribers: 4,
        subscriber_max_buffer_size: LOG_BUFFER,
        history_size: 0,
        safe_overflow_always: false,
    },
    PubSubQos {
        name: names::PLANT_STATE,
        max_publishers: 1,
        max_subscribers: 4,
        subscriber_max_buffer_size: LOG_BUFFER,
        history_size: 0,
        safe_overflow_always: false,
    },
    PubSubQos {
        name: names::TELEMETRY,
        max_publishers: 4,
        max_subscribers: 4,
        subscriber_max_buffer_size: LOG_BUFFER,
        history_size: 0,
        safe_overflow_always: false,
    },
    PubSubQos {
        name: names::RUN_STATUS,
        max_publishers: 1,
        max_subscribers: 8,
        subscriber_max_buffer_size: 4,
        history_size: 4,
        safe_overflow_always: true,
    },
    PubSubQos {
        name: names::TARGET,
        max_publishers: 4,
        max_subscribers: 2,
        subscriber_max_buffer_size: 16,
        history_size: 0,
        safe_overflow_always: true,
    },
    PubSubQos {
        name: names::TARGET_ACK,
        max_publishers: 1,
        max_subscribers: 4,
        subscriber_max_buffer_size: 16,
        history_size: 0,
        safe_overflow_always: true,
    },
    PubSubQos {
        name: names::SERVICE_INFO,
        max_publishers: 4,
        max_subscribers: 4,
        subscriber_max_buffer_size: 16,
        history_size: 0,
        safe_overflow_always: true,
    },
];

/// Most listeners and notifiers of every event service.
pub const EVENT_MAX_LISTENERS: usize = 8;
/// Most notifiers of every event service.
pub const EVENT_MAX_NOTIFIERS: usize = 4;

/// Looks up the QoS row of a service name.
pub fn qos(name: &str) -> &'static PubSubQos {
    QOS.iter().find(|q| q.name == name).unwrap_or_else(|| panic!("no QoS row for service {name}"))
}

/// Checks a domain name: 1–64 characters of `[A-Za-z0-9_-]`.
pub fn validate_domain(domain: &str) -> Result<(), String> {
    let ok = !domain.is_empty()
        && domain.len() <= 64
        && domain.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(format!("domain '{domain}': expected 1 to 64 characters of A-Z, a-z, 0-9, '_' or '-'"))
    }
}

/// The iceoryx2 file prefix of a domain: every shared-memory object of the run is named
/// `hil_<domain>_…`, so runs in different domains never see each other.
pub fn domain_prefix(domain: &str) -> String {
    format!("hil_{domain}_")
}

/// A process's membership in one run's domain: its iceoryx2 node plus the QoS rules.
pub struct Domain {
    node: Node<ipc::Service>,
    lossless: bool,
    name: String,
}

/// Publish-subscribe port factory of payload `T`.
pub type Topic<T> = publish_subscribe::PortFactory<ipc::Service, T, ()>;
/// Event port factory.
pub type EventService = event::PortFactory<ipc::Service>;

impl Domain {
    /// Joins `domain` as node `node_name`.
    ///
    /// `lossless` selects the overflow rule of the data topics: in lockstep every process
    /// opens them without safe overflow and publishers retry until delivered, so a slow
    /// logger slows the run down instead of losing samples; in real time publishers never
    /// block and a full subscriber loses its oldest sample (the logger counts the gap).
    /// Every process of a domain must agree, otherwise opening fails with a QoS mismatch.
    pub fn open(domain: &str, node_name: &str, lossless: bool) -> Result<Self, Error> {
        validate_domain(domain)?;
        // iceoryx2 warns that no config file exists; the defaults are what we want.
        set_log_level_from_env_or(LogLevel::Error);
        let mut config = Config::global_config().clone();
        config.global.prefix = FileName::new(domain_prefix(domain).as_bytes())
            .map_err(|e| format!("domain '{domain}': invalid iceoryx2 prefix: {e:?}"))?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(node_name).map_err(|e| format!("node name {node_name}: {e:?}"))?)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| format!("cannot create iceoryx2 node in domain '{domain}': {e:?}"))?;
        Ok(Self { node, lossless, name: domain.to_string() })
    }

    /// The domain's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Whether the data topics are lossless (lockstep) or overwrite (real time).
    pub fn lossless(&self) -> bool {
        self.lossless
    }

    /// The iceoryx2 node (for wait sets and advanced use).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Opens (or creates) the publish-subscribe service `name` with its QoS row.
    pub fn topic<T: Debug + Copy + ZeroCopySend + 'static>(&self, name: &str) -> Result<Topic<T>, Error> {
        let q = qos(name);
        let safe_overflow = q.safe_overflow_always || !self.lossless;
        self.node
            .service_builder(&name.try_into().map_err(|e| format!("service name {name}: {e:?}"))?)
            .publish_subscribe::<T>()
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .subscriber_max_buffer_size(q.subscriber_max_buffer_size)
            .subscriber_max_borrowed_samples(2)
            .history_size(q.history_size)
            .enable_safe_overflow(safe_overflow)
            .open_or_create()
            .map_err(|e| {
                format!(
                    "cannot open service '{name}' in domain '{}': {e:?} (do all processes of the domain run in the same mode?)",
                    self.name
                )
                .into()
            })
    }

    /// A publisher on `topic`; in lossless domains it retries until delivered.
    pub fn publisher<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Publisher<ipc::Service, T, ()>, Error> {
        let strategy =
            if self.lossless { BackpressureStrategy::RetryUntilDelivered } else { BackpressureStrategy::DiscardData };
        topic
            .publisher_builder()
            .max_loaned_samples(2)
            .backpressure_strategy(strategy)
            .create()
            .map_err(|e| format!("cannot create publisher: {e:?}").into())
    }

    /// A subscriber on `topic` with the given buffer size (history is requested where the
    /// service keeps one).
    pub fn subscriber<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
        name: &str,
        buffer: usize,
    ) -> Result<Subscriber<ipc::Service, T, ()>, Error> {
        let q = qos(name);
        let mut b = topic.subscriber_builder().buffer_size(buffer.min(q.subscriber_max_buffer_size));
        if q.history_size > 0 {
            b = b.history_request(q.history_size);
        }
        b.create().map_err(|e| format!("cannot create subscriber on '{name}': {e:?}").into())
    }

    /// Opens (or creates) the event service `name`.
    pub fn event(&self, name: &str) -> Result<EventService, Error> {
        self.node
            .service_builder(&name.try_into().map_err(|e| format!("service name {name}: {e:?}"))?)
            .event()
            .max_listeners(EVENT_MAX_LISTENERS)
            .max_notifiers(EVENT_MAX_NOTIFIERS)
            .event_id_max_value(15)
            .open_or_create()
            .map_err(|e| format!("cannot open event service '{name}' in domain '{}': {e:?}", self.name).into())
    }
}

/// Establishes every connection of `ports` now. iceoryx2 connects ports lazily on their
/// first send or receive, which costs a few hundred µs; every service calls this when the
/// run is announced, so tick 0 is as fast as any other.
pub fn warm_up(ports: &[&dyn iceoryx2::port::update_connections::UpdateConnections]) {
    for p in ports {
        let _ = p.update_connections();
    }
}

/// The [`ServiceInfo`] of this process. `granted` is (SCHED_FIFO priority, CPU, mlockall)
/// as granted, `start`/`end` are (allocations so far, resident bytes) at the start and end of
/// the measured loop, `loop_ticks` its length.
pub fn service_info(
    service: u32,
    granted: (u32, Option<usize>, bool),
    start: (Option<u64>, Option<u64>),
    end: (Option<u64>, Option<u64>),
    loop_ticks: u64,
) -> ServiceInfo {
    let counted = start.0.is_some() && end.0.is_some();
    ServiceInfo {
        service,
        pid: std::process::id(),
        priority: granted.0,
        cpu: granted.1.map_or(-1, |c| c as i32),
        lock_memory: granted.2 as u32,
        allocations_counted: counted as u32,
        loop_ticks,
        loop_allocations: if counted { end.0.unwrap_or(0).saturating_sub(start.0.unwrap_or(0)) } else { 0 },
        resident_bytes_start: start.1.unwrap_or(0),
        resident_bytes_end: end.1.unwrap_or(0),
    }
}

/// Numbers of connected ports, used by the plant to wait for its peers before tick 0.
pub fn pubsub_counts<T: Debug + Copy + ZeroCopySend + 'static>(topic: &Topic<T>) -> (usize, usize) {
    let d = topic.dynamic_config();
    (d.number_of_publishers(), d.number_of_subscribers())
}

/// Number of listeners attached to an event service.
pub fn listener_count(event: &EventService) -> usize {
    event.dynamic_config().number_of_listeners()
}
