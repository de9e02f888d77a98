//! A scenario is every parameter of one run, as one TOML document. Every block is declared
//! here once, with its units in the names and the paper's defaults (`[plant]`, `[safety]`,
//! `[controller]`, `[trajectory]`, `[logger]`, …; the loop's own `[timing]` and
//! `[realtime]` beside the loop, in `hil-node`), below the services that use them, so each
//! process links only what it runs. This crate puts them together, applies `--set key=value`
//! overrides and validates the whole before any process starts. Every error names the
//! dotted key and the allowed range.

use std::fmt;
use std::path::Path;

use hil_model::{check_range, CylinderParams, RangeError};
use serde::{Deserialize, Serialize};

mod args;
pub mod controller;
pub mod device;
mod host;
pub mod plant;
pub mod safety;
pub mod trajectory;

pub use args::ScenarioArgs;
use controller::ControllerParams;
pub use host::{auto_spin_us, describe_auto, fifo_permitted, resolve_auto, resolve_with};
// The timing contract's and the OS settings' blocks belong to the loop that obeys them
// (`hil-node`); the scenario file carries them as `[run].mode`, `[timing]`, `[realtime]`.
pub use hil_node::{
    Mode, RealtimeParams, RunSettings, TimingParams, WaitStrategy, AUTO_FIFO_PRIORITY, AUTO_SPIN_PERIOD_US,
    PRIORITY_AUTO,
};
use plant::{PlantParams, SensorParams, UncertaintyParams};
pub use safety::SafetyParams;
use trajectory::TrajectoryParams;

/// `[run]`
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunParams {
    /// Pacing mode.
    pub mode: Mode,
    /// Length of the run in seconds of run time.
    pub duration_s: f64,
}

impl Default for RunParams {
    fn default() -> Self {
        Self { mode: Mode::Realtime, duration_s: 10.0 }
    }
}

/// How the messages of `run.mcap` are encoded (`logger.mcap_encoding`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum McapEncoding {
    /// CDR (little endian, OMG CDR as ROS 2 writes it) with `ros2msg` schemas: no number
    /// formatting and fewer bytes, so the logger's CPU per tick is about two thirds of
    /// JSON's (`hil bench`'s logger stage). A missing value is NaN.
    #[default]
    Cdr,
    /// JSON with JSON schemas (readable with any JSON tool); a missing value is `null`.
    Json,
}

impl McapEncoding {
    /// The MCAP names of the message and schema encodings.
    pub fn names(self) -> (&'static str, &'static str) {
        match self {
            Self::Cdr => ("cdr", "ros2msg"),
            Self::Json => ("json", "jsonschema"),
        }
    }
}

/// `[logger]`
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoggerParams {
    /// Window of the tracking indices, the last `window_s` of the run; 0 means the
    /// trajectory's default (the last two periods).
    pub window_s: f64,
    /// Longest time rows (and MCAP messages) stay in the logger's buffers before they are
    /// written to the files: a killed process loses at most this much of the record.
    pub flush_ms: u32,
    /// Also record every sample into `run.mcap` (Foxglove, PlotJuggler).
    pub mcap: bool,
    /// Encoding of `run.mcap`'s messages: `cdr` (ROS 2's binary encoding with `ros2msg`
    /// schemas; the logger's cheapest) or `json` (with JSON schemas).
    pub mcap_encoding: McapEncoding,
    /// How long the logger may stall before the plant takes it for dead and ends the run at
    /// 0 V (`dead_peer`, fault detail `logger silent`). Real time: no `hil/monitor`
    /// snapshot (normally one every 100 ms) for this long; until then its subscriber
    /// buffers absorb the stall (7680 samples, 3.8 s at 2 kHz) and what overflows them is
    /// counted as lost. Lockstep: a lossless send waited this long for its full buffer.
    /// Range 200 ..= 600 000 ms.
    pub stall_ms: u32,
}

/// Bounds of `logger.stall_ms`: above the logger's 100 ms snapshot cadence, at most 10 min.
pub const LOGGER_STALL_MS: (u32, u32) = (200, 600_000);

impl Default for LoggerParams {
    fn default() -> Self {
        Self { window_s: 0.0, flush_ms: 100, mcap: true, mcap_encoding: McapEncoding::Cdr, stall_ms: 2000 }
    }
}

/// `[faults]`: deliberate faults, to exercise the safe-state paths.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct FaultParams {
    /// The position reading of this tick is NaN (the controller must answer 0 V with a
    /// fault flag, the plant must stop the run with the valve at 0 V).
    pub sensor_nan_at_tick: Option<u64>,
}

