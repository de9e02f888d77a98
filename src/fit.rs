//! `hil fit`: fits chosen scenario values (plant options, typically) to target tracking
//! indices — the paper's Tables 2–4 by default, a `compare.json` or a recorded run — by
//! running the loop in process ([`hil_sim::Sim`], the cores the processes drive, bit for
//! bit) and minimising a log-error objective with Nelder–Mead within the given bounds.
//!
//! Objective, over the target cells c and the chosen indices i (ME by default):
//! J = mean_(c,i) ln(ours_(c,i)/target_(c,i))² + mean over the pairs of each table column
//! whose target order is a < b of max(0, ln(ours_a/ours_b) + m_ab)², with the margin
//! m_ab = min(ln 1.05, ½·ln(target_b/target_a)),
//! so that J is scale-free (the indices span 0.008 … 1.4 mm) and an inverted ranking costs
//! even where both values are close to their targets. A run that faults counts as 100 mm.
//!
//! Search: each parameter is mapped to [0, 1] over its bounds (log scale if the bounds are
//! positive and span more than a factor 20); Nelder–Mead (argmin) runs on that cube with
//! the values clamped to it and a quadratic penalty outside. The initial simplex is the
//! start point and one vertex per parameter, offset by 0.15 … 0.3 towards the side the
//! seed picks (the interior if that leaves the cube). Given seed, bounds, base scenario and
//! targets the result is the same on every run: the loop is deterministic and the runs of
//! one evaluation are combined in a fixed order. The fitted values are rounded to four
//! significant digits; the objective and table printed are those of the rounded values,
//! which the written scenario holds.
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::Context;
use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use hil_controller::ControllerKind;
use hil_logger::Tracking;
use hil_scenario::Scenario;
use hil_scenario::ScenarioArgs;
use hil_sim::{Sim, SimConfig};

use crate::compare::{cell_scenario, PROFILES, REALISTIC};
use crate::exit::invalid;
use crate::jobs::run_jobs;

/// A value to fit: a dotted scenario key and its bounds.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// Dotted key, e.g. `uncertainty.flow_gain_deviation`.
    pub key: String,
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
    /// Start value (default: the middle of the bounds, geometric on a log scale).
    pub start: Option<f64>,
}

/// A `--param` that does not parse, naming what is wrong with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// Not of the form `KEY=LO..HI[@START]`.
    #[error("--param '{0}': expected KEY=LO..HI or KEY=LO..HI@START")]
    Syntax(String),
    /// LO or HI not finite, or LO ≥ HI.
    #[error("--param '{0}': bounds must be finite with LO < HI")]
    Bounds(String),
    /// START outside LO..HI.
    #[error("--param '{0}': START must lie within LO..HI")]
    Start(String),
}

impl Param {
    /// Parses `KEY=LO..HI` or `KEY=LO..HI@START`.
    pub fn parse(s: &str) -> Result<Param, ParamError> {
        let err = || ParamError::Syntax(s.into());
        let (key, range) = s.split_once('=').ok_or_else(err)?;
        let (range, start) = match range.split_once('@') {
            Some((r, st)) => (r, Some(st.trim().parse::<f64>().map_err(|_| err())?)),
            None => (range, None),
        };
        let (lo, hi) = range.split_once("..").ok_or_else(err)?;
        let (lo, hi) = (lo.trim().parse::<f64>().map_err(|_| err())?, hi.trim().parse::<f64>().map_err(|_| err())?);
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(ParamError::Bounds(s.into()));
        }
        if start.is_some_and(|v| !(lo..=hi).contains(&v)) {
            return Err(ParamError::Start(s.into()));
        }
        Ok(Param { key: key.trim().to_string(), lo, hi, start })
    }

    fn log_scale(&self) -> bool {
        self.lo > 0.0 && self.hi / self.lo > 20.0
    }

    /// The value at t ∈ [0, 1].
    pub fn value(&self, t: f64) -> f64 {
        if t <= 0.0 {
            return self.lo;
        }
        if t >= 1.0 {
            return self.hi;
        }
        if self.log_scale() {
            (self.lo.ln() + t * (self.hi.ln() - self.lo.ln())).exp()
        } else {
            self.lo + t * (self.hi - self.lo)
        }
    }

    /// t of a value.
    pub fn unit(&self, v: f64) -> f64 {
        if self.log_scale() {
            (v.ln() - self.lo.ln()) / (self.hi.ln() - self.lo.ln())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        }
    }

    fn start_unit(&self) -> f64 {
        self.start.map_or(0.5, |v| self.unit(v))
    }
}

