//! `--emit slurm|k8s DIR`: the plan (plan.json, cases.jsonl one case a line, base.toml) and
//! the job that runs its shards — an `sbatch` job array or a Kubernetes Indexed Job —
//! each shard writing DIR/parts/part-<i>.csv for `hil sweep gather DIR`.
use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;

use super::spec::{shell, Plan};
use crate::exit::invalid;

/// The default number of shards: one per 10 cases, at most 100.
fn default_shards(cases: usize) -> usize {
    cases.div_ceil(10).clamp(1, 100)
}

/// A DNS-1123 name for the Job.
fn job_name(plan: &Plan) -> String {
    let mut n: String = format!("hil-sweep-{}", plan.name)
        .to_ascii_lowercase()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .collect();
    n.truncate(63);
    n.trim_end_matches('-').to_string()
}

/// The sbatch script of the job array over `shards` shards of `dir` (absolute).
pub fn slurm_script(plan: &Plan, dir: &Path, shards: usize, max_parallel: usize, hil: &Path) -> String {
    let d = dir.display().to_string();
    format!(
        "#!/bin/bash\n\
         # The sweep '{name}' as a Slurm job array: task i runs the cases c with c mod {shards} = i\n\
         # and writes parts/part-i.csv; then `hil sweep gather {dq}` writes sweep.csv and the report.\n\
         #SBATCH --job-name={job}\n\
         #SBATCH --array=0-{last}%{max_parallel}\n\
         #SBATCH --output={dq}/logs/part-%a.out\n\
         #SBATCH --cpus-per-task=1\n\
         set -euo pipefail\n\
         HIL=\"${{HIL:-{hil}}}\"\n\
         exec \"$HIL\" sweep --manifest {dq}/cases.jsonl --shard \"$SLURM_ARRAY_TASK_ID\" --shards {shards} --jobs \"${{SLURM_CPUS_PER_TASK:-1}}\"\n",
        name = plan.name,
        job = job_name(plan),
        last = shards - 1,
        dq = shell(&d),
        hil = hil.display(),
    )
}

/// The Indexed Job of `shards` shards, the sweep folder mounted at /sweep from the
/// PersistentVolumeClaim `hil-sweep`.
pub fn k8s_job(plan: &Plan, shards: usize, max_parallel: usize, image: &str) -> serde_json::Value {
    let cmd = format!(
        "exec hil sweep --manifest /sweep/cases.jsonl --shard \"$JOB_COMPLETION_INDEX\" --shards {shards} --jobs 1"
    );
    serde_json::json!({
        "apiVersion": "batch/v1",
        "kind": "Job",
        "metadata": { "name": job_name(plan) },
        "spec": {
            "completionMode": "Indexed",
            "completions": shards,
            "parallelism": max_parallel.min(shards),
            "backoffLimitPerIndex": 2,
            "template": {
                "spec": {
                    "restartPolicy": "Never",
                    "containers": [{
                        "name": "hil",
                        "image": image,
                        "command": ["sh", "-c", cmd],
                        "resources": { "requests": { "cpu": "1" } },
                        "volumeMounts": [{ "name": "sweep", "mountPath": "/sweep" }]
                    }],
                    "volumes": [{ "name": "sweep", "persistentVolumeClaim": { "claimName": "hil-sweep" } }]
                }
            }
        }
    })
}

/// `--emit KIND DIR`.
pub fn write(
    plan: &Plan,
    kind: &str,
    dir: &Path,
    shards: Option<usize>,
    max_parallel: usize,
    image: &str,
) -> anyhow::Result<ExitCode> {
    if kind != "slurm" && kind != "k8s" {
        return Err(invalid(format!("--emit: '{kind}' is not one of slurm, k8s")));
    }
    let shards = shards.unwrap_or_else(|| default_shards(plan.cases.len()));
    if shards == 0 || shards > plan.cases.len() {
        return Err(invalid(format!("--shards {shards}: needs 1 … {} (the number of cases)", plan.cases.len())));
    }
    if max_parallel == 0 {
        return Err(invalid("--max-parallel: 0: at least one"));
    }
    if dir.join("cases.jsonl").exists() {
        return Err(invalid(format!("{} holds an emitted sweep already: choose another DIR", dir.display())));
    }
    std::fs::create_dir_all(dir.join("logs")).with_context(|| dir.display().to_string())?;
    let dir = dir.canonicalize().with_context(|| dir.display().to_string())?;
    super::write_plan(plan, &dir)?;
    let file = if kind == "slurm" {
        let hil = std::env::current_exe().context("the path of hil")?;
        let p = dir.join("sweep.sbatch");
        std::fs::write(&p, slurm_script(plan, &dir, shards, max_parallel, &hil))?;
        p
    } else {
        let p = dir.join("job.json");
        let text = serde_json::to_string_pretty(&k8s_job(plan, shards, max_parallel, image)).expect("serialises");
        std::fs::write(&p, text + "\n")?;
        p
    };
    println!("manifest: {} ({} case(s), {shards} shard(s))", dir.join("cases.jsonl").display(), plan.cases.len());
    println!("job: {}", file.display());
    if kind == "slurm" {
        println!("run: sbatch --wait {} && hil sweep gather {}", file.display(), dir.display());
    } else {
        println!(
            "run: kubectl apply -f {} (with {} on the PVC hil-sweep), then hil sweep gather",
            file.display(),
            dir.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
