//! The smoothed Ruckig path allocates nothing per tick, replans, fly-by waypoints and
//! retargets included (its ring is allocated at construction).
use hil_trajectory::*;

#[global_allocator]
static GLOBAL: hil_runtime::CountingAllocator = hil_runtime::CountingAllocator;

/// This thread's allocations (the stack's own counting allocator).
fn allocations() -> u64 {
    hil_runtime::thread_allocations().expect("the counting allocator is installed")
}

#[test]
fn the_smoothed_path_allocates_nothing_per_tick() {
    const BOUNDS: MotionBounds =
        MotionBounds { stroke_min_m: -0.04, stroke_max_m: 0.04, valve_velocity_limit_m_per_s: 0.2958 };
    let w = |x: f64, v: f64, dwell_s: f64| Waypoint {
        position_m: x,
        velocity_m_per_s: v,
        acceleration_m_per_s2: 0.0,
        dwell_s,
    };
    for smoothing_s in [DEFAULT_SMOOTHING_S, MAX_SMOOTHING_S] {
        let p = TrajectoryParams::Ruckig(RuckigParams {
            start_position_m: 0.0,
            max_velocity_m_per_s: 0.1,
            max_acceleration_m_per_s2: 1.0,
            max_jerk_m_per_s3: 50.0,
            waypoints: vec![w(0.01, 0.05, 0.0), w(0.02, 0.0, 0.05), w(-0.01, 0.0, 0.0), w(0.0, 0.0, 0.0)],
            smoothing_s,
        });
        let mut g = Generator::new(&p, 500e-6, &BOUNDS);
        g.sample(0);
        let before = allocations();
        let mut acc = 0.0;
        for k in 1..20_000u64 {
            acc += g.sample(k).jerk_m_per_s3;
            if k > 8000 && k % 700 == 0 {
                let x = if (k / 700) % 2 == 0 { 0.015 } else { -0.005 };
                g.retarget(&Retarget { position_m: x, limits: None }, &BOUNDS).unwrap();
            }
        }
        std::hint::black_box(acc);
        assert_eq!(allocations() - before, 0, "allocations in 20 000 ticks (smoothing_s = {smoothing_s})");
    }
}

/// A running arctan-sine or sine changed every second (`Generator::retune`) and sampled
/// through the blends allocates nothing: the change and its tick are plain copies.
#[test]
fn a_retuned_profile_allocates_nothing_per_tick_nor_per_change() {
    let periodic = [
        TrajectoryParams::ArctanSine { amplitude_m: 0.02, frequency_hz: 2.0 },
        TrajectoryParams::Sine(SineParams {
            offset_m: 0.001,
            amplitude_m: 0.002,
            frequency_hz: 5.0,
            onset_periods: 2.0,
        }),
    ];
    let bounds = MotionBounds { stroke_min_m: -0.04, stroke_max_m: 0.04, valve_velocity_limit_m_per_s: 0.2958 };
    for p in periodic {
        let (fast, slow) = match &p {
            TrajectoryParams::ArctanSine { .. } => {
                (p.clone(), TrajectoryParams::ArctanSine { amplitude_m: 0.01, frequency_hz: 4.0 })
            }
            TrajectoryParams::Sine(s) => (p.clone(), TrajectoryParams::Sine(SineParams { frequency_hz: 3.0, ..*s })),
            _ => unreachable!(),
        };
        let mut g = Generator::new(&p, 500e-6, &bounds);
        g.sample(0);
        let before = allocations();
        let mut acc = 0.0;
        for k in 1..40_000u64 {
            if k % 2000 == 0 && k >= g.settled_tick() {
                g.retune(if (k / 2000) % 2 == 0 { &fast } else { &slow }, k).unwrap();
            }
            acc += g.sample(k).jerk_m_per_s3;
        }
        std::hint::black_box(acc);
        assert!(g.settled_tick() > 30_000, "changes were taken: {}", g.settled_tick());
        assert_eq!(allocations() - before, 0, "allocations in 40 000 ticks");
    }
}
