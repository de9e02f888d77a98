//! When the clock owner wakes the two services off the loop's critical path: the trajectory
//! (which works ahead) and the logger (which only records). Pure: the caller passes the tick
//! and the time.
//!
//! In real time both are woken after every tick: the lead is a few ticks and the logger's
//! figures are live. In lockstep every wake-up costs the loop a system call and, on a small
//! host, a core it needs for its own round trip, so the trajectory is woken only when the
//! setpoints it published last run under half its lead, and the logger every
//! [`LOCKSTEP_LOG_BATCH`] ticks or [`LOCKSTEP_LOG_GAP_NS`], whichever comes first
//! (back-pressure keeps it lossless if it still falls behind).
use hil_interfaces::{LOCKSTEP_LOG_BATCH, LOCKSTEP_LOG_GAP_NS};

/// Whom to wake after a tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Followers {
    /// Wake the trajectory.
    pub trajectory: bool,
    /// Wake the logger.
    pub logger: bool,
}

/// The wake-up schedule of the followers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FollowerSchedule {
    trajectory_every: u64,
    logger_every: u64,
    logger_gap_ns: u64,
    trajectory_last: Option<u64>,
    logger_last: Option<(u64, u64)>,
}

impl FollowerSchedule {
    /// Both woken after every tick (real time).
    pub fn every_tick() -> Self {
        Self { trajectory_every: 1, logger_every: 1, logger_gap_ns: 0, trajectory_last: None, logger_last: None }
    }

    /// Lockstep with a trajectory lead of `lead_ticks`.
    pub fn lockstep(lead_ticks: u64) -> Self {
        Self {
            trajectory_every: (lead_ticks / 2).max(1),
            logger_every: LOCKSTEP_LOG_BATCH,
            logger_gap_ns: LOCKSTEP_LOG_GAP_NS,
            ..Self::every_tick()
        }
    }

    /// Tick `k` is complete at `now_ns`: whom to wake.
    #[inline]
    pub fn after_tick(&mut self, k: u64, now_ns: u64) -> Followers {
        let trajectory = self.trajectory_last.is_none_or(|j| k >= j + self.trajectory_every);
        if trajectory {
            self.trajectory_last = Some(k);
        }
        let logger = self
            .logger_last
            .is_none_or(|(j, t)| k >= j + self.logger_every || now_ns.saturating_sub(t) >= self.logger_gap_ns);
        if logger {
            self.logger_last = Some((k, now_ns));
        }
        Followers { trajectory, logger }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn real_time_wakes_both_after_every_tick() {
        let mut s = FollowerSchedule::every_tick();
        for k in 0..100 {
            assert_eq!(s.after_tick(k, k * 500_000), Followers { trajectory: true, logger: true });
        }
    }

    #[test]
    fn lockstep_wakes_the_trajectory_at_half_its_lead() {
        let mut s = FollowerSchedule::lockstep(256);
        let woken: Vec<u64> = (0..1000).filter(|&k| s.after_tick(k, 0).trajectory).collect();
        assert_eq!(woken, vec![0, 128, 256, 384, 512, 640, 768, 896]);
        // a lead of 1 wakes it every tick: the setpoint of the next tick is always due
        let mut s = FollowerSchedule::lockstep(1);
        assert!((0..50).all(|k| s.after_tick(k, 0).trajectory));
    }

    #[test]
    fn lockstep_wakes_the_logger_per_batch_or_after_the_gap() {
        let mut s = FollowerSchedule::lockstep(256);
        // fast: 1 µs per tick, the batch decides
        let woken: Vec<u64> = (0..3000).filter(|&k| s.after_tick(k, k * 1000).logger).collect();
        assert_eq!(woken, vec![0, LOCKSTEP_LOG_BATCH, 2 * LOCKSTEP_LOG_BATCH]);
        // slow: 1 ms per tick, the time gap decides
        let mut s = FollowerSchedule::lockstep(256);
        let per_ms = LOCKSTEP_LOG_GAP_NS / 1_000_000;
        let woken: Vec<u64> = (0..100).filter(|&k| s.after_tick(k, k * 1_000_000).logger).collect();
        assert_eq!(woken, (0..100).step_by(per_ms as usize).collect::<Vec<_>>());
    }
}
