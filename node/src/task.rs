//! The contract between the clock owner's loop and its task: what the loop hands a tick
//! ([`Arrival`]), what a tick returns ([`TickResult`]) and the task's decisions
//! ([`ClockTask`], implemented by `hil_plant::PlantCycle` over any I/O backend). The loop
//! knows only this contract, never the plant.
use hil_interfaces::{Command, EndReason, FaultDetail, PlantState, SensorSample};

/// The decisions of one tick of the clock owner (pure; see `hil_plant::PlantCycle`).
pub trait ClockTask {
    /// Reads the sensors at t_k (`published_mono_ns` is stamped by the loop); `None`: no
    /// reading for tick k (a DAQ bridge's lost frame), the tick is completed as a miss.
    fn sample(&mut self, k: u64) -> Option<SensorSample>;
    /// [t_k, t_k + τ_io) with command k−1.
    fn first_segment(&mut self);
    /// Judges command k and finishes the period.
    fn complete(&mut self, arrival: &Arrival) -> TickResult;
    /// A throw-away step for the pre-roll.
    fn rehearse(&self);
    /// Deadline misses so far.
    fn misses(&self) -> u64;
    /// The valve voltage of the safe state.
    fn safe_voltage_v(&self) -> f64;
    /// The device's frames define t_k: the loop does not pace itself (`plant.clock`).
    fn paced_by_device(&self) -> bool {
        false
    }
    /// The end of the run: the valve to its safe state for good (a bridge's last frame).
    fn shutdown(&mut self) {}
    /// The backend's counters for the end-of-run log line, if it has any.
    fn report(&self) -> Option<String> {
        None
    }
}

/// How command k turned out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Arrival {
    /// Command k arrived in time.
    Command(Command),
    /// It did not arrive by t_k + τ_io (real time) or within the watchdog (lockstep).
    /// `plant_late`: the plant itself published sensor k after t_k + τ_io, so the deadline
    /// was unreachable and the miss is not the peer's.
    Missed {
        /// See the variant.
        plant_late: bool,
    },
    /// A sample on the command topic broke the contract (e.g. a tick not yet sampled).
    Invalid(FaultDetail),
    /// A peer the run needs is lost whatever command k was (e.g. the logger silent for
    /// `logger.stall_ms`, see [`LoggerWatch`]): the valve goes to 0 V and the run ends.
    PeerLost(FaultDetail),
}

/// The result of a completed tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickResult {
    /// The true state at t_k and what was applied (for the logger).
    pub state: PlantState,
    /// Set when this tick ends the run (the valve is at 0 V from here on).
    pub end: Option<EndReason>,
}

/// Real time: whether the logger still lives, judged once per tick from its signs of life
/// (its `hil/monitor` snapshots, one every 100 ms) against `logger.stall_ms`. A stalled
/// logger is not fatal at once — its subscriber buffers absorb the stall and what
/// overflows them is counted as lost — but one silent for `stall_ms` is taken for dead.
/// Pure: the caller passes the time and whether a snapshot arrived since the last tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoggerWatch {
    stall_ns: u64,
    last_heard_ns: Option<u64>,
}

impl LoggerWatch {
    /// A watch with `logger.stall_ms`.
    pub fn new(stall_ms: u32) -> Self {
        Self { stall_ns: stall_ms as u64 * 1_000_000, last_heard_ns: None }
    }

    /// One tick at `now_ns`; `heard`: a snapshot arrived since the last call. Silence is
    /// counted from the last snapshot, or from the first call if none came yet. Returns how
    /// long the logger has been silent once that reaches `stall_ms` (the logger is lost).
    pub fn judge(&mut self, now_ns: u64, heard: bool) -> Option<u64> {
        let last = *self.last_heard_ns.get_or_insert(now_ns);
        if heard {
            self.last_heard_ns = Some(now_ns.max(last));
            return None;
        }
        let silent = now_ns.saturating_sub(last);
        (silent >= self.stall_ns).then_some(silent)
    }

    /// The fault a lost logger gives the tick.
    pub const fn fault() -> Arrival {
        Arrival::PeerLost(FaultDetail::LoggerSilent)
    }
}
