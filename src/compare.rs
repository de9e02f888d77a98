//! `hil compare`: the paper's Section IV comparison — five controllers on the three
//! trajectories — through the real four-process stack in lockstep, beside Tables 2–4.
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use hil_controller::ControllerKind;
use hil_logger::{Summary, TrackingSummary};
use hil_scenario::ScenarioArgs;
use hil_scenario::{Mode, Scenario, WaitStrategy};
use hil_trajectory::TrajectoryParams;
use serde::Serialize;

use crate::exit::{invalid, ExitStatus};
use crate::jobs::run_jobs;
use crate::report::{esc, line_chart, page, read_ticks, ChartError, Series, TickRow};

/// The `realistic` preset, compiled in so `hil compare` works from any directory.
pub const REALISTIC: &str = include_str!("../scenarios/realistic.toml");

/// One of the paper's trajectories with its table.
pub struct Profile {
    /// Short key (folder name).
    pub key: &'static str,
    /// The paper's table.
    pub table: &'static str,
    /// Amplitude.
    pub amplitude_m: f64,
    /// Frequency.
    pub frequency_hz: f64,
    /// Periods in the paper's window.
    pub window_periods: f64,
    /// Default run length.
    pub duration_s: f64,
    /// The paper's (ME, μ, σ) in mm, in the order of [`ControllerKind::PAPER`]: RFC, PI, FLC, VFPI, CIRC.
    pub paper: [[f64; 3]; 5],
}

impl Profile {
    /// The paper's (ME, μ, σ) of `kind`, if the paper has the controller.
    pub fn paper_row(&self, kind: ControllerKind) -> Option<[f64; 3]> {
        ControllerKind::PAPER.iter().position(|&k| k == kind).map(|i| self.paper[i])
    }
}

/// Tables 2, 3 and 4 of the paper.
pub const PROFILES: [Profile; 3] = [
    Profile {
        key: "20mm-0.5Hz",
        table: "Table 2",
        amplitude_m: 0.02,
        frequency_hz: 0.5,
        window_periods: 2.0,
        duration_s: 10.0,
        paper: [
            [0.6356, 0.3120, 0.1744],
            [0.4667, 0.2362, 0.1394],
            [0.1942, 0.0584, 0.0483],
            [0.1122, 0.0481, 0.0269],
            [0.0582, 0.0169, 0.0114],
        ],
    },
    Profile {
        key: "20mm-1Hz",
        table: "Table 3",
        amplitude_m: 0.02,
        frequency_hz: 1.0,
        window_periods: 2.0,
        duration_s: 8.0,
        paper: [
            [1.4281, 0.6152, 0.3890],
            [1.1132, 0.4958, 0.3299],
            [0.4634, 0.1438, 0.1126],
            [0.2465, 0.0725, 0.0534],
            [0.1969, 0.0625, 0.0382],
        ],
    },
    Profile {
        key: "10mm-0.1Hz",
        table: "Table 4",
        amplitude_m: 0.01,
        frequency_hz: 0.1,
        window_periods: 1.0,
        duration_s: 20.0,
        paper: [
            [0.1434, 0.0660, 0.0467],
            [0.0241, 0.0155, 0.0053],
            [0.0513, 0.0348, 0.0105],
            [0.0096, 0.0028, 0.0017],
            [0.0084, 0.0006, 0.0008],
        ],
    },
];

/// One cell of the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    /// Controller.
    pub controller: String,
    /// Its control law, in one line.
    pub law: String,
    /// Our indices (mm).
    pub me_mm: Option<f64>,
    /// μ.
    pub mu_mm: Option<f64>,
    /// σ.
    pub sigma_mm: Option<f64>,
    /// Our rank per index (1 = smallest) among the compared controllers.
    pub rank: [usize; 3],
    /// Our rank among the compared controllers the paper has (beside `paper_rank`; none for
    /// a controller the paper does not have).
    pub rank_among_paper: Option<[usize; 3]>,
    /// The paper's indices (none for a controller the paper does not have).
    pub paper_mm: Option<[f64; 3]>,
    /// The paper's rank per index, among the compared controllers the paper has.
    pub paper_rank: Option<[usize; 3]>,
    /// How the run ended.
    pub end_reason: String,
    /// Samples lost.
    pub samples_lost: Option<u64>,
    /// Run folder.
    pub out_dir: String,
    /// The effective scenario of the run.
    pub scenario: String,
}

