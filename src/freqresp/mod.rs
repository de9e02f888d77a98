//! `hil freqresp`: the closed loop's and the plant's frequency response, measured through
//! the four processes with stepped sines (or a chirp) and estimated by correlation over
//! whole periods, beside the linearised sampled loop's prediction ([`analyse::model`]).
//!
//! Decisions, also in docs/src/freqresp.md:
//! * the points of one controller run in one process set, a sinestream, split into
//!   `--jobs`-balanced parts: at 100 Hz a point measures for 0.25 s, less than starting the
//!   four processes;
//! * every run limits the controller's output to `--max-valve-fraction` of the valve's
//!   range (`controller.valve_limit_v`), so no command goes beyond it whatever a model
//!   predicted; a point's first amplitude is cut by the model so its command, speed and
//!   excursion stay inside that fraction and `--envelope-fraction` of the safety envelope,
//!   and a point that still reaches them is rerun at half the amplitude, up to
//!   [`MAX_ATTEMPTS`] times, then reported unmeasured;
//! * E is z_1 = x_meas − x_d (the paper's sign), so E/X_d = T − 1.
pub mod analyse;
pub mod estimate;
mod output;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use analyse::{chirp_point, model, peaks, sinestream_point, Estimate, Peaks, Signals};
use hil_controller::ControllerKind;
use hil_scenario::{Scenario, ScenarioArgs};
use hil_trajectory::{ChirpParams, SinestreamParams, TrajectoryParams};

use crate::exit::{invalid, ExitStatus};
use crate::jobs::run_jobs;

/// Amplitudes tried per point: the planned one and three halvings.
pub const MAX_ATTEMPTS: u32 = 4;

/// The excitation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Excitation {
    /// Stepped sines: per frequency a ramp in, settling, whole periods measured, a ramp out.
    Sinestream,
    /// One logarithmic chirp over the band, estimated by the transform ratio.
    Chirp,
}

/// `hil freqresp`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Lowest frequency in Hz.
    #[arg(long, default_value_t = 0.5)]
    pub from: f64,
    /// Highest frequency in Hz (at most a fifth of the sample rate).
    #[arg(long, default_value_t = 100.0)]
    pub to: f64,
    /// Number of frequencies, logarithmically spaced.
    #[arg(long, default_value_t = 24)]
    pub points: usize,
    /// Amplitude of x_d in mm (cut per point where the valve or the envelope needs it).
    #[arg(long = "amplitude-mm", default_value_t = 1.0)]
    pub amplitude_mm: f64,
    /// Controllers by `controller.kind` (default: the scenario's), e.g. `rfc,pi,flc,vfpi,circ`.
    #[arg(long, value_delimiter = ',', value_name = "KIND,…")]
    pub controllers: Option<Vec<String>>,
    /// Stepped sines or one chirp.
    #[arg(long, value_enum, default_value = "sinestream")]
    pub excitation: Excitation,
    /// Length of the chirp's sweep in s.
    #[arg(long = "chirp-s", default_value_t = 30.0)]
    pub chirp_s: f64,
    /// The largest command allowed, as a fraction of `plant.valve_limit_v`.
    #[arg(long = "max-valve-fraction", default_value_t = 0.5)]
    pub max_valve_fraction: f64,
    /// The share of the safety envelope (speed, stroke about the offset) a point may use.
    #[arg(long = "envelope-fraction", default_value_t = 0.8)]
    pub envelope_fraction: f64,
    /// Runs at a time (default: the number of CPUs).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Output folder (default: runs/freqresp-<id>).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run even if a gain check predicts an unstable loop.
    #[arg(long)]
    pub force: bool,
}

/// One frequency of one controller.
#[derive(Debug, Clone)]
pub struct Point {
    /// Index into the controllers.
    pub controller: usize,
    /// The frequency asked for.
    pub frequency_hz: f64,
    /// The amplitude of the latest attempt.
    pub amplitude_m: f64,
    /// Why the first amplitude is below `--amplitude-mm` (the model's prediction), if it is.
    pub cut: Option<&'static str>,
    /// Attempts made.
    pub attempts: u32,
    /// The estimates, once measured.
    pub measured: Option<Measured>,
    /// Why it could not be measured.
    pub unmeasured: Option<String>,
}

