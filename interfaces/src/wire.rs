//! Payload types exchanged over iceoryx2 publish-subscribe.
use hil_model::EndStop;
use iceoryx2::prelude::ZeroCopySend;

/// Status bits of [`SensorSample::status`].
pub mod sensor_status {
    /// `velocity_m_per_s` holds a measured velocity; otherwise it is 0 and must be ignored.
    pub const VELOCITY_VALID: u32 = 1 << 0;
    /// The piston rests on the lower end stop.
    pub const END_STOP_LOW: u32 = 1 << 1;
    /// The piston rests on the upper end stop.
    pub const END_STOP_HIGH: u32 = 1 << 2;
    /// The plant has faulted; the valve is held at 0 V and the run is ending.
    pub const PLANT_FAULT: u32 = 1 << 3;

    /// The end-stop bits of `stop`.
    pub const fn of_end_stop(stop: super::EndStop) -> u32 {
        match stop {
            super::EndStop::Free => 0,
            super::EndStop::Lower => END_STOP_LOW,
            super::EndStop::Upper => END_STOP_HIGH,
        }
    }
}

/// Status bits of [`Setpoint::status`].
pub mod setpoint_status {
    /// The trajectory has reached its last sample (the setpoint is held from here on).
    pub const FINISHED: u32 = 1 << 0;
}

/// Status bits of [`Command::status`].
pub mod command_status {
    /// The control law's output was clipped to the valve's voltage range.
    pub const SATURATED: u32 = 1 << 0;
    /// The controller detected a fault (non-finite input or output) and commands 0 V.
    pub const FAULT_NON_FINITE: u32 = 1 << 1;
    /// The controller refused sensor sample k (a finite reading outside its input range:
    /// position beyond the stroke, a pressure beyond [P_r, P_s] with a margin) and commands 0 V.
    pub const FAULT_INPUT_RANGE: u32 = 1 << 2;
}

/// Status bits of [`PlantState::status`].
pub mod plant_status {
    /// The piston rests on the lower end stop.
    pub const END_STOP_LOW: u32 = 1 << 0;
    /// The piston rests on the upper end stop.
    pub const END_STOP_HIGH: u32 = 1 << 1;
    /// Command k did not arrive by t_k + τ_io; command k−1 was held for the whole period.
    pub const DEADLINE_MISS: u32 = 1 << 2;
    /// The plant faulted (non-finite state, command fault, dead peer); valve forced to 0 V.
    pub const FAULT: u32 = 1 << 3;
    /// With `DEADLINE_MISS`: the plant itself woke so late that it published sensor k
    /// after t_k + τ_io — the deadline was unreachable, the miss is not the peer's.
    pub const PLANT_LATE: u32 = 1 << 4;
    /// A DAQ bridge had no reading for tick k (a device frame lost or late): no sensor
    /// sample was published, the valve held command k−1, and the state fields repeat the
    /// last reading. Always with `DEADLINE_MISS` and `PLANT_LATE`.
    pub const NO_READING: u32 = 1 << 5;

    /// The end-stop bits of `stop`.
    pub const fn of_end_stop(stop: super::EndStop) -> u32 {
        match stop {
            super::EndStop::Free => 0,
            super::EndStop::Lower => END_STOP_LOW,
            super::EndStop::Upper => END_STOP_HIGH,
        }
    }
}

/// Sample of the plant's sensors taken at t_k (published by the plant, or a DAQ bridge).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil::SensorSample")]
pub struct SensorSample {
    /// Tick index k.
    pub tick: u64,
    /// Time of validity t_k − t_0 = k·T in nanoseconds of run time.
    pub sample_time_ns: u64,
    /// Measured piston position x_p.
    pub position_m: f64,
    /// Measured pressure of the forward chamber P1.
    pub p1_pa: f64,
    /// Measured pressure of the return chamber P2.
    pub p2_pa: f64,
    /// Measured piston velocity; valid only with [`sensor_status::VELOCITY_VALID`].
    pub velocity_m_per_s: f64,
    /// [`sensor_status`] bits.
    pub status: u32,
    /// How long after `published_mono_ns` the plant polls for command k without waiting
    /// for a notification, µs; 0: it may be blocked. A controller answering before then
    /// need not notify ([`still_polling`]). Timing only.
    pub spin_us: u32,
    /// CLOCK_MONOTONIC time at which the sample was published (timing only).
    pub published_mono_ns: u64,
}

/// Margin of [`still_polling`]: a sender skips the notification only this long before
/// the peer's poll ends (clock reads of two CPUs, the sample's way into shared memory).
pub const SPIN_HINT_MARGIN_NS: u64 = 5_000;

