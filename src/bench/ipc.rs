//! The IPC baseline: this process (placed like the plant) pings `hil bench-peer` (placed like
//! the controller) with a sensor-sized sample and waits for a command-sized answer.
use std::process::{ExitCode, Stdio};
use std::time::Duration;

use anyhow::{anyhow, Context};
use hil_interfaces::*;
use hil_node::Spinner;
use hil_runtime::{apply_realtime, monotonic_ns, MonotonicClock, Pacer, RtRequest};

use super::PeerArgs;

/// Tick of the sample that ends the peer.
const STOP_TICK: u64 = u64::MAX;

/// How the baseline's two sides are placed, paced and wait.
#[derive(Debug, Clone, Copy)]
pub struct Plan {
    /// Round trips measured.
    pub n: u64,
    /// This side's real-time request (placed like the plant).
    pub rt: RtRequest,
    /// The peer's CPU (placed like the controller).
    pub peer_cpu: Option<usize>,
    /// The peer's SCHED_FIFO priority.
    pub priority: u32,
    /// Above 0: the spinning pair of `timing.controller_wait = "spin"` — the peer waits as the
    /// controller does (a window of ±`spin_us` around the expected sample), and this side
    /// polls for the answer for up to `answer_spin_ns` before it blocks, as the plant polls
    /// for the command until t_k + τ_io.
    pub spin_us: u32,
    /// See `spin_us`.
    pub answer_spin_ns: u64,
    /// The bare spinning ping-pong of `timing.lockstep_wait = "spin"` instead — back to back,
    /// no pacing, no wake-up events, both sides polling their subscriber and yielding the CPU
    /// every [`hil_node::SPIN_POLLS_PER_YIELD`] polls.
    pub busy: bool,
    /// T.
    pub period_ns: u64,
    /// This side wakes this much early and spins to t_k, as the plant does
    /// (`timing.wake_early_us`), so its samples come when the peer expects them.
    pub early_ns: u64,
}

impl Plan {
    /// Paced at `period_ns`, blocking on both sides, woken on time.
    pub fn paced(n: u64, rt: RtRequest, peer_cpu: Option<usize>, period_ns: u64) -> Self {
        Self {
            n,
            rt,
            peer_cpu,
            priority: rt.priority,
            spin_us: 0,
            answer_spin_ns: 0,
            busy: false,
            period_ns,
            early_ns: 0,
        }
    }
}

/// The pinging side (this process, placed like the plant) against `hil bench-peer` (placed
/// like the controller), over the stack's own services in a fresh domain: the round trips
/// in µs and how many got no answer within 5 ms.
pub fn ipc_baseline(plan: Plan) -> anyhow::Result<(Vec<f64>, u64)> {
    let domain = crate::launch::fresh_domain();
    let exe = std::env::current_exe()?;
    let mut peer = std::process::Command::new(exe)
        .args([
            "bench-peer",
            "--domain",
            &domain,
            "--priority",
            &plan.priority.to_string(),
            "--spin-us",
            &plan.spin_us.to_string(),
            "--period-us",
            &(plan.period_ns / 1000).to_string(),
        ])
        .args(["--cpu", &plan.peer_cpu.map_or(-1, |c| c as i32).to_string()])
        .args(plan.busy.then_some("--busy"))
        .stdout(Stdio::null())
        .spawn()
        .context("cannot start the IPC peer")?;
    let ping_domain = domain.clone();
    let result =
        std::thread::spawn(move || ping(&ping_domain, plan)).join().map_err(|_| anyhow!("ping thread panicked"));
    let _ = peer.kill();
    let _ = peer.wait();
    // the killed peer's node and the services are left in shared memory: removed, as a run's
    if let Err(e) = hil_interfaces::cleanup::remove(&domain) {
        eprintln!("hil: {e}");
    }
    result?
}

