//! `hil replay DIR`: a record fed back through the stack's own cores, compared bit for bit.
//!
//! Open loop (the default), the recorded sensor samples and setpoints go through the
//! controller's cycle core ([`ControllerCycle`], the code the controller process runs) in
//! the order the controller took them, and every replayed command is compared with the
//! recorded one: for the recorded law and gains they are the same bits (a refactored law
//! replays yesterday's records and is shown "identical", or the first tick and field that
//! differ). With `--controller` or `--set` it is a what-if: the commands another law or
//! other gains would have given on the same measurements, the largest |Δu| and where, with
//! a figure. Only measurements are read, so records of any plant backend replay.
//!
//! `--closed-loop` re-simulates the recorded scenario in lockstep in process ([`Sim`], the
//! loop the processes run) and compares every sample of every tick: a lockstep record is
//! the same bits; a real-time one the same up to its first deadline miss (where the held
//! command makes the plant diverge), which is named with its cause. The record's params.csv
//! changes are applied at their ticks: `controller.*` to the controller (both ways),
//! `trajectory.*` to the re-simulated trajectory (open loop reads the recorded setpoints).
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use hil_controller::ControllerCycle;
use hil_interfaces::{plant_status, sensor_status, Command, PlantState, SensorSample, Setpoint};
use hil_logger::{TicksRow, RUN_MCAP, TICKS_CSV};
use hil_scenario::{Mode, Scenario};
use hil_sim::{Sim, SimConfig};
use serde_json::Value;

use crate::exit::{invalid, ExitStatus};
use crate::report::{self, Series};

/// `hil replay` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run's output folder (its scenario.toml and run.mcap, or ticks.csv).
    pub dir: PathBuf,
    /// Re-simulate the recorded scenario in lockstep and compare every sample of every tick
    /// (default: open loop, the recorded measurements through the controller).
    #[arg(long)]
    pub closed_loop: bool,
    /// Read the record from ticks.csv instead of run.mcap.
    #[arg(long)]
    pub from_csv: bool,
    /// What-if: this law (`controller.kind`) on the recorded measurements.
    #[arg(long, value_name = "KIND")]
    pub controller: Option<String>,
    /// What-if: override one value of the recorded scenario, as `hil run --set`
    /// (e.g. `controller.circ.k1=400`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Where the what-if's figures go (default: DIR/replay.html).
    #[arg(long, value_name = "FILE.html")]
    pub plot: Option<PathBuf>,
}

/// What the record holds of one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Recorded {
    /// Sensor sample k.
    pub sensor: Option<SensorSample>,
    /// Setpoint k.
    pub setpoint: Option<Setpoint>,
    /// Command k, if the controller answered sample k.
    pub command: Option<Command>,
    /// The plant's state of tick k.
    pub state: Option<PlantState>,
    /// Sensor k published → command k received by the plant (µs).
    pub loop_latency_us: Option<f64>,
    /// The plant woke after t_k (µs, real time).
    pub wake_lateness_us: Option<f64>,
}

impl Recorded {
    /// The plant held command k−1 over tick k.
    pub fn deadline_miss(&self) -> bool {
        self.state.is_some_and(|s| s.status & plant_status::DEADLINE_MISS != 0)
    }
}

/// One field that differs between the record and the replay.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// The tick.
    pub tick: u64,
    /// `topic.field`, e.g. `command.valve_voltage_v`.
    pub field: String,
    /// The recorded value (`None`: not in the record).
    pub recorded: Option<f64>,
    /// The replayed value (`None`: not produced by the replay).
    pub replayed: Option<f64>,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = |x: Option<f64>| x.map_or("none".to_string(), |x| format!("{x:e}"));
        write!(f, "tick {} {}: recorded {}, replayed {}", self.tick, self.field, v(self.recorded), v(self.replayed))
    }
}

/// The same bits, or both NaN (a NaN's payload is not recorded).
fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// The first field of `fields` (`name`, recorded, replayed) that differs at `tick`.
fn first_difference(tick: u64, topic: &str, fields: &[(&str, f64, f64)]) -> Option<Difference> {
    fields.iter().find(|(_, a, b)| !same(*a, *b)).map(|(name, a, b)| Difference {
        tick,
        field: format!("{topic}.{name}"),
        recorded: Some(*a),
        replayed: Some(*b),
    })
}

/// The open-loop replay of `record` through a controller of scenario `s`: every tick whose
/// command is recorded is answered again, from its recorded sample and setpoint, in tick
/// order (a sample the controller skipped never reached its law, so it is not fed either).
pub fn open_loop(s: &Scenario, record: &[Recorded], tunes: &[Tune]) -> anyhow::Result<Vec<(u64, Command)>> {
    let mut cycle = ControllerCycle::new(&s.controller, &s.model, s.timing.period_s())
        .with_input_limits(hil_controller_node::input_limits(s));
    let mut out = Vec::with_capacity(record.len());
    let mut due = Due::new(tunes);
    for (k, r) in record.iter().enumerate() {
        if r.command.is_none() {
            continue;
        }
        if let Some(p) = due.at(k as u64) {
            cycle.retune(Some(k as u64), p).map_err(|e| anyhow::anyhow!("tick {k}: recorded change refused: {e:?}"))?;
        }
        let (Some(sample), Some(setpoint)) = (r.sensor, r.setpoint) else {
            let missing = if r.sensor.is_none() { "sensor sample" } else { "setpoint" };
            return Err(invalid(format!(
                "tick {k}: the record has command {k} but not its {missing} (the logger lost it): cannot replay"
            )));
        };
        cycle.on_setpoint(setpoint);
        cycle.on_sensor(sample, 0);
        let c = cycle.answer().expect("sample and setpoint of the same tick are answered");
        out.push((k as u64, c));
    }
    Ok(out)
}

/// The first recorded command the replay does not give bit for bit (voltage, then status).
pub fn compare_commands(record: &[Recorded], replayed: &[(u64, Command)]) -> Option<Difference> {
    replayed.iter().find_map(|(k, c)| {
        let r = record[*k as usize].command.expect("replayed ticks have a recorded command");
        first_difference(
            *k,
            "command",
            &[("valve_voltage_v", r.valve_voltage_v, c.valve_voltage_v), ("status", r.status as f64, c.status as f64)],
        )
    })
}

