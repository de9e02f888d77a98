//! Services of a run, defined once for every process: each topic ties its name, payload type
//! and QoS together ([`TopicSpec`]), each waiting process has one wake-up event service
//! ([`ServiceId::wake_service`]) and the reason it was woken is an enum ([`WakeReason`]).
use core::fmt::Debug;
use core::marker::PhantomData;
use core::time::Duration;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use iceoryx2::port::{BackpressureAction, BackpressureInfo};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::wire::*;

/// What went wrong while joining a domain or using its ports.
///
/// The variants that come from iceoryx2 keep its error whole, as its own type
/// ([`Iceoryx2Error`], from [`Error::iceoryx2`]), and as their `source()`, so a caller can
/// match on it — `e.iceoryx2().and_then(|i| i.downcast_ref::<PublisherCreateError>())` —
/// and a chain shows it after the context: [`Chain`] (or anyhow's `{:#}`) prints
/// `cannot create a publisher on 'hil/sensor': ExceedsMaxSupportedPublishers`.
///
/// [`PublisherCreateError`]: iceoryx2::port::publisher::PublisherCreateError
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The domain name is not usable.
    #[error("domain '{0}': expected 1 to 64 characters of A-Z, a-z, 0-9, '_' or '-'")]
    DomainName(String),
    /// The iceoryx2 node could not be created.
    #[error("cannot join domain '{domain}'")]
    Node {
        /// Domain.
        domain: String,
        /// iceoryx2's error.
        #[source]
        cause: Iceoryx2Error,
    },
    /// A service could not be opened or created: iceoryx2 refused it.
    #[error("cannot open service '{service}' in domain '{domain}'{hint}")]
    OpenService {
        /// Service name.
        service: &'static str,
        /// Domain.
        domain: String,
        /// iceoryx2's error.
        #[source]
        cause: Iceoryx2Error,
        /// A hint at the likely cause (empty, or ` (…)`).
        hint: &'static str,
    },
    /// A service exists in the domain, made by a peer of another contract version (its
    /// [`CONTRACT_ATTRIBUTE`] differs, or is missing: a peer of the contract before version
    /// 2). Refused before iceoryx2 compares the settings that changed between versions.
    #[error(
        "domain '{domain}': service '{service}' was created by a peer of contract version {found}, this build \
         speaks contract version {CONTRACT_VERSION}: build both against the same contract version \
         (this build's: interfaces/README.md, service attribute {CONTRACT_ATTRIBUTE} = \"{CONTRACT_VERSION}\")"
    )]
    Contract {
        /// Service name.
        service: &'static str,
        /// Domain.
        domain: String,
        /// The peer's version as its attribute says (`1 (no hil.contract_version attribute)`
        /// for one without the attribute).
        found: String,
    },
    /// A service could not be opened, for a cause given as text (not an iceoryx2 error).
    #[error("cannot open service '{service}' in domain '{domain}': {detail}")]
    Service {
        /// Service name.
        service: &'static str,
        /// Domain.
        domain: String,
        /// The cause.
        detail: String,
    },
    /// A port (publisher, subscriber, listener, notifier) could not be created: iceoryx2
    /// refused it.
    #[error("cannot create a {port} on '{service}'")]
    CreatePort {
        /// Kind of port.
        port: &'static str,
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        #[source]
        cause: Iceoryx2Error,
    },
    /// A port could not be created, for a cause given as text. For an iceoryx2 error prefer
    /// [`Error::port`], which keeps it as its type.
    #[error("cannot create a {port} on '{service}': {detail}")]
    Port {
        /// Kind of port.
        port: &'static str,
        /// Service name.
        service: &'static str,
        /// The cause.
        detail: String,
    },
    /// Sending or receiving failed at run time.
    #[error("{op} on '{service}' failed")]
    Transfer {
        /// `send` or `receive`.
        op: &'static str,
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        #[source]
        cause: Iceoryx2Error,
    },
}

impl Error {
    /// [`Error::CreatePort`] for iceoryx2's error `e`.
    pub fn port(port: &'static str, service: &'static str, e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Error::CreatePort { port, service, cause: Iceoryx2Error::new(e) }
    }

    /// [`Error::OpenService`] (without a hint) for iceoryx2's error `e`.
    pub fn open_service(
        service: &'static str,
        domain: &str,
        e: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Error::OpenService { service, domain: domain.into(), cause: Iceoryx2Error::new(e), hint: "" }
    }

    /// iceoryx2's error behind this one, if it came from iceoryx2.
    pub fn iceoryx2(&self) -> Option<&Iceoryx2Error> {
        match self {
            Error::Node { cause, .. }
            | Error::OpenService { cause, .. }
            | Error::CreatePort { cause, .. }
            | Error::Transfer { cause, .. } => Some(cause),
            Error::DomainName(_) | Error::Contract { .. } | Error::Service { .. } | Error::Port { .. } => None,
        }
    }
}

/// An iceoryx2 error (any of its error types) behind an [`Error`], kept as its type. Shown
/// as iceoryx2's name of the case (`ExceedsMaxSupportedPublishers`);
/// [`Iceoryx2Error::downcast_ref`] gives the iceoryx2 type to match on.
#[derive(Debug)]
pub struct Iceoryx2Error(Box<dyn std::error::Error + Send + Sync>);

impl Iceoryx2Error {
    /// Keeps iceoryx2's error `e`.
    pub fn new(e: impl std::error::Error + Send + Sync + 'static) -> Self {
        Iceoryx2Error(Box::new(e))
    }

    /// The iceoryx2 error as its own type, e.g.
    /// `e.downcast_ref::<iceoryx2::port::publisher::PublisherCreateError>()`.
    pub fn downcast_ref<E: std::error::Error + 'static>(&self) -> Option<&E> {
        self.0.downcast_ref::<E>()
    }

    /// The iceoryx2 error.
    pub fn get_ref(&self) -> &(dyn std::error::Error + Send + Sync + 'static) {
        &*self.0
    }
}

impl core::fmt::Display for Iceoryx2Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        // iceoryx2's Debug is the case's name, as the messages have always shown it
        write!(f, "{:?}", self.0)
    }
}

impl std::error::Error for Iceoryx2Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.0.source()
    }
}

/// An error and its causes on one line, `context: cause: cause…` (what a service prints
/// for an error it ends with).
pub struct Chain<'a>(pub &'a (dyn std::error::Error + 'static));

impl core::fmt::Display for Chain<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}", self.0)?;
        let mut next = self.0.source();
        while let Some(e) = next {
            write!(f, ": {e}")?;
            next = e.source();
        }
        Ok(())
    }
}

