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
        let b = N.load(Ordering::Relaxed);
        for _ in 0..200 {
            f();
        }
        let per = (N.load(Ordering::Relaxed) - b) as f64 / 200.0;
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