/// One target cell: the scenario of its run (before the fitted values) and its indices.
#[derive(Debug, Clone)]
pub struct Target {
    /// Table (or run) it belongs to; the ranking penalty compares cells of one table.
    pub table: String,
    /// Controller label.
    pub controller: String,
    /// The scenario as TOML text.
    pub scenario: String,
    /// Target (ME, μ, σ) in mm.
    pub indices: [f64; 3],
}

/// The paper's Tables 2–4 on `base`, with the run lengths `durations`.
pub fn paper_targets(base: &Scenario, durations: &[f64]) -> Vec<Target> {
    let mut v = Vec::new();
    for (pi, p) in PROFILES.iter().enumerate() {
        for (ki, kind) in ControllerKind::PAPER.iter().enumerate() {
            v.push(Target {
                table: p.table.into(),
                controller: kind.label().into(),
                scenario: cell_scenario(base, p, *kind, durations[pi]).to_toml(),
                indices: p.paper[ki],
            });
        }
    }
    v
}

/// The cells of a `compare.json` (its values; the runs are rebuilt on `base` with the
/// table's run lengths, so that a compare of another plant is the target for this one).
pub fn compare_targets(base: &Scenario, json: &serde_json::Value) -> anyhow::Result<Vec<Target>> {
    let mut v = Vec::new();
    let tables = json["tables"].as_array().context("compare.json: no 'tables'")?;
    for t in tables {
        let key = t["profile"].as_str().context("compare.json: a table without 'profile'")?;
        let p =
            PROFILES.iter().find(|p| p.key == key).with_context(|| format!("compare.json: unknown profile {key}"))?;
        let duration = t["duration_s"].as_f64().unwrap_or(p.duration_s);
        for c in t["cells"].as_array().context("compare.json: a table without 'cells'")? {
            let label = c["controller"].as_str().context("compare.json: a cell without 'controller'")?;
            let Some(kind) = ControllerKind::from_label(label) else { continue };
            let get = |k: &str| c[k].as_f64();
            let (Some(me), Some(mu), Some(sigma)) = (get("me_mm"), get("mu_mm"), get("sigma_mm")) else { continue };
            v.push(Target {
                table: p.table.into(),
                controller: label.into(),
                scenario: cell_scenario(base, p, kind, duration).to_toml(),
                indices: [me, mu, sigma],
            });
        }
    }
    if v.is_empty() {
        anyhow::bail!("compare.json: no cell with indices");
    }
    Ok(v)
}

/// A recorded run folder (summary.json + scenario.toml): one cell, its own scenario.
pub fn run_target(dir: &Path) -> anyhow::Result<Vec<Target>> {
    let text = std::fs::read_to_string(dir.join("scenario.toml")).context("scenario.toml of the run")?;
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).context("summary.json of the run")?)?;
    let t = &summary["tracking"];
    let get = |k: &str| t[k].as_f64().with_context(|| format!("summary.json: no tracking.{k}"));
    let s = Scenario::from_toml(&text).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(vec![Target {
        table: dir.display().to_string(),
        controller: s.controller.kind.label().into(),
        scenario: text,
        indices: [get("me_mm")?, get("mu_mm")?, get("sigma_mm")?],
    }])
}

/// (ME, μ, σ) in mm of one scenario run in process, over the window the logger uses
/// (the last `window_s` of the planned ticks); `None` if the run faulted.
pub fn simulate(s: &Scenario) -> Option<[f64; 3]> {
    let ticks = s.ticks();
    let window_ticks = (s.window_s() / (s.timing.period_us as f64 * 1e-6)).round() as u64;
    let start = ticks.saturating_sub(window_ticks);
    let mut sim = Sim::new(SimConfig::from(s));
    let mut tracking = Tracking::default();
    for k in 0..ticks {
        let t = sim.step();
        if t.end.is_some() {
            return None;
        }
        if k >= start {
            tracking.push(t.x_meas_m - t.x_d_m);
        }
    }
    tracking.indices().map(|i| [i.me_mm, i.mu_mm, i.sigma_mm])
}

/// Index of a name in (ME, μ, σ).
fn index_of(name: &str) -> Option<usize> {
    match name {
        "me" => Some(0),
        "mu" => Some(1),
        "sigma" => Some(2),
        _ => None,
    }
}