/// The largest |Δu| of a what-if (replayed − recorded): (tick, Δu), and the RMS of Δu.
pub fn largest_change(record: &[Recorded], replayed: &[(u64, Command)]) -> Option<((u64, f64), f64)> {
    let mut max: Option<(u64, f64)> = None;
    let mut sq = 0.0;
    for (k, c) in replayed {
        let du = c.valve_voltage_v - record[*k as usize].command?.valve_voltage_v;
        sq += du * du;
        if max.is_none_or(|(_, m)| du.abs() > m.abs()) {
            max = Some((*k, du));
        }
    }
    max.map(|m| (m, (sq / replayed.len() as f64).sqrt()))
}

/// The fields compared in closed loop, tick k of the record against the re-simulation:
/// every value of every sample, not the host-time stamps.
fn compare_tick(k: u64, r: &Recorded, sim: &hil_sim::SimSamples) -> Option<Difference> {
    let missing = |field: &str, replayed: f64| {
        Some(Difference { tick: k, field: field.into(), recorded: None, replayed: Some(replayed) })
    };
    let (s, d, c, p) = (&sim.sensor, &sim.setpoint, &sim.command, &sim.state);
    match r.sensor {
        Some(x) => first_difference(
            k,
            "sensor",
            &[
                ("position_m", x.position_m, s.position_m),
                ("p1_pa", x.p1_pa, s.p1_pa),
                ("p2_pa", x.p2_pa, s.p2_pa),
                // only a valid velocity is a reading (ticks.csv keeps no other)
                ("velocity_m_per_s", valid_velocity(&x), valid_velocity(s)),
                ("status", x.status as f64, s.status as f64),
            ],
        ),
        None => missing("sensor.position_m", s.position_m),
    }
    .or_else(|| match r.setpoint {
        Some(x) => first_difference(
            k,
            "setpoint",
            &[
                ("position_m", x.position_m, d.position_m),
                ("velocity_m_per_s", x.velocity_m_per_s, d.velocity_m_per_s),
                ("acceleration_m_per_s2", x.acceleration_m_per_s2, d.acceleration_m_per_s2),
                ("jerk_m_per_s3", x.jerk_m_per_s3, d.jerk_m_per_s3),
            ],
        ),
        None => missing("setpoint.position_m", d.position_m),
    })
    .or_else(|| {
        // a tick the controller skipped has no command in the record
        r.command.and_then(|x| {
            first_difference(
                k,
                "command",
                &[
                    ("valve_voltage_v", x.valve_voltage_v, c.valve_voltage_v),
                    ("status", x.status as f64, c.status as f64),
                ],
            )
        })
    })
    .or_else(|| match r.state {
        Some(x) => first_difference(
            k,
            "plant_state",
            &[
                ("applied_voltage_v", x.applied_voltage_v, p.applied_voltage_v),
                ("position_m", x.position_m, p.position_m),
                ("velocity_m_per_s", x.velocity_m_per_s, p.velocity_m_per_s),
                ("p1_pa", x.p1_pa, p.p1_pa),
                ("p2_pa", x.p2_pa, p.p2_pa),
                ("status", x.status as f64, p.status as f64),
            ],
        ),
        None => missing("plant_state.position_m", p.position_m),
    })
}

fn valid_velocity(s: &SensorSample) -> f64 {
    if s.status & sensor_status::VELOCITY_VALID != 0 {
        s.velocity_m_per_s
    } else {
        0.0
    }
}

/// How a closed-loop replay ended.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoop {
    /// Ticks compared.
    pub ticks: u64,
    /// The first difference, if any.
    pub difference: Option<Difference>,
    /// The record's first deadline miss, if any.
    pub first_miss: Option<u64>,
    /// How the re-simulation ended at the last tick compared, if it ended there.
    pub end: Option<hil_interfaces::EndReason>,
}

/// Re-simulates `s` in lockstep over the recorded ticks and compares tick by tick, up to the
/// first difference (after it the two loops are different runs), with the recorded
/// controller changes `tunes` and trajectory changes `moves` (checked by
/// [`recorded_trajectory_tunes`], so the simulated trajectory takes each at its tick).
pub fn closed_loop(s: &Scenario, record: &[Recorded], tunes: &[Tune], moves: &[TrajectoryTune]) -> ClosedLoop {
    let mut lockstep = s.clone();
    lockstep.run.mode = Mode::Lockstep;
    let mut sim = Sim::new(SimConfig::from(&lockstep)).with_input_limits(hil_controller_node::input_limits(s));
    let first_miss = record.iter().position(Recorded::deadline_miss).map(|k| k as u64);
    let (mut ticks, mut end) = (0, None);
    let mut due = Due::new(tunes);
    for (k, r) in record.iter().enumerate() {
        let k = k as u64;
        if let Some(p) = due.at(k) {
            sim.retune(Some(k), p).expect("one change per tick, the same law, ahead of the loop");
        }
        for m in moves.iter().filter(|m| m.tick == k) {
            match &m.change {
                TrajectoryChange::Retune(p) => {
                    sim.retune_trajectory(p, k).expect("checked in order by recorded_trajectory_tunes");
                }
                TrajectoryChange::Retarget(r) => {
                    // the limits are checked against the motion of this tick: the record's
                    // was accepted, so a refusal here means the motions differ already
                    if let Err(why) = sim.retarget_trajectory(r, k) {
                        let field = format!("trajectory.target_m (the recorded retarget is refused here: {why})");
                        let d = Difference { tick: k, field, recorded: Some(r.position_m), replayed: None };
                        return ClosedLoop { ticks, difference: Some(d), first_miss, end: None };
                    }
                }
            }
        }
        let (tick, samples) = sim.step_samples();
        ticks += 1;
        if let Some(d) = compare_tick(k, r, &samples) {
            return ClosedLoop { ticks, difference: Some(d), first_miss, end: None };
        }
        if tick.end.is_some() && k + 1 < record.len() as u64 {
            let d = Difference { tick: k, field: "end of run".into(), recorded: None, replayed: Some(k as f64) };
            return ClosedLoop { ticks, difference: Some(d), first_miss, end: tick.end };
        }
        end = tick.end;
    }
    ClosedLoop { ticks, difference: None, first_miss, end }
}