/// Whether the sender of a sample published at `published_mono_ns`, which said it polls
/// `spin_us` for the answer (`SensorSample::spin_us`, `Command::spin_us`), still polls at
/// `now_ns` with [`SPIN_HINT_MARGIN_NS`] to spare: an answer published before `now_ns` is
/// then found by its poll, and a notification would only cost both sides a system call.
/// The poller looks once more after its poll ends, before it blocks, so an answer sent
/// without a notification is never waited for.
#[inline]
pub fn still_polling(published_mono_ns: u64, spin_us: u32, now_ns: u64) -> bool {
    spin_us != 0 && now_ns.saturating_add(SPIN_HINT_MARGIN_NS) < published_mono_ns.saturating_add(spin_us as u64 * 1000)
}

impl SensorSample {
    /// A sample that carries only its tick and publish stamp (every reading 0, status 0),
    /// as the benchmark's IPC baseline sends.
    pub const fn bare(tick: u64, published_mono_ns: u64) -> Self {
        Self {
            tick,
            sample_time_ns: 0,
            position_m: 0.0,
            p1_pa: 0.0,
            p2_pa: 0.0,
            velocity_m_per_s: 0.0,
            status: 0,
            spin_us: 0,
            published_mono_ns,
        }
    }
}

/// Desired motion x_d and its first three derivatives at t_k (published by the trajectory).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil::Setpoint")]
pub struct Setpoint {
    /// Tick index k this setpoint is valid for.
    pub tick: u64,
    /// Time of validity k·T in nanoseconds of run time.
    pub sample_time_ns: u64,
    /// x_d.
    pub position_m: f64,
    /// ẋ_d.
    pub velocity_m_per_s: f64,
    /// ẍ_d.
    pub acceleration_m_per_s2: f64,
    /// x_d'''.
    pub jerk_m_per_s3: f64,
    /// [`setpoint_status`] bits.
    pub status: u32,
    /// Zero.
    pub reserved: u32,
    /// CLOCK_MONOTONIC time at which the setpoint was published (timing only).
    pub published_mono_ns: u64,
}

/// Valve command answering sensor sample `tick` (published by the controller).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil::Command")]
pub struct Command {
    /// Tick index k of the sensor sample this command answers.
    pub tick: u64,
    /// Servo-valve input voltage u, already limited to the valve's range.
    pub valve_voltage_v: f64,
    /// [`command_status`] bits.
    pub status: u32,
    /// How long after `published_mono_ns` the controller polls for sensor k+1 without
    /// waiting for a notification, µs; 0: it may be blocked ([`still_polling`]). Timing only.
    pub spin_us: u32,
    /// Time the control law took for this tick (timing only).
    pub compute_ns: u64,
    /// CLOCK_MONOTONIC time at which the controller woke for sensor sample k (timing only).
    pub sensor_received_mono_ns: u64,
    /// CLOCK_MONOTONIC time at which the command was published (timing only).
    pub published_mono_ns: u64,
}

/// The emulated plant's true state at t_k, for the logger (simulation only; a DAQ bridge
/// does not publish it).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil::PlantState")]
pub struct PlantState {
    /// Tick index k.
    pub tick: u64,
    /// k·T in nanoseconds of run time.
    pub sample_time_ns: u64,
    /// True piston position.
    pub position_m: f64,
    /// True piston velocity.
    pub velocity_m_per_s: f64,
    /// True P1.
    pub p1_pa: f64,
    /// True P2.
    pub p2_pa: f64,
    /// Valve voltage acting over [t_k + τ_io, t_(k+1)) (command k, or k−1 held on a miss).
    pub applied_voltage_v: f64,
    /// [`plant_status`] bits.
    pub status: u32,
    /// With [`plant_status::FAULT`]: what the fault was ([`FaultDetail`]), else 0.
    pub fault_detail: u32,
}

/// What a plant-side fault was ([`PlantState::fault_detail`] on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum FaultDetail {
    /// No fault.
    None = 0,
    /// A sensor reading is NaN or infinite (safety envelope).
    SensorNonFinite = 1,
    /// Measured position outside the soft stroke limits (safety envelope).
    Position = 2,
    /// A measured chamber pressure outside [P_r − margin, P_s + margin] (safety envelope).
    Pressure = 3,
    /// |velocity| above the limit (safety envelope).
    Velocity = 4,
    /// The readings did not change for N ticks with the valve open (safety envelope).
    SensorFrozen = 5,
    /// A raw count outside its channel's valid counts (`plant.io.calibration`): a
    /// saturated A/D or a broken encoder (DAQ bridge).
    SensorCountRange = 6,
    /// Command k carried `FAULT_NON_FINITE` or a non-finite voltage.
    CommandNonFinite = 16,
    /// Command k's voltage is beyond the valve's range by more than rounding.
    CommandOutOfRange = 17,
    /// A command for a tick the plant has not sampled yet (a foreign or broken peer).
    CommandFromTheFuture = 18,
    /// The controller refused sensor sample k as out of its input range (`FAULT_INPUT_RANGE`).
    SensorRefused = 19,
    /// The emulated plant's state became non-finite.
    PlantNonFinite = 32,
    /// Command k did not arrive: too many misses in a row, or the lockstep watchdog.
    DeadPeer = 48,
    /// The logger published no `hil/monitor` snapshot for `logger.stall_ms` (real time), or
    /// a lossless send waited that long for its full buffer (lockstep): stopped, or
    /// stalled on its disk.
    LoggerSilent = 49,
    /// The device sent no valid frame for `plant.io.timeout_ms` (DAQ bridge; in lockstep at
    /// least `timing.watchdog_ms`).
    DeviceSilent = 50,
    /// The device reported its own fault state (`DEVICE_FAULT`, DAQ bridge).
    DeviceFault = 51,
    /// No reading for `timing.max_consecutive_misses` ticks in a row: the device's frames
    /// lost or late (DAQ bridge, real time).
    NoReading = 52,
    /// The I/O backend could not write the valve command (a failed send, a driver error):
    /// the output is no longer known to follow the loop.
    DeviceWrite = 53,
    /// The I/O backend was read or written outside its active state (a harness error).
    IoNotActive = 54,
    /// `timing.max_consecutive_misses` in a row with every process alive (real time), the
    /// plant on time: the controller answered late (woke late, or computed long).
    ControllerLate = 55,
    /// As [`FaultDetail::ControllerLate`], but the plant itself published its samples so
    /// late that the controller's answers, on time for it, missed the deadline.
    PlantLate = 56,
    /// As [`FaultDetail::ControllerLate`], with the plant late too: every stage late
    /// together, the host stalled (a VM's steal, another program at higher priority).
    HostStalled = 57,
}

