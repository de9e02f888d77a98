//! The aggregates of a sweep (`sweep.json`) and the page a person reads (`report.html`):
//! per controller and trajectory the distribution of each metric, the probability of
//! failing the criteria with its Wilson interval, the unstable share; the metric along a
//! 1-D axis; a heat map over a 2-D grid with the gain check's stability boundary; the ten
//! worst cases with their reproduce commands. Both are functions of the plan and the rows
//! alone, so a gathered sweep writes the same bytes as a local one.
use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::spec::{Plan, NUMERIC};
use super::table::Row;
use crate::report::{esc, line_chart, page, Series};

/// z of a two-sided 95 % interval.
const Z95: f64 = 1.959963984540054;

/// The Wilson score interval of k successes in n trials at 95 %.
pub fn wilson(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let z2 = Z95 * Z95;
    let denom = 1.0 + z2 / n;
    let center = (p + z2 / (2.0 * n)) / denom;
    let half = Z95 * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denom;
    // exact at the ends: none failed, or all
    let lo = if k == 0.0 { 0.0 } else { (center - half).max(0.0) };
    let hi = if k == n { 1.0 } else { (center + half).min(1.0) };
    [lo, hi]
}

/// The q-quantile of sorted values by nearest rank (the value of rank ⌈q·n⌉).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// The distribution of one metric.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stats {
    /// Cases with a value.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub worst: f64,
}

impl Stats {
    fn of(values: &[f64]) -> Option<Stats> {
        if values.is_empty() {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        Some(Stats {
            n: v.len(),
            mean: values.iter().sum::<f64>() / values.len() as f64,
            p50: quantile(&v, 0.5),
            p95: quantile(&v, 0.95),
            p99: quantile(&v, 0.99),
            worst: v[v.len() - 1],
        })
    }
}

/// One controller on one trajectory over all its cases.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Group {
    /// `controller.kind`.
    pub controller: String,
    /// Trajectory.
    pub trajectory: String,
    /// Cases.
    pub cases: usize,
    /// Cases whose run completed (no fault).
    pub completed: usize,
    /// Cases that failed (a fault, or a criterion not met).
    pub failed: usize,
    /// failed / cases.
    pub p_fail: f64,
    /// Its Wilson 95 % interval.
    pub p_fail_95: [f64; 2],
    /// Cases the gain check predicts unstable.
    pub unstable: usize,
    /// unstable / cases with a verdict.
    pub unstable_share: Option<f64>,
    /// The distribution of each numeric metric recorded.
    pub metrics: BTreeMap<String, Stats>,
}

/// Which controller keeps P95 ME lowest on a trajectory, and by how much.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Headline {
    /// Trajectory.
    pub trajectory: String,
    /// Controllers by P95 ME, lowest first: (controller, P95 ME in mm).
    pub ranking: Vec<(String, f64)>,
    /// The runner-up's P95 ME over the best's.
    pub margin: Option<f64>,
}

/// One of the worst cases.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Worst {
    /// Case.
    pub case: usize,
    /// Controller.
    pub controller: String,
    /// Trajectory.
    pub trajectory: String,
    /// Axis values.
    pub values: Vec<String>,
    /// ME (mm).
    pub me_mm: Option<f64>,
    /// End reason.
    pub end_reason: Option<String>,
    /// The command that reruns it.
    pub reproduce: String,
}

/// `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Aggregates {
    /// The sweep's name.
    pub sweep: String,
    /// The base scenario.
    pub base: String,
    /// Its overrides.
    pub base_sets: Vec<String>,
    /// Cases.
    pub cases: usize,
    /// The sweep's seed.
    pub seed: u64,
    /// Axis columns.
    pub axes: Vec<String>,
    /// Pass criteria (besides a completed run).
    pub criteria: Vec<String>,
    /// Per controller and trajectory, in plan order.
    pub groups: Vec<Group>,
    /// Per trajectory (when ME is recorded).
    pub headline: Vec<Headline>,
    /// The ten worst cases: faulted first, then by ME.
    pub worst: Vec<Worst>,
}

/// The (controller, trajectory) pairs in plan order.
fn pairs(rows: &[Row]) -> Vec<(String, String)> {
    let mut v: Vec<(String, String)> = Vec::new();
    for r in rows {
        let p = (r.controller.clone(), r.trajectory.clone());
        if !v.contains(&p) {
            v.push(p);
        }
    }
    v
}