/// One table.
#[derive(Debug, Clone, Serialize)]
pub struct TableResult {
    /// Profile key.
    pub profile: String,
    /// The paper's table.
    pub table: String,
    /// Amplitude.
    pub amplitude_m: f64,
    /// Frequency.
    pub frequency_hz: f64,
    /// Run length.
    pub duration_s: f64,
    /// Window of the indices (last … s).
    pub window_s: f64,
    /// Cells in the order of `--controllers` (default: the paper's row order).
    pub cells: Vec<Cell>,
    /// Columns (ME, μ, σ) whose complete ranking of the paper's controllers equals the
    /// paper's (none when fewer than two of them are compared).
    pub ranking_matches_paper: Option<[bool; 3]>,
    /// Columns whose best of the paper's controllers is the paper's best (none when fewer
    /// than two of them are compared).
    pub best_matches_paper: Option<[bool; 3]>,
}

/// `compare.json`.
#[derive(Debug, Clone, Serialize)]
pub struct CompareResult {
    /// The base scenario every run derives from.
    pub base_scenario: String,
    /// (controller, its control law) in the tables' order.
    pub laws: Vec<(String, String)>,
    /// Tables 2–4.
    pub tables: Vec<TableResult>,
}

/// (completed cleanly, summary.json) of one run.
type RunResult = (bool, Option<Summary>);

/// The three columns of a table, eqs (31)–(33), as the window's indices of a summary.
const INDICES: [fn(&TrackingSummary) -> Option<f64>; 3] = [|t| t.me_mm, |t| t.mu_mm, |t| t.sigma_mm];

fn ranks(values: &[Option<f64>]) -> Vec<usize> {
    values
        .iter()
        .map(|v| match v {
            Some(x) => 1 + values.iter().filter(|o| o.is_some_and(|y| y < *x)).count(),
            None => values.len(),
        })
        .collect()
}

/// The scenario of one cell.
pub fn cell_scenario(base: &Scenario, p: &Profile, kind: ControllerKind, duration_s: f64) -> Scenario {
    let mut s = base.clone();
    s.name = format!("{}-{}-{}", base.name, p.key, kind.key());
    s.run.mode = Mode::Lockstep;
    s.run.duration_s = duration_s;
    s.controller.kind = kind;
    s.trajectory = TrajectoryParams::ArctanSine { amplitude_m: p.amplitude_m, frequency_hz: p.frequency_hz };
    s.logger.window_s = p.window_periods / p.frequency_hz;
    s
}

/// One run of the comparison: a cell of a table.
struct Run {
    /// Index into [`PROFILES`].
    profile: usize,
    /// The controller.
    controller: ControllerKind,
    /// Its scenario.
    scenario: Scenario,
    /// Its output folder.
    dir: PathBuf,
}

/// Refuses the options a comparison cannot take.
fn check_options(args: &ScenarioArgs, durations: &[f64]) -> anyhow::Result<()> {
    if args.mode.as_deref() == Some("realtime") {
        return Err(invalid(
            "--mode: compare always runs in lockstep (the comparison must not depend on this machine's timing)",
        ));
    }
    if args.duration.is_some() {
        return Err(invalid("--duration: compare takes --durations A,B,C (one per trajectory; default 10,8,20)"));
    }
    if durations.len() != 3 || durations.iter().any(|d| !d.is_finite() || *d <= 0.0) {
        return Err(invalid(format!("--durations: expected three positive run lengths in s, got {durations:?}")));
    }
    // the indices are taken over the profile's last periods, which a run must hold
    for (p, &d) in PROFILES.iter().zip(durations) {
        let window_s = p.window_periods / p.frequency_hz;
        if d < window_s {
            return Err(invalid(format!(
                "--durations: {d} s for {} ({}) is out of range: allowed at least {window_s} s, its window of {} \
                 periods over which the indices are taken",
                p.key, p.table, p.window_periods
            )));
        }
    }
    Ok(())
}

/// The scenario every run derives from: the given one, or the built-in realistic preset.
fn base_scenario(args: &ScenarioArgs, wait: Option<WaitStrategy>) -> anyhow::Result<Scenario> {
    let mut base = match &args.scenario {
        Some(_) => args.load(),
        None => Scenario::load_text(Some((REALISTIC, "the built-in realistic preset")), &args.set),
    }
    .map_err(|e| invalid(e.to_string()))?;
    if let Some(w) = wait {
        base.timing.lockstep_wait = w;
    }
    Ok(base)
}

