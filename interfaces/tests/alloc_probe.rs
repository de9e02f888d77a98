//! Which iceoryx2 operations allocate. The stack relies on waits and notifications being
//! allocation-free; iceoryx2 0.10 allocates one reference-counted handle per loaned
//! sample (`ChunkMutSharedState`), which is why the services report one allocation per
//! published sample. This guards both facts.
use std::time::Duration;

use hil_interfaces::*;

#[global_allocator]
static A: hil_runtime::CountingAllocator = hil_runtime::CountingAllocator;

/// This thread's allocations (the stack's own counting allocator).
fn allocated() -> u64 {
    hil_runtime::thread_allocations().expect("the counting allocator is installed")
}

#[test]
fn probe() {
    let domain = format!("probe{}", std::process::id());
    let d = Domain::open(&domain, "probe", false).unwrap();
    let sub = d.subscriber(&topic::SENSOR, 8).unwrap();
    let publ = d.publisher(&topic::SENSOR).unwrap();
    let l = d.waker(ServiceId::Controller).unwrap();
    let n = d.notifier(ServiceId::Controller, WakeReason::Tick).unwrap();
    let s = SensorSample::bare(0, 0);
    for _ in 0..10 {
        publ.publish(s).unwrap();
        let _ = sub.next().unwrap();
        n.notify();
        let _ = l.wait(Duration::from_millis(1));
    }
    let count = |name: &str, f: &mut dyn FnMut()| -> f64 {
        let b = allocated();
        for _ in 0..200 {
            f();
        }
        let per = (allocated() - b) as f64 / 200.0;
        println!("{name}: {per:.2} allocations per call");
        per
    };
    assert!(
        count("publish", &mut || {
            publ.publish(s).unwrap();
        }) <= 1.0
    );
    assert!(
        count("publish + next", &mut || {
            publ.publish(s).unwrap();
            let _ = sub.next().unwrap();
        }) <= 1.0
    );
    assert_eq!(
        count("next (empty)", &mut || {
            let _ = sub.next().unwrap();
        }),
        0.0
    );
    assert_eq!(count("notify", &mut || n.notify()), 0.0);
    assert_eq!(
        count("notify + wait", &mut || {
            n.notify();
            let _ = l.wait(Duration::from_millis(1));
        }),
        0.0
    );
    assert_eq!(
        count("wait (timeout 10 µs)", &mut || {
            let _ = l.wait(Duration::from_micros(10));
        }),
        0.0
    );
    drop((sub, publ, l, n, d));
    hil_interfaces::cleanup::remove(&domain).unwrap();
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty());
}
