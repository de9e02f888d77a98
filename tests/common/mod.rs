//! Helpers of the process-level tests: every test gets its own iceoryx2 domain and output
//! folder, so tests run in parallel without seeing each other's services.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicU32, Ordering};

pub const HIL: &str = env!("CARGO_BIN_EXE_hil");

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A domain name no other test (or run) uses.
pub fn unique_domain(tag: &str) -> String {
    let n = COUNTER.fetch_add(1, Ordering::SeqCst);
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
    format!("t{tag}_{}_{n}_{nanos:x}", std::process::id())
}

/// A fresh, empty output folder under the target directory.
pub fn out_dir(tag: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(unique_domain(tag));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// `--set realtime.priority=80` where this process may use SCHED_FIFO (root, or an rtprio
/// limit of at least 80), else nothing. A real-time run on a host whose cores other
/// programs keep busy misses most of its deadlines without it (and the held commands then
/// breach the safety envelope), so the tests of real-time runs that are not about the
/// host's timing ask for it where it can be had.
pub fn rt_priority() -> Vec<&'static str> {
    let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: plain getters; `lim` is ours to fill.
    let may =
        unsafe { libc::geteuid() == 0 || (libc::getrlimit(libc::RLIMIT_RTPRIO, &mut lim) == 0 && lim.rlim_cur >= 80) };
    if may {
        vec!["--set", "realtime.priority=80"]
    } else {
        Vec::new()
    }
}

/// `hil run` with a fresh domain into `out`, plus `args`; a real-time run (no `lockstep` in
/// `args`) with [`rt_priority`].
pub fn hil_run(out: &Path, args: &[&str]) -> Output {
    let domain = unique_domain("run");
    let realtime = !args.iter().any(|a| a.contains("lockstep"));
    let rt = if realtime { rt_priority() } else { Vec::new() };
    Command::new(HIL)
        .args(["run", "--domain", &domain, "--out"])
        .arg(out)
        .args(args)
        .args(rt)
        .output()
        .expect("hil runs")
}

pub fn summary(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("summary.json"))
        .unwrap_or_else(|e| panic!("summary.json in {}: {e}", out.display()));
    serde_json::from_str(&text).expect("summary.json parses")
}

/// `ticks.csv` as rows of column → text. A torn last line (a process killed in the middle
/// of a write) is left out; a malformed line anywhere else fails.
pub fn ticks(out: &Path) -> Vec<HashMap<String, String>> {
    let mut r = csv::Reader::from_path(out.join("ticks.csv")).expect("ticks.csv");
    let headers = r.headers().unwrap().clone();
    let records: Vec<_> = r.records().collect();
    let n = records.len();
    records
        .into_iter()
        .enumerate()
        .filter_map(|(i, rec)| match rec {
            Ok(rec) => Some(headers.iter().zip(rec.iter()).map(|(h, v)| (h.to_string(), v.to_string())).collect()),
            Err(_) if i + 1 == n => None,
            Err(e) => panic!("ticks.csv line {}: {e}", i + 2),
        })
        .collect()
}

/// The columns that come from the sensor, setpoint and command streams and the plant's
/// true state: identical bit for bit between runs of the same scenario (floats are written
/// in shortest round-trip form, so equal text means equal bits).
pub const DETERMINISTIC: [&str; 19] = [
    "tick",
    "t_s",
    "x_d_m",
    "v_d_m_per_s",
    "a_d_m_per_s2",
    "j_d_m_per_s3",
    "x_m",
    "v_m_per_s",
    "x_meas_m",
    "v_meas_m_per_s",
    "p1_pa",
    "p2_pa",
    "p1_true_pa",
    "p2_true_pa",
    "u_v",
    "u_applied_v",
    "z1_m",
    "sensor_status",
    "command_status",
];

pub fn f(row: &HashMap<String, String>, col: &str) -> f64 {
    row[col].parse().unwrap_or_else(|_| panic!("column {col} = '{}'", row[col]))
}

/// `hil tune --domain domain ARGS…`, run to its end.
pub fn tune(domain: &str, args: &[&str]) -> Output {
    std::process::Command::new(HIL).args(["tune", "--domain", domain]).args(args).output().expect("hil tune runs")
}

