//! `hil tune --domain D KEY=VALUE …`: changes the running law's gains of a live run. The
//! request is checked here, before it is sent: the keys as a scenario `--set` is, on the
//! run's own scenario.toml with the changes it already took (its `params.csv`), and the
//! sampled-loop gain check with the new values (refused if unstable, unless `--force`). The
//! controller then applies all keys at one tick boundary and answers with that tick.
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{anyhow, Context};
use hil_interfaces::monitor::PHASE_FINISHED;
use hil_interfaces::*;
use hil_scenario::Scenario;

use crate::exit::{invalid, ExitStatus};

/// Command line of `hil tune`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Domain of the running scenario.
    #[arg(long)]
    pub domain: String,
    /// `controller.<law>.<key>=VALUE` (or `<law>.<key>=VALUE`), all applied at one tick.
    #[arg(required = true, value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// The tick from which the new values hold (default: the next tick the controller
    /// answers); refused if the run has passed it.
    #[arg(long)]
    pub at_tick: Option<u64>,
    /// Send the change even if the gain check predicts the loop unstable.
    #[arg(long)]
    pub force: bool,
    /// The run's scenario.toml (default: the one the domain's logger was started with).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// How long to wait for the controller's answer, in ms (in lockstep, the run must reach
    /// the tick first).
    #[arg(long, default_value_t = 10_000)]
    pub timeout_ms: u64,
}

/// Checks, sends and reports: exit 0 accepted, 2 refused here (bad key or value, unstable,
/// unknown or finished domain), 3 refused by the process asked (controller or trajectory),
/// 1 no answer.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let change = Change {
        entries: parse_entries(&a.set)?,
        at_tick: a.at_tick,
        force: a.force,
        scenario: a.scenario.clone(),
        timeout_ms: a.timeout_ms,
    };
    let (check, outcome) = request(&a.domain, &change)?;
    println!("{check}");
    match outcome {
        Ok(ack) => {
            println!("accepted: {} from tick {}", describe(&ack), ack.effective_tick);
            Ok(ExitCode::SUCCESS)
        }
        Err(why) => {
            eprintln!("refused: {why}");
            Ok(ExitStatus::Fault.into())
        }
    }
}

/// One change of a live run: what `hil tune` (and the monitor's form) asks for.
#[derive(Debug, Clone, Default)]
pub struct Change {
    /// Full keys and values, all applied at one tick.
    pub entries: Vec<(String, f64)>,
    /// The tick from which they hold (`None`: the next one).
    pub at_tick: Option<u64>,
    /// Send even if the gain check predicts the loop unstable.
    pub force: bool,
    /// The run's scenario.toml (`None`: the one the logger was started with).
    pub scenario: Option<PathBuf>,
    /// How long to wait for the answer.
    pub timeout_ms: u64,
}

/// Which process a change goes to: the keys' first part.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// `controller.*`: the law's gains.
    Controller,
    /// `trajectory.*`: the running profile's parameters.
    Trajectory,
}

impl Target {
    /// The process that takes every key of `entries`; `Err` when they name two.
    pub fn of(entries: &[(String, f64)]) -> anyhow::Result<Target> {
        let of = |k: &str| if k.starts_with("trajectory.") { Target::Trajectory } else { Target::Controller };
        let first = entries.first().map_or(Target::Controller, |(k, _)| of(k));
        match entries.iter().find(|(k, _)| of(k) != first) {
            Some((k, _)) => Err(invalid(format!(
                "{k}: one change goes to one process; send the controller.* and the trajectory.* keys as two changes"
            ))),
            None => Ok(first),
        }
    }
}

