//! The box-filtered Ruckig setpoint (`smoothing_s`) over random programs, limits and
//! retargets: limits, a jerk-continuous setpoint (Assumption 1), arrival and hold, exactness
//! against an independent evaluation of the profile, and raw Ruckig when `smoothing_s` = 0.
use hil_trajectory::*;
use proptest::prelude::*;
use rsruckig::prelude::*;

const T: f64 = 500e-6;
const BOUNDS: MotionBounds =
    MotionBounds { stroke_min_m: -0.04, stroke_max_m: 0.04, valve_velocity_limit_m_per_s: 0.2958 };
/// Relative slack for floating-point rounding.
const ROUND: f64 = 1e-9;

fn generator(p: &RuckigParams) -> Generator {
    let mut e = Vec::new();
    p.validate(&BOUNDS, T, &mut e);
    assert!(e.is_empty(), "{e:?}");
    Generator::new(&TrajectoryParams::Ruckig(p.clone()), T, &BOUNDS)
}

/// A random program: limits, 1–4 waypoints (some with a dwell, some passed at speed).
fn program() -> impl Strategy<Value = RuckigParams> {
    let limits = (0.02f64..0.29, 0.2f64..20.0, 5.0f64..2000.0);
    let waypoint = (-0.03f64..0.03, 0u8..4, 0.0f64..0.3, 0.0f64..0.2);
    (limits, -0.03f64..0.03, prop::collection::vec(waypoint, 1..5)).prop_map(|((v, a, j), start, w)| {
        let n = w.len();
        RuckigParams {
            start_position_m: start,
            max_velocity_m_per_s: v,
            max_acceleration_m_per_s2: a,
            max_jerk_m_per_s3: j,
            waypoints: w
                .into_iter()
                .enumerate()
                .map(|(i, (x, kind, speed, dwell_s))| match kind {
                    // passed at speed (not the last one): velocity and acceleration on arrival
                    0 if i + 1 < n => Waypoint {
                        position_m: x,
                        velocity_m_per_s: speed * v,
                        acceleration_m_per_s2: 0.0,
                        dwell_s: 0.0,
                    },
                    1 => Waypoint { position_m: x, velocity_m_per_s: 0.0, acceleration_m_per_s2: 0.0, dwell_s },
                    _ => Waypoint { position_m: x, velocity_m_per_s: 0.0, acceleration_m_per_s2: 0.0, dwell_s: 0.0 },
                })
                .collect(),
            smoothing_s: 0.0,
        }
    })
}

/// An on-line retarget at a tick, with new limits (`scale` of the old) or none.
fn retarget() -> impl Strategy<Value = Retargeting> {
    prop::option::of((1u64..3000, -0.035f64..0.035, prop::option::of(0.5f64..2.0)))
}

type Retargeting = Option<(u64, f64, Option<f64>)>;

/// Runs `g` for `n` ticks, applying `r` after tick `r.0`; returns the setpoints and the
/// final target (the retarget's if it was accepted, else the program's last waypoint).
fn run_to(g: &mut Generator, p: &RuckigParams, r: Retargeting, n: u64) -> (Vec<SetpointState>, f64) {
    let l = [p.max_velocity_m_per_s, p.max_acceleration_m_per_s2, p.max_jerk_m_per_s3];
    let mut target = p.waypoints.last().unwrap().position_m;
    let s = (0..n)
        .map(|k| {
            let s = g.sample(k);
            if let Some((at, x, scale)) = r {
                if k == at {
                    let limits = scale.map(|c| [(l[0] * c).min(0.29), l[1] * c, l[2] * c]);
                    if g.retarget(&Retarget { position_m: x, limits }, &BOUNDS).is_ok() {
                        target = x;
                    }
                }
            }
            s
        })
        .collect();
    (s, target)
}

fn run(g: &mut Generator, p: &RuckigParams, r: Retargeting, n: u64) -> Vec<SetpointState> {
    run_to(g, p, r, n).0
}

