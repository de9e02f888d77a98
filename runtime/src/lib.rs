//! What every service process needs from the OS: CLOCK_MONOTONIC, absolute-deadline sleeps
//! (no cumulative drift), optional SCHED_FIFO / CPU pinning / mlockall with one logged
//! warning when refused, logging and a shutdown flag for SIGINT/SIGTERM.

pub mod exit;
pub use exit::ExitStatus;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// CLOCK_MONOTONIC in nanoseconds.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: valid pointer to a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (`clock_nanosleep` with
/// `TIMER_ABSTIME`, restarted on EINTR). Returns at once if the deadline has passed.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: valid timespec, null remainder is allowed with TIMER_ABSTIME.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if rc != libc::EINTR {
            break;
        }
    }
}

mod fake_clock;
pub use fake_clock::FakeClock;

/// A source of time for the paced loop: the real clock, or a simulated one in tests.
pub trait Clock {
    /// Current time in ns.
    fn now_ns(&mut self) -> u64;
    /// Blocks until `deadline_ns`.
    fn sleep_until_ns(&mut self, deadline_ns: u64);
    /// Busy-waits until `deadline_ns` (the last stretch of an early wake-up).
    fn spin_until_ns(&mut self, deadline_ns: u64) {
        while self.now_ns() < deadline_ns {
            self.spin_pause();
        }
    }
    /// One pause of a busy wait: a spin-loop hint on a real clock; a simulated clock lets a
    /// little time pass, so that a spin bounded by the clock ends on it too.
    #[inline]
    fn spin_pause(&mut self) {
        std::hint::spin_loop();
    }
}

/// The host's CLOCK_MONOTONIC.
#[derive(Debug, Default, Clone, Copy)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&mut self) -> u64 {
        monotonic_ns()
    }
    fn sleep_until_ns(&mut self, deadline_ns: u64) {
        sleep_until_ns(deadline_ns)
    }
}

/// Absolute-deadline pacing: tick k is due at t_0 + k·T. A late wake-up is measured, never
/// absorbed into the schedule, so lateness does not accumulate (no drift).
///
/// With an early wake-up w > 0 the pacer sleeps only to t_k − w and spins on the clock for
/// the rest: the kernel timer's own lateness (tens to hundreds of µs on a loaded host) is
/// then absorbed by the spin whenever it is below w, at the price of w/T of one CPU.
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    t0_ns: u64,
    period_ns: u64,
    early_ns: u64,
}

impl Pacer {
    /// Ticks at `t0_ns + k·period_ns`, woken by the timer at the deadline itself.
    pub fn new(t0_ns: u64, period_ns: u64) -> Self {
        Self { t0_ns, period_ns, early_ns: 0 }
    }

    /// The same schedule, woken `early_ns` before each deadline and spinning to it.
    pub fn with_early_wake(self, early_ns: u64) -> Self {
        Self { early_ns: early_ns.min(self.period_ns), ..self }
    }

    /// The deadline t_k.
    #[inline]
    pub fn deadline_ns(&self, tick: u64) -> u64 {
        self.t0_ns + tick * self.period_ns
    }

    /// Sleeps until t_k (to t_k − w, then spins) and returns (t_k, wake time).
    pub fn wait_for<C: Clock>(&self, clock: &mut C, tick: u64) -> (u64, u64) {
        let d = self.deadline_ns(tick);
        if self.early_ns > 0 {
            clock.sleep_until_ns(d - self.early_ns.min(d));
            clock.spin_until_ns(d);
        } else {
            clock.sleep_until_ns(d);
        }
        (d, clock.now_ns())
    }
}

/// Real-time settings of one process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtRequest {
    /// SCHED_FIFO priority, 0 for none.
    pub priority: u32,
    /// CPU to pin to, `None` for no pinning.
    pub cpu: Option<usize>,
    /// Lock all current and future memory.
    pub lock_memory: bool,
    /// Run every thread in the background class (nice 19): for the
    /// services off a lockstep loop's critical path, which must never preempt it.
    pub background: bool,
}

/// What the OS granted of an [`RtRequest`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtGranted {
    /// SCHED_FIFO priority granted (0: none).
    pub priority: u32,
    /// CPU pinned to.
    pub cpu: Option<usize>,
    /// Memory locked.
    pub lock_memory: bool,
    /// The background class granted: `"nice19"`, or `None` (refused).
    pub background: Option<&'static str>,
}

