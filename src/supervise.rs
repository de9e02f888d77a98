//! The launcher's children: one process group it owns, every child reaped, the rest stopped
//! when one dies, and nothing left behind.
//!
//! * The services run in a process group of their own (so a terminal's Ctrl-C reaches the
//!   launcher alone, which forwards it as SIGTERM to the group), and each asks the kernel
//!   for SIGTERM when the launcher dies (`PR_SET_PDEATHSIG`): a launcher killed with
//!   SIGKILL leaves no orphan — each service stops cleanly (the plant's last act is 0 V).
//! * A child that dies (a signal, or an exit code other than 0 and 3) ends the run. A dead
//!   controller or trajectory is the plant's to detect (it ends the run as a dead peer, at
//!   0 V); the rest get SIGTERM 3 s after the death at the latest (at once for a dead plant
//!   or logger), and whatever still runs 5 s after it gets SIGKILL.
//! * After a normal end (the plant exits), the others finish by themselves; whatever still
//!   runs after 3 s gets SIGTERM, after 5 s SIGKILL. A child found stopped (SIGSTOP) then
//!   is named as the failure. Those limits count time without progress: while a child
//!   still works (it is runnable, or its CPU time grew in the last half second — a logger
//!   starved of CPU on a busy host, still writing the record) the SIGTERM waits, and the
//!   SIGKILL spares it (not a stopped or idle one), for [`MAX_PATIENCE`] at most. A child held stopped for 2 s ends the run — the logger in real
//!   time only after `logger.stall_ms` + 1 s: until then it is the plant's to judge.
//! * Once the clock owner has ended the run (it exited), a child found stopped then cannot
//!   follow the end by itself: it is named as the failure and gets SIGTERM and SIGCONT at
//!   once, SIGKILL [`STOPPED_GRACE`] later unless it is at work by then (a resumed logger
//!   writing its record keeps the usual limits), so the launcher exits within a second of
//!   the plant (it waited for the 5 s SIGKILL before).
//! * A service the launcher did not start (`hil run --external NAME`, an [`Outsider`]) must
//!   announce itself within `timing.startup_timeout_ms`, else the run is stopped with it
//!   named; an outside clock owner is then watched by its pid, and its exit is the end of
//!   the run as a child's would be.
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, Command, ExitStatus};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

pub use hil_logger::Failure;
use hil_node::{process_liveness, Liveness};