impl FaultDetail {
    /// Every detail, for look-ups.
    pub const ALL: [FaultDetail; 22] = [
        FaultDetail::None,
        FaultDetail::SensorNonFinite,
        FaultDetail::Position,
        FaultDetail::Pressure,
        FaultDetail::Velocity,
        FaultDetail::SensorFrozen,
        FaultDetail::SensorCountRange,
        FaultDetail::CommandNonFinite,
        FaultDetail::CommandOutOfRange,
        FaultDetail::CommandFromTheFuture,
        FaultDetail::SensorRefused,
        FaultDetail::PlantNonFinite,
        FaultDetail::DeadPeer,
        FaultDetail::LoggerSilent,
        FaultDetail::DeviceSilent,
        FaultDetail::DeviceFault,
        FaultDetail::NoReading,
        FaultDetail::DeviceWrite,
        FaultDetail::IoNotActive,
        FaultDetail::ControllerLate,
        FaultDetail::PlantLate,
        FaultDetail::HostStalled,
    ];

    /// A sentence naming the fault (and the scenario key of a limit).
    pub const fn describe(self) -> &'static str {
        match self {
            FaultDetail::None => "no fault",
            FaultDetail::SensorNonFinite => "a sensor reading is not finite",
            FaultDetail::Position => "position outside safety.position_min_m ..= safety.position_max_m",
            FaultDetail::Pressure => {
                "a chamber pressure outside [P_r − safety.pressure_margin_pa, P_s + safety.pressure_margin_pa]"
            }
            FaultDetail::Velocity => "|velocity| above safety.max_velocity_m_per_s",
            FaultDetail::SensorFrozen => "sensor readings frozen for safety.frozen_ticks with the valve open",
            FaultDetail::CommandNonFinite => "the command was flagged non-finite or is not finite",
            FaultDetail::CommandOutOfRange => "the command is beyond the valve range plant.valve_limit_v",
            FaultDetail::CommandFromTheFuture => "a command for a tick not yet sampled",
            FaultDetail::SensorRefused => "the controller refused a sensor sample outside its input range",
            FaultDetail::PlantNonFinite => "the plant state became non-finite",
            FaultDetail::DeadPeer => "command missing (dead or stopped peer)",
            FaultDetail::LoggerSilent => "the logger silent for logger.stall_ms (stopped or stalled)",
            FaultDetail::SensorCountRange => "a raw count outside plant.io.calibration's min_count ..= max_count",
            FaultDetail::DeviceSilent => "the device sent no valid frame for plant.io.timeout_ms",
            FaultDetail::DeviceFault => "the device reported its own fault state",
            FaultDetail::NoReading => "no reading from the device for timing.max_consecutive_misses ticks in a row",
            FaultDetail::DeviceWrite => "the I/O backend failed to write the valve command",
            FaultDetail::IoNotActive => "the I/O backend was read or written outside its active state",
            FaultDetail::ControllerLate => {
                "timing.max_consecutive_misses in a row with every process alive: the controller late"
            }
            FaultDetail::PlantLate => {
                "timing.max_consecutive_misses in a row with every process alive: the plant's samples late"
            }
            FaultDetail::HostStalled => {
                "timing.max_consecutive_misses in a row with every process alive: every stage late, the host stalled"
            }
        }
    }

    /// The end reason a fault of this kind gives the run.
    pub const fn end_reason(self) -> EndReason {
        match self {
            FaultDetail::None => EndReason::None,
            FaultDetail::SensorNonFinite | FaultDetail::CommandNonFinite | FaultDetail::PlantNonFinite => {
                EndReason::NonFinite
            }
            FaultDetail::Position
            | FaultDetail::Pressure
            | FaultDetail::Velocity
            | FaultDetail::SensorFrozen
            | FaultDetail::SensorCountRange => EndReason::Envelope,
            FaultDetail::CommandOutOfRange | FaultDetail::CommandFromTheFuture | FaultDetail::SensorRefused => {
                EndReason::InvalidInput
            }
            FaultDetail::DeadPeer | FaultDetail::LoggerSilent | FaultDetail::DeviceSilent | FaultDetail::NoReading => {
                EndReason::DeadPeer
            }
            // the device is there and says it is broken: not a lost peer
            FaultDetail::DeviceFault | FaultDetail::DeviceWrite | FaultDetail::IoNotActive => EndReason::DeviceFault,
            // everyone is there, just not in time: not a lost peer
            FaultDetail::ControllerLate | FaultDetail::PlantLate | FaultDetail::HostStalled => EndReason::Overrun,
        }
    }

    /// The detail of a wire value.
    pub fn from_wire(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|d| *d as u32 == v)
    }
}

