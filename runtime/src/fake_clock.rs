//! A clock that only moves when it is told to: the in-process loop and the loop's unit tests
//! run the real-time schedule on it, instantly and the same way every time.
use crate::Clock;

/// Simulated CLOCK_MONOTONIC: `sleep_until_ns` jumps to the deadline (plus a fixed
/// `lateness_ns`, the timer's wake-up lateness), spinning jumps to it exactly, and nothing
/// else moves it but [`FakeClock::advance`] and the pauses of a busy wait
/// ([`FakeClock::PAUSE_NS`] each).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FakeClock {
    now_ns: u64,
    lateness_ns: u64,
}

impl FakeClock {
    /// What one pause of a busy wait lets pass.
    pub const PAUSE_NS: u64 = 100;

    /// A clock at `now_ns`, waking exactly at its deadlines.
    pub const fn at(now_ns: u64) -> Self {
        Self { now_ns, lateness_ns: 0 }
    }

    /// The same clock, woken `lateness_ns` after each deadline it sleeps to.
    pub const fn with_lateness(self, lateness_ns: u64) -> Self {
        Self { lateness_ns, ..self }
    }

    /// Lets `ns` pass (work that takes time, a stall).
    pub fn advance(&mut self, ns: u64) {
        self.now_ns += ns;
    }

    /// The time now, without a `&mut`.
    pub const fn peek_ns(&self) -> u64 {
        self.now_ns
    }
}

impl Clock for FakeClock {
    #[inline]
    fn now_ns(&mut self) -> u64 {
        self.now_ns
    }
    #[inline]
    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        if deadline_ns > self.now_ns {
            self.now_ns = deadline_ns + self.lateness_ns;
        }
    }
    #[inline]
    fn spin_until_ns(&mut self, deadline_ns: u64) {
        self.now_ns = self.now_ns.max(deadline_ns);
    }
    #[inline]
    fn spin_pause(&mut self) {
        self.now_ns += Self::PAUSE_NS;
    }
}