impl Aggregates {
    /// The aggregates of complete rows in case order.
    pub fn of(plan: &Plan, rows: &[Row]) -> Aggregates {
        let mut groups = Vec::new();
        for (c, t) in pairs(rows) {
            let g: Vec<&Row> = rows.iter().filter(|r| r.controller == c && r.trajectory == t).collect();
            let completed = g.iter().filter(|r| r.text(plan, "end_reason").is_none_or(|e| e == "completed")).count();
            let failed = g.iter().filter(|r| !r.pass).count();
            let verdicts: Vec<&str> =
                g.iter().filter_map(|r| r.text(plan, "stable")).filter(|s| !s.is_empty()).collect();
            let unstable = verdicts.iter().filter(|s| **s == "false").count();
            let mut metrics = BTreeMap::new();
            for m in NUMERIC.iter().filter(|m| plan.metrics.iter().any(|x| x == *m)) {
                let v: Vec<f64> = g.iter().filter_map(|r| r.number(plan, m)).collect();
                if let Some(s) = Stats::of(&v) {
                    metrics.insert(m.to_string(), s);
                }
            }
            groups.push(Group {
                controller: c,
                trajectory: t,
                cases: g.len(),
                completed,
                failed,
                p_fail: failed as f64 / g.len() as f64,
                p_fail_95: wilson(failed, g.len()),
                unstable,
                unstable_share: (!verdicts.is_empty()).then(|| unstable as f64 / verdicts.len() as f64),
                metrics,
            });
        }
        let mut headline = Vec::new();
        let mut trajectories: Vec<&String> = Vec::new();
        for g in &groups {
            if !trajectories.contains(&&g.trajectory) {
                trajectories.push(&g.trajectory);
            }
        }
        for t in trajectories {
            let mut ranking: Vec<(String, f64)> = groups
                .iter()
                .filter(|g| &g.trajectory == t)
                .filter_map(|g| g.metrics.get("me_mm").map(|s| (g.controller.clone(), s.p95)))
                .collect();
            if ranking.is_empty() {
                continue;
            }
            ranking.sort_by(|a, b| a.1.total_cmp(&b.1));
            let margin = (ranking.len() > 1).then(|| ranking[1].1 / ranking[0].1);
            headline.push(Headline { trajectory: t.clone(), ranking, margin });
        }
        let mut order: Vec<&Row> = rows.iter().collect();
        let faulted = |r: &Row| r.text(plan, "end_reason").is_some_and(|e| e != "completed");
        order.sort_by(|a, b| {
            faulted(b)
                .cmp(&faulted(a))
                .then_with(|| {
                    let me = |r: &Row| r.number(plan, "me_mm").unwrap_or(f64::NEG_INFINITY);
                    me(b).total_cmp(&me(a))
                })
                .then(a.case.cmp(&b.case))
        });
        let worst = order
            .iter()
            .take(10)
            .map(|r| Worst {
                case: r.case,
                controller: r.controller.clone(),
                trajectory: r.trajectory.clone(),
                values: r.values.clone(),
                me_mm: r.number(plan, "me_mm"),
                end_reason: r.text(plan, "end_reason").map(str::to_string),
                reproduce: r.reproduce.clone(),
            })
            .collect();
        Aggregates {
            sweep: plan.name.clone(),
            base: plan.base_path.clone(),
            base_sets: plan.base_sets.clone(),
            cases: rows.len(),
            seed: plan.seed,
            axes: plan.axes.iter().map(|a| a.column.clone()).collect(),
            criteria: plan.criteria.clone(),
            groups,
            headline,
            worst,
        }
    }
}

fn f4(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e5) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

fn pct(v: f64) -> String {
    format!("{:.1} %", 100.0 * v)
}