/// The processes of a run. The discriminant is the wire value of `Telemetry::service`,
/// `ServiceInfo::service` and `Ready::service`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u32)]
pub enum ServiceId {
    /// The plant (or DAQ bridge): owner of the sample clock.
    Plant = 1,
    /// The controller.
    Controller = 2,
    /// The trajectory generator.
    Trajectory = 3,
    /// The logger.
    Logger = 4,
}

impl ServiceId {
    /// Every service.
    pub const ALL: [ServiceId; 4] = [ServiceId::Plant, ServiceId::Controller, ServiceId::Trajectory, ServiceId::Logger];

    /// Lower-case name, as in process names, node names and reports.
    pub const fn name(self) -> &'static str {
        match self {
            ServiceId::Plant => "plant",
            ServiceId::Controller => "controller",
            ServiceId::Trajectory => "trajectory",
            ServiceId::Logger => "logger",
        }
    }

    /// The event service this process blocks on.
    pub const fn wake_service(self) -> &'static str {
        match self {
            ServiceId::Plant => crate::names::WAKE_PLANT,
            ServiceId::Controller => crate::names::WAKE_CONTROLLER,
            ServiceId::Trajectory => crate::names::WAKE_TRAJECTORY,
            ServiceId::Logger => crate::names::WAKE_LOGGER,
        }
    }

    /// The service of a wire value.
    pub fn from_wire(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|s| *s as u32 == v)
    }
}

/// Per-tick timing telemetry of one service.
///
/// For the plant: `deadline_mono_ns` is t_k, `wake_mono_ns` when it woke for t_k,
/// `peer_mono_ns` when command k was received (0 on a miss), `compute_ns` the physics
/// time. For the controller and trajectory: `deadline_mono_ns` is 0 and `peer_mono_ns` is
/// the stamp of the message that woke them.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil::Telemetry")]
pub struct Telemetry {
    /// Tick index k.
    pub tick: u64,
    /// [`ServiceId`] of the sender.
    pub service: u32,
    /// Sender-specific status bits ([`plant_status`] for the plant).
    pub status: u32,
    /// Absolute deadline of this tick (plant in real time), else 0.
    pub deadline_mono_ns: u64,
    /// When the service woke for this tick.
    pub wake_mono_ns: u64,
    /// See the type's documentation.
    pub peer_mono_ns: u64,
    /// When the service finished this tick.
    pub done_mono_ns: u64,
    /// Pure computation time of this tick.
    pub compute_ns: u64,
    /// Deadline misses counted so far by the sender.
    pub misses_total: u64,
}

/// Run phase published by the plant (owner of the clock), kept as history for late joiners.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum RunPhase {
    /// All peers present; `t0_mono_ns` is the time of tick 0.
    Running = 1,
    /// The run ended; see [`RunStatus::reason`].
    Finished = 2,
}

/// Why a run ended ([`RunStatus::reason`] on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum EndReason {
    /// Not ended.
    None = 0,
    /// All ticks of the scenario were run.
    Completed = 1,
    /// Interrupted by the user (SIGINT/SIGTERM).
    Interrupted = 2,
    /// Too many consecutive deadline misses (real time) with a peer's process gone, stopped
    /// or unknown, or the watchdog expired (lockstep), or (real time) the logger silent for
    /// `logger.stall_ms`.
    DeadPeer = 3,
    /// A non-finite value in a reading, the plant state or the command.
    NonFinite = 4,
    /// A measurement left the safety envelope (`[safety]`).
    Envelope = 5,
    /// A peer broke the wire contract (a command out of range or for a future tick).
    InvalidInput = 6,
    /// The I/O device reported its own fault (`DEVICE_FAULT`), or the backend failed to
    /// write to it.
    DeviceFault = 7,
    /// Real time: `timing.max_consecutive_misses` deadline misses in a row with every
    /// process alive and running; the fault detail names the late stage.
    Overrun = 8,
}

