//! `hil sweep`: a robustness study — controllers × trajectories × axes over scenario keys
//! (grids, random draws, Latin hypercube) — run in process on every core, one row per case
//! streamed to `sweep.csv`, aggregated into `sweep.json` and `report.html`; or split into a
//! manifest for a Slurm job array or a Kubernetes Indexed Job and gathered back into the
//! same bytes.
//!
//! Every case is fixed by its plan line (`cases.jsonl`: its `--set` list on the base and
//! its seed), so the row of a case is the same wherever and in whatever order it runs, and
//! its `reproduce` column reruns it through the four processes in lockstep (`--verify`
//! checks that bit for bit).
mod case;
mod draw;
mod emit;
mod page;
mod spec;
mod table;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::Context;

use crate::exit::{invalid, ExitStatus};
use crate::jobs::run_jobs;
use spec::Plan;
use table::Row;

/// The default thread count: one per CPU.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `hil sweep gather`.
#[derive(Debug, clap::Subcommand)]
pub enum SweepCommand {
    /// Merge the parts of an emitted sweep (DIR/parts/part-*.csv) into DIR/sweep.csv,
    /// sweep.json and report.html, checking that every case is present exactly once.
    Gather {
        /// The folder `--emit` wrote.
        dir: PathBuf,
    },
}

/// Options of `hil sweep`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    pub command: Option<SweepCommand>,
    /// The sweep file (`sweeps/*.toml`).
    #[arg(value_name = "FILE.toml", required_unless_present = "manifest")]
    pub file: Option<PathBuf>,
    /// Override a value of the base scenario (after the file's `sweep.set`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Run length of every case in s (overrides `sweep.duration_s` and the trajectories'
    /// own lengths).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Cases at a time (default: the number of CPUs).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Output folder (default: runs/sweep-<file name>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Continue the sweep in the output folder: run only the cases its sweep.csv lacks.
    #[arg(long)]
    pub resume: bool,
    /// Rerun this many cases (chosen by the sweep's seed) through the four processes in
    /// lockstep and check their indices bit for bit against the in-process rows.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub verify: usize,
    /// Write the manifest and a job script instead of running: `slurm DIR` (an sbatch job
    /// array) or `k8s DIR` (a Kubernetes Indexed Job).
    #[arg(long, num_args = 2, value_names = ["slurm|k8s", "DIR"])]
    pub emit: Option<Vec<String>>,
    /// With --emit: array tasks (default: 1 per 10 cases, at most 100); with --manifest:
    /// the number of shards.
    #[arg(long)]
    pub shards: Option<usize>,
    /// With --emit: array tasks running at once (Slurm's `%M`, the Job's parallelism).
    #[arg(long, default_value_t = 8)]
    pub max_parallel: usize,
    /// With --emit k8s: the container image holding `hil`.
    #[arg(long, default_value = "hil:latest")]
    pub image: String,
    /// Run one shard of an emitted manifest (DIR/cases.jsonl): the cases i with
    /// i mod --shards = --shard, written to DIR/parts/part-<shard>.csv.
    #[arg(long, value_name = "DIR/cases.jsonl", conflicts_with_all = ["file", "emit", "verify"])]
    pub manifest: Option<PathBuf>,
    /// With --manifest: this shard's number, 0 ≤ shard < shards.
    #[arg(long, requires = "manifest")]
    pub shard: Option<usize>,
}

