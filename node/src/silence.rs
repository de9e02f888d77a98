//! Whether the plant still lives, as a woken service judges it at each of its wake-ups:
//! silent for the limit (`timing.plant_silence_ms` in real time) it is dead. Pure: the
//! caller passes the time and whether the plant gave a sign of life since the last call.
//!
//! **A stall of the judge is no evidence.** On a shared or virtual host the whole machine
//! can stop for tens of milliseconds (seen: 54 ms in a 10-minute soak). The plant is then
//! silent, but so was the judge: what it measures is its own absence. So a wake-up that
//! comes more than [`PlantSilence::stall_ns`] (half the limit) after the judge's previous
//! one does not judge: it restarts the count from now. A plant that really died meanwhile
//! is still named, one limit after the judge is back. The judge's own wake-ups must then
//! come at most every half limit: [`PlantSilence::poll_ns`] (a quarter of the limit) is the
//! longest a caller may block between two calls.

/// What the judge's host says of the plant's process, asked only once the silence passed
/// the limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    /// The process exists and is not stopped: it may be starved of CPU (a loaded host).
    Alive,
    /// The process is gone (or a zombie).
    Gone,
    /// The process is stopped (SIGSTOP, a debugger).
    Stopped,
    /// Not known (no pid announced, or not readable).
    Unknown,
}

/// A plant silent past the limit whose process still runs is starved, not dead, until it has
/// been silent this many limits (1 s at the default 50 ms).
pub const ALIVE_SILENCE_FACTOR: u64 = 20;

/// What a silence past the limit means in real time, given the plant's [`Liveness`]: dead
/// at once when its process is gone, stopped or unknown; when it still runs, only after
/// [`ALIVE_SILENCE_FACTOR`] limits (it is then hung, or starved beyond use: a real-time run
/// has no use for a plant that far behind).
pub fn silence_is_death(silent_ns: u64, limit_ns: u64, liveness: Liveness) -> bool {
    match liveness {
        Liveness::Alive => silent_ns > limit_ns.saturating_mul(ALIVE_SILENCE_FACTOR),
        Liveness::Gone | Liveness::Stopped | Liveness::Unknown => silent_ns > limit_ns,
    }
}

/// The same judgement in lockstep (the plant for a woken service, the controller and its
/// peers for the plant's watchdog): lost at once when the process is gone, stopped or
/// unknown; one that still runs is starved of CPU — a busy host, or a lossless send held
/// back by a starved logger — and waited for, up to [`ALIVE_SILENCE_FACTOR`] limits (40 s
/// at the default 2 s watchdog): past that it is hung (a deadlock, a dead disk), and a run
/// that waited on for ever would record no fault at all.
pub fn lockstep_silence_is_death(silent_ns: u64, limit_ns: u64, liveness: Liveness) -> bool {
    silence_is_death(silent_ns, limit_ns, liveness)
}

/// The silence judge of one woken service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlantSilence {
    limit_ns: u64,
    last_sign_ns: u64,
    last_call_ns: u64,
}

impl PlantSilence {
    /// A judge with the silence limit, counting from `now_ns`.
    pub fn new(limit_ns: u64, now_ns: u64) -> Self {
        Self { limit_ns, last_sign_ns: now_ns, last_call_ns: now_ns }
    }

    /// A gap between two calls longer than this means the judge itself was not running.
    pub fn stall_ns(&self) -> u64 {
        self.limit_ns / 2
    }

    /// The longest a caller should block between two calls.
    pub fn poll_ns(&self) -> u64 {
        self.limit_ns / 4
    }

    /// One wake-up at `now_ns`; `heard`: a tick (or pre-roll slot) came since the last call.
    /// Returns the silence once it passes the limit: the plant is dead.
    pub fn judge(&mut self, now_ns: u64, heard: bool) -> Option<u64> {
        let stalled = now_ns.saturating_sub(self.last_call_ns) > self.stall_ns();
        self.last_call_ns = self.last_call_ns.max(now_ns);
        if heard || stalled {
            self.last_sign_ns = self.last_sign_ns.max(now_ns);
            return None;
        }
        let silent = now_ns.saturating_sub(self.last_sign_ns);
        (silent > self.limit_ns).then_some(silent)
    }