/// Checks `change` against domain `domain` (refusals here are errors naming the key, exit
/// 2), sends it and waits for the answer: the check's line and `Ok(answer)` accepted or
/// `Err(reason)` refused by the process.
pub fn request(domain: &str, change: &Change) -> anyhow::Result<(String, Result<TuneAck, String>)> {
    let entries = &change.entries;
    if entries.is_empty() {
        return Err(invalid("no KEY=VALUE given"));
    }
    if entries.len() > TUNE_KEYS {
        return Err(invalid(format!("at most {TUNE_KEYS} keys per change, got {}", entries.len())));
    }
    let target = Target::of(entries)?;
    let live = live_run(domain)?;
    let file = match (&change.scenario, live.scenario) {
        (Some(f), _) => f.clone(),
        (None, Some(f)) => f,
        (None, None) => {
            return Err(invalid(format!("cannot find the scenario of domain '{domain}': give --scenario FILE")));
        }
    };
    let (scenario, line) = checked(&file, entries, change.force)?;
    let planned = live.ticks_planned.unwrap_or_else(|| scenario.ticks());
    if let Some(k) = change.at_tick.filter(|k| *k >= planned) {
        return Err(invalid(format!("--at-tick {k}: the run ends before it (ticks 0–{})", planned.saturating_sub(1))));
    }
    // a tick ahead: the wait covers the run's way there at real-time pace (lockstep is faster)
    let ahead = match (change.at_tick, live.tick) {
        (Some(at), Some(now)) => at.saturating_sub(now) as f64 * scenario.timing.period_s(),
        _ => 0.0,
    };
    let timeout_ms = change.timeout_ms.saturating_add((ahead * 1e3).ceil() as u64);
    let ack = send(domain, target, entries, change.at_tick, timeout_ms)?;
    Ok((line, if ack.accepted == 1 { Ok(ack) } else { Err(ack.reason().to_string()) }))
}

/// `key old → new, …` of an accepted answer.
pub fn describe(ack: &TuneAck) -> String {
    let what: Vec<String> = ack.changes().map(|(k, o, n)| format!("{k} {o} → {n}")).collect();
    what.join(", ")
}

/// `KEY=VALUE` pairs with full keys (`controller.` prepended if missing).
fn parse_entries(set: &[String]) -> anyhow::Result<Vec<(String, f64)>> {
    set.iter()
        .map(|s| {
            let (k, v) = s.split_once('=').ok_or_else(|| invalid(format!("{s:?}: expected KEY=VALUE")))?;
            let k = k.trim();
            let key = if k.starts_with("controller.") || k.starts_with("trajectory.") {
                k.to_string()
            } else {
                format!("controller.{k}")
            };
            let value: f64 = v.trim().parse().map_err(|_| {
                invalid(if key.ends_with(".kind") {
                    format!(
                        "{key}: not tunable while running (the law or profile changes with a new run: hil run --set)"
                    )
                } else {
                    format!("{key}: {v:?} is not a number")
                })
            })?;
            if key.len() > TUNE_KEY_LEN {
                return Err(invalid(format!("{key}: longer than {TUNE_KEY_LEN} bytes")));
            }
            Ok((key, value))
        })
        .collect()
}

/// What `hil tune` knows of a live run before it asks: its scenario file (if found) and the
/// ticks it plans (if the logger's snapshot said).
struct Live {
    scenario: Option<PathBuf>,
    ticks_planned: Option<u64>,
    /// The logger's newest tick.
    tick: Option<u64>,
}

/// The run of `domain` if it is live (not finished). The logger's `hil/monitor` snapshot
/// names the phase, the planned ticks and the logger (whose `--scenario` is the run's); a
/// busy host can delay the snapshot for seconds, so without one the processes' own command
/// lines name the scenario, and the process asked refuses a change it cannot take.
fn live_run(domain: &str) -> anyhow::Result<Live> {
    let state = crate::domains::inspect(domain, Duration::from_millis(3000));
    let Some(state) = state.filter(|s| !s.alive.is_empty()) else {
        return Err(invalid(format!(
            "domain '{domain}': no run alive (unknown or finished; `hil domains` lists them)"
        )));
    };
    match state.monitor {
        Some(m) if m.phase == PHASE_FINISHED => Err(invalid(format!("domain '{domain}': the run has finished"))),
        Some(m) => {
            Ok(Live { scenario: scenario_of(m.logger_pid), ticks_planned: Some(m.ticks_planned), tick: Some(m.ticks) })
        }
        None => Ok(Live { scenario: scenario_of_domain(domain), ticks_planned: None, tick: None }),
    }
}

/// The `--scenario` of a process of this user started with `--domain domain`.
fn scenario_of_domain(domain: &str) -> Option<PathBuf> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: u64 = e.file_name().to_str()?.parse().ok()?;
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
        let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
        let i = args.iter().position(|a| *a == b"--domain")?;
        (args.get(i + 1)? == &domain.as_bytes()).then(|| scenario_of(pid)).flatten()
    })
}

