//! The sweep file and the plan made of it: every case with its parameters, seed and the
//! `--set` list that builds its scenario from the base. Everything a case needs is in its
//! plan line, so a case runs the same on this machine, on a cluster node, or through the
//! processes (`hil run` with the same `--set` list).
use std::path::{Path, PathBuf};

use hil_controller::ControllerKind;
use hil_scenario::Scenario;
use serde::{Deserialize, Serialize};

use super::draw::{self, Dist, Rng};
use crate::compare::{PROFILES, REALISTIC};
use crate::exit::invalid;

/// The presets a sweep may name as its base (compiled in, so any folder works).
const PRESETS: [(&str, &str); 4] = [
    ("realistic", REALISTIC),
    ("nominal", include_str!("../../scenarios/nominal.toml")),
    ("paper-rig", include_str!("../../scenarios/paper-rig.toml")),
    ("point-to-point", include_str!("../../scenarios/point-to-point.toml")),
];

/// The metrics a case records, in column order.
pub const METRICS: [&str; 9] = [
    "me_mm",
    "mu_mm",
    "sigma_mm",
    "max_abs_u_v",
    "saturated_share",
    "end_reason",
    "ticks",
    "spectral_radius",
    "stable",
];

/// The metrics a criterion may compare (the numeric ones).
pub const NUMERIC: [&str; 6] = ["me_mm", "mu_mm", "sigma_mm", "max_abs_u_v", "saturated_share", "spectral_radius"];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    sweep: Section,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Section {
    base: Option<String>,
    #[serde(default)]
    set: Vec<String>,
    #[serde(default)]
    controllers: Vec<String>,
    #[serde(default)]
    trajectories: Vec<String>,
    duration_s: Option<f64>,
    samples: Option<usize>,
    #[serde(default)]
    seed: u64,
    sampling: Option<String>,
    #[serde(default)]
    criteria: Vec<String>,
    metrics: Option<Vec<String>>,
    seed_key: Option<String>,
    #[serde(default)]
    axis: Vec<AxisSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisSpec {
    key: String,
    values: Option<Vec<f64>>,
    range: Option<Vec<f64>>,
    points: Option<usize>,
    #[serde(default)]
    log: bool,
    uniform: Option<Vec<f64>>,
    normal: Option<NormalSpec>,
    choice: Option<Vec<f64>>,
    #[serde(default)]
    scale: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct NormalSpec {
    mean: f64,
    sd: f64,
    min: f64,
    max: f64,
}

/// A pass criterion, `metric op number`.
#[derive(Debug, Clone, PartialEq)]
pub struct Criterion {
    /// One of [`NUMERIC`].
    pub metric: String,
    /// `<`, `<=`, `>` or `>=`.
    pub op: String,
    /// The bound.
    pub bound: f64,
}

impl Criterion {
    /// Parses `me_mm < 0.2`.
    pub fn parse(s: &str) -> Result<Criterion, String> {
        let ops = ["<=", ">=", "<", ">"];
        let (i, op) = ops
            .iter()
            .filter_map(|op| s.find(op).map(|i| (i, *op)))
            .min_by_key(|(i, op)| (*i, usize::MAX - op.len()))
            .ok_or_else(|| format!("sweep.criteria: '{s}': expected METRIC OP NUMBER with OP one of <, <=, >, >="))?;
        let metric = s[..i].trim();
        let bound = s[i + op.len()..].trim();
        if !NUMERIC.contains(&metric) {
            return Err(format!("sweep.criteria: '{s}': metric '{metric}' is not one of {}", NUMERIC.join(", ")));
        }
        let bound: f64 = bound
            .parse()
            .ok()
            .filter(|b: &f64| b.is_finite())
            .ok_or_else(|| format!("sweep.criteria: '{s}': '{bound}' is not a finite number"))?;
        Ok(Criterion { metric: metric.into(), op: op.into(), bound })
    }

    /// Whether `value` meets the criterion (a missing value never does).
    pub fn holds(&self, value: Option<f64>) -> bool {
        value.is_some_and(|v| match self.op.as_str() {
            "<" => v < self.bound,
            "<=" => v <= self.bound,
            ">" => v > self.bound,
            _ => v >= self.bound,
        })
    }

    /// The text form.
    pub fn text(&self) -> String {
        format!("{} {} {}", self.metric, self.op, self.bound)
    }
}

/// One axis as the plan records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    /// The scenario key.
    pub key: String,
    /// Its column in sweep.csv: the key, or `KEY_scale` for a scale axis.
    pub column: String,
    /// A grid axis (else drawn at random).
    pub grid: bool,
    /// Values are factors on the base's value of the key.
    pub scale: bool,
    /// A log-spaced grid.
    pub log: bool,
}

/// One case: everything that defines its run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Case {
    /// Number, from 0 in plan order.
    pub case: usize,
    /// `controller.kind`.
    pub controller: String,
    /// A profile of `hil compare`, or `base`.
    pub trajectory: String,
    /// The case's own seed (the sensor noise, `seed_key`).
    pub seed: u64,
    /// The axis values in the axis order, as written in the row (exact decimal text).
    pub values: Vec<String>,
    /// The overrides on top of the plan's base overrides.
    pub sets: Vec<String>,
}

