//! `[trajectory]`: the desired motion (the paper's arctan-sine, or Ruckig moves through
//! waypoints), its range checks, and the bounds it must respect.
use hil_model::{check_range, RangeError};
use serde::{Deserialize, Serialize};

/// The trajectory of a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TrajectoryParams {
    /// The paper's x_d = a·atan(sin 2πft)·(1 − e^(−t))/(π/4).
    ArctanSine {
        /// a: amplitude.
        #[serde(default = "default_amplitude")]
        amplitude_m: f64,
        /// f: frequency.
        #[serde(default = "default_frequency")]
        frequency_hz: f64,
    },
    /// Jerk-limited point-to-point moves through waypoints (Ruckig), retargetable on line.
    Ruckig(RuckigParams),
    /// x_d = w(t)·(offset + a·sin 2πft), w a C³ ramp 0 → 1 over `onset_periods` periods
    /// (Assumption 1 holds from tick 0): a single-frequency excitation.
    Sine(SineParams),
    /// Stepped sines (a frequency response analyser's plan): per frequency, a C³ ramp in,
    /// settle, measure whole periods, a C³ ramp out; see [`SinestreamParams::segments`].
    Sinestream(SinestreamParams),
    /// A logarithmic chirp from `from_hz` to `to_hz` with C³ ramps in and out.
    Chirp(ChirpParams),
}

/// `[trajectory]` with `kind = "sine"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SineParams {
    /// Centre of the oscillation (ramped in with the amplitude).
    #[serde(default)]
    pub offset_m: f64,
    /// a: amplitude.
    pub amplitude_m: f64,
    /// f: frequency.
    pub frequency_hz: f64,
    /// Length of the C³ onset, in periods of f.
    #[serde(default = "default_onset_periods")]
    pub onset_periods: f64,
}

/// `[trajectory]` with `kind = "sinestream"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SinestreamParams {
    /// Centre of every sine, reached by a C³ ramp over the first segment's onset.
    #[serde(default)]
    pub offset_m: f64,
    /// The amplitude of every frequency without its own entry in `amplitudes_m`.
    pub amplitude_m: f64,
    /// The frequencies, in the order they are played (each is moved to the nearest one whose
    /// measured periods span a whole number of samples, [`SinestreamParams::segments`]).
    pub frequencies_hz: Vec<f64>,
    /// Per-frequency amplitudes (empty: `amplitude_m` for all; else one per frequency).
    #[serde(default)]
    pub amplitudes_m: Vec<f64>,
    /// Length of each C³ ramp (in and out), in periods.
    #[serde(default = "default_onset_periods")]
    pub onset_periods: f64,
    /// Settling at full amplitude before the measurement: at least this many periods …
    #[serde(default = "default_settle_periods")]
    pub settle_periods: f64,
    /// … and at least this long.
    #[serde(default = "default_settle_s")]
    pub settle_s: f64,
    /// The measurement: at least this many whole periods …
    #[serde(default = "default_measure_periods")]
    pub measure_periods: u32,
    /// … and at least this long (rounded up to whole periods).
    #[serde(default = "default_measure_s")]
    pub measure_s: f64,
}

/// `[trajectory]` with `kind = "chirp"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChirpParams {
    /// Centre of the chirp, reached by a C³ ramp over `lead_s` before the chirp starts.
    #[serde(default)]
    pub offset_m: f64,
    /// a: amplitude.
    pub amplitude_m: f64,
    /// Start frequency f_0.
    pub from_hz: f64,
    /// End frequency f_1 (> f_0): f(t) = f_0·(f_1/f_0)^(t/sweep_s).
    pub to_hz: f64,
    /// Length of the sweep.
    pub sweep_s: f64,
    /// Length of the C³ ramps: in over this many periods of f_0, out over as many of f_1.
    #[serde(default = "default_onset_periods")]
    pub onset_periods: f64,
    /// Time at the offset before the chirp (0 when the offset is 0), so the loop is at rest.
    #[serde(default)]
    pub lead_s: f64,
    /// Time at rest after the chirp, for the response to die out.
    #[serde(default = "default_tail_s")]
    pub tail_s: f64,
}

