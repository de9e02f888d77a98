//! `hil sweep --emit slurm` for real: a one-node Slurm cluster on this machine
//! (scripts/slurm-cluster.sh), the job array run with `sbatch --wait`, its parts gathered
//! into the same bytes as the local run. Runs where `HIL_SLURM=1` (CI sets it once
//! slurm-wlm and munge are installed); elsewhere it says so and passes.
mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{out_dir, stderr, HIL};

const SWEEP: &str = r#"
[sweep]
base = "realistic"
controllers = ["circ", "pi"]
trajectories = ["20mm-0.5Hz"]
duration_s = 0.4
samples = 6
seed = 11
criteria = ["me_mm < 0.1"]

[[sweep.axis]]
key = "uncertainty.flow_gain_deviation"
uniform = [-0.2, 0.2]
"#;

/// Stops the cluster however the test ends.
struct Cluster {
    script: PathBuf,
    dir: PathBuf,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new(&self.script).arg("stop").env("HIL_SLURM_DIR", &self.dir).status();
    }
}

fn hil(args: &[&str]) {
    let o = Command::new(HIL).args(args).output().expect("hil runs");
    assert!(o.status.success(), "hil {args:?}: {}", stderr(&o));
}

#[test]
fn a_job_array_on_a_one_node_cluster_gathers_into_the_local_run() {
    if std::env::var("HIL_SLURM").as_deref() != Ok("1") {
        eprintln!(
            "skipped: the Slurm test runs with HIL_SLURM=1 where slurm-wlm and munge are installed (.ci/run does)"
        );
        return;
    }
    let dir = out_dir("slurm");
    std::fs::create_dir_all(&dir).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm-cluster.sh");
    let state = dir.join("cluster");
    let start = Command::new(&script).arg("start").env("HIL_SLURM_DIR", &state).output().unwrap();
    let _cluster = Cluster { script: script.clone(), dir: state.clone() };
    assert!(start.status.success(), "the cluster did not start: {}", stderr(&start));
    let conf = state.join("slurm.conf");

    let file = dir.join("s.toml");
    std::fs::write(&file, SWEEP).unwrap();
    let (local, emitted) = (dir.join("local"), dir.join("emitted"));
    hil(&["sweep", file.to_str().unwrap(), "--out", local.to_str().unwrap()]);
    hil(&[
        "sweep",
        file.to_str().unwrap(),
        "--emit",
        "slurm",
        emitted.to_str().unwrap(),
        "--shards",
        "3",
        "--max-parallel",
        "2",
    ]);
    let o = Command::new("sbatch")
        .arg("--wait")
        .arg(emitted.join("sweep.sbatch"))
        .env("SLURM_CONF", &conf)
        .output()
        .expect("sbatch runs");
    assert!(o.status.success(), "sbatch --wait: {}", stderr(&o));
    for i in 0..3 {
        assert!(emitted.join(format!("parts/part-{i}.csv")).exists(), "array task {i} wrote its part");
    }
    hil(&["sweep", "gather", emitted.to_str().unwrap()]);
    for f in ["sweep.csv", "sweep.json", "report.html"] {
        assert_eq!(std::fs::read(local.join(f)).unwrap(), std::fs::read(emitted.join(f)).unwrap(), "{f}");
    }
}