/// The plan of a sweep: how to build each case and how to judge it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The sweep file's name (without folder and extension).
    pub name: String,
    /// The base as `hil run --scenario` takes it (for the reproduce column).
    pub base_path: String,
    /// The base scenario's text.
    pub base_text: String,
    /// Overrides applied to the base (`sweep.set`, then the command line's `--set`).
    pub base_sets: Vec<String>,
    /// Axes in column order.
    pub axes: Vec<Axis>,
    /// Metric columns.
    pub metrics: Vec<String>,
    /// Pass criteria, as text (`me_mm < 0.2`; text, so that plan.json reads back exactly).
    pub criteria: Vec<String>,
    /// Random draws per grid point, controller and trajectory.
    pub samples: usize,
    /// The sweep's seed.
    pub seed: u64,
    /// The cases (not part of plan.json: cases.jsonl holds them, one a line).
    #[serde(skip)]
    pub cases: Vec<Case>,
}

/// A float as the row and the `--set` write it: the shortest text that parses back to the
/// same bits.
pub fn num(v: f64) -> String {
    format!("{v:?}")
}

/// Why a sweep file was refused: what the user has to change (exit 2).
fn bad(m: impl Into<String>) -> anyhow::Error {
    invalid(m)
}

/// The value at a dotted key of a TOML table.
fn lookup<'a>(t: &'a toml::Table, key: &str) -> Option<&'a toml::Value> {
    let mut parts = key.split('.');
    let mut v = t.get(parts.next()?)?;
    for p in parts {
        v = v.as_table()?.get(p)?;
    }
    Some(v)
}

enum Kind {
    Grid(Vec<f64>),
    Random(Dist),
}

impl Plan {
    /// The plan of the sweep file at `path`, with `sets` on the base; every case's scenario
    /// is built and validated, so a bad file is refused before any run, naming its key.
    pub fn load(path: &Path, sets: &[String], duration_s: Option<f64>) -> anyhow::Result<(Plan, Vec<Scenario>)> {
        let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read {}: {e}", path.display())))?;
        let name = path.file_stem().map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
        Self::from_text(&text, &name, path.parent().unwrap_or(Path::new("")), sets, duration_s)
    }