/// Service names inside a run's domain.
///
/// Data travels on publish-subscribe services ([`topic`]). Wake-ups travel on one event
/// service per *waiting* process (`hil/wake/<process>`), so every process blocks on exactly
/// one listener, whoever notifies it; the [`WakeReason`] says why it was woken.
pub mod names {
    /// [`super::SensorSample`], plant → controller, trajectory, logger.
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
    /// [`super::Ready`], every service → the plant, once its ports exist (start-up barrier).
    pub const READY: &str = "hil/ready";
    /// Request-response [`super::TuneRequest`] → [`super::TuneAck`], any tool → controller.
    pub const TUNE_CONTROLLER: &str = "hil/tune/controller";
    /// Request-response [`super::TuneRequest`] → [`super::TuneAck`], any tool → trajectory.
    pub const TUNE_TRAJECTORY: &str = "hil/tune/trajectory";
    /// [`super::TuneAck`] of every accepted change, controller and trajectory → logger,
    /// monitor (with history: a monitor started late still sees the run's changes).
    pub const PARAMS: &str = "hil/params";
    /// Event service the plant waits on.
    pub const WAKE_PLANT: &str = "hil/wake/plant";
    /// Event service the controller waits on.
    pub const WAKE_CONTROLLER: &str = "hil/wake/controller";
    /// Event service the trajectory waits on.
    pub const WAKE_TRAJECTORY: &str = "hil/wake/trajectory";
    /// Event service the logger waits on.
    pub const WAKE_LOGGER: &str = "hil/wake/logger";
}

/// Why a process was woken: the event id of its notification. The values are wire values
/// (a process in another language notifies with them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum WakeReason {
    /// Sensor sample k was published (plant → controller; plant → trajectory and logger
    /// once command k is in or missed).
    Tick = 1,
    /// A new [`RunStatus`] was published (plant → everyone).
    RunStatus = 2,
    /// New setpoints were published (trajectory → controller).
    Setpoint = 3,
    /// Command k was published (controller → plant).
    Command = 4,
    /// A pre-roll slot before tick 0 (plant → everyone, and the controller's answer back).
    /// Nothing is published; it keeps the wake-up path warm so tick 0 is as fast as any.
    Preroll = 5,
    /// A change of the trajectory was asked for on `hil/tune/trajectory` (any tool →
    /// trajectory: `hil tune trajectory.*`, `hil target`), so it answers before its next batch.
    Target = 6,
    /// A service announced [`Ready`] (any service → plant).
    Ready = 7,
}

impl WakeReason {
    /// Every reason, in id order.
    pub const ALL: [WakeReason; 7] = [
        WakeReason::Tick,
        WakeReason::RunStatus,
        WakeReason::Setpoint,
        WakeReason::Command,
        WakeReason::Preroll,
        WakeReason::Target,
        WakeReason::Ready,
    ];

    /// The iceoryx2 event id.
    pub const fn id(self) -> EventId {
        EventId::new(self as usize)
    }

    /// The reason of an event id, `None` for an id this contract does not define.
    pub fn from_id(id: EventId) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.id() == id)
    }
}

/// The set of reasons a wait returned with (several notifications may be merged).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Wakes(u32);

impl Wakes {
    /// Adds a reason.
    pub fn insert(&mut self, r: WakeReason) {
        self.0 |= 1 << r as u32;
    }
    /// Whether `r` is in the set.
    pub fn contains(self, r: WakeReason) -> bool {
        self.0 & (1 << r as u32) != 0
    }
    /// Adds every reason of `other`.
    pub fn merge(&mut self, other: Wakes) {
        self.0 |= other.0;
    }
    /// The set without `r`.
    pub fn without(self, r: WakeReason) -> Wakes {
        Wakes(self.0 & !(1 << r as u32))
    }
    /// Whether anything woke the process (else the wait timed out).
    pub fn any(self) -> bool {
        self.0 != 0
    }
}

/// Largest subscriber buffer of the logged topics: 8192 samples = 4.1 s at 2 kHz.
pub const LOG_BUFFER: usize = 8192;
/// The logger's buffer on the per-tick topics the plant's tick waits on (sensor, command,
/// plant state, telemetry): smaller than its setpoint buffer by the longest lead, so when a
/// stopped logger's buffers fill in lockstep the plant's own send is the first held back —
/// and the plant, not a starved controller, names the logger after `logger.stall_ms`.
pub const LOG_TICK_BUFFER: usize = LOG_BUFFER - MAX_LOCKSTEP_LEAD as usize;
/// Buffer of the controller's sensor and command subscribers of the plant.
pub const LOOP_BUFFER: usize = 8;
/// Buffer of the controller's setpoint subscriber (must exceed every setpoint lead).
pub const SETPOINT_BUFFER: usize = 1024;
/// Largest allowed real-time setpoint lead (ticks the trajectory may run ahead of the plant).
pub const MAX_SETPOINT_LEAD: u64 = 16;
/// Largest allowed lockstep setpoint lead (`timing.lockstep_lead_ticks`).
pub const MAX_LOCKSTEP_LEAD: u64 = 512;
/// Lockstep: the clock owner wakes the logger every this many ticks (or every
/// [`LOCKSTEP_LOG_GAP_NS`], whichever comes first). With one sample per tick per topic and
/// publisher, plus the trajectory's lead, no logger buffer is ever more than half full
/// when it is woken: `LOCKSTEP_LOG_BATCH + MAX_LOCKSTEP_LEAD ≤ LOG_BUFFER / 2`.
pub const LOCKSTEP_LOG_BATCH: u64 = 1024;
/// Lockstep: longest time between two wake-ups of the logger (keeps the flush bound and the
/// logger's dead-plant watch independent of the lockstep speed).
pub const LOCKSTEP_LOG_GAP_NS: u64 = 20_000_000;
const _: () = assert!(LOCKSTEP_LOG_BATCH + MAX_LOCKSTEP_LEAD <= LOG_BUFFER as u64 / 2);
const _: () = assert!(MAX_LOCKSTEP_LEAD < SETPOINT_BUFFER as u64);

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

/// A publish-subscribe service: its name, QoS and payload type, declared once, so a port
/// can only be opened with the payload its service carries.
pub struct TopicSpec<T> {
    /// Name and QoS.
    pub qos: PubSubQos,
    payload: PhantomData<fn() -> T>,
}

impl<T> TopicSpec<T> {
    pub const fn new(qos: PubSubQos) -> Self {
        Self { qos, payload: PhantomData }
    }
    /// The service name.
    pub const fn name(&self) -> &'static str {
        self.qos.name
    }
}

const fn data(name: &'static str, max_publishers: usize) -> PubSubQos {
    PubSubQos {
        name,
        max_publishers,
        max_subscribers: 4,
        subscriber_max_buffer_size: LOG_BUFFER,
        history_size: 0,
        safe_overflow_always: false,
    }
}

const fn control(
    name: &'static str,
    max_publishers: usize,
    max_subscribers: usize,
    buffer: usize,
    history: usize,
) -> PubSubQos {
    PubSubQos {
        name,
        max_publishers,
        max_subscribers,
        subscriber_max_buffer_size: buffer,
        history_size: history,
        safe_overflow_always: true,
    }
}

