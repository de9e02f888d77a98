//! `sweep.csv`: one row per case, written as the case finishes (one `write` per row, so a
//! killed sweep leaves complete rows and at most one cut line), read back for `--resume`,
//! `gather` and the report.
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use anyhow::Context;

use super::case::Metrics;
use super::spec::{num, Case, Plan};

/// A row of sweep.csv.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Case number.
    pub case: usize,
    /// `controller.kind`.
    pub controller: String,
    /// Trajectory.
    pub trajectory: String,
    /// The case's seed.
    pub seed: u64,
    /// Axis values (column text).
    pub values: Vec<String>,
    /// Metric columns (text), in the plan's metric order.
    pub metrics: Vec<String>,
    /// Completed and every criterion met.
    pub pass: bool,
    /// The `hil run` command of the case.
    pub reproduce: String,
}

impl Row {
    /// The row of a case that ran.
    pub fn of(plan: &Plan, c: &Case, m: &Metrics) -> Row {
        let opt = |v: Option<f64>| v.map_or(String::new(), num);
        let metrics = plan
            .metrics
            .iter()
            .map(|name| match name.as_str() {
                "end_reason" => m.end_reason.to_string(),
                "ticks" => m.ticks.to_string(),
                "stable" => m.stable().map_or(String::new(), |s| s.to_string()),
                n => opt(m.value(n)),
            })
            .collect();
        let pass = m.end_reason == "completed" && plan.criteria().iter().all(|k| k.holds(m.value(&k.metric)));
        Row {
            case: c.case,
            controller: c.controller.clone(),
            trajectory: c.trajectory.clone(),
            seed: c.seed,
            values: c.values.clone(),
            metrics,
            pass,
            reproduce: plan.reproduce(c),
        }
    }

    /// A numeric metric, if recorded and present.
    pub fn number(&self, plan: &Plan, name: &str) -> Option<f64> {
        let i = plan.metrics.iter().position(|m| m == name)?;
        self.metrics[i].parse().ok()
    }

    /// A text metric (`end_reason`, `stable`), if recorded.
    pub fn text<'a>(&'a self, plan: &Plan, name: &str) -> Option<&'a str> {
        let i = plan.metrics.iter().position(|m| m == name)?;
        Some(&self.metrics[i])
    }

    /// An axis value.
    pub fn axis(&self, i: usize) -> f64 {
        self.values[i].parse().unwrap_or(f64::NAN)
    }

    fn fields(&self) -> Vec<String> {
        let mut f =
            vec![self.case.to_string(), self.controller.clone(), self.trajectory.clone(), self.seed.to_string()];
        f.extend(self.values.iter().cloned());
        f.extend(self.metrics.iter().cloned());
        f.push(self.pass.to_string());
        f.push(self.reproduce.clone());
        f
    }

    /// The row as one CSV line.
    pub fn line(&self) -> Vec<u8> {
        csv_line(&self.fields())
    }
}

fn csv_line(fields: &[String]) -> Vec<u8> {
    let mut w = csv::WriterBuilder::new().has_headers(false).from_writer(Vec::new());
    w.write_record(fields).expect("writes to memory");
    w.into_inner().expect("writes to memory")
}

/// The header line of a plan's sweep.csv.
pub fn header(plan: &Plan) -> Vec<u8> {
    let mut f: Vec<String> = ["case", "controller", "trajectory", "seed"].iter().map(|s| s.to_string()).collect();
    f.extend(plan.axes.iter().map(|a| a.column.clone()));
    f.extend(plan.metrics.iter().cloned());
    f.push("pass".into());
    f.push("reproduce".into());
    csv_line(&f)
}

