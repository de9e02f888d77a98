//! The host's own limit for a scenario's timing: how often a bare timer, woken early as the
//! plant is, wakes too late for the tick's command to make its deadline even with an ideal
//! stack. A command k is due at t_k + τ_io and needs one IPC round trip after the plant's
//! wake-up, so a wake-up later than the *budget* τ_io − (IPC round trip p50) leaves no time
//! for it: the share of such wake-ups is the miss share no stack can beat on this host, and
//! the stack's deadline misses are judged against it (`hil bench`, `scripts/soak.sh`).
use std::process::ExitCode;

use anyhow::Context;
use hil_runtime::RtRequest;
use hil_scenario::{Scenario, ScenarioArgs, WaitStrategy};
use serde::Serialize;

use super::{ipc, stats, timer};

/// The host's limit, measured for one timing (T, τ_io, early wake-up, placement, wait).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HostLimit {
    /// T.
    pub period_us: u32,
    /// τ_io.
    pub io_delay_us: u32,
    /// How early the timer was woken (`timing.wake_early_us`).
    pub wake_early_us: u32,
    /// The paced IPC round trip p50, placed and waited for as the plant and controller are.
    pub ipc_rtt_p50_us: f64,
    /// τ_io − the round trip p50: how late a wake-up may be and still leave time for it.
    pub budget_us: f64,
    /// The timer's wake-ups.
    pub wakes: u64,
    /// Those later than the budget.
    pub late_wakes: u64,
    /// `late_wakes / wakes`.
    pub timer_miss_share: f64,
}

impl HostLimit {
    /// The limit from a timer's wake-up lateness (µs after t_k, woken early) and the round
    /// trip p50 of the same host; `None` without wake-ups.
    pub fn of(
        period_us: u32,
        io_delay_us: u32,
        wake_early_us: u32,
        lateness_us: &[f64],
        rtt_p50_us: f64,
    ) -> Option<Self> {
        let budget_us = io_delay_us as f64 - rtt_p50_us;
        let (late_wakes, timer_miss_share) = miss_share(lateness_us, budget_us)?;
        Some(Self {
            period_us,
            io_delay_us,
            wake_early_us,
            ipc_rtt_p50_us: rtt_p50_us,
            budget_us,
            wakes: lateness_us.len() as u64,
            late_wakes,
            timer_miss_share,
        })
    }

    /// The stack's miss share (deadline misses / ticks) over the timer's. A timer that never
    /// woke too late is counted as one late wake-up of its run: the ratio stays finite, and a
    /// stack with no miss has 0 whatever the timer saw.
    pub fn stack_over_timer(&self, stack_miss_share: f64) -> f64 {
        stack_miss_share / self.timer_miss_share.max(1.0 / self.wakes.max(1) as f64)
    }

    /// One line for a person.
    pub fn line(&self) -> String {
        format!(
            "T {} µs, τ_io {} µs: budget {:.1} µs (τ_io − IPC round trip p50 {:.1} µs); the timer woken {} µs \
             early: {} of {} wake-ups later ({:.3} %)",
            self.period_us,
            self.io_delay_us,
            self.budget_us,
            self.ipc_rtt_p50_us,
            self.wake_early_us,
            self.late_wakes,
            self.wakes,
            100.0 * self.timer_miss_share
        )
    }
}

/// How many of the wake-ups are later than `budget_us`, and their share; `None` when there
/// are none. A budget of zero or less (the round trip alone outlasts τ_io) makes every
/// wake-up too late.
pub fn miss_share(lateness_us: &[f64], budget_us: f64) -> Option<(u64, f64)> {
    if lateness_us.is_empty() {
        return None;
    }
    let late = lateness_us.iter().filter(|&&l| l > budget_us).count() as u64;
    Some((late, late as f64 / lateness_us.len() as f64))
}

/// The plant's real-time request and the controller's CPU in `s`.
fn loop_pair(s: &Scenario) -> (RtRequest, Option<usize>) {
    let r = &s.realtime;
    let cpu = |c: i32| usize::try_from(c).ok();
    (
        RtRequest { priority: r.priority, cpu: cpu(r.cpu_plant), lock_memory: r.lock_memory, background: false },
        cpu(r.cpu_controller),
    )
}