/// A measured point.
#[derive(Debug, Clone)]
pub struct Measured {
    /// The frequency played (whole periods in whole samples).
    pub frequency_hz: f64,
    /// Every quantity.
    pub estimates: Vec<Estimate>,
    /// What the segment asked of the rig.
    pub peaks: Peaks,
    /// The run folder, relative to the output folder.
    pub run: String,
}

/// The limits a point must stay inside.
#[derive(Debug, Clone, Copy)]
struct Limits {
    u_v: f64,
    velocity_m_per_s: f64,
    excursion_m: f64,
}

impl Limits {
    fn of(s: &Scenario, a: &Args) -> Self {
        let b = s.motion_bounds();
        // every sweep oscillates about mid-stroke (offset 0)
        let stroke = s.safety.position_max_m.min(-s.safety.position_min_m);
        Limits {
            u_v: a.max_valve_fraction * s.plant.valve_limit_v,
            velocity_m_per_s: a.envelope_fraction * s.safety.max_velocity_m_per_s.min(b.valve_velocity_limit_m_per_s),
            excursion_m: a.envelope_fraction * stroke,
        }
    }

    /// Which limit the peaks reach (the command within 2 % of its limit: saturated).
    fn reached(&self, p: &Peaks) -> Option<&'static str> {
        if p.u_v >= 0.98 * self.u_v {
            Some("valve command")
        } else if p.velocity_m_per_s >= self.velocity_m_per_s {
            Some("speed")
        } else if p.excursion_m >= self.excursion_m {
            Some("stroke")
        } else {
            None
        }
    }
}

/// The first amplitude of a point: the asked one, cut (with 20 % margin) so the model's
/// command, the speed and the excursion stay inside `lim`.
fn planned_amplitude(s: &Scenario, lim: &Limits, f: f64, asked: f64) -> (f64, Option<&'static str>) {
    let w = 2.0 * std::f64::consts::PI * f;
    let (u, t) = match model(s, f) {
        Ok(m) => (m.effort.norm(), m.closed_loop.norm().max(1.0)),
        Err(_) => (0.0, 1.0),
    };
    let margin = 0.8;
    let mut a = asked;
    let mut why = None;
    let mut cut = |bound: f64, reason: &'static str| {
        if bound < a {
            a = bound;
            why = Some(reason);
        }
    };
    if u > 0.0 {
        cut(margin * lim.u_v / u, "valve command");
    }
    cut(margin * lim.velocity_m_per_s / (w * t), "speed");
    cut(margin * lim.excursion_m / t, "stroke");
    (a, why)
}

/// One run: a part of one controller's points.
struct Run {
    scenario: Scenario,
    dir: PathBuf,
    rel: String,
    /// (point index, segment index in the run's plan)
    points: Vec<usize>,
}

/// What a run gave back.
struct RunData {
    ok: bool,
    signals: Signals,
    failure: Option<String>,
}

