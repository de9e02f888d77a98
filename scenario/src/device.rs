//! `[plant.io]`: the I/O backend the clock owner drives, as one tagged block — `kind`
//! names the backend, the rest of the block is that backend's own parameters. [`IoParams`]
//! is the one list of backends (a variant each); each block validates itself. The `udp`
//! block is the DAQ bridge's: who owns the clock, the device's address, the frame encoding
//! and the calibration from raw counts to SI, as on the paper's rig (16-bit A/D and D/A, an
//! incremental encoder). Pure: conversions and range checks only.
use hil_model::{check_range, RangeError};
use hil_node::Mode;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

/// `[plant.io]`: what the clock owner's loop reads and drives. The registry of backends: a
/// new one is a variant here (its parameter block) and its `PlantIo` implementation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
// a parameter block, read once at start-up: a box would cost `Copy` and save nothing
#[allow(clippy::large_enum_variant)]
pub enum IoParams {
    /// `kind = "sim"`: the emulated cylinder in the plant process (`hil_plant::SimIo`).
    Sim(SimIoParams),
    /// `kind = "udp"`: a device behind UDP datagrams (`hil_interfaces::device`): `hil
    /// device`, or hardware.
    Udp(UdpParams),
}

impl Default for IoParams {
    fn default() -> Self {
        Self::Sim(SimIoParams {})
    }
}

/// The backends' names, as `kind` takes them.
pub const IO_KINDS: [&str; 2] = ["sim", "udp"];

impl IoParams {
    /// The backend's name (`kind`).
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Sim(_) => "sim",
            Self::Udp(_) => "udp",
        }
    }

    /// The UDP bridge's block, if that is the backend.
    pub fn udp(&self) -> Option<&UdpParams> {
        match self {
            Self::Udp(p) => Some(p),
            Self::Sim(_) => None,
        }
    }

    /// The UDP bridge's block, mutably.
    pub fn udp_mut(&mut self) -> Option<&mut UdpParams> {
        match self {
            Self::Udp(p) => Some(p),
            Self::Sim(_) => None,
        }
    }

    /// Range checks of the backend's block (keys under `io.`); `mode` is the run's.
    pub fn validate(&self, valve_limit_v: f64, mode: Mode, errors: &mut Vec<RangeError>) {
        match self {
            Self::Sim(_) => {}
            Self::Udp(p) => p.validate(valve_limit_v, mode, errors),
        }
    }
}

/// `[plant.io] kind = "sim"`: the emulated cylinder has no block of its own — its
/// parameters are `[plant]`, `[uncertainty]` and `[sensor]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SimIoParams {}

/// `plant.io.clock`: who defines t_k.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ClockSource {
    /// The bridge's own absolute-deadline timer (it triggers every sample).
    #[default]
    Internal,
    /// The device samples on its own clock; its frames define t_k (real time only).
    External,
}

/// `plant.io.encoding`: what the device's sensor frames carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    /// Readings in SI units: the device calibrates.
    #[default]
    Si,
    /// Raw counts: the bridge calibrates with `plant.io.calibration`.
    Counts,
}

/// One input channel: SI = sign·gain·(count − offset). A count outside
/// `min_count ..= max_count` is a broken channel (a saturated A/D, an encoder that
/// jumped), refused before any value reaches the controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputChannel {
    /// SI units per count (m/count, Pa/count), > 0.
    pub gain: f64,
    /// The count that reads 0 in SI.
    pub offset: f64,
    /// +1 or −1: the direction of the channel.
    pub sign: f64,
    /// Lowest valid count.
    pub min_count: i32,
    /// Highest valid count.
    pub max_count: i32,
}

impl Default for InputChannel {
    fn default() -> Self {
        Self { gain: 1.0, offset: 0.0, sign: 1.0, min_count: i32::MIN, max_count: i32::MAX }
    }
}