/// A complete scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// Free-form name shown in reports.
    pub name: String,
    /// `[run]`
    pub run: RunParams,
    /// `[timing]`
    pub timing: TimingParams,
    /// `[realtime]`
    pub realtime: RealtimeParams,
    /// `[model]`: the nominal model of Table 1 (the controllers' model; the plant's before
    /// the deviations of `[uncertainty]`).
    pub model: CylinderParams,
    /// `[plant]`
    pub plant: PlantParams,
    /// `[uncertainty]`
    pub uncertainty: UncertaintyParams,
    /// `[sensor]`
    pub sensor: SensorParams,
    /// `[controller]`
    pub controller: ControllerParams,
    /// `[trajectory]`
    pub trajectory: TrajectoryParams,
    /// `[logger]`
    pub logger: LoggerParams,
    /// `[faults]`
    pub faults: FaultParams,
    /// `[safety]`: the plant's safety envelope.
    pub safety: SafetyParams,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "nominal".into(),
            run: RunParams::default(),
            timing: TimingParams::default(),
            realtime: RealtimeParams::default(),
            model: CylinderParams::default(),
            plant: PlantParams::default(),
            uncertainty: UncertaintyParams::default(),
            sensor: SensorParams::default(),
            controller: ControllerParams::default(),
            trajectory: TrajectoryParams::default(),
            logger: LoggerParams::default(),
            faults: FaultParams::default(),
            safety: SafetyParams::default(),
        }
    }
}

/// Why a scenario was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum ScenarioError {
    /// The file could not be read.
    Io(String),
    /// TOML syntax, an unknown key or a wrong type; `key` is the dotted path.
    Parse { key: String, message: String },
    /// Values out of range or inconsistent.
    Invalid(Vec<RangeError>),
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ScenarioError::Io(m) => write!(f, "{m}"),
            ScenarioError::Parse { key, message } if key.is_empty() || key == "." => {
                write!(f, "scenario: {message}")
            }
            ScenarioError::Parse { key, message } => write!(f, "scenario key '{key}': {message}"),
            ScenarioError::Invalid(errors) => {
                for (i, e) in errors.iter().enumerate() {
                    if i > 0 {
                        writeln!(f)?;
                    }
                    write!(f, "scenario key '{}': {}", e.key, e.message)?;
                }
                Ok(())
            }
        }
    }
}

impl std::error::Error for ScenarioError {}