    /// [`Plan::load`] of the text of a sweep file, its base resolved against `dir`.
    pub fn from_text(
        text: &str,
        name: &str,
        dir: &Path,
        sets: &[String],
        duration_s: Option<f64>,
    ) -> anyhow::Result<(Plan, Vec<Scenario>)> {
        let file: File = toml::from_str(text).map_err(|e| bad(format!("sweep file {name}: {e}")))?;
        let mut s = file.sweep;
        s.duration_s = duration_s.or(s.duration_s);
        let base = s.base.clone().unwrap_or_else(|| "nominal".into());
        let (base_path, base_text) = match PRESETS.iter().find(|(n, _)| *n == base) {
            Some((n, t)) => (format!("scenarios/{n}.toml"), t.to_string()),
            None => {
                let p: PathBuf = dir.join(&base);
                let t = std::fs::read_to_string(&p).map_err(|e| {
                    bad(format!(
                        "sweep.base: '{base}' is neither a preset ({}) nor a readable file ({}: {e})",
                        PRESETS.map(|p| p.0).join(", "),
                        p.display()
                    ))
                })?;
                (p.display().to_string(), t)
            }
        };
        let mut base_sets = s.set.clone();
        base_sets.extend(sets.iter().cloned());
        let base_scenario = Scenario::load_text(Some((&base_text, "sweep.base")), &base_sets)
            .map_err(|e| bad(format!("sweep.base '{base}' with sweep.set/--set: {e}")))?;
        let base_table: toml::Table = toml::from_str(&base_scenario.to_toml()).expect("a scenario's TOML parses");

        let controllers = if s.controllers.is_empty() {
            vec![base_scenario.controller.kind.key().to_string()]
        } else {
            for c in &s.controllers {
                if ControllerKind::from_key(c).is_none() {
                    return Err(bad(format!(
                        "sweep.controllers: '{c}' is not a registered law (one of {})",
                        ControllerKind::keys()
                    )));
                }
            }
            s.controllers.clone()
        };
        let trajectories = if s.trajectories.is_empty() { vec!["base".to_string()] } else { s.trajectories.clone() };
        for t in &trajectories {
            if t != "base" && !PROFILES.iter().any(|p| p.key == *t) {
                let keys: Vec<&str> = PROFILES.iter().map(|p| p.key).collect();
                return Err(bad(format!(
                    "sweep.trajectories: '{t}' is not one of {} or base (the base scenario's own)",
                    keys.join(", ")
                )));
            }
        }
        if let Some(d) = s.duration_s {
            if !(d.is_finite() && d > 0.0) {
                return Err(bad(format!("sweep.duration_s/--duration: {d} must be a positive number of seconds")));
            }
        }
        let latin = match s.sampling.as_deref() {
            None | Some("random") => false,
            Some("latin_hypercube") => true,
            Some(o) => return Err(bad(format!("sweep.sampling: '{o}' is not one of random, latin_hypercube"))),
        };
        let criteria = s
            .criteria
            .iter()
            .map(|c| Criterion::parse(c).map(|c| c.text()).map_err(bad))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let metrics = match &s.metrics {
            None => METRICS.iter().map(|m| m.to_string()).collect(),
            Some(m) => {
                for x in m {
                    if !METRICS.contains(&x.as_str()) {
                        return Err(bad(format!("sweep.metrics: '{x}' is not one of {}", METRICS.join(", "))));
                    }
                }
                METRICS.iter().filter(|x| m.iter().any(|y| y == *x)).map(|x| x.to_string()).collect()
            }
        };

        // the axes
        let mut axes = Vec::new();
        let mut kinds = Vec::new();
        let mut integer = Vec::new();
        let mut base_value = Vec::new();
        for (i, a) in s.axis.iter().enumerate() {
            let at = |m: String| bad(format!("sweep.axis[{i}] (key '{}'): {m}", a.key));
            if axes.iter().any(|x: &Axis| x.key == a.key) {
                return Err(at("the key has a second axis".into()));
            }
            let given =
                [a.values.is_some(), a.range.is_some(), a.uniform.is_some(), a.normal.is_some(), a.choice.is_some()];
            if given.iter().filter(|g| **g).count() != 1 {
                return Err(at("give exactly one of values, range (with points), uniform, normal, choice".into()));
            }
            if a.points.is_some() && a.range.is_none() {
                return Err(at("points belongs to a range".into()));
            }
            if a.log && a.range.is_none() {
                return Err(at("log belongs to a range".into()));
            }
            let kind = if let Some(v) = &a.values {
                if v.is_empty() || v.iter().any(|x| !x.is_finite()) {
                    return Err(at("values must be a non-empty list of finite numbers".into()));
                }
                Kind::Grid(v.clone())
            } else if let Some(r) = &a.range {
                let [lo, hi] = r[..] else { return Err(at("range is [lo, hi]".into())) };
                if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                    return Err(at(format!("range [{lo}, {hi}] is empty: it needs lo < hi")));
                }
                let n = a.points.ok_or_else(|| at("a range needs points (at least 2)".into()))?;
                if n < 2 {
                    return Err(at(format!("points = {n}: a range needs at least 2")));
                }
                if a.log && lo <= 0.0 {
                    return Err(at(format!("a log range needs lo > 0, got {lo}")));
                }
                Kind::Grid(draw::grid(lo, hi, n, a.log))
            } else {
                let d = if let Some(u) = &a.uniform {
                    let [lo, hi] = u[..] else { return Err(at("uniform is [lo, hi]".into())) };
                    Dist::Uniform { lo, hi }
                } else if let Some(n) = &a.normal {
                    Dist::Normal { mean: n.mean, sd: n.sd, min: n.min, max: n.max }
                } else {
                    Dist::Choice(a.choice.clone().unwrap_or_default())
                };
                d.check().map_err(|e| at(e.to_string()))?;
                Kind::Random(d)
            };
            let current = lookup(&base_table, &a.key);
            let is_int = matches!(current, Some(toml::Value::Integer(_)));
            let base_v = match current {
                Some(toml::Value::Integer(v)) => Some(*v as f64),
                Some(toml::Value::Float(v)) => Some(*v),
                Some(_) => return Err(at("not a numeric scenario key".into())),
                None => None,
            };
            if a.scale && base_v.is_none() {
                return Err(at("a scale axis needs a numeric value of the key in the base scenario".into()));
            }
            axes.push(Axis {
                key: a.key.clone(),
                column: if a.scale { format!("{}_scale", a.key) } else { a.key.clone() },
                grid: matches!(kind, Kind::Grid(_)),
                scale: a.scale,
                log: a.log,
            });
            kinds.push(kind);
            integer.push(is_int);
            base_value.push(base_v.unwrap_or(0.0));
        }
        let random: Vec<usize> = (0..axes.len()).filter(|&i| !axes[i].grid).collect();
        let samples = match s.samples {
            Some(0) => return Err(bad("sweep.samples: 0: at least one draw is needed")),
            Some(n) => n,
            None if !random.is_empty() => {
                return Err(bad(format!(
                    "sweep.samples: the random axis '{}' needs the number of draws",
                    axes[random[0]].key
                )))
            }
            None => 1,
        };
        let seed_key = s.seed_key.clone().unwrap_or_else(|| "sensor.seed".into());
        let seeded = !seed_key.is_empty() && !axes.iter().any(|a| a.key == seed_key);