/// ln 1.05: the separation the ranking penalty asks of two cells in the target's order.
const MARGIN: f64 = 0.04879016416943205;

/// The value a faulted run counts as (mm).
const FAILED_MM: f64 = 100.0;

/// The problem: targets, parameters, the settings every evaluation shares.
pub struct Problem {
    /// Cells to reproduce.
    pub targets: Vec<Target>,
    /// Values to fit.
    pub params: Vec<Param>,
    /// `--set` overrides applied to every cell before the fitted values.
    pub sets: Vec<String>,
    /// Which of (ME, μ, σ) enter the objective.
    pub indices: Vec<usize>,
    /// Threads per evaluation.
    pub jobs: usize,
    /// Evaluations so far.
    pub evaluations: AtomicUsize,
}

impl Problem {
    /// The overrides that set the parameters to `values`.
    fn overrides(&self, values: &[f64]) -> Vec<String> {
        let mut sets = self.sets.clone();
        sets.extend(self.params.iter().zip(values).map(|(p, v)| format!("{}={v:e}", p.key)));
        sets
    }

    /// Every cell's indices at `values` (in target order; `None`: faulted).
    pub fn indices_at(&self, values: &[f64]) -> anyhow::Result<Vec<Option<[f64; 3]>>> {
        let sets = self.overrides(values);
        let scenarios = self
            .targets
            .iter()
            .map(|t| {
                Scenario::load_text(Some((&t.scenario, "a fit cell")), &sets)
                    .map_err(|e| anyhow::anyhow!("{} {}: {e}", t.table, t.controller))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let out = run_jobs(self.jobs, &scenarios, None, simulate);
        self.evaluations.fetch_add(1, Ordering::SeqCst);
        // (no stop flag: every cell ran)
        Ok(out.into_iter().map(Option::flatten).collect())
    }

    /// J of the module docs for the cells' indices.
    pub fn objective(&self, ours: &[Option<[f64; 3]>]) -> f64 {
        let value = |c: usize, i: usize| ours[c].map_or(FAILED_MM, |v| v[i]).max(1e-9);
        let mut fit = 0.0;
        let mut n = 0usize;
        for (c, t) in self.targets.iter().enumerate() {
            for &i in &self.indices {
                fit += (value(c, i) / t.indices[i]).ln().powi(2);
                n += 1;
            }
        }
        let (mut order, mut pairs) = (0.0, 0usize);
        for a in 0..self.targets.len() {
            for b in 0..self.targets.len() {
                if self.targets[a].table != self.targets[b].table {
                    continue;
                }
                for &i in &self.indices {
                    let (ta, tb) = (self.targets[a].indices[i], self.targets[b].indices[i]);
                    if ta < tb {
                        // the margin never exceeds half the targets' own separation, so the
                        // targets themselves cost nothing
                        let margin = MARGIN.min(0.5 * (tb / ta).ln());
                        order += ((value(a, i) / value(b, i)).ln() + margin).max(0.0).powi(2);
                        pairs += 1;
                    }
                }
            }
        }
        fit / n.max(1) as f64 + if pairs > 0 { order / pairs as f64 } else { 0.0 }
    }

    /// The parameter values at the unit point `t`.
    pub fn values(&self, t: &[f64]) -> Vec<f64> {
        self.params.iter().zip(t).map(|(p, t)| p.value(*t)).collect()
    }
}

impl CostFunction for Problem {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, t: &Self::Param) -> Result<f64, argmin::core::Error> {
        let outside: f64 = t.iter().map(|x| (x - x.clamp(0.0, 1.0)).powi(2)).sum();
        let ours = self.indices_at(&self.values(t))?;
        Ok(self.objective(&ours) + 10.0 * outside)
    }
}

/// splitmix64: the seed's stream for the initial simplex.
fn splitmix(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

/// The initial simplex on the unit cube for `start` and `seed`.
pub fn initial_simplex(start: &[f64], seed: u64) -> Vec<Vec<f64>> {
    let mut state = seed;
    let mut simplex = vec![start.to_vec()];
    for i in 0..start.len() {
        let r = splitmix(&mut state);
        let size = 0.15 + 0.15 * splitmix(&mut state);
        let mut step = if r < 0.5 { -size } else { size };
        if !(0.0..=1.0).contains(&(start[i] + step)) {
            step = -step;
        }
        let mut v = start.to_vec();
        v[i] = (v[i] + step).clamp(0.0, 1.0);
        simplex.push(v);
    }
    simplex
}

/// Four significant digits.
pub fn round4(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    // through the decimal text: the nearest double to the four-digit number
    format!("{v:.3e}").parse().expect("a formatted float parses")
}

/// The result of a fit.
#[derive(Debug, Clone)]
pub struct FitResult {
    /// Fitted values (rounded), in parameter order.
    pub values: Vec<f64>,
    /// J at the rounded values.
    pub objective: f64,
    /// J at the start point.
    pub start_objective: f64,
    /// Every cell's indices at the rounded values.
    pub indices: Vec<Option<[f64; 3]>>,
    /// Objective evaluations.
    pub evaluations: usize,
    /// Nelder–Mead iterations.
    pub iterations: u64,
}

/// Runs the fit.
pub fn fit(problem: Problem, seed: u64, max_iters: u64) -> anyhow::Result<FitResult> {
    let start: Vec<f64> = problem.params.iter().map(|p| p.start_unit()).collect();
    let start_objective = problem.objective(&problem.indices_at(&problem.values(&start))?);
    let solver = NelderMead::new(initial_simplex(&start, seed)).with_sd_tolerance(1e-5)?;
    let res = Executor::new(problem, solver).configure(|s| s.max_iters(max_iters)).run()?;
    let iterations = res.state().get_iter();
    let best = res.state().get_best_param().cloned().unwrap_or(start);
    let problem = res.problem.problem.context("the problem is returned")?;
    let values: Vec<f64> = problem.values(&best).into_iter().map(round4).collect();
    let indices = problem.indices_at(&values)?;
    Ok(FitResult {
        objective: problem.objective(&indices),
        start_objective,
        evaluations: problem.evaluations.load(Ordering::SeqCst),
        iterations,
        values,
        indices,
    })
}

/// Ranks of a column (1 = smallest), as `hil compare` counts them.
fn ranks(values: &[f64]) -> Vec<usize> {
    values.iter().map(|x| 1 + values.iter().filter(|y| *y < x).count()).collect()
}

/// The table of the fitted indices beside the targets, one block per table.
pub fn print_table(targets: &[Target], ours: &[Option<[f64; 3]>]) {
    let mut tables: Vec<&str> = Vec::new();
    for t in targets {
        if !tables.contains(&t.table.as_str()) {
            tables.push(&t.table);
        }
    }
    let mut within = (0usize, 0usize);
    for table in tables {
        let rows: Vec<usize> = (0..targets.len()).filter(|&i| targets[i].table == table).collect();
        println!();
        println!("{table}, in mm: fitted [rank] (target [rank]) ratio");
        println!("{:<7}{:>32}{:>32}{:>32}", "", "ME", "μ", "σ");
        let col = |i: usize| -> (Vec<f64>, Vec<f64>) {
            (
                rows.iter().map(|&r| ours[r].map_or(FAILED_MM, |v| v[i])).collect(),
                rows.iter().map(|&r| targets[r].indices[i]).collect(),
            )
        };
        let cols: Vec<_> = (0..3).map(col).collect();
        let rk: Vec<_> = cols.iter().map(|(o, t)| (ranks(o), ranks(t))).collect();
        for (j, &r) in rows.iter().enumerate() {
            let cell = |i: usize| {
                let (o, t) = (cols[i].0[j], cols[i].1[j]);
                format!("{o:.4} [{}] ({t:.4} [{}]) {:.2}", rk[i].0[j], rk[i].1[j], o / t)
            };
            println!("{:<7}{:>32}{:>32}{:>32}", targets[r].controller, cell(0), cell(1), cell(2));
            let ratio = cols[0].0[j] / cols[0].1[j];
            within.1 += 1;
            if (0.6..=1.4).contains(&ratio) {
                within.0 += 1;
            }
        }
        let same = |i: usize| if rk[i].0 == rk[i].1 { "same" } else { "differs" };
        println!("ranking vs target: ME {}, μ {}, σ {}", same(0), same(1), same(2));
    }
    println!();
    println!("ME within ±40 % of the target: {} of {}", within.0, within.1);
}

/// Options of `hil fit`.
#[derive(Debug, clap::Args)]
#[command(mut_arg("scenario", |a| a.help("Scenario TOML file (default: the built-in `realistic` preset)")))]
pub struct Args {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// A value to fit within bounds, KEY=LO..HI or KEY=LO..HI@START (dotted scenario key;
    /// repeat for several), e.g. uncertainty.flow_gain_deviation=-0.3..0.
    #[arg(long = "param", value_name = "KEY=LO..HI[@START]", required = true)]
    pub params: Vec<String>,
    /// Target indices: `paper` (Tables 2–4), a compare.json, or a run folder (summary.json
    /// and scenario.toml).
    #[arg(long, default_value = "paper", value_name = "paper|FILE|DIR")]
    pub target: String,
    /// Indices in the objective, of me, mu, sigma.
    #[arg(long, value_delimiter = ',', default_value = "me")]
    pub indices: Vec<String>,
    /// Run lengths of the 0.5 Hz, 1 Hz and 0.1 Hz trajectories in s (default 10,8,20).
    #[arg(long, value_delimiter = ',')]
    pub durations: Option<Vec<f64>>,
    /// Seed of the initial simplex.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Nelder–Mead iterations at most.
    #[arg(long, default_value_t = 40)]
    pub max_iters: u64,
    /// Threads per evaluation (default: the number of CPUs).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Scenario file to write (default: fit.toml).
    #[arg(long, value_name = "FILE.toml")]
    pub out: Option<PathBuf>,
    /// Name of the written scenario (default: the base's name with "-fit").
    #[arg(long)]
    pub name: Option<String>,
}

/// `hil fit`: 0 done, 2 invalid input, 1 the scenario could not be written.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    if a.scenario.mode.is_some() || a.scenario.duration.is_some() {
        return Err(invalid("--mode/--duration: the fit runs each target cell in process with its own length"));
    }
    let params =
        a.params.iter().map(|p| Param::parse(p)).collect::<Result<Vec<_>, _>>().map_err(|e| invalid(e.to_string()))?;
    let indices = a
        .indices
        .iter()
        .map(|i| index_of(i).ok_or_else(|| invalid(format!("--indices: '{i}' is not one of me, mu, sigma"))))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let durations = a.durations.clone().unwrap_or_else(|| PROFILES.iter().map(|p| p.duration_s).collect());
    if durations.len() != 3 || durations.iter().any(|d| !d.is_finite() || *d <= 0.0) {
        return Err(invalid(format!("--durations: expected three positive run lengths in s, got {durations:?}")));
    }
    let base_text = match &a.scenario.scenario {
        Some(p) => std::fs::read_to_string(p).map_err(|e| invalid(format!("cannot read {}: {e}", p.display())))?,
        None => REALISTIC.to_string(),
    };
    // the base keeps the user's overrides; the fitted keys must exist in the scenario
    let base = Scenario::load_text(Some((&base_text, "the base scenario")), &a.scenario.set)
        .map_err(|e| invalid(e.to_string()))?;
    let targets = match a.target.as_str() {
        "paper" => paper_targets(&base, &durations),
        path if Path::new(path).is_dir() => run_target(Path::new(path)).map_err(|e| invalid(format!("{e:#}")))?,
        path => {
            let text = std::fs::read_to_string(path).map_err(|e| invalid(format!("cannot read {path}: {e}")))?;
            let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| invalid(format!("{path}: {e}")))?;
            compare_targets(&base, &json).map_err(|e| invalid(format!("{e:#}")))?
        }
    };
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).clamp(1, 16);
    let problem = Problem {
        targets: targets.clone(),
        params: params.clone(),
        sets: Vec::new(),
        indices,
        jobs,
        evaluations: AtomicUsize::new(0),
    };
    // every corner of the box must be a valid scenario (the keys exist and are in range)
    for corner in [params.iter().map(|p| p.lo).collect::<Vec<_>>(), params.iter().map(|p| p.hi).collect()] {
        for t in &targets {
            Scenario::load_text(Some((&t.scenario, "a fit cell")), &problem.overrides(&corner))
                .map_err(|e| invalid(format!("--param bounds: {e}")))?;
        }
    }
    eprintln!(
        "hil: fitting {} value(s) to {} target cell(s) ({} thread(s), seed {}, at most {} iterations)",
        params.len(),
        targets.len(),
        jobs,
        a.seed,
        a.max_iters
    );
    let r = fit(problem, a.seed, a.max_iters)?;
    println!(
        "objective J = {:.6} (start {:.6}), {} iterations, {} evaluations",
        r.objective, r.start_objective, r.iterations, r.evaluations
    );
    println!("fitted values:");
    for (p, v) in params.iter().zip(&r.values) {
        println!("  {} = {v:e} (bounds {:e} .. {:e})", p.key, p.lo, p.hi);
    }
    print_table(&targets, &r.indices);

    let sets: Vec<String> = params.iter().zip(&r.values).map(|(p, v)| format!("{}={v:e}", p.key)).collect();
    let mut all_sets = a.scenario.set.clone();
    all_sets.extend(sets);
    let mut fitted =
        Scenario::load_text(Some((&base_text, "the base scenario")), &all_sets).map_err(|e| invalid(e.to_string()))?;
    fitted.name = a.name.clone().unwrap_or_else(|| format!("{}-fit", base.name));
    let command: Vec<String> = std::iter::once("hil".to_string()).chain(std::env::args().skip(1)).collect();
    let mut text = format!(
        "# Scenario '{}', produced by\n#   {}\n# objective J = {:.6} over {} target cell(s); fitted:\n",
        fitted.name,
        command.join(" "),
        r.objective,
        targets.len()
    );
    for (p, v) in params.iter().zip(&r.values) {
        text += &format!("#   {} = {v:e}\n", p.key);
    }
    text += &fitted.to_toml();
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("fit.toml"));
    hil_logger::write_atomically(&out, text.as_bytes()).with_context(|| out.display().to_string())?;
    println!("scenario: {}", out.display());
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_parse_and_map_onto_the_unit_interval() {
        let p = Param::parse("uncertainty.flow_gain_deviation=-0.3..0.1@-0.1").unwrap();
        assert_eq!((p.key.as_str(), p.lo, p.hi, p.start), ("uncertainty.flow_gain_deviation", -0.3, 0.1, Some(-0.1)));
        assert!((p.value(p.unit(-0.2)) + 0.2).abs() < 1e-15 && p.value(2.0) == 0.1);
        let l = Param::parse("uncertainty.valve_leakage_m3_per_s_pa=1e-13..1e-11").unwrap();
        assert!(l.log_scale() && (l.value(0.5) / 1e-12 - 1.0).abs() < 1e-12);
        for bad in ["x", "x=1", "x=2..1", "x=0..1@3", "x=a..b"] {
            assert!(Param::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(Param::parse("x=2..1"), Err(ParamError::Bounds("x=2..1".into())));
        assert_eq!(Param::parse("x=0..1@3"), Err(ParamError::Start("x=0..1@3".into())));
        assert_eq!(
            Param::parse("x=a..b").unwrap_err().to_string(),
            "--param 'x=a..b': expected KEY=LO..HI or KEY=LO..HI@START"
        );
    }

    #[test]
    fn rounding_and_the_simplex_are_deterministic() {
        assert_eq!(round4(-0.1523456), -0.1523);
        assert_eq!(round4(1.23456e-12), 1.235e-12);
        let a = initial_simplex(&[0.5, 0.9], 7);
        assert_eq!(a, initial_simplex(&[0.5, 0.9], 7));
        assert_eq!(a.len(), 3);
        assert!(a.iter().flatten().all(|x| (0.0..=1.0).contains(x)));
        assert_ne!(a, initial_simplex(&[0.5, 0.9], 8));
    }

    impl Problem {
        fn clone_empty(&self) -> Problem {
            Problem {
                targets: vec![],
                params: vec![],
                sets: vec![],
                indices: self.indices.clone(),
                jobs: 1,
                evaluations: AtomicUsize::new(0),
            }
        }
    }

    #[test]
    fn the_objective_is_zero_on_target_and_penalises_inverted_ranks() {
        let t = |c: &str, v: f64| Target {
            table: "T".into(),
            controller: c.into(),
            scenario: String::new(),
            indices: [v; 3],
        };
        let p = Problem {
            targets: vec![t("A", 1.0), t("B", 2.0)],
            params: vec![],
            sets: vec![],
            indices: vec![0],
            jobs: 1,
            evaluations: AtomicUsize::new(0),
        };
        // on target the order term is satisfied, also for targets closer than the 5 % margin
        assert_eq!(p.objective(&[Some([1.0; 3]), Some([2.0; 3])]), 0.0);
        let close = Problem { targets: vec![t("A", 1.0), t("B", 1.01)], ..p.clone_empty() };
        assert_eq!(close.objective(&[Some([1.0; 3]), Some([1.01; 3])]), 0.0);
        // the same log errors, swapped order, cost more
        let right = p.objective(&[Some([1.2; 3]), Some([1.6; 3])]);
        let wrong = p.objective(&[Some([1.7; 3]), Some([1.6; 3])]);
        assert!(wrong > right && right > 0.0, "{right} {wrong}");
    }
}