/// Every publish-subscribe service of a run.
pub mod topic {
    use super::*;
    /// Sensor samples.
    pub const SENSOR: TopicSpec<SensorSample> = TopicSpec::new(data(names::SENSOR, 1));
    /// Setpoints.
    pub const SETPOINT: TopicSpec<Setpoint> = TopicSpec::new(data(names::SETPOINT, 1));
    /// Valve commands.
    pub const COMMAND: TopicSpec<Command> = TopicSpec::new(data(names::COMMAND, 1));
    /// The emulated plant's true state.
    pub const PLANT_STATE: TopicSpec<PlantState> = TopicSpec::new(data(names::PLANT_STATE, 1));
    /// Per-tick timing of every service.
    pub const TELEMETRY: TopicSpec<Telemetry> = TopicSpec::new(data(names::TELEMETRY, 4));
    /// Run lifecycle, with history for late joiners.
    pub const RUN_STATUS: TopicSpec<RunStatus> = TopicSpec::new(control(names::RUN_STATUS, 1, 8, 4, 4));
    /// Start-up barrier: one sample per service, kept as history.
    pub const READY: TopicSpec<Ready> = TopicSpec::new(control(names::READY, 4, 8, 4, 1));
    /// Accepted parameter changes, as applied (the record's `params.csv`, `/hil/params`).
    pub const PARAMS: TopicSpec<TuneAck> = TopicSpec::new(control(names::PARAMS, 2, 4, 16, PARAMS_HISTORY));
    /// End-of-loop reports.
    pub const SERVICE_INFO: TopicSpec<ServiceInfo> = TopicSpec::new(control(names::SERVICE_INFO, 4, 4, 16, 0));
}

/// Accepted changes `hil/params` keeps for a late subscriber (a monitor started mid-run).
pub const PARAMS_HISTORY: usize = 16;

/// A request-response service: its name, limits and payload types, declared once.
pub struct RpcSpec<Q, A> {
    /// Service name within the domain.
    pub name: &'static str,
    /// Most clients (tools asking at once).
    pub max_clients: usize,
    payload: PhantomData<fn() -> (Q, A)>,
}

impl<Q, A> RpcSpec<Q, A> {
    const fn new(name: &'static str, max_clients: usize) -> Self {
        Self { name, max_clients, payload: PhantomData }
    }
}

/// Every request-response service of a run: one server each, one answer per request.
pub mod rpc {
    use super::*;
    /// `hil tune` → the controller: the law's gains.
    pub const TUNE_CONTROLLER: RpcSpec<TuneRequest, TuneAck> = RpcSpec::new(names::TUNE_CONTROLLER, 4);
    /// `hil tune` → the trajectory: the running profile's parameters (a Ruckig profile's
    /// target and limits: `hil target`).
    pub const TUNE_TRAJECTORY: RpcSpec<TuneRequest, TuneAck> = RpcSpec::new(names::TUNE_TRAJECTORY, 4);
}

/// The QoS table of every publish-subscribe service (the table of `interfaces/README.md`).
pub const QOS: [PubSubQos; 9] = [
    topic::SENSOR.qos,
    topic::SETPOINT.qos,
    topic::COMMAND.qos,
    topic::PLANT_STATE.qos,
    topic::TELEMETRY.qos,
    topic::RUN_STATUS.qos,
    topic::READY.qos,
    topic::PARAMS.qos,
    topic::SERVICE_INFO.qos,
];

/// Most listeners and notifiers of every event service.
pub const EVENT_MAX_LISTENERS: usize = 8;
/// Most notifiers of every event service.
pub const EVENT_MAX_NOTIFIERS: usize = 8;

/// The version of this contract: the payloads, service names, QoS and event settings of this
/// crate and `interfaces/README.md`. Raised whenever a peer built against the previous one
/// could not take part in a run. Version 1 was the contract before it was versioned (its
/// event services admitted 4 notifiers, and its services carry no [`CONTRACT_ATTRIBUTE`]);
/// version 2 had no end reason `overrun` and no fault details 55–57; version 3 carried
/// parameter changes on publish-subscribe `hil/tune` and `hil/tune_ack`, where version 4 has
/// the request-response services [`rpc`] and the record topic `hil/params`; version 4 also
/// had publish-subscribe `hil/target` and `hil/target_ack` for Ruckig retargets, which
/// version 5 takes on [`rpc::TUNE_TRAJECTORY`] as `trajectory.target_m` (recorded like every
/// change).
pub const CONTRACT_VERSION: u32 = 5;

/// The iceoryx2 service attribute every service of a run is created with, its value
/// [`CONTRACT_VERSION`] in decimal. Every process opens every service requiring it, so a peer
/// of another version is refused by name ([`Error::Contract`]) at start-up, before
/// iceoryx2 compares the settings that differ between versions.
pub const CONTRACT_ATTRIBUTE: &str = "hil.contract_version";

/// The attribute requirement every service is opened (or created) with: [`CONTRACT_ATTRIBUTE`]
/// = [`CONTRACT_VERSION`].
fn contract_verifier() -> AttributeVerifier {
    let key = AttributeKey::new(CONTRACT_ATTRIBUTE.as_bytes()).expect("a valid attribute key");
    let value = AttributeValue::new(CONTRACT_VERSION.to_string().as_bytes()).expect("a valid attribute value");
    AttributeVerifier::new().require(&key, &value).expect("one attribute fits")
}

/// The contract version a service's attributes name, as text: `None` when it is this
/// build's, else the other (`1 (no hil.contract_version attribute)` for a service without the
/// attribute: the contract before it was versioned).
fn other_contract(attributes: &AttributeSet) -> Option<String> {
    let key = AttributeKey::new(CONTRACT_ATTRIBUTE.as_bytes()).expect("a valid attribute key");
    match attributes.key_value(&key, 0) {
        Some(v) if v.to_string() == CONTRACT_VERSION.to_string() => None,
        Some(v) => Some(v.to_string()),
        None => Some(format!("1 (no {CONTRACT_ATTRIBUTE} attribute)")),
    }
}

/// Checks a domain name: 1–64 characters of `[A-Za-z0-9_-]`.
pub fn validate_domain(domain: &str) -> Result<(), Error> {
    let ok = !domain.is_empty()
        && domain.len() <= 64
        && domain.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(Error::DomainName(domain.into()))
    }
}

/// iceoryx2's config as every process of this user uses it: the host's global config, except
/// where its root directory (`/tmp/iceoryx2/`) exists and this user may not use it —
/// iceoryx2 creates it mode 0750, so once another user has run anything (root, after a
/// `sudo hil run` for real-time priority), everyone else would be refused. This user's
/// runs then live under `<root>-uid<UID>/` instead (runs of different users never share
/// a domain anyway; the shared-memory segments in `/dev/shm` are named per domain).
///
/// [`ROOT_ENV`] names the root outright: the launcher sets it for its children, so every
/// process of a run uses the root the launcher chose, whatever changes meanwhile.
pub fn host_config() -> Config {
    // iceoryx2 warns that no config file exists; the defaults are what we want.
    set_log_level_from_env_or(LogLevel::Error);
    let mut config = Config::global_config().clone();
    if let Some(p) = std::env::var(ROOT_ENV).ok().and_then(|r| Path::new(r.as_bytes()).ok()) {
        config.global.set_root_path(&p);
        return config;
    }
    let root = config.global.root_path().to_string();
    if !root_usable(&root) {
        // SAFETY: plain getter.
        let uid = unsafe { libc::geteuid() };
        let own = format!("{}-uid{uid}/", root.trim_end_matches('/'));
        if let Ok(p) = Path::new(own.as_bytes()) {
            config.global.set_root_path(&p);
        }
    }
    config
}

