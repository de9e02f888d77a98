//! The loop's own parameter blocks: the pacing mode (`run.mode`), the timing contract
//! (`[timing]`, `interfaces/README.md`) and the OS settings (`[realtime]`). They are
//! declared here, beside the loop that obeys them; the scenario file carries them and the
//! scenario crate validates them with the rest.
use serde::{Deserialize, Serialize};

/// How the plant paces the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Absolute-deadline pacing at T on CLOCK_MONOTONIC.
    #[default]
    Realtime,
    /// The plant advances as soon as command k has arrived (watchdog still applies).
    Lockstep,
}

impl Mode {
    /// Lower-case name as in the TOML.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Realtime => "realtime",
            Mode::Lockstep => "lockstep",
        }
    }
}

/// `[timing]`: the timing contract of `interfaces/README.md`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimingParams {
    /// Sample period T.
    pub period_us: u32,
    /// τ_io: command k is applied at t_k + τ_io.
    pub io_delay_us: u32,
    /// Ticks the trajectory publishes ahead of the plant's tick.
    pub setpoint_lead_ticks: u32,
    /// Real time: this many consecutive deadline misses end the run at 0 V (a dead peer, or
    /// an overrun with every process alive). `"auto"` (the default, [`MISSES_AUTO`]): as
    /// many as span [`AUTO_MISS_HOLD_US`], at least [`AUTO_MISSES_AT_LEAST`]
    /// ([`TimingParams::misses_limit`]).
    #[serde(with = "misses_serde")]
    pub max_consecutive_misses: u32,
    /// Lockstep: longest wait for command k before the peer is declared dead; also how long
    /// the other services wait for a tick before they take the plant for dead.
    pub watchdog_ms: u32,
    /// Real time: how long the controller, trajectory and logger wait for a sign of life
    /// from the plant (a tick, a pre-roll slot) before they take it for dead and stop.
    pub plant_silence_ms: u32,
    /// Longest wait for all peers to appear before tick 0.
    pub startup_timeout_ms: u32,
    /// Real time: time between the start announcement and tick 0.
    pub start_delay_ms: u32,
    /// Real time: how the controller waits for sensor sample k: `block` on its iceoryx2
    /// listener, or `spin` — block until `spin_us` before the sample is due, then poll for at
    /// most 2·`spin_us`, then block again. Never an unbounded spin. `auto` (the default):
    /// `spin` when T ≤ [`AUTO_SPIN_PERIOD_US`] (a blocking wake-up's latency is then a large
    /// share of τ_io), with `spin_us` at most T/4, else `block`; the launcher records the
    /// choice. (Lockstep: see `lockstep_wait`.)
    pub controller_wait: WaitStrategy,
    /// Half-width of the spin window of `controller_wait = "spin"` (real time); the longest
    /// poll before blocking with `lockstep_wait = "spin"`.
    pub spin_us: u32,
    /// Real time: the clock owner sleeps to t_k − `wake_early_us` and spins on the clock to
    /// t_k, so the kernel timer's wake-up lateness below this is absorbed; costs
    /// `wake_early_us`/T of one CPU (0 = sleep to t_k itself).
    pub wake_early_us: u32,
    /// Lockstep: setpoints the trajectory works ahead of the plant's tick. It is woken only
    /// when its lead falls under half of this, so it stays off the loop's critical path.
    /// Default the largest, 512: each wake-up still costs the loop a pause (the trajectory
    /// runs when the loop leaves it a CPU), so fewer are faster — measured here, lockstep
    /// +5 % blocking and +2 % spinning against 256.
    pub lockstep_lead_ticks: u32,
    /// Lockstep: how the plant and controller wait for each other: `block` on their
    /// iceoryx2 listeners, or `spin` — poll the subscriber for up to `spin_us` (yielding the
    /// CPU every 64 polls), then block. Results are bit-identical either way.
    pub lockstep_wait: WaitStrategy,
}

/// See [`TimingParams::controller_wait`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum WaitStrategy {
    /// Block on the listener.
    #[default]
    Block,
    /// Bounded spin around the expected arrival, then block.
    Spin,
    /// `timing.controller_wait` only: chosen from T when the run starts ([`TimingParams::controller_wait`]).
    Auto,
}

impl WaitStrategy {
    /// Lower-case name as in the TOML.
    pub fn as_str(self) -> &'static str {
        match self {
            WaitStrategy::Block => "block",
            WaitStrategy::Spin => "spin",
            WaitStrategy::Auto => "auto",
        }
    }
}

/// `timing.controller_wait = "auto"` spins at this period and below: at T = 100 µs a
/// blocking controller missed 16.7 % of its deadlines in `hil bench` (τ_io = 20 µs).
pub const AUTO_SPIN_PERIOD_US: u32 = 200;

/// `timing.max_consecutive_misses = "auto"` as the field holds it ([`TimingParams::misses_limit`]
/// reads it).
pub const MISSES_AUTO: u32 = u32::MAX;

/// How long the valve may hold a stale command with `timing.max_consecutive_misses =
/// "auto"`: 10 ms, 20 ticks at 2 kHz and 100 at 10 kHz, never fewer than
/// [`AUTO_MISSES_AT_LEAST`]. A limit in ticks made the same host stall of 2 ms end a 10 kHz
/// run as an overrun that a 2 kHz run rides out; what the valve's holding risks is a
/// matter of time.
pub const AUTO_MISS_HOLD_US: u32 = 10_000;

/// The fewest consecutive misses `"auto"` allows: the limit of every period before it
/// depended on T, so a slow loop (T ≥ 500 µs) keeps it.
pub const AUTO_MISSES_AT_LEAST: u32 = 20;