impl EndReason {
    /// Every reason, in wire order.
    pub const ALL: [EndReason; 9] = [
        EndReason::None,
        EndReason::Completed,
        EndReason::Interrupted,
        EndReason::DeadPeer,
        EndReason::NonFinite,
        EndReason::Envelope,
        EndReason::InvalidInput,
        EndReason::DeviceFault,
        EndReason::Overrun,
    ];

    /// The key written to `summary.json` (`end_reason`).
    pub const fn key(self) -> &'static str {
        match self {
            EndReason::None => "none",
            EndReason::Completed => "completed",
            EndReason::Interrupted => "interrupted",
            EndReason::DeadPeer => "dead_peer",
            EndReason::NonFinite => "non_finite",
            EndReason::Envelope => "envelope",
            EndReason::InvalidInput => "invalid_input",
            EndReason::DeviceFault => "device_fault",
            EndReason::Overrun => "overrun",
        }
    }

    /// A sentence for logs.
    pub const fn describe(self) -> &'static str {
        match self {
            EndReason::None => "not ended",
            EndReason::Completed => "completed",
            EndReason::Interrupted => "interrupted",
            EndReason::DeadPeer => "dead peer (command missing, or the logger silent)",
            EndReason::NonFinite => "non-finite value or controller fault",
            EndReason::Envelope => "safety envelope breached",
            EndReason::InvalidInput => "invalid input from a peer",
            EndReason::DeviceFault => "the I/O device reported a fault, or a write to it failed",
            EndReason::Overrun => "deadline misses in a row with every process alive",
        }
    }

    /// Whether the run ended as asked (all ticks, or stopped by the user).
    pub const fn is_clean(self) -> bool {
        matches!(self, EndReason::Completed | EndReason::Interrupted)
    }

    /// The reason of a wire value.
    pub fn from_wire(v: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|r| *r as u32 == v)
    }
}

/// Lifecycle of a run.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("hil::RunStatus")]
pub struct RunStatus {
    /// [`RunPhase`] value.
    pub phase: u32,
    /// [`EndReason`] value.
    pub reason: u32,
    /// CLOCK_MONOTONIC time of tick 0.
    pub t0_mono_ns: u64,
    /// Sample period T.
    pub period_ns: u64,
    /// Number of ticks the run will have (RUNNING) or had (FINISHED).
    pub ticks: u64,
    /// Deadline misses of the run so far.
    pub deadline_misses: u64,
    /// Valve voltage the plant holds from now on (FINISHED: always 0 V, the safe state).
    pub valve_voltage_v: f64,
}

impl RunStatus {
    /// The phase, `None` for a value this contract does not define.
    pub fn phase(&self) -> Option<RunPhase> {
        match self.phase {
            1 => Some(RunPhase::Running),
            2 => Some(RunPhase::Finished),
            _ => None,
        }
    }
    /// The end reason, `None` for a value this contract does not define.
    pub fn end_reason(&self) -> Option<EndReason> {
        EndReason::from_wire(self.reason)
    }
}

/// A service's announcement that all its ports exist: the start-up barrier. The plant
/// starts the run once every peer it needs has published one (kept as history, so order
/// does not matter).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("hil::Ready")]
pub struct Ready {
    /// [`ServiceId`] of the sender.
    pub service: u32,
    /// Process id.
    pub pid: u32,
    /// CLOCK_MONOTONIC time at which the service became ready (timing only).
    pub published_mono_ns: u64,
}

/// What a service was granted and what its tick loop cost, published once when the loop
/// ends (plant, controller, trajectory), for the logger's summary and `hil bench`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("hil::ServiceInfo")]
pub struct ServiceInfo {
    /// [`ServiceId`] of the sender.
    pub service: u32,
    /// Process id.
    pub pid: u32,
    /// SCHED_FIFO priority granted (0: none).
    pub priority: u32,
    /// CPU pinned to, −1 for none.
    pub cpu: i32,
    /// 1 if mlockall was granted.
    pub lock_memory: u32,
    /// 1 if the process counts its allocations (else `loop_allocations` is 0 and meaningless).
    pub allocations_counted: u32,
    /// Ticks of the loop after start-up (tick 0 excluded).
    pub loop_ticks: u64,
    /// Heap allocations made during those ticks, by any code in the process.
    pub loop_allocations: u64,
    /// Resident set size when tick 0 was done.
    pub resident_bytes_start: u64,
    /// Resident set size at the end of the loop.
    pub resident_bytes_end: u64,
    /// Lockstep: total time the process's sends waited for a full subscriber, in ns.
    pub delivery_wait_ns: u64,
    /// Lockstep: sends that waited past `logger.stall_ms` for a starved subscriber whose
    /// process still ran (and went on waiting).
    pub delivery_long_waits: u64,
}

/// Nothing granted, nothing counted: every field 0 but `cpu`, −1 (not pinned: 0 would
/// name CPU 0).
impl Default for ServiceInfo {
    fn default() -> Self {
        Self {
            service: 0,
            pid: 0,
            priority: 0,
            cpu: -1,
            lock_memory: 0,
            allocations_counted: 0,
            loop_ticks: 0,
            loop_allocations: 0,
            resident_bytes_start: 0,
            resident_bytes_end: 0,
            delivery_wait_ns: 0,
            delivery_long_waits: 0,
        }
    }
}

