//! The per-tick paths of the plant, sensors, controller, velocity estimator and trajectory
//! allocate nothing: counted with the stack's own global allocator
//! ([`hil_runtime::CountingAllocator`]), this thread's count.
use hil_controller::ControllerParams;
use hil_model::CylinderParams;
use hil_plant::{PlantParams, SensorParams, UncertaintyParams};
use hil_sim::{Sim, SimConfig};
use hil_trajectory::TrajectoryParams;

#[global_allocator]
static GLOBAL: hil_runtime::CountingAllocator = hil_runtime::CountingAllocator;

fn allocations() -> u64 {
    hil_runtime::thread_allocations().expect("the counting allocator is installed")
}

/// The counter sees an allocation (so a count of 0 below means something).
fn the_counter_sees_allocations() {
    let before = allocations();
    let v: Vec<u64> = std::hint::black_box(Vec::with_capacity(16));
    assert!(allocations() > before);
    drop(v);
}

/// The point-to-point program of `scenarios/point-to-point.toml`.
fn point_to_point() -> TrajectoryParams {
    use hil_trajectory::{RuckigParams, Waypoint};
    let w = |p: f64| Waypoint { position_m: p, velocity_m_per_s: 0.0, acceleration_m_per_s2: 0.0, dwell_s: 0.05 };
    TrajectoryParams::Ruckig(RuckigParams {
        start_position_m: 0.0,
        max_velocity_m_per_s: 0.1,
        max_acceleration_m_per_s2: 1.0,
        max_jerk_m_per_s3: 50.0,
        waypoints: vec![w(0.02), w(-0.01), w(0.0)],
        smoothing_s: hil_trajectory::DEFAULT_SMOOTHING_S,
    })
}

#[test]
fn per_tick_paths_allocate_nothing() {
    the_counter_sees_allocations();
    for (ideal, trajectory) in
        [(true, TrajectoryParams::default()), (false, TrajectoryParams::default()), (true, point_to_point())]
    {
        let cfg = SimConfig {
            model: CylinderParams::default(),
            plant: PlantParams::default(),
            uncertainty: UncertaintyParams {
                friction: hil_plant::FrictionParams { enabled: true, ..Default::default() },
                leakage_bias_m3_per_s: 2e-7,
                ..Default::default()
            },
            sensor: SensorParams { ideal, ..Default::default() },
            controller: ControllerParams {
                velocity: hil_controller::VelocityParams { use_sensor: ideal, ..Default::default() },
                ..Default::default()
            },
            trajectory: trajectory.clone(),
            settings: hil_scenario::Scenario::default().settings(),
            safety: hil_plant::SafetyParams::default(),
            faults: Default::default(),
        };
        let mut sim = Sim::new(cfg);
        for _ in 0..10 {
            sim.step();
        }
        let before = allocations();
        let mut acc = 0.0;
        for _ in 0..10_000 {
            acc += sim.step().u_v;
        }
        std::hint::black_box(acc);
        assert_eq!(allocations() - before, 0, "allocations in 10 000 ticks (ideal sensors: {ideal}, {trajectory:?})");
    }
}

/// A gain change every 100 ms (200 ticks at 2 kHz), decoded from its wire request as the
/// controller process decodes it, scheduled and applied at a tick boundary, costs the loop no
/// allocation: the changes alternate between two gain sets, every one takes effect, and the
/// commands follow.
#[test]
fn a_tune_every_100_ms_allocates_nothing() {
    the_counter_sees_allocations();
    let base = ControllerParams::default();
    let mut tuned = base;
    tuned.circ.k1 *= 1.2;
    tuned.circ.k2 *= 0.9;
    let settings = hil_scenario::Scenario::default().settings();
    let every = (0.1 / settings.timing.period_s()).round() as u64;
    assert_eq!(every, 200);
    let cfg = SimConfig {
        model: CylinderParams::default(),
        plant: PlantParams::default(),
        uncertainty: UncertaintyParams::default(),
        sensor: SensorParams::default(),
        controller: base,
        trajectory: TrajectoryParams::default(),
        settings,
        safety: hil_plant::SafetyParams::default(),
        faults: Default::default(),
    };
    let mut sim = Sim::new(cfg.clone());
    let mut plain = Sim::new(cfg);
    for _ in 0..10 {
        sim.step();
        plain.step();
    }
    let request = |p: &ControllerParams| {
        let mut r = hil_interfaces::TuneRequest { request_id: 1, count: 2, ..Default::default() };
        (r.keys[0], r.values[0]) = (hil_interfaces::tune_key("controller.circ.k1"), p.circ.k1);
        (r.keys[1], r.values[1]) = (hil_interfaces::tune_key("controller.circ.k2"), p.circ.k2);
        r
    };
    let (to_tuned, to_base) = (request(&tuned), request(&base));
    let period_s = settings.timing.period_s();
    let (mut applied, mut differ, mut current) = (0, 0, base);
    let before = allocations();
    for k in 10..10_010u64 {
        if k % every == 0 {
            let req = if (k / every) % 2 == 1 { &to_tuned } else { &to_base };
            let (p, ack) = hil_controller::tune::apply(&current, period_s, req).unwrap();
            assert_eq!((ack.count, ack.accepted, ack.old[0]), (2, 1, current.circ.k1));
            sim.retune(None, p).unwrap();
            current = p;
        }
        let u = sim.step().u_v;
        applied += sim.take_retuned().is_some() as u64;
        differ += (u.to_bits() != plain.step().u_v.to_bits()) as u64;
    }
    assert_eq!(allocations() - before, 0, "allocations in 10 000 ticks with a tune every {every}");
    assert_eq!(applied, 50, "every change took effect");
    assert_eq!(current, base, "an even number of changes");
    assert!(differ > 0, "the changes changed the commands");
}