fn default_onset_periods() -> f64 {
    2.0
}
fn default_settle_periods() -> f64 {
    3.0
}
fn default_settle_s() -> f64 {
    0.5
}
fn default_measure_periods() -> u32 {
    4
}
fn default_measure_s() -> f64 {
    0.25
}
fn default_tail_s() -> f64 {
    0.5
}

/// The highest excitation frequency, as a fraction of the sample rate: 5 samples a period.
pub const MAX_EXCITATION_FRACTION: f64 = 0.2;

/// One frequency of a sinestream, in ticks of the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// The frequency played (moved so `measure_periods` span `measure_ticks` exactly).
    pub frequency_hz: f64,
    /// Its amplitude.
    pub amplitude_m: f64,
    /// First tick of the ramp in.
    pub start_tick: u64,
    /// Length of each ramp.
    pub ramp_ticks: u64,
    /// First tick of the measurement.
    pub measure_start_tick: u64,
    /// Length of the measurement: exactly `measure_periods` periods.
    pub measure_ticks: u64,
    /// Whole periods in the measurement.
    pub measure_periods: u32,
    /// First tick after the ramp out (the next segment's `start_tick`).
    pub end_tick: u64,
}

impl Segment {
    /// The ramp out's first tick.
    pub fn ramp_out_tick(&self) -> u64 {
        self.measure_start_tick + self.measure_ticks
    }
}

/// The nearest frequency to `f` at which `periods` whole periods span a whole number of
/// samples of `period_s`, and that number.
pub fn whole_sample_frequency(f: f64, periods: u32, period_s: f64) -> (f64, u64) {
    let n = ((periods as f64 / (f * period_s)).round() as u64).max(1);
    (periods as f64 / (n as f64 * period_s), n)
}

impl SinestreamParams {
    /// The amplitude of frequency `i`.
    pub fn amplitude_of(&self, i: usize) -> f64 {
        self.amplitudes_m.get(i).copied().unwrap_or(self.amplitude_m)
    }

    /// The plan in ticks of `period_s`: per frequency, ramp in (`onset_periods`), settle
    /// (the longer of `settle_periods` and `settle_s`), measure (the longer of
    /// `measure_periods` and `measure_s`, whole periods spanning whole samples), ramp out.
    pub fn segments(&self, period_s: f64) -> Vec<Segment> {
        let mut start = 0u64;
        let ticks = |s: f64| (s / period_s - 1e-9).ceil().max(1.0) as u64;
        self.frequencies_hz
            .iter()
            .enumerate()
            .map(|(i, &f)| {
                let periods = self.measure_periods.max((self.measure_s * f - 1e-9).ceil() as u32).max(1);
                let (frequency_hz, measure_ticks) = whole_sample_frequency(f, periods, period_s);
                let ramp_ticks = ticks(self.onset_periods / frequency_hz);
                let settle = ticks((self.settle_periods / frequency_hz).max(self.settle_s));
                let measure_start_tick = start + ramp_ticks + settle;
                let end_tick = measure_start_tick + measure_ticks + ramp_ticks;
                let seg = Segment {
                    frequency_hz,
                    amplitude_m: self.amplitude_of(i),
                    start_tick: start,
                    ramp_ticks,
                    measure_start_tick,
                    measure_ticks,
                    measure_periods: periods,
                    end_tick,
                };
                start = end_tick;
                seg
            })
            .collect()
    }
}

impl ChirpParams {
    /// f_0·ln-rate: L = sweep_s / ln(f_1/f_0), so f(t) = f_0·e^(t/L).
    pub fn log_rate_s(&self) -> f64 {
        self.sweep_s / (self.to_hz / self.from_hz).ln()
    }

