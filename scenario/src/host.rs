//! The defaults that depend on the host (`realtime.priority = "auto"`,
//! `timing.controller_wait = "auto"`), resolved once per run: by the launcher, which records
//! the numbers in the run's `scenario.toml`, or by a service started by hand. One rule,
//! [`resolve_with`], pure; [`resolve_auto`] asks the host.
use hil_node::{Mode, WaitStrategy, AUTO_FIFO_PRIORITY, AUTO_SPIN_PERIOD_US, PRIORITY_AUTO};

use crate::Scenario;

/// Whether this process may use SCHED_FIFO at `priority`: tried on a throw-away thread (its
/// policy ends with it), so root without `CAP_SYS_NICE` in a container, an rtprio limit or a
/// cgroup without real-time runtime all answer as they will for the services. `Err` says
/// why not.
pub fn fifo_permitted(priority: u32) -> Result<(), String> {
    let probe = std::thread::spawn(move || {
        let p = libc::sched_param { sched_priority: priority as libc::c_int };
        // SAFETY: a valid sched_param; pid 0 is the calling (throw-away) thread only.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error().to_string())
        }
    });
    probe.join().unwrap_or_else(|_| Err("the probe thread panicked".into()))
}

/// `s` with its `"auto"` values chosen, and the warnings to print once. `fifo` is the host's
/// answer to [`fifo_permitted`] for [`AUTO_FIFO_PRIORITY`] (asked only in real time).
///
/// * `realtime.priority = "auto"`: lockstep 0 (no deadlines; FIFO there only starves the
///   rest of the host); real time [`AUTO_FIFO_PRIORITY`] where permitted, else 0 with one
///   warning naming why and how to allow it.
/// * `timing.controller_wait = "auto"`: `spin` at T ≤ [`AUTO_SPIN_PERIOD_US`] in real time,
///   within ±[`auto_spin_us`] of the sample, else `block`.
/// * Never a combination [`Scenario::validate`] refuses ([`Scenario::spin_starves_a_peer`]):
///   there an automatic spin blocks instead, and an automatic priority under an explicit
///   spin stays 0 (each with a warning).
pub fn resolve_with(s: &Scenario, fifo: impl FnOnce() -> Result<(), String>) -> (Scenario, Vec<String>) {
    let mut r = s.clone();
    let mut warnings = Vec::new();
    let realtime = s.run.mode == Mode::Realtime;
    let auto_wait = s.timing.controller_wait == WaitStrategy::Auto;
    if auto_wait {
        let spin = realtime && s.timing.period_us <= AUTO_SPIN_PERIOD_US;
        r.timing.controller_wait = if spin { WaitStrategy::Spin } else { WaitStrategy::Block };
        if spin {
            r.timing.spin_us = auto_spin_us(s.timing.spin_us, s.timing.period_us);
        }
    }
    if s.realtime.priority == PRIORITY_AUTO {
        r.realtime.priority = 0;
        if realtime {
            match fifo() {
                Ok(()) => r.realtime.priority = AUTO_FIFO_PRIORITY,
                Err(why) => warnings.push(format!(
                    "realtime.priority = \"auto\": SCHED_FIFO is not permitted here ({why}); running with the default \
                     scheduler. To allow it: run as root, grant CAP_SYS_NICE (sudo setcap cap_sys_nice+ep \
                     target/release/hil) or raise the rtprio limit to {AUTO_FIFO_PRIORITY} (ulimit -r, or `rtprio \
                     {AUTO_FIFO_PRIORITY}` in /etc/security/limits.conf); or set realtime.priority = 0 to silence this"
                )),
            }
        }
    }
    if r.spin_starves_a_peer().is_some() {
        if auto_wait {
            r.timing.controller_wait = WaitStrategy::Block;
            warnings.push(
                "timing.controller_wait = \"auto\": blocking, not spinning: the controller is pinned to the CPU of \
                 a peer it could starve (a SCHED_FIFO spin there would hold that CPU from it)"
                    .into(),
            );
        } else if s.realtime.priority == PRIORITY_AUTO {
            r.realtime.priority = 0;
            warnings.push(
                "realtime.priority = \"auto\": 0, not SCHED_FIFO: the spinning waiter is pinned to the CPU of \
                 a peer it could starve (a SCHED_FIFO spin there would hold that CPU from it)"
                    .into(),
            );
        }
    }
    (r, warnings)
}

