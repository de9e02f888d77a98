//! When the clock owner wakes the two services off the loop's critical path: the trajectory
//! (which works ahead) and the logger (which only records). Pure: the caller passes the tick
//! and the time.
//!
//! Every wake-up costs a follower a few µs of CPU beside its work (the system calls of the
//! wait, the drain of its subscribers), so neither is woken after every tick. The
//! trajectory is woken when the setpoints it published last run under half its lead, in
//! both modes. In real time the logger is woken once per [`REALTIME_LOG_GAP_NS`] (whole
//! ticks): its figures stay live, and at T = 100 µs the two followers' wake-ups no longer
//! take the share of the CPUs that, beside a spinning loop pair at SCHED_FIFO, tripped the
//! kernel's RT throttling (a FIFO process stopped for up to 50 ms: a run ended as overrun).
//! In lockstep, where every wake-up also costs the loop a core it needs for its own round
//! trip, the logger is woken every [`LOCKSTEP_LOG_BATCH`] ticks or [`LOCKSTEP_LOG_GAP_NS`],
//! whichever comes first (back-pressure keeps it lossless if it still falls behind).
use hil_interfaces::{LOCKSTEP_LOG_BATCH, LOCKSTEP_LOG_GAP_NS};

/// Real time: the logger is woken at least this often, in whole ticks (every 2 ticks at
/// 2 kHz, every 10 at 10 kHz); far inside its buffers ([`hil_interfaces::LOG_TICK_BUFFER`]
/// samples per topic) and its hand-off and flush intervals.
pub const REALTIME_LOG_GAP_NS: u64 = 1_000_000;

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
    /// Both woken after every tick.
    pub fn every_tick() -> Self {
        Self { trajectory_every: 1, logger_every: 1, logger_gap_ns: 0, trajectory_last: None, logger_last: None }
    }

    /// Real time at period `period_ns`, with a trajectory lead of `lead_ticks`. Neither is
    /// woken less often than every [`REALTIME_LOG_GAP_NS`]: at slow periods (T ≥ 1 ms) both
    /// after every tick, as their judges of the plant's silence expect.
    pub fn realtime(lead_ticks: u64, period_ns: u64) -> Self {
        let per_gap = (REALTIME_LOG_GAP_NS / period_ns.max(1)).max(1);
        Self {
            trajectory_every: (lead_ticks / 2).clamp(1, per_gap),
            logger_every: per_gap,
            // real-time ticks are T apart: the tick count alone keeps the gap
            logger_gap_ns: u64::MAX,
            ..Self::every_tick()
        }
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
    fn every_tick_wakes_both_after_every_tick() {
        let mut s = FollowerSchedule::every_tick();
        for k in 0..100 {
            assert_eq!(s.after_tick(k, k * 500_000), Followers { trajectory: true, logger: true });
        }
    }

    #[test]
    fn real_time_wakes_the_trajectory_at_half_its_lead_and_the_logger_once_a_millisecond() {
        let woken = |lead: u64, period_ns: u64| {
            let mut s = FollowerSchedule::realtime(lead, period_ns);
            let (mut trajectory, mut logger) = (vec![], vec![]);
            for k in 0..40 {
                let f = s.after_tick(k, k * period_ns);
                if f.trajectory {
                    trajectory.push(k);
                }
                if f.logger {
                    logger.push(k);
                }
            }
            (trajectory, logger)
        };
        // 10 kHz, the default lead of 4
        let (trajectory, logger) = woken(4, 100_000);
        assert_eq!(trajectory, (0..40).step_by(2).collect::<Vec<_>>());
        assert_eq!(logger, vec![0, 10, 20, 30]);
        // 2 kHz: every other tick; a lead of 1 and a period past a millisecond: every tick
        assert_eq!(woken(4, 500_000).1, (0..40).step_by(2).collect::<Vec<_>>());
        assert_eq!(woken(1, 2_000_000), ((0..40).collect::<Vec<_>>(), (0..40).collect::<Vec<_>>()));
        assert_eq!(woken(16, 2_000_000).0, (0..40).collect::<Vec<_>>(), "slow: every tick, whatever the lead");
        assert_eq!(woken(16, 250_000).0, (0..40).step_by(4).collect::<Vec<_>>(), "at most a millisecond apart");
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
