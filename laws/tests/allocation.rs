//! No law allocates in its step: every registered law, through the runtime enum.
use hil_laws::{Controller, ControllerKind, ControllerParams, Measurement, Reference};

#[global_allocator]
static ALLOCATOR: hil_runtime::CountingAllocator = hil_runtime::CountingAllocator;

#[test]
fn no_registered_law_allocates_per_tick() {
    let model = hil_model::CylinderParams::default();
    for &kind in ControllerKind::REGISTERED {
        let mut c = Controller::new(&ControllerParams { kind, ..Default::default() }, &model, 500e-6);
        let before = hil_runtime::thread_allocations().expect("the counting allocator is installed");
        let mut sum = 0.0;
        for k in 0..10_000 {
            let t = k as f64 * 500e-6;
            let m = Measurement {
                position_m: 0.01 * t.sin(),
                velocity_m_per_s: 0.01 * t.cos(),
                p1_pa: 5.1e6,
                p2_pa: 4.9e6,
            };
            let r = Reference { position_m: 0.01 * (1.1 * t).sin(), ..Default::default() };
            sum += c.update(&m, &r).valve_voltage_v;
        }
        let after = hil_runtime::thread_allocations().unwrap();
        assert_eq!(after - before, 0, "{} allocated in its step", kind.key());
        assert!(sum.is_finite());
    }
}