/// How the children ended.
#[derive(Debug)]
pub struct Ended {
    /// (name, exit status) of every child, in start order.
    pub statuses: Vec<(&'static str, ExitStatus)>,
    /// The first child that died (or an outsider that never joined), if one did.
    pub failure: Option<Failure>,
    /// An [`Outsider`] never announced itself: the run did not start.
    pub outsider_missing: bool,
}

/// What an exit status says, in words.
pub fn describe(status: ExitStatus) -> String {
    if let Some(sig) = status.signal() {
        let name = match sig {
            libc::SIGKILL => "SIGKILL",
            libc::SIGTERM => "SIGTERM",
            libc::SIGINT => "SIGINT",
            libc::SIGSEGV => "SIGSEGV",
            libc::SIGABRT => "SIGABRT",
            libc::SIGHUP => "SIGHUP",
            _ => "signal",
        };
        format!("killed by signal {sig} ({name})")
    } else {
        format!("exited with code {}", status.code().unwrap_or(-1))
    }
}

/// What a service's exit status says, in words: [`describe`], and the cause behind the
/// logger's own exit code for a full disk.
pub fn describe_exit(name: &str, status: ExitStatus) -> String {
    match status.code() {
        Some(c)
            if name == "logger" && hil_runtime::ExitStatus::from_code(c) == Some(hil_runtime::ExitStatus::DiskFull) =>
        {
            format!("could not write its record: disk full (exited with code {c})")
        }
        Some(c) if hil_runtime::ExitStatus::from_code(c) == Some(hil_runtime::ExitStatus::Stopped) => {
            format!("stopped on a signal (SIGINT, SIGTERM or SIGHUP) before the end of the run (exited with code {c})")
        }
        _ => describe(status),
    }
}

/// Whether a service left on a stop signal before the run's end (exit 5).
pub fn stopped_by_signal(status: ExitStatus) -> bool {
    status.code().and_then(hil_runtime::ExitStatus::from_code) == Some(hil_runtime::ExitStatus::Stopped)
}

/// Whether an exit status is a service's own, orderly end (0: clean, 3: it ended the run
/// for a fault it detected and reported).
pub fn orderly(status: ExitStatus) -> bool {
    use hil_runtime::ExitStatus as S;
    matches!(status.code().and_then(S::from_code), Some(S::Clean | S::Fault))
}

/// The services of one run.
pub struct Group {
    children: Vec<(&'static str, Child, Option<ExitStatus>)>,
    pgid: libc::pid_t,
    patience: Vec<(&'static str, Duration)>,
}

/// The longest the end-of-run limits wait on for children that still make progress.
pub const MAX_PATIENCE: Duration = Duration::from_secs(600);

/// The same after a stop signal (Ctrl-C): a stop must stay prompt.
pub const INTERRUPT_PATIENCE: Duration = Duration::from_secs(20);

/// How often the children's progress is looked at once the end is known.
const PROGRESS_EVERY: Duration = Duration::from_millis(500);

/// What `/proc` says of a process: (any of its threads runnable, the CPU time of all of
/// them in clock ticks).
fn cpu_state(pid: u32) -> Option<(bool, u64)> {
    // after the command name: state (field 3) … utime (14), stime (15)
    let fields = |path: std::path::PathBuf| -> Option<(bool, u64)> {
        let stat = std::fs::read_to_string(path).ok()?;
        let rest: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
        let cpu = rest.get(11)?.parse::<u64>().ok()? + rest.get(12)?.parse::<u64>().ok()?;
        Some((rest.first()? == &"R", cpu))
    };
    // the process's own line sums the CPU time of every thread, but its state is the main
    // thread's (a logger's main thread waits for its writer threads, which do the work)
    let (_, cpu) = fields(format!("/proc/{pid}/stat").into())?;
    let runnable = std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten()
        .flatten()
        .any(|t| fields(t.path().join("stat")).is_some_and(|f| f.0));
    Some((runnable, cpu))
}

/// A child that worked within this long still counts as at work: a process starved of CPU
/// runs only now and then, and its CPU time grows in steps of a clock tick (10 ms).
const AT_WORK_WITHIN: Duration = Duration::from_secs(3);

/// Whether a child works on, from two looks at it: runnable now, or its CPU time grew.
fn working(before: Option<u64>, now: Option<(bool, u64)>) -> bool {
    match (before, now) {
        (_, Some((true, _))) => true,
        (Some(b), Some((false, c))) => c > b,
        _ => false,
    }
}

/// A child woken from the stopped state at the end of the run: (its index, its CPU time then).
type Woken = (usize, Option<u64>);

/// How long a child found stopped after the end of the run (SIGTERM and SIGCONT sent) has to
/// exit before it gets SIGKILL.
pub const STOPPED_GRACE: Duration = Duration::from_millis(500);

/// A service of the run the launcher did not start (`hil run --external NAME`): it is looked
/// for in the run's domain until it announces itself, then watched by its pid.
pub struct Outsider<'a> {
    /// The service (`plant`, `controller`, `trajectory`, `logger`).
    pub name: &'static str,
    /// Its pid once it announced itself (`hil::Ready`), asked every 100 ms until it did.
    pub find: Box<dyn FnMut() -> Option<u32> + 'a>,
    /// By when it must have appeared (`timing.startup_timeout_ms` after the launcher began
    /// to look for it, before it started the others).
    pub deadline: Instant,
    /// `timing.startup_timeout_ms`, for the message.
    pub timeout_ms: u32,
}

impl Outsider<'_> {
    /// The failure of an outsider that never announced itself (printed unless `quiet`).
    fn missing(&self, quiet: bool) -> Failure {
        let how = format!("did not join the run within timing.startup_timeout_ms = {} ms", self.timeout_ms);
        if !quiet {
            say!("hil: the external {} {how}: stopping the run", self.name);
        }
        Failure { process: self.name.into(), how }
    }
}

/// How long a child may be held stopped before the launcher ends the run, unless
/// [`Group::allow_stopped`] says otherwise.
pub const STOPPED_LIMIT: Duration = Duration::from_secs(2);

impl Group {
    /// An empty group.
    pub fn new() -> Self {
        Self { children: Vec::new(), pgid: 0, patience: Vec::new() }
    }