/// Why tick `k` of the record missed its deadline, in words.
pub fn miss_cause(k: u64, r: &Recorded, io_delay_us: f64) -> String {
    let status = r.state.map_or(0, |s| s.status);
    if status & plant_status::NO_READING != 0 {
        format!("tick {k}: the DAQ bridge had no reading (a device frame lost or late)")
    } else if status & plant_status::PLANT_LATE != 0 {
        let late = r.wake_lateness_us.map_or(String::new(), |w| format!(" (woke {w:.1} µs after t_k)"));
        format!("tick {k}: the plant itself published sensor {k} after t_k + τ_io{late}")
    } else if r.command.is_none() {
        format!("tick {k}: the controller never answered sample {k} (it skipped it)")
    } else {
        let mut why = Vec::new();
        if let Some(w) = r.wake_lateness_us {
            why.push(format!("the plant woke {w:.1} µs after t_k"));
        }
        if let Some(l) = r.loop_latency_us {
            why.push(format!("loop latency {l:.1} µs"));
        }
        let why = if why.is_empty() { String::new() } else { format!(" ({})", why.join(", ")) };
        format!(
            "tick {k}: command {k} was not at the plant by t_k + τ_io = {io_delay_us} µs{why}; command {} was held",
            k.saturating_sub(1)
        )
    }
}

/// A recorded parameter change: from `tick` on, the controller ran with `params`.
#[derive(Debug, Clone, PartialEq)]
pub struct Tune {
    /// The first tick computed with `params`.
    pub tick: u64,
    /// The whole parameters from then on.
    pub params: hil_controller::ControllerParams,
}

/// The recorded changes in tick order, taken one by one as their tick comes.
struct Due<'a> {
    tunes: &'a [Tune],
}

impl<'a> Due<'a> {
    fn new(tunes: &'a [Tune]) -> Self {
        Self { tunes }
    }

    /// The newest change due by tick `k` and not yet taken (the parameters are cumulative,
    /// so of several due at once the last holds).
    fn at(&mut self, k: u64) -> Option<hil_controller::ControllerParams> {
        let n = self.tunes.iter().take_while(|t| t.tick <= k).count();
        let p = self.tunes[..n].last().map(|t| t.params);
        self.tunes = &self.tunes[n..];
        p
    }
}

/// A recorded trajectory change from `tick` on.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryTune {
    /// The first tick of the change.
    pub tick: u64,
    /// What changed.
    pub change: TrajectoryChange,
}

/// What a recorded trajectory change did.
#[derive(Debug, Clone, PartialEq)]
pub enum TrajectoryChange {
    /// An arctan-sine or sine: the whole parameters from then on, over the change's blend
    /// ([`hil_trajectory::Generator::retune`]).
    Retune(hil_trajectory::TrajectoryParams),
    /// A Ruckig profile moved to a new target (and limits) from the motion at that tick
    /// ([`hil_trajectory::Generator::retarget`]).
    Retarget(hil_trajectory::Retarget),
}

/// The record's params.csv rows (none without one), and its path.
fn recorded_changes(dir: &Path) -> anyhow::Result<(PathBuf, Vec<hil_logger::params::ParamChange>)> {
    let path = dir.join(hil_logger::params::PARAMS_CSV);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((path, Vec::new())),
        Err(e) => return Err(invalid(format!("{}: {e}", path.display()))),
    };
    let changes = hil_logger::params::parse(&text).map_err(|e| invalid(format!("{}: {e}", path.display())))?;
    Ok((path, changes))
}

/// After a difference: a record without params.csv applies no on-line change, so a run
/// tuned or retargeted whose params.csv is gone differs at the change's tick.
fn note_no_params(dir: &Path) {
    if !dir.join(hil_logger::params::PARAMS_CSV).exists() {
        println!(
            "note: {} has no {}: if the run was changed while it ran (hil tune, hil target), those changes are not applied",
            dir.display(),
            hil_logger::params::PARAMS_CSV
        );
    }
}

/// Whether a params.csv key is the trajectory's.
fn is_trajectory_key(key: &str) -> bool {
    key.starts_with("trajectory.")
}

/// The `trajectory.*` changes of the record's params.csv, each checked as the trajectory
/// process checked it (the keys, the values, a change after the previous one's blend): an
/// arctan-sine's or sine's as whole parameters from `s`'s on, a Ruckig profile's as the
/// retargets (the limits a row leaves out kept from the motion before). What it applied, so
/// a tuned or retargeted record re-simulates bit for bit.
pub fn recorded_trajectory_tunes(dir: &Path, s: &Scenario) -> anyhow::Result<Vec<TrajectoryTune>> {
    let (path, changes) = recorded_changes(dir)?;
    let changes: Vec<_> = changes.into_iter().filter(|c| is_trajectory_key(&c.key)).collect();
    let (bounds, period_s) = (s.motion_bounds(), s.timing.period_s());
    let mut generator = hil_trajectory::Generator::new(&s.trajectory, period_s, &bounds);
    let mut params = s.trajectory.clone();
    let mut limits = match &s.trajectory {
        hil_trajectory::TrajectoryParams::Ruckig(r) => Some(r.limits()),
        _ => None,
    };
    let mut out = Vec::new();
    for (tick, entries) in hil_logger::params::by_tick(&changes) {
        let bad = |e: String| invalid(format!("{}: tick {tick}: {e}", path.display()));
        let change = match limits.as_mut() {
            Some(now) => {
                let r = hil_trajectory::tune::retargeted(*now, &bounds, entries).map_err(bad)?;
                *now = r.limits.unwrap_or(*now);
                TrajectoryChange::Retarget(r)
            }
            None => {
                params = hil_trajectory::tune::tuned(&params, &bounds, period_s, entries).map_err(bad)?.0;
                generator.retune(&params, tick).map_err(|e| bad(e.to_string()))?;
                TrajectoryChange::Retune(params.clone())
            }
        };
        out.push(TrajectoryTune { tick, change });
    }
    Ok(out)
}