impl Scenario {
    /// Loads `file` (or the defaults when `None`), applies `overrides` (`key=value` with
    /// dotted keys, TOML values; a bare word is taken as a string) and validates.
    pub fn load(file: Option<&Path>, overrides: &[String]) -> Result<Scenario, ScenarioError> {
        match file {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|e| ScenarioError::Io(format!("cannot read scenario {}: {e}", p.display())))?;
                Self::load_text(Some((&text, &p.display().to_string())), overrides)
            }
            None => Self::load_text(None, overrides),
        }
    }

    /// As [`Scenario::load`], from TOML text (`(text, where it came from)`).
    pub fn load_text(text: Option<(&str, &str)>, overrides: &[String]) -> Result<Scenario, ScenarioError> {
        let mut table = match text {
            Some((text, origin)) => toml::from_str::<toml::Table>(text)
                .map_err(|e| ScenarioError::Parse { key: String::new(), message: format!("{origin}: {e}") })?,
            None => toml::Table::new(),
        };
        refuse_moved_keys(&table)?;
        io_shorthand(&mut table);
        for o in overrides {
            apply_override(&mut table, o)?;
        }
        refuse_moved_keys(&table)?;
        io_shorthand(&mut table);
        // a trajectory block without `kind` refines the default kind
        if let Some(toml::Value::Table(t)) = table.get_mut("trajectory") {
            t.entry("kind").or_insert_with(|| toml::Value::String("arctan_sine".into()));
        }
        // every backend's block has its floats coerced: the defaults carry the udp block
        let mut with_udp = Scenario::default();
        with_udp.plant.io = device::IoParams::Udp(device::UdpParams::default());
        let defaults = toml::Table::try_from(with_udp).expect("defaults serialise");
        coerce_integers_to_floats(&mut table, &defaults);
        let scenario: Scenario = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|e| ScenarioError::Parse { key: e.path().to_string(), message: e.inner().to_string() })?;
        scenario.validate().map_err(ScenarioError::Invalid)?;
        Ok(scenario)
    }

    /// The effective scenario as TOML (what `hil scenario` prints and runs record).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("scenario serialises")
    }

    /// Parses a scenario from TOML text (used by the services to read the launcher's copy).
    pub fn from_toml(text: &str) -> Result<Scenario, ScenarioError> {
        let table = toml::from_str::<toml::Table>(text)
            .map_err(|e| ScenarioError::Parse { key: String::new(), message: e.to_string() })?;
        let s: Scenario = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|e| ScenarioError::Parse { key: e.path().to_string(), message: e.inner().to_string() })?;
        s.validate().map_err(ScenarioError::Invalid)?;
        Ok(s)
    }

    /// Number of ticks of the run.
    pub fn ticks(&self) -> u64 {
        (self.run.duration_s / self.timing.period_s()).round() as u64
    }

    /// The device's frames define t_k (`plant.io.clock = "external"`, real time only): the
    /// one statement of that rule, for the bridge, the emulated device and `hil bridge check`.
    pub fn device_clock(&self) -> bool {
        self.plant.io.udp().is_some_and(|u| u.clock == device::ClockSource::External) && self.run.mode == Mode::Realtime
    }

    /// The UDP bridge's silence limit in this run (ms, [`device::UdpParams::bridge_silence_ms`]).
    pub fn bridge_silence_ms(&self, udp: &device::UdpParams) -> u64 {
        udp.bridge_silence_ms(self.run.mode, self.timing.watchdog_ms)
    }

    /// The device's own watchdog in this run (ms, [`device::UdpParams::device_watchdog_ms`]).
    pub fn device_watchdog_ms(&self, udp: &device::UdpParams) -> u64 {
        udp.device_watchdog_ms(self.run.mode, self.timing.watchdog_ms, self.logger.stall_ms)
    }

    /// What the harness (`hil-node`) needs of this scenario.
    pub fn settings(&self) -> RunSettings {
        RunSettings {
            mode: self.run.mode,
            timing: self.timing,
            realtime: self.realtime,
            logger_stall_ms: self.logger.stall_ms,
            ticks: self.ticks(),
        }
    }

    /// Setpoints the trajectory keeps published ahead of the plant's tick in this run's
    /// mode: `timing.setpoint_lead_ticks` in real time, `timing.lockstep_lead_ticks` in
    /// lockstep. Every setpoint is the generator at exactly k·T, so the lead changes when a
    /// setpoint is computed, never its value (an on-line retarget takes effect after it).
    pub fn setpoint_lead_ticks(&self) -> u64 {
        match self.run.mode {
            Mode::Realtime => self.timing.setpoint_lead_ticks as u64,
            Mode::Lockstep => self.timing.lockstep_lead_ticks as u64,
        }
    }

    /// Window of the tracking indices in seconds.
    pub fn window_s(&self) -> f64 {
        if self.logger.window_s > 0.0 {
            self.logger.window_s
        } else {
            self.trajectory.default_window_s().min(self.run.duration_s)
        }
    }

    /// The stroke and the valve's speed limit, for the trajectory.
    pub fn motion_bounds(&self) -> trajectory::MotionBounds {
        trajectory::MotionBounds {
            stroke_min_m: self.plant.stroke_min_m,
            stroke_max_m: self.plant.stroke_max_m,
            valve_velocity_limit_m_per_s: self.model.max_velocity_m_per_s(self.plant.valve_limit_v),
        }
    }

    /// A spinning waiter at SCHED_FIFO pinned to a CPU with a peer it can starve: the
    /// `[timing]` key and the refusal, naming the working alternatives. Real time: the
    /// controller's window never yields, so it holds off any peer pinned beside it — the
    /// plant whose sample it waits for (equal priority: not preempted) for up to
    /// 2·`spin_us` a tick, the trajectory and logger (one below) likewise. Lockstep: the
    /// plant and controller yield to each other every few polls (equal priority, so a
    /// yield hands over the CPU), but a trajectory or logger beside them, one below, runs
    /// only once its full buffers block the loop. RT throttling (`sched_rt_runtime_us`)
    /// only cuts such a spinner off for tens of ms, which ends a real-time run. Unpinned
    /// spinners are fine: the launcher leaves them to the scheduler, which moves a woken
    /// peer to another CPU. Only concrete values are judged (`"auto"` resolves around this).
    pub fn spin_starves_a_peer(&self) -> Option<(&'static str, String)> {
        let r = &self.realtime;
        if r.priority == PRIORITY_AUTO || r.priority == 0 {
            return None;
        }
        let pins = [
            ("plant", r.cpu_plant),
            ("controller", r.cpu_controller),
            ("trajectory", r.cpu_trajectory),
            ("logger", r.cpu_logger),
        ];
        // the peers a spinner of this mode can starve: every other one in real time, the
        // followers (one priority below, never yielded to) in lockstep
        let (key, spinners, starved): (&str, &[(&str, i32)], &[&str]) = match self.run.mode {
            Mode::Realtime if self.timing.controller_wait == WaitStrategy::Spin => {
                ("controller_wait", &[("controller", r.cpu_controller)], &["plant", "trajectory", "logger"])
            }
            Mode::Lockstep if self.timing.lockstep_wait == WaitStrategy::Spin => (
                "lockstep_wait",
                &[("plant", r.cpu_plant), ("controller", r.cpu_controller)],
                &["trajectory", "logger"],
            ),
            _ => return None,
        };
        let beside = |cpu: i32| {
            (cpu >= 0).then(|| pins.iter().find(|(n, c)| starved.contains(n) && *c == cpu).map(|(n, _)| *n)).flatten()
        };
        let (who, cpu, peer) = spinners.iter().find_map(|&(who, cpu)| beside(cpu).map(|p| (who, cpu, p)))?;
        Some((
            key,
            format!(
                "\"spin\" with realtime.priority = {} is refused while the {who} (realtime.cpu_{who} = {cpu}) shares                  its CPU with the {peer} (realtime.cpu_{peer} = {cpu}): a SCHED_FIFO spin there holds that CPU from a                  peer of equal or lower priority. Use timing.{key} = \"block\", realtime.priority = 0, or leave the                  {who} unpinned (realtime.cpu_{who} = -1) or on a CPU of its own",
                r.priority
            ),
        ))
    }

    /// Every range and consistency check.
    pub fn validate(&self) -> Result<(), Vec<RangeError>> {
        let mut all = Vec::new();
        let mut section = |prefix: &str, errors: Vec<RangeError>| {
            all.extend(
                errors.into_iter().map(|e| RangeError { key: format!("{prefix}.{}", e.key), message: e.message }),
            );
        };
        let mut e = Vec::new();
        check_range(&mut e, "duration_s", self.run.duration_s, 0.001, 86400.0, "s");
        section("run", e);

        let t = &self.timing;
        let mut e = Vec::new();
        let int = |e: &mut Vec<RangeError>, key: &str, v: u32, lo: u32, hi: u32, unit: &str| {
            if v < lo || v > hi {
                e.push(RangeError {
                    key: key.into(),
                    message: format!("{v} is out of range: allowed {lo} ..= {hi} {unit}"),
                });
            }
        };
        int(&mut e, "period_us", t.period_us, 50, 100_000, "µs");
        if t.io_delay_us >= t.period_us {
            e.push(RangeError {
                key: "io_delay_us".into(),
                message: format!(
                    "{} is out of range: allowed 0 ..= {} µs (below timing.period_us)",
                    t.io_delay_us,
                    t.period_us.saturating_sub(1)
                ),
            });
        }
        if t.io_delay_us == 0 && self.run.mode == Mode::Realtime {
            e.push(RangeError {
                key: "io_delay_us".into(),
                message: "0 is only allowed in lockstep (run.mode = \"lockstep\"): in real time the controller needs time to answer; allowed 1 ..= period_us − 1".into(),
            });
        }
        int(&mut e, "setpoint_lead_ticks", t.setpoint_lead_ticks, 1, hil_interfaces::MAX_SETPOINT_LEAD as u32, "ticks");
        if t.max_consecutive_misses != hil_node::MISSES_AUTO {
            int(&mut e, "max_consecutive_misses", t.max_consecutive_misses, 1, 100_000, "ticks");
        }
        int(&mut e, "watchdog_ms", t.watchdog_ms, 10, 600_000, "ms");
        int(&mut e, "plant_silence_ms", t.plant_silence_ms, 5, 600_000, "ms");
        int(&mut e, "startup_timeout_ms", t.startup_timeout_ms, 100, 600_000, "ms");
        int(&mut e, "start_delay_ms", t.start_delay_ms, 1, 10_000, "ms");
        int(&mut e, "spin_us", t.spin_us, 1, t.period_us / 2, "µs (at most half of timing.period_us)");
        int(&mut e, "wake_early_us", t.wake_early_us, 0, t.period_us / 2, "µs (at most half of timing.period_us)");
        let max_lead = hil_interfaces::MAX_LOCKSTEP_LEAD as u32;
        int(&mut e, "lockstep_lead_ticks", t.lockstep_lead_ticks, 1, max_lead, "ticks");
        if t.lockstep_wait == WaitStrategy::Auto {
            e.push(RangeError {
                key: "lockstep_wait".into(),
                message: "\"auto\" is not a choice here: allowed \"block\" or \"spin\"".into(),
            });
        }
        if let Some((key, message)) = self.spin_starves_a_peer() {
            e.push(RangeError { key: key.into(), message });
        }
        section("timing", e);

        let r = &self.realtime;
        let mut e = Vec::new();
        if r.priority != PRIORITY_AUTO {
            int(&mut e, "priority", r.priority, 0, 99, "(0 = no SCHED_FIFO), or \"auto\"");
        }
        let ncpu = std::thread::available_parallelism().map(|n| n.get() as i32).unwrap_or(1);
        for (k, v) in [
            ("cpu_plant", r.cpu_plant),
            ("cpu_controller", r.cpu_controller),
            ("cpu_trajectory", r.cpu_trajectory),
            ("cpu_logger", r.cpu_logger),
        ] {
            if v < -1 || v >= ncpu.max(1024) {
                e.push(RangeError {
                    key: k.into(),
                    message: format!("{v} is out of range: allowed -1 (no pinning) or a CPU number"),
                });
            }
        }
        section("realtime", e);

        let mut e = Vec::new();
        self.model.validate(&mut e);
        section("model", e);
        let mut e = Vec::new();
        self.plant.validate(&self.model, &mut e);
        self.plant.validate_step(self.timing.period_s(), self.timing.io_delay_s(), &mut e);
        self.plant.io.validate(self.plant.valve_limit_v, self.run.mode, &mut e);
        section("plant", e);
        let mut e = Vec::new();
        self.uncertainty.validate(&mut e);
        section("uncertainty", e);
        let mut e = Vec::new();
        self.sensor.validate(&mut e);
        section("sensor", e);
        let mut e = Vec::new();
        self.controller.validate(self.timing.period_s(), &mut e);
        section("controller", e);
        let mut e = Vec::new();
        self.trajectory.validate(&self.motion_bounds(), self.timing.period_s(), &mut e);
        section("trajectory", e);
        let mut e = Vec::new();
        if self.logger.window_s != 0.0 {
            check_range(
                &mut e,
                "window_s",
                self.logger.window_s,
                self.timing.period_s(),
                self.run.duration_s,
                "s (0 = last two periods, else at most run.duration_s)",
            );
        }
        int(&mut e, "flush_ms", self.logger.flush_ms, 1, 10_000, "ms");
        let (lo, hi) = LOGGER_STALL_MS;
        int(&mut e, "stall_ms", self.logger.stall_ms, lo, hi, "ms");
        section("logger", e);
        let mut e = Vec::new();
        self.safety.validate(&self.plant, &mut e);
        section("safety", e);
        if all.is_empty() {
            Ok(())
        } else {
            Err(all)
        }
    }
}