/// The `--scenario` a process was started with (the launcher gives every process the run
/// folder's scenario.toml).
fn scenario_of(pid: u64) -> Option<PathBuf> {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
    let i = args.iter().position(|a| *a == b"--scenario")?;
    let p = PathBuf::from(String::from_utf8(args.get(i + 1)?.to_vec()).ok()?);
    Some(if p.is_absolute() { p } else { std::fs::read_link(format!("/proc/{pid}/cwd")).ok()?.join(p) })
}

/// The run's scenario with the changes it took so far (its folder's params.csv) and these:
/// refused with the key named, or (controller gains) if the gain check predicts the loop
/// unstable (unless `force`). Returns the new scenario and the check's line.
pub fn checked(file: &Path, entries: &[(String, f64)], force: bool) -> anyhow::Result<(Scenario, String)> {
    let past = past_changes(file)?;
    let base = Scenario::load(Some(file), &past.sets).map_err(|e| invalid(e.to_string()))?;
    if Target::of(entries)? == Target::Trajectory {
        return checked_trajectory(base, &past.retargets, entries);
    }
    let (params, changes) = hil_controller::tune::tuned(
        &base.controller,
        base.timing.period_s(),
        entries.iter().map(|(k, v)| (k.as_str(), *v)),
    )
    .map_err(invalid)?;
    let new = Scenario { controller: params, ..base.clone() };
    let keys: Vec<&str> = entries.iter().map(|(k, _)| k.as_str()).collect();
    let line = crate::gains::preflight(&new, force).map_err(|e| match e {
        crate::gains::Refused::Unstable(u) => invalid(format!(
            "{}: predicted unstable, the run keeps its gains; {} (or pass --force to send anyway); {}",
            keys.join(", "),
            how_far(&base, &changes),
            u.check
        )),
        other => invalid(format!("{}: {other}", keys.join(", "))),
    })?;
    Ok((new, line))
}

/// How far a refused change can go: every changed key moved on the straight line from its
/// running value toward the requested one, `t` of the way (0 the gains running now, 1 the
/// request).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reach {
    /// The criterion holds up to `t` of the way (and, on the scan's steps, everywhere before).
    Until(f64),
    /// It does not hold for the gains running now.
    NotNow,
}

/// What a point on the way must satisfy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Criterion {
    /// Predicted stable: the edge, where the loop has an almost undamped mode.
    Stable,
    /// Predicted stable with every feedback gain × [`MARGIN_GAIN_SCALE`] too: the value to
    /// suggest, since the edge of stability is no place to run a valve.
    Margin,
}

/// The gain margin the suggested value keeps: 2, i.e. 6 dB, as a servo loop is commonly
/// tuned (`hil check-gains`' "all feedback gains × s stay stable for s in […]").
pub const MARGIN_GAIN_SCALE: f64 = 2.0;

impl Criterion {
    fn holds(self, c: &hil_sim::linear::GainCheck) -> bool {
        match self {
            Criterion::Stable => c.stable,
            Criterion::Margin => c.stable && c.stable_scale_max.is_some_and(|s| s >= MARGIN_GAIN_SCALE),
        }
    }
}

/// Steps of the scan from the running gains to the request; the first step that fails is
/// then bisected. Stability need not be monotone along the line, so a plain bisection could
/// land beyond a failing stretch; the scan makes "up to" hold at each of its steps.
const REACH_STEPS: u32 = 32;
const REACH_BISECTIONS: u32 = 16;

/// The changes at `t` of the way, applied to `base`'s law.
fn part_way(base: &Scenario, changes: &[hil_controller::tune::Change], t: f64) -> Option<Scenario> {
    let entries = changes.iter().map(|c| (c.key.as_str(), c.old + t * (c.new - c.old)));
    let (controller, _) = hil_controller::tune::tuned(&base.controller, base.timing.period_s(), entries).ok()?;
    Some(Scenario { controller, ..base.clone() })
}

/// Whether `criterion` holds at `t` of the way (a point the check cannot judge fails).
fn holds_at(base: &Scenario, changes: &[hil_controller::tune::Change], t: f64, criterion: Criterion) -> bool {
    part_way(base, changes, t)
        .and_then(|s| crate::gains::check_scenario(&s, None).ok())
        .is_some_and(|c| criterion.holds(&c))
}