impl TimingParams {
    /// Consecutive misses that end a real-time run: the number, or for `"auto"` the ticks
    /// that span [`AUTO_MISS_HOLD_US`], at least [`AUTO_MISSES_AT_LEAST`].
    pub fn misses_limit(&self) -> u32 {
        if self.max_consecutive_misses == MISSES_AUTO {
            AUTO_MISS_HOLD_US.div_ceil(self.period_us.max(1)).max(AUTO_MISSES_AT_LEAST)
        } else {
            self.max_consecutive_misses
        }
    }
}

/// `realtime.priority = "auto"` as the field holds it until the run resolves it (a plain
/// number keeps every reader of the field simple; it never reaches the OS: see
/// [`RealtimeParams::fifo_priority`]).
pub const PRIORITY_AUTO: u32 = u32::MAX;

/// The SCHED_FIFO priority `realtime.priority = "auto"` gives the loop pair where the host
/// permits it (real time only).
pub const AUTO_FIFO_PRIORITY: u32 = 80;

impl Default for TimingParams {
    fn default() -> Self {
        Self {
            period_us: 500,
            io_delay_us: 100,
            setpoint_lead_ticks: 4,
            max_consecutive_misses: MISSES_AUTO,
            watchdog_ms: 2000,
            plant_silence_ms: 50,
            startup_timeout_ms: 10000,
            start_delay_ms: 50,
            controller_wait: WaitStrategy::Auto,
            spin_us: 50,
            wake_early_us: 150,
            lockstep_lead_ticks: 512,
            lockstep_wait: WaitStrategy::Block,
        }
    }
}

impl TimingParams {
    /// T in seconds.
    pub fn period_s(&self) -> f64 {
        self.period_us as f64 * 1e-6
    }
    /// τ_io in seconds.
    pub fn io_delay_s(&self) -> f64 {
        self.io_delay_us as f64 * 1e-6
    }
    /// T in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        self.period_us as u64 * 1000
    }
}

/// `[realtime]`: OS settings of every service (each falls back with one warning).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeParams {
    /// SCHED_FIFO priority 1–99 for the plant and controller (the trajectory and logger
    /// get one less); 0 leaves the default scheduler. `"auto"` (the default,
    /// [`PRIORITY_AUTO`]): [`AUTO_FIFO_PRIORITY`] in real time where the host permits
    /// SCHED_FIFO, else 0 with one warning; 0 in lockstep (it has no deadlines, and FIFO
    /// there only starves the rest of the host). The launcher records the number it chose.
    #[serde(with = "priority_serde")]
    pub priority: u32,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` in every service.
    pub lock_memory: bool,
    /// CPU of the plant, −1 for no pinning.
    pub cpu_plant: i32,
    /// CPU of the controller, −1 for no pinning.
    pub cpu_controller: i32,
    /// CPU of the trajectory, −1 for no pinning.
    pub cpu_trajectory: i32,
    /// CPU of the logger, −1 for no pinning.
    pub cpu_logger: i32,
}

impl Default for RealtimeParams {
    fn default() -> Self {
        Self {
            priority: PRIORITY_AUTO,
            lock_memory: false,
            cpu_plant: -1,
            cpu_controller: -1,
            cpu_trajectory: -1,
            cpu_logger: -1,
        }
    }
}

impl RealtimeParams {
    /// The SCHED_FIFO priority to ask the OS for: the number, or 0 while still `"auto"`
    /// (resolved by the launcher, or by a service started by hand, before any process asks).
    pub fn fifo_priority(&self) -> u32 {
        if self.priority == PRIORITY_AUTO {
            0
        } else {
            self.priority
        }
    }
}

/// A `u32` key that may also be the string `"auto"`, held as `u32::MAX`
/// ([`PRIORITY_AUTO`], [`MISSES_AUTO`]).
mod number_or_auto {
    use serde::{Deserialize, Deserializer, Serializer};

    const AUTO: u32 = u32::MAX;

    pub fn serialize<S: Serializer>(v: &u32, s: S) -> Result<S::Ok, S::Error> {
        if *v == AUTO {
            s.serialize_str("auto")
        } else {
            s.serialize_u32(*v)
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Raw {
        Number(i64),
        Word(String),
    }

    /// The value, or an error saying `expected` (the allowed numbers).
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D, expected: &str) -> Result<u32, D::Error> {
        let bad = || serde::de::Error::custom(format!("expected {expected} or \"auto\""));
        match Raw::deserialize(d).map_err(|_| bad())? {
            Raw::Number(n) => u32::try_from(n).ok().filter(|&n| n != AUTO).ok_or_else(bad),
            Raw::Word(w) if w == "auto" => Ok(AUTO),
            Raw::Word(_) => Err(bad()),
        }
    }
}

/// `realtime.priority`: an integer, or the string `"auto"` ([`PRIORITY_AUTO`]).
mod priority_serde {
    pub use super::number_or_auto::serialize;

    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
        super::number_or_auto::deserialize(d, "an integer 0 ..= 99 (0 = no SCHED_FIFO)")
    }
}

/// `timing.max_consecutive_misses`: an integer, or the string `"auto"` ([`MISSES_AUTO`]).
mod misses_serde {
    pub use super::number_or_auto::serialize;

    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
        super::number_or_auto::deserialize(d, "an integer 1 ..= 100000 (ticks)")
    }
}

/// What the harness needs of a scenario: the mode, the timing contract, the OS settings and
/// how long a stalled logger is waited for (`logger.stall_ms`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunSettings {
    /// `run.mode`.
    pub mode: Mode,
    /// `[timing]`.
    pub timing: TimingParams,
    /// `[realtime]`.
    pub realtime: RealtimeParams,
    /// `logger.stall_ms`.
    pub logger_stall_ms: u32,
    /// Ticks of the run (`run.duration_s` / T).
    pub ticks: u64,
}