/// The table of the groups on the terminal.
pub fn print_summary(plan: &Plan, a: &Aggregates) {
    println!();
    println!(
        "{:<10}{:<14}{:>7}{:>11}{:>22}{:>10}{:>11}{:>11}{:>11}",
        "", "", "cases", "P(fail)", "95 % (Wilson)", "unstable", "ME P50", "ME P95", "ME worst"
    );
    for g in &a.groups {
        let me = g.metrics.get("me_mm");
        let m = |f: fn(&Stats) -> f64| me.map_or("-".into(), |s| f4(f(s)));
        println!(
            "{:<10}{:<14}{:>7}{:>11}{:>22}{:>10}{:>11}{:>11}{:>11}",
            g.controller,
            g.trajectory,
            g.cases,
            pct(g.p_fail),
            format!("{} … {}", pct(g.p_fail_95[0]), pct(g.p_fail_95[1])),
            g.unstable_share.map_or("-".into(), pct),
            m(|s| s.p50),
            m(|s| s.p95),
            m(|s| s.worst),
        );
    }
    for h in &a.headline {
        if let (Some(m), Some(best)) = (h.margin, h.ranking.first()) {
            println!(
                "{}: {} keeps P95 ME lowest ({} mm), {:.2}× below {} ({} mm)",
                h.trajectory,
                best.0,
                f4(best.1),
                m,
                h.ranking[1].0,
                f4(h.ranking[1].1)
            );
        }
    }
    if !plan.criteria.is_empty() {
        println!("criteria: {} (and a completed run)", plan.criteria.join(", "));
    }
}

/// An ECDF as points (x, F(x)).
fn ecdf(values: &[f64]) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len() as f64;
    v.iter().enumerate().map(|(i, x)| (*x, (i + 1) as f64 / n)).collect()
}

const LABELS: [(&str, &str); 6] = [
    ("me_mm", "ME [mm]"),
    ("mu_mm", "μ [mm]"),
    ("sigma_mm", "σ [mm]"),
    ("max_abs_u_v", "max |u| [V]"),
    ("saturated_share", "share of ticks saturated"),
    ("spectral_radius", "spectral radius"),
];

fn label(m: &str) -> &str {
    LABELS.iter().find(|l| l.0 == m).map_or(m, |l| l.1)
}

