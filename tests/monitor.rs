//! The live views of a run under tmux: `hil monitor` attached to a running domain (and
//! tuning it from its form and nudge keys), `hil run`'s progress line on a terminal, and
//! `hil domains`.
mod common;

use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::*;

static SERIAL: Mutex<()> = Mutex::new(());

fn have_tmux() -> bool {
    let ok = Command::new("tmux").arg("-V").output().is_ok_and(|o| o.status.success());
    if !ok {
        assert!(std::env::var("CI").map_or(true, |v| v != "true"), "CI=true but tmux is missing (.ci/run installs it)");
        eprintln!("SKIPPED: tmux is not installed");
    }
    ok
}

/// tmux on a server of the tests' own (not the user's, nor the user's `~/.tmux.conf`).
fn tmux() -> Command {
    let mut c = Command::new("tmux");
    c.args(["-L", "hil-tests", "-f", "/dev/null"]);
    c
}

struct Tmux(String);

impl Tmux {
    fn start(name: &str, command: &str) -> Self {
        let o = tmux().args(["new-session", "-d", "-s", name, "-x", "120", "-y", "40", command]).output().unwrap();
        assert!(o.status.success(), "tmux: {}", stderr(&o));
        Tmux(name.to_string())
    }
    fn capture(&self) -> String {
        let o = tmux().args(["capture-pane", "-p", "-t", &self.0]).output().unwrap();
        String::from_utf8_lossy(&o.stdout).to_string()
    }
    /// Waits until the pane shows `what`; returns the screen.
    fn wait_for(&self, what: &str, timeout: Duration) -> String {
        self.wait_until(what, |s| s.contains(what), timeout)
    }
    /// Waits until the screen is `ok` (`what` describes it); returns the screen.
    fn wait_until(&self, what: &str, ok: impl Fn(&str) -> bool, timeout: Duration) -> String {
        let t = Instant::now();
        loop {
            let s = self.capture();
            if ok(&s) {
                return s;
            }
            assert!(t.elapsed() < timeout, "'{what}' never appeared; the screen:\n{s}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Tmux {
    /// Types `text` as it is (no key names).
    fn type_text(&self, text: &str) {
        let o = tmux().args(["send-keys", "-t", &self.0, "-l", text]).output().unwrap();
        assert!(o.status.success(), "tmux: {}", stderr(&o));
    }
    /// Presses the named keys (`Enter`, `BSpace`, `Down`, `t`).
    fn press(&self, keys: &[&str]) {
        let o = tmux().args(["send-keys", "-t", &self.0]).args(keys).output().unwrap();
        assert!(o.status.success(), "tmux: {}", stderr(&o));
    }
    fn close(&self) {
        let _ = tmux().args(["kill-session", "-t", &self.0]).output();
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        self.close();
        // the session is named after the domain: after a failed assertion nothing of it may
        // outlive the test (the tests assert that a monitor leaves by itself)
        std::thread::sleep(Duration::from_millis(200));
        for pid in pids_of(&self.0, None) {
            // SAFETY: kill(2) on a process this test started.
            unsafe { libc::kill(pid, libc::SIGKILL) };
        }
    }
}

/// Waits up to `limit` for the processes of `domain` to be gone; how long it took.
fn gone_within(domain: &str, limit: Duration) -> Option<Duration> {
    let t = Instant::now();
    while t.elapsed() < limit {
        if pids_of(domain, None).is_empty() {
            return Some(t.elapsed());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    None
}

/// The number after `label` on the screen.
fn number_after(screen: &str, label: &str) -> Option<u64> {
    let rest = &screen[screen.find(label)? + label.len()..];
    rest.trim_start().split(|c: char| !c.is_ascii_digit()).next()?.parse().ok()
}

#[test]
fn the_monitor_shows_a_running_domain_whose_figures_change_and_its_end() {
    if !have_tmux() {
        return;
    }
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let domain = unique_domain("mon");
    let out = out_dir("mon");
    // attached before the run exists: it waits for the domain
    let tmux = Tmux::start(&domain, &format!("{HIL} monitor --domain {domain} --refresh-ms 100"));
    tmux.wait_for("waiting", Duration::from_secs(10));
    let mut run = Command::new(HIL)
        .args(["run", "--domain", &domain, "--duration", "6", "--set", "timing.max_consecutive_misses=100000"])
        .args(rt_priority())
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let first = tmux.wait_for("RUNNING", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1500));
    let second = tmux.wait_for("RUNNING", Duration::from_secs(5));
    for label in ["tick rate", "wake-up lateness", "loop latency", "p99", "misses", "z1 now", "plant"] {
        assert!(second.contains(label), "'{label}' missing:\n{second}");
    }
    let (a, b) = (number_after(&first, "tick "), number_after(&second, "tick "));
    assert!(a.is_some() && b > a, "the tick moves on: {a:?} → {b:?}\n{first}\n{second}");
    let rate = number_after(&second, "tick rate").unwrap();
    // about 2000 ticks/s in real time (a busy host delays ticks, and the plant catches up)
    assert!((1000..=3000).contains(&rate), "about 2000 ticks/s in real time, got {rate}\n{second}");

    // `hil domains` lists it as running, with its processes
    let o = Command::new(HIL).arg("domains").output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    let line = text.lines().find(|l| l.starts_with(&domain)).unwrap_or_else(|| panic!("{domain} not listed:\n{text}"));
    assert!(line.contains("running (realtime)") && line.contains("plant") && line.contains("logger"), "{line}");

    assert!(run.wait().unwrap().success());
    let end = tmux.wait_for("END OF RUN", Duration::from_secs(10));
    assert!(end.contains("completed") && end.contains("tick 12000 / 12000"), "{end}");
    assert!(end.contains("leaving in") && end.contains("any key"), "{end}");
    // by default it leaves a few seconds (5) after the end, by itself
    let left = gone_within(&domain, Duration::from_secs(15));
    assert!(left.is_some(), "the monitor still runs 15 s after the end of its run");
    println!("the monitor left {:.1} s after the end was first seen", left.unwrap().as_secs_f64());
}

/// The monitor's form and nudge keys tune a live real-time run as `hil tune` does: a bad
/// line and an unstable gain are refused with the reason on screen, keys typed into the form
/// stay text, an accepted change shows its tick, a marker in every plot and a line in the
/// list, and lands in params.csv; a monitor attached later lists the changes made before.
#[test]
fn the_monitor_tunes_a_live_run_from_its_form_and_marks_each_change() {
    if !have_tmux() {
        return;
    }
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let domain = unique_domain("montune");
    let out = out_dir("montune");
    let mut run = Command::new(HIL)
        .args(["run", "--domain", &domain, "--duration", "30", "--set", "timing.max_consecutive_misses=100000"])
        .args(rt_priority())
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let cmd = format!("{HIL} monitor --domain {domain} --refresh-ms 100 --exit-after-end 0");
    let tmux = Tmux::start(&domain, &cmd);
    // the gains panel: the key, then its value
    let gain = |s: &str, v: u64| number_after(s, "  circ.k1 ") == Some(v);
    let screen = tmux.wait_until("circ.k1 1800", |s| gain(s, 1800), Duration::from_secs(30));
    assert!(screen.contains("RUNNING") && screen.contains("changes: 0"), "{screen}");

    // the form takes q as text (the monitor stays), Backspace removes it, the hint shows the gains
    tmux.press(&["t"]);
    tmux.type_text("q");
    tmux.wait_for("> q█", Duration::from_secs(5));
    tmux.press(&["BSpace"]);
    let form = tmux.wait_for("> █", Duration::from_secs(5));
    assert!(form.contains("now: circ.beta=80000 circ.k1=1800 circ.k2=600 circ.k3=100 circ.kr=1000"), "{form}");
    // refused in the form, and refused by the gain check, the reason on screen
    tmux.type_text("circ.k1=fast");
    tmux.press(&["Enter"]);
    tmux.wait_for("refused: controller.circ.k1: \"fast\" is not a number", Duration::from_secs(5));
    tmux.press(&["t"]);
    tmux.type_text("circ.k1=20000");
    tmux.press(&["Enter"]);
    tmux.wait_for(
        "predicted unstable, the run keeps its gains; from 1800, up to 2470 keeps a",
        Duration::from_secs(30),
    );

    // two keys at once, accepted
    tmux.press(&["t"]);
    tmux.type_text("circ.k1=2200 circ.k2=700");
    tmux.press(&["Enter"]);
    let screen = tmux.wait_for("accepted from tick", Duration::from_secs(30));
    let at = number_after(&screen, "accepted from tick").unwrap();
    assert!(screen.contains(&format!("accepted from tick {at}: circ.k1 1800 → 2200, circ.k2 600 → 700")), "{screen}");
    let listed = format!("▲ tick {at} circ.k1 1800 → 2200, circ.k2 600 → 700");
    let screen = tmux.wait_for(&listed, Duration::from_secs(10));
    assert!(screen.contains("changes: 1") && gain(&screen, 2200), "{screen}");
    // a marker under each of the three plots once a snapshot past the tick has come
    let marked = |s: &str| s.lines().any(|l| l.matches('▲').count() == 3 && !l.contains("tick"));
    tmux.wait_until("a marker row with three markers", marked, Duration::from_secs(10));

    // a nudge: the second gain (circ.k1) × 1.1, the same path
    tmux.press(&["Down", "+"]);
    // (the answer's line; the list may show the change a frame before it)
    let screen = tmux.wait_for(": circ.k1 2200 → 2420", Duration::from_secs(30));
    let nudged = number_after(&screen, "accepted from tick").unwrap();
    assert!(nudged > at, "{screen}");

    // attached after both: it lists them from the run's record
    let late = Tmux::start(&format!("{domain}late"), &cmd);
    let screen = late.wait_for("changes: 2", Duration::from_secs(30));
    assert!(screen.contains(&listed) && screen.contains(&format!("▲ tick {nudged} circ.k1 2200 → 2420")), "{screen}");
    late.close();

    assert!(run.wait().unwrap().success());
    let params = std::fs::read_to_string(out.join("params.csv")).unwrap();
    let rows: Vec<&str> = params.lines().collect();
    assert_eq!(rows.len(), 4, "the three accepted keys: {params}");
    for (row, (tick, key, old, new)) in
        rows[1..].iter().zip([(at, "k1", 1800, 2200), (at, "k2", 600, 700), (nudged, "k1", 2200, 2420)])
    {
        assert!(row.starts_with(&format!("{tick},controller.circ.{key},{old},{new},tune/")), "{params}");
    }
    tmux.wait_for("END OF RUN", Duration::from_secs(10));
    tmux.close();
    assert!(gone_within(&domain, Duration::from_secs(5)).is_some(), "{:?}", pids_of(&domain, None));
    remove_domain(&domain);
}

/// A monitor whose terminal closes (the tmux pane killed: SIGHUP, then a hung-up
/// terminal) leaves at once, and one sent SIGTERM or SIGINT leaves cleanly — none of them
/// killed by the test.
#[test]
fn the_monitor_leaves_when_its_terminal_closes_and_on_sigterm_or_sigint() {
    if !have_tmux() {
        return;
    }
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // its pane closed
    let domain = unique_domain("monhup");
    let tmux = Tmux::start(&domain, &format!("{HIL} monitor --domain {domain} --refresh-ms 100"));
    tmux.wait_for("waiting", Duration::from_secs(10));
    assert_eq!(pids_of(&domain, None).len(), 1, "one monitor");
    tmux.close();
    let left = gone_within(&domain, Duration::from_secs(5));
    assert!(left.is_some(), "the monitor outlived its terminal: {:?}", pids_of(&domain, None));
    println!("terminal closed: the monitor left after {:.2} s", left.unwrap().as_secs_f64());
    drop(tmux);
    // a signal; the pane stays open, so the terminal is restored and the shell's line shows
    for (sig, name) in [(libc::SIGTERM, "SIGTERM"), (libc::SIGINT, "SIGINT")] {
        let domain = unique_domain("monsig");
        let cmd = format!("{HIL} monitor --domain {domain} --refresh-ms 100; echo monitor-exit-$?; sleep 30");
        let tmux = Tmux::start(&domain, &cmd);
        tmux.wait_for("waiting", Duration::from_secs(10));
        let pids = pids_of(&domain, None);
        assert_eq!(pids.len(), 1, "{pids:?}");
        // SAFETY: kill(2) on the monitor this test started.
        unsafe { libc::kill(pids[0], sig) };
        let left = gone_within(&domain, Duration::from_secs(5));
        assert!(left.is_some(), "{name}: the monitor still runs");
        let screen = tmux.wait_for("monitor-exit-", Duration::from_secs(5));
        assert!(screen.contains("monitor-exit-0"), "{name}: a clean exit\n{screen}");
        assert!(!screen.contains("waiting for the domain"), "{name}: the screen was restored\n{screen}");
    }
}

#[test]
fn hil_run_shows_a_progress_line_on_a_terminal() {
    if !have_tmux() {
        return;
    }
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let domain = unique_domain("prog");
    let out = out_dir("prog");
    let cmd = format!(
        "{HIL} run --domain {domain} --duration 4 --set timing.max_consecutive_misses=100000 {} --out {} ; sleep 30",
        rt_priority().join(" "),
        out.display()
    );
    let tmux = Tmux::start(&domain, &cmd);
    let a = tmux.wait_for("hil: tick", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(800));
    let b = tmux.wait_for("hil: tick", Duration::from_secs(5));
    let (ta, tb) = (number_after(&a, "hil: tick"), number_after(&b, "hil: tick"));
    assert!(ta.is_some() && tb > ta, "{ta:?} → {tb:?}\n{b}");
    assert!(b.contains("/8000 ") && b.contains("/4.0 s misses") && b.contains("|z1| 0."), "{b}");
    // the line is cleared at the end and the summary follows
    let end = tmux.wait_for("report:", Duration::from_secs(20));
    assert!(!end.contains("hil: tick"), "{end}");
}