/// Measures the limit for `s`'s timing (T, τ_io, `wake_early_us`, priority, the controller's
/// wait; automatic settings already resolved) over `seconds`: the timer first, placed as the
/// scenario places the plant (the host's limit, not the launcher's choice), then the IPC
/// round trip, placed as the launcher places the loop pair, each for `seconds`.
pub fn measure(s: &Scenario, seconds: f64) -> anyhow::Result<HostLimit> {
    let t = &s.timing;
    let period_ns = t.period_us as u64 * 1000;
    let n = ((seconds * 1e9 / period_ns as f64).round() as u64).max(1);
    let (rt, _) = loop_pair(s);
    let (lateness, _) = timer::timer_baseline(n, rt, t.wake_early_us as u64 * 1000, period_ns);
    let (rt, peer_cpu) = loop_pair(&crate::launch::place_loop_pair(s));
    let (rtt, _) = ipc::ipc_baseline(like_the_loop(ipc::Plan::paced(n, rt, peer_cpu, period_ns), s))?;
    let p50 = stats(&rtt).context("the IPC baseline got no answer")?.p50;
    HostLimit::of(t.period_us, t.io_delay_us, t.wake_early_us, &lateness, p50).context("the timer did not wake")
}

/// `plan` waiting as the loop pair of `s` does: the plant woken `timing.wake_early_us` early;
/// with a spinning controller a spinning pair (the controller's window of ±`spin_us`, the
/// plant polling for the command until t_k + τ_io).
pub fn like_the_loop(plan: ipc::Plan, s: &Scenario) -> ipc::Plan {
    let t = &s.timing;
    let spinning = t.controller_wait == WaitStrategy::Spin;
    ipc::Plan {
        early_ns: t.wake_early_us as u64 * 1000,
        spin_us: if spinning { t.spin_us } else { 0 },
        answer_spin_ns: if spinning { t.io_delay_us as u64 * 1000 } else { 0 },
        ..plan
    }
}

/// Command line of `hil host-limit`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Length of each of the two measurements (timer, IPC round trip) in seconds (0.1 ..= 3600).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Print the figures as one JSON object instead of a line.
    #[arg(long)]
    pub json: bool,
}

/// `hil host-limit`: the host's own miss share for a scenario's timing.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    if !(a.seconds.is_finite() && (0.1..=3600.0).contains(&a.seconds)) {
        return Err(crate::exit::invalid(format!("--seconds {}: allowed 0.1 ..= 3600", a.seconds)));
    }
    let s = a.scenario.load().map_err(|e| crate::exit::invalid(e.to_string()))?;
    let s = super::resolved(&s);
    let h = measure(&s, a.seconds)?;
    if a.json {
        println!("{}", serde_json::to_string(&h)?);
    } else {
        println!("host limit: {}", h.line());
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_share_counts_wake_ups_later_than_the_budget() {
        // budget 100 − 20 = 80 µs: 80 itself still leaves time, 80.5 does not
        let h = HostLimit::of(500, 100, 150, &[0.0, 3.0, 80.0, 80.5, 400.0], 20.0).unwrap();
        assert_eq!((h.budget_us, h.wakes, h.late_wakes), (80.0, 5, 2));
        assert!((h.timer_miss_share - 0.4).abs() < 1e-12);
        assert!((h.stack_over_timer(0.6) - 1.5).abs() < 1e-12);
        assert_eq!(miss_share(&[], 10.0), None);
    }

    #[test]
    fn a_round_trip_longer_than_tau_io_leaves_no_budget() {
        let h = HostLimit::of(100, 20, 50, &[0.0, 0.0], 25.0).unwrap();
        assert!(h.budget_us < 0.0);
        assert_eq!((h.late_wakes, h.timer_miss_share), (2, 1.0));
    }

    #[test]
    fn a_timer_that_never_missed_counts_as_one_late_wake_up() {
        let h = HostLimit::of(500, 100, 150, &[1.0; 1000], 20.0).unwrap();
        assert_eq!(h.timer_miss_share, 0.0);
        // 1 miss in 1000 ticks against 1 in 1000 wake-ups
        assert!((h.stack_over_timer(0.001) - 1.0).abs() < 1e-12);
        assert_eq!(h.stack_over_timer(0.0), 0.0);
    }
}