/// Pins the calling thread to `cpu`; `false` when the OS refuses.
pub fn pin_thread(cpu: usize) -> bool {
    // SAFETY: cpu_set_t is plain data; sched_setaffinity reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// Keeps the calling thread off `cpu`: its affinity becomes the CPUs it may use now but that
/// one. `false` (and nothing changed) when that would leave no CPU or the OS refuses.
pub fn avoid_cpu(cpu: usize) -> bool {
    // SAFETY: cpu_set_t is plain data that sched_getaffinity fills and sched_setaffinity reads.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        let size = std::mem::size_of::<libc::cpu_set_t>();
        if libc::sched_getaffinity(0, size, &mut set) != 0 || !libc::CPU_ISSET(cpu, &set) {
            return false;
        }
        libc::CPU_CLR(cpu, &mut set);
        libc::CPU_COUNT(&set) > 0 && libc::sched_setaffinity(0, size, &set) == 0
    }
}

/// Applies `req` to the calling process, logging one warning for each part the OS refuses.
pub fn apply_realtime(service: &str, req: RtRequest) -> RtGranted {
    let mut g = RtGranted::default();
    // Linux lets a normal thread's timers fire up to 50 µs late ("timer slack") to batch
    // wake-ups; a loop paced at 500 µs wants its deadlines exact.
    // SAFETY: plain prctl on the calling thread.
    if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) } != 0 {
        tracing::warn!("{service}: cannot reduce the timer slack ({})", std::io::Error::last_os_error());
    }
    if let Some(cpu) = req.cpu {
        if pin_thread(cpu) {
            g.cpu = Some(cpu);
        } else {
            tracing::warn!(
                "{service}: pinning to CPU {cpu} refused ({}); running unpinned",
                std::io::Error::last_os_error()
            );
        }
    }
    if req.priority > 0 {
        let p = libc::sched_param { sched_priority: req.priority as libc::c_int };
        // SAFETY: valid sched_param.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
            g.priority = req.priority;
        } else {
            tracing::warn!(
                "{service}: SCHED_FIFO priority {} refused ({}); running with the default scheduler",
                req.priority,
                std::io::Error::last_os_error()
            );
        }
    }
    if req.background {
        g.background = background_class(service);
    }
    if req.lock_memory {
        // SAFETY: plain syscall.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            g.lock_memory = true;
        } else {
            tracing::warn!("{service}: mlockall refused ({}); memory may page", std::io::Error::last_os_error());
        }
    }
    g
}

/// Moves every thread of the process (threads started later inherit it) to nice 19, with one
/// warning where that is refused; `None` then. Not SCHED_IDLE: that class gets no CPU at all
/// while other programs keep the cores busy, and a lockstep follower that gets none (the
/// logger) holds the run up; nice 19 still gets its share (about 1.5 % of a core against
/// one busy nice-0 program) and, on an idle host, still yields to the loop's processes.
fn background_class(service: &str) -> Option<&'static str> {
    let tids: Vec<libc::pid_t> = std::fs::read_dir("/proc/self/task")
        .map(|d| d.filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok()).collect())
        .unwrap_or_default();
    let tids = if tids.is_empty() { vec![0] } else { tids };
    // SAFETY: plain syscall; on Linux PRIO_PROCESS with a tid sets that thread's nice value.
    if tids.iter().all(|&t| unsafe { libc::setpriority(libc::PRIO_PROCESS, t as libc::id_t, 19) } == 0) {
        return Some("nice19");
    }
    tracing::warn!("{service}: nice 19 not granted ({}); it may preempt the loop", std::io::Error::last_os_error());
    None
}

/// The process's SIGINT/SIGTERM flag: the handler is installed on the first call, later
/// calls return the same flag.
pub fn shutdown_flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        if let Err(e) = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst)) {
            tracing::warn!("cannot install the SIGINT/SIGTERM handler: {e}");
        }
        flag
    })
    .clone()
}

/// The exit code of a command: `Ok(code)` as it is; an error is printed as
/// `error: <context>: …` and gives [`ExitStatus::Error`].
pub fn exit_code<E: std::fmt::Display>(context: &str, r: Result<std::process::ExitCode, E>) -> std::process::ExitCode {
    r.unwrap_or_else(|e| {
        eprintln!("error: {context}: {e}");
        ExitStatus::Error.into()
    })
}

