//! `Waker::wait` keeps its time-out: short waits end on time (not rounded up to jiffies),
//! a time-out under 1 µs or of zero returns at once (iceoryx2's `SO_RCVTIMEO`-based wait
//! took it for "no time-out" and blocked until the next notification: the plant stall of
//! the fault issue), and no notification is lost between waits.
use std::sync::mpsc;
use std::time::{Duration, Instant};

use hil_interfaces::*;

fn domain(tag: &str) -> String {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
    format!("twaker{tag}_{}_{nanos:x}", std::process::id())
}

/// Runs `f` on a domain of its own, in a thread, failing (instead of hanging) after `limit`;
/// removes the domain afterwards.
fn with_domain(tag: &str, limit: Duration, f: impl FnOnce(&Domain) + Send + 'static) {
    let name = domain(tag);
    let (tx, rx) = mpsc::channel();
    let n = name.clone();
    let worker = std::thread::spawn(move || {
        let d = Domain::open(&n, "waker", false).unwrap();
        f(&d);
        drop(d);
        let _ = tx.send(());
    });
    let done = rx.recv_timeout(limit);
    if done.is_err() {
        let _ = hil_interfaces::cleanup::remove(&name);
        panic!("the waits took longer than {limit:?}: a wait did not keep its time-out");
    }
    worker.join().unwrap();
    hil_interfaces::cleanup::remove(&name).unwrap();
}

#[test]
fn a_wait_under_a_microsecond_or_of_zero_returns_at_once() {
    with_domain("sub", Duration::from_secs(10), |d| {
        let w = d.waker(ServiceId::Plant).unwrap();
        // keep a notifier attached, as in a run: a peer that exists but is stopped
        let _n = d.notifier(ServiceId::Plant, WakeReason::Command).unwrap();
        for ns in [0, 1, 500, 999] {
            let t = Instant::now();
            assert!(!w.wait(Duration::from_nanos(ns)).any());
            assert!(t.elapsed() < Duration::from_secs(1), "{ns} ns took {:?}", t.elapsed());
        }
    });
}

#[test]
fn short_waits_end_on_time() {
    with_domain("short", Duration::from_secs(20), |d| {
        let w = d.waker(ServiceId::Plant).unwrap();
        let _n = d.notifier(ServiceId::Plant, WakeReason::Command).unwrap();
        for us in [50u64, 100, 400] {
            let mut took: Vec<Duration> = (0..25)
                .map(|_| {
                    let t = Instant::now();
                    assert!(!w.wait(Duration::from_micros(us)).any());
                    t.elapsed()
                })
                .collect();
            took.sort();
            let median = took[took.len() / 2];
            println!("wait {us} µs: median {median:?}, max {:?}", took[took.len() - 1]);
            assert!(median >= Duration::from_micros(us), "{us} µs: returned early ({median:?})");
            // a socket receive time-out is counted in jiffies (≥ 4 ms); ppoll in ns
            assert!(median < Duration::from_micros(us + 2000), "{us} µs: median {median:?}");
        }
    });
}

#[test]
fn every_notification_ends_a_wait_and_none_is_lost() {
    with_domain("notify", Duration::from_secs(60), |d| {
        let w = d.waker(ServiceId::Plant).unwrap();
        let n = d.notifier(ServiceId::Plant, WakeReason::Command).unwrap();
        // one sent before the wait is taken at once
        n.notify();
        let t = Instant::now();
        assert!(w.wait(Duration::from_secs(5)).contains(WakeReason::Command));
        assert!(t.elapsed() < Duration::from_millis(500));
        // one sent while waiting ends the wait
        let name = d.name().to_string();
        let (go, started) = mpsc::channel::<()>();
        let peer = std::thread::spawn(move || {
            let d = Domain::open(&name, "peer", false).unwrap();
            let n = d.notifier(ServiceId::Plant, WakeReason::Tick).unwrap();
            for _ in 0..200 {
                started.recv().unwrap();
                std::thread::sleep(Duration::from_micros(300));
                n.notify();
            }
        });
        for i in 0..200 {
            go.send(()).unwrap();
            let t = Instant::now();
            let mut got = w.wait(Duration::from_secs(5));
            // a short wait may end before the notification: wait again, as the loops do
            while !got.contains(WakeReason::Tick) && t.elapsed() < Duration::from_secs(5) {
                got = w.wait(Duration::from_secs(5));
            }
            assert!(got.contains(WakeReason::Tick), "notification {i} lost");
            assert!(t.elapsed() < Duration::from_secs(2), "notification {i} took {:?}", t.elapsed());
        }
        peer.join().unwrap();
    });
}