/// The `controller.*` changes of the record's params.csv (none without one) as whole
/// parameters from `s`'s on: what the controller applied, so a tuned record replays bit
/// for bit.
pub fn recorded_tunes(dir: &Path, s: &Scenario) -> anyhow::Result<Vec<Tune>> {
    let (path, changes) = recorded_changes(dir)?;
    let changes: Vec<_> = changes.into_iter().filter(|c| !is_trajectory_key(&c.key)).collect();
    let mut params = s.controller;
    let mut out = Vec::new();
    for (tick, entries) in hil_logger::params::by_tick(&changes) {
        params = hil_controller::tune::tuned(&params, s.timing.period_s(), entries)
            .map_err(|e| invalid(format!("{}: tick {tick}: {e}", path.display())))?
            .0;
        out.push(Tune { tick, params });
    }
    Ok(out)
}

// ---- reading a record ----

/// The scenario a record was made with, with the what-if's changes.
fn scenario(dir: &Path, controller: Option<&str>, set: &[String]) -> anyhow::Result<Scenario> {
    let path = dir.join("scenario.toml");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| invalid(format!("{}: {e} (not a run folder of `hil run`?)", path.display())))?;
    let mut sets = set.to_vec();
    if let Some(k) = controller {
        sets.push(format!("controller.kind=\"{k}\""));
    }
    Scenario::load_text(Some((&text, &path.display().to_string())), &sets).map_err(|e| invalid(e.to_string()))
}

/// A number of a decoded message; `null` is the JSON encoding's NaN.
fn num(m: &Value, key: &str) -> anyhow::Result<f64> {
    match m.get(key) {
        Some(Value::Null) => Ok(f64::NAN),
        Some(v) => v.as_f64().with_context(|| format!("field {key} is not a number")),
        None => anyhow::bail!("field {key} missing"),
    }
}

fn uint(m: &Value, key: &str) -> anyhow::Result<u64> {
    m.get(key).and_then(Value::as_u64).with_context(|| format!("field {key} missing or not an integer"))
}

/// The record of `run.mcap`, by tick. A file without its index (its writer was killed) is
/// refused: the record is partial.
pub fn read_mcap(dir: &Path) -> anyhow::Result<Vec<Recorded>> {
    let path = dir.join(RUN_MCAP);
    let bytes = std::fs::read(&path).map_err(|e| {
        invalid(format!("{}: {e} (a record without run.mcap replays from ticks.csv: --from-csv)", path.display()))
    })?;
    match mcap::Summary::read(&bytes) {
        Ok(Some(_)) => {}
        _ => {
            return Err(invalid(format!(
                "{}: no index at its end (the logger was killed): the record is partial; `hil summarize {}` repairs it",
                path.display(),
                dir.display()
            )))
        }
    }
    let mut by_tick: BTreeMap<u64, Recorded> = BTreeMap::new();
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| invalid(format!("{}: {e}", path.display())))?;
    for m in stream {
        let m = m.map_err(|e| invalid(format!("{}: {e}", path.display())))?;
        let topic = m.channel.topic.as_str();
        if !matches!(topic, "/hil/sensor" | "/hil/setpoint" | "/hil/command" | "/hil/plant_state" | "/hil/ticks") {
            continue;
        }
        let schema = m.channel.schema.as_ref().map_or(&[][..], |s| &s.data[..]);
        let v = hil_logger::read_message(&m.channel.message_encoding, schema, &m.data)
            .map_err(|e| invalid(format!("{}: a {topic} message: {e}", path.display())))?;
        let r = decode(topic, &v).map_err(|e| invalid(format!("{}: a {topic} message: {e:#}", path.display())))?;
        let slot = by_tick.entry(uint(&v, "tick").map_err(|e| invalid(format!("{topic}: {e}")))?).or_default();
        match r {
            Decoded::Sensor(x) => slot.sensor = Some(x),
            Decoded::Setpoint(x) => slot.setpoint = Some(x),
            Decoded::Command(x) => slot.command = Some(x),
            Decoded::State(x) => slot.state = Some(x),
            Decoded::Figures { loop_latency_us, wake_lateness_us } => {
                slot.loop_latency_us = loop_latency_us;
                slot.wake_lateness_us = wake_lateness_us;
            }
        }
    }
    Ok(dense(by_tick))
}

enum Decoded {
    Sensor(SensorSample),
    Setpoint(Setpoint),
    Command(Command),
    State(PlantState),
    Figures { loop_latency_us: Option<f64>, wake_lateness_us: Option<f64> },
}

fn decode(topic: &str, v: &Value) -> anyhow::Result<Decoded> {
    let tick = uint(v, "tick")?;
    Ok(match topic {
        "/hil/sensor" => Decoded::Sensor(SensorSample {
            tick,
            sample_time_ns: uint(v, "sample_time_ns")?,
            position_m: num(v, "position_m")?,
            p1_pa: num(v, "p1_pa")?,
            p2_pa: num(v, "p2_pa")?,
            velocity_m_per_s: num(v, "velocity_m_per_s")?,
            status: uint(v, "status")? as u32,
            spin_us: 0,
            published_mono_ns: uint(v, "published_mono_ns")?,
        }),
        "/hil/setpoint" => Decoded::Setpoint(Setpoint {
            tick,
            sample_time_ns: uint(v, "sample_time_ns")?,
            position_m: num(v, "position_m")?,
            velocity_m_per_s: num(v, "velocity_m_per_s")?,
            acceleration_m_per_s2: num(v, "acceleration_m_per_s2")?,
            jerk_m_per_s3: num(v, "jerk_m_per_s3")?,
            status: uint(v, "status")? as u32,
            reserved: 0,
            published_mono_ns: uint(v, "published_mono_ns")?,
        }),
        "/hil/command" => Decoded::Command(Command {
            tick,
            valve_voltage_v: num(v, "valve_voltage_v")?,
            status: uint(v, "status")? as u32,
            spin_us: 0,
            compute_ns: uint(v, "compute_ns")?,
            sensor_received_mono_ns: uint(v, "sensor_received_mono_ns")?,
            published_mono_ns: uint(v, "published_mono_ns")?,
        }),
        "/hil/plant_state" => Decoded::State(PlantState {
            tick,
            sample_time_ns: uint(v, "sample_time_ns")?,
            position_m: num(v, "position_m")?,
            velocity_m_per_s: num(v, "velocity_m_per_s")?,
            p1_pa: num(v, "p1_pa")?,
            p2_pa: num(v, "p2_pa")?,
            applied_voltage_v: num(v, "applied_voltage_v")?,
            status: uint(v, "status")? as u32,
            ..Default::default()
        }),
        _ => {
            let some = |x: f64| Some(x).filter(|x| !x.is_nan());
            Decoded::Figures {
                loop_latency_us: some(num(v, "loop_latency_us")?),
                wake_lateness_us: some(num(v, "wake_lateness_us")?),
            }
        }
    })
}