/// `hil sweep`.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    if let Some(SweepCommand::Gather { dir }) = &a.command {
        return gather(dir);
    }
    let jobs = a.jobs.unwrap_or_else(default_jobs);
    if jobs == 0 {
        return Err(invalid("--jobs: 0: at least one"));
    }
    if let Some(m) = &a.manifest {
        return shard(a, m, jobs);
    }
    let file = a.file.as_ref().expect("clap requires FILE without --manifest");
    let (plan, scenarios) = Plan::load(file, &a.set, a.duration)?;
    let ticks: u64 = scenarios.iter().map(|s| s.ticks()).sum();
    eprintln!(
        "hil: sweep {}: {} case(s) (controllers × trajectories × points: {} × {} × {}), {} ticks in all",
        plan.name,
        plan.cases.len(),
        count(plan.cases.iter().map(|c| &c.controller)),
        count(plan.cases.iter().map(|c| &c.trajectory)),
        plan.cases.len()
            / (count(plan.cases.iter().map(|c| &c.controller)) * count(plan.cases.iter().map(|c| &c.trajectory))),
        ticks
    );
    if let Some(e) = &a.emit {
        return emit::write(&plan, &e[0], Path::new(&e[1]), a.shards, a.max_parallel, &a.image);
    }
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/sweep-{}", plan.name)));
    let csv = out.join("sweep.csv");
    let plan_json = plan_json(&plan);
    if out.join("plan.json").exists() {
        let old = std::fs::read_to_string(out.join("plan.json")).unwrap_or_default();
        if !a.resume {
            return Err(invalid(format!(
                "{} holds a sweep already: pass --resume to continue it, or choose another --out",
                out.display()
            )));
        }
        let old_cases = std::fs::read_to_string(out.join("cases.jsonl")).unwrap_or_default();
        if old != plan_json || old_cases != cases_jsonl(&plan) {
            return Err(invalid(format!(
                "--resume: {} holds another sweep (its plan.json or cases.jsonl differs)",
                out.display()
            )));
        }
    }
    std::fs::create_dir_all(&out).with_context(|| out.display().to_string())?;
    write_plan(&plan, &out)?;
    let done = if csv.exists() { table::read(&csv, &plan, true)? } else { Vec::new() };
    let have: std::collections::HashSet<usize> = done.iter().map(|r| r.case).collect();
    if have.len() != done.len() {
        return Err(invalid(format!("--resume: {} repeats a case", csv.display())));
    }
    let todo: Vec<usize> = (0..plan.cases.len()).filter(|c| !have.contains(c)).collect();
    if !done.is_empty() {
        eprintln!("hil: resuming: {} case(s) done, {} to run", done.len(), todo.len());
    }
    let speed = run_cases(&plan, &scenarios, &todo, &csv, jobs)?;
    if stopped() {
        return say_stopped(&csv, &plan, "the same command with --resume runs the rest", ExitStatus::Clean);
    }
    let rows = table::in_case_order(table::read(&csv, &plan, false)?, 0..plan.cases.len())?;
    let agg = finish(&plan, &rows, &out)?;
    page::print_summary(&plan, &agg);
    if let Some(s) = speed {
        s.print();
        let text = serde_json::to_string_pretty(&s.json(jobs)).expect("serialises") + "\n";
        std::fs::write(out.join("speed.json"), text)?;
    }
    println!("sweep: {}", out.display());
    if a.verify > 0 {
        return verify(&plan, &rows, a.verify, &out);
    }
    Ok(ExitCode::SUCCESS)
}

fn count<'a>(it: impl Iterator<Item = &'a String>) -> usize {
    let mut v: Vec<&String> = it.collect();
    v.sort();
    v.dedup();
    v.len().max(1)
}

/// plan.json's text.
fn plan_json(plan: &Plan) -> String {
    serde_json::to_string_pretty(plan).expect("a plan serialises") + "\n"
}

/// cases.jsonl's text: one case a line.
fn cases_jsonl(plan: &Plan) -> String {
    let mut lines = String::new();
    for c in &plan.cases {
        lines += &serde_json::to_string(c).expect("a case serialises");
        lines.push('\n');
    }
    lines
}

/// plan.json, cases.jsonl and base.toml of a plan into `dir`.
fn write_plan(plan: &Plan, dir: &Path) -> anyhow::Result<()> {
    let lines = cases_jsonl(plan);
    let w = |name: &str, bytes: &[u8]| {
        let p = dir.join(name);
        hil_logger::write_atomically(&p, bytes).with_context(|| p.display().to_string())
    };
    w("plan.json", plan_json(plan).as_bytes())?;
    w("cases.jsonl", lines.as_bytes())?;
    w("base.toml", plan.base_text.as_bytes())
}

/// The plan beside a manifest (DIR/plan.json) with the manifest's cases.
fn read_plan(manifest: &Path) -> anyhow::Result<Plan> {
    let dir = manifest.parent().unwrap_or(Path::new("."));
    let p = dir.join("plan.json");
    let text = std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
    let mut plan: Plan = serde_json::from_str(&text).with_context(|| p.display().to_string())?;
    let cases = std::fs::read_to_string(manifest).with_context(|| format!("cannot read {}", manifest.display()))?;
    for (i, line) in cases.lines().enumerate() {
        let c: spec::Case =
            serde_json::from_str(line).with_context(|| format!("{}: line {}", manifest.display(), i + 1))?;
        if c.case != i {
            anyhow::bail!("{}: line {} holds case {}", manifest.display(), i + 1, c.case);
        }
        plan.cases.push(c);
    }
    Ok(plan)
}