/// The last tick from which `s` stays at `x` at rest, exactly.
fn settled_from(s: &[SetpointState], x: f64) -> Option<usize> {
    let rest = SetpointState { position_m: x, ..Default::default() };
    let k = s.iter().rposition(|p| *p != rest).map_or(0, |k| k + 1);
    (k < s.len()).then_some(k)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, failure_persistence: None, ..ProptestConfig::default() })]

    /// At every tick: |v| ≤ v_max, |a| ≤ a_max, |j| ≤ j_max (the larger of the old and new
    /// limits around a retarget), inside the stroke, x … ẍ continuous (steps bounded by the
    /// next derivative's limit times T), and the jerk step at most 2·j_max·T/τ_s; the final
    /// target is reached and then held exactly, at most τ_s after raw Ruckig reaches it.
    #[test]
    fn smoothed_setpoints_keep_the_limits_and_a_continuous_jerk(
        mut p in program(), periods in 1usize..=40, r in retarget(),
    ) {
        let tau = periods as f64 * T;
        p.smoothing_s = tau;
        let n = 16_000;
        let mut g = generator(&p);
        let (s, target) = run_to(&mut g, &p, r, n);
        let scale = r.and_then(|r| r.2).unwrap_or(1.0).max(1.0);
        let l = [
            p.max_velocity_m_per_s.max((p.max_velocity_m_per_s * scale).min(0.29)),
            p.max_acceleration_m_per_s2 * scale,
            p.max_jerk_m_per_s3 * scale,
        ];
        prop_assert_eq!(s[0], SetpointState { position_m: p.start_position_m, ..Default::default() });
        for (k, w) in s.windows(2).enumerate() {
            let (a, b) = (w[0], w[1]);
            prop_assert!(b.velocity_m_per_s.abs() <= l[0] * (1.0 + ROUND), "v at {}: {:?}", k + 1, b);
            prop_assert!(b.acceleration_m_per_s2.abs() <= l[1] * (1.0 + ROUND), "a at {}: {:?}", k + 1, b);
            prop_assert!(b.jerk_m_per_s3.abs() <= l[2] * (1.0 + ROUND), "j at {}: {:?}", k + 1, b);
            prop_assert!(b.position_m >= BOUNDS.stroke_min_m && b.position_m <= BOUNDS.stroke_max_m);
            prop_assert!((b.position_m - a.position_m).abs() <= l[0] * T * (1.0 + ROUND) + 1e-15, "x step at {}", k);
            prop_assert!(
                (b.velocity_m_per_s - a.velocity_m_per_s).abs() <= l[1] * T * (1.0 + ROUND) + 1e-12,
                "v step at {}", k
            );
            prop_assert!(
                (b.acceleration_m_per_s2 - a.acceleration_m_per_s2).abs() <= l[2] * T * (1.0 + ROUND) + 1e-9,
                "a step at {}", k
            );
            let dj = (b.jerk_m_per_s3 - a.jerk_m_per_s3).abs();
            let bound = 2.0 * l[2] * T / tau;
            prop_assert!(dj <= bound * (1.0 + ROUND) + 1e-9 * l[2], "jerk step {} > {} at {}: {:?} {:?}", dj, bound, k, a, b);
        }
        let settled = settled_from(&s, target);
        prop_assert!(settled.is_some(), "never held {}: ends {:?}", target, s.last());
        if r.is_none() {
            // no later than τ_s after raw Ruckig, which wastes up to a period per arrival
            let mut raw = p.clone();
            raw.smoothing_s = 0.0;
            let q = run(&mut generator(&raw), &raw, None, n);
            let k_raw = settled_from(&q, target).unwrap();
            prop_assert!(settled.unwrap() <= k_raw + periods, "{:?} vs raw {} + {}", settled, k_raw, periods);
        }
    }

    /// With smoothing_s = 0 the setpoints are Ruckig's own on-line samples, bit for bit,
    /// through a program of moves and an on-line retarget.
    #[test]
    fn with_zero_smoothing_the_setpoints_are_raw_ruckig(p in program(), r in retarget()) {
        let p = RuckigParams {
            waypoints: p.waypoints.iter().map(|w| Waypoint { velocity_m_per_s: 0.0, dwell_s: 0.0, ..*w }).collect(),
            ..p
        };
        let r = r.map(|(k, x, _)| (k, x, None));
        let n = 12_000;
        let got = run(&mut generator(&p), &p, r, n);

        // the same program written directly against Ruckig's on-line interface
        let mut otg = Ruckig::<1, ThrowErrorHandler>::new(None, T);
        let mut input = InputParameter::new(None);
        let mut output = OutputParameter::new(None);
        input.current_position[0] = p.start_position_m;
        input.max_velocity[0] = p.max_velocity_m_per_s;
        input.max_acceleration[0] = p.max_acceleration_m_per_s2;
        input.max_jerk[0] = p.max_jerk_m_per_s3;
        input.min_position = Some(DataArrayOrVec::Stack([BOUNDS.stroke_min_m]));
        input.max_position = Some(DataArrayOrVec::Stack([BOUNDS.stroke_max_m]));
        let mut targets: Vec<f64> = p.waypoints.iter().rev().map(|w| w.position_m).collect();
        let mut state = SetpointState { position_m: p.start_position_m, ..Default::default() };
        let mut target = targets.pop();
        input.target_position[0] = target.unwrap();
        let mut want = vec![state];
        for k in 1..n {
            if let Some((at, x, _)) = r {
                if k == at + 1 {
                    input.current_position[0] = state.position_m;
                    input.current_velocity[0] = state.velocity_m_per_s;
                    input.current_acceleration[0] = state.acceleration_m_per_s2;
                    input.target_position[0] = x;
                    target = Some(x);
                    targets.clear();
                }
            }
            if let Some(x) = target {
                let result = otg.update(&input, &mut output).unwrap();
                state = SetpointState {
                    position_m: output.new_position[0],
                    velocity_m_per_s: output.new_velocity[0],
                    acceleration_m_per_s2: output.new_acceleration[0],
                    jerk_m_per_s3: output.new_jerk[0],
                };
                output.pass_to_input(&mut input);
                if result == RuckigResult::Finished {
                    state = SetpointState { position_m: x, ..Default::default() };
                    target = targets.pop();
                    input.current_position[0] = x;
                    input.current_velocity[0] = 0.0;
                    input.current_acceleration[0] = 0.0;
                    if let Some(next) = target {
                        input.target_position[0] = next;
                    }
                }
            }
            want.push(state);
        }
        for (k, (a, b)) in got.iter().zip(&want).enumerate() {
            prop_assert!(a == b, "tick {}: {:?} vs Ruckig {:?}", k, a, b);
        }
    }
}