impl InputChannel {
    /// The SI value of `count`, or `None` outside the valid counts.
    pub fn si(&self, count: i32) -> Option<f64> {
        (self.min_count..=self.max_count)
            .contains(&count)
            .then_some(self.sign * self.gain * (count as f64 - self.offset))
    }

    /// The count a converter of this calibration gives for `si` (rounded, clamped to the
    /// valid counts): what an emulated device sends.
    pub fn count(&self, si: f64) -> i32 {
        let c = (si / (self.sign * self.gain) + self.offset).round();
        if c.is_nan() {
            return self.min_count.max(0).min(self.max_count);
        }
        c.clamp(self.min_count as f64, self.max_count as f64) as i32
    }

    /// One count in SI units.
    pub fn resolution(&self) -> f64 {
        self.gain
    }

    fn validate(&self, key: &str, max_gain: f64, errors: &mut Vec<RangeError>) {
        check_range(errors, &format!("{key}.gain"), self.gain, 1e-12, max_gain, "SI units per count");
        check_range(errors, &format!("{key}.offset"), self.offset, -2.2e9, 2.2e9, "counts");
        check_sign_and_counts(key, self.sign, self.min_count, self.max_count, errors);
    }
}

/// `sign` is ±1 and `min_count < max_count` (keys under `key`); `false` if either is not.
fn check_sign_and_counts(key: &str, sign: f64, min_count: i32, max_count: i32, errors: &mut Vec<RangeError>) -> bool {
    let mut ok = true;
    if sign != 1.0 && sign != -1.0 {
        errors.push(RangeError { key: format!("{key}.sign"), message: format!("{sign} is not allowed: 1 or -1") });
        ok = false;
    }
    if min_count >= max_count {
        errors.push(RangeError {
            key: format!("{key}.min_count"),
            message: format!("{min_count} must be below max_count ({max_count})"),
        });
        ok = false;
    }
    ok
}

/// The valve output: code = round(offset + sign·u/gain), clamped to the D/A's codes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OutputChannel {
    /// Volts per D/A code, > 0.
    pub gain_v_per_count: f64,
    /// The code that outputs 0 V.
    pub offset: f64,
    /// +1 or −1.
    pub sign: f64,
    /// Lowest D/A code.
    pub min_count: i32,
    /// Highest D/A code.
    pub max_count: i32,
}

impl Default for OutputChannel {
    /// A 16-bit D/A over ±10 V with 0 V exactly at code 32768 (−10.0002 ..= +9.9998 V).
    fn default() -> Self {
        Self { gain_v_per_count: 20.0 / 65535.0, offset: 32768.0, sign: 1.0, min_count: 0, max_count: 65535 }
    }
}

impl OutputChannel {
    /// The D/A code of `u_v` (rounded, clamped).
    pub fn code(&self, u_v: f64) -> i32 {
        let c = (self.offset + self.sign * u_v / self.gain_v_per_count).round();
        if c.is_nan() {
            return self.code(0.0);
        }
        c.clamp(self.min_count as f64, self.max_count as f64) as i32
    }

    /// The volts a code outputs.
    pub fn volts(&self, code: i32) -> f64 {
        self.sign * self.gain_v_per_count * (code as f64 - self.offset)
    }

    fn validate(&self, key: &str, valve_limit_v: f64, errors: &mut Vec<RangeError>) {
        check_range(errors, &format!("{key}.gain_v_per_count"), self.gain_v_per_count, 1e-9, 1.0, "V per code");
        if !check_sign_and_counts(key, self.sign, self.min_count, self.max_count, errors) {
            return;
        }
        // the D/A must reach the valve's range both ways (whether 0 V is exactly a code is
        // the offset's: an integer offset makes it one)
        let (lo, hi) = (self.volts(self.min_count), self.volts(self.max_count));
        let (lo, hi) = (lo.min(hi), lo.max(hi));
        if lo > -valve_limit_v * 0.999 || hi < valve_limit_v * 0.999 {
            errors.push(RangeError {
                key: format!("{key}.offset"),
                message: format!(
                    "the D/A spans {lo:.3} ..= {hi:.3} V: allowed only a calibration that spans ±plant.valve_limit_v ({valve_limit_v} V)"
                ),
            });
        }
    }
}