/// Length of [`TuneAck::reason`].
pub const TUNE_REASON_LEN: usize = 112;

/// Most parameters one [`TuneRequest`] changes (all at one tick).
pub const TUNE_KEYS: usize = 8;
/// Length of a key in a [`TuneRequest`] (`controller.circ.k1`, UTF-8, zero-padded).
pub const TUNE_KEY_LEN: usize = 48;

/// A change of controller parameters of a live run (`hil tune`), applied by the controller
/// at one tick boundary, all keys together. Answered by a [`TuneAck`] with the same
/// `request_id` once applied (or refused).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("hil::TuneRequest")]
pub struct TuneRequest {
    /// Chosen by the sender, echoed in the answer.
    pub request_id: u64,
    /// The tick from which the new values hold (0: the next tick the controller answers); a
    /// tick already answered is refused.
    pub at_tick: u64,
    /// Entries of `keys` and `values` in use (1 ..= [`TUNE_KEYS`]).
    pub count: u32,
    /// Zero.
    pub reserved: u32,
    /// Full scenario keys.
    pub keys: [[u8; TUNE_KEY_LEN]; TUNE_KEYS],
    /// New values, one per key.
    pub values: [f64; TUNE_KEYS],
}

/// A key as the wire carries it (cut at a character boundary to fit).
pub fn tune_key(key: &str) -> [u8; TUNE_KEY_LEN] {
    let mut end = key.len().min(TUNE_KEY_LEN);
    while !key.is_char_boundary(end) {
        end -= 1;
    }
    let mut buf = [0u8; TUNE_KEY_LEN];
    buf[..end].copy_from_slice(&key.as_bytes()[..end]);
    buf
}

/// The text of a wire key.
pub fn tune_key_str(key: &[u8; TUNE_KEY_LEN]) -> &str {
    let n = key.iter().position(|&b| b == 0).unwrap_or(TUNE_KEY_LEN);
    core::str::from_utf8(&key[..n]).unwrap_or("")
}

impl Default for TuneRequest {
    fn default() -> Self {
        Self {
            request_id: 0,
            at_tick: 0,
            count: 0,
            reserved: 0,
            keys: [[0; TUNE_KEY_LEN]; TUNE_KEYS],
            values: [0.0; TUNE_KEYS],
        }
    }
}

impl TuneRequest {
    /// The `(key, value)` pairs in use.
    pub fn entries(&self) -> impl Iterator<Item = (&str, f64)> {
        let n = (self.count as usize).min(TUNE_KEYS);
        self.keys[..n].iter().map(tune_key_str).zip(self.values[..n].iter().copied())
    }
}

/// The controller's answer to a [`TuneRequest`]: accepted with the tick from which the new
/// values held and every key's old and new value, or refused with the reason. The logger
/// records the accepted ones (`params.csv`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("hil::TuneAck")]
pub struct TuneAck {
    /// `request_id` of the request.
    pub request_id: u64,
    /// The first tick computed with the new values (accepted only).
    pub effective_tick: u64,
    /// 1 accepted, 0 refused.
    pub accepted: u32,
    /// Bytes of `reason` in use.
    pub reason_len: u32,
    /// Why it was refused (UTF-8, not terminated).
    pub reason: [u8; TUNE_REASON_LEN],
    /// Entries of `keys`, `old` and `new` in use.
    pub count: u32,
    /// Zero.
    pub reserved: u32,
    /// The keys, as requested.
    pub keys: [[u8; TUNE_KEY_LEN]; TUNE_KEYS],
    /// Each key's value before the change.
    pub old: [f64; TUNE_KEYS],
    /// Each key's value from `effective_tick` on.
    pub new: [f64; TUNE_KEYS],
}

impl Default for TuneAck {
    /// A refusal without a reason.
    fn default() -> Self {
        Self::refused(0, "")
    }
}

impl TuneAck {
    /// A refusal of request `request_id`, `reason` cut to fit.
    pub fn refused(request_id: u64, reason: &str) -> Self {
        let mut end = reason.len().min(TUNE_REASON_LEN);
        while !reason.is_char_boundary(end) {
            end -= 1;
        }
        let mut buf = [0u8; TUNE_REASON_LEN];
        buf[..end].copy_from_slice(&reason.as_bytes()[..end]);
        Self {
            request_id,
            effective_tick: 0,
            accepted: 0,
            reason_len: end as u32,
            reason: buf,
            count: 0,
            reserved: 0,
            keys: [[0; TUNE_KEY_LEN]; TUNE_KEYS],
            old: [0.0; TUNE_KEYS],
            new: [0.0; TUNE_KEYS],
        }
    }

    /// The reason as text.
    pub fn reason(&self) -> &str {
        let n = (self.reason_len as usize).min(TUNE_REASON_LEN);
        core::str::from_utf8(&self.reason[..n]).unwrap_or("")
    }