/// Ruckig's profile of a single move from rest, evaluated off line: (x, v, a, j) at t.
struct Reference {
    trajectory: Trajectory<1>,
    start_m: f64,
}

impl Reference {
    fn new(p: &RuckigParams) -> Self {
        let mut otg = Ruckig::<1, ThrowErrorHandler>::new(None, T);
        let mut input = InputParameter::new(None);
        input.current_position[0] = p.start_position_m;
        input.target_position[0] = p.waypoints[0].position_m;
        input.max_velocity[0] = p.max_velocity_m_per_s;
        input.max_acceleration[0] = p.max_acceleration_m_per_s2;
        input.max_jerk[0] = p.max_jerk_m_per_s3;
        input.min_position = Some(DataArrayOrVec::Stack([BOUNDS.stroke_min_m]));
        input.max_position = Some(DataArrayOrVec::Stack([BOUNDS.stroke_max_m]));
        let mut trajectory = Trajectory::new(None);
        otg.calculate(&input, &mut trajectory).unwrap();
        Self { trajectory, start_m: p.start_position_m }
    }

    fn at(&self, t: f64) -> [f64; 4] {
        if t <= 0.0 {
            return [self.start_m, 0.0, 0.0, 0.0];
        }
        let (mut x, mut v, mut a, mut j) = (
            DataArrayOrVec::Stack([0.0]),
            DataArrayOrVec::Stack([0.0]),
            DataArrayOrVec::Stack([0.0]),
            DataArrayOrVec::Stack([0.0]),
        );
        let mut section = None;
        self.trajectory.at_time(
            t,
            &mut Some(&mut x),
            &mut Some(&mut v),
            &mut Some(&mut a),
            &mut Some(&mut j),
            &mut section,
        );
        [x[0], v[0], a[0], j[0]]
    }
}