/// `hil freqresp`: 0 the sweep finished (unmeasurable points are reported), 2 refused before
/// any run, 3 a run failed for another reason than the limits, 1 results not written.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    check_args(a)?;
    let base = base_scenario(a)?;
    let kinds = match &a.controllers {
        Some(list) => crate::compare::controllers(Some(list))?,
        None => vec![base.controller.kind],
    };
    let scenarios: Vec<Scenario> = kinds.iter().map(|&k| controller_scenario(&base, k, a)).collect();
    for s in &scenarios {
        crate::gains::preflight(s, a.force).map_err(|e| invalid(format!("{}: {e}", s.controller.kind.label())))?;
    }
    let lim = Limits::of(&base, a);
    let freqs = log_spaced(a.from, a.to, a.points);
    let mut points = Vec::new();
    for (ci, s) in scenarios.iter().enumerate() {
        for &f in &freqs {
            let (amplitude_m, cut) = planned_amplitude(s, &lim, f, a.amplitude_mm * 1e-3);
            points.push(Point {
                controller: ci,
                frequency_hz: f,
                amplitude_m,
                cut,
                attempts: 0,
                measured: None,
                unmeasured: None,
            });
        }
    }
    if a.excitation == Excitation::Chirp {
        // one amplitude for the whole band: the smallest planned
        for ci in 0..scenarios.len() {
            let min = points.iter().filter(|p| p.controller == ci).map(|p| p.amplitude_m).fold(f64::INFINITY, f64::min);
            for p in points.iter_mut().filter(|p| p.controller == ci) {
                p.amplitude_m = min;
            }
        }
    }
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("freqresp-{}", crate::launch::fresh_domain())));
    crate::launch::refuse_a_record_in(&out, &["freqresp.json", "freqresp.csv"], "a frequency response")?;
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = a.jobs.unwrap_or(cpus).clamp(1, 16);
    eprintln!(
        "hil: frequency response of {} from {} to {} Hz ({} points, {:?}, {} mode, {jobs} runs at a time) into {}",
        kinds.iter().map(|k| k.key()).collect::<Vec<_>>().join(","),
        a.from,
        a.to,
        a.points,
        a.excitation,
        base.run.mode.as_str(),
        out.display()
    );
    let mut run_failures = 0usize;
    for pass in 0..MAX_ATTEMPTS {
        let pending: Vec<usize> =
            (0..points.len()).filter(|&i| points[i].measured.is_none() && points[i].unmeasured.is_none()).collect();
        if pending.is_empty() {
            break;
        }
        let parts = if pass == 0 { (jobs / scenarios.len()).max(1) } else { 1 };
        let runs = plan_runs(&scenarios, &points, &pending, parts, pass, &out, a)?;
        let need = runs.iter().map(|r| crate::launch::record_bytes(&r.scenario)).fold(0u64, u64::saturating_add);
        crate::launch::check_room(&out, need, a.force)?;
        let data = run_all(&runs, jobs, pass);
        let stopped = hil_runtime::shutdown_flag().load(std::sync::atomic::Ordering::SeqCst);
        for (r, d) in runs.iter().zip(&data) {
            let Some(d) = d else { continue };
            if !d.ok {
                run_failures += 1;
            }
            evaluate(r, d, &mut points, &lim);
        }
        if stopped {
            for p in points.iter_mut().filter(|p| p.measured.is_none() && p.unmeasured.is_none()) {
                p.unmeasured = Some("the sweep was stopped".into());
            }
            break;
        }
    }
    for p in points.iter_mut().filter(|p| p.measured.is_none() && p.unmeasured.is_none()) {
        p.unmeasured = Some(format!("not measured in {MAX_ATTEMPTS} attempts (down to {:.4} mm)", p.amplitude_m * 1e3));
    }
    let result = output::Result::new(&base, &scenarios, &points, a);
    output::write(&result, &out)?;
    output::print(&result);
    let failed_points =
        points.iter().filter(|p| p.unmeasured.as_deref().is_some_and(|u| u.starts_with("run failed"))).count();
    if failed_points > 0 {
        eprintln!("hil: {failed_points} points not measured because their runs failed ({run_failures} failed runs); see services.log in their folders");
        return Ok(ExitStatus::Fault.into());
    }
    Ok(ExitCode::SUCCESS)
}