/// The speed of a sweep's in-process runs.
struct Speed {
    /// Cases run.
    cases: usize,
    /// Ticks run.
    ticks: u64,
    /// Wall time of all the cases (s).
    wall_s: f64,
    /// Ticks per second of the first cases, run alone on one thread.
    single_rate: f64,
    /// Ticks and wall time of the cases after it, on the pool.
    pool_ticks: u64,
    pool_wall_s: f64,
    /// Sum of the pool's per-case times (s).
    pool_busy_s: f64,
    jobs: usize,
}

impl Speed {
    fn per_job_rate(&self) -> f64 {
        self.pool_ticks as f64 / self.pool_busy_s
    }

    /// The pool's ticks per second over the single-job rate (ideally `jobs`).
    fn scaling(&self) -> f64 {
        self.pool_ticks as f64 / self.pool_wall_s / self.single_rate
    }

    /// The pool's wall time over ticks ÷ (jobs × single-job rate): 1 means no overhead.
    fn overhead(&self) -> f64 {
        self.pool_wall_s / (self.pool_ticks as f64 / (self.jobs as f64 * self.single_rate))
    }

    fn print(&self) {
        println!(
            "speed: {} case(s), {} ticks in {:.2} s: {:.1} cases/s, {:.3e} ticks/s",
            self.cases,
            self.ticks,
            self.wall_s,
            self.cases as f64 / self.wall_s,
            self.ticks as f64 / self.wall_s
        );
        if self.pool_ticks > 0 {
            println!(
                "speed: one job alone {:.3e} ticks/s; {} jobs: {:.3e} ticks/s per job, {:.2}× the single job, \
                 wall time {:.3}× ticks ÷ (jobs × single-job rate)",
                self.single_rate,
                self.jobs,
                self.per_job_rate(),
                self.scaling(),
                self.overhead()
            );
        }
    }

    fn json(&self, jobs: usize) -> serde_json::Value {
        let pool = self.pool_ticks > 0;
        serde_json::json!({
            "jobs": jobs,
            "cases": self.cases,
            "ticks": self.ticks,
            "wall_s": self.wall_s,
            "cases_per_s": self.cases as f64 / self.wall_s,
            "ticks_per_s": self.ticks as f64 / self.wall_s,
            "single_job_ticks_per_s": self.single_rate,
            "ticks_per_s_per_job": pool.then(|| self.per_job_rate()),
            "scaling_over_single_job": pool.then(|| self.scaling()),
            "overhead_ratio": pool.then(|| self.overhead()),
        })
    }
}

/// Runs the cases `todo` of `plan`, appending each row to `csv` as it finishes, with a
/// progress bar. The first cases run alone (the single-job tick rate of [`Speed`]).
fn run_cases(
    plan: &Plan,
    scenarios: &[hil_scenario::Scenario],
    todo: &[usize],
    csv: &Path,
    jobs: usize,
) -> anyhow::Result<Option<Speed>> {
    if todo.is_empty() {
        return Ok(None);
    }
    let stream = Mutex::new(table::Stream::open(csv, plan)?);
    let bar = indicatif::ProgressBar::new(todo.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} cases, {per_sec}, ETA {eta}")
            .expect("a valid template"),
    );
    let failed: Mutex<Option<std::io::Error>> = Mutex::new(None);
    let busy_ns = AtomicU64::new(0);
    let pool_ticks = AtomicU64::new(0);
    let one = |&i: &usize| {
        let t0 = Instant::now();
        let m = case::run(&scenarios[i]);
        busy_ns.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        pool_ticks.fetch_add(m.ticks, Ordering::Relaxed);
        let row = Row::of(plan, &plan.cases[i], &m);
        if let Err(e) = stream.lock().unwrap_or_else(|p| p.into_inner()).push(&row) {
            failed.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert(e);
        }
        bar.inc(1);
        m.ticks
    };
    // SIGINT or SIGTERM: no further case is started, those running finish into the table
    let stop = hil_runtime::shutdown_flag();
    // alone until 0.5 s of work or 2 % of the cases: one short case is too noisy a rate
    let t0 = Instant::now();
    let (mut first_ticks, mut alone) = (0, 0);
    while alone < todo.len()
        && !stopped()
        && (alone == 0 || (t0.elapsed().as_secs_f64() < 0.5 && alone * 50 < todo.len()))
    {
        first_ticks += one(&todo[alone]);
        alone += 1;
    }
    let first_s = t0.elapsed().as_secs_f64();
    busy_ns.store(0, Ordering::Relaxed);
    pool_ticks.store(0, Ordering::Relaxed);
    let t1 = Instant::now();
    run_jobs(jobs, &todo[alone..], Some(&stop), one);
    let pool_wall_s = t1.elapsed().as_secs_f64();
    bar.finish_and_clear();
    if let Some(e) = failed.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e).with_context(|| format!("cannot write {}", csv.display()));
    }
    let pool_ticks = pool_ticks.into_inner();
    Ok(Some(Speed {
        cases: todo.len(),
        ticks: first_ticks + pool_ticks,
        wall_s: first_s + pool_wall_s,
        single_rate: first_ticks as f64 / first_s,
        pool_ticks,
        pool_wall_s,
        pool_busy_s: busy_ns.into_inner() as f64 * 1e-9,
        jobs,
    }))
}

