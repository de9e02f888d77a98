//! Cost of one setpoint per tick: the Ruckig generator against the analytic arctan-sine
//! generator, measured in the same run (the ratio is the figure; the ns depend on the host).
//! `cargo bench -p hil-trajectory`
use std::hint::black_box;
use std::time::Instant;

use hil_trajectory::*;

const T: f64 = 500e-6;
const BOUNDS: MotionBounds =
    MotionBounds { stroke_min_m: -0.04, stroke_max_m: 0.04, valve_velocity_limit_m_per_s: 0.2958 };

fn point_to_point(dwell_s: f64, smoothing_s: f64) -> TrajectoryParams {
    let w = |p: f64| Waypoint { position_m: p, velocity_m_per_s: 0.0, acceleration_m_per_s2: 0.0, dwell_s };
    TrajectoryParams::Ruckig(RuckigParams {
        start_position_m: 0.0,
        max_velocity_m_per_s: 0.1,
        max_acceleration_m_per_s2: 1.0,
        max_jerk_m_per_s3: 50.0,
        waypoints: (0..400).map(|i| w(if i % 2 == 0 { 0.02 } else { -0.01 })).collect(),
        smoothing_s,
    })
}

/// ns per sample, best of `rounds` rounds of `n` ticks.
fn ns_per_sample(p: &TrajectoryParams, n: u64, rounds: usize) -> f64 {
    ns_per_retuned_sample(p, None, n, rounds)
}

/// [`ns_per_sample`] of `p` changed to `to` at tick 0 (`hil tune`), if given.
fn ns_per_retuned_sample(p: &TrajectoryParams, to: Option<&TrajectoryParams>, n: u64, rounds: usize) -> f64 {
    (0..rounds)
        .map(|_| {
            let mut g = Generator::new(p, T, &BOUNDS);
            if let Some(to) = to {
                g.retune(to, 0).expect("an arctan-sine takes an arctan-sine");
            }
            let t0 = Instant::now();
            let mut acc = 0.0;
            for k in 0..n {
                acc += g.sample(k).position_m;
            }
            black_box(acc);
            t0.elapsed().as_nanos() as f64 / n as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// ns of the first update of each move (the one that computes the new profile).
fn ns_per_replan(n: usize) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..n {
        let p = point_to_point(0.0, 0.0);
        let mut g = Generator::new(&p, T, &BOUNDS);
        g.sample(0); // start state: arms the first move
        let t0 = Instant::now();
        black_box(g.sample(1)); // computes the profile of the first move
        best = best.min(t0.elapsed().as_nanos() as f64);
    }
    best
}

fn main() {
    let n = 400_000; // 200 s of ticks
    let arctan = ns_per_sample(&TrajectoryParams::default(), n, 5);
    let moving = ns_per_sample(&point_to_point(0.0, 0.0), n, 5); // always moving, a replan every ~600 ticks
    let dwelling = ns_per_sample(&point_to_point(0.5, 0.0), n, 5); // about half the time holding
    let smoothed = ns_per_sample(&point_to_point(0.0, DEFAULT_SMOOTHING_S), n, 5);
    let smoothed_max = ns_per_sample(&point_to_point(0.0, MAX_SMOOTHING_S), n, 5);
    let replan = ns_per_replan(2000);
    let arctan_of = |a: f64, f: f64| TrajectoryParams::ArctanSine { amplitude_m: a, frequency_hz: f };
    // 0.5 → 0.004 Hz blends over 250 s: every tick of the 200 s is in the blend
    let blending = ns_per_retuned_sample(&TrajectoryParams::default(), Some(&arctan_of(0.015, 0.004)), n, 5);
    // 0.5 → 1 Hz blends over 2 s, then the new profile
    let settled = ns_per_retuned_sample(&TrajectoryParams::default(), Some(&arctan_of(0.015, 1.0)), n, 5);
    println!("setpoint generation, ns per tick (best of 5 × {n} ticks):");
    println!("  arctan-sine (baseline)          {arctan:8.1}");
    println!("  ruckig, moving all the time     {moving:8.1}   ({:.1} × baseline)", moving / arctan);
    println!("  ruckig, moves with 0.5 s dwells {dwelling:8.1}   ({:.1} × baseline)", dwelling / arctan);
    println!("  ruckig, the update that replans {replan:8.1}   ({:.1} × baseline)", replan / arctan);
    println!("  arctan-sine tuned, in the blend {blending:8.1}   ({:.1} × baseline)", blending / arctan);
    println!("  arctan-sine tuned, after it     {settled:8.1}   ({:.1} × baseline)", settled / arctan);
    println!("  ruckig moving, smoothed 4 ms    {smoothed:8.1}   ({:.1} × baseline)", smoothed / arctan);
    println!("  ruckig moving, smoothed 0.1 s   {smoothed_max:8.1}   ({:.1} × baseline)", smoothed_max / arctan);
    println!(
        "  budget per tick at 2 kHz       {:8.1}   (ruckig moving uses {:.4} % of it)",
        T * 1e9,
        moving / (T * 1e9) * 100.0
    );
}