fn check_args(a: &Args) -> anyhow::Result<()> {
    if a.scenario.duration.is_some() {
        return Err(invalid("--duration: freqresp sets each run's length from its plan of frequencies"));
    }
    let bad = |name: &str, v: f64, range: &str| invalid(format!("{name}: {v} is out of range: allowed {range}"));
    if !(a.from.is_finite() && a.from >= 1e-3) {
        return Err(bad("--from", a.from, "at least 0.001 Hz"));
    }
    if !(a.to.is_finite() && a.to >= a.from) {
        return Err(bad("--to", a.to, "at least --from"));
    }
    if a.jobs.is_some_and(|j| !(1..=16).contains(&j)) {
        return Err(invalid(format!("--jobs: {} is out of range: allowed 1 ..= 16", a.jobs.unwrap_or(0))));
    }
    if a.points == 1 && a.to != a.from {
        return Err(invalid(format!(
            "--points: 1 measures one frequency: give --to equal to --from ({} Hz), or 2 ..= 400 points",
            a.from
        )));
    }
    if !(1..=400).contains(&a.points) {
        return Err(invalid(format!("--points: {} is out of range: allowed 1 (with --to = --from) ..= 400", a.points)));
    }
    if !(a.amplitude_mm.is_finite() && a.amplitude_mm > 0.0 && a.amplitude_mm <= 100.0) {
        return Err(bad("--amplitude-mm", a.amplitude_mm, "above 0 ..= 100 mm"));
    }
    if !(a.max_valve_fraction > 0.0 && a.max_valve_fraction <= 1.0) {
        return Err(bad("--max-valve-fraction", a.max_valve_fraction, "above 0 ..= 1"));
    }
    if !(a.envelope_fraction > 0.0 && a.envelope_fraction <= 1.0) {
        return Err(bad("--envelope-fraction", a.envelope_fraction, "above 0 ..= 1"));
    }
    if !(a.chirp_s.is_finite() && a.chirp_s > 0.0 && a.chirp_s <= 3600.0) {
        return Err(bad("--chirp-s", a.chirp_s, "above 0 ..= 3600 s"));
    }
    Ok(())
}

/// The scenario every run derives from, lockstep unless `--mode` says otherwise; the top
/// frequency checked against the sample rate.
fn base_scenario(a: &Args) -> anyhow::Result<Scenario> {
    let mut args = a.scenario.clone();
    if args.mode.is_none() {
        args.mode = Some("lockstep".into());
    }
    let s = args.load().map_err(|e| invalid(e.to_string()))?;
    let f_max = hil_trajectory::MAX_EXCITATION_FRACTION / s.timing.period_s();
    if a.to > f_max {
        return Err(invalid(format!(
            "--to: {} Hz is out of range: allowed at most {f_max} Hz (5 samples a period at timing.period_us = {})",
            a.to, s.timing.period_us
        )));
    }
    Ok(s)
}

/// The base scenario for controller `kind`, its output limited to the allowed fraction.
fn controller_scenario(base: &Scenario, kind: ControllerKind, a: &Args) -> Scenario {
    let mut s = base.clone();
    s.controller.kind = kind;
    s.controller.valve_limit_v = s.controller.valve_limit_v.min(a.max_valve_fraction * s.plant.valve_limit_v);
    s
}

/// `n` frequencies from `from` to `to`, equally spaced in log f.
pub fn log_spaced(from: f64, to: f64, n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![from];
    }
    let r = (to / from).ln() / (n - 1) as f64;
    (0..n).map(|i| if i + 1 == n { to } else { from * (r * i as f64).exp() }).collect()
}

/// The sinestream of a set of points (in the order given), with the plan's defaults.
fn stream(points: &[&Point]) -> SinestreamParams {
    SinestreamParams {
        offset_m: 0.0,
        amplitude_m: points.first().map_or(0.0, |p| p.amplitude_m),
        frequencies_hz: points.iter().map(|p| p.frequency_hz).collect(),
        amplitudes_m: points.iter().map(|p| p.amplitude_m).collect(),
        onset_periods: 2.0,
        settle_periods: 3.0,
        settle_s: 0.5,
        measure_periods: 4,
        measure_s: 0.25,
    }
}

