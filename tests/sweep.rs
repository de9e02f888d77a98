//! `hil sweep`: the rows streamed, refusals before any run, resume after a kill or a stop, `--verify`
//! through the processes, shards gathered into the local run's bytes, the job manifests,
//! and the report's figures for a 1-D, a 2-D and a Monte Carlo sweep.
mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{out_dir, stderr, HIL};

/// A Monte Carlo sweep of two controllers over the issue's uncertainty set (short runs).
const MC: &str = r#"
[sweep]
base = "realistic"
controllers = ["circ", "pi"]
trajectories = ["20mm-0.5Hz"]
duration_s = 0.4
samples = 6
seed = 7
criteria = ["me_mm < 0.2"]

[[sweep.axis]]
key = "uncertainty.flow_gain_deviation"
uniform = [-0.2, 0.2]

[[sweep.axis]]
key = "uncertainty.bulk_modulus_deviation"
normal = { mean = 0.0, sd = 0.1, min = -0.3, max = 0.3 }
"#;

fn write_file(dir: &Path, name: &str, text: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn sweep(args: &[&str]) -> Output {
    Command::new(HIL).arg("sweep").args(args).output().expect("hil runs")
}

fn ok(o: &Output) {
    assert!(o.status.success(), "hil sweep: {:?}\n{}", o.status, stderr(o));
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn rows(csv: &Path) -> Vec<csv::StringRecord> {
    csv::Reader::from_path(csv).unwrap().records().map(|r| r.unwrap()).collect()
}

#[test]
fn a_sweep_streams_one_row_per_case_and_reports() {
    let dir = out_dir("sweep_mc");
    let file = write_file(&dir, "mc.toml", MC);
    let out = dir.join("out");
    let o = sweep(&[file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--jobs", "2"]);
    ok(&o);
    let head = csv::Reader::from_path(out.join("sweep.csv")).unwrap().headers().unwrap().clone();
    let cols: Vec<&str> = head.iter().collect();
    assert_eq!(
        cols,
        [
            "case",
            "controller",
            "trajectory",
            "seed",
            "uncertainty.flow_gain_deviation",
            "uncertainty.bulk_modulus_deviation",
            "me_mm",
            "mu_mm",
            "sigma_mm",
            "max_abs_u_v",
            "saturated_share",
            "end_reason",
            "ticks",
            "spectral_radius",
            "stable",
            "pass",
            "reproduce"
        ]
    );
    let rows = rows(&out.join("sweep.csv"));
    assert_eq!(rows.len(), 12);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r[0].parse::<usize>().unwrap(), i, "rows in case order");
        assert_eq!(&r[1], if i < 6 { "circ" } else { "pi" });
        let me: f64 = r[6].parse().unwrap();
        assert!(me > 0.0 && me.is_finite());
        assert_eq!(&r[11], "completed");
        assert_eq!(&r[12], "800");
        assert_eq!(&r[15], if me < 0.2 { "true" } else { "false" });
        assert!(r[16].starts_with("hil run --scenario scenarios/realistic.toml "), "{}", &r[16]);
    }
    // the same draws and noise seed for both controllers
    assert_eq!((&rows[0][3], &rows[0][4], &rows[0][5]), (&rows[6][3], &rows[6][4], &rows[6][5]));
    let json: serde_json::Value = serde_json::from_str(&read(&out.join("sweep.json"))).unwrap();
    let groups = json["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 2);
    for g in groups {
        let (p, lo, hi) =
            (g["p_fail"].as_f64().unwrap(), g["p_fail_95"][0].as_f64().unwrap(), g["p_fail_95"][1].as_f64().unwrap());
        assert!(lo <= p && p <= hi && hi - lo > 0.1, "{g}");
        let me = &g["metrics"]["me_mm"];
        assert!(me["p50"].as_f64() <= me["p95"].as_f64() && me["p95"].as_f64() <= me["worst"].as_f64());
    }
    assert_eq!(json["worst"].as_array().unwrap().len(), 10);
    assert_eq!(json["headline"][0]["ranking"].as_array().unwrap().len(), 2);
    let html = read(&out.join("report.html"));
    assert!(html.contains("ECDF of ME [mm]") && html.contains("The ten worst cases") && html.contains("<svg"));
    let speed: serde_json::Value = serde_json::from_str(&read(&out.join("speed.json"))).unwrap();
    assert!(speed["ticks_per_s"].as_f64().unwrap() > 0.0 && speed["cases"] == 12);
    // a second run into the same folder is refused without --resume
    let again = sweep(&[file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(stderr(&again).contains("--resume"));
}

#[test]
fn bad_sweep_files_are_refused_before_any_run() {
    let dir = out_dir("sweep_bad");
    for (text, key) in [
        (
            MC.replace("uncertainty.flow_gain_deviation", "uncertainty.flow_gain_deviaton"),
            "uncertainty.flow_gain_deviaton",
        ),
        (MC.replace("uniform = [-0.2, 0.2]", "range = [0.2, 0.2]\npoints = 4"), "uncertainty.flow_gain_deviation"),
        (MC.replace("min = -0.3, max = 0.3", "min = 0.8, max = 0.9"), "uncertainty.bulk_modulus_deviation"),
        (MC.replace("samples = 6", "sample = 6"), "sample"),
    ] {
        let file = write_file(&dir, "bad.toml", &text);
        let out = dir.join("out");
        let o = sweep(&[file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains(key), "{key}: {}", stderr(&o));
        assert!(!out.exists(), "nothing ran");
    }
}

#[test]
fn a_killed_sweep_resumes_without_losing_or_repeating_a_case() {
    let dir = out_dir("sweep_resume");
    let text = MC.replace("samples = 6", "samples = 40").replace("duration_s = 0.4", "duration_s = 1.0");
    let file = write_file(&dir, "mc.toml", &text);
    let whole = dir.join("whole");
    ok(&sweep(&[file.to_str().unwrap(), "--out", whole.to_str().unwrap()]));
    let expected = std::fs::read(whole.join("sweep.csv")).unwrap();

    // killed for real once rows have been streamed
    let killed = dir.join("killed");
    let mut child = Command::new(HIL)
        .args(["sweep", file.to_str().unwrap(), "--out", killed.to_str().unwrap(), "--jobs", "1"])
        .spawn()
        .unwrap();
    let csv = killed.join("sweep.csv");
    loop {
        let n = std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count());
        if n >= 6 || child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    ok(&sweep(&[file.to_str().unwrap(), "--out", killed.to_str().unwrap(), "--resume"]));
    assert_eq!(std::fs::read(&csv).unwrap(), expected, "after a kill");

    // stopped by SIGINT (Ctrl-C): no further case, exit 0, how far it got; --resume goes on
    let stopped = dir.join("stopped");
    let mut child = Command::new(HIL)
        .args(["sweep", file.to_str().unwrap(), "--out", stopped.to_str().unwrap(), "--jobs", "1"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let csv = stopped.join("sweep.csv");
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 6 && child.try_wait().unwrap().is_none() {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // SAFETY: kill(2) on this test's child
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let rows_then = read(&csv).lines().count() - 1;
    assert!(rows_then < 80, "stopped before the end: {rows_then} rows");
    assert!(stderr(&o).contains(&format!("hil: sweep stopped: {rows_then} case(s) in ")), "{}", stderr(&o));
    assert!(stderr(&o).contains("--resume runs the rest"), "{}", stderr(&o));
    assert!(!stopped.join("sweep.json").exists(), "no aggregates of a part");
    ok(&sweep(&[file.to_str().unwrap(), "--out", stopped.to_str().unwrap(), "--resume"]));
    assert_eq!(std::fs::read(&csv).unwrap(), expected, "after a stop");

    // the worst a kill leaves: rows out of order and a cut last line
    let cut = dir.join("cut");
    ok(&sweep(&[file.to_str().unwrap(), "--out", cut.to_str().unwrap()]));
    let full = read(&cut.join("sweep.csv"));
    let lines: Vec<&str> = full.lines().collect();
    let mut partial = format!("{}\n", lines[0]);
    for i in [7, 3, 50, 12, 1] {
        partial += lines[i];
        partial.push('\n');
    }
    partial += &lines[20][..lines[20].len() / 2];
    std::fs::write(cut.join("sweep.csv"), partial).unwrap();
    let o = sweep(&[file.to_str().unwrap(), "--out", cut.to_str().unwrap(), "--resume"]);
    ok(&o);
    assert!(stderr(&o).contains("5 case(s) done, 75 to run"), "{}", stderr(&o));
    assert_eq!(std::fs::read(cut.join("sweep.csv")).unwrap(), expected, "after a cut line");
    // another sweep's folder is refused
    for other in [text.replace("seed = 7", "seed = 8"), text.replace("uniform = [-0.2, 0.2]", "uniform = [-0.1, 0.2]")]
    {
        let other = write_file(&dir, "other.toml", &other);
        let o = sweep(&[other.to_str().unwrap(), "--out", cut.to_str().unwrap(), "--resume"]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("holds another sweep"), "{}", stderr(&o));
    }
}

#[test]
fn verify_reruns_cases_through_the_processes_bit_for_bit() {
    let dir = out_dir("sweep_verify");
    let file = write_file(&dir, "mc.toml", MC);
    let out = dir.join("out");
    let o = sweep(&[file.to_str().unwrap(), "--out", out.to_str().unwrap(), "--verify", "2"]);
    ok(&o);
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(text.matches("identical through the processes").count(), 2, "{text}");
    // the processes' summary holds the row's indices
    let mut checked = 0;
    for r in &rows(&out.join("sweep.csv")) {
        let s = out.join("verify").join(format!("case-{}", &r[0])).join("summary.json");
        if let Ok(t) = std::fs::read_to_string(&s) {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            assert_eq!(v["tracking"]["me_mm"].as_f64().unwrap(), r[6].parse::<f64>().unwrap());
            assert_eq!(v["mode"], "lockstep");
            checked += 1;
        }
    }
    assert_eq!(checked, 2);

    // a case that faults (the envelope, before the window): the same end, at the same tick
    let fault = write_file(
        &dir,
        "fault.toml",
        r#"
[sweep]
base = "realistic"
set = ["sensor.seed=7629586529881413233"]
seed_key = ""
controllers = ["pi"]
trajectories = ["20mm-0.5Hz"]
[[sweep.axis]]
key = "uncertainty.flow_gain_deviation"
values = [0.1609093562315273]
[[sweep.axis]]
key = "uncertainty.bulk_modulus_deviation"
values = [-0.19833868739971283]
[[sweep.axis]]
key = "uncertainty.viscous_friction_deviation"
values = [-0.48689744475650676]
[[sweep.axis]]
key = "uncertainty.leakage_extra_m3_per_s_pa"
values = [1.2525596565784771e-14]
[[sweep.axis]]
key = "timing.io_delay_us"
values = [150]
"#,
    );
    let out = dir.join("fault");
    let o = sweep(&[fault.to_str().unwrap(), "--out", out.to_str().unwrap(), "--verify", "1"]);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stdout).contains("identical through the processes"));
    let r = &rows(&out.join("sweep.csv"))[0];
    assert_eq!((&r[9], &r[14], &r[18]), ("", "envelope", "false"), "{r:?}");
    assert!(r[15].parse::<u64>().unwrap() < 20_000);
}

#[test]
fn shards_gathered_equal_the_local_run() {
    let dir = out_dir("sweep_shards");
    let file = write_file(&dir, "mc.toml", MC);
    let local = dir.join("local");
    ok(&sweep(&[file.to_str().unwrap(), "--out", local.to_str().unwrap()]));
    let emitted = dir.join("emitted");
    let o = sweep(&[
        file.to_str().unwrap(),
        "--emit",
        "slurm",
        emitted.to_str().unwrap(),
        "--shards",
        "3",
        "--max-parallel",
        "2",
    ]);
    ok(&o);
    let script = read(&emitted.join("sweep.sbatch"));
    assert!(script.contains("#SBATCH --array=0-2%2"), "{script}");
    assert!(script.contains("--shard \"$SLURM_ARRAY_TASK_ID\" --shards 3"), "{script}");
    assert_eq!(read(&emitted.join("cases.jsonl")).lines().count(), 12);
    let manifest = emitted.join("cases.jsonl");
    // gathering before every part is there names what is missing
    for i in [2, 0] {
        ok(&sweep(&["--manifest", manifest.to_str().unwrap(), "--shard", &i.to_string(), "--shards", "3"]));
    }
    let o = sweep(&["gather", emitted.to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("4 missing (1, 4, 7, 10)"), "{}", stderr(&o));
    ok(&sweep(&["--manifest", manifest.to_str().unwrap(), "--shard", "1", "--shards", "3"]));
    ok(&sweep(&["gather", emitted.to_str().unwrap()]));
    for f in ["sweep.csv", "sweep.json", "report.html"] {
        assert_eq!(std::fs::read(local.join(f)).unwrap(), std::fs::read(emitted.join(f)).unwrap(), "{f}");
    }
    // a case twice is refused
    std::fs::copy(emitted.join("parts/part-1.csv"), emitted.join("parts/part-1-again.csv")).unwrap();
    let o = sweep(&["gather", emitted.to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("4 repeated"), "{}", stderr(&o));
}

#[test]
fn the_kubernetes_job_is_an_indexed_job() {
    let dir = out_dir("sweep_k8s");
    let file = write_file(&dir, "mc.toml", MC);
    let emitted = dir.join("k8s");
    ok(&sweep(&[file.to_str().unwrap(), "--emit", "k8s", emitted.to_str().unwrap(), "--shards", "4"]));
    let job: serde_json::Value = serde_json::from_str(&read(&emitted.join("job.json"))).unwrap();
    // the fields the batch/v1 Job schema requires of an Indexed Job
    assert_eq!((job["apiVersion"].as_str(), job["kind"].as_str()), (Some("batch/v1"), Some("Job")));
    let name = job["metadata"]["name"].as_str().unwrap();
    assert!(
        name.len() <= 63 && name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-'),
        "{name}"
    );
    let spec = &job["spec"];
    assert_eq!(spec["completionMode"], "Indexed");
    assert_eq!(spec["completions"], 4);
    assert!(spec["parallelism"].as_u64().unwrap() >= 1);
    let pod = &spec["template"]["spec"];
    assert!(matches!(pod["restartPolicy"].as_str(), Some("Never" | "OnFailure")));
    let c = &pod["containers"][0];
    assert!(c["name"].is_string() && c["image"].is_string());
    let cmd = c["command"].to_string();
    assert!(
        cmd.contains("JOB_COMPLETION_INDEX") && cmd.contains("--shards 4") && cmd.contains("/sweep/cases.jsonl"),
        "{cmd}"
    );
    assert_eq!(pod["volumes"][0]["name"], c["volumeMounts"][0]["name"]);
}

#[test]
fn the_report_has_every_figure_for_1d_2d_and_monte_carlo_sweeps() {
    let dir = out_dir("sweep_report");
    let one = r#"
[sweep]
base = "realistic"
controllers = ["circ", "vfpi"]
trajectories = ["20mm-1Hz"]
duration_s = 0.3
[[sweep.axis]]
key = "timing.io_delay_us"
values = [0, 100, 200]
"#;
    let two = r#"
[sweep]
base = "realistic"
controllers = ["circ"]
trajectories = ["20mm-0.5Hz"]
duration_s = 0.2
[[sweep.axis]]
key = "controller.circ.k3"
scale = true
range = [1.0, 256.0]
points = 3
log = true
[[sweep.axis]]
key = "controller.circ.kr"
scale = true
values = [1.0, 4.0]
"#;
    for (name, text, figures) in [
        ("one", one, vec!["ECDF of ME [mm]", "ME [mm] against timing.io_delay_us"]),
        ("two", two, vec!["ECDF of ME [mm]", "ME over the grid", "ME of circ"]),
        ("mc", MC, vec!["ECDF of ME [mm]", "ECDF of μ [mm]", "ECDF of σ [mm]", "ECDF of max |u| [V]"]),
    ] {
        let file = write_file(&dir, &format!("{name}.toml"), text);
        let out = dir.join(name);
        ok(&sweep(&[file.to_str().unwrap(), "--out", out.to_str().unwrap()]));
        let html = read(&out.join("report.html"));
        for f in figures {
            assert!(html.contains(f), "{name}: {f}");
        }
        assert!(!html.contains("no data"), "{name}: an empty figure");
        if name == "two" {
            // k3 × 256 is predicted unstable: crossed cells and the boundary line
            let rows = rows(&out.join("sweep.csv"));
            assert!(rows.iter().any(|r| &r[14] == "false") && rows.iter().any(|r| &r[14] == "true"));
            assert!(html.contains("stroke-width=\"3\""), "the stability boundary");
        }
    }
}