/// `[plant.io.calibration]`: raw counts ↔ SI per channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Calibration {
    /// Position encoder (m per count).
    pub position: InputChannel,
    /// P1 pressure transducer through a 16-bit A/D (Pa per code).
    pub p1: InputChannel,
    /// P2 likewise.
    pub p2: InputChannel,
    /// Valve command through a 16-bit D/A.
    pub valve: OutputChannel,
}

impl Default for Calibration {
    /// 0.1 µm encoder counts (±0.05 m valid), 16-bit A/D over 0 ..= 20 MPa, 16-bit D/A over
    /// ±10 V: the paper's rig as `[sensor]` models it.
    fn default() -> Self {
        let adc = InputChannel { gain: 20e6 / 65535.0, offset: 0.0, sign: 1.0, min_count: 0, max_count: 65535 };
        Self {
            position: InputChannel { gain: 1e-7, offset: 0.0, sign: 1.0, min_count: -500_000, max_count: 500_000 },
            p1: adc,
            p2: adc,
            valve: OutputChannel::default(),
        }
    }
}

/// `[plant.io.faults]`: seeded network faults of the emulated device (`hil device`;
/// its command-line options override them). All off by default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct NetFaultParams {
    /// Share of datagrams lost, each way (0 ..= 1).
    pub loss: f64,
    /// Delay added to every sensor frame.
    pub delay_us: u64,
    /// Uniform random extra delay 0 ..= this.
    pub jitter_us: u64,
    /// Share of sensor frames sent twice (0 ..= 1).
    pub duplicate: f64,
    /// Share of sensor frames sent after the next one (0 ..= 1).
    pub reorder: f64,
    /// Share of sensor frames preceded by a damaged datagram: truncated, of protocol
    /// version 2, with a wrong magic, or random bytes (0 ..= 1).
    pub garbage: f64,
    /// Seed (same seed, same faults).
    pub seed: u64,
    /// The device falls silent after this tick (a crashed device).
    pub silent_after_tick: Option<u64>,
    /// The device goes to its own fault state after this tick: valve at 0 V, every later
    /// frame flagged `DEVICE_FAULT` (a device that detected a fault of its own).
    pub fault_after_tick: Option<u64>,
}

/// `[plant.io] kind = "udp"`: the DAQ bridge — where the device is, how it speaks, who
/// owns the clock and how long a silence the bridge and the device each accept.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UdpParams {
    /// Who defines t_k: `internal` (the bridge's timer) or `external` (the device's frames;
    /// real time only).
    pub clock: ClockSource,
    /// No valid frame from the device for this long and the bridge goes safe (0 V) and ends
    /// the run, naming the device (real time; lockstep waits at least `timing.watchdog_ms`,
    /// [`UdpParams::bridge_silence_ms`]). 1 ..= 60000 ms.
    pub timeout_ms: u32,
    /// The device's UDP address.
    pub addr: SocketAddr,
    /// The bridge's own address (port 0: any free port).
    pub bind: SocketAddr,
    /// Whether `hil run` starts the emulated device (`hil device`) when `addr` is on
    /// loopback (on a free port when the port is 0). `false`: never — a device under test
    /// may then listen on 127.0.0.x. An address off loopback is always taken for hardware.
    pub emulate: bool,
    /// What the sensor frames carry.
    pub encoding: Encoding,
    /// Internal clock and lockstep: a trigger not answered within this long is sent again
    /// (lockstep), or the tick is a miss (real time: capped at τ_io). 1 ..= 10000 ms.
    pub retry_ms: u32,
    /// Counts ↔ SI.
    pub calibration: Calibration,
    /// The emulated device's network faults.
    pub faults: NetFaultParams,
}