    /// Lets the child `name` be held stopped for `limit` before the launcher steps in (the
    /// logger in real time: the plant itself ends the run after `logger.stall_ms`).
    pub fn allow_stopped(&mut self, name: &'static str, limit: Duration) {
        self.patience.push((name, limit));
    }

    fn stopped_limit(&self, name: &str) -> Duration {
        self.patience.iter().find(|(n, _)| *n == name).map_or(STOPPED_LIMIT, |p| p.1)
    }

    /// Starts `cmd` as the service `name`, in the group, to die with the launcher.
    pub fn spawn(&mut self, name: &'static str, mut cmd: Command) -> std::io::Result<()> {
        cmd.process_group(self.pgid);
        // SAFETY: prctl is async-signal-safe; the closure only calls it and getppid.
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong, 0, 0, 0) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd.spawn()?;
        if self.pgid == 0 {
            self.pgid = child.id() as libc::pid_t;
        }
        self.children.push((name, child, None));
        Ok(())
    }

    /// Sends `sig` to every child still running.
    pub fn signal(&mut self, sig: libc::c_int) {
        for (_, child, status) in &mut self.children {
            if status.is_none() {
                // SAFETY: plain kill(2) on our own child's pid.
                unsafe { libc::kill(child.id() as libc::pid_t, sig) };
            }
        }
    }

    fn poll(&mut self) -> Vec<(&'static str, ExitStatus)> {
        let mut new = Vec::new();
        for (name, child, status) in &mut self.children {
            if status.is_none() {
                if let Ok(Some(s)) = child.try_wait() {
                    *status = Some(s);
                    new.push((*name, s));
                }
            }
        }
        new
    }