/// Ticks 0… up to the last one the plant recorded (setpoints published ahead of the end
/// are not ticks of the run).
fn dense(by_tick: BTreeMap<u64, Recorded>) -> Vec<Recorded> {
    let end = by_tick.iter().rev().find(|(_, r)| r.state.is_some() || r.sensor.is_some()).map_or(0, |(k, _)| k + 1);
    (0..end).map(|k| by_tick.get(&k).copied().unwrap_or_default()).collect()
}

/// The record of `ticks.csv`, by tick. A torn last line (the logger killed mid-write) is
/// refused: the record is partial.
pub fn read_csv(dir: &Path) -> anyhow::Result<Vec<Recorded>> {
    let path = dir.join(TICKS_CSV);
    let text = std::fs::read(&path).map_err(|e| invalid(format!("{}: {e}", path.display())))?;
    if !text.is_empty() && !text.ends_with(b"\n") {
        return Err(invalid(format!(
            "{}: its last line is torn (the logger was killed mid-write): the record is partial",
            path.display()
        )));
    }
    let mut by_tick = BTreeMap::new();
    for (i, row) in csv::Reader::from_reader(&text[..]).deserialize::<TicksRow>().enumerate() {
        let row = row.map_err(|e| invalid(format!("{} line {}: {e}", path.display(), i + 2)))?;
        by_tick.insert(row.tick, of_row(&row));
    }
    Ok(dense(by_tick))
}

/// A row of `ticks.csv` as the samples it was joined from (the values the cores use).
fn of_row(r: &TicksRow) -> Recorded {
    let k = r.tick;
    let sensor = r.x_meas_m.map(|x| SensorSample {
        tick: k,
        position_m: x,
        p1_pa: r.p1_pa.unwrap_or(f64::NAN),
        p2_pa: r.p2_pa.unwrap_or(f64::NAN),
        velocity_m_per_s: r.v_meas_m_per_s.unwrap_or(0.0),
        status: r.sensor_status.unwrap_or(0),
        ..Default::default()
    });
    let setpoint = r.x_d_m.map(|x| Setpoint {
        tick: k,
        position_m: x,
        velocity_m_per_s: r.v_d_m_per_s.unwrap_or(f64::NAN),
        acceleration_m_per_s2: r.a_d_m_per_s2.unwrap_or(f64::NAN),
        jerk_m_per_s3: r.j_d_m_per_s3.unwrap_or(f64::NAN),
        ..Default::default()
    });
    let command = r.u_v.map(|u| Command {
        tick: k,
        valve_voltage_v: u,
        status: r.command_status.unwrap_or(0),
        ..Default::default()
    });
    let state = r.x_m.map(|x| PlantState {
        tick: k,
        position_m: x,
        velocity_m_per_s: r.v_m_per_s.unwrap_or(f64::NAN),
        p1_pa: r.p1_true_pa.unwrap_or(f64::NAN),
        p2_pa: r.p2_true_pa.unwrap_or(f64::NAN),
        applied_voltage_v: r.u_applied_v.unwrap_or(f64::NAN),
        status: r.plant_status.unwrap_or(0),
        ..Default::default()
    });
    Recorded {
        sensor,
        setpoint,
        command,
        state,
        loop_latency_us: r.loop_latency_us,
        wake_lateness_us: r.wake_lateness_us,
    }
}

// ---- the command ----

/// `hil replay`: 0 identical (or a what-if done, or a real-time record identical up to its
/// first deadline miss), 3 the replay differs from the record, 2 a record or option refused.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let what_if = a.controller.is_some() || !a.set.is_empty();
    if a.closed_loop && what_if {
        return Err(invalid(
            "--controller/--set with --closed-loop: a what-if replays the recorded measurements (open loop); \
             for another law's closed loop run the scenario with `hil run --set`",
        ));
    }
    if a.plot.is_some() && !what_if {
        return Err(invalid("--plot: figures are drawn for a what-if (--controller or --set)"));
    }
    let recorded = scenario(&a.dir, None, &[])?;
    let s = if what_if { scenario(&a.dir, a.controller.as_deref(), &a.set)? } else { recorded.clone() };
    let (record, source) = if a.from_csv { (read_csv(&a.dir)?, TICKS_CSV) } else { (read_mcap(&a.dir)?, RUN_MCAP) };
    if record.is_empty() {
        return Err(invalid(format!("{}: no ticks recorded", a.dir.join(source).display())));
    }
    let tunes = recorded_tunes(&a.dir, &recorded)?;
    let moves = recorded_trajectory_tunes(&a.dir, &recorded)?;
    if !tunes.is_empty() || !moves.is_empty() {
        let mut at: Vec<u64> = tunes.iter().map(|t| t.tick).chain(moves.iter().map(|m| m.tick)).collect();
        at.sort_unstable();
        at.dedup();
        let ticks: Vec<String> = at.iter().map(u64::to_string).collect();
        if what_if {
            println!("note: the recorded parameter changes (ticks {}) are not applied to a what-if", ticks.join(", "));
        } else {
            println!("applying the recorded parameter changes at ticks {}", ticks.join(", "));
        }
    }
    if a.closed_loop {
        closed_loop_report(&a.dir, &s, &record, source, &tunes, &moves)
    } else if what_if {
        what_if_report(a, &recorded, &s, &record, source)
    } else {
        if let Some(n) = lost_inputs(&a.dir).filter(|n| *n > 0) {
            return Err(invalid(format!(
                "{}: the logger lost {n} sensor samples, setpoints or commands of this run, so which ticks the controller answered is not known and its commands cannot be \
                 checked bit for bit (a what-if, --controller or --set, still replays it)",
                a.dir.join("summary.json").display()
            )));
        }
        let replayed = open_loop(&s, &record, &tunes)?;
        let law = s.controller.kind.key();
        match compare_commands(&record, &replayed) {
            None => {
                let skipped = record.len() - replayed.len();
                println!(
                    "identical: {} commands of {law} over ticks 0–{} replayed from {source} bit for bit{}",
                    replayed.len(),
                    record.len() - 1,
                    if skipped > 0 {
                        format!(" ({skipped} ticks without a command: skipped by the controller)")
                    } else {
                        String::new()
                    }
                );
                Ok(ExitCode::SUCCESS)
            }
            Some(d) => {
                println!("differs: {d} ({law}, open loop from {source})");
                note_no_params(&a.dir);
                Ok(ExitStatus::Fault.into())
            }
        }
    }
}