/// The rows of a sweep.csv of `plan` (any order), each checked against its case: a file of
/// another sweep is refused. A cut last line (a kill while writing) is left out; with
/// `repair` the file is truncated to its complete rows.
pub fn read(path: &Path, plan: &Plan, repair: bool) -> anyhow::Result<Vec<Row>> {
    let mut bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let complete = bytes.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
    if complete < bytes.len() {
        bytes.truncate(complete);
        if repair {
            let f = std::fs::OpenOptions::new().write(true).open(path)?;
            f.set_len(complete as u64)?;
        }
    }
    let head = header(plan);
    if bytes.is_empty() && repair {
        std::fs::write(path, &head)?;
        return Ok(Vec::new());
    }
    if !bytes.starts_with(&head) {
        anyhow::bail!(crate::exit::Invalid(format!(
            "{}: its columns are not those of this sweep (another sweep file, or other axes)",
            path.display()
        )));
    }
    let n_axes = plan.axes.len();
    let n_metrics = plan.metrics.len();
    let mut rows = Vec::new();
    let mut r = csv::ReaderBuilder::new().has_headers(true).from_reader(&bytes[..]);
    for (line, rec) in r.records().enumerate() {
        let rec = rec.with_context(|| format!("{}: row {}", path.display(), line + 1))?;
        let bad =
            || crate::exit::invalid(format!("{}: row {} does not belong to this sweep", path.display(), line + 1));
        if rec.len() != 6 + n_axes + n_metrics {
            return Err(bad());
        }
        let case: usize = rec[0].parse().map_err(|_| bad())?;
        let row = Row {
            case,
            controller: rec[1].into(),
            trajectory: rec[2].into(),
            seed: rec[3].parse().map_err(|_| bad())?,
            values: (0..n_axes).map(|i| rec[4 + i].to_string()).collect(),
            metrics: (0..n_metrics).map(|i| rec[4 + n_axes + i].to_string()).collect(),
            pass: &rec[4 + n_axes + n_metrics] == "true",
            reproduce: rec[5 + n_axes + n_metrics].into(),
        };
        let c = plan.cases.get(case).ok_or_else(bad)?;
        if (c.controller.as_str(), c.trajectory.as_str(), c.seed, &c.values)
            != (row.controller.as_str(), row.trajectory.as_str(), row.seed, &row.values)
        {
            return Err(bad());
        }
        rows.push(row);
    }
    Ok(rows)
}

/// `rows` in case order, each case of `expected` exactly once (else the missing and repeated
/// cases are named).
pub fn in_case_order(rows: Vec<Row>, expected: impl Iterator<Item = usize>) -> anyhow::Result<Vec<Row>> {
    let mut by_case: BTreeMap<usize, Row> = BTreeMap::new();
    let mut repeated = Vec::new();
    for r in rows {
        let case = r.case;
        if by_case.insert(case, r).is_some() {
            repeated.push(case);
        }
    }
    let mut out = Vec::new();
    let mut missing = Vec::new();
    for c in expected {
        match by_case.remove(&c) {
            Some(r) => out.push(r),
            None => missing.push(c),
        }
    }
    let list = |v: &[usize]| {
        let s: Vec<String> = v.iter().take(10).map(|c| c.to_string()).collect();
        format!("{}{}", s.join(", "), if v.len() > 10 { ", …" } else { "" })
    };
    if !repeated.is_empty() || !missing.is_empty() || !by_case.is_empty() {
        let extra: Vec<usize> = by_case.keys().copied().collect();
        anyhow::bail!(
            "the rows do not hold every case exactly once: {} missing ({}), {} repeated ({}), {} not expected ({})",
            missing.len(),
            list(&missing),
            repeated.len(),
            list(&repeated),
            extra.len(),
            list(&extra)
        );
    }
    Ok(out)
}

/// The whole file: header and rows in case order.
pub fn write_sorted(path: &Path, plan: &Plan, rows: &[Row]) -> anyhow::Result<()> {
    let mut bytes = header(plan);
    for r in rows {
        bytes.extend(r.line());
    }
    hil_logger::write_atomically(path, &bytes).with_context(|| path.display().to_string())
}

/// Appends rows as cases finish: one `write` of a whole line each, flushed at once.
pub struct Stream {
    file: std::fs::File,
}

impl Stream {
    /// Opens `path` for appending (it holds at least the header: see [`read`]).
    pub fn open(path: &Path, plan: &Plan) -> anyhow::Result<Stream> {
        if !path.exists() {
            std::fs::write(path, header(plan)).with_context(|| path.display().to_string())?;
        }
        let file = std::fs::OpenOptions::new().append(true).open(path).with_context(|| path.display().to_string())?;
        Ok(Stream { file })
    }

    /// Appends one row.
    pub fn push(&mut self, row: &Row) -> std::io::Result<()> {
        self.file.write_all(&row.line())
    }
}