/// The environment variable that names iceoryx2's root directory for a process of a run
/// (see [`host_config`]).
pub const ROOT_ENV: &str = "HIL_ICEORYX2_ROOT";

/// Whether this user may create, enter and write `root` (or it does not exist yet).
fn root_usable(root: &str) -> bool {
    let Ok(c) = std::ffi::CString::new(root.trim_end_matches('/')) else { return true };
    // SAFETY: a NUL-terminated path; access(2) only reads it.
    let missing = unsafe { libc::access(c.as_ptr(), libc::F_OK) } != 0;
    // SAFETY: as above.
    missing || unsafe { libc::access(c.as_ptr(), libc::R_OK | libc::W_OK | libc::X_OK) } == 0
}

/// How long a service's creation may race with another process's before it is an error.
const CREATION_RACE_LIMIT: Duration = Duration::from_secs(10);

/// Runs `open` again while it fails with an error of two processes creating the same
/// service at once (`racing`): on a busy host the creating process can be starved in the
/// middle of it for longer than iceoryx2's own creation time-out (seen: a logger at nice 19
/// beside two busy programs, and the plant's `open_or_create` of its wake-up service
/// answered `DoesNotExist`). Gives up after [`CREATION_RACE_LIMIT`].
fn retry_creation_races<T, E>(racing: impl Fn(&E) -> bool, mut open: impl FnMut() -> Result<T, E>) -> Result<T, E> {
    let start = std::time::Instant::now();
    loop {
        match open() {
            Err(e) if racing(&e) && start.elapsed() < CREATION_RACE_LIMIT => {
                std::thread::sleep(Duration::from_millis(10));
            }
            r => return r,
        }
    }
}

/// The iceoryx2 file prefix of a domain: every shared-memory object of the run is named
/// `hil_<domain>_…`, so runs in different domains never see each other.
pub fn domain_prefix(domain: &str) -> String {
    format!("hil_{domain}_")
}

/// iceoryx2 creates the domain's node-id counter (`/dev/shm/hil_<domain>_…global_mgmt`, 16
/// bytes) mode 0666, while every other object of a run is 0600: another user could write it
/// and make node ids collide. It is made 0600 as soon as a node of the domain exists (a
/// file of another user's is left as it is: chmod refuses).
fn keep_mgmt_files_private(domain: &str) {
    use std::os::unix::fs::PermissionsExt;
    let prefix = domain_prefix(domain);
    for e in std::fs::read_dir("/dev/shm").into_iter().flatten().flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(&prefix) && name.ends_with(".global_mgmt") {
            let private = e.metadata().is_ok_and(|m| m.permissions().mode() & 0o077 == 0);
            if !private {
                let _ = std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(0o600));
            }
        }
    }
}

/// A process's membership in one run's domain: its iceoryx2 node plus the QoS rules.
pub struct Domain {
    node: Node<ipc::Service>,
    lossless: bool,
    name: String,
    stall: Option<(Duration, Arc<DeliveryWatch>, StallJudge)>,
}

/// What a lossless send does about a subscriber whose buffer has stayed full for the limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stalled {
    /// Keep waiting: the subscriber is slow (starved of CPU), not lost.
    Wait,
    /// Give the subscriber up (the sample is discarded for it alone, the watch's
    /// [`DeliveryWatch::given_up`] is raised, and later stalled sends give up at once).
    GiveUp,
    /// Discard the sample for that subscriber without a fault: the process is stopping.
    Discard,
}

/// The judge of a stalled lossless send, asked with how long it has waited so far: once
/// with any wait when the process may be stopping, and at every retry past the limit.
pub type StallJudge = Arc<dyn Fn(Duration) -> Stalled + Send + Sync>;

/// What the lossless sends of one process waited for full subscribers (lockstep), shared
/// with their back-pressure handlers.
#[derive(Debug, Default)]
pub struct DeliveryWatch {
    given_up: AtomicBool,
    closed_ns: AtomicU64,
    open_ns: AtomicU64,
    long_waits: AtomicU64,
    long_counted: AtomicBool,
}

impl DeliveryWatch {
    /// Whether a subscriber was given up ([`Stalled::GiveUp`]).
    pub fn given_up(&self) -> bool {
        self.given_up.load(Ordering::Relaxed)
    }

    /// Total time the sends waited for a full subscriber, in ns (to within one retry step).
    pub fn waited_ns(&self) -> u64 {
        self.closed_ns.load(Ordering::Relaxed) + self.open_ns.load(Ordering::Relaxed)
    }

    /// Sends that waited past the limit and went on waiting (a starved subscriber).
    pub fn long_waits(&self) -> u64 {
        self.long_waits.load(Ordering::Relaxed)
    }

    /// One call of a back-pressure handler: the `retries`-th retry of a send that has
    /// waited `elapsed`; `limit` and `judge` as given to [`Domain::judge_stalled_sends`].
    fn on_retry(&self, retries: u64, elapsed: Duration, limit: Duration, judge: &StallJudge) -> BackpressureAction {
        let ns = u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX);
        if retries == 0 {
            // a new wait: the previous one is closed
            self.closed_ns.fetch_add(self.open_ns.swap(ns, Ordering::Relaxed), Ordering::Relaxed);
            self.long_counted.store(false, Ordering::Relaxed);
        } else {
            self.open_ns.store(ns, Ordering::Relaxed);
        }
        if self.given_up() {
            return BackpressureAction::DiscardData;
        }
        if elapsed < limit && retries % 64 != 63 {
            return BackpressureAction::Retry;
        }
        match judge(elapsed) {
            Stalled::Wait => {
                if elapsed >= limit && !self.long_counted.swap(true, Ordering::Relaxed) {
                    self.long_waits.fetch_add(1, Ordering::Relaxed);
                }
                BackpressureAction::Retry
            }
            Stalled::GiveUp => {
                self.given_up.store(true, Ordering::Relaxed);
                BackpressureAction::DiscardData
            }
            Stalled::Discard => BackpressureAction::DiscardData,
        }
    }
}