    /// Ticks [start, end) over which the loop is driven from rest to rest (the chirp and the
    /// tail), in ticks of `period_s`: the window its frequency response is estimated over.
    pub fn window_ticks(&self, period_s: f64) -> (u64, u64) {
        let start = (self.lead_s / period_s).round() as u64;
        let end = ((self.lead_s + self.sweep_s + self.tail_s) / period_s).round() as u64;
        (start, end)
    }
}

fn default_amplitude() -> f64 {
    0.02
}
fn default_frequency() -> f64 {
    0.5
}

impl Default for TrajectoryParams {
    fn default() -> Self {
        TrajectoryParams::ArctanSine { amplitude_m: default_amplitude(), frequency_hz: default_frequency() }
    }
}

/// The three profiles of Section IV: (amplitude, frequency) of Tables 2, 3 and 4.
pub const PAPER_PROFILES: [(f64, f64); 3] = [(0.02, 0.5), (0.02, 1.0), (0.01, 0.1)];

/// What the trajectory must respect: the stroke and the valve's speed limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionBounds {
    /// Lower end stop.
    pub stroke_min_m: f64,
    /// Upper end stop.
    pub stroke_max_m: f64,
    /// k_t·u_max·√(P_s/2)/A: the largest speed the valve can deliver.
    pub valve_velocity_limit_m_per_s: f64,
}

impl TrajectoryParams {
    /// Range checks (keys relative to `trajectory`), for sample period `period_s`.
    pub fn validate(&self, bounds: &MotionBounds, period_s: f64, errors: &mut Vec<RangeError>) {
        match self {
            TrajectoryParams::ArctanSine { amplitude_m, frequency_hz } => {
                let reach = bounds.stroke_min_m.abs().min(bounds.stroke_max_m.abs());
                check_range(errors, "amplitude_m", *amplitude_m, 0.0, reach, "m (inside the stroke)");
                check_range(errors, "frequency_hz", *frequency_hz, 1e-3, 50.0, "Hz");
            }
            TrajectoryParams::Ruckig(r) => r.validate(bounds, period_s, errors),
            TrajectoryParams::Sine(p) => {
                check_sine(errors, bounds, period_s, "", p.offset_m, p.amplitude_m, p.frequency_hz);
                check_range(errors, "onset_periods", p.onset_periods, 0.5, 1000.0, "periods");
            }
            TrajectoryParams::Sinestream(p) => p.validate(bounds, period_s, errors),
            TrajectoryParams::Chirp(p) => p.validate(bounds, period_s, errors),
        }
    }

    /// The run length the profile needs to play out (sinestream, chirp), in s.
    pub fn natural_duration_s(&self, period_s: f64) -> Option<f64> {
        match self {
            TrajectoryParams::Sinestream(p) => p.segments(period_s).last().map(|s| s.end_tick as f64 * period_s),
            TrajectoryParams::Chirp(p) => Some(p.window_ticks(period_s).1 as f64 * period_s),
            _ => None,
        }
    }

    /// The default tracking window: the last two periods of a periodic motion (the paper's
    /// Tables 2 and 3 use two periods; Table 4 uses one), or the whole program of moves.
    pub fn default_window_s(&self) -> f64 {
        match self {
            TrajectoryParams::ArctanSine { frequency_hz, .. } => 2.0 / frequency_hz,
            TrajectoryParams::Sine(p) => 2.0 / p.frequency_hz,
            TrajectoryParams::Ruckig(_) | TrajectoryParams::Sinestream(_) | TrajectoryParams::Chirp(_) => f64::INFINITY,
        }
    }
}