    /// The `(key, old, new)` triples in use.
    pub fn changes(&self) -> impl Iterator<Item = (&str, f64, f64)> {
        let n = (self.count as usize).min(TUNE_KEYS);
        (0..n).map(move |i| (tune_key_str(&self.keys[i]), self.old[i], self.new[i]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};
    use iceoryx2::prelude::ZeroCopySend;

    #[test]
    fn a_sender_skips_the_notification_only_well_inside_the_peers_poll() {
        let published = 1_000_000;
        assert!(still_polling(published, 50, published + 2_000));
        assert!(still_polling(published, 50, published + 44_999));
        assert!(!still_polling(published, 50, published + 45_000), "the margin before the poll's end");
        assert!(!still_polling(published, 50, published + 90_000));
        assert!(!still_polling(published, 0, published), "0: the peer may be blocked");
        assert!(!still_polling(u64::MAX - 10, 50, u64::MAX - 5), "no overflow");
    }

    /// These numbers are the tables of `interfaces/README.md`; change both together.
    #[test]
    fn layouts_match_the_written_contract() {
        assert_eq!((size_of::<SensorSample>(), align_of::<SensorSample>()), (64, 8));
        assert_eq!(offset_of!(SensorSample, tick), 0);
        assert_eq!(offset_of!(SensorSample, sample_time_ns), 8);
        assert_eq!(offset_of!(SensorSample, position_m), 16);
        assert_eq!(offset_of!(SensorSample, p1_pa), 24);
        assert_eq!(offset_of!(SensorSample, p2_pa), 32);
        assert_eq!(offset_of!(SensorSample, velocity_m_per_s), 40);
        assert_eq!(offset_of!(SensorSample, status), 48);
        assert_eq!(offset_of!(SensorSample, spin_us), 52);
        assert_eq!(offset_of!(SensorSample, published_mono_ns), 56);

        assert_eq!((size_of::<Setpoint>(), align_of::<Setpoint>()), (64, 8));
        assert_eq!(offset_of!(Setpoint, tick), 0);
        assert_eq!(offset_of!(Setpoint, sample_time_ns), 8);
        assert_eq!(offset_of!(Setpoint, position_m), 16);
        assert_eq!(offset_of!(Setpoint, velocity_m_per_s), 24);
        assert_eq!(offset_of!(Setpoint, acceleration_m_per_s2), 32);
        assert_eq!(offset_of!(Setpoint, jerk_m_per_s3), 40);
        assert_eq!(offset_of!(Setpoint, status), 48);
        assert_eq!(offset_of!(Setpoint, reserved), 52);
        assert_eq!(offset_of!(Setpoint, published_mono_ns), 56);

        assert_eq!((size_of::<Command>(), align_of::<Command>()), (48, 8));
        assert_eq!(offset_of!(Command, tick), 0);
        assert_eq!(offset_of!(Command, valve_voltage_v), 8);
        assert_eq!(offset_of!(Command, status), 16);
        assert_eq!(offset_of!(Command, spin_us), 20);
        assert_eq!(offset_of!(Command, compute_ns), 24);
        assert_eq!(offset_of!(Command, sensor_received_mono_ns), 32);
        assert_eq!(offset_of!(Command, published_mono_ns), 40);

        assert_eq!((size_of::<PlantState>(), align_of::<PlantState>()), (64, 8));
        assert_eq!(offset_of!(PlantState, tick), 0);
        assert_eq!(offset_of!(PlantState, sample_time_ns), 8);
        assert_eq!(offset_of!(PlantState, position_m), 16);
        assert_eq!(offset_of!(PlantState, velocity_m_per_s), 24);
        assert_eq!(offset_of!(PlantState, p1_pa), 32);
        assert_eq!(offset_of!(PlantState, p2_pa), 40);
        assert_eq!(offset_of!(PlantState, applied_voltage_v), 48);
        assert_eq!(offset_of!(PlantState, status), 56);
        assert_eq!(offset_of!(PlantState, fault_detail), 60);

        assert_eq!((size_of::<Telemetry>(), align_of::<Telemetry>()), (64, 8));
        assert_eq!(offset_of!(Telemetry, tick), 0);
        assert_eq!(offset_of!(Telemetry, service), 8);
        assert_eq!(offset_of!(Telemetry, status), 12);
        assert_eq!(offset_of!(Telemetry, deadline_mono_ns), 16);
        assert_eq!(offset_of!(Telemetry, wake_mono_ns), 24);
        assert_eq!(offset_of!(Telemetry, peer_mono_ns), 32);
        assert_eq!(offset_of!(Telemetry, done_mono_ns), 40);
        assert_eq!(offset_of!(Telemetry, compute_ns), 48);
        assert_eq!(offset_of!(Telemetry, misses_total), 56);

        assert_eq!((size_of::<RunStatus>(), align_of::<RunStatus>()), (48, 8));
        assert_eq!(offset_of!(RunStatus, phase), 0);
        assert_eq!(offset_of!(RunStatus, reason), 4);
        assert_eq!(offset_of!(RunStatus, t0_mono_ns), 8);
        assert_eq!(offset_of!(RunStatus, period_ns), 16);
        assert_eq!(offset_of!(RunStatus, ticks), 24);
        assert_eq!(offset_of!(RunStatus, deadline_misses), 32);
        assert_eq!(offset_of!(RunStatus, valve_voltage_v), 40);
    }

    #[test]
    fn service_info_layout_matches_the_written_contract() {
        assert_eq!((size_of::<ServiceInfo>(), align_of::<ServiceInfo>()), (72, 8));
        assert_eq!(offset_of!(ServiceInfo, service), 0);
        assert_eq!(offset_of!(ServiceInfo, pid), 4);
        assert_eq!(offset_of!(ServiceInfo, priority), 8);
        assert_eq!(offset_of!(ServiceInfo, cpu), 12);
        assert_eq!(offset_of!(ServiceInfo, lock_memory), 16);
        assert_eq!(offset_of!(ServiceInfo, allocations_counted), 20);
        assert_eq!(offset_of!(ServiceInfo, loop_ticks), 24);
        assert_eq!(offset_of!(ServiceInfo, loop_allocations), 32);
        assert_eq!(offset_of!(ServiceInfo, resident_bytes_start), 40);
        assert_eq!(offset_of!(ServiceInfo, resident_bytes_end), 48);
        assert_eq!(offset_of!(ServiceInfo, delivery_wait_ns), 56);
        assert_eq!(offset_of!(ServiceInfo, delivery_long_waits), 64);
        // SAFETY: `type_name` only reads the name the derive declared; nothing is sent.
        unsafe { assert_eq!(<ServiceInfo as ZeroCopySend>::type_name(), "hil::ServiceInfo") };
    }

    #[test]
    fn ready_layout_and_enums_match_the_written_contract() {
        assert_eq!((size_of::<Ready>(), align_of::<Ready>()), (16, 8));
        assert_eq!(offset_of!(Ready, service), 0);
        assert_eq!(offset_of!(Ready, pid), 4);
        assert_eq!(offset_of!(Ready, published_mono_ns), 8);
        let wire: Vec<u32> = ServiceId::ALL.iter().map(|s| *s as u32).collect();
        assert_eq!(wire, [1, 2, 3, 4]);
        for s in ServiceId::ALL {
            assert_eq!(ServiceId::from_wire(s as u32), Some(s));
        }
        for (i, r) in EndReason::ALL.iter().enumerate() {
            assert_eq!(*r as u32, i as u32);
            assert_eq!(EndReason::from_wire(i as u32), Some(*r));
        }
        assert_eq!(EndReason::from_wire(99), None);
        for d in FaultDetail::ALL {
            assert_eq!(FaultDetail::from_wire(d as u32), Some(d));
        }
        assert_eq!(sensor_status::of_end_stop(EndStop::Upper), sensor_status::END_STOP_HIGH);
        assert_eq!(plant_status::of_end_stop(EndStop::Lower), plant_status::END_STOP_LOW);
        assert_eq!(plant_status::of_end_stop(EndStop::Free) | sensor_status::of_end_stop(EndStop::Free), 0);
    }

    #[test]
    fn tune_layouts_match_the_written_contract() {
        assert_eq!((size_of::<TuneRequest>(), align_of::<TuneRequest>()), (472, 8));
        assert_eq!(offset_of!(TuneRequest, at_tick), 8);
        assert_eq!(offset_of!(TuneRequest, count), 16);
        assert_eq!(offset_of!(TuneRequest, keys), 24);
        assert_eq!(offset_of!(TuneRequest, values), 408);
        assert_eq!((size_of::<TuneAck>(), align_of::<TuneAck>()), (656, 8));
        assert_eq!(offset_of!(TuneAck, reason), 24);
        assert_eq!(offset_of!(TuneAck, count), 136);
        assert_eq!(offset_of!(TuneAck, keys), 144);
        assert_eq!(offset_of!(TuneAck, old), 528);
        assert_eq!(offset_of!(TuneAck, new), 592);
        let a = TuneAck::refused(7, &"é".repeat(100));
        assert_eq!(a.reason().chars().count(), 56, "cut at a character boundary");
    }

    #[test]
    fn type_names_match_the_written_contract() {
        // SAFETY: `type_name` only reads the names the derives declared; nothing is sent.
        unsafe {
            assert_eq!(SensorSample::type_name(), "hil::SensorSample");
            assert_eq!(Setpoint::type_name(), "hil::Setpoint");
            assert_eq!(Command::type_name(), "hil::Command");
            assert_eq!(PlantState::type_name(), "hil::PlantState");
            assert_eq!(Telemetry::type_name(), "hil::Telemetry");
            assert_eq!(RunStatus::type_name(), "hil::RunStatus");
            assert_eq!(Ready::type_name(), "hil::Ready");
        }
    }
}