        // the grid points (first axis slowest), then the draws of every random axis
        let mut grid_points: Vec<Vec<f64>> = vec![Vec::new()];
        for k in &kinds {
            if let Kind::Grid(vals) = k {
                grid_points = grid_points
                    .iter()
                    .flat_map(|p| {
                        vals.iter().map(move |v| {
                            let mut q = p.clone();
                            q.push(*v);
                            q
                        })
                    })
                    .collect();
            }
        }
        let units = draw::unit_points(samples, random.len(), latin, &mut Rng::new(s.seed));
        let value_of = |i: usize, raw: f64| -> (String, String) {
            let axis = &axes[i];
            let (column, v) = if axis.scale { (num(raw), raw * base_value[i]) } else { (String::new(), raw) };
            let v_text = if integer[i] { format!("{}", v.round() as i64) } else { num(v) };
            let column = if axis.scale { column } else { v_text.clone() };
            (column, format!("{}={v_text}", axis.key))
        };
        // the bounds of every random axis, drawn or not, on the first cell
        for (i, k) in kinds.iter().enumerate() {
            if let Kind::Random(d) = k {
                for e in d.extremes() {
                    let mut sets = base_sets.clone();
                    sets.extend(cell_sets(&controllers[0], &trajectories[0], s.duration_s));
                    sets.push(value_of(i, e).1);
                    Scenario::load_text(Some((&base_text, "sweep.base")), &sets).map_err(|err| {
                        bad(format!("sweep.axis[{i}] (key '{}'): a draw may be {}: {err}", axes[i].key, num(e)))
                    })?;
                }
            }
        }
        let mut cases = Vec::new();
        for c in &controllers {
            for t in &trajectories {
                for (g, gp) in grid_points.iter().enumerate() {
                    for (j, u) in units.iter().enumerate() {
                        let point = (g * samples + j) as u64;
                        // the same seed for the same point of every controller and trajectory:
                        // their rows compare on the same noise and plant
                        let seed = draw::mix(s.seed ^ draw::mix(point + 1)) >> 1;
                        let mut sets = cell_sets(c, t, s.duration_s);
                        let mut values = Vec::new();
                        let (mut gi, mut ri) = (0, 0);
                        for (i, k) in kinds.iter().enumerate() {
                            let raw = match k {
                                Kind::Grid(_) => {
                                    gi += 1;
                                    gp[gi - 1]
                                }
                                Kind::Random(d) => {
                                    ri += 1;
                                    d.at(u[ri - 1])
                                }
                            };
                            let (column, set) = value_of(i, raw);
                            values.push(column);
                            sets.push(set);
                        }
                        if seeded {
                            sets.push(format!("{seed_key}={seed}"));
                        }
                        cases.push(Case {
                            case: cases.len(),
                            controller: c.clone(),
                            trajectory: t.clone(),
                            seed,
                            values,
                            sets,
                        });
                    }
                }
            }
        }
        // a base override that every case overrides again would be silently lost
        for b in &base_sets {
            let key = b.split_once('=').map_or(b.as_str(), |(k, _)| k).trim();
            if cases.iter().any(|c| c.sets.iter().any(|s| s.split_once('=').is_some_and(|(k, _)| k == key))) {
                let hint = match key {
                    "run.duration_s" => " (set the run length with sweep.duration_s or --duration)",
                    "controller.kind" => " (name the controllers in sweep.controllers)",
                    _ => " (the sweep sets it per case)",
                };
                return Err(bad(format!("sweep.set/--set '{b}': every case sets {key} itself{hint}")));
            }
        }
        let plan = Plan {
            name: name.into(),
            base_path,
            base_text,
            base_sets,
            axes,
            metrics,
            criteria,
            samples,
            seed: s.seed,
            cases,
        };
        let scenarios = plan.scenarios()?;
        Ok((plan, scenarios))
    }

    /// Every case's scenario, validated; the first refused names its case and key.
    pub fn scenarios(&self) -> anyhow::Result<Vec<Scenario>> {
        let all = crate::jobs::run_jobs(crate::sweep::default_jobs(), &self.cases, None, |c| self.scenario(c));
        all.into_iter().map(|s| s.expect("no stop flag")).collect()
    }

    /// The pass criteria.
    pub fn criteria(&self) -> Vec<Criterion> {
        self.criteria.iter().map(|c| Criterion::parse(c).expect("criteria of a plan parse")).collect()
    }

    /// The scenario of one case.
    pub fn scenario(&self, c: &Case) -> anyhow::Result<Scenario> {
        let mut sets = self.base_sets.clone();
        sets.extend(c.sets.iter().cloned());
        Scenario::load_text(Some((&self.base_text, "sweep.base")), &sets).map_err(|e| {
            let params: Vec<String> =
                self.axes.iter().zip(&c.values).map(|(a, v)| format!("{}={v}", a.column)).collect();
            bad(format!("case {} ({}, {}, {}): {e}", c.case, c.controller, c.trajectory, params.join(" ")))
        })
    }

    /// The command that reruns a case through the four processes.
    pub fn reproduce(&self, c: &Case) -> String {
        let mut words = vec!["hil".to_string(), "run".into(), "--scenario".into(), shell(&self.base_path)];
        for s in self.base_sets.iter().chain(&c.sets) {
            words.push("--set".into());
            words.push(shell(s));
        }
        words.join(" ")
    }
}