/// The checks shared by the sine profiles: the motion inside the stroke, the frequency
/// below [`MAX_EXCITATION_FRACTION`] of the sample rate, the peak speed a·2πf within the
/// valve's (keys `{prefix}offset_m`, `{prefix}amplitude_m`, `{prefix}frequency_hz`).
fn check_sine(
    errors: &mut Vec<RangeError>,
    b: &MotionBounds,
    period_s: f64,
    prefix: &str,
    offset: f64,
    a: f64,
    f: f64,
) {
    check_range(errors, &format!("{prefix}offset_m"), offset, b.stroke_min_m, b.stroke_max_m, "m (inside the stroke)");
    let reach = (b.stroke_max_m - offset).min(offset - b.stroke_min_m).max(0.0);
    check_range(errors, &format!("{prefix}amplitude_m"), a, 0.0, reach, "m (offset ± amplitude inside the stroke)");
    let f_max = MAX_EXCITATION_FRACTION / period_s;
    check_range(errors, &format!("{prefix}frequency_hz"), f, 1e-3, f_max, "Hz (at least 5 samples a period)");
    if a.is_finite() && f.is_finite() && f > 0.0 {
        let peak = a * 2.0 * core::f64::consts::PI * f;
        if peak > b.valve_velocity_limit_m_per_s {
            errors.push(RangeError {
                key: format!("{prefix}amplitude_m"),
                message: format!(
                    "{a} m at {f} Hz asks for a peak speed of {peak:.4} m/s, more than the valve's {:.4} m/s: allowed amplitude at most {:.6} m at this frequency",
                    b.valve_velocity_limit_m_per_s,
                    b.valve_velocity_limit_m_per_s / (2.0 * core::f64::consts::PI * f)
                ),
            });
        }
    }
}

impl SinestreamParams {
    /// Range checks (keys relative to `trajectory`).
    pub fn validate(&self, b: &MotionBounds, period_s: f64, errors: &mut Vec<RangeError>) {
        if self.frequencies_hz.is_empty() || self.frequencies_hz.len() > 10_000 {
            errors.push(RangeError {
                key: "frequencies_hz".into(),
                message: format!("{} frequencies: allowed 1 ..= 10000", self.frequencies_hz.len()),
            });
        }
        if !self.amplitudes_m.is_empty() && self.amplitudes_m.len() != self.frequencies_hz.len() {
            errors.push(RangeError {
                key: "amplitudes_m".into(),
                message: format!(
                    "{} amplitudes for {} frequencies: allowed none (amplitude_m for all) or one per frequency",
                    self.amplitudes_m.len(),
                    self.frequencies_hz.len()
                ),
            });
        }
        check_range(errors, "amplitude_m", self.amplitude_m, 0.0, b.stroke_max_m - b.stroke_min_m, "m");
        for (i, &f) in self.frequencies_hz.iter().enumerate() {
            let a = self.amplitude_of(i);
            let key = if self.amplitudes_m.is_empty() { String::new() } else { format!("amplitudes_m[{i}].") };
            let mut e = Vec::new();
            check_sine(&mut e, b, period_s, "", self.offset_m, a, f);
            for x in e {
                let k = match x.key.as_str() {
                    "frequency_hz" => format!("frequencies_hz[{i}]"),
                    "amplitude_m" if !key.is_empty() => format!("amplitudes_m[{i}]"),
                    other => other.to_string(),
                };
                if !errors.iter().any(|y| y.key == k && y.message == x.message) {
                    errors.push(RangeError { key: k, message: x.message });
                }
            }
        }
        check_range(errors, "onset_periods", self.onset_periods, 0.5, 1000.0, "periods");
        check_range(errors, "settle_periods", self.settle_periods, 0.0, 1e4, "periods");
        check_range(errors, "settle_s", self.settle_s, 0.0, 3600.0, "s");
        if !(1..=100_000).contains(&self.measure_periods) {
            errors.push(RangeError {
                key: "measure_periods".into(),
                message: format!("{} is out of range: allowed 1 ..= 100000 periods", self.measure_periods),
            });
        }
        check_range(errors, "measure_s", self.measure_s, 0.0, 3600.0, "s");
    }
}

