//! Exit codes of the launcher's subcommands as the README lists them: 2 invalid input,
//! 1 I/O and other errors (3, a failed run, is covered where runs fail).
mod common;

use std::process::Command;

use common::*;

fn hil(args: &[&str]) -> std::process::Output {
    Command::new(HIL).args(args).output().expect("hil runs")
}

#[test]
fn compare_refuses_bad_input_with_2_and_fails_on_io_with_1() {
    for args in
        [&["compare", "--durations", "1,2"][..], &["compare", "--mode", "realtime"], &["compare", "--duration", "3"]]
    {
        let o = hil(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).starts_with("error: --"), "{args:?}: {}", stderr(&o));
    }
    // an output folder that cannot be created: every run and the tables' files fail on I/O
    let o = hil(&["compare", "--durations", "4,2,10", "--jobs", "1", "--out", "/dev/null/compare"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("/dev/null/compare"), "{}", stderr(&o));
}

#[test]
fn bench_and_target_refuse_bad_options_with_2() {
    let o = hil(&["bench", "--seconds", "0"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("error: bench: --seconds"), "{}", stderr(&o));
    let o = hil(&["target", "--domain", &unique_domain("target"), "0.01", "--limits", "1,2"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--limits"), "{}", stderr(&o));
}

/// `hil run` lockstep of `seconds` in a fresh domain, `args` after.
fn short_run(seconds: &str, args: &[&str]) -> Command {
    let mut c = Command::new(HIL);
    c.args(["run", "--mode", "lockstep", "--duration", seconds, "--domain", &unique_domain("rec")]).args(args);
    c
}

#[test]
fn nothing_recorded_is_overwritten_and_no_run_goes_into_a_live_domain() {
    // a run's record: a second run into the folder is refused, the record as it was
    let out = out_dir("record");
    let o = short_run("0.5", &[]).arg("--out").arg(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    let files = ["summary.json", "ticks.csv", "run.mcap", "scenario.toml"];
    let before: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(out.join(f)).unwrap()).collect();
    let o = short_run("1", &[]).arg("--out").arg(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    let e = stderr(&o);
    assert!(e.contains("holds a run's record already (summary.json, ticks.csv, run.mcap, scenario.toml)"), "{e}");
    assert_eq!(e.trim().lines().filter(|l| l.starts_with("error:")).count(), 1, "{e}");
    let after: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(out.join(f)).unwrap()).collect();
    assert!(before == after, "the record was touched");

    // a comparison and a frequency response: refused before any run
    for (command, file, what) in
        [("compare", "compare.json", "a comparison"), ("freqresp", "freqresp.json", "a frequency response")]
    {
        let dir = out_dir(command);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(file), "{}\n").unwrap();
        let o = hil(&[command, "--out", dir.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{command}: {:?}", said(&o));
        assert!(stderr(&o).contains(&format!("holds {what} already ({file})")), "{command}: {:?}", said(&o));
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "{command} wrote nothing");
    }

    // a live domain: refused, its would-be --out not created
    let (domain, live_out) = (unique_domain("live"), out_dir("live"));
    let mut live = spawn_lockstep(&domain, &live_out, 300, &[]);
    wait_for_ticks(&domain, 0, std::time::Duration::from_secs(60));
    // (meanwhile: every shared-memory object of the live run is its user's alone)
    for f in hil_interfaces::cleanup::inspect(&domain).files.iter().filter(|f| f.starts_with("/dev/shm")) {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(f).map_or(0, |m| m.permissions().mode() & 0o777);
        assert_eq!(mode, 0o600, "{}: {mode:o}", f.display());
    }
    let second = out_dir("second");
    let o = Command::new(HIL)
        .args(["run", "--mode", "lockstep", "--duration", "1", "--domain", &domain, "--out"])
        .arg(&second)
        .output()
        .unwrap();
    // SAFETY: signalling a child this test started
    unsafe { libc::kill(live.id() as i32, libc::SIGINT) };
    let ended = live.wait().unwrap();
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    assert!(stderr(&o).contains(&format!("--domain {domain}: in use by a live run")), "{:?}", said(&o));
    assert!(!second.exists(), "a refused run creates no folder");
    assert!(ended.code().is_some(), "the live run ended on its own terms: {ended:?}");
    let summary = std::fs::read_to_string(live_out.join("summary.json")).unwrap();
    assert!(summary.contains("\"interrupted\""), "the live run went on until stopped: {summary}");

    // a tool attached first (a monitor, a watcher waiting for the run) is no run
    let watched = unique_domain("watched");
    let watcher = hil_interfaces::Domain::open(&watched, "watcher", false).unwrap();
    let o = Command::new(HIL)
        .args(["run", "--mode", "lockstep", "--duration", "0.5", "--domain", &watched, "--out"])
        .arg(out_dir("watched"))
        .output()
        .unwrap();
    drop(watcher);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    // (the watcher outlived the run's own clean-up: what is left is this test's to remove)
    hil_interfaces::cleanup::remove(&watched).unwrap();
    assert!(hil_interfaces::cleanup::inspect(&watched).files.is_empty());

    // two runs started together without --out: two folders, each a whole record
    let cwd = out_dir("cwd");
    std::fs::create_dir_all(&cwd).unwrap();
    let both: Vec<_> = (0..2)
        .map(|_| short_run("1", &[]).current_dir(&cwd).stderr(std::process::Stdio::piped()).spawn().unwrap())
        .collect();
    for c in both {
        let o = c.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    }
    let mut dirs: Vec<_> = std::fs::read_dir(cwd.join("runs")).unwrap().map(|d| d.unwrap().path()).collect();
    dirs.sort();
    assert_eq!(dirs.len(), 2, "{dirs:?}");
    for d in &dirs {
        let rows = std::fs::read_to_string(d.join("ticks.csv")).unwrap().lines().count();
        assert_eq!(rows, 2001, "{}: a header and 2000 ticks", d.display());
    }
    let _ = std::fs::remove_dir_all(&cwd);
}

#[test]
fn a_comparison_stopped_by_the_user_exits_0_and_ranks_nothing() {
    let out = out_dir("compare_stop");
    let mut child = Command::new(HIL)
        .args(["compare", "--durations", "4,2,10", "--jobs", "1", "--out"])
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // once the first run has finished
    let first_done = || {
        std::fs::read_dir(&out).into_iter().flatten().flatten().any(|profile| {
            std::fs::read_dir(profile.path())
                .into_iter()
                .flatten()
                .flatten()
                .any(|r| r.path().join("summary.json").exists())
        })
    };
    let t = std::time::Instant::now();
    while !first_done() && child.try_wait().unwrap().is_none() {
        assert!(t.elapsed() < std::time::Duration::from_secs(120), "no run finished");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // SAFETY: kill(2) on this test's child
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    assert!(stderr(&o).contains("hil: comparison stopped, "), "{:?}", said(&o));
    assert!(!out.join("compare.json").exists() && !out.join("report.html").exists(), "no tables of a part");
    assert!(!String::from_utf8_lossy(&o.stdout).contains("Table"), "{:?}", said(&o));
    let _ = std::fs::remove_dir_all(&out);
}