impl Default for UdpParams {
    fn default() -> Self {
        Self {
            clock: ClockSource::Internal,
            timeout_ms: 100,
            addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            emulate: true,
            encoding: Encoding::Si,
            retry_ms: 20,
            calibration: Calibration::default(),
            faults: NetFaultParams::default(),
        }
    }
}

/// The device's watchdog is this many times the bridge's silence limit: a device that
/// follows the rule is still there, listening, when the bridge's `SAFE` comes.
pub const DEVICE_WATCHDOG_FACTOR: u64 = 2;

impl UdpParams {
    /// Whether `hil run` starts the emulated device for this block.
    pub fn emulated(&self) -> bool {
        self.emulate && self.addr.ip().is_loopback()
    }

    /// How long the bridge accepts no valid frame before the device is lost (ms). Real
    /// time: `timeout_ms`. Lockstep: at least `timing.watchdog_ms` — as long as the rest of
    /// the stack waits for a peer whose process it cannot see (a device is on the other end
    /// of a socket), so a busy host does not end a lockstep run.
    pub fn bridge_silence_ms(&self, mode: Mode, watchdog_ms: u32) -> u64 {
        match mode {
            Mode::Realtime => self.timeout_ms as u64,
            Mode::Lockstep => (self.timeout_ms as u64).max(watchdog_ms as u64),
        }
    }

    /// The device's own watchdog on the bridge (ms): [`DEVICE_WATCHDOG_FACTOR`] times the
    /// bridge's silence limit. In lockstep the bridge may also send nothing while it waits
    /// for a starved controller (up to `ALIVE_SILENCE_FACTOR` watchdogs) or a full logger
    /// (`logger.stall_ms`): the device waits at least that long, and 1 s more.
    pub fn device_watchdog_ms(&self, mode: Mode, watchdog_ms: u32, logger_stall_ms: u32) -> u64 {
        let rule = DEVICE_WATCHDOG_FACTOR * self.bridge_silence_ms(mode, watchdog_ms);
        match mode {
            Mode::Realtime => rule,
            Mode::Lockstep => {
                rule.max(hil_node::ALIVE_SILENCE_FACTOR * watchdog_ms as u64 + logger_stall_ms as u64 + 1000)
            }
        }
    }

