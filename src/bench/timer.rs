//! The in-process baselines: the timer (this host's wake-up limit) and the compute limit (the
//! cores stepped in one thread, no IPC).
use hil_runtime::{apply_realtime, monotonic_ns, MonotonicClock, Pacer, RtRequest};
use hil_scenario::Scenario;

/// A bare loop on absolute deadlines of `period_ns`: each wake-up's lateness in µs, and what
/// the thread was granted.
/// `early_ns` > 0: woken that much early and spinning to t_k, as the clock owner does with
/// `timing.wake_early_us` (the same [`Pacer`]).
pub fn timer_baseline(n: u64, rt: RtRequest, early_ns: u64, period_ns: u64) -> (Vec<f64>, (u32, Option<usize>, bool)) {
    std::thread::spawn(move || {
        let g = apply_realtime("bench timer", rt);
        let pacer = Pacer::new(monotonic_ns() + 20_000_000, period_ns).with_early_wake(early_ns);
        let mut late = Vec::with_capacity(n as usize);
        for k in 0..n {
            let (d, woke) = pacer.wait_for(&mut MonotonicClock, k);
            late.push((woke - d) as f64 / 1000.0);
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