/// The runs of one pass: each controller's pending points split into `parts` sinestreams
/// of about equal length (longest first to the shortest part), each played low to high.
fn plan_runs(
    scenarios: &[Scenario],
    points: &[Point],
    pending: &[usize],
    parts: usize,
    pass: u32,
    out: &Path,
    a: &Args,
) -> anyhow::Result<Vec<Run>> {
    let mut runs = Vec::new();
    for (ci, base) in scenarios.iter().enumerate() {
        let mine: Vec<usize> = pending.iter().copied().filter(|&i| points[i].controller == ci).collect();
        if mine.is_empty() {
            continue;
        }
        let period_s = base.timing.period_s();
        let groups: Vec<Vec<usize>> = match a.excitation {
            Excitation::Chirp => vec![mine.clone()],
            Excitation::Sinestream => {
                let len = |i: usize| stream(&[&points[i]]).segments(period_s)[0].end_tick;
                let mut order = mine.clone();
                order.sort_by_key(|&i| std::cmp::Reverse(len(i)));
                let mut groups: Vec<(u64, Vec<usize>)> = vec![(0, Vec::new()); parts.min(mine.len())];
                for i in order {
                    let g = groups.iter_mut().min_by_key(|g| g.0).expect("at least one part");
                    g.0 += len(i);
                    g.1.push(i);
                }
                groups
                    .into_iter()
                    .map(|(_, mut g)| {
                        g.sort_by(|x, y| points[*x].frequency_hz.total_cmp(&points[*y].frequency_hz));
                        g
                    })
                    .collect()
            }
        };
        for (gi, g) in groups.into_iter().enumerate() {
            let mut s = base.clone();
            let kind = s.controller.kind.key();
            s.name = format!("{}-freqresp-{kind}-{}{gi}", base.name, pass_label(pass));
            s.run.mode = base.run.mode;
            let ps: Vec<&Point> = g.iter().map(|&i| &points[i]).collect();
            s.trajectory = match a.excitation {
                Excitation::Sinestream => TrajectoryParams::Sinestream(stream(&ps)),
                Excitation::Chirp => TrajectoryParams::Chirp(ChirpParams {
                    offset_m: 0.0,
                    amplitude_m: ps[0].amplitude_m,
                    from_hz: a.from.min(a.to * 0.999),
                    to_hz: a.to,
                    sweep_s: a.chirp_s,
                    onset_periods: 2.0,
                    lead_s: 0.0,
                    tail_s: 1.0,
                }),
            };
            let natural = s.trajectory.natural_duration_s(period_s).expect("a plan has a length");
            s.run.duration_s = natural + period_s;
            s.validate().map_err(|e| {
                invalid(
                    e.iter()
                        .map(|x| format!("{kind}: scenario key '{}': {}", x.key, x.message))
                        .collect::<Vec<_>>()
                        .join("\n"),
                )
            })?;
            let rel = format!("{kind}/{}{gi}", pass_label(pass));
            runs.push(Run { dir: out.join(&rel), rel, scenario: s, points: g });
        }
    }
    Ok(runs)
}

fn pass_label(pass: u32) -> String {
    if pass == 0 {
        "part".into()
    } else {
        format!("retry{pass}-part")
    }
}

/// Every run through the processes, `jobs` at a time, with a progress bar.
fn run_all(runs: &[Run], jobs: usize, pass: u32) -> Vec<Option<RunData>> {
    let ticks: u64 = runs.iter().map(|r| r.scenario.ticks()).sum();
    let bar = indicatif::ProgressBar::new(runs.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} runs  {elapsed_precise}  {msg}")
            .expect("valid template"),
    );
    bar.set_message(format!("{}{} ticks", if pass > 0 { "reruns, " } else { "" }, ticks));
    let stop = hil_runtime::shutdown_flag();
    let results = run_jobs(jobs, runs, Some(&stop), |r| {
        let d = match crate::launch::launch(&r.scenario, &r.dir, &crate::launch::fresh_domain(), true) {
            Ok(o) => {
                let failure =
                    o.failure.as_ref().map(|f| format!("the {} process {}", f.process, f.how)).or_else(|| {
                        o.summary.as_ref().filter(|s| s.end_reason != "completed").map(|s| match &s.failure {
                            Some(f) => format!("{}: the {} process {}", s.end_reason, f.process, f.how),
                            None => s.end_reason.clone(),
                        })
                    });
                RunData { ok: o.ok, signals: read_signals(&r.dir).unwrap_or_default(), failure }
            }
            Err(e) => RunData { ok: false, signals: Signals::default(), failure: Some(format!("{e:#}")) },
        };
        bar.inc(1);
        d
    });
    bar.finish_and_clear();
    results
}