/// Publish-subscribe service of payload `T`, for its connection counts.
pub type PubSubService<T> = publish_subscribe::PortFactory<ipc::Service, T, ()>;
/// Event service.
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
        let fail = |cause: Iceoryx2Error| Error::Node { domain: domain.into(), cause };
        let mut config = host_config();
        config.global.prefix =
            FileName::new(domain_prefix(domain).as_bytes()).map_err(|e| fail(Iceoryx2Error::new(e)))?;
        let name = NodeName::new(node_name).map_err(|e| fail(Iceoryx2Error::new(e)))?;
        // The processes of a run create their nodes in a fresh domain at the same instant,
        // and iceoryx2 0.10 can answer one of them `InternalError` while another is setting
        // the domain's shared structures up (seen once, in a `hil compare` of the test
        // suite on a 2-core host): try again for up to a second before giving up.
        let mut attempt = 0;
        let node = loop {
            match NodeBuilder::new()
                .name(&name)
                .config(&config)
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<ipc::Service>()
            {
                Ok(node) => break node,
                Err(iceoryx2::node::NodeCreationFailure::InternalError) if attempt < 50 => {
                    attempt += 1;
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => return Err(fail(Iceoryx2Error::new(e))),
            }
        };
        keep_mgmt_files_private(domain);
        Ok(Self { node, lossless, name: domain.to_string(), stall: None })
    }

    /// Lossless domains: a send of a publisher created after this call that waits for a
    /// full subscriber asks `judge` what to do once it has waited `limit` (and every few
    /// retries before, so a stop signal is not held up): a slow subscriber is waited for, a
    /// lost one given up ([`Stalled`]). The returned watch counts the waits. The clock owner
    /// uses it so that a subscriber held stopped (the logger) cannot block it for ever while
    /// a starved one only slows the run down (`logger.stall_ms`).
    pub fn judge_stalled_sends(&mut self, limit: Duration, judge: StallJudge) -> Arc<DeliveryWatch> {
        let watch = Arc::new(DeliveryWatch::default());
        self.stall = Some((limit, watch.clone(), judge));
        watch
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

    fn service_name(&self, name: &'static str) -> Result<ServiceName, Error> {
        name.try_into().map_err(|e| Error::open_service(name, &self.name, e))
    }

    /// Opens (or creates) the publish-subscribe service of `spec` with its QoS.
    pub fn topic<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &TopicSpec<T>,
    ) -> Result<PubSubService<T>, Error> {
        use iceoryx2::service::builder::publish_subscribe::{
            PublishSubscribeCreateError as C, PublishSubscribeOpenError as O, PublishSubscribeOpenOrCreateError as E,
        };
        let q = &spec.qos;
        let safe_overflow = q.safe_overflow_always || !self.lossless;
        let service_name = self.service_name(q.name)?;
        let racing = |e: &E| {
            matches!(
                e,
                E::SystemInFlux
                    | E::PublishSubscribeOpenError(O::DoesNotExist)
                    | E::PublishSubscribeCreateError(C::IsBeingCreatedByAnotherInstance | C::AlreadyExists)
            )
        };
        retry_creation_races(racing, || {
            self.node
                .service_builder(&service_name)
                .publish_subscribe::<T>()
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .subscriber_max_buffer_size(q.subscriber_max_buffer_size)
                .subscriber_max_borrowed_samples(2)
                .history_size(q.history_size)
                .enable_safe_overflow(safe_overflow)
                .open_or_create_with_attributes(&contract_verifier())
        })
        .map_err(|e| {
            self.contract_error(q.name, MessagingPattern::PublishSubscribe).unwrap_or_else(|| Error::OpenService {
                service: q.name,
                domain: self.name.clone(),
                cause: Iceoryx2Error::new(e),
                hint: " (do all processes of the domain run in the same mode?)",
            })
        })
    }

    /// [`Error::Contract`] if the service `name` of `pattern` exists with another contract
    /// version than this build's (asked after iceoryx2 refused to open it, so that a peer of
    /// another version is named as such rather than by the setting that differs).
    fn contract_error(&self, name: &'static str, pattern: MessagingPattern) -> Option<Error> {
        let service_name = ServiceName::new(name).ok()?;
        let details = ipc::Service::details(&service_name, self.node.config(), pattern).ok()??;
        let found = other_contract(details.static_details.attributes())?;
        Some(Error::Contract { service: name, domain: self.name.clone(), found })
    }

    /// A publisher on `spec`; in lossless domains it retries until delivered.
    pub fn publisher<T: Debug + Copy + ZeroCopySend + 'static>(&self, spec: &TopicSpec<T>) -> Result<Outbox<T>, Error> {
        let strategy =
            if self.lossless { BackpressureStrategy::RetryUntilDelivered } else { BackpressureStrategy::DiscardData };
        let service = self.topic(spec)?;
        let mut builder = service.publisher_builder().max_loaned_samples(2).backpressure_strategy(strategy);
        if let (true, Some((limit, watch, judge))) = (self.lossless, &self.stall) {
            let (limit, watch, judge) = (*limit, watch.clone(), judge.clone());
            builder = builder.set_backpressure_handler(move |info: &BackpressureInfo| {
                watch.on_retry(info.retries, info.elapsed_time, limit, &judge)
            });
        }
        let publisher = builder.create().map_err(|e| Error::port("publisher", spec.name(), e))?;
        Ok(Outbox { publisher, service: spec.name(), notify: Vec::new() })
    }

    /// A subscriber on `spec` with the given buffer size (history is requested where the
    /// service keeps one).
    pub fn subscriber<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &TopicSpec<T>,
        buffer: usize,
    ) -> Result<Inbox<T>, Error> {
        let q = &spec.qos;
        let service = self.topic(spec)?;
        let mut b = service.subscriber_builder().buffer_size(buffer.min(q.subscriber_max_buffer_size));
        if q.history_size > 0 {
            b = b.history_request(q.history_size);
        }
        let subscriber = b.create().map_err(|e| Error::port("subscriber", spec.name(), e))?;
        Ok(Inbox { subscriber, service: spec.name() })
    }

    /// Makes every publisher on `spec` re-scan its subscribers on its next send: a
    /// subscriber is created and dropped again. A publisher that updated its connections
    /// while another process registered a subscriber can miss that subscriber until the list
    /// changes once more (seen here once in a few hundred runs: a logger that received no
    /// command of a whole run; eclipse-iceoryx/iceoryx2#129); the clock owner calls this
    /// for every data topic once all services are ready, so no connection stays missing.
    pub fn rescan_publishers<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &TopicSpec<T>,
    ) -> Result<(), Error> {
        let service = self.topic(spec)?;
        let probe = service
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| Error::port("subscriber", spec.name(), e))?;
        drop(probe);
        Ok(())
    }

    /// Opens (or creates) the request-response service of `spec`.
    fn rpc<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &RpcSpec<Q, A>,
    ) -> Result<request_response::PortFactory<ipc::Service, Q, (), A, ()>, Error> {
        use iceoryx2::service::builder::request_response::{
            RequestResponseCreateError as C, RequestResponseOpenError as O, RequestResponseOpenOrCreateError as E,
        };
        let service_name = self.service_name(spec.name)?;
        let racing = |e: &E| {
            matches!(
                e,
                E::SystemInFlux
                    | E::RequestResponseOpenError(O::DoesNotExist)
                    | E::RequestResponseCreateError(C::IsBeingCreatedByAnotherInstance | C::AlreadyExists)
            )
        };
        retry_creation_races(racing, || {
            self.node
                .service_builder(&service_name)
                .request_response::<Q, A>()
                .max_servers(1)
                .max_clients(spec.max_clients)
                .max_active_requests_per_client(2)
                .max_response_buffer_size(2)
                .enable_safe_overflow_for_requests(true)
                .enable_safe_overflow_for_responses(true)
                .open_or_create_with_attributes(&contract_verifier())
        })
        .map_err(|e| {
            self.contract_error(spec.name, MessagingPattern::RequestResponse).unwrap_or_else(|| Error::OpenService {
                service: spec.name,
                domain: self.name.clone(),
                cause: Iceoryx2Error::new(e),
                hint: "",
            })
        })
    }

    /// The one server of `spec` (the process that answers its requests).
    pub fn server<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &RpcSpec<Q, A>,
    ) -> Result<Requests<Q, A>, Error> {
        let server = self.rpc(spec)?.server_builder().create().map_err(|e| Error::port("server", spec.name, e))?;
        Ok(Requests { server, service: spec.name })
    }

    /// A client of `spec` (a tool that asks).
    pub fn client<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &RpcSpec<Q, A>,
    ) -> Result<Asker<Q, A>, Error> {
        let client = self.rpc(spec)?.client_builder().create().map_err(|e| Error::port("client", spec.name, e))?;
        Ok(Asker { client, service: spec.name })
    }

    /// Opens (or creates) the wake-up event service of `service`.
    pub fn event(&self, service: ServiceId) -> Result<EventService, Error> {
        use iceoryx2::service::builder::event::{
            EventCreateError as C, EventOpenError as O, EventOpenOrCreateError as E,
        };
        let name = service.wake_service();
        let service_name = self.service_name(name)?;
        let racing = |e: &E| {
            matches!(
                e,
                E::SystemInFlux
                    | E::EventOpenError(O::DoesNotExist)
                    | E::EventCreateError(C::IsBeingCreatedByAnotherInstance | C::AlreadyExists)
            )
        };
        retry_creation_races(racing, || {
            self.node
                .service_builder(&service_name)
                .event()
                .max_listeners(EVENT_MAX_LISTENERS)
                .max_notifiers(EVENT_MAX_NOTIFIERS)
                .event_id_max_value(15)
                .open_or_create_with_attributes(&contract_verifier())
        })
        .map_err(|e| {
            self.contract_error(name, MessagingPattern::Event)
                .unwrap_or_else(|| Error::open_service(name, &self.name, e))
        })
    }

    /// The listener `service` blocks on.
    pub fn waker(&self, service: ServiceId) -> Result<Waker, Error> {
        let listener = self
            .event(service)?
            .listener_builder()
            .create()
            .map_err(|e| Error::port("listener", service.wake_service(), e))?;
        Ok(Waker { listener })
    }

    /// A notifier that wakes `service` with `reason`.
    pub fn notifier(&self, service: ServiceId, reason: WakeReason) -> Result<Notify, Error> {
        let notifier = self
            .event(service)?
            .notifier_builder()
            .create()
            .map_err(|e| Error::port("notifier", service.wake_service(), e))?;
        Ok(Notify { notifier, reason })
    }
}