/// x_s, v_s, a_s, j_s at every tick against the box filter applied to an independent
/// evaluation of the profile: x_s against a 512-point-per-period Simpson integral (exact
/// to ~1e-20 m even across a jerk switch; the rest is rounding, ~1e-15 m), the derivatives
/// against (f(t) − f(t − τ_s))/τ_s.
#[test]
fn the_smoothed_setpoint_is_the_box_mean_of_the_profile() {
    for (target, periods) in [(0.02, 8usize), (-0.013, 13), (0.0301, 1), (0.004, 200)] {
        let p = RuckigParams {
            start_position_m: 0.001,
            max_velocity_m_per_s: 0.1,
            max_acceleration_m_per_s2: 1.0,
            max_jerk_m_per_s3: 50.0,
            waypoints: vec![Waypoint {
                position_m: target,
                velocity_m_per_s: 0.0,
                acceleration_m_per_s2: 0.0,
                dwell_s: 0.0,
            }],
            smoothing_s: periods as f64 * T,
        };
        let reference = Reference::new(&p);
        let tau = periods as f64 * T;
        let mut g = generator(&p);
        let (mut worst_x, mut worst_d) = (0.0f64, 0.0f64);
        for k in 0..1600u64 {
            let s = g.sample(k);
            let t = k as f64 * T;
            let m = 512 * periods;
            let h = tau / m as f64;
            let integral: f64 = (0..m)
                .map(|i| {
                    let a = t - tau + i as f64 * h;
                    h / 6.0 * (reference.at(a)[0] + 4.0 * reference.at(a + h / 2.0)[0] + reference.at(a + h)[0])
                })
                .sum();
            worst_x = worst_x.max((s.position_m - integral / tau).abs());
            let (now, then) = (reference.at(t), reference.at(t - tau));
            let d = [s.velocity_m_per_s, s.acceleration_m_per_s2, s.jerk_m_per_s3];
            for i in 0..3 {
                worst_d = worst_d.max((d[i] - (now[i] - then[i]) / tau).abs() / [0.1, 1.0, 50.0][i]);
            }
        }
        println!("τ_s = {periods}·T, target {target} m: |x_s − box mean| ≤ {worst_x:.2e} m, derivatives ≤ {worst_d:.2e} of their limit");
        assert!(worst_x < 1e-13, "x_s off by {worst_x} m");
        assert!(worst_d < 1e-9, "derivatives off by {worst_d} of the limit");
    }
}

/// Smoothing spans a retarget and a waypoint passed at speed: the jerk sent keeps stepping
/// by at most 2·j_max·T/τ_s (raw Ruckig: up to 2·j_max), and every derivative is continuous.
#[test]
fn a_retarget_and_a_fly_by_waypoint_keep_the_jerk_continuous() {
    let w = |x: f64, v: f64| Waypoint { position_m: x, velocity_m_per_s: v, acceleration_m_per_s2: 0.0, dwell_s: 0.0 };
    let mut p = RuckigParams {
        start_position_m: 0.0,
        max_velocity_m_per_s: 0.1,
        max_acceleration_m_per_s2: 1.0,
        max_jerk_m_per_s3: 50.0,
        waypoints: vec![w(0.01, 0.05), w(0.02, 0.0), w(-0.01, 0.0)],
        smoothing_s: 0.0,
    };
    let r = Some((700, 0.015, None));
    let largest_step =
        |s: &[SetpointState]| s.windows(2).map(|w| (w[1].jerk_m_per_s3 - w[0].jerk_m_per_s3).abs()).fold(0.0, f64::max);
    let raw = run(&mut generator(&p), &p, r, 4000);
    p.smoothing_s = DEFAULT_SMOOTHING_S;
    let smooth = run(&mut generator(&p), &p, r, 4000);
    let (dj_raw, dj_smooth) = (largest_step(&raw), largest_step(&smooth));
    println!("largest jerk step between ticks: raw {dj_raw} m/s³, smoothed {dj_smooth} m/s³");
    assert!(dj_raw > 50.0, "raw Ruckig steps by j_max or more: {dj_raw}");
    assert!(dj_smooth <= 2.0 * 50.0 * T / DEFAULT_SMOOTHING_S * (1.0 + ROUND), "{dj_smooth}");
    assert_eq!(smooth.last().unwrap(), &SetpointState { position_m: 0.015, ..Default::default() });
}

/// A case the property search found: a one-period box over a slow move (v_max 0.02 m/s) to
/// −27.7 mm stepped x by 1.1·10⁻¹⁴ m more than v_max·T every fourth tick of the cruise,
/// because each period's ∫x was scaled by a width rounded to ulp(t_k) (now ∫(x − x_ref)).
#[test]
fn a_slow_cruise_far_from_zero_steps_x_by_at_most_v_max_t() {
    let p = RuckigParams {
        start_position_m: 0.0,
        max_velocity_m_per_s: 0.02,
        max_acceleration_m_per_s2: 0.2,
        max_jerk_m_per_s3: 5.0,
        waypoints: vec![Waypoint {
            position_m: -0.027716623251710856,
            velocity_m_per_s: 0.0,
            acceleration_m_per_s2: 0.0,
            dwell_s: 0.0,
        }],
        smoothing_s: T,
    };
    let s = run(&mut generator(&p), &p, None, 4000);
    let worst = s.windows(2).map(|w| (w[1].position_m - w[0].position_m).abs()).fold(0.0, f64::max);
    println!("largest x step {worst:e} m, v_max·T = {:e} m", 0.02 * T);
    assert!(worst <= 0.02 * T * (1.0 + ROUND) + 1e-15, "{worst:e}");
}