/// The sensor samples, setpoints and commands the logger lost (`summary.json`), if known.
fn lost_inputs(dir: &Path) -> Option<u64> {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).ok()?).ok()?;
    let samples = v.get("samples")?;
    Some(["sensor", "setpoint", "command"].iter().filter_map(|t| samples.get(t)?.get("lost")?.as_u64()).sum())
}

/// The end reason of the record's `summary.json`, if it has one.
fn recorded_end(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("summary.json")).ok()?;
    let v: Value = serde_json::from_str(&text).ok()?;
    v.get("end_reason")?.as_str().map(String::from)
}

/// Why the loop of `s` cannot be re-simulated in process, if it cannot: the in-process
/// plant is the emulated cylinder with SI readings, which a real rig, or a device whose
/// counts the bridge calibrates, is not.
fn not_resimulable(s: &Scenario) -> Option<&'static str> {
    let udp = s.plant.io.udp()?;
    if !udp.emulated() {
        Some("this record's plant was a DAQ bridge to a device (plant.io = \"udp\"), which cannot be re-simulated")
    } else if udp.encoding == hil_scenario::device::Encoding::Counts {
        Some("this record's readings are the bridge's calibration of the device's counts (plant.io.encoding = \"counts\"), which the in-process plant does not model")
    } else {
        None
    }
}

fn closed_loop_report(
    dir: &Path,
    s: &Scenario,
    record: &[Recorded],
    source: &str,
    tunes: &[Tune],
    moves: &[TrajectoryTune],
) -> anyhow::Result<ExitCode> {
    if let Some(why) = not_resimulable(s) {
        return Err(invalid(format!("--closed-loop: {why}; replay it open loop (without --closed-loop)")));
    }
    let c = closed_loop(s, record, tunes, moves);
    let mode = s.run.mode.as_str();
    match (&c.difference, c.first_miss) {
        (None, _) => {
            let last = c.ticks - 1;
            let sim_end = c.end.map(|r| r.key());
            // a run cut short by its user, or whose logger died, ends where its record does
            let same_end = |r: &str| match r {
                "interrupted" | "partial" => true,
                // the scenario's last tick is the run's end, not a step of the loop
                "completed" => sim_end.is_none() && c.ticks == s.ticks(),
                r => sim_end == Some(r),
            };
            match recorded_end(dir) {
                Some(r) if !same_end(&r) => {
                    let resim = sim_end.map_or("goes on".to_string(), |e| format!("ends {e}"));
                    println!("differs: tick {last} end of run: recorded {r}, the re-simulation {resim} ({mode} record, {source})");
                    return Ok(ExitStatus::Fault.into());
                }
                _ => {}
            }
            let ended = sim_end.map_or(String::new(), |e| format!(", both ending {e} at tick {last}"));
            println!(
                "identical: {} ticks of the {mode} record re-simulated in lockstep bit for bit ({source}){ended}",
                c.ticks
            );
            Ok(ExitCode::SUCCESS)
        }
        (Some(d), Some(m)) if s.run.mode == Mode::Realtime && m <= d.tick => {
            println!("identical up to the first deadline miss: ticks 0–{} bit for bit ({source})", m.saturating_sub(1));
            println!("diverges at {d}");
            println!("cause: deadline miss at {}", miss_cause(m, &record[m as usize], s.timing.io_delay_us as f64));
            Ok(ExitCode::SUCCESS)
        }
        (Some(d), _) => {
            println!("differs: {d} ({mode} record re-simulated in lockstep, {source}; no deadline miss before it)");
            note_no_params(dir);
            if d.field.starts_with("setpoint.") {
                println!(
                    "note: a setpoint differs first: the re-simulated trajectory is the scenario's with the \
                     changes of params.csv; a change missing from it (a record from before contract 5, whose \
                     `hil target` retargets were not recorded) shows here; the open-loop replay uses the \
                     recorded setpoints"
                );
            }
            Ok(ExitStatus::Fault.into())
        }
    }
}