/// A finished command's exit code and everything it printed (for an assertion's message).
pub fn said(o: &Output) -> (Option<i32>, String) {
    (o.status.code(), format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(o)))
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// Waits until the logger of `domain` reports more than `n` ticks done (its `hil/monitor`
/// snapshots; a busy host may take long to start a run), at most `timeout`.
pub fn wait_for_ticks(domain: &str, n: u64, timeout: std::time::Duration) {
    let t = std::time::Instant::now();
    let watcher = hil_interfaces::Domain::open(domain, "watcher", false).expect("joins the domain");
    let mut reader = None;
    loop {
        assert!(t.elapsed() < timeout, "{domain}: not past tick {n} after {timeout:?}");
        std::thread::sleep(std::time::Duration::from_millis(20));
        if reader.is_none() {
            reader = hil_interfaces::monitor::monitor_reader(&watcher, false).ok();
        }
        let mut past = false;
        if let Some(r) = &reader {
            while let Ok(Some(m)) = r.next() {
                past |= m.ticks > n;
            }
        }
        if past {
            return;
        }
    }
}

/// The ticks the logger of `domain` had recorded by the first `hil/monitor` snapshot this
/// reads (one every 100 ms), waiting at most `timeout` for one.
pub fn monitor_ticks(domain: &str, timeout: std::time::Duration) -> u64 {
    let t = std::time::Instant::now();
    let watcher = hil_interfaces::Domain::open(domain, "watcher", false).expect("joins the domain");
    let mut reader = None;
    loop {
        assert!(t.elapsed() < timeout, "{domain}: no monitor snapshot after {timeout:?}");
        if reader.is_none() {
            reader = hil_interfaces::monitor::monitor_reader(&watcher, false).ok();
        }
        if let Some(r) = &reader {
            let mut newest = None;
            while let Ok(Some(m)) = r.next() {
                newest = Some(m.ticks);
            }
            if let Some(n) = newest {
                return n;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// ME (m) of the scenario `toml` through the in-process loop, over its tracking window:
/// what the four processes must compute, bit for bit.
pub fn in_process_me_m(toml: &str) -> f64 {
    let s = hil_scenario::Scenario::from_toml(toml).unwrap();
    let ticks = s.ticks();
    let start = ticks - (s.window_s() / (s.timing.period_us as f64 * 1e-6)).round() as u64;
    let mut sim = hil_sim::Sim::new(hil_sim::SimConfig::from(&s));
    let mut me = 0.0f64;
    for k in 0..ticks {
        let r = sim.step();
        if k >= start {
            me = me.max((r.x_meas_m - r.x_d_m).abs());
        }
    }
    me
}

/// `hil run --mode lockstep --duration SECONDS --domain domain --out out EXTRA…` started in
/// the background (output discarded), once its logger is past tick 2000: a run to change live.
pub fn spawn_lockstep(domain: &str, out: &Path, seconds: u32, extra: &[&str]) -> std::process::Child {
    let run = std::process::Command::new(HIL)
        .args(["run", "--mode", "lockstep", "--duration", &seconds.to_string(), "--domain", domain])
        .args(extra)
        .arg("--out")
        .arg(out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("hil run starts");
    wait_for_ticks(domain, 2000, std::time::Duration::from_secs(60));
    run
}

/// Removes what a test's domain left in shared memory and checks nothing of it is left.
pub fn remove_domain(domain: &str) {
    if let Err(e) = hil_interfaces::cleanup::remove(domain) {
        panic!("{e}");
    }
    let left = hil_interfaces::cleanup::inspect(domain);
    assert!(left.files.is_empty(), "domain {domain} left {:?}", left.files);
}

/// Pids of the processes whose command line holds `--domain <domain>` (and `name`, if given).
pub fn pids_of(domain: &str, name: Option<&str>) -> Vec<i32> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(raw) = std::fs::read(e.path().join("cmdline")) else { continue };
        let args: Vec<String> = raw.split(|b| *b == 0).map(|a| String::from_utf8_lossy(a).to_string()).collect();
        let in_domain = args.windows(2).any(|w| w[0] == "--domain" && w[1] == domain);
        let named = name.is_none_or(|n| args.get(1).is_some_and(|a| a == n));
        if in_domain && named && args.first().is_some_and(|a| a.ends_with("hil")) {
            v.push(pid);
        }
    }
    v
}