/// Every run of the tables, each scenario validated and gain-checked before any process
/// starts, in table order.
fn plan_runs(
    base: &Scenario,
    controllers: &[ControllerKind],
    durations: &[f64],
    out: &Path,
    force: bool,
) -> anyhow::Result<Vec<Run>> {
    let mut runs = Vec::new();
    for (pi, p) in PROFILES.iter().enumerate() {
        for kind in controllers {
            let s = cell_scenario(base, p, *kind, durations[pi]);
            s.validate().map_err(|e| {
                invalid(
                    e.iter()
                        .map(|x| format!("{} ({}): scenario key '{}': {}", p.key, kind.label(), x.key, x.message))
                        .collect::<Vec<_>>()
                        .join("\n"),
                )
            })?;
            crate::gains::preflight(&s, force).map_err(|e| invalid(format!("{} with {}: {e}", p.key, kind.label())))?;
            runs.push(Run { profile: pi, controller: *kind, scenario: s, dir: out.join(p.key).join(kind.key()) });
        }
    }
    Ok(runs)
}

/// Runs every run through the stack, `jobs` at a time, with a progress bar: the results in
/// the order of `runs` (`None`: not started, the user stopped the comparison).
fn run_all(runs: &[Run], jobs: usize) -> Vec<Option<RunResult>> {
    let bar = indicatif::ProgressBar::new(runs.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} runs  {elapsed_precise}  {msg}")
            .expect("valid template"),
    );
    let stop = hil_runtime::shutdown_flag();
    let results = run_jobs(jobs, runs, Some(&stop), |r| {
        let s = &r.scenario;
        bar.set_message(s.name.clone());
        let result = match crate::launch::launch(s, &r.dir, &crate::launch::fresh_domain(), true) {
            Ok(o) => (o.ok, o.summary),
            Err(e) => {
                bar.println(format!("{}: {e:#}", s.name));
                (false, None)
            }
        };
        bar.inc(1);
        result
    });
    bar.finish_and_clear();
    results
}

/// Table `pi` of the results: our indices and ranks beside the paper's; also counts the
/// runs that did not complete into `failures`.
fn table(
    pi: usize,
    durations: &[f64],
    runs: &[Run],
    results: &[Option<RunResult>],
    failures: &mut usize,
) -> TableResult {
    let p = &PROFILES[pi];
    let idx: Vec<usize> = (0..runs.len()).filter(|&i| runs[i].profile == pi).collect();
    let summary = |i: usize| results[i].as_ref().and_then(|(_, s)| s.as_ref());
    let cols: Vec<Vec<Option<f64>>> = INDICES
        .iter()
        .map(|index| idx.iter().map(|&i| summary(i).and_then(|s| index(&s.tracking))).collect())
        .collect();
    let our_ranks: Vec<Vec<usize>> = cols.iter().map(|c| ranks(c)).collect();
    // the paper's side: the compared controllers it has, ranked among themselves
    let paper: Vec<Option<[f64; 3]>> = idx.iter().map(|&i| p.paper_row(runs[i].controller)).collect();
    let in_paper: Vec<usize> = (0..idx.len()).filter(|&row| paper[row].is_some()).collect();
    let paper_ranks: Vec<Vec<usize>> =
        (0..3).map(|c| ranks(&in_paper.iter().map(|&row| paper[row].map(|v| v[c])).collect::<Vec<_>>())).collect();
    let ours_among_paper: Vec<Vec<usize>> =
        cols.iter().map(|col| ranks(&in_paper.iter().map(|&row| col[row]).collect::<Vec<_>>())).collect();
    let mut cells = Vec::new();
    for (row, &i) in idx.iter().enumerate() {
        let (ok, summary) = results[i].clone().unwrap_or((false, None));
        if !ok {
            *failures += 1;
        }
        let r = &runs[i];
        let kind = r.controller;
        let paper_at = in_paper.iter().position(|&q| q == row);
        cells.push(Cell {
            controller: kind.label().into(),
            law: kind.law().into(),
            me_mm: cols[0][row],
            mu_mm: cols[1][row],
            sigma_mm: cols[2][row],
            rank: [our_ranks[0][row], our_ranks[1][row], our_ranks[2][row]],
            paper_mm: paper[row],
            paper_rank: paper_at.map(|q| [paper_ranks[0][q], paper_ranks[1][q], paper_ranks[2][q]]),
            rank_among_paper: paper_at
                .map(|q| [ours_among_paper[0][q], ours_among_paper[1][q], ours_among_paper[2][q]]),
            end_reason: summary.as_ref().map_or("failed".into(), |v| v.end_reason.clone()),
            samples_lost: summary.as_ref().map(|v| v.samples.lost),
            out_dir: r.dir.display().to_string(),
            scenario: r.scenario.to_toml(),
        });
    }
    let best = |ranks: &Vec<usize>| ranks.iter().position(|&r| r == 1);
    let comparable = in_paper.len() >= 2;
    TableResult {
        profile: p.key.into(),
        table: p.table.into(),
        amplitude_m: p.amplitude_m,
        frequency_hz: p.frequency_hz,
        duration_s: durations[pi],
        window_s: p.window_periods / p.frequency_hz,
        ranking_matches_paper: comparable.then(|| [0, 1, 2].map(|c| ours_among_paper[c] == paper_ranks[c])),
        best_matches_paper: comparable.then(|| [0, 1, 2].map(|c| best(&ours_among_paper[c]) == best(&paper_ranks[c]))),
        cells,
    }
}