fn what_if_report(
    a: &Args,
    recorded: &Scenario,
    s: &Scenario,
    record: &[Recorded],
    source: &str,
) -> anyhow::Result<ExitCode> {
    let replayed = open_loop(s, record, &[])?;
    if let Some(n) = lost_inputs(&a.dir).filter(|n| *n > 0) {
        eprintln!("warning: the logger lost {n} sensor samples, setpoints or commands of this run: the ticks around them replay approximately");
    }
    let (law0, law) = (recorded.controller.kind.key(), s.controller.kind.key());
    let period_s = s.timing.period_s();
    let plot = a.plot.clone().unwrap_or_else(|| a.dir.join("replay.html"));
    let Some(((k, du), rms)) = largest_change(record, &replayed) else {
        return Err(invalid(format!("{}: no command recorded", a.dir.join(source).display())));
    };
    let changed = replayed
        .iter()
        .filter(|(k, c)| !same(c.valve_voltage_v, record[*k as usize].command.map_or(f64::NAN, |r| r.valve_voltage_v)))
        .count();
    let t = |k: u64| k as f64 * period_s;
    let rec_u: Vec<(f64, f64)> =
        replayed.iter().filter_map(|(k, _)| record[*k as usize].command.map(|c| (t(*k), c.valve_voltage_v))).collect();
    let new_u: Vec<(f64, f64)> = replayed.iter().map(|(k, c)| (t(*k), c.valve_voltage_v)).collect();
    let delta: Vec<(f64, f64)> = rec_u.iter().zip(&new_u).map(|(r, n)| (r.0, n.1 - r.1)).collect();
    let what = what_if_name(a);
    let figures = [
        report::line_chart(
            "Control input: recorded and what-if",
            "t [s]",
            "u [V]",
            &[
                Series { name: format!("recorded ({law0})"), points: report::decimate(rec_u, 1500) },
                Series { name: format!("what-if ({law}{what})"), points: report::decimate(new_u, 1500) },
            ],
        )?,
        report::line_chart(
            "Δu = what-if − recorded",
            "t [s]",
            "Δu [V]",
            &[Series { name: "Δu".into(), points: report::decimate(delta, 1500) }],
        )?,
    ];
    let body = format!(
        "<p>{} commands of {} replayed open loop from {source}: {changed} differ; max |Δu| = {:.6} V at tick {k} \
         (t = {:.4} s), RMS Δu = {:.6} V.</p>\n<figure>{}</figure>\n<figure>{}</figure>",
        replayed.len(),
        report::esc(&format!("{law}{what}")),
        du.abs(),
        t(k),
        rms,
        figures[0],
        figures[1]
    );
    let page = report::page(&format!("What-if replay of {}", a.dir.display()), &body);
    hil_logger::write_atomically(&plot, page.as_bytes()).with_context(|| format!("cannot write {}", plot.display()))?;
    println!(
        "what-if {law}{what} on the {law0} record ({source}): {} commands, {changed} differ; \
         max |Δu| = {:.6} V at tick {k} (t = {:.4} s), RMS Δu = {:.6} V; figures: {}",
        replayed.len(),
        du.abs(),
        t(k),
        rms,
        plot.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn what_if_name(a: &Args) -> String {
    if a.set.is_empty() {
        String::new()
    } else {
        format!(", {}", a.set.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(s: &Scenario, ticks: usize) -> Vec<Recorded> {
        record_with(&mut Sim::new(SimConfig::from(s)), ticks, |_, _| {})
    }

    /// `ticks` ticks of `sim` as a record, `before(sim, k)` called before each tick k.
    fn record_with(sim: &mut Sim, ticks: usize, mut before: impl FnMut(&mut Sim, u64)) -> Vec<Recorded> {
        (0..ticks as u64)
            .map(|k| {
                before(sim, k);
                let (_, x) = sim.step_samples();
                Recorded {
                    sensor: Some(x.sensor),
                    setpoint: Some(x.setpoint),
                    command: Some(x.command),
                    state: Some(x.state),
                    ..Default::default()
                }
            })
            .collect()
    }

    fn lockstep() -> Scenario {
        Scenario::load_text(None, &["run.mode=\"lockstep\"".into()]).unwrap()
    }

    #[test]
    fn the_in_process_loop_replays_open_loop_bit_for_bit() {
        let s = lockstep();
        let r = record(&s, 2000);
        let replayed = open_loop(&s, &r, &[]).unwrap();
        assert_eq!(replayed.len(), 2000);
        assert_eq!(compare_commands(&r, &replayed), None);
        assert_eq!(closed_loop(&s, &r, &[], &[]).difference, None);
    }

    #[test]
    fn a_tuned_record_replays_bit_for_bit_with_its_changes_and_differs_without() {
        let s = lockstep();
        let mut p = s.controller;
        p.circ.k1 *= 1.3;
        p.circ.k3 *= 0.7;
        let tunes = [Tune { tick: 700, params: p }];
        let mut sim = Sim::new(SimConfig::from(&s));
        sim.retune(Some(700), p).unwrap();
        let r = record_with(&mut sim, 1500, |_, _| {});
        assert_eq!(sim.take_retuned(), Some(700));
        assert_eq!(compare_commands(&r, &open_loop(&s, &r, &tunes).unwrap()), None);
        assert_eq!(closed_loop(&s, &r, &tunes, &[]).difference, None);
        let d = compare_commands(&r, &open_loop(&s, &r, &[]).unwrap()).expect("without the change it differs");
        assert_eq!(d.tick, 700, "from the change's tick exactly");
        assert_eq!(closed_loop(&s, &r, &[], &[]).difference.unwrap().tick, 700);
    }

    #[test]
    fn a_trajectory_tuned_record_re_simulates_bit_for_bit_with_its_change_and_differs_without() {
        let s = lockstep();
        let dir = std::env::temp_dir().join(format!("hil-replay-traj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join(hil_logger::params::PARAMS_CSV),
            "tick,key,old,new,who\n900,trajectory.amplitude_m,0.02,0.015,tune/1\n\
             900,trajectory.frequency_hz,0.5,1,tune/1\n100,controller.circ.k1,1800,2000,tune/2\n",
        )
        .unwrap();
        let moves = recorded_trajectory_tunes(&dir, &s).unwrap();
        let want = hil_trajectory::TrajectoryParams::ArctanSine { amplitude_m: 0.015, frequency_hz: 1.0 };
        assert_eq!(moves, [TrajectoryTune { tick: 900, change: TrajectoryChange::Retune(want.clone()) }]);
        let tunes = recorded_tunes(&dir, &s).unwrap();
        assert_eq!(tunes.iter().map(|t| (t.tick, t.params.circ.k1)).collect::<Vec<_>>(), [(100, 2000.0)]);
        let mut sim = Sim::new(SimConfig::from(&s));
        sim.retune(Some(100), tunes[0].params).unwrap();
        let r = record_with(&mut sim, 1500, |sim, k| {
            if k == 900 {
                sim.retune_trajectory(&want, 900).unwrap();
            }
        });
        assert_eq!(closed_loop(&s, &r, &tunes, &moves).difference, None);
        let d = closed_loop(&s, &r, &tunes, &[]).difference.expect("without the change it differs");
        // the blend's first point is the old profile up to rounding: a setpoint field differs there
        assert_eq!(d.tick, 900, "from the change's tick exactly: {d}");
        assert!(d.field.starts_with("setpoint."), "{d}");
        // a change refused by the trajectory is refused here, naming the line's tick and key
        std::fs::write(
            dir.join(hil_logger::params::PARAMS_CSV),
            "tick,key,old,new,who\n900,trajectory.amplitude_m,0.02,0.5,tune/1\n",
        )
        .unwrap();
        let e = recorded_trajectory_tunes(&dir, &s).unwrap_err().to_string();
        assert!(e.contains("tick 900: trajectory.amplitude_m: 0.5 is out of range"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_retargeted_ruckig_record_re_simulates_bit_for_bit_with_its_retargets() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/point-to-point.toml");
        let s = Scenario::load(Some(Path::new(path)), &["run.mode=\"lockstep\"".into()]).unwrap();
        let dir = std::env::temp_dir().join(format!("hil-replay-retarget-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // mid-move to the first waypoint, then new limits (j_max kept at the scenario's 50)
        std::fs::write(
            dir.join(hil_logger::params::PARAMS_CSV),
            "tick,key,old,new,who\n300,trajectory.target_m,0.02,0.005,tune/1\n\
             2500,trajectory.target_m,0.005,-0.01,tune/2\n2500,trajectory.max_velocity_m_per_s,0.1,0.05,tune/2\n",
        )
        .unwrap();
        let moves = recorded_trajectory_tunes(&dir, &s).unwrap();
        let to = |position_m, limits| hil_trajectory::Retarget { position_m, limits };
        let want = [(300, to(0.005, None)), (2500, to(-0.01, Some([0.05, 1.0, 50.0])))];
        let want: Vec<TrajectoryTune> =
            want.into_iter().map(|(tick, r)| TrajectoryTune { tick, change: TrajectoryChange::Retarget(r) }).collect();
        assert_eq!(moves, want);
        let mut sim = Sim::new(SimConfig::from(&s));
        let r = record_with(&mut sim, 6000, |sim, k| {
            if let Some(TrajectoryChange::Retarget(r)) = moves.iter().find(|m| m.tick == k).map(|m| &m.change) {
                sim.retarget_trajectory(r, k).unwrap();
            }
        });
        assert_eq!(r.last().unwrap().setpoint.unwrap().position_m, -0.01, "at the second target");
        assert_eq!(closed_loop(&s, &r, &[], &moves).difference, None);
        let d = closed_loop(&s, &r, &[], &[]).difference.expect("without the retargets it differs");
        assert_eq!(d.tick, 300, "from the first retarget's tick exactly: {d}");
        assert!(d.field.starts_with("setpoint."), "{d}");
        // a recorded retarget the re-simulated motion cannot take (a v_max below its speed at
        // tick 2700, mid-move to the second target at 0.05 m/s) is where the two part
        let mut refused = moves.clone();
        let slower = TrajectoryChange::Retarget(to(0.0, Some([0.01, 1.0, 50.0])));
        refused.push(TrajectoryTune { tick: 2700, change: slower });
        let d = closed_loop(&s, &r, &[], &refused).difference.expect("refused at its tick");
        assert_eq!(d.tick, 2700, "{d}");
        assert!(
            d.field.starts_with("trajectory.target_m (the recorded retarget is refused here: max_velocity_m_per_s"),
            "{d}"
        );
        // a retarget out of the stroke is refused as the trajectory refuses it
        std::fs::write(
            dir.join(hil_logger::params::PARAMS_CSV),
            "tick,key,old,new,who\n300,trajectory.target_m,0.02,0.5,tune/1\n",
        )
        .unwrap();
        let e = recorded_trajectory_tunes(&dir, &s).unwrap_err().to_string();
        assert!(e.contains("tick 300: trajectory.target_m: 0.5 is out of range"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_changed_command_is_named_at_its_tick_and_field() {
        let s = lockstep();
        let mut r = record(&s, 300);
        r[123].command.as_mut().unwrap().valve_voltage_v += 1e-12;
        let replayed = open_loop(&s, &r, &[]).unwrap();
        let d = compare_commands(&r, &replayed).unwrap();
        assert_eq!((d.tick, d.field.as_str()), (123, "command.valve_voltage_v"));
        let c = closed_loop(&s, &r, &[], &[]);
        assert_eq!((c.ticks, c.difference.unwrap().tick), (124, 123));
        // a skipped tick (no command) is not fed: the law's state then differs later
        let mut r = record(&s, 300);
        r[50].command = None;
        let d = compare_commands(&r, &open_loop(&s, &r, &[]).unwrap()).unwrap();
        assert!(d.tick > 50, "{d}");
    }

    #[test]
    fn a_what_if_reports_the_largest_change() {
        let s = lockstep();
        let r = record(&s, 1000);
        let pi = Scenario::load_text(None, &["run.mode=\"lockstep\"".into(), "controller.kind=\"pi\"".into()]).unwrap();
        let replayed = open_loop(&pi, &r, &[]).unwrap();
        let ((k, du), rms) = largest_change(&r, &replayed).unwrap();
        let worst = replayed
            .iter()
            .map(|(k, c)| (c.valve_voltage_v - r[*k as usize].command.unwrap().valve_voltage_v).abs())
            .fold(0.0, f64::max);
        assert!(du.abs() > 0.0 && du.abs() == worst && rms > 0.0 && rms <= worst, "{k} {du} {rms}");
    }

    #[test]
    fn a_missing_sample_is_refused() {
        let s = lockstep();
        let mut r = record(&s, 10);
        r[4].setpoint = None;
        let e = open_loop(&s, &r, &[]).unwrap_err().to_string();
        assert!(e.contains("tick 4") && e.contains("setpoint"), "{e}");
    }

    #[test]
    fn a_miss_is_explained_by_its_stamps() {
        let mut r = Recorded {
            state: Some(PlantState { status: plant_status::DEADLINE_MISS, ..Default::default() }),
            ..Default::default()
        };
        assert!(miss_cause(7, &r, 100.0).contains("never answered"));
        r.command = Some(Command::default());
        r.loop_latency_us = Some(180.0);
        r.wake_lateness_us = Some(86.5);
        let cause = miss_cause(7, &r, 100.0);
        assert!(
            cause.contains("loop latency 180.0 µs")
                && cause.contains("woke 86.5 µs")
                && cause.contains("command 6 was held"),
            "{cause}"
        );
        r.state.as_mut().unwrap().status |= plant_status::PLANT_LATE;
        assert!(miss_cause(7, &r, 100.0).contains("plant itself"));
    }
}