/// The signals of a run folder's ticks.csv, up to the first row missing one of them.
pub fn read_signals(dir: &Path) -> anyhow::Result<Signals> {
    let path = dir.join(hil_logger::TICKS_CSV);
    let mut r = csv::Reader::from_path(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let mut s = Signals::default();
    for row in r.deserialize::<hil_logger::TicksRow>() {
        let Ok(row) = row else { break };
        let u = row.u_v.or(row.u_applied_v);
        match (row.x_d_m, row.x_meas_m, row.x_m, row.v_m_per_s, u) {
            (Some(xd), Some(x), Some(xt), Some(v), Some(u)) => s.push(xd, x, xt, v, u),
            _ => break,
        }
    }
    Ok(s)
}

/// The points of run `r` from its data: measured, rerun at half the amplitude (a limit
/// reached, or the run ended inside its segment), or left for a rerun as they were (the run
/// ended before their segment).
fn evaluate(r: &Run, d: &RunData, points: &mut [Point], lim: &Limits) {
    let period_s = r.scenario.timing.period_s();
    let n = d.signals.len() as u64;
    let halve = |p: &mut Point, why: String| {
        p.attempts += 1;
        if p.attempts >= MAX_ATTEMPTS {
            p.unmeasured = Some(why);
        } else {
            p.amplitude_m /= 2.0;
        }
    };
    match &r.scenario.trajectory {
        TrajectoryParams::Sinestream(sp) => {
            for (seg, &pi) in sp.segments(period_s).iter().zip(&r.points) {
                let p = &mut points[pi];
                if seg.end_tick <= n {
                    let pk = peaks(&d.signals, seg.start_tick as usize, seg.end_tick as usize, sp.offset_m);
                    match lim.reached(&pk) {
                        Some(what) => halve(
                            p,
                            format!(
                                "the {what} limit was reached at every amplitude down to {:.4} mm",
                                p.amplitude_m * 1e3
                            ),
                        ),
                        None => {
                            let estimates = sinestream_point(&d.signals, seg).expect("the segment is complete");
                            p.attempts += 1;
                            p.measured = Some(Measured {
                                frequency_hz: seg.frequency_hz,
                                estimates,
                                peaks: pk,
                                run: r.rel.clone(),
                            });
                        }
                    }
                } else if seg.start_tick <= n {
                    let why = d.failure.clone().unwrap_or_else(|| "the run ended early".into());
                    halve(p, format!("run failed: {why}"));
                }
                // a segment after the run's end is rerun as it was
            }
        }
        TrajectoryParams::Chirp(cp) => {
            let (from, to) = cp.window_ticks(period_s);
            let complete = to <= n;
            let pk = peaks(&d.signals, 0, n as usize, cp.offset_m);
            let reached = if complete { lim.reached(&pk) } else { None };
            for &pi in &r.points {
                let p = &mut points[pi];
                if !complete {
                    let why = d.failure.clone().unwrap_or_else(|| "the run ended early".into());
                    halve(p, format!("run failed: {why}"));
                } else if let Some(what) = reached {
                    halve(
                        p,
                        format!(
                            "the {what} limit was reached at every amplitude down to {:.4} mm",
                            p.amplitude_m * 1e3
                        ),
                    );
                } else {
                    let estimates =
                        chirp_point(&d.signals, from as usize, to as usize, cp.offset_m, p.frequency_hz, period_s);
                    p.attempts += 1;
                    p.measured =
                        Some(Measured { frequency_hz: p.frequency_hz, estimates, peaks: pk, run: r.rel.clone() });
                }
            }
        }
        _ => unreachable!("freqresp plans only sinestreams and chirps"),
    }
}