impl ChirpParams {
    /// Range checks (keys relative to `trajectory`).
    pub fn validate(&self, b: &MotionBounds, period_s: f64, errors: &mut Vec<RangeError>) {
        check_sine(errors, b, period_s, "", self.offset_m, self.amplitude_m, self.to_hz.max(self.from_hz));
        let f_max = MAX_EXCITATION_FRACTION / period_s;
        check_range(errors, "from_hz", self.from_hz, 1e-3, f_max, "Hz (at least 5 samples a period)");
        if errors.iter().any(|e| e.key == "frequency_hz") {
            for e in errors.iter_mut().filter(|e| e.key == "frequency_hz") {
                e.key = "to_hz".into();
            }
        }
        if self.from_hz.is_finite() && self.to_hz.is_finite() && self.to_hz <= self.from_hz {
            errors.push(RangeError {
                key: "to_hz".into(),
                message: format!("{} Hz: allowed above from_hz ({} Hz)", self.to_hz, self.from_hz),
            });
        }
        check_range(errors, "sweep_s", self.sweep_s, 0.01, 86400.0, "s");
        check_range(errors, "onset_periods", self.onset_periods, 0.5, 1000.0, "periods");
        if self.from_hz > 0.0 && self.to_hz > 0.0 && self.sweep_s > 0.0 {
            let ramps = self.onset_periods / self.from_hz + self.onset_periods / self.to_hz;
            if ramps > self.sweep_s {
                errors.push(RangeError {
                    key: "sweep_s".into(),
                    message: format!(
                        "{} s is shorter than the two ramps ({ramps:.3} s of onset_periods at from_hz and to_hz): allowed at least {ramps:.3} s",
                        self.sweep_s
                    ),
                });
            }
        }
        let lead_min = if self.offset_m != 0.0 { 0.0_f64.max(self.onset_periods / self.from_hz) } else { 0.0 };
        check_range(
            errors,
            "lead_s",
            self.lead_s,
            lead_min,
            3600.0,
            "s (with an offset: at least the ramp to it, onset_periods/from_hz)",
        );
        check_range(errors, "tail_s", self.tail_s, 0.0, 3600.0, "s");
    }
}

/// One waypoint of a Ruckig program.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Target position.
    pub position_m: f64,
    /// Target velocity on arrival (default 0; non-zero only without a dwell).
    #[serde(default)]
    pub velocity_m_per_s: f64,
    /// Target acceleration on arrival (default 0).
    #[serde(default)]
    pub acceleration_m_per_s2: f64,
    /// Time to hold still after arrival.
    #[serde(default)]
    pub dwell_s: f64,
}

/// `[trajectory]` with `kind = "ruckig"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuckigParams {
    /// Position at tick 0 (at rest).
    #[serde(default)]
    pub start_position_m: f64,
    /// v_max.
    pub max_velocity_m_per_s: f64,
    /// a_max.
    pub max_acceleration_m_per_s2: f64,
    /// j_max.
    pub max_jerk_m_per_s3: f64,
    /// The program, in order.
    #[serde(default)]
    pub waypoints: Vec<Waypoint>,
    /// τ_s: width of the box filter that makes the setpoint jerk-continuous (Assumption 1);
    /// a whole number of sample periods, at most 0.1 s; 0 sends raw Ruckig samples.
    #[serde(default = "default_smoothing_s")]
    pub smoothing_s: f64,
}

/// The default τ_s: 8 periods at T = 500 µs; snap ≤ 2·j_max/τ_s = 25 000 m/s⁴ at j_max = 50 m/s³.
pub const DEFAULT_SMOOTHING_S: f64 = 0.004;

/// The largest τ_s: 200 periods at T = 500 µs (the box delays a move by up to τ_s).
pub const MAX_SMOOTHING_S: f64 = 0.1;

fn default_smoothing_s() -> f64 {
    DEFAULT_SMOOTHING_S
}

/// τ_s / T when it is a whole number (to 1e-9), else `None`.
pub fn whole_periods(smoothing_s: f64, period_s: f64) -> Option<usize> {
    let n = smoothing_s / period_s;
    ((n - n.round()).abs() <= 1e-9 * n.max(1.0)).then_some(n.round() as usize)
}

