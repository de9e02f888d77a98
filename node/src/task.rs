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

/// The stamps of the last miss of a streak that reached `timing.max_consecutive_misses`
/// with every process alive, for [`overrun_cause`] (real time; ns after t_k unless said).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MissStamps {
    /// τ_io: the budget of the tick.
    pub tau_ns: u64,
    /// The plant's wake-up.
    pub plant_wake_late_ns: u64,
    /// Sensor k published.
    pub plant_publish_late_ns: u64,
    /// The controller's answer to that sensor sample, where it was seen at all (the
    /// plant drops a late command unread; the record keeps it).
    pub controller: Option<ControllerStamps>,
}

/// The controller's side of a missed tick, from its command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerStamps {
    /// Tick of the command.
    pub tick: u64,
    /// It woke this long after sensor k was published (`sensor_received_mono_ns` −
    /// the sample's `published_mono_ns`).
    pub woke_after_sensor_ns: u64,
    /// Its control law took this long (`compute_ns`).
    pub compute_ns: u64,
}

/// Why a streak of misses with every process alive happened (pure): a stage that used half
/// of τ_io or more is late. The plant late (it published the sample after half the budget)
/// with the controller on time once it had it: [`FaultDetail::PlantLate`]; the plant late
/// and the controller late too, or not heard from at all: every stage late together,
/// [`FaultDetail::HostStalled`]; the plant on time: [`FaultDetail::ControllerLate`].
pub fn overrun_cause(m: &MissStamps) -> FaultDetail {
    let late = |ns: u64| ns.saturating_mul(2) >= m.tau_ns;
    let controller_late = m.controller.map(|c| late(c.woke_after_sensor_ns.saturating_add(c.compute_ns)));
    match (late(m.plant_publish_late_ns), controller_late) {
        (false, _) => FaultDetail::ControllerLate,
        (true, Some(false)) => FaultDetail::PlantLate,
        (true, _) => FaultDetail::HostStalled,
    }
}

#[cfg(test)]
mod overrun_tests {
    use super::*;

    const US: u64 = 1000;

    fn stamps(publish_us: u64, controller: Option<(u64, u64)>) -> MissStamps {
        MissStamps {
            tau_ns: 100 * US,
            plant_wake_late_ns: publish_us.saturating_sub(2) * US,
            plant_publish_late_ns: publish_us * US,
            controller: controller.map(|(woke, compute)| ControllerStamps {
                tick: 7,
                woke_after_sensor_ns: woke * US,
                compute_ns: compute * US,
            }),
        }
    }

    #[test]
    fn the_late_stage_is_named_from_the_stamps() {
        // the plant on time: the controller, whatever it says of itself or if never heard
        assert_eq!(overrun_cause(&stamps(2, Some((310, 2)))), FaultDetail::ControllerLate);
        assert_eq!(overrun_cause(&stamps(2, Some((5, 120)))), FaultDetail::ControllerLate, "computed long");
        assert_eq!(overrun_cause(&stamps(49, None)), FaultDetail::ControllerLate);
        // the plant used half the budget, the controller was quick once it had the sample
        assert_eq!(overrun_cause(&stamps(50, Some((5, 2)))), FaultDetail::PlantLate);
        assert_eq!(overrun_cause(&stamps(95, Some((40, 2)))), FaultDetail::PlantLate);
        // both late, or the controller not heard from: the host
        assert_eq!(overrun_cause(&stamps(60, Some((48, 2)))), FaultDetail::HostStalled);
        assert_eq!(overrun_cause(&stamps(400, None)), FaultDetail::HostStalled);
        for d in [FaultDetail::ControllerLate, FaultDetail::PlantLate, FaultDetail::HostStalled] {
            assert_eq!(d.end_reason(), hil_interfaces::EndReason::Overrun);
        }
    }
}