/// Where the UDP bridge's keys were before `[plant.io]` held each backend's own block
/// (old key under `[plant]`, new key under `[plant.io]`): an old spelling is refused with
/// the new one named.
const MOVED_KEYS: [(&str, &str); 3] = [("device", ""), ("clock", "clock"), ("device_timeout_ms", "timeout_ms")];

fn refuse_moved_keys(table: &toml::Table) -> Result<(), ScenarioError> {
    let Some(toml::Value::Table(plant)) = table.get("plant") else { return Ok(()) };
    for (old, new) in MOVED_KEYS {
        let Some(value) = plant.get(old) else { continue };
        // `[plant.device]`'s keys moved one level up, into the block itself
        let (old, new) = match value.as_table().and_then(|t| t.keys().next()) {
            Some(sub) if new.is_empty() => (format!("plant.{old}.{sub}"), format!("plant.io.{sub}")),
            _ if new.is_empty() => (format!("plant.{old}"), "plant.io".to_string()),
            _ => (format!("plant.{old}"), format!("plant.io.{new}")),
        };
        return Err(ScenarioError::Parse {
            key: old.clone(),
            message: format!("moved: {old} is now {new}, with plant.io.kind = \"udp\""),
        });
    }
    Ok(())
}

/// `plant.io = "udp"` is short for `[plant.io] kind = "udp"`.
fn io_shorthand(table: &mut toml::Table) {
    if let Some(toml::Value::Table(plant)) = table.get_mut("plant") {
        if let Some(toml::Value::String(kind)) = plant.get("io") {
            let kind = kind.clone();
            plant.insert("io".into(), toml::Value::Table(toml::Table::from_iter([("kind".into(), kind.into())])));
        }
    }
}