/// The `--controllers` list (default: the paper's five, in its table order).
pub fn controllers(keys: Option<&[String]>) -> anyhow::Result<Vec<ControllerKind>> {
    let Some(keys) = keys else { return Ok(ControllerKind::PAPER.to_vec()) };
    let mut kinds = Vec::new();
    for key in keys {
        let kind = ControllerKind::from_key(key.trim()).ok_or_else(|| {
            invalid(format!("--controllers: unknown controller '{key}': allowed {}", ControllerKind::keys()))
        })?;
        if kinds.contains(&kind) {
            return Err(invalid(format!("--controllers: '{key}' is listed twice")));
        }
        kinds.push(kind);
    }
    if kinds.is_empty() {
        return Err(invalid("--controllers: give at least one controller"));
    }
    Ok(kinds)
}

/// Prints the tables and writes `compare.json` and `report.html` into `out`.
fn write_results(result: &CompareResult, out: &Path) -> anyhow::Result<()> {
    for t in &result.tables {
        print_table(t);
    }
    println!();
    for (label, law) in &result.laws {
        println!("{label:<6}{law}");
    }
    std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
    let json = out.join("compare.json");
    hil_logger::write_atomically(&json, (serde_json::to_string_pretty(result)? + "\n").as_bytes())
        .with_context(|| json.display().to_string())?;
    let html = out.join("report.html");
    hil_logger::write_atomically(&html, compare_report(result)?.as_bytes())
        .with_context(|| html.display().to_string())?;
    println!("files: {}, {}", json.display(), html.display());
    Ok(())
}