    /// A child in the stopped state (SIGSTOP, or a debugger), if any.
    fn stopped_child(&self) -> Option<&'static str> {
        self.children
            .iter()
            .filter(|c| c.2.is_none())
            .find_map(|(name, child, _)| (process_liveness(child.id()) == Liveness::Stopped).then_some(*name))
    }

    fn running(&self) -> usize {
        self.children.iter().filter(|c| c.2.is_none()).count()
    }

    /// Which children still running are at work (see [`working`]: within the last
    /// [`AT_WORK_WITHIN`]), by child; `cpu` holds the CPU times of the previous look,
    /// `worked` when each child was last seen working.
    fn progress(&self, cpu: &mut Vec<Option<u64>>, worked: &mut Vec<Option<Instant>>, at_work: &mut Vec<bool>) {
        let n = self.children.len();
        cpu.resize(n, None);
        worked.resize(n, None);
        at_work.resize(n, false);
        for (i, (_, child, status)) in self.children.iter().enumerate() {
            if status.is_some() {
                at_work[i] = false;
                continue;
            }
            let now = cpu_state(child.id());
            // a stopped child is never at work, whatever it did before
            let stopped = process_liveness(child.id()) == Liveness::Stopped;
            if working(cpu[i], now) && !stopped {
                worked[i] = Some(Instant::now());
            }
            if stopped {
                worked[i] = None;
            }
            at_work[i] = worked[i].is_some_and(|t| t.elapsed() < AT_WORK_WITHIN);
            cpu[i] = now.map(|n| n.1);
        }
    }

    /// Sends SIGKILL to every child still running that is not at work (`at_work`, by child).
    fn kill_idle(&mut self, at_work: &[bool]) {
        for (i, (_, child, status)) in self.children.iter().enumerate() {
            if status.is_none() && !at_work.get(i).copied().unwrap_or(false) {
                // SAFETY: plain kill(2) on our own child's pid.
                unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGKILL) };
            }
        }
    }

    /// SIGTERM and SIGCONT to every child still running that is stopped (state T): it cannot
    /// follow the end of the run by itself. Returns them with their CPU time then, for a
    /// SIGKILL after [`STOPPED_GRACE`] unless they work by then ([`Group::kill_woken_idle`]).
    fn wake_stopped_to_end(&mut self) -> Vec<Woken> {
        let mut woken = Vec::new();
        for (i, (_, child, status)) in self.children.iter().enumerate() {
            if status.is_none() && process_liveness(child.id()) == Liveness::Stopped {
                let pid = child.id() as libc::pid_t;
                // SIGTERM first, so that it is pending when the child resumes
                // SAFETY: plain kill(2) on our own child's pid.
                unsafe {
                    libc::kill(pid, libc::SIGTERM);
                    libc::kill(pid, libc::SIGCONT);
                }
                woken.push((i, cpu_state(child.id()).map(|c| c.1)));
            }
        }
        woken
    }

    /// SIGKILL to the children of `woken` ([`Group::wake_stopped_to_end`]) still running and
    /// not at work. The logger is never killed here: resumed, it writes its record (perhaps
    /// waiting on the disk, with little CPU time to show for it) and is left to the usual
    /// limits, which spare a child that makes progress.
    fn kill_woken_idle(&mut self, woken: &[Woken]) {
        for &(i, cpu) in woken {
            let (name, child, status) = &self.children[i];
            if *name == "logger" {
                continue;
            }
            if status.is_none() && !working(cpu, cpu_state(child.id())) {
                // SAFETY: plain kill(2) on our own child's pid.
                unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGKILL) };
            }
        }
    }

    /// Supervises until every child is reaped. `clock_owner` is the service whose exit is the
    /// normal end of the run (a child, or the `outsider`); `stop` is the launcher's own stop
    /// signal.
    pub fn supervise(
        mut self,
        clock_owner: &str,
        mut outsider: Option<Outsider<'_>>,
        stop: &AtomicBool,
        quiet: bool,
    ) -> Ended {
        let mut failure: Option<Failure> = None;
        let started = Instant::now();
        // the outsider's pid once it announced itself; whether it never did
        let (mut outsider_pid, mut outsider_missing, mut outsider_gone) = (None::<u32>, false, false);
        // the children found stopped at the end of the run, and when they get SIGKILL
        let mut stopped_end: Option<(Instant, Vec<Woken>)> = None;
        let mut last_outsider_check = started.checked_sub(Duration::from_secs(1)).unwrap_or(started);
        let mut interrupted = false;
        // (when SIGTERM, when SIGKILL) once the end is known
        let mut deadlines: Option<(Instant, Instant)> = None;
        let mut terminated = false;
        let mut stopped_since: Option<(&'static str, Instant)> = None;
        let mut last_stop_check = Instant::now();
        let (mut cpu, mut worked, mut at_work) = (Vec::new(), Vec::new(), Vec::new());
        let (mut last_progress_check, mut patience_used) = (Instant::now(), Duration::ZERO);
        let mut limits_started = false;
        while self.running() > 0 {
            // a child held stopped (SIGSTOP) for 2 s (the logger in real time: logger.stall_ms
            // + 1 s) is as good as dead: a stopped plant would hold the others
            if last_stop_check.elapsed() >= Duration::from_millis(100) && deadlines.is_none() {
                last_stop_check = Instant::now();
                match (self.stopped_child(), stopped_since) {
                    (Some(name), Some((n, since))) if n == name && since.elapsed() >= self.stopped_limit(name) => {
                        if failure.is_none() && !interrupted {
                            failure = Some(Failure {
                                process: name.into(),
                                how: "stopped (SIGSTOP?) and not responding".into(),
                            });
                            if !quiet {
                                say!("hil: the {name} process is stopped and not responding: stopping the run");
                            }
                        }
                        self.signal(libc::SIGTERM);
                        terminated = true;
                        deadlines = Some((Instant::now(), Instant::now() + Duration::from_secs(3)));
                    }
                    (Some(name), Some((n, _))) if n == name => {}
                    (Some(name), _) => stopped_since = Some((name, Instant::now())),
                    (None, _) => stopped_since = None,
                }
            }
            if stop.load(Ordering::SeqCst) && !interrupted {
                interrupted = true;
                if !quiet {
                    say!("hil: interrupted, stopping the services (the plant's last act is 0 V)");
                }
                self.signal(libc::SIGTERM);
                terminated = true;
                let now = Instant::now();
                deadlines.get_or_insert((now, now + Duration::from_secs(5)));
            }
            // an outsider: announced within its time-out, then (the clock owner) watched
            let mut outside_end = false;
            // looked for at every turn until it has joined (a short lockstep run may be over
            // within 100 ms of its join), then every 100 ms
            let every = if outsider_pid.is_none() { Duration::ZERO } else { Duration::from_millis(100) };
            if let Some(o) = outsider.as_mut().filter(|_| last_outsider_check.elapsed() >= every) {
                last_outsider_check = Instant::now();
                if outsider_pid.is_none() && !outsider_missing {
                    outsider_pid = (o.find)();
                    if let (Some(pid), false) = (outsider_pid, quiet) {
                        say!("hil: the external {} joined (pid {pid})", o.name);
                    }
                    if outsider_pid.is_none() && Instant::now() >= o.deadline && !interrupted {
                        outsider_missing = true;
                        failure = failure.or_else(|| Some(o.missing(quiet)));
                        self.signal(libc::SIGTERM);
                        terminated = true;
                        let now = Instant::now();
                        deadlines = Some((now, now + Duration::from_secs(3)));
                    }
                }
                if let Some(pid) = outsider_pid {
                    if !outsider_gone && o.name == clock_owner && process_liveness(pid) == Liveness::Gone {
                        outsider_gone = true;
                        outside_end = true;
                    }
                }
            }
            let mut ended = self.poll();
            // the clock owner first: its exit makes the others' exits orderly
            ended.sort_by_key(|(name, _)| *name != clock_owner);
            let owner_ended = outside_end || ended.iter().any(|(name, _)| *name == clock_owner);
            if outside_end && deadlines.is_none() {
                // the outside clock owner's exit: the end of the run, as a child's would be
                if failure.is_none() && !interrupted {
                    failure = self
                        .stopped_child()
                        .map(|p| Failure { process: p.into(), how: "stopped (SIGSTOP?) and not responding".into() });
                    if let (Some(f), false) = (&failure, quiet) {
                        say!("hil: the {} process is {}: stopping the run", f.process, f.how);
                    }
                }
                let now = Instant::now();
                deadlines = Some((now + Duration::from_secs(3), now + Duration::from_secs(5)));
            }
            for (name, status) in ended {
                let now = Instant::now();
                // a service that left on the launcher's own SIGTERM (the end of the run, or a
                // fault already named) is following it, not failing
                let followed = (terminated || stop.load(Ordering::SeqCst)) && stopped_by_signal(status);
                if !orderly(status) && !followed && failure.is_none() && !interrupted {
                    // a service that gave up waiting for an outsider that never joined
                    // (its own start-up time-out, as long as the launcher's): the outsider
                    // (an early exit 1 is the service's own: e.g. a peer of another contract)
                    let gave_up = status.code() == Some(hil_runtime::ExitStatus::Error as i32);
                    let late = |o: &Outsider| now + Duration::from_millis(200) >= o.deadline;
                    if let Some(o) = outsider.as_mut().filter(|o| outsider_pid.is_none() && gave_up && late(o)) {
                        outsider_pid = (o.find)();
                        if outsider_pid.is_none() {
                            outsider_missing = true;
                            failure = Some(o.missing(quiet));
                            self.signal(libc::SIGTERM);
                            terminated = true;
                            deadlines = Some((now, now + Duration::from_secs(3)));
                            continue;
                        }
                    }
                    failure = Some(Failure { process: name.into(), how: describe_exit(name, status) });
                    if !quiet {
                        say!("hil: the {name} process {}: stopping the run", describe_exit(name, status));
                    }
                    // a dead controller or trajectory is the plant's to detect (it names the
                    // dead peer and ends at 0 V); give it 3 s before asking it to stop
                    let term = if name == clock_owner || name == "logger" { now } else { now + Duration::from_secs(3) };
                    deadlines = Some((term, now + Duration::from_secs(5)));
                } else if deadlines.is_none() {
                    // the end of the run (the plant), or a service that ended it for a fault
                    // it detected (exit 3: e.g. a plant gone silent): the rest follow
                    if failure.is_none() && !interrupted {
                        failure = self.stopped_child().map(|p| Failure {
                            process: p.into(),
                            how: "stopped (SIGSTOP?) and not responding".into(),
                        });
                        if let (Some(f), false) = (&failure, quiet) {
                            say!("hil: the {} process is {}: stopping the run", f.process, f.how);
                        }
                    }
                    if name == clock_owner
                        || status.code().and_then(hil_runtime::ExitStatus::from_code)
                            == Some(hil_runtime::ExitStatus::Fault)
                    {
                        deadlines = Some((now + Duration::from_secs(3), now + Duration::from_secs(5)));
                    }
                }
            }
            // the clock owner has ended the run: a child stopped now cannot follow it by itself
            if owner_ended && stopped_end.is_none() {
                stopped_end = Some((Instant::now() + STOPPED_GRACE, self.wake_stopped_to_end()));
            }
            if stopped_end.as_ref().is_some_and(|(at, woken)| Instant::now() >= *at && !woken.is_empty()) {
                let woken = stopped_end.as_mut().map(|(_, w)| std::mem::take(w)).unwrap_or_default();
                self.kill_woken_idle(&woken);
            }
            // the limits count time without progress: a child still at work moves both on
            // (and is spared the SIGKILL, a stopped or idle one is not), for MAX_PATIENCE at
            // most — INTERRUPT_PATIENCE after a stop signal, so Ctrl-C stays prompt
            if deadlines.is_some() && !limits_started {
                // counted from when the end is known, not from the start of the run
                limits_started = true;
                last_progress_check = Instant::now();
            }
            let cap = if interrupted { INTERRUPT_PATIENCE } else { MAX_PATIENCE };
            if let Some((term, kill)) = &mut deadlines {
                let since = last_progress_check.elapsed();
                if since >= PROGRESS_EVERY {
                    last_progress_check = Instant::now();
                    self.progress(&mut cpu, &mut worked, &mut at_work);
                    if at_work.iter().any(|w| *w) && patience_used < cap {
                        patience_used += since;
                        *term += since;
                        *kill += since;
                    } else if patience_used >= cap {
                        at_work.iter_mut().for_each(|w| *w = false);
                    }
                }
            }
            if let Some((term, kill)) = deadlines {
                let now = Instant::now();
                if now >= term && !terminated {
                    self.signal(libc::SIGTERM);
                    terminated = true;
                }
                // never a SIGKILL before the SIGTERM
                if now >= kill && terminated {
                    self.kill_idle(&at_work);
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // a run quicker than the outsider checks (a short lockstep run) still says it joined
        if let Some(o) = outsider.as_mut().filter(|_| outsider_pid.is_none() && !outsider_missing) {
            if let (Some(pid), false) = ((o.find)(), quiet) {
                say!("hil: the external {} joined (pid {pid})", o.name);
            }
        }
        let statuses = self.children.iter().map(|(n, _, s)| (*n, s.expect("reaped"))).collect();
        Ended { statuses, failure, outsider_missing }
    }
}

impl Drop for Group {
    /// A launcher that returns early (an error while starting) leaves no child behind.
    fn drop(&mut self) {
        if self.running() > 0 {
            self.signal(libc::SIGKILL);
            for (_, child, status) in &mut self.children {
                if status.is_none() {
                    *status = child.wait().ok();
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_child_works_on_while_runnable_or_while_its_cpu_time_grows() {
        assert!(working(None, Some((true, 5))), "runnable (waiting for a CPU)");
        assert!(working(Some(4), Some((false, 5))), "it ran since the last look");
        assert!(!working(Some(5), Some((false, 5))), "asleep and no CPU since: hung, or done");
        assert!(!working(None, Some((false, 5))), "the first look of a sleeper");
        assert!(!working(Some(5), None), "gone");
        // this process runs now
        let me = cpu_state(std::process::id()).unwrap();
        assert!(me.0, "the test itself is running");
    }

    #[test]
    fn exit_statuses_are_described() {
        assert_eq!(describe(ExitStatus::from_raw(9)), "killed by signal 9 (SIGKILL)");
        assert_eq!(describe(ExitStatus::from_raw(1 << 8)), "exited with code 1");
        assert!(orderly(ExitStatus::from_raw(3 << 8)) && orderly(ExitStatus::from_raw(0)));
        assert!(!orderly(ExitStatus::from_raw(15)));
    }
}