/// A port that connects to its peers now rather than lazily on first use.
pub trait Warm {
    /// Establishes every connection of the port. iceoryx2 connects lazily on the first send
    /// or receive, which costs a few hundred µs; every service warms its ports when the run
    /// is announced, so tick 0 is as fast as any other.
    fn warm(&self);
}

/// Wakes one process for one reason. Notifications only say "look": lost or merged ones
/// lose no data, so a failed notification is not an error.
pub struct Notify {
    notifier: Notifier<ipc::Service>,
    reason: WakeReason,
}

impl Notify {
    /// Sends the notification.
    #[inline]
    pub fn notify(&self) {
        let _ = self.notifier.notify_with_custom_event_id(self.reason.id());
    }
    /// Sends the notification with another reason.
    #[inline]
    pub fn notify_with(&self, reason: WakeReason) {
        let _ = self.notifier.notify_with_custom_event_id(reason.id());
    }
}

impl Warm for Notify {
    fn warm(&self) {
        let _ = self.notifier.update_connections();
    }
}

/// The one listener a process blocks on.
pub struct Waker {
    listener: Listener<ipc::Service>,
}

impl Waker {
    /// Blocks until notified or `timeout`; returns the reasons (empty on time-out).
    ///
    /// Not iceoryx2's `Listener::timed_wait`: that blocks in `recvfrom` with `SO_RCVTIMEO`,
    /// which the kernel counts in whole jiffies (a 100 µs time-out measured 8–12 ms here)
    /// and which takes a time-out under 1 µs (a `timeval` of zero) for *no* time-out — a
    /// wait meant to end at t_k + τ_io then blocked until the next notification, forever
    /// when the one peer that notifies was stopped. Instead: take what is pending (this
    /// also re-arms the listener, so the next notification sends its datagram), else
    /// `ppoll(2)` the listener's descriptor with the exact time-out (hrtimer; zero returns
    /// at once), then take what arrived.
    #[inline]
    pub fn wait(&self, timeout: Duration) -> Wakes {
        let w = self.poll();
        if w.any() || timeout.is_zero() {
            return w;
        }
        // SAFETY: the descriptor is only polled, while the listener that owns it lives.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let mut fd = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask; EINTR or an error just
        // ends the wait early (every caller re-checks its deadline).
        unsafe { libc::ppoll(&mut fd, 1, &ts, core::ptr::null()) };
        self.poll()
    }
    /// The reasons pending now, without blocking.
    #[inline]
    pub fn poll(&self) -> Wakes {
        let mut w = Wakes::default();
        let _ = self.listener.try_wait(|e| {
            if let Some(r) = WakeReason::from_id(e.id) {
                w.insert(r)
            }
        });
        w
    }
}

