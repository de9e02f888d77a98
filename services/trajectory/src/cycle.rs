//! Which setpoints the trajectory publishes when: the plan of the trajectory process, pure.
//!
//! The trajectory keeps setpoints k … k + lead published ahead of the newest sensor tick k
//! it has seen, so the controller finds setpoint k waiting when sample k wakes it. On the
//! run's start it publishes 0 … lead. Every setpoint is the generator at exactly t = k·T.
use core::ops::Range;

use hil_interfaces::{setpoint_status, ServiceId, Setpoint, Telemetry};

use crate::SetpointState;

/// The publishing plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SetpointPlan {
    lead: u64,
    ticks: u64,
    next: u64,
    horizon: Option<u64>,
}

impl SetpointPlan {
    /// A plan for a run of `ticks` ticks, `lead` setpoints ahead.
    pub fn new(lead: u64, ticks: u64) -> Self {
        Self { lead, ticks, next: 0, horizon: None }
    }
    /// The run started: setpoints 0 … lead are due.
    pub fn on_running(&mut self) {
        self.horizon = Some(self.horizon.unwrap_or(0).max(self.lead));
    }
    /// The plant reached tick `k`: setpoints up to k + lead are due.
    pub fn on_tick(&mut self, k: u64) {
        self.horizon = Some(self.horizon.unwrap_or(0).max(k + self.lead));
    }
    /// The ticks to generate now (empty when nothing is due); marks them done.
    pub fn take_due(&mut self) -> Range<u64> {
        let Some(h) = self.horizon else { return 0..0 };
        let end = (h + 1).min(self.ticks).max(self.next);
        let due = self.next..end;
        self.next = end;
        due
    }
    /// The first tick not yet generated (a retarget takes effect from it).
    pub fn next_tick(&self) -> u64 {
        self.next
    }
    /// The wire setpoint of tick `k` (`published_mono_ns` left for the caller).
    pub fn setpoint(&self, k: u64, x: &SetpointState, period_ns: u64) -> Setpoint {
        Setpoint {
            tick: k,
            sample_time_ns: k * period_ns,
            position_m: x.position_m,
            velocity_m_per_s: x.velocity_m_per_s,
            acceleration_m_per_s2: x.acceleration_m_per_s2,
            jerk_m_per_s3: x.jerk_m_per_s3,
            status: if k + 1 == self.ticks { setpoint_status::FINISHED } else { 0 },
            reserved: 0,
            published_mono_ns: 0,
        }
    }
}

/// The trajectory's telemetry of one batch of setpoints starting at `first`.
pub fn batch_telemetry(first: u64, woke_ns: u64, compute_ns: u64, done_ns: u64) -> Telemetry {
    Telemetry {
        tick: first,
        service: ServiceId::Trajectory as u32,
        status: 0,
        deadline_mono_ns: 0,
        wake_mono_ns: woke_ns,
        peer_mono_ns: 0,
        done_mono_ns: done_ns,
        compute_ns,
        misses_total: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plan_stays_lead_ahead_and_stops_at_the_last_tick() {
        let mut p = SetpointPlan::new(4, 10);
        assert_eq!(p.take_due(), 0..0, "nothing before the run starts");
        p.on_running();
        assert_eq!(p.take_due(), 0..5);
        assert_eq!(p.take_due(), 5..5);
        p.on_tick(0);
        assert_eq!(p.take_due(), 5..5, "0 + 4 already published");
        p.on_tick(2);
        assert_eq!(p.take_due(), 5..7);
        p.on_tick(1);
        assert_eq!(p.take_due(), 7..7, "an old tick changes nothing");
        p.on_tick(9);
        assert_eq!(p.take_due(), 7..10);
        assert_eq!(p.next_tick(), 10);
        let sp = p.setpoint(9, &SetpointState::default(), 500_000);
        assert_eq!((sp.sample_time_ns, sp.status), (4_500_000, setpoint_status::FINISHED));
        assert_eq!(p.setpoint(8, &SetpointState::default(), 500_000).status, 0);
    }
}
