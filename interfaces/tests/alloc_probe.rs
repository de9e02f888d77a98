//! Which iceoryx2 operations allocate. The stack relies on waits and notifications being
//! allocation-free; iceoryx2 0.10 allocates one reference-counted handle per loaned
//! sample (`ChunkMutSharedState`), which is why the services report one allocation per
//! published sample (and a request received and answered costs about 2.4). This guards
//! these facts.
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
    // request-response, the controller's side of a run-time change: receive and answer
    let server = d.server(&rpc::TUNE_CONTROLLER).unwrap();
    let client = d.client(&rpc::TUNE_CONTROLLER).unwrap();
    let (mut served, mut total) = (0u64, 0u64);
    for _ in 0..200 {
        let pending = client.ask(TuneRequest::default()).unwrap();
        let b = allocated();
        if let Some(r) = server.next().unwrap() {
            r.answer(TuneAck::default()).unwrap();
            served += 1;
        }
        total += allocated() - b;
        let _ = pending.answer();
    }
    let per = total as f64 / served as f64;
    println!("receive + answer a request: {per:.2} allocations per request ({served} served)");
    // (about 2.4: one handle per sample each way, and now and then a connection update)
    assert!(served > 0 && per <= 3.0, "{per}");
    drop((server, client));
    drop((sub, publ, l, n, d));
    hil_interfaces::cleanup::remove(&domain).unwrap();
    assert!(hil_interfaces::cleanup::inspect(&domain).files.is_empty());
}