/// report.html.
pub fn report(plan: &Plan, rows: &[Row], a: &Aggregates) -> anyhow::Result<String> {
    let mut b = String::new();
    let _ = writeln!(
        b,
        "<p>{} case(s) on the base <code>{}</code>{}; seed {}; criteria: {} (and a completed run).</p>",
        a.cases,
        esc(&a.base),
        if a.base_sets.is_empty() {
            String::new()
        } else {
            format!(" with <code>{}</code>", esc(&a.base_sets.join(" ")))
        },
        a.seed,
        if a.criteria.is_empty() { "none".into() } else { esc(&a.criteria.join(", ")) }
    );
    let _ = writeln!(b, "<p>Axes: {}.</p>", if a.axes.is_empty() { "none".into() } else { esc(&a.axes.join(", ")) });

    // the headline
    if !a.headline.is_empty() {
        b += "<h2>Which controller keeps P95 ME lowest</h2>\n<table><tr><th>trajectory</th><th>controllers by P95 ME [mm]</th><th>runner-up ÷ best</th></tr>\n";
        for h in &a.headline {
            let r: Vec<String> = h.ranking.iter().map(|(c, v)| format!("{} {}", esc(c), f4(*v))).collect();
            let _ = writeln!(
                b,
                "<tr><td>{}</td><td>{}</td><td>{}</td></tr>",
                esc(&h.trajectory),
                r.join(" &lt; "),
                h.margin.map_or("-".into(), |m| format!("{m:.2}×"))
            );
        }
        b += "</table>\n";
    }

    // the groups
    b += "<h2>Per controller</h2>\n<table><tr><th>controller</th><th>trajectory</th><th>cases</th><th>completed</th>\
          <th>P(fail)</th><th>95 % (Wilson)</th><th>unstable (gain check)</th></tr>\n";
    for g in &a.groups {
        let _ = writeln!(
            b,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{} … {}</td><td>{}</td></tr>",
            esc(&g.controller),
            esc(&g.trajectory),
            g.cases,
            g.completed,
            pct(g.p_fail),
            pct(g.p_fail_95[0]),
            pct(g.p_fail_95[1]),
            g.unstable_share.map_or("-".into(), pct)
        );
    }
    b += "</table>\n";
    for m in NUMERIC.iter().filter(|m| plan.metrics.iter().any(|x| x == *m)) {
        let _ = writeln!(
            b,
            "<h3>{}</h3>\n<table><tr><th>controller</th><th>trajectory</th><th>n</th><th>mean</th><th>P50</th><th>P95</th><th>P99</th><th>worst</th></tr>",
            esc(label(m))
        );
        for g in &a.groups {
            if let Some(s) = g.metrics.get(*m) {
                let _ = writeln!(
                    b,
                    "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                    esc(&g.controller),
                    esc(&g.trajectory),
                    s.n,
                    f4(s.mean),
                    f4(s.p50),
                    f4(s.p95),
                    f4(s.p99),
                    f4(s.worst)
                );
            }
        }
        b += "</table>\n";
    }

    // distributions
    let groups = pairs(rows);
    let many_trajectories = groups.iter().any(|g| g.1 != groups[0].1);
    let name = |c: &str, t: &str| if many_trajectories { format!("{c} {t}") } else { c.to_string() };
    b += "<h2>Distributions (ECDF)</h2>\n";
    for m in ["me_mm", "mu_mm", "sigma_mm", "max_abs_u_v"].iter().filter(|m| plan.metrics.iter().any(|x| x == *m)) {
        let series: Vec<Series> = groups
            .iter()
            .map(|(c, t)| {
                let v: Vec<f64> = rows
                    .iter()
                    .filter(|r| &r.controller == c && &r.trajectory == t)
                    .filter_map(|r| r.number(plan, m))
                    .collect();
                Series { name: name(c, t), points: ecdf(&v) }
            })
            .collect();
        b += &line_chart(&format!("ECDF of {}", label(m)), label(m), "share of cases ≤ x", &series)?;
    }

    // one axis: the metric along it (the worst over the draws at each value)
    if plan.axes.len() == 1 {
        let axis = &plan.axes[0];
        let _ = writeln!(b, "<h2>Along {}</h2>", esc(&axis.column));
        for m in ["me_mm", "mu_mm", "sigma_mm"].iter().filter(|m| plan.metrics.iter().any(|x| x == *m)) {
            let series: Vec<Series> = groups
                .iter()
                .map(|(c, t)| {
                    let mut by: BTreeMap<String, (f64, f64)> = BTreeMap::new();
                    for r in rows.iter().filter(|r| &r.controller == c && &r.trajectory == t) {
                        if let Some(v) = r.number(plan, m) {
                            let e = by.entry(r.values[0].clone()).or_insert((r.axis(0), f64::NEG_INFINITY));
                            e.1 = e.1.max(v);
                        }
                    }
                    let mut points: Vec<(f64, f64)> = by.into_values().collect();
                    points.sort_by(|a, b| a.0.total_cmp(&b.0));
                    Series { name: name(c, t), points }
                })
                .collect();
            let worst = if plan.samples > 1 { " (worst of the draws)" } else { "" };
            b += &line_chart(&format!("{} against {}{worst}", label(m), axis.column), &axis.column, label(m), &series)?;
        }
    }

    // a 2-D grid: heat maps with the stability boundary
    let grids: Vec<usize> = (0..plan.axes.len()).filter(|&i| plan.axes[i].grid).collect();
    if grids.len() == 2 && plan.axes.len() == 2 && plan.metrics.iter().any(|m| m == "me_mm") {
        b += "<h2>ME over the grid</h2>\n<p>Cells the gain check predicts unstable are crossed; the thick line is the \
              boundary between predicted stable and unstable cells. A cell's colour is its ME (the worst of its draws; \
              log scale); a faulted run is black.</p>\n";
        for (c, t) in &groups {
            let g: Vec<&Row> = rows.iter().filter(|r| &r.controller == c && &r.trajectory == t).collect();
            b += &heat_map(plan, &g, &format!("ME of {}", name(c, t)));
        }
    }

    // the worst cases
    b += "<h2>The ten worst cases</h2>\n<table><tr><th>case</th><th>controller</th><th>trajectory</th>";
    for axis in &plan.axes {
        let _ = write!(b, "<th>{}</th>", esc(&axis.column));
    }
    b += "<th>ME [mm]</th><th>end</th></tr>\n";
    for w in &a.worst {
        let _ = write!(b, "<tr><td>{}</td><td>{}</td><td>{}</td>", w.case, esc(&w.controller), esc(&w.trajectory));
        for v in &w.values {
            let _ = write!(b, "<td>{}</td>", esc(v));
        }
        let _ = writeln!(
            b,
            "<td>{}</td><td>{}</td></tr>",
            w.me_mm.map_or("-".into(), f4),
            esc(w.end_reason.as_deref().unwrap_or("-"))
        );
    }
    b += "</table>\n<p>Each reruns through the four processes with:</p>\n<pre>";
    for w in &a.worst {
        let _ = writeln!(b, "# case {}\n{}", w.case, esc(&w.reproduce));
    }
    b += "</pre>\n";
    Ok(page(&format!("Sweep {}", plan.name), &b))
}