/// Range checks of a set of limits [v_max, a_max, j_max] under key prefix `prefix`.
pub fn check_limits(errors: &mut Vec<RangeError>, prefix: &str, l: [f64; 3], v_valve: f64) {
    check_range(
        errors,
        &format!("{prefix}max_velocity_m_per_s"),
        l[0],
        1e-9,
        v_valve,
        "m/s (above zero, at most the valve's k_t·u_max·√(P_s/2)/A)",
    );
    check_range(errors, &format!("{prefix}max_acceleration_m_per_s2"), l[1], 1e-9, 1e4, "m/s² (above zero)");
    check_range(errors, &format!("{prefix}max_jerk_m_per_s3"), l[2], 1e-9, 1e7, "m/s³ (above zero)");
}

impl RuckigParams {
    /// Range checks (keys relative to `trajectory`), for sample period `period_s`.
    pub fn validate(&self, b: &MotionBounds, period_s: f64, errors: &mut Vec<RangeError>) {
        check_limits(errors, "", self.limits(), b.valve_velocity_limit_m_per_s);
        let tau = self.smoothing_s;
        check_range(errors, "smoothing_s", tau, 0.0, MAX_SMOOTHING_S, "s (0 = raw Ruckig)");
        if (0.0..=MAX_SMOOTHING_S).contains(&tau) && period_s > 0.0 && whole_periods(tau, period_s).is_none() {
            let n = (tau / period_s).floor();
            errors.push(RangeError {
                key: "smoothing_s".into(),
                message: format!(
                    "{tau} is not a whole number of sample periods: allowed 0 ..= {MAX_SMOOTHING_S} s in steps of timing.period_us (T = {period_s} s), e.g. {} or {} s",
                    (n * period_s * 1e9).round() / 1e9,
                    ((n + 1.0) * period_s * 1e9).round() / 1e9
                ),
            });
        }
        let inside = |e: &mut Vec<RangeError>, k: &str, x: f64| {
            check_range(e, k, x, b.stroke_min_m, b.stroke_max_m, "m (inside the stroke)")
        };
        inside(errors, "start_position_m", self.start_position_m);
        if self.waypoints.is_empty() {
            errors.push(RangeError { key: "waypoints".into(), message: "at least one waypoint is needed".into() });
        }
        for (i, w) in self.waypoints.iter().enumerate() {
            let k = |f: &str| format!("waypoints[{i}].{f}");
            inside(errors, &k("position_m"), w.position_m);
            check_range(
                errors,
                &k("velocity_m_per_s"),
                w.velocity_m_per_s,
                -self.max_velocity_m_per_s,
                self.max_velocity_m_per_s,
                "m/s (within ±max_velocity_m_per_s)",
            );
            check_range(
                errors,
                &k("acceleration_m_per_s2"),
                w.acceleration_m_per_s2,
                -self.max_acceleration_m_per_s2,
                self.max_acceleration_m_per_s2,
                "m/s² (within ±max_acceleration_m_per_s2)",
            );
            check_range(errors, &k("dwell_s"), w.dwell_s, 0.0, 86400.0, "s");
            if w.dwell_s > 0.0 && (w.velocity_m_per_s != 0.0 || w.acceleration_m_per_s2 != 0.0) {
                errors.push(RangeError {
                    key: k("dwell_s"),
                    message: "a dwell needs the waypoint reached at rest (velocity and acceleration 0)".into(),
                });
            }
        }
        if let Some(last) = self.waypoints.last() {
            if last.velocity_m_per_s != 0.0 || last.acceleration_m_per_s2 != 0.0 {
                errors.push(RangeError {
                    key: format!("waypoints[{}].velocity_m_per_s", self.waypoints.len() - 1),
                    message: "the last waypoint must be reached at rest".into(),
                });
            }
        }
    }

    /// [v_max, a_max, j_max].
    pub fn limits(&self) -> [f64; 3] {
        [self.max_velocity_m_per_s, self.max_acceleration_m_per_s2, self.max_jerk_m_per_s3]
    }
}