/// A publisher with the notifications that follow each sample: one `send()` publishes and
/// wakes the readers.
pub struct Outbox<T: Debug + Copy + ZeroCopySend + 'static> {
    publisher: Publisher<ipc::Service, T, ()>,
    service: &'static str,
    notify: Vec<Notify>,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Outbox<T> {
    /// Adds a reader to wake after every [`Outbox::send`].
    pub fn notifying(mut self, n: Notify) -> Self {
        self.notify.push(n);
        self
    }
    /// Publishes `x` without waking anyone.
    #[inline]
    pub fn publish(&self, x: T) -> Result<(), Error> {
        self.publisher.send_copy(x).map(|_| ()).map_err(|e| Error::Transfer {
            op: "send",
            service: self.service,
            cause: Iceoryx2Error::new(e),
        })
    }
    /// Publishes `x` and wakes every reader.
    #[inline]
    pub fn send(&self, x: T) -> Result<(), Error> {
        self.publish(x)?;
        self.send_notifications();
        Ok(())
    }
    /// Wakes every reader (after a batch of [`Outbox::publish`]).
    #[inline]
    pub fn send_notifications(&self) {
        for n in &self.notify {
            n.notify();
        }
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Warm for Outbox<T> {
    fn warm(&self) {
        let _ = self.publisher.update_connections();
        for n in &self.notify {
            n.warm();
        }
    }
}

/// A subscriber of payload `T` (payloads are small and `Copy`: they are copied out).
pub struct Inbox<T: Debug + Copy + ZeroCopySend + 'static> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    service: &'static str,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Inbox<T> {
    /// The next sample, if any.
    #[inline]
    pub fn next(&self) -> Result<Option<T>, Error> {
        match self.subscriber.receive() {
            Ok(s) => Ok(s.map(|s| *s)),
            Err(e) => Err(Error::Transfer { op: "receive", service: self.service, cause: Iceoryx2Error::new(e) }),
        }
    }
    /// Hands every waiting sample to `f`; returns how many there were.
    #[inline]
    pub fn drain(&self, mut f: impl FnMut(T)) -> Result<usize, Error> {
        let mut n = 0;
        while let Some(x) = self.next()? {
            f(x);
            n += 1;
        }
        Ok(n)
    }
    /// Whether a sample is waiting (for bounded spinning).
    #[inline]
    pub fn has_samples(&self) -> bool {
        self.subscriber.has_samples().unwrap_or(true)
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Warm for Inbox<T> {
    fn warm(&self) {
        let _ = self.subscriber.update_connections();
    }
}

/// The server side of a request-response service: requests arrive here and are answered
/// once each, whenever the server is ready ([`Request::answer`]); receiving does not block.
pub struct Requests<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static> {
    server: iceoryx2::port::server::Server<ipc::Service, Q, (), A, ()>,
    service: &'static str,
}

impl<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static> Requests<Q, A> {
    /// The next request, if any; hold it until it is answered.
    pub fn next(&self) -> Result<Option<Request<Q, A>>, Error> {
        match self.server.receive() {
            Ok(r) => Ok(r.map(|active| Request { active, service: self.service })),
            Err(e) => Err(Error::Transfer { op: "receive", service: self.service, cause: Iceoryx2Error::new(e) }),
        }
    }
}

impl<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static> Warm for Requests<Q, A> {
    fn warm(&self) {
        let _ = self.server.update_connections();
    }
}

/// One received request, answered (once) when the server has decided.
pub struct Request<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static> {
    active: iceoryx2::active_request::ActiveRequest<ipc::Service, Q, (), A, ()>,
    service: &'static str,
}

impl<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static> Request<Q, A> {
    /// The request.
    pub fn payload(&self) -> &Q {
        self.active.payload()
    }
    /// Whether the asker still waits for the answer.
    pub fn is_connected(&self) -> bool {
        self.active.is_connected()
    }
    /// Sends the answer and ends the request.
    pub fn answer(self, a: A) -> Result<(), Error> {
        self.active.send_copy(a).map_err(|e| Error::Transfer {
            op: "answer",
            service: self.service,
            cause: Iceoryx2Error::new(e),
        })
    }
}

/// The client side of a request-response service.
pub struct Asker<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static> {
    client: iceoryx2::port::client::Client<ipc::Service, Q, (), A, ()>,
    service: &'static str,
}

impl<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static> Asker<Q, A> {
    /// Sends `q`; its answer arrives on the returned [`Pending`].
    pub fn ask(&self, q: Q) -> Result<Pending<Q, A>, Error> {
        let _ = self.client.update_connections();
        match self.client.send_copy(q) {
            Ok(pending) => Ok(Pending { pending, service: self.service }),
            Err(e) => Err(Error::Transfer { op: "send", service: self.service, cause: Iceoryx2Error::new(e) }),
        }
    }
}

/// A request sent and not yet answered.
pub struct Pending<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static> {
    pending: iceoryx2::pending_response::PendingResponse<ipc::Service, Q, (), A, ()>,
    service: &'static str,
}

impl<Q: Debug + Copy + ZeroCopySend + 'static, A: Debug + Copy + ZeroCopySend + 'static> Pending<Q, A> {
    /// The answer, if it has come.
    pub fn answer(&self) -> Result<Option<A>, Error> {
        match self.pending.receive() {
            Ok(r) => Ok(r.map(|r| *r)),
            Err(e) => Err(Error::Transfer { op: "receive", service: self.service, cause: Iceoryx2Error::new(e) }),
        }
    }
    /// How many servers received the request (0: nobody answers this service).
    pub fn servers(&self) -> usize {
        self.pending.number_of_server_connections()
    }
    /// Whether the server still holds the request (it ended without answering if not).
    pub fn is_connected(&self) -> bool {
        self.pending.is_connected()
    }
}

/// Warms every port of a process (see [`Warm`]).
pub fn warm_up(ports: &[&dyn Warm]) {
    for p in ports {
        p.warm();
    }
}

/// The [`ServiceInfo`] of this process. `granted` is (SCHED_FIFO priority, CPU, mlockall)
/// as granted, `start`/`end` are (allocations so far, resident bytes) at the start and end of
/// the measured loop, `loop_ticks` its length, `delivery` the process's stalled sends
/// (lockstep; `None` in real time).
pub fn service_info(
    service: ServiceId,
    granted: (u32, Option<usize>, bool),
    start: (Option<u64>, Option<u64>),
    end: (Option<u64>, Option<u64>),
    loop_ticks: u64,
    delivery: Option<&DeliveryWatch>,
) -> ServiceInfo {
    let counted = start.0.is_some() && end.0.is_some();
    ServiceInfo {
        service: service as u32,
        pid: std::process::id(),
        priority: granted.0,
        cpu: granted.1.map_or(-1, |c| c as i32),
        lock_memory: granted.2 as u32,
        allocations_counted: counted as u32,
        loop_ticks,
        loop_allocations: if counted { end.0.unwrap_or(0).saturating_sub(start.0.unwrap_or(0)) } else { 0 },
        resident_bytes_start: start.1.unwrap_or(0),
        resident_bytes_end: end.1.unwrap_or(0),
        delivery_wait_ns: delivery.map_or(0, DeliveryWatch::waited_ns),
        delivery_long_waits: delivery.map_or(0, DeliveryWatch::long_waits),
    }
}

/// Numbers of connected (publishers, subscribers) of a service.
pub fn pubsub_counts<T: Debug + Copy + ZeroCopySend + 'static>(service: &PubSubService<T>) -> (usize, usize) {
    let d = service.dynamic_config();
    (d.number_of_publishers(), d.number_of_subscribers())
}

/// Number of listeners attached to an event service.
pub fn listener_count(event: &EventService) -> usize {
    event.dynamic_config().number_of_listeners()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_iceoryx2_error_is_kept_as_its_type_and_named_in_the_message() {
        use iceoryx2::port::publisher::PublisherCreateError;
        let e = Error::port("publisher", names::COMMAND, PublisherCreateError::ExceedsMaxSupportedPublishers);
        assert_eq!(e.to_string(), "cannot create a publisher on 'hil/command'");
        assert_eq!(Chain(&e).to_string(), "cannot create a publisher on 'hil/command': ExceedsMaxSupportedPublishers");
        let cause = e.iceoryx2().expect("from iceoryx2");
        assert_eq!(
            cause.downcast_ref::<PublisherCreateError>(),
            Some(&PublisherCreateError::ExceedsMaxSupportedPublishers)
        );
        let source = std::error::Error::source(&e).expect("iceoryx2's error is the source");
        assert_eq!(source.to_string(), "ExceedsMaxSupportedPublishers");
        let text = Error::Port { port: "publisher", service: names::COMMAND, detail: "refused".into() };
        assert!(text.iceoryx2().is_none());
    }

    #[test]
    fn a_stalled_send_waits_for_a_slow_subscriber_gives_a_lost_one_up_and_counts_the_waits() {
        use std::sync::Mutex;
        let ms = Duration::from_millis;
        let limit = ms(100);
        let verdict = Arc::new(Mutex::new(Stalled::Wait));
        let asked = Arc::new(AtomicU64::new(0));
        let (v, a) = (verdict.clone(), asked.clone());
        let judge: StallJudge = Arc::new(move |_| {
            a.fetch_add(1, Ordering::Relaxed);
            *v.lock().unwrap()
        });
        let w = DeliveryWatch::default();
        let retry = |r, t| w.on_retry(r, t, limit, &judge);
        // a wait of 40 ms, then one of 250 ms that passes the limit with the subscriber alive
        assert_eq!(retry(0, ms(0)), BackpressureAction::Retry);
        assert_eq!(retry(1, ms(40)), BackpressureAction::Retry);
        assert_eq!(asked.load(Ordering::Relaxed), 0, "not asked before the limit");
        assert_eq!(retry(0, ms(0)), BackpressureAction::Retry);
        assert_eq!(retry(1, ms(120)), BackpressureAction::Retry);
        assert_eq!(retry(2, ms(250)), BackpressureAction::Retry);
        assert_eq!((w.long_waits(), w.waited_ns(), w.given_up()), (1, 290_000_000, false), "one long wait");
        // every 64th retry asks even before the limit (a stop signal must not wait for it)
        assert_eq!(retry(0, ms(0)), BackpressureAction::Retry);
        *verdict.lock().unwrap() = Stalled::Discard;
        assert_eq!(retry(63, ms(1)), BackpressureAction::DiscardData);
        assert!(!w.given_up(), "a stop drops the sample without a fault");
        // a lost subscriber: given up, and every later stalled send gives up at once
        *verdict.lock().unwrap() = Stalled::GiveUp;
        assert_eq!(retry(0, ms(0)), BackpressureAction::Retry);
        assert_eq!(retry(5, ms(100)), BackpressureAction::DiscardData);
        assert!(w.given_up());
        let n = asked.load(Ordering::Relaxed);
        assert_eq!(retry(0, ms(0)), BackpressureAction::DiscardData);
        assert_eq!(asked.load(Ordering::Relaxed), n, "not asked again");
        assert_eq!(w.long_waits(), 1);
    }

    #[test]
    fn wake_reasons_round_trip_their_wire_ids() {
        for (i, r) in WakeReason::ALL.iter().enumerate() {
            assert_eq!(r.id(), EventId::new(i + 1), "ids run 1, 2, 3, … in declaration order");
            assert_eq!(WakeReason::from_id(r.id()), Some(*r));
        }
        assert_eq!(WakeReason::from_id(EventId::new(15)), None);
        let mut w = Wakes::default();
        assert!(!w.any());
        w.insert(WakeReason::Preroll);
        assert!(w.contains(WakeReason::Preroll) && !w.contains(WakeReason::Tick));
        // a spinning service's wake-ups read after its answer join the next turn's
        let mut later = Wakes::default();
        later.insert(WakeReason::Tick);
        assert!(!later.without(WakeReason::Tick).any());
        later.insert(WakeReason::RunStatus);
        w.merge(later);
        assert!(w.contains(WakeReason::Preroll) && w.contains(WakeReason::Tick) && w.contains(WakeReason::RunStatus));
        assert_eq!(
            w.without(WakeReason::Tick).without(WakeReason::RunStatus).without(WakeReason::Preroll),
            Wakes::default()
        );
    }

    /// A domain name of this test process.
    fn test_domain(tag: &str) -> String {
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
        format!("u{tag}_{}_{nanos:x}", std::process::id())
    }

    #[test]
    fn a_peer_of_another_contract_version_is_refused_by_name_before_its_settings() {
        // the contract before versioning: 4 notifiers and no attribute (iceoryx2 alone would
        // answer DoesNotSupportRequestedAmountOfNotifiers); then a peer that claims version 1
        let old = |attribute: Option<&str>, notifiers: usize, service: &'static str| {
            let domain = test_domain("contract");
            let d = Domain::open(&domain, "old", false).unwrap();
            let b = d.node.service_builder(&service.try_into().unwrap()).event();
            let b = b.max_listeners(EVENT_MAX_LISTENERS).max_notifiers(notifiers).event_id_max_value(15);
            let created = match attribute {
                None => b.create().unwrap(),
                Some(v) => {
                    let key = AttributeKey::new(CONTRACT_ATTRIBUTE.as_bytes()).unwrap();
                    let spec = AttributeSpecifier::new().define(&key, &AttributeValue::new(v.as_bytes()).unwrap());
                    b.create_with_attributes(&spec.unwrap()).unwrap()
                }
            };
            let new = Domain::open(&domain, "new", false).unwrap();
            let e = new.notifier(ServiceId::Plant, WakeReason::Ready).err().expect("refused");
            drop((created, d, new));
            crate::cleanup::remove(&domain).unwrap();
            e
        };
        let e = old(None, 4, names::WAKE_PLANT);
        assert!(matches!(e, Error::Contract { service: names::WAKE_PLANT, .. }), "{e:?}");
        let text = Chain(&e).to_string();
        assert!(!text.contains('\n'), "one line: {text}");
        assert!(
            text.contains("contract version 1 (no hil.contract_version attribute)")
                && text.contains(&format!("this build speaks contract version {CONTRACT_VERSION}"))
                && text.contains(&format!("hil.contract_version = \"{CONTRACT_VERSION}\"")),
            "both versions and the attribute named: {text}"
        );
        assert!(!text.contains("DoesNotSupportRequestedAmountOfNotifiers"), "{text}");
        // same settings, another version: refused too
        let e = old(Some("99"), EVENT_MAX_NOTIFIERS, names::WAKE_PLANT);
        assert!(Chain(&e).to_string().contains("created by a peer of contract version 99,"), "{e}");
        // this build's version: admitted
        let domain = test_domain("contract_ok");
        let a = Domain::open(&domain, "a", true).unwrap();
        let _n = a.notifier(ServiceId::Plant, WakeReason::Ready).unwrap();
        let _p = a.publisher(&topic::SENSOR).unwrap();
        let b = Domain::open(&domain, "b", true).unwrap();
        assert!(b.waker(ServiceId::Plant).is_ok() && b.subscriber(&topic::SENSOR, 8).is_ok());
        drop((_n, _p, a, b));
        crate::cleanup::remove(&domain).unwrap();
    }

    #[test]
    fn a_topic_of_another_contract_version_is_refused_by_name() {
        let domain = test_domain("contract_topic");
        let d = Domain::open(&domain, "old", false).unwrap();
        // an old peer's topic: the same settings, no attribute
        let q = topic::RUN_STATUS.qos;
        let old = d
            .node
            .service_builder(&q.name.try_into().unwrap())
            .publish_subscribe::<RunStatus>()
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .subscriber_max_buffer_size(q.subscriber_max_buffer_size)
            .subscriber_max_borrowed_samples(2)
            .history_size(q.history_size)
            .enable_safe_overflow(true)
            .create()
            .unwrap();
        let new = Domain::open(&domain, "new", false).unwrap();
        let e = new.subscriber(&topic::RUN_STATUS, 4).err().expect("refused");
        assert!(matches!(e, Error::Contract { service: names::RUN_STATUS, .. }), "{e:?}");
        drop((old, d, new));
        crate::cleanup::remove(&domain).unwrap();
    }

    #[test]
    fn every_topic_has_one_qos_row() {
        let mut names: Vec<_> = QOS.iter().map(|q| q.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), QOS.len());
        assert!(validate_domain("ok_1-2").is_ok());
        assert!(validate_domain("no/slash").is_err() && validate_domain("").is_err());
    }
}