/// The overrides of a controller on a trajectory: what `hil compare` makes of its cell.
fn cell_sets(controller: &str, trajectory: &str, duration_s: Option<f64>) -> Vec<String> {
    let mut sets = vec!["run.mode=lockstep".to_string(), format!("controller.kind={controller}")];
    match PROFILES.iter().find(|p| p.key == trajectory) {
        Some(p) => {
            let d = duration_s.unwrap_or(p.duration_s);
            sets.push(format!("run.duration_s={}", num(d)));
            sets.push("trajectory.kind=arctan_sine".into());
            sets.push(format!("trajectory.amplitude_m={}", num(p.amplitude_m)));
            sets.push(format!("trajectory.frequency_hz={}", num(p.frequency_hz)));
            // the profile's window, or the whole of a shorter run
            sets.push(format!("logger.window_s={}", num((p.window_periods / p.frequency_hz).min(d))));
        }
        None => {
            if let Some(d) = duration_s {
                sets.push(format!("run.duration_s={}", num(d)));
            }
        }
    }
    sets
}

/// A word for a POSIX shell: as is when safe, else single-quoted.
pub fn shell(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "._=/+-:,@%".contains(c)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(text: &str) -> anyhow::Result<Plan> {
        Plan::from_text(text, "t", Path::new(""), &[], Some(0.01)).map(|p| p.0)
    }

    fn refused(text: &str) -> String {
        let e = plan(text).expect_err("refused");
        assert!(e.downcast_ref::<crate::exit::Invalid>().is_some(), "exit 2: {e:#}");
        format!("{e:#}")
    }

    const MC: &str = r#"
[sweep]
base = "realistic"
controllers = ["circ", "pi"]
trajectories = ["20mm-0.5Hz"]
samples = 40
seed = 7
criteria = ["me_mm < 0.2"]

[[sweep.axis]]
key = "uncertainty.flow_gain_deviation"
uniform = [-0.2, 0.2]

[[sweep.axis]]
key = "uncertainty.bulk_modulus_deviation"
normal = { mean = 0.0, sd = 0.1, min = -0.3, max = 0.3 }
"#;

    #[test]
    fn the_issue_s_file_works_as_written() {
        let p = plan(MC).unwrap();
        assert_eq!(p.cases.len(), 80);
        assert_eq!(p.criteria, vec!["me_mm < 0.2"]);
        let v = |c: &Case, i: usize| c.values[i].parse::<f64>().unwrap();
        assert!(p.cases.iter().all(|c| (-0.2..=0.2).contains(&v(c, 0)) && (-0.3..=0.3).contains(&v(c, 1))));
        // the same draws and seeds for both controllers, distinct ones within a controller
        for j in 0..40 {
            let (a, b) = (&p.cases[j], &p.cases[40 + j]);
            assert_eq!((a.controller.as_str(), b.controller.as_str()), ("circ", "pi"));
            assert_eq!((&a.values, a.seed), (&b.values, b.seed));
            assert!(a.sets.contains(&format!("sensor.seed={}", a.seed)));
        }
        let mut seeds: Vec<u64> = p.cases[..40].iter().map(|c| c.seed).collect();
        seeds.sort();
        seeds.dedup();
        assert_eq!(seeds.len(), 40);
        // deterministic by the seed
        assert_eq!(plan(MC).unwrap(), p);
        assert_ne!(plan(&MC.replace("seed = 7", "seed = 8")).unwrap().cases[0].values, p.cases[0].values);
        // the reproduce command carries every override
        let r = p.reproduce(&p.cases[41]);
        assert!(r.starts_with(
            "hil run --scenario scenarios/realistic.toml --set run.mode=lockstep --set controller.kind=pi"
        ));
        assert!(r.contains(&format!("--set uncertainty.flow_gain_deviation={}", p.cases[41].values[0])), "{r}");
    }

    #[test]
    fn a_latin_hypercube_spreads_every_axis_over_its_strata() {
        let p = plan(&MC.replace("seed = 7", "seed = 7\nsampling = \"latin_hypercube\"")).unwrap();
        let mut strata: Vec<usize> =
            p.cases[..40].iter().map(|c| ((c.values[0].parse::<f64>().unwrap() + 0.2) / 0.4 * 40.0) as usize).collect();
        strata.sort();
        assert_eq!(strata, (0..40).collect::<Vec<_>>());
    }

    #[test]
    fn grids_are_cartesian_with_integer_and_scale_keys() {
        let p = plan(
            r#"
[sweep]
base = "nominal"
[[sweep.axis]]
key = "timing.io_delay_us"
values = [50.4, 100, 150]
[[sweep.axis]]
key = "controller.circ.k3"
scale = true
range = [0.5, 2.0]
points = 3
log = true
"#,
        )
        .unwrap();
        assert_eq!(p.cases.len(), 9);
        assert_eq!(p.axes[1].column, "controller.circ.k3_scale");
        assert_eq!(p.cases[0].values, vec!["50", "0.5"]);
        assert!(p.cases[0].sets.contains(&"timing.io_delay_us=50".to_string()));
        assert!(p.cases[0].sets.contains(&"controller.circ.k3=50.0".to_string()), "{:?}", p.cases[0].sets);
        assert_eq!(p.cases[5].values, vec!["100", "2.0"]);
        assert_eq!(p.cases.iter().map(|c| c.controller.as_str()).collect::<Vec<_>>(), vec!["circ"; 9]);
    }

    #[test]
    fn bad_files_are_refused_naming_the_key() {
        let axis = |a: &str| format!("[sweep]\nbase = \"nominal\"\nsamples = 2\n[[sweep.axis]]\n{a}\n");
        let e = refused(&axis("key = \"uncertainty.bogus\"\nuniform = [0, 1]"));
        assert!(e.contains("uncertainty.bogus"), "{e}");
        let e = refused(&axis("key = \"uncertainty.flow_gain_deviation\"\nrange = [0.2, 0.2]\npoints = 3"));
        assert!(e.contains("uncertainty.flow_gain_deviation") && e.contains("empty"), "{e}");
        let e = refused(&axis("key = \"uncertainty.flow_gain_deviation\"\nvalues = []"));
        assert!(e.contains("uncertainty.flow_gain_deviation") && e.contains("non-empty"), "{e}");
        let e = refused(&axis(
            "key = \"uncertainty.flow_gain_deviation\"\nnormal = { mean = 0.0, sd = 0.01, min = 0.5, max = 0.6 }",
        ));
        assert!(e.contains("uncertainty.flow_gain_deviation") && e.contains("no draw is possible"), "{e}");
        // a draw the scenario refuses: its range is named
        let e = refused(&axis("key = \"uncertainty.flow_gain_deviation\"\nuniform = [-0.2, 7.0]"));
        assert!(e.contains("uncertainty.flow_gain_deviation"), "{e}");
        // a bound no draw of two happens to reach is refused all the same
        let e = refused(&axis("key = \"uncertainty.flow_gain_deviation\"\nuniform = [-0.2, 1.000001]"));
        assert!(e.contains("a draw may be 1.000001"), "{e}");
        let e = refused(&axis("key = \"plant.io\"\nvalues = [1]"));
        assert!(e.contains("plant.io") && e.contains("not a numeric"), "{e}");
        let e = refused("[sweep]\nbase = \"nominal\"\nsampels = 3\n");
        assert!(e.contains("sampels"), "{e}");
        let e = refused("[sweep]\n[[sweep.axis]]\nkey = \"uncertainty.flow_gain_deviation\"\nuniform = [0, 0.1]\n");
        assert!(e.contains("sweep.samples"), "{e}");
        let e = refused("[sweep]\ncontrollers = [\"circ\", \"pid9\"]\n");
        assert!(e.contains("sweep.controllers") && e.contains("pid9"), "{e}");
        let e = refused("[sweep]\ntrajectories = [\"3Hz\"]\n");
        assert!(e.contains("sweep.trajectories") && e.contains("3Hz"), "{e}");
        let e = refused("[sweep]\ncriteria = [\"speed < 2\"]\n");
        assert!(e.contains("sweep.criteria") && e.contains("speed"), "{e}");
        let e = refused("[sweep]\nbase = \"nowhere.toml\"\n");
        assert!(e.contains("sweep.base") && e.contains("nowhere.toml"), "{e}");
        let e = refused("[sweep]\nset = [\"controller.kind=pi\"]\ncontrollers = [\"circ\"]\n");
        assert!(e.contains("controller.kind") && e.contains("sweep.controllers"), "{e}");
    }

    #[test]
    fn criteria_parse_and_hold() {
        let c = Criterion::parse("me_mm<=0.2").unwrap();
        assert_eq!((c.metric.as_str(), c.op.as_str(), c.bound), ("me_mm", "<=", 0.2));
        assert!(c.holds(Some(0.2)) && !c.holds(Some(0.21)) && !c.holds(None));
        assert!(Criterion::parse("spectral_radius < 1").unwrap().holds(Some(0.99)));
        assert!(Criterion::parse("me_mm < x").is_err() && Criterion::parse("me_mm").is_err());
        assert_eq!(shell("a=b"), "a=b");
        assert_eq!(shell("a b'c"), "'a b'\\''c'");
    }
}