/// `hil compare`: 0 all runs completed, 2 refused before any run, 3 a run failed, 1 the
/// results could not be written.
pub fn run(
    args: &ScenarioArgs,
    controllers: &[ControllerKind],
    durations: &[f64],
    jobs: Option<usize>,
    wait: Option<WaitStrategy>,
    out: Option<PathBuf>,
    force: bool,
) -> anyhow::Result<ExitCode> {
    check_options(args, durations)?;
    let base = base_scenario(args, wait)?;
    let out = out.unwrap_or_else(|| PathBuf::from("runs").join(format!("compare-{}", crate::launch::fresh_domain())));
    crate::launch::refuse_a_record_in(&out, &["compare.json"], "a comparison")?;
    let runs = plan_runs(&base, controllers, durations, &out, force)?;
    // a stopped comparison's runs, for one
    for r in &runs {
        crate::launch::refuse_a_record_in(&r.dir, &crate::launch::RUN_RECORD_FILES, "a run's record")?;
    }
    let need = runs.iter().map(|r| crate::launch::record_bytes(&r.scenario)).fold(0u64, u64::saturating_add);
    crate::launch::check_room(&out, need, force)?;
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    // a spinning run keeps its plant and controller busy: one run per two CPUs
    let spinning = base.timing.lockstep_wait == WaitStrategy::Spin;
    let jobs = jobs.unwrap_or(if spinning { (cpus / 2).max(1) } else { cpus }).clamp(1, 16);
    eprintln!(
        "hil: comparing {} controllers on {} trajectories ({} runs, {jobs} at a time, lockstep, {} waits) into {}",
        controllers.len(),
        PROFILES.len(),
        runs.len(),
        if spinning { "spinning" } else { "blocking" },
        out.display()
    );
    let results = run_all(&runs, jobs);
    if hil_runtime::shutdown_flag().load(std::sync::atomic::Ordering::SeqCst) {
        // tables of the cells that ran would rank controllers on what was left out: none
        let done = results.iter().flatten().count();
        eprintln!(
            "hil: comparison stopped, {done} of {} runs started (those running then were interrupted): no tables \
             written; each run's record is in its folder under {}",
            runs.len(),
            out.display()
        );
        return Ok(ExitCode::SUCCESS);
    }

    let mut failures = 0;
    let tables = (0..PROFILES.len()).map(|pi| table(pi, durations, &runs, &results, &mut failures)).collect();
    let laws = controllers.iter().map(|k| (k.label().to_string(), k.law().to_string())).collect();
    let result = CompareResult { base_scenario: base.to_toml(), laws, tables };
    write_results(&result, &out)?;
    if failures > 0 {
        eprintln!("hil: {failures} of {} runs did not complete; see services.log in their folders", runs.len());
        return Ok(ExitStatus::Fault.into());
    }
    Ok(ExitCode::SUCCESS)
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("failed".into(), |x| format!("{x:.4}"))
}

fn print_table(t: &TableResult) {
    println!();
    println!(
        "{} — {} mm {} Hz, indices over the last {} s of {} s, in mm: ours [rank] (paper [rank])",
        t.table,
        t.amplitude_m * 1e3,
        t.frequency_hz,
        t.window_s,
        t.duration_s
    );
    println!("{:<6}{:>26}{:>26}{:>26}", "", "ME", "μ", "σ");
    for c in &t.cells {
        let col = |i: usize, v: Option<f64>| match (c.paper_mm, c.paper_rank) {
            (Some(mm), Some(rank)) => format!("{} [{}] ({:.4} [{}])", fmt(v), c.rank[i], mm[i], rank[i]),
            _ => format!("{} [{}] ({:^10})", fmt(v), c.rank[i], "–"),
        };
        println!("{:<6}{:>26}{:>26}{:>26}", c.controller, col(0, c.me_mm), col(1, c.mu_mm), col(2, c.sigma_mm));
    }
    let yes = |b: bool| if b { "same" } else { "differs" };
    match (t.ranking_matches_paper, t.best_matches_paper) {
        (Some(r), Some(b)) => println!(
            "ranking vs paper: ME {}, μ {}, σ {} (best: ME {}, μ {}, σ {})",
            yes(r[0]),
            yes(r[1]),
            yes(r[2]),
            yes(b[0]),
            yes(b[1]),
            yes(b[2])
        ),
        _ => println!("ranking vs paper: fewer than two of the paper's controllers compared"),
    }
}