/// Whether the user stopped the sweep (SIGINT or SIGTERM, once [`run_cases`] has begun).
fn stopped() -> bool {
    hil_runtime::shutdown_flag().load(Ordering::SeqCst)
}

/// What a stopped sweep says: how far it got, and how to go on.
/// `status`: 0 for a sweep the user stopped; a shard's stop (an eviction, a drain) is
/// [`ExitStatus::Stopped`], so that its scheduler runs it again, which continues its part.
fn say_stopped(csv: &Path, plan: &Plan, resume: &str, status: ExitStatus) -> anyhow::Result<ExitCode> {
    let done = table::read(csv, plan, true).map_or(0, |rows| rows.len());
    eprintln!("hil: sweep stopped: {done} case(s) in {}; {resume}", csv.display());
    Ok(status.into())
}

/// sweep.csv in case order, sweep.json and report.html of the complete rows, into `dir`.
fn finish(plan: &Plan, rows: &[Row], dir: &Path) -> anyhow::Result<page::Aggregates> {
    table::write_sorted(&dir.join("sweep.csv"), plan, rows)?;
    let agg = page::Aggregates::of(plan, rows);
    let json = serde_json::to_string_pretty(&agg).expect("aggregates serialise") + "\n";
    hil_logger::write_atomically(&dir.join("sweep.json"), json.as_bytes()).context("sweep.json")?;
    let html = page::report(plan, rows, &agg)?;
    hil_logger::write_atomically(&dir.join("report.html"), html.as_bytes()).context("report.html")?;
    Ok(agg)
}

/// `hil sweep --manifest DIR/cases.jsonl --shard I --shards S`.
fn shard(a: &Args, manifest: &Path, jobs: usize) -> anyhow::Result<ExitCode> {
    let plan = read_plan(manifest).map_err(|e| invalid(format!("--manifest: {e:#}")))?;
    let shards = a.shards.ok_or_else(|| invalid("--manifest needs --shards S and --shard I"))?;
    let i = a.shard.ok_or_else(|| invalid("--manifest needs --shard I"))?;
    if shards == 0 || i >= shards {
        return Err(invalid(format!("--shard {i} --shards {shards}: needs 0 ≤ shard < shards")));
    }
    let dir = manifest.parent().unwrap_or(Path::new(".")).join("parts");
    std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
    let csv = dir.join(format!("part-{i}.csv"));
    let mine: Vec<usize> = (0..plan.cases.len()).filter(|c| c % shards == i).collect();
    // a requeued task continues its own part
    let done = if csv.exists() { table::read(&csv, &plan, true)? } else { Vec::new() };
    let todo: Vec<usize> = mine.iter().copied().filter(|c| !done.iter().any(|r| r.case == *c)).collect();
    let mut owned = vec![hil_scenario::Scenario::default(); plan.cases.len()];
    for &c in &todo {
        owned[c] = plan.scenario(&plan.cases[c])?;
    }
    let speed = run_cases(&plan, &owned, &todo, &csv, jobs)?;
    if stopped() {
        return say_stopped(&csv, &plan, "the same command runs the rest of this shard", ExitStatus::Stopped);
    }
    let rows = table::in_case_order(table::read(&csv, &plan, false)?, mine.into_iter())?;
    table::write_sorted(&csv, &plan, &rows)?;
    if let Some(s) = speed {
        s.print();
    }
    println!("part: {} ({} case(s))", csv.display(), rows.len());
    Ok(ExitCode::SUCCESS)
}