/// Logging to stderr, level from `HIL_LOG` (default `info`).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("HIL_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ =
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_target(false).try_init();
}

/// Resident set size of this process in bytes (from /proc/self/statm), if readable.
pub fn resident_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = s.split_whitespace().nth(1)?.parse().ok()?;
    // SAFETY: sysconf is always safe to call.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) } as u64;
    Some(pages * page)
}

/// A global allocator that counts allocations (process-wide, relaxed atomics) and forwards
/// to the system allocator. Every binary of the stack installs it, so services can report
/// how many allocations their tick loop made.
pub struct CountingAllocator;

static ALLOCATIONS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
static COUNTING: AtomicBool = AtomicBool::new(false);

thread_local! {
    /// This thread's allocations (const-initialised, no destructor: safe to touch from the
    /// allocator at any point of a thread's life).
    static THREAD_ALLOCATIONS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

#[inline]
fn count_allocation() {
    ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    let _ = THREAD_ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: forwards every call to the system allocator unchanged; only counts.
unsafe impl std::alloc::GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        count_allocation();
        COUNTING.store(true, Ordering::Relaxed);
        // SAFETY: the caller upholds GlobalAlloc's contract for this call; it is passed on as is.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: the caller upholds GlobalAlloc's contract for this call; it is passed on as is.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        count_allocation();
        // SAFETY: the caller upholds GlobalAlloc's contract for this call; it is passed on as is.
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        count_allocation();
        // SAFETY: the caller upholds GlobalAlloc's contract for this call; it is passed on as is.
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations so far in this process, or `None` when [`CountingAllocator`] is not installed.
pub fn allocations() -> Option<u64> {
    COUNTING.load(Ordering::Relaxed).then(|| ALLOCATIONS.load(Ordering::Relaxed))
}

/// Allocations so far by the calling thread, or `None` when [`CountingAllocator`] is not
/// installed: what a test counts, whatever other threads (the test harness's) do meanwhile.
pub fn thread_allocations() -> Option<u64> {
    COUNTING.load(Ordering::Relaxed).then(|| THREAD_ALLOCATIONS.with(|c| c.get()))
}

/// (allocations so far, resident bytes) of this process, each when available.
pub fn usage_snapshot() -> (Option<u64>, Option<u64>) {
    (allocations(), resident_bytes())
}

impl RtGranted {
    /// (priority, CPU, mlockall) as plain values.
    pub fn as_tuple(&self) -> (u32, Option<usize>, bool) {
        (self.priority, self.cpu, self.lock_memory)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pacing_is_absolute_and_does_not_drift() {
        let mut c = FakeClock::at(1_000).with_lateness(70_000);
        let p = Pacer::new(10_000, 500_000);
        for k in 0..1000 {
            let (d, w) = p.wait_for(&mut c, k);
            assert_eq!(d, 10_000 + k * 500_000);
            assert_eq!(w - d, 70_000, "lateness stays constant: no drift");
        }
    }

    #[test]
    fn an_early_wake_absorbs_timer_lateness_below_it() {
        // the timer fires 70 µs late: woken 150 µs early, the spin reaches t_k exactly
        let mut c = FakeClock::at(0).with_lateness(70_000);
        let p = Pacer::new(1_000_000, 500_000).with_early_wake(150_000);
        for k in 0..100 {
            let (d, w) = p.wait_for(&mut c, k);
            assert_eq!((d, w), (1_000_000 + k * 500_000, d), "tick {k}");
        }
        // lateness beyond the early wake is still measured, not hidden
        let mut c = FakeClock::at(0).with_lateness(200_000);
        let p = Pacer::new(1_000_000, 500_000).with_early_wake(50_000);
        let (d, w) = p.wait_for(&mut c, 3);
        assert_eq!(w - d, 150_000);
    }

    #[test]
    fn real_sleep_reaches_the_deadline() {
        let d = monotonic_ns() + 2_000_000;
        sleep_until_ns(d);
        assert!(monotonic_ns() >= d);
        // a past deadline returns at once
        let before = monotonic_ns();
        sleep_until_ns(before - 1);
        assert!(monotonic_ns() - before < 1_000_000_000);
    }
}
