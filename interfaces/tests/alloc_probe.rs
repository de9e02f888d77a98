//! Which iceoryx2 operations allocate. The stack relies on waits and notifications being
//! allocation-free; iceoryx2 0.10 allocates one reference-counted handle per loaned
//! sample (`ChunkMutSharedState`), which is why the services report one allocation per
//! published sample. This guards both facts.
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use hil_interfaces::*;

struct Counting;
static N: AtomicU64 = AtomicU64::new(0);
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        N.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}
#[global_allocator]
static A: Counting = Counting;

#[test]
fn probe() {
    let d = Domain::open(&format!("probe{}", std::process::id()), "probe", false).unwrap();
    let t = d.topic::<SensorSample>(names::SENSOR).unwrap();
    let sub = d.subscriber(&t, names::SENSOR, 8).unwrap();
    let publ = d.publisher(&t).unwrap();
    let e = d.event(names::WAKE_CONTROLLER).unwrap();
    let l = e.listener_builder().create().unwrap();
    let n = e.notifier_builder().create().unwrap();
    let s = SensorSample::bare(0, 0);
    for _ in 0..10 {
        publ.send_copy(s).unwrap();
        let _ = sub.receive().unwrap();
        n.notify_with_custom_event_id(EVENT_TICK).unwrap();
        let _ = l.timed_wait(|_| {}, Duration::from_millis(1));
    }
    let count = |name: &str, f: &mut dyn FnMut()| -> f64 {
        let b = N.load(Ordering::Relaxed);
        for _ in 0..200 {
            f();
        }
        let per = (N.load(Ordering::Relaxed) - b) as f64 / 200.0;
        println!("{name}: {per:.2} allocations per call");
        per
    };
    assert!(
        count("send_copy", &mut || {
            publ.send_copy(s).unwrap();
        }) <= 1.0
    );
    assert!(
        count("loan_uninit + write_payload + send", &mut || {
            publ.loan_uninit().unwrap().write_payload(s).send().unwrap();
        }) <= 1.0
    );
    assert!(
        count("send + receive", &mut || {
            publ.send_copy(s).unwrap();
            let _ = sub.receive().unwrap();
        }) <= 1.0
    );
    assert_eq!(
        count("receive (empty)", &mut || {
            let _ = sub.receive().unwrap();
        }),
        0.0
    );
    assert_eq!(
        count("notify", &mut || {
            n.notify_with_custom_event_id(EVENT_TICK).unwrap();
        }),
        0.0
    );
    assert_eq!(
        count("notify + timed_wait", &mut || {
            n.notify_with_custom_event_id(EVENT_TICK).unwrap();
            let _ = l.timed_wait(|_| {}, Duration::from_millis(1));
        }),
        0.0
    );
    assert_eq!(
        count("timed_wait (timeout 10 µs)", &mut || {
            let _ = l.timed_wait(|_| {}, Duration::from_micros(10));
        }),
        0.0
    );
}