/// `hil sweep gather DIR`.
fn gather(dir: &Path) -> anyhow::Result<ExitCode> {
    let plan = read_plan(&dir.join("cases.jsonl")).map_err(|e| invalid(format!("gather: {e:#}")))?;
    let parts = dir.join("parts");
    let mut rows = Vec::new();
    let mut names: Vec<PathBuf> = std::fs::read_dir(&parts)
        .with_context(|| format!("cannot read {}", parts.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    names.sort();
    for p in &names {
        rows.extend(table::read(p, &plan, false)?);
    }
    let rows = table::in_case_order(rows, 0..plan.cases.len())
        .with_context(|| format!("gather {} ({} part(s))", dir.display(), names.len()))?;
    let agg = finish(&plan, &rows, dir)?;
    page::print_summary(&plan, &agg);
    println!("sweep: {} ({} part(s))", dir.display(), names.len());
    Ok(ExitCode::SUCCESS)
}

/// The cases `--verify` reruns: `n` distinct ones, drawn from the sweep's seed.
fn verify_cases(cases: usize, n: usize, seed: u64) -> Vec<usize> {
    let mut all: Vec<usize> = (0..cases).collect();
    let mut rng = draw::Rng::new(seed ^ 0x7665_7269_6679);
    let n = n.min(cases);
    for i in 0..n {
        let j = i + rng.below(cases - i);
        all.swap(i, j);
    }
    let mut picked = all[..n].to_vec();
    picked.sort();
    picked
}

/// `--verify N`: the rows' indices against `hil run` of the same `--set` list, bit for bit.
fn verify(plan: &Plan, rows: &[Row], n: usize, out: &Path) -> anyhow::Result<ExitCode> {
    let exe = std::env::current_exe().context("the path of hil")?;
    let base = out.join("base.toml");
    let mut mismatches = 0;
    for c in verify_cases(rows.len(), n, plan.seed) {
        if stopped() {
            println!("verify: stopped before case {c}; {mismatches} mismatch(es) so far");
            return Ok(ExitCode::SUCCESS);
        }
        let row = &rows[c];
        let dir = out.join("verify").join(format!("case-{c}"));
        let _ = std::fs::remove_dir_all(&dir);
        let mut cmd = std::process::Command::new(&exe);
        cmd.arg("run").arg("--scenario").arg(&base).arg("--out").arg(&dir).arg("--force");
        for s in plan.base_sets.iter().chain(&plan.cases[c].sets) {
            cmd.arg("--set").arg(s);
        }
        std::fs::create_dir_all(out.join("verify"))?;
        let log = std::fs::File::create(out.join("verify").join(format!("case-{c}.log")))?;
        let status = cmd.stdout(log.try_clone()?).stderr(log).status().context("cannot start hil run")?;
        if stopped() {
            // (Ctrl-C reached the run too: it ended interrupted, which is no difference)
            println!("verify: stopped during case {c}; {mismatches} mismatch(es) before it");
            return Ok(ExitCode::SUCCESS);
        }
        let text = std::fs::read_to_string(dir.join("summary.json")).with_context(|| {
            format!("verify case {c}: hil run ({status}) wrote no summary.json in {}", dir.display())
        })?;
        let mut diffs = Vec::new();
        for k in ["me_mm", "mu_mm", "sigma_mm"] {
            if !plan.metrics.iter().any(|m| m == k) {
                continue;
            }
            let ours = row.number(plan, k);
            let theirs = tracking_number(&text, k);
            if ours.map(f64::to_bits) != theirs.map(f64::to_bits) {
                diffs.push(format!("{k}: in process {ours:?}, processes {theirs:?}"));
            }
        }
        let summary: serde_json::Value = serde_json::from_str(&text).context("summary.json")?;
        if let Some(t) = row.text(plan, "ticks") {
            if summary["ticks"].as_u64().map(|v| v.to_string()).as_deref() != Some(t) {
                diffs.push(format!("ticks: in process {t}, processes {}", summary["ticks"]));
            }
        }
        if let Some(e) = row.text(plan, "end_reason") {
            if summary["end_reason"].as_str() != Some(e) {
                diffs.push(format!("end_reason: in process {e}, processes {}", summary["end_reason"]));
            }
        }
        if diffs.is_empty() {
            println!("verify: case {c} ({}, {}): identical through the processes", row.controller, row.trajectory);
        } else {
            mismatches += 1;
            println!("verify: case {c}: DIFFERS: {}", diffs.join("; "));
        }
    }
    if mismatches > 0 {
        anyhow::bail!("--verify: {mismatches} case(s) differ between in process and the processes");
    }
    Ok(ExitCode::SUCCESS)
}

/// `tracking.<key>` of a summary.json, read from its text (the shortest decimal of the
/// double, which Rust parses back exactly); none for `null` or absent.
fn tracking_number(text: &str, key: &str) -> Option<f64> {
    let t = &text[text.find("\"tracking\"")?..];
    let k = format!("\"{key}\"");
    let rest = t[t.find(&k)? + k.len()..].trim_start().strip_prefix(':')?.trim_start();
    let end = rest.find(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c))).unwrap_or(rest.len());
    rest[..end].parse().ok()
}