/// How far toward `changes` `criterion` holds for the loop of `base`.
pub fn reach(base: &Scenario, changes: &[hil_controller::tune::Change], criterion: Criterion) -> Reach {
    let holds = |t: f64| holds_at(base, changes, t, criterion);
    if !holds(0.0) {
        return Reach::NotNow;
    }
    let step = 1.0 / f64::from(REACH_STEPS);
    let Some(mut hi) = (1..=REACH_STEPS).map(|i| f64::from(i) * step).find(|&t| !holds(t)) else {
        return Reach::Until(1.0);
    };
    let mut lo = hi - step;
    for _ in 0..REACH_BISECTIONS {
        let mid = 0.5 * (lo + hi);
        if holds(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Reach::Until(lo)
}

/// What a refusal says of how far the change can go: the value that keeps a 6 dB gain margin
/// first (the one to send), then the edge of stability. Values are rounded toward the running
/// ones (3 significant digits), so a figure shown is on the safe side of the point found.
pub fn how_far(base: &Scenario, changes: &[hil_controller::tune::Change]) -> String {
    let at = |t: f64| {
        let values: Vec<f64> = changes.iter().map(|c| toward(c.old + t * (c.new - c.old), c.old)).collect();
        match changes {
            [_] => format!("{}", values[0]),
            _ => format!(
                "{:.0} % of the way ({})",
                (100.0 * t).floor(),
                changes
                    .iter()
                    .zip(&values)
                    .map(|(c, v)| format!("{} {} → {v}", c.key, c.old))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }
    };
    let edge = match reach(base, changes, Criterion::Stable) {
        Reach::NotNow => return "the gains running now are predicted unstable too".into(),
        Reach::Until(t) => at(t),
    };
    let from = match changes {
        [c] => format!("from {}, ", c.old),
        _ => "moved together, ".into(),
    };
    match reach(base, changes, Criterion::Margin) {
        Reach::Until(t) => {
            format!("{from}up to {} keeps a 6 dB gain margin, and {edge} is the edge of stability", at(t))
        }
        Reach::NotNow => format!(
            "{from}{edge} is the edge of stability, and the gains running now have less than a 6 dB gain margin already"
        ),
    }
}

/// `v` to 3 significant digits, rounded toward `from`.
fn toward(v: f64, from: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(2 - v.abs().log10().floor() as i32);
    let r = if v > from { (v * scale).floor() } else { (v * scale).ceil() } / scale;
    // never past the running value: between it and the point found
    let r = if v > from { r.max(from) } else { r.min(from) };
    // the division can leave 13399.999…: the shortest form of the rounded figure
    format!("{r:.prec$}", prec = (scale.log10().max(0.0)) as usize).parse().unwrap_or(r)
}

/// A trajectory change checked as the trajectory process will (the running profile's keys,
/// the scenario's range checks on the new values), and its line: the profile before and
/// after, and the blend it takes (one period of the lower frequency).
fn checked_trajectory(
    base: Scenario,
    retargets: &[hil_logger::params::ParamChange],
    entries: &[(String, f64)],
) -> anyhow::Result<(Scenario, String)> {
    let (bounds, period_s) = (base.motion_bounds(), base.timing.period_s());
    if let hil_trajectory::TrajectoryParams::Ruckig(r) = &base.trajectory {
        // the limits the motion has now: the scenario's, as the past retargets left them
        let mut now = r.limits();
        for c in retargets {
            let field = c.key.strip_prefix("trajectory.").unwrap_or("");
            if let Some(i) = hil_trajectory::tune::RETARGET_KEYS[1..].iter().position(|k| *k == field) {
                now[i] = c.new;
            }
        }
        let entries = entries.iter().map(|(k, v)| (k.as_str(), *v));
        let to = hil_trajectory::tune::retargeted(now, &bounds, entries).map_err(invalid)?;
        let limits =
            to.limits.map_or(String::new(), |[v, a, j]| format!(" with v_max {v} m/s, a_max {a} m/s², j_max {j} m/s³"));
        let line = format!(
            "trajectory check: ruckig retarget to {} m{limits} passes the range checks (the trajectory \
             checks the limits against the motion at its tick; the waypoints after it are dropped)",
            to.position_m
        );
        let mut new = r.clone();
        [new.max_velocity_m_per_s, new.max_acceleration_m_per_s2, new.max_jerk_m_per_s3] = to.limits.unwrap_or(now);
        return Ok((Scenario { trajectory: hil_trajectory::TrajectoryParams::Ruckig(new), ..base }, line));
    }
    let (params, changes) =
        hil_trajectory::tune::tuned(&base.trajectory, &bounds, period_s, entries.iter().map(|(k, v)| (k.as_str(), *v)))
            .map_err(invalid)?;
    let what: Vec<String> = changes.iter().map(|c| format!("{} {} → {}", c.key, c.old, c.new)).collect();
    let mut g = hil_trajectory::Generator::new(&base.trajectory, period_s, &bounds);
    let blend = g.retune(&params, 0).map_err(|e| invalid(format!("{}: {e}", changes[0].key)))?;
    let line = format!(
        "trajectory check: {} ({}) passes the scenario's range checks; blended over {blend} ticks ({:.3} s)",
        hil_trajectory::tune::kind(&params),
        what.join(", "),
        blend as f64 * period_s
    );
    Ok((Scenario { trajectory: params, ..base }, line))
}

/// The changes a run recorded so far (its params.csv), split as `hil tune` reads them back.
#[derive(Debug, Default, PartialEq)]
struct Past {
    /// Every change but the retargets, as `--set` overrides in tick order.
    sets: Vec<String>,
    /// The rows of the Ruckig retargets, in tick order: a target and the limits of one move,
    /// not scenario keys (a lower v_max as a `--set` would refuse the scenario's own
    /// waypoints), so they are kept apart.
    retargets: Vec<hil_logger::params::ParamChange>,
}

/// The changes recorded beside `file` so far (none without a params.csv).
fn past_changes(file: &Path) -> anyhow::Result<Past> {
    let path = file.with_file_name(hil_logger::params::PARAMS_CSV);
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(Past::default()) };
    let changes = hil_logger::params::parse(&text).map_err(|e| invalid(format!("{}: {e}", path.display())))?;
    Ok(split_past(changes))
}

/// `changes` split: a row belongs to a retarget when its request (tick and who) set
/// `trajectory.target_m`.
fn split_past(changes: Vec<hil_logger::params::ParamChange>) -> Past {
    let retarget = |c: &hil_logger::params::ParamChange| {
        changes.iter().any(|t| t.tick == c.tick && t.who == c.who && hil_trajectory::tune::is_target_key(&t.key))
    };
    let (retargets, sets): (Vec<_>, Vec<_>) = changes.iter().cloned().partition(|c| retarget(c));
    Past { sets: sets.iter().map(|c| format!("{}={:?}", c.key, c.new)).collect(), retargets }
}

fn send(
    domain_name: &str,
    target: Target,
    entries: &[(String, f64)],
    at_tick: Option<u64>,
    timeout_ms: u64,
) -> anyhow::Result<TuneAck> {
    let (spec, who) = match target {
        Target::Controller => (&rpc::TUNE_CONTROLLER, "the controller"),
        Target::Trajectory => (&rpc::TUNE_TRAJECTORY, "the trajectory"),
    };
    let domain = Domain::open(domain_name, "tune", false)?;
    let client = domain.client(spec)?;
    let mut req =
        TuneRequest { request_id: crate::target::request_id(), at_tick: at_tick.unwrap_or(0), ..Default::default() };
    req.count = entries.len() as u32;
    for (i, (k, v)) in entries.iter().enumerate() {
        (req.keys[i], req.values[i]) = (tune_key(k), *v);
    }
    let pending = client.ask(req).context("sending the change")?;
    if target == Target::Trajectory {
        // woken now, the trajectory answers before its next batch is due
        domain.notifier(ServiceId::Trajectory, WakeReason::Target)?.notify();
    }
    if pending.servers() == 0 {
        return Err(invalid(format!(
            "domain '{domain_name}': no {} is listening for parameter changes (has the run ended?)",
            &who[4..]
        )));
    }
    crate::target::await_answer(|| pending.answer(), |_| true, timeout_ms, domain_name, who).map_err(
        |e| match at_tick {
            Some(k) => anyhow!("{e}; a change for tick {k} may still take effect then: the run's params.csv says"),
            None => e,
        },
    )
}

/// `KEY=VALUE` arguments as `hil tune` reads them (full keys), for the monitor's form.
pub fn entries_of(set: &[String]) -> anyhow::Result<Vec<(String, f64)>> {
    parse_entries(set)
}

/// The running law's tunable keys (full) and their values now, as `hil tune` checks a change
/// against them: the scenario the domain's logger `logger_pid` was started with and the
/// changes recorded beside it (its `params.csv`). For the monitor's hint.
pub fn gains_now(logger_pid: u64) -> anyhow::Result<Vec<(String, f64)>> {
    let file = scenario_of(logger_pid).ok_or_else(|| anyhow!("cannot find the run's scenario"))?;
    let s = Scenario::load(Some(&file), &past_changes(&file)?.sets).map_err(|e| anyhow!("{e}"))?;
    let section = s.controller.kind.section();
    let table = toml::Value::try_from(s.controller)?;
    let block = table.get(section).and_then(|b| b.as_table()).ok_or_else(|| anyhow!("no gains block {section}"))?;
    Ok(block.iter().filter_map(|(k, v)| Some((format!("controller.{section}.{k}"), v.as_float()?))).collect())
}

/// The changes the domain's run has recorded so far (the `params.csv` beside the scenario
/// of its logger `logger_pid`), as the answers that announced them, in tick order: what a
/// monitor attached after them shows, since `hil/params` hands its history to a new
/// subscriber only when the next change is published.
pub fn recorded_changes(logger_pid: u64) -> anyhow::Result<Vec<TuneAck>> {
    let file = scenario_of(logger_pid).ok_or_else(|| anyhow!("cannot find the run's scenario"))?;
    let path = file.with_file_name(hil_logger::params::PARAMS_CSV);
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(Vec::new()) };
    let rows = hil_logger::params::parse(&text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(acks_of(&rows))
}

/// `params.csv` rows as the answers they were written from: one per tick and request.
fn acks_of(rows: &[hil_logger::params::ParamChange]) -> Vec<TuneAck> {
    let mut acks: Vec<TuneAck> = Vec::new();
    for r in rows {
        let id = r.who.strip_prefix("tune/").and_then(|s| s.parse().ok()).unwrap_or(0);
        let same = acks.last_mut().filter(|a| (a.effective_tick, a.request_id) == (r.tick, id));
        let ack = match same {
            Some(a) if (a.count as usize) < TUNE_KEYS => a,
            _ => {
                acks.push(TuneAck { request_id: id, effective_tick: r.tick, accepted: 1, ..TuneAck::default() });
                acks.last_mut().expect("just pushed")
            }
        };
        let i = ack.count as usize;
        (ack.keys[i], ack.old[i], ack.new[i]) = (tune_key(&r.key), r.old, r.new);
        ack.count += 1;
    }
    acks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_retargets_rows_are_kept_apart_from_the_scenario_overrides() {
        let text = "tick,key,old,new,who\n\
            100,controller.circ.k1,1800,2000,tune/1\n\
            900,trajectory.target_m,0.02,0,tune/2\n\
            900,trajectory.max_velocity_m_per_s,0.1,0.04,tune/2\n\
            900,controller.circ.k2,600,700,tune/3\n";
        let past = split_past(hil_logger::params::parse(text).unwrap());
        assert_eq!(past.sets, ["controller.circ.k1=2000.0", "controller.circ.k2=700.0"]);
        let kept: Vec<&str> = past.retargets.iter().map(|c| c.key.as_str()).collect();
        assert_eq!(kept, ["trajectory.target_m", "trajectory.max_velocity_m_per_s"]);
    }

    #[test]
    fn recorded_rows_become_one_answer_per_change() {
        let text = "tick,key,old,new,who\n\
            48213,controller.circ.k1,1800,2200,tune/17\n\
            48213,controller.circ.k2,600,700,tune/17\n\
            50000,controller.circ.k1,2200,2420,tune/18\n";
        let acks = acks_of(&hil_logger::params::parse(text).unwrap());
        let seen: Vec<String> =
            acks.iter().map(|a| format!("{} {}: {}", a.effective_tick, a.request_id, describe(a))).collect();
        assert_eq!(
            seen,
            [
                "48213 17: controller.circ.k1 1800 → 2200, controller.circ.k2 600 → 700",
                "50000 18: controller.circ.k1 2200 → 2420"
            ]
        );
        assert!(acks.iter().all(|a| a.accepted == 1));
    }

    fn changes_of(base: &Scenario, entries: &[(&str, f64)]) -> Vec<hil_controller::tune::Change> {
        let period_s = base.timing.period_s();
        hil_controller::tune::tuned(&base.controller, period_s, entries.iter().copied()).unwrap().1
    }

    #[test]
    fn a_refused_gain_is_answered_with_the_value_that_keeps_a_margin_and_the_edge() {
        let base = Scenario::default();
        let changes = changes_of(&base, &[("controller.circ.k1", 20_000.0)]);
        let Reach::Until(edge) = reach(&base, &changes, Criterion::Stable) else {
            panic!("the default gains are stable")
        };
        let Reach::Until(margin) = reach(&base, &changes, Criterion::Margin) else { panic!("the default has 7.5 dB") };
        assert!(0.0 < margin && margin < edge && edge < 1.0, "{margin} {edge}");
        // each a boundary: holds just before it, fails just past it
        let past = 2.0 / f64::from(REACH_STEPS << REACH_BISECTIONS);
        for (t, c) in [(edge, Criterion::Stable), (margin, Criterion::Margin)] {
            assert!(holds_at(&base, &changes, t, c) && !holds_at(&base, &changes, t + past, c), "{c:?} at {t}");
        }
        // the check at the values said: the margin's keeps gains × 2 stable, the edge's barely
        let said = how_far(&base, &changes);
        assert_eq!(said, "from 1800, up to 2470 keeps a 6 dB gain margin, and 6260 is the edge of stability");
        let check = |k1: f64| {
            let entries = [("controller.circ.k1", k1)];
            let controller = hil_controller::tune::tuned(&base.controller, base.timing.period_s(), entries).unwrap().0;
            crate::gains::check_scenario(&Scenario { controller, ..base.clone() }, None).unwrap()
        };
        assert!(check(2470.0).stable_scale_max.unwrap() >= MARGIN_GAIN_SCALE);
        let at_edge = check(6260.0);
        assert!(at_edge.stable && at_edge.stable_scale_max.unwrap() < 1.01, "{:?}", at_edge.stable_scale_max);
        // what docs/src/tuning.md says of the edge: an almost undamped mode at 1 kHz
        let undamped =
            at_edge.modes.iter().find(|m| m.damping_ratio.is_some_and(|z| z < 0.01)).expect("a mode, ζ < 0.01");
        assert!((undamped.frequency_hz.unwrap() - 1000.0).abs() < 5.0, "{:?}", undamped.frequency_hz);
    }

    #[test]
    fn several_keys_are_moved_together_and_a_stable_request_reaches_all_the_way() {
        let base = Scenario::default();
        let both = changes_of(&base, &[("controller.circ.k1", 20_000.0), ("controller.circ.k2", 6000.0)]);
        // the figures docs/src/tuning.md gives for the default scenario
        assert_eq!(
            how_far(&base, &both),
            "moved together, up to 2 % of the way (controller.circ.k1 1800 → 2180, controller.circ.k2 600 → 713) \
             keeps a 6 dB gain margin, and 15 % of the way (controller.circ.k1 1800 → 4620, controller.circ.k2 600 → 1430) \
             is the edge of stability"
        );
        let mild = changes_of(&base, &[("controller.circ.k1", 2000.0)]);
        assert_eq!(reach(&base, &mild, Criterion::Stable), Reach::Until(1.0));
        assert_eq!(reach(&base, &mild, Criterion::Margin), Reach::Until(1.0));
    }

    #[test]
    fn gains_running_unstable_or_without_margin_already_are_said_so() {
        let mut base = Scenario::default();
        let period_s = base.timing.period_s();
        base.controller =
            hil_controller::tune::tuned(&base.controller, period_s, [("controller.circ.k1", 20_000.0)]).unwrap().0;
        let changes = changes_of(&base, &[("controller.circ.k1", 30_000.0)]);
        assert_eq!(reach(&base, &changes, Criterion::Stable), Reach::NotNow);
        assert_eq!(how_far(&base, &changes), "the gains running now are predicted unstable too");
        base.controller =
            hil_controller::tune::tuned(&base.controller, period_s, [("controller.circ.k1", 5000.0)]).unwrap().0;
        let said = how_far(&base, &changes_of(&base, &[("controller.circ.k1", 30_000.0)]));
        assert!(
            said.ends_with(
                "is the edge of stability, and the gains running now have less than a 6 dB gain margin already"
            ),
            "{said}"
        );
    }

    #[test]
    fn figures_are_rounded_toward_the_running_value() {
        assert_eq!(toward(13_456.7, 1800.0), 13_400.0);
        assert_eq!(toward(1_234.5, 20_000.0), 1_240.0);
        assert_eq!(toward(0.012_345, 0.0), 0.0123);
        assert_eq!(toward(-0.012_345, 0.0), -0.0123);
        assert_eq!(toward(1801.5, 1801.0), 1801.0, "not rounded past the running value");
    }
}
