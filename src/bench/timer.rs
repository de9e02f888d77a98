//! The in-process baselines: the timer (this host's wake-up limit) and the compute limit (the
//! cores stepped in one thread, no IPC).
use hil_runtime::{apply_realtime, monotonic_ns, sleep_until_ns, RtRequest};
use hil_scenario::Scenario;

use super::PERIOD_NS;

/// A bare loop on absolute deadlines of T: each wake-up's lateness in µs, and what the thread
/// was granted.
pub fn timer_baseline(n: u64, rt: RtRequest) -> (Vec<f64>, (u32, Option<usize>, bool)) {
    std::thread::spawn(move || {
        let g = apply_realtime("bench timer", rt);
        let t0 = monotonic_ns() + 20_000_000;
        let mut late = Vec::with_capacity(n as usize);
        for k in 0..n {
            let d = t0 + k * PERIOD_NS;
            sleep_until_ns(d);
            late.push((monotonic_ns() - d) as f64 / 1000.0);
        }
        (late, g.as_tuple())
    })
    .join()
    .expect("timer thread")
}

/// Ticks per second of the plant, controller and trajectory cores stepped in one thread.
pub fn compute_limit(ticks: u64, rt: RtRequest) -> f64 {
    std::thread::spawn(move || {
        apply_realtime("bench compute", rt);
        let cfg = hil_sim::SimConfig::from(&Scenario::default());
        let mut sim = hil_sim::Sim::new(cfg);
        let t0 = monotonic_ns();
        let mut acc = 0.0;
        for _ in 0..ticks {
            acc += sim.step().u_v;
        }
        std::hint::black_box(acc);
        ticks as f64 / ((monotonic_ns() - t0) as f64 * 1e-9)
    })
    .join()
    .expect("compute thread")
}