/// The half-width of an automatic spin window: `timing.spin_us`, at most T/4. A window of
/// ±T/2 is the whole period: at T = 100 µs and `spin_us` = 50 the controller's thread took
/// 65 % of a CPU at SCHED_FIFO against 40 % at ±25 µs, and 5 of 7 five-second runs
/// completed against 7 of 7 (the others ended as overruns, one CPU stalled for
/// milliseconds). ±T/4 still opens 25 µs before t_k, which covers the controller's own
/// wake-up (p99 38.6 µs late at SCHED_FIFO on the development VM, against a window opened
/// before t_k and the plant's sample due after it).
pub fn auto_spin_us(spin_us: u32, period_us: u32) -> u32 {
    spin_us.min(period_us / 4).max(1)
}

/// [`resolve_with`] on this host: the scenario with its `"auto"` values chosen, and the
/// warnings to print once (what `hil run` records, and what `hil bench` baselines use).
pub fn resolve_auto(s: &Scenario) -> (Scenario, Vec<String>) {
    resolve_with(s, || fifo_permitted(AUTO_FIFO_PRIORITY))
}

/// The start-up line's account of what `"auto"` became (`original` as loaded, `resolved` as
/// it runs); `None` where nothing was automatic.
pub fn describe_auto(original: &Scenario, resolved: &Scenario) -> Option<String> {
    let mut parts = Vec::new();
    if original.realtime.priority == PRIORITY_AUTO {
        parts.push(match resolved.realtime.priority {
            0 if resolved.run.mode == Mode::Lockstep => {
                "default scheduler (realtime.priority = auto: lockstep has no deadlines)".to_string()
            }
            0 => "default scheduler (realtime.priority = auto: SCHED_FIFO not available)".to_string(),
            p => format!(
                "SCHED_FIFO {p} for plant and controller, {} for the trajectory, {} for the logger (realtime.priority = \
                 auto)",
                p - 1,
                p.saturating_sub(2)
            ),
        });
    }
    if original.timing.controller_wait == WaitStrategy::Auto && resolved.run.mode == Mode::Realtime {
        parts.push(format!(
            "the controller {} (timing.controller_wait = auto, T = {} µs)",
            match resolved.timing.controller_wait {
                WaitStrategy::Spin => format!("spins for its sample (±{} µs)", resolved.timing.spin_us),
                _ => "blocks for its sample".to_string(),
            },
            resolved.timing.period_us
        ));
    }
    (!parts.is_empty()).then(|| parts.join("; "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(o: &[&str]) -> Scenario {
        Scenario::load(None, &o.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap()
    }
    fn granted() -> Result<(), String> {
        Ok(())
    }
    fn refused() -> Result<(), String> {
        Err("Operation not permitted (os error 1)".into())
    }

    #[test]
    fn auto_priority_is_fifo_80_in_real_time_where_permitted_else_0_with_one_warning() {
        let s = load(&[]);
        assert_eq!((s.realtime.priority, s.timing.controller_wait), (PRIORITY_AUTO, WaitStrategy::Auto));
        let (r, w) = resolve_with(&s, granted);
        assert_eq!((r.realtime.priority, r.timing.controller_wait, w.len()), (80, WaitStrategy::Block, 0));
        let (r, w) = resolve_with(&s, refused);
        assert_eq!(r.realtime.priority, 0);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("realtime.priority") && w[0].contains("CAP_SYS_NICE") && w[0].contains("not permitted"));
        // lockstep: never FIFO, and the host is not even asked
        let (r, w) = resolve_with(&load(&["run.mode=lockstep"]), || panic!("asked"));
        assert_eq!((r.realtime.priority, w.len()), (0, 0));
        // a number is kept, whatever the host
        let (r, _) = resolve_with(&load(&["realtime.priority=50"]), || panic!("asked"));
        assert_eq!(r.realtime.priority, 50);
        assert!(r.validate().is_ok() && Scenario::from_toml(&r.to_toml()).unwrap() == r, "recorded as a number");
    }

    #[test]
    fn auto_wait_spins_at_200_us_and_below_in_real_time() {
        for (t, tau, spin) in [(100, 20, true), (200, 40, true), (250, 50, false), (500, 100, false)] {
            let s = load(&[
                &format!("timing.period_us={t}"),
                &format!("timing.io_delay_us={tau}"),
                &format!("timing.wake_early_us={}", t / 2),
                "timing.spin_us=10",
            ]);
            let (r, _) = resolve_with(&s, granted);
            let want = if spin { WaitStrategy::Spin } else { WaitStrategy::Block };
            assert_eq!(r.timing.controller_wait, want, "T = {t} µs");
        }
        let (r, _) = resolve_with(&load(&["timing.controller_wait=spin"]), granted);
        assert_eq!(r.timing.controller_wait, WaitStrategy::Spin, "an explicit choice is kept");
    }

    #[test]
    fn an_automatic_spin_window_is_at_most_a_quarter_period_either_side() {
        let at = |t: u32, spin: u32, wait: &str| {
            let s = load(&[
                &format!("timing.period_us={t}"),
                &format!("timing.io_delay_us={}", t / 5),
                &format!("timing.wake_early_us={}", t / 2),
                &format!("timing.spin_us={spin}"),
                &format!("timing.controller_wait={wait}"),
            ]);
            let (r, _) = resolve_with(&s, granted);
            assert!(r.validate().is_ok());
            (r.timing.controller_wait, r.timing.spin_us, describe_auto(&s, &r))
        };
        let (wait, spin_us, line) = at(100, 50, "auto");
        assert_eq!((wait, spin_us), (WaitStrategy::Spin, 25));
        assert!(line.unwrap().contains("spins for its sample (±25 µs)"));
        assert_eq!(at(200, 50, "auto").1, 50, "±50 µs is a quarter of 200 µs");
        assert_eq!(at(100, 10, "auto").1, 10, "a narrower window is kept");
        assert_eq!(at(100, 50, "spin").1, 50, "an explicit spin is used as written");
        assert_eq!(at(500, 50, "auto").1, 50, "a blocking wait keeps the key as it was");
        assert_eq!(auto_spin_us(50, 2), 1, "never a window of 0");
    }

    #[test]
    fn auto_never_resolves_to_a_refused_combination() {
        let pinned = [
            "realtime.cpu_plant=0",
            "realtime.cpu_controller=0",
            "timing.period_us=100",
            "timing.io_delay_us=20",
            "timing.wake_early_us=50",
            "timing.spin_us=10",
        ];
        let (r, w) = resolve_with(&load(&pinned), granted);
        assert_eq!((r.realtime.priority, r.timing.controller_wait), (80, WaitStrategy::Block));
        assert!(r.validate().is_ok() && w.len() == 1 && w[0].contains("controller_wait"), "{w:?}");
        let spin: Vec<&str> = pinned.iter().copied().chain(["timing.controller_wait=spin"]).collect();
        let (r, w) = resolve_with(&load(&spin), granted);
        assert_eq!((r.realtime.priority, r.timing.controller_wait), (0, WaitStrategy::Spin));
        assert!(r.validate().is_ok() && w.len() == 1 && w[0].contains("realtime.priority"), "{w:?}");
    }

    #[test]
    fn the_start_up_line_names_what_auto_became() {
        let s = load(&[]);
        let (r, _) = resolve_with(&s, granted);
        let line = describe_auto(&s, &r).unwrap();
        assert!(line.contains("SCHED_FIFO 80 for plant and controller") && line.contains("auto"), "{line}");
        assert_eq!(describe_auto(&r, &r), None, "nothing automatic in a recorded scenario");
    }
}