    /// Range checks (keys under `io.`).
    pub fn validate(&self, valve_limit_v: f64, mode: Mode, errors: &mut Vec<RangeError>) {
        let c = &self.calibration;
        c.position.validate("io.calibration.position", 1e-2, errors);
        c.p1.validate("io.calibration.p1", 1e6, errors);
        c.p2.validate("io.calibration.p2", 1e6, errors);
        c.valve.validate("io.calibration.valve", valve_limit_v, errors);
        let f = &self.faults;
        for (key, p) in [("loss", f.loss), ("duplicate", f.duplicate), ("reorder", f.reorder), ("garbage", f.garbage)] {
            check_range(errors, &format!("io.faults.{key}"), p, 0.0, 1.0, "(a share)");
        }
        if !(1..=10_000).contains(&self.retry_ms) {
            errors.push(RangeError {
                key: "io.retry_ms".into(),
                message: format!("{} is out of range: allowed 1 ..= 10000 ms", self.retry_ms),
            });
        }
        if !(1..=60_000).contains(&self.timeout_ms) {
            errors.push(RangeError {
                key: "io.timeout_ms".into(),
                message: format!("{} is out of range: allowed 1 ..= 60000 ms", self.timeout_ms),
            });
        }
        if self.addr.port() == 0 && !self.emulated() {
            errors.push(RangeError {
                key: "io.addr".into(),
                message: format!(
                    "{}: port 0 names no device; a device the launcher does not emulate (io.emulate = false, or an address off loopback) needs its own port, 1 ..= 65535",
                    self.addr
                ),
            });
        }
        if self.clock == ClockSource::External && mode == Mode::Lockstep {
            errors.push(RangeError {
                key: "io.clock".into(),
                message: "\"external\" is allowed only with run.mode = \"realtime\" (in lockstep the bridge steps the device)".into(),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_device_not_emulated_needs_its_port() {
        let mut p = UdpParams { emulate: false, ..UdpParams::default() };
        let mut e = Vec::new();
        p.validate(10.0, Mode::Lockstep, &mut e);
        assert_eq!(e.iter().map(|e| e.key.as_str()).collect::<Vec<_>>(), ["io.addr"], "{e:?}");
        assert!(e[0].message.contains("port 0") && e[0].message.contains("1 ..= 65535"));
        p.addr = "127.0.0.1:9000".parse().unwrap();
        e.clear();
        p.validate(10.0, Mode::Lockstep, &mut e);
        assert!(e.is_empty(), "{e:?}");
        // emulated on loopback: the launcher picks a free port per run
        e.clear();
        UdpParams::default().validate(10.0, Mode::Lockstep, &mut e);
        assert!(e.is_empty(), "{e:?}");
    }

    #[test]
    fn counts_round_trip_to_within_half_a_count_and_out_of_range_counts_are_refused() {
        let c = Calibration::default();
        for x in [-0.0399, -1.23456e-3, 0.0, 7.77777e-5, 0.0399] {
            let n = c.position.count(x);
            let back = c.position.si(n).unwrap();
            assert!((back - x).abs() <= 0.5e-7 + 1e-18, "{x} → {n} → {back}");
        }
        for p in [0.0, 1.0e6, 5.123e6, 19.99e6] {
            let back = c.p1.si(c.p1.count(p)).unwrap();
            assert!((back - p).abs() <= 0.5 * 20e6 / 65535.0 + 1e-9, "{p} → {back}");
        }
        assert_eq!(c.p1.count(25e6), 65535, "clamped at full scale");
        assert_eq!(c.p1.si(65536), None);
        assert_eq!(c.p1.si(-1), None);
        assert_eq!(c.position.si(500_001), None);
        // a reversed channel
        let r = InputChannel { sign: -1.0, offset: 100.0, ..c.position };
        assert_eq!(r.si(r.count(0.01)).map(|x| (x - 0.01).abs() < 1e-7), Some(true));
        assert_eq!(r.count(0.0), 100);
    }

    #[test]
    fn the_valve_dac_spans_plus_minus_10v_with_0v_exactly_at_a_code() {
        let v = OutputChannel::default();
        assert_eq!((v.code(-10.0), v.code(10.0)), (1, 65535));
        assert_eq!((v.code(-10.001), v.code(20.0)), (0, 65535));
        assert_eq!(v.code(f64::NAN), v.code(0.0));
        assert_eq!((v.code(0.0), v.volts(32768)), (32768, 0.0), "0 V is a code, exactly");
        for u in [-9.5, -0.001, 0.3, 4.2] {
            assert!((v.volts(v.code(u)) - u).abs() <= 0.5 * v.gain_v_per_count + 1e-12, "{u}");
        }
        let mut e = Vec::new();
        UdpParams::default().validate(10.0, Mode::Realtime, &mut e);
        assert!(e.is_empty(), "{e:?}");
        let narrow = OutputChannel { gain_v_per_count: 10.0 / 65535.0, ..v };
        let p =
            UdpParams { calibration: Calibration { valve: narrow, ..Calibration::default() }, ..UdpParams::default() };
        p.validate(10.0, Mode::Realtime, &mut e);
        assert_eq!(e.len(), 1);
        assert_eq!(e[0].key, "io.calibration.valve.offset");
        assert!(e[0].message.contains("±plant.valve_limit_v"), "{}", e[0].message);
    }
}