fn ping(domain: &str, plan: Plan) -> anyhow::Result<(Vec<f64>, u64)> {
    let (n, busy) = (plan.n, plan.busy);
    apply_realtime("bench ping", plan.rt);
    let d = Domain::open(domain, "ping", false)?;
    let sub = d.subscriber(&topic::COMMAND, LOOP_BUFFER)?;
    let waker = d.waker(ServiceId::Plant)?;
    let publ = d.publisher(&topic::SENSOR)?.notifying(d.notifier(ServiceId::Controller, WakeReason::Tick)?);
    let (commands, wake_peer) = (d.topic(&topic::COMMAND)?, d.event(ServiceId::Controller)?);
    let until = monotonic_ns() + 10_000_000_000;
    while !(pubsub_counts(&commands).0 >= 1 && listener_count(&wake_peer) >= 1) {
        if monotonic_ns() > until {
            anyhow::bail!("the IPC peer did not appear within 10 s");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    warm_up(&[&publ, &sub]);
    let warm = 100;
    let pacer = Pacer::new(monotonic_ns() + 10_000_000, plan.period_ns).with_early_wake(plan.early_ns);
    let mut rtt = Vec::with_capacity(n as usize);
    let mut unanswered = 0;
    for k in 0..n + warm {
        if !busy {
            pacer.wait_for(&mut MonotonicClock, k);
        }
        let published = monotonic_ns();
        if busy {
            publ.publish(SensorSample::bare(k, published))?;
        } else {
            publ.send(SensorSample::bare(k, published))?;
        }
        let deadline = published + 5_000_000;
        let spin_until = published + plan.answer_spin_ns;
        let mut answered = false;
        let mut spinner = Spinner::default();
        'wait: loop {
            while let Some(c) = sub.next()? {
                if c.tick == k {
                    answered = true;
                    break 'wait;
                }
            }
            if busy && !spinner.pause() {
                continue;
            }
            let now = monotonic_ns();
            if now < spin_until {
                spinner.pause();
                continue;
            }
            if now >= deadline {
                break;
            }
            if !busy {
                waker.wait(Duration::from_nanos(deadline - now));
            }
        }
        if k >= warm {
            if answered {
                rtt.push((monotonic_ns() - published) as f64 / 1000.0);
            } else {
                unanswered += 1;
            }
        }
    }
    let _ = publ.send(SensorSample::bare(STOP_TICK, monotonic_ns()));
    Ok((rtt, unanswered))
}

/// `hil bench-peer`: answers every sensor-sized sample with a command-sized one.
pub fn peer(a: &PeerArgs) -> ExitCode {
    hil_runtime::exit_code("bench peer", peer_loop(a).map(|()| ExitCode::SUCCESS))
}

fn peer_loop(a: &PeerArgs) -> anyhow::Result<()> {
    apply_realtime(
        "bench peer",
        RtRequest {
            priority: a.priority,
            cpu: usize::try_from(a.cpu).ok(),
            lock_memory: a.priority > 0,
            background: false,
        },
    );
    let d = Domain::open(&a.domain, "pong", false)?;
    let waker = d.waker(ServiceId::Controller)?;
    let sub = d.subscriber(&topic::SENSOR, LOOP_BUFFER)?;
    let publ = d.publisher(&topic::COMMAND)?.notifying(d.notifier(ServiceId::Plant, WakeReason::Command)?);
    let spin = a.spin_us as u64 * 1000;
    let period = a.period_us as u64 * 1000;
    let mut expected: Option<u64> = None;
    let idle_until = monotonic_ns() + 60_000_000_000;
    let mut spinner = Spinner::default();
    loop {
        match expected {
            _ if a.busy => {
                if !sub.has_samples() && !spinner.pause() {
                    continue;
                }
            }
            // the same bounded spin-then-block as the controller's
            Some(due) if spin > 0 => {
                let open = due.saturating_sub(spin);
                // a wake-up before the window without a sample (the notification of the one
                // already answered) blocks again, as the controller's window does
                loop {
                    let now = monotonic_ns();
                    if now >= open || sub.has_samples() {
                        break;
                    }
                    waker.wait(Duration::from_nanos(open - now));
                }
                while !sub.has_samples() && monotonic_ns() < open + 2 * spin {
                    std::hint::spin_loop();
                }
                waker.poll();
            }
            _ => {
                waker.wait(Duration::from_millis(100));
            }
        }
        while let Some(s) = sub.next()? {
            if s.tick == STOP_TICK {
                return Ok(());
            }
            let woke = monotonic_ns();
            let answer = if a.busy { Outbox::publish } else { Outbox::send };
            answer(
                &publ,
                Command {
                    tick: s.tick,
                    sensor_received_mono_ns: woke,
                    published_mono_ns: monotonic_ns(),
                    ..Default::default()
                },
            )?;
            expected = Some(s.published_mono_ns + period);
        }
        if monotonic_ns() > idle_until {
            anyhow::bail!("no stop sample within 60 s");
        }
    }
}