/// Applies one `key=value` override to the TOML table.
fn apply_override(table: &mut toml::Table, spec: &str) -> Result<(), ScenarioError> {
    let (key, raw) = spec.split_once('=').ok_or_else(|| ScenarioError::Parse {
        key: spec.to_string(),
        message: "an override is written key=value, e.g. timing.io_delay_us=0".into(),
    })?;
    let key = key.trim();
    let raw = raw.trim();
    let value = parse_value(raw);
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(ScenarioError::Parse { key: key.into(), message: "empty key segment".into() });
    }
    // `plant.io=KIND` keeps the rest of a block already given, and a block given by its
    // kind alone takes further keys
    if parts == ["plant", "io"] {
        if let toml::Value::String(kind) = &value {
            if let Some(toml::Value::Table(io)) =
                table.get_mut("plant").and_then(|p| p.as_table_mut()).and_then(|p| p.get_mut("io"))
            {
                io.insert("kind".into(), toml::Value::String(kind.clone()));
                return Ok(());
            }
        }
    }
    io_shorthand(table);
    let mut cur = table;
    for p in &parts[..parts.len() - 1] {
        let entry = cur.entry(p.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(ScenarioError::Parse { key: key.into(), message: format!("'{p}' is a value, not a table") })
            }
        };
    }
    cur.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// A TOML value from its text; `nan`/`inf` in any case are floats, a bare word a string.
