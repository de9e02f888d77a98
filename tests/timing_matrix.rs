//! Every combination of the timing options — `timing.controller_wait` × `timing.lockstep_wait`
//! × `realtime.priority` (0 / 80) × `realtime.lock_memory` × pinning (none; one: every service
//! on CPU 0; split: plant and controller on CPU 0, trajectory and logger on CPU 1) — through
//! the real `hil run`, a 1 s real-time run and a 2000-tick lockstep run each. A combination
//! either runs (lockstep to completion; real time to completion or, on a busy host, to an
//! `overrun` whose failure names the late stage — never a dead peer, never an empty
//! failure, never a crash) or is refused before the run with exit 2, naming the keys and
//! the way out: a SCHED_FIFO spinner pinned beside a peer it can starve (the rule of
//! `Scenario::spin_starves_a_peer`, the table in docs/src/scenarios.md). Runs go one at a
//! time: real time needs a quiet host. Without the right to SCHED_FIFO the priority-80 runs
//! still run, with the services' warning.
mod common;

use std::process::Command;

use common::{summary, unique_domain, HIL};

#[derive(Debug, Clone, Copy, PartialEq)]
enum Pin {
    None,
    One,
    Split,
}

impl Pin {
    fn sets(self) -> Vec<String> {
        let cpus = match self {
            Pin::None => return Vec::new(),
            Pin::One => [0, 0, 0, 0],
            Pin::Split => [0, 0, 1, 1],
        };
        ["plant", "controller", "trajectory", "logger"]
            .iter()
            .zip(cpus)
            .flat_map(|(s, c)| ["--set".to_string(), format!("realtime.cpu_{s}={c}")])
            .collect()
    }
}

#[derive(Debug, Clone, Copy)]
struct Combo {
    controller_wait: &'static str,
    lockstep_wait: &'static str,
    priority: u32,
    lock_memory: bool,
    pin: Pin,
}

impl Combo {
    /// The rule: a SCHED_FIFO spinning waiter of this mode pinned beside a peer it can
    /// starve is refused — in real time any service beside the controller (one and split),
    /// in lockstep a trajectory or logger beside the plant and controller (one; in split
    /// the pair share CPU 0 and yield it to each other).
    fn refused(&self, realtime: bool) -> Option<&'static str> {
        let fifo = self.priority > 0;
        if realtime {
            (self.controller_wait == "spin" && fifo && self.pin != Pin::None).then_some("timing.controller_wait")
        } else {
            (self.lockstep_wait == "spin" && fifo && self.pin == Pin::One).then_some("timing.lockstep_wait")
        }
    }

    fn run(&self, realtime: bool) -> (std::process::Output, std::path::PathBuf) {
        let tag = format!(
            "mx_{}_{}_{}_{}_{:?}_{}",
            self.controller_wait,
            self.lockstep_wait,
            self.priority,
            self.lock_memory,
            self.pin,
            if realtime { "rt" } else { "ls" }
        );
        let out = common::out_dir(&tag);
        let mut args: Vec<String> =
            vec!["run".into(), "--domain".into(), unique_domain("mx"), "--out".into(), out.display().to_string()];
        // the envelope off in real time: on a busy host at priority 0 the held commands of a
        // streak of misses can breach it (the envelope's test, not this one's); here such a
        // streak must end as an overrun with its cause named
        let mode = if realtime { "realtime" } else { "lockstep" };
        let envelope = if realtime { "safety.enabled=false" } else { "safety.enabled=true" };
        args.extend(["--mode", mode, "--duration", "1", "--set", envelope].map(String::from));
        for (k, v) in [
            ("timing.controller_wait", self.controller_wait.to_string()),
            ("timing.lockstep_wait", self.lockstep_wait.to_string()),
            ("realtime.priority", self.priority.to_string()),
            ("realtime.lock_memory", self.lock_memory.to_string()),
        ] {
            args.extend(["--set".to_string(), format!("{k}={v}")]);
        }
        args.extend(self.pin.sets());
        (Command::new(HIL).args(&args).output().expect("hil runs"), out)
    }
}

#[test]
fn every_combination_of_the_timing_options_runs_or_is_refused_before_the_run() {
    let mut combos = Vec::new();
    for controller_wait in ["block", "spin"] {
        for lockstep_wait in ["block", "spin"] {
            for priority in [0, 80] {
                for lock_memory in [false, true] {
                    for pin in [Pin::None, Pin::One, Pin::Split] {
                        combos.push(Combo { controller_wait, lockstep_wait, priority, lock_memory, pin });
                    }
                }
            }
        }
    }
    let (mut refused, mut ran, mut overruns) = (0, 0, 0);
    for c in &combos {
        for realtime in [true, false] {
            let (o, out) = c.run(realtime);
            let err = String::from_utf8_lossy(&o.stderr);
            let what = format!("{c:?} {}", if realtime { "real time" } else { "lockstep" });
            let code = o.status.code().unwrap_or_else(|| panic!("{what}: killed by a signal\n{err}"));
            if let Some(key) = c.refused(realtime) {
                refused += 1;
                assert_eq!(code, 2, "{what}: refused before the run\n{err}");
                assert!(
                    err.contains(key) && err.contains("realtime.priority") && err.contains("\"block\""),
                    "{what}: the refusal names the keys and the alternative\n{err}"
                );
                assert!(!out.join("ticks.csv").exists(), "{what}: nothing ran");
                continue;
            }
            ran += 1;
            assert!(code == 0 || code == 3, "{what}: exit {code}\n{err}");
            let s = summary(&out);
            let end = s["end_reason"].as_str().unwrap_or("");
            if realtime {
                assert!(end == "completed" || end == "overrun", "{what}: end {end}, never a dead peer\n{err}");
                if end == "overrun" {
                    overruns += 1;
                    let how = s["failure"]["how"].as_str().unwrap_or("");
                    assert!(how.contains("every process alive") && how.contains("late"), "{what}: {how}");
                }
            } else {
                assert_eq!((end, code), ("completed", 0), "{what}\n{err}");
                assert_eq!(s["ticks"], 2000, "{what}");
            }
            let _ = std::fs::remove_dir_all(&out);
        }
    }
    println!("{ran} runs, {refused} refused, {overruns} real-time runs ended as an overrun (a busy host)");
    // real time: controller spin × FIFO × the other wait × lock_memory × (one, split);
    // lockstep: lockstep spin × FIFO × the other wait × lock_memory × one
    assert_eq!(refused, 2 * 2 * 2 + 2 * 2, "the refusals");
}