    /// Restarts the count at `now_ns` (e.g. when the run is announced RUNNING).
    pub fn restart(&mut self, now_ns: u64) {
        self.last_sign_ns = self.last_sign_ns.max(now_ns);
        self.last_call_ns = self.last_call_ns.max(now_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    const MS: u64 = 1_000_000;

    #[test]
    fn a_plant_silent_for_the_limit_is_dead_when_the_judge_was_awake_throughout() {
        let mut s = PlantSilence::new(50 * MS, 0);
        assert_eq!((s.stall_ns(), s.poll_ns()), (25 * MS, 12 * MS + MS / 2));
        // ticks every 0.5 ms: alive
        for i in 0..1000 {
            assert_eq!(s.judge(i * MS / 2, true), None);
        }
        // the plant dies after 499.5 ms; the judge wakes every 12.5 ms (its poll)
        let died = 999 * MS / 2;
        let mut t = died;
        let found = loop {
            t += s.poll_ns();
            if let Some(silent) = s.judge(t, false) {
                break (t, silent);
            }
        };
        assert_eq!(found, (died + 62 * MS + MS / 2, 62 * MS + MS / 2), "5 polls of 12.5 ms");
        assert!(found.0 - died <= 50 * MS + s.poll_ns(), "named within limit + one poll");
    }

    #[test]
    fn a_silent_plant_that_still_runs_is_starved_until_twenty_limits() {
        let limit = 50 * MS;
        for l in [Liveness::Gone, Liveness::Stopped, Liveness::Unknown] {
            assert!(!silence_is_death(50 * MS, limit, l));
            assert!(silence_is_death(51 * MS, limit, l), "{l:?}");
        }
        assert!(!silence_is_death(51 * MS, limit, Liveness::Alive), "a loaded host");
        assert!(!silence_is_death(1000 * MS, limit, Liveness::Alive));
        assert!(silence_is_death(1001 * MS, limit, Liveness::Alive), "hung");
        // lockstep: the same rule
        for l in [Liveness::Gone, Liveness::Stopped, Liveness::Unknown] {
            assert!(!lockstep_silence_is_death(50 * MS, limit, l));
            assert!(lockstep_silence_is_death(51 * MS, limit, l), "{l:?}");
        }
        assert!(!lockstep_silence_is_death(1000 * MS, limit, Liveness::Alive), "starved");
        assert!(lockstep_silence_is_death(1001 * MS, limit, Liveness::Alive), "hung");
    }

    #[test]
    fn a_host_stall_that_stopped_the_judge_too_is_not_a_death() {
        // the soak's case: the whole host stops for 54 ms, then the ticks resume
        let mut s = PlantSilence::new(50 * MS, 0);
        assert_eq!(s.judge(100 * MS, true), None);
        assert_eq!(s.judge(154 * MS, false), None, "the judge's own 54 ms absence");
        assert_eq!(s.judge(154 * MS + MS / 2, true), None);
        // a plant that died during the stall is still named, one limit after the judge is back
        let mut s = PlantSilence::new(50 * MS, 0);
        assert_eq!(s.judge(100 * MS, true), None);
        assert_eq!(s.judge(200 * MS, false), None, "stalled 100 ms: restart the count");
        let mut t = 200 * MS;
        while s.judge(t, false).is_none() {
            t += 10 * MS;
            assert!(t <= 260 * MS, "named");
        }
        assert_eq!(t, 260 * MS);
    }

    #[test]
    fn a_judge_that_never_stalls_and_never_hears_names_the_silence_at_once_past_the_limit() {
        let mut s = PlantSilence::new(40 * MS, 5 * MS);
        for t in [10, 20, 30, 40] {
            assert_eq!(s.judge(t * MS, false), None, "{t}");
        }
        assert_eq!(s.judge(45 * MS, false), None, "exactly the limit is not past it");
        assert_eq!(s.judge(46 * MS, false), Some(41 * MS));
        // clock reads that go backwards (another thread's stamp) neither stall nor revive
        let mut s = PlantSilence::new(40 * MS, 100 * MS);
        assert_eq!(s.judge(90 * MS, false), None);
        assert_eq!(s.judge(120 * MS, false), None);
        assert_eq!(s.judge(140 * MS, false), None);
        assert_eq!(s.judge(141 * MS, false), Some(41 * MS));
        // restart (RUNNING) counts from then
        let mut s = PlantSilence::new(40 * MS, 0);
        s.restart(30 * MS);
        assert_eq!(s.judge(50 * MS, false), None);
        assert_eq!(s.judge(70 * MS, false), None);
        assert_eq!(s.judge(71 * MS, false), Some(41 * MS));
    }
}