fn parse_value(raw: &str) -> toml::Value {
    let lower = raw.to_ascii_lowercase();
    let candidate = match lower.as_str() {
        "nan" | "+nan" | "-nan" | "inf" | "+inf" | "-inf" => lower.clone(),
        _ => raw.to_string(),
    };
    match toml::from_str::<toml::Table>(&format!("v = {candidate}")) {
        Ok(mut t) => t.remove("v").expect("parsed"),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

/// Integers written where the scenario has a float (`duration_s = 10`) become floats.
fn coerce_integers_to_floats(table: &mut toml::Table, defaults: &toml::Table) {
    for (k, v) in table.iter_mut() {
        match (v, defaults.get(k)) {
            (toml::Value::Table(t), Some(toml::Value::Table(d))) => coerce_integers_to_floats(t, d),
            (v @ toml::Value::Integer(_), Some(toml::Value::Float(_))) => {
                if let toml::Value::Integer(i) = *v {
                    *v = toml::Value::Float(i as f64);
                }
            }
            _ => {}
        }
    }
    // the trajectory's fields depend on its kind; its floats all end in a unit suffix
    if let Some(toml::Value::Table(t)) = table.get_mut("trajectory") {
        for (k, v) in t.iter_mut() {
            let unit = k.ends_with("_m") || k.ends_with("_hz") || k.ends_with("_s") || k.ends_with("_periods");
            let integer_key = k == "measure_periods";
            match v {
                toml::Value::Integer(i) if unit && !integer_key => *v = toml::Value::Float(*i as f64),
                toml::Value::Array(a) if unit => {
                    for x in a.iter_mut() {
                        if let toml::Value::Integer(i) = *x {
                            *x = toml::Value::Float(i as f64);
                        }
                    }
                }
                _ => {}
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(overrides: &[&str]) -> Result<Scenario, ScenarioError> {
        Scenario::load(None, &overrides.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    }

    #[test]
    fn defaults_are_valid_and_round_trip() {
        let s = load(&[]).unwrap();
        assert_eq!(s, Scenario::default());
        assert_eq!(Scenario::from_toml(&s.to_toml()).unwrap(), s);
        assert_eq!(s.ticks(), 20000);
        assert_eq!(s.window_s(), 4.0);
    }

    #[test]
    fn scenarios_nominal_toml_writes_out_every_key_of_the_defaults() {
        let text = include_str!("../../scenarios/nominal.toml");
        assert_eq!(Scenario::from_toml(text).unwrap(), Scenario::default());
        // every key written out: the file's table is the defaults' own, key for key
        let file: toml::Table = text.parse().unwrap();
        let defaults: toml::Table = Scenario::default().to_toml().parse().unwrap();
        assert_eq!(file, defaults);
    }

    #[test]
    fn the_miss_limit_is_ten_milliseconds_of_ticks_and_at_least_20_unless_a_number_is_given() {
        let limit = |o: &[&str]| load(o).unwrap().timing.misses_limit();
        assert_eq!(limit(&[]), 20, "2 kHz: the limit of before");
        assert_eq!(limit(&["timing.period_us=100", "timing.io_delay_us=20", "timing.wake_early_us=50"]), 100);
        assert_eq!(
            limit(&["timing.period_us=150", "timing.io_delay_us=30", "timing.wake_early_us=50"]),
            67,
            "rounded up"
        );
        assert_eq!(
            limit(&["timing.period_us=3000", "controller.velocity.filter_cutoff_hz=10"]),
            20,
            "never fewer than 20"
        );
        assert_eq!(
            limit(&[
                "timing.period_us=100",
                "timing.io_delay_us=20",
                "timing.wake_early_us=50",
                "timing.max_consecutive_misses=20"
            ]),
            20
        );
        let auto = load(&["timing.max_consecutive_misses=auto"]).unwrap();
        assert_eq!(auto, Scenario::default());
        assert!(auto.to_toml().contains("max_consecutive_misses = \"auto\""));
        for bad in ["timing.max_consecutive_misses=0", "timing.max_consecutive_misses=100001"] {
            let e = load(&[bad]).unwrap_err().to_string();
            assert!(e.contains("timing.max_consecutive_misses") && e.contains("1 ..= 100000"), "{e}");
        }
        let e = load(&["timing.max_consecutive_misses=often"]).unwrap_err().to_string();
        assert!(e.contains("max_consecutive_misses") && e.contains("\"auto\""), "{e}");
    }

    #[test]
    fn overrides_apply_with_coercion() {
        let s = load(&[
            "timing.io_delay_us=0",
            "run.mode=lockstep",
            "sensor.ideal=false",
            "run.duration_s=3",
            "trajectory.frequency_hz=1",
        ])
        .unwrap();
        assert_eq!(s.timing.io_delay_us, 0);
        assert_eq!(s.run.mode, Mode::Lockstep);
        assert!(!s.sensor.ideal);
        assert_eq!(s.run.duration_s, 3.0);
        assert_eq!(s.trajectory.default_window_s(), 2.0);
    }

    #[test]
    fn errors_name_the_key_and_the_range() {
        let e = load(&["plant.stroke_max_m=0.043"]).unwrap_err().to_string();
        assert!(e.contains("plant.stroke_max_m") && e.contains("allowed"), "{e}");
        let e = load(&["timing.io_delay_us=0"]).unwrap_err().to_string();
        assert!(e.contains("timing.io_delay_us") && e.contains("lockstep"), "{e}");
        let e = load(&["model.mass_kg=NaN"]).unwrap_err().to_string();
        assert!(e.contains("model.mass_kg") && e.contains("NaN"), "{e}");
        let e = load(&["plant.no_such_key=1"]).unwrap_err().to_string();
        assert!(e.contains("plant") && e.contains("no_such_key"), "{e}");
        let e = load(&["run.duration_s=abc"]).unwrap_err().to_string();
        assert!(e.contains("run.duration_s"), "{e}");
        let e = load(&["run.mode=fast"]).unwrap_err().to_string();
        assert!(e.contains("run.mode") && e.contains("lockstep"), "{e}");
        let e = load(&["timing.period_us=500", "timing.io_delay_us=500"]).unwrap_err().to_string();
        assert!(e.contains("timing.io_delay_us") && e.contains("499"), "{e}");
        let e = load(&["trajectory.amplitude_m=0.05"]).unwrap_err().to_string();
        assert!(e.contains("trajectory.amplitude_m"), "{e}");
        let p2p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/point-to-point.toml");
        let ruckig = |o: &[&str]| Scenario::load(Some(&p2p), &o.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        match ruckig(&[]).unwrap().trajectory {
            TrajectoryParams::Ruckig(r) => assert_eq!(r.smoothing_s, trajectory::DEFAULT_SMOOTHING_S),
            t => panic!("{t:?}"),
        }
        ruckig(&["trajectory.smoothing_s=0"]).unwrap();
        let e = ruckig(&["trajectory.smoothing_s=0.2"]).unwrap_err().to_string();
        assert!(e.contains("trajectory.smoothing_s") && e.contains("0 ..= 0.1"), "{e}");
        let e = ruckig(&["timing.period_us=300"]).unwrap_err().to_string();
        assert!(e.contains("trajectory.smoothing_s") && e.contains("whole number"), "{e}");
        assert_eq!(load(&[]).unwrap().logger.stall_ms, 2000);
        assert_eq!(load(&["logger.stall_ms=200"]).unwrap().logger.stall_ms, 200);
        for bad in ["logger.stall_ms=199", "logger.stall_ms=600001"] {
            let e = load(&[bad]).unwrap_err().to_string();
            assert!(e.contains("logger.stall_ms") && e.contains("200 ..= 600000 ms"), "{e}");
        }
        let e = load(&["nokey"]).unwrap_err().to_string();
        assert!(e.contains("key=value"), "{e}");
    }

    #[test]
    fn plant_io_is_one_tagged_block_per_backend_and_the_old_keys_name_the_new_ones() {
        use device::{ClockSource, IoParams};
        assert_eq!(load(&[]).unwrap().plant.io, IoParams::default());
        // the shorthand, a key of the block before or after it, and the block in a file
        for o in [
            &["plant.io=udp", "plant.io.clock=external"][..],
            &["plant.io.clock=external", "plant.io=udp"],
            &["plant.io.kind=udp", "plant.io.clock=external"],
        ] {
            let s = load(o).unwrap();
            let u = s.plant.io.udp().unwrap_or_else(|| panic!("{o:?}"));
            assert_eq!(u.clock, ClockSource::External, "{o:?}");
            assert!(s.device_clock());
        }
        let text =
            "[plant.io]\nkind = \"udp\"\naddr = \"127.0.0.1:9000\"\nemulate = false\n[plant.io.calibration.p1]\noffset = 3\n";
        let s = Scenario::load_text(Some((text, "t.toml")), &[]).unwrap();
        let u = s.plant.io.udp().unwrap();
        assert!(!u.emulate && !u.emulated());
        assert_eq!(u.calibration.p1.offset, 3.0, "an integer where a float is meant");
        assert_eq!(Scenario::from_toml(&s.to_toml()).unwrap(), s, "round trip");
        // the sim backend has no block of its own; an unknown backend names the known ones
        let e = load(&["plant.io.kind=sim", "plant.io.retry_ms=5"]).unwrap_err().to_string();
        assert!(e.contains("retry_ms"), "{e}");
        let e = load(&["plant.io=comedi"]).unwrap_err().to_string();
        assert!(e.contains("plant.io") && e.contains("sim") && e.contains("udp"), "{e}");
        // each block's keys are validated with their names and ranges
        let e = load(&["plant.io=udp", "plant.io.timeout_ms=0"]).unwrap_err().to_string();
        assert!(e.contains("plant.io.timeout_ms") && e.contains("1 ..= 60000 ms"), "{e}");
        let e = load(&["plant.io=udp", "plant.io.clock=external", "run.mode=lockstep"]).unwrap_err().to_string();
        assert!(e.contains("plant.io.clock") && e.contains("realtime"), "{e}");
        // the old spellings: refused, the new key named
        for (old, new) in [
            ("plant.device.encoding=counts", "plant.io.encoding"),
            ("plant.clock=external", "plant.io.clock"),
            ("plant.device_timeout_ms=50", "plant.io.timeout_ms"),
        ] {
            let e = load(&["plant.io=udp", old]).unwrap_err().to_string();
            assert!(e.contains(new) && e.contains("moved"), "{old}: {e}");
        }
    }

    #[test]
    fn the_devices_watchdog_outlasts_the_bridges_silence_limit_by_rule() {
        let udp = device::UdpParams::default();
        for mode in ["realtime", "lockstep"] {
            let s = load(&["plant.io=udp", &format!("run.mode={mode}")]).unwrap();
            let (bridge, device) = (s.bridge_silence_ms(&udp), s.device_watchdog_ms(&udp));
            println!("{mode}: bridge {bridge} ms, device {device} ms");
            assert!(device >= device::DEVICE_WATCHDOG_FACTOR * bridge, "{mode}");
        }
        let s = load(&["plant.io=udp"]).unwrap();
        assert_eq!((s.bridge_silence_ms(&udp), s.device_watchdog_ms(&udp)), (100, 200));
        // lockstep: the bridge waits for a frame as long as the watchdog of the rest of the stack
        let s = load(&["plant.io=udp", "run.mode=lockstep"]).unwrap();
        assert_eq!(s.bridge_silence_ms(&udp), s.timing.watchdog_ms as u64);
    }
}