fn compare_report(r: &CompareResult) -> Result<String, ChartError> {
    let mut body = String::from(
        "<p>The controllers on the emulated rig, each run through the four-process stack in lockstep. \
Indices of eqs (31)–(33) over the paper's windows; the paper's experimental values and ranks in grey \
(– for a controller the paper does not have).</p>",
    );
    for t in &r.tables {
        body += &format!(
            "<h2>{} — {} mm, {} Hz</h2><p>last {} s of a {} s run</p><table><tr><th>controller</th><th>ME [mm]</th><th>μ [mm]</th><th>σ [mm]</th></tr>",
            esc(&t.table),
            t.amplitude_m * 1e3,
            t.frequency_hz,
            t.window_s,
            t.duration_s
        );
        for c in &t.cells {
            body += &format!("<tr><td>{}</td>", esc(&c.controller));
            for (i, v) in [c.me_mm, c.mu_mm, c.sigma_mm].into_iter().enumerate() {
                let paper = match (c.paper_mm, c.paper_rank) {
                    (Some(mm), Some(rank)) => format!("{:.4} #{}", mm[i], rank[i]),
                    _ => "–".into(),
                };
                body += &format!(
                    "<td>{} <span class=\"rank\">#{}</span><br><span class=\"paper\">{paper}</span></td>",
                    fmt(v),
                    c.rank[i],
                );
            }
            body += "</tr>";
        }
        body += "</table>";
        body += "<p>";
        for c in &t.cells {
            body += &format!("{}: {}<br>", esc(&c.controller), esc(&c.law));
        }
        body += "</p>";
        let rows: Vec<(String, Vec<TickRow>)> = t
            .cells
            .iter()
            .map(|c| (c.controller.clone(), read_ticks(Path::new(&c.out_dir)).unwrap_or_default()))
            .collect();
        if let Some((_, circ)) = rows.iter().find(|(n, _)| n == "CIRC") {
            body += &line_chart(
                &format!("Position tracking of CIRC, {} mm {} Hz", t.amplitude_m * 1e3, t.frequency_hz),
                "t [s]",
                "position [mm]",
                &[
                    Series::from_rows("desired x_d", circ, |r| r.x_d_m.map(|v| v * 1e3)),
                    Series::from_rows("actual x", circ, |r| r.x_m.map(|v| v * 1e3)),
                ],
            )?;
        }
        let errors = |from: f64| -> Vec<Series> {
            rows.iter()
                .map(|(n, rs)| {
                    let tail: Vec<TickRow> = rs.iter().filter(|r| r.t_s >= from).cloned().collect();
                    Series::from_rows(n, &tail, |r| r.z1_m.map(|v| v * 1e3))
                })
                .collect()
        };
        body += &line_chart("Tracking errors, whole run", "t [s]", "z1 [mm]", &errors(0.0))?;
        body += &line_chart(
            &format!("Tracking errors, last {} s", t.window_s),
            "t [s]",
            "z1 [mm]",
            &errors(t.duration_s - t.window_s),
        )?;
        if let Some((_, circ)) = rows.iter().find(|(n, _)| n == "CIRC") {
            body += &line_chart("Control input of CIRC", "t [s]", "u [V]", &[Series::from_rows("u", circ, |r| r.u_v)])?;
        }
    }
    body += &format!("<h2>Base scenario</h2><pre>{}</pre>", esc(&r.base_scenario));
    Ok(page("CIRC, FLC, RFC, PI and VFPI on the emulated rig (paper Tables 2–4)", &body))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_count_strictly_smaller_values() {
        assert_eq!(ranks(&[Some(3.0), Some(1.0), Some(2.0), None, Some(1.0)]), vec![4, 1, 3, 5, 1]);
    }

    #[test]
    fn the_paper_rankings_are_encoded_as_printed() {
        // Table 2: CIRC best everywhere, RFC worst
        let me: Vec<_> = PROFILES[0].paper.iter().map(|r| Some(r[0])).collect();
        assert_eq!(ranks(&me), vec![5, 4, 3, 2, 1]);
        // Table 4: PI beats FLC on ME (0.0241 < 0.0513)
        let me: Vec<_> = PROFILES[2].paper.iter().map(|r| Some(r[0])).collect();
        assert_eq!(ranks(&me), vec![5, 3, 4, 2, 1]);
    }

    #[test]
    fn the_realistic_preset_applies_exactly_the_listed_values() {
        let s = Scenario::load_text(Some((REALISTIC, "preset")), &[]).unwrap();
        let u = s.uncertainty;
        assert_eq!((u.viscous_friction_deviation, u.bulk_modulus_deviation), (0.1, -0.15));
        assert_eq!((u.friction.enabled, u.friction.coulomb_n, u.friction.static_n), (true, 50.0, 75.0));
        assert_eq!((u.friction.stribeck_velocity_m_per_s, u.friction.tanh_velocity_m_per_s), (0.01, 1e-3));
        assert_eq!((u.leakage_extra_m3_per_s_pa, u.leakage_bias_m3_per_s), (2e-12, 2e-7));
        assert!(!s.sensor.ideal);
        assert_eq!((s.sensor.position_resolution_m, s.sensor.pressure_noise_std_pa), (1e-7, 2000.0));
        assert_eq!((s.sensor.pressure_bits, s.sensor.pressure_range_pa), (16, 20e6));
        assert!(!s.controller.velocity.use_sensor);
        assert_eq!(s.controller.velocity.filter_cutoff_hz, 1000.0);
        assert_eq!(s.timing.io_delay_us, 100);
        // and the controllers keep the nominal Table 1 model
        assert_eq!(s.model, hil_model::CylinderParams::default());
    }
}