/// A colour for t ∈ [0, 1]: blue (low) through yellow to red (high).
fn colour(t: f64) -> String {
    const STOPS: [(f64, [f64; 3]); 4] = [
        (0.0, [49.0, 54.0, 149.0]),
        (0.4, [116.0, 173.0, 209.0]),
        (0.7, [254.0, 224.0, 144.0]),
        (1.0, [215.0, 48.0, 39.0]),
    ];
    let t = t.clamp(0.0, 1.0);
    let i = STOPS.iter().rposition(|s| s.0 <= t).unwrap_or(0).min(STOPS.len() - 2);
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let f = (t - a.0) / (b.0 - a.0);
    let c: Vec<u8> = (0..3).map(|k| (a.1[k] + f * (b.1[k] - a.1[k])).round() as u8).collect();
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

/// The heat map of one group's rows over the two grid axes, as an SVG.
fn heat_map(plan: &Plan, rows: &[&Row], title: &str) -> String {
    let distinct = |i: usize| {
        let mut v: Vec<(f64, String)> = rows.iter().map(|r| (r.axis(i), r.values[i].clone())).collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        v.dedup_by(|a, b| a.1 == b.1);
        v
    };
    let (xs, ys) = (distinct(0), distinct(1));
    let (nx, ny) = (xs.len(), ys.len());
    // per cell: worst ME, any fault, any unstable verdict
    let mut me = vec![f64::NEG_INFINITY; nx * ny];
    let mut fault = vec![false; nx * ny];
    let mut unstable = vec![false; nx * ny];
    for r in rows {
        let (Some(i), Some(j)) =
            (xs.iter().position(|x| x.1 == r.values[0]), ys.iter().position(|y| y.1 == r.values[1]))
        else {
            continue;
        };
        let k = j * nx + i;
        if let Some(v) = r.number(plan, "me_mm") {
            me[k] = me[k].max(v);
        }
        fault[k] |= r.text(plan, "end_reason").is_some_and(|e| e != "completed");
        unstable[k] |= r.text(plan, "stable") == Some("false");
    }
    let finite: Vec<f64> = me.iter().copied().filter(|v| v.is_finite() && *v > 0.0).collect();
    let (lo, hi) = finite.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
    let (w, h, left, top) = (900.0, 420.0, 110.0, 40.0);
    let (pw, ph) = (w - left - 130.0, h - top - 60.0);
    let (cw, ch) = (pw / nx as f64, ph / ny as f64);
    let mut s = String::new();
    let _ = write!(
        s,
        "<figure><svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\
         <rect width=\"{w}\" height=\"{h}\" fill=\"white\"/><text x=\"{}\" y=\"22\" font-size=\"17\" text-anchor=\"middle\">{}</text>",
        w / 2.0,
        esc(title)
    );
    let xy = |i: usize, j: usize| (left + i as f64 * cw, top + (ny - 1 - j) as f64 * ch);
    for (j, yv) in ys.iter().enumerate() {
        for (i, xv) in xs.iter().enumerate() {
            let k = j * nx + i;
            let (x, y) = xy(i, j);
            let fill = if fault[k] {
                "#000000".to_string()
            } else if me[k].is_finite() && me[k] > 0.0 && hi > lo {
                colour((me[k].ln() - lo.ln()) / (hi.ln() - lo.ln()))
            } else if me[k].is_finite() {
                colour(0.0)
            } else {
                "#dddddd".to_string()
            };
            let _ = write!(
                s,
                "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{cw:.1}\" height=\"{ch:.1}\" fill=\"{fill}\" stroke=\"white\" stroke-width=\"0.5\"><title>{}={}, {}={}: ME {}</title></rect>",
                esc(&plan.axes[0].column),
                esc(&xv.1),
                esc(&plan.axes[1].column),
                esc(&yv.1),
                if me[k].is_finite() { f4(me[k]) } else { "-".into() }
            );
            if unstable[k] {
                let _ = write!(
                    s,
                    "<path d=\"M{:.1},{:.1}L{:.1},{:.1}M{:.1},{:.1}L{:.1},{:.1}\" stroke=\"#222\" stroke-width=\"1\"/>",
                    x + 0.25 * cw,
                    y + 0.25 * ch,
                    x + 0.75 * cw,
                    y + 0.75 * ch,
                    x + 0.75 * cw,
                    y + 0.25 * ch,
                    x + 0.25 * cw,
                    y + 0.75 * ch
                );
            }
        }
    }
    // the boundary: every edge between a predicted stable and a predicted unstable cell
    let mut path = String::new();
    for j in 0..ny {
        for i in 0..nx {
            let (x, y) = xy(i, j);
            if i + 1 < nx && unstable[j * nx + i] != unstable[j * nx + i + 1] {
                let _ = write!(path, "M{:.1},{y:.1}L{:.1},{:.1}", x + cw, x + cw, y + ch);
            }
            if j + 1 < ny && unstable[j * nx + i] != unstable[(j + 1) * nx + i] {
                let _ = write!(path, "M{x:.1},{y:.1}L{:.1},{y:.1}", x + cw);
            }
        }
    }
    if !path.is_empty() {
        let _ = write!(s, "<path d=\"{path}\" stroke=\"#000\" stroke-width=\"3\" fill=\"none\"/>");
    }
    // axis labels: at most 10 per axis
    let step_x = nx.div_ceil(10);
    for (i, x) in xs.iter().enumerate().step_by(step_x) {
        let _ = write!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            left + (i as f64 + 0.5) * cw,
            top + ph + 16.0,
            esc(&short(&x.1))
        );
    }
    let step_y = ny.div_ceil(10);
    for (j, y) in ys.iter().enumerate().step_by(step_y) {
        let (_, yy) = xy(0, j);
        let _ = write!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            left - 6.0,
            yy + ch / 2.0 + 4.0,
            esc(&short(&y.1))
        );
    }
    let _ = write!(
        s,
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\
         <text transform=\"translate(16,{:.1}) rotate(-90)\" text-anchor=\"middle\">{}</text>",
        left + pw / 2.0,
        top + ph + 40.0,
        esc(&plan.axes[0].column),
        top + ph / 2.0,
        esc(&plan.axes[1].column)
    );
    // the colour scale
    if lo.is_finite() {
        let lx = left + pw + 30.0;
        for k in 0..20 {
            let t = 1.0 - k as f64 / 19.0;
            let _ = write!(
                s,
                "<rect x=\"{lx:.1}\" y=\"{:.1}\" width=\"18\" height=\"{:.1}\" fill=\"{}\"/>",
                top + k as f64 * ph / 20.0,
                ph / 20.0 + 0.5,
                colour(t)
            );
        }
        let _ = write!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\">{} mm</text><text x=\"{:.1}\" y=\"{:.1}\">{} mm</text>",
            lx + 22.0,
            top + 10.0,
            f4(hi),
            lx + 22.0,
            top + ph,
            f4(lo)
        );
    }
    s += "</svg></figure>\n";
    s
}

/// An axis value for a label: at most four significant digits.
fn short(v: &str) -> String {
    match v.parse::<f64>() {
        Ok(x) if v.len() > 6 => f4(x),
        _ => v.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_and_quantiles() {
        // 0 of 10: [0, 0.2775]; 5 of 10: [0.2366, 0.7634]
        let w = wilson(0, 10);
        assert!(w[0] == 0.0 && (w[1] - 0.27753).abs() < 1e-4, "{w:?}");
        let w = wilson(5, 10);
        assert!((w[0] - 0.23659).abs() < 1e-4 && (w[1] - 0.76341).abs() < 1e-4, "{w:?}");
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(
            (quantile(&v, 0.5), quantile(&v, 0.95), quantile(&v, 0.99), quantile(&v, 1.0)),
            (50.0, 95.0, 99.0, 100.0)
        );
        assert_eq!(quantile(&[3.0], 0.95), 3.0);
        assert_eq!(colour(0.0), "#313695");
        assert_eq!(colour(1.0), "#d73027");
    }
}
