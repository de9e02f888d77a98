//! The emulated I/O device behind the datagram protocol (`hil device`): the same cylinder
//! physics as [`SimIo`](crate::SimIo), driven by frames instead of calls. Pure: the shell
//! owns the socket and the clock, this core decides what each frame does.
//!
//! Per tick k, in the timing contract's order: `sample(k)` first completes tick k−1 — its
//! second segment [t_(k−1) + τ_io, t_k) with command k−1 if it came, else holding k−2
//! (`COMMAND_MISSED` in frame k) — then reads the sensors at t_k and integrates
//! [t_k, t_k + τ_io) with command k−1. A command therefore acts from t_k + τ_io in the
//! emulated physics if it arrives any time before the next sample, which is what the bridge's
//! own deadline (t_k + τ_io) guarantees. The cylinder *is* a [`SimIo`], stepped in the same
//! order, so over SI frames a lockstep run through UDP is bit-identical to `plant.io.kind = "sim"`.
use hil_interfaces::device::{command_flags, device_status, Channels, CommandFrame, SensorFrame};
use hil_model::{CylinderParams, EndStop};

use crate::io::{Emulation, PlantIo, Read, SimIo};
use crate::physics::Plant;
use hil_scenario::device::{Calibration, Encoding, UdpParams};
use hil_scenario::plant::{PlantParams, SensorParams, UncertaintyParams};

/// What the device counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeviceCounters {
    /// Samples sent (frames, not counting repeats).
    pub samples: u64,
    /// Commands applied.
    pub commands: u64,
    /// Periods that held the previous command because none came.
    pub commands_missed: u64,
    /// Commands for a tick already completed (late or duplicated): dropped.
    pub commands_stale: u64,
    /// Commands for a tick not yet sampled: dropped.
    pub commands_future: u64,
}

/// The device's state between frames.
#[derive(Debug, Clone)]
pub struct DeviceCore {
    /// The emulated cylinder, stepped exactly as the plant process steps it.
    sim: SimIo,
    encoding: Encoding,
    calibration: Calibration,
    tick: Option<u64>,
    u_prev: f64,
    pending: Option<f64>,
    safe: bool,
    last: Option<SensorFrame>,
    counters: DeviceCounters,
}

impl DeviceCore {
    /// The device's cylinder at rest, before its first sample; `udp` is the link's block
    /// (its encoding and calibration).
    pub fn new(
        model: &CylinderParams,
        plant: &PlantParams,
        uncertainty: &UncertaintyParams,
        sensor: &SensorParams,
        udp: &UdpParams,
        period_s: f64,
        io_delay_s: f64,
    ) -> Self {
        Self {
            sim: SimIo::new(model, plant, uncertainty, sensor, period_s, io_delay_s),
            encoding: udp.encoding,
            calibration: udp.calibration,
            tick: None,
            u_prev: 0.0,
            pending: None,
            safe: false,
            last: None,
            counters: DeviceCounters::default(),
        }
    }

    /// The tick last sampled.
    pub fn tick(&self) -> Option<u64> {
        self.tick
    }

    /// Counters so far.
    pub fn counters(&self) -> DeviceCounters {
        self.counters
    }

    /// Whether the device is in its safe state for good (a `SAFE` command, or its watchdog).
    pub fn is_safe(&self) -> bool {
        self.safe
    }

    /// The frame last sent (a repeated trigger is answered with it).
    pub fn last_frame(&self) -> Option<SensorFrame> {
        self.last
    }

    /// The voltage acting on the valve now.
    pub fn valve_v(&self) -> f64 {
        self.u_prev
    }

    /// The emulated plant.
    pub fn plant(&self) -> &Plant {
        self.sim.plant()
    }

    /// Samples tick `k` (`device_time_ns`: the device clock now): completes the previous
    /// tick, reads the sensors, starts [t_k, t_k + τ_io) — [`SimIo`]'s `write`, `read` and
    /// `hold`, in the plant process's order. Ticks go up by one; the caller
    /// never asks for a tick twice (a repeated trigger gets [`DeviceCore::last_frame`]).
    pub fn sample(&mut self, k: u64, device_time_ns: u64) -> SensorFrame {
        let mut status = 0;
        if let Some(prev) = self.tick {
            let u = match self.pending.take() {
                Some(u) => u,
                // (in the safe state no command is expected)
                None if self.safe => 0.0,
                None => {
                    self.counters.commands_missed += 1;
                    status |= device_status::COMMAND_MISSED;
                    self.u_prev
                }
            };
            let u = if self.safe { 0.0 } else { u };
            self.sim.write(prev, u).expect("the emulated valve takes every command");
            self.u_prev = u;
        }
        let Read::Sampled(sampled) = self.sim.read(k) else { unreachable!("the emulated plant always has a reading") };
        let (r, x) = (sampled.reading, sampled.truth.expect("the emulated plant knows its state"));
        status |= match sampled.end_stop {
            EndStop::Free => 0,
            EndStop::Lower => device_status::END_STOP_LOW,
            EndStop::Upper => device_status::END_STOP_HIGH,
        };
        status |= device_status::TRUTH_VALID;
        if r.velocity_m_per_s.is_some() {
            status |= device_status::VELOCITY_VALID;
        }
        if self.safe {
            status |= device_status::DEVICE_FAULT;
        }
        let c = &self.calibration;
        let channels = match self.encoding {
            Encoding::Si => Channels::Si {
                position_m: r.position_m,
                p1_pa: r.p1_pa,
                p2_pa: r.p2_pa,
                velocity_m_per_s: r.velocity_m_per_s.unwrap_or(0.0),
            },
            Encoding::Counts => Channels::Counts {
                position: c.position.count(r.position_m),
                p1: c.p1.count(r.p1_pa),
                p2: c.p2.count(r.p2_pa),
            },
        };
        let frame = SensorFrame { tick: k, status, device_time_ns, channels, truth: x };
        self.sim.hold(self.u_prev);
        self.tick = Some(k);
        self.last = Some(frame);
        self.counters.samples += 1;
        frame
    }

    /// Takes a command frame: kept for the current tick (the first one wins), otherwise
    /// counted and dropped. `SAFE` puts the device in its safe state for good.
    pub fn command(&mut self, c: &CommandFrame) {
        if c.flags & command_flags::SAFE != 0 {
            self.go_safe();
            return;
        }
        match self.tick {
            Some(k) if c.tick == k && self.pending.is_none() => {
                let u = match self.encoding {
                    Encoding::Si => c.valve_voltage_v,
                    // a D/A device outputs the code's voltage (the quantisation is real)
                    Encoding::Counts => self.calibration.valve.volts(c.dac_code),
                };
                self.pending = Some(self.sim.plant().saturate(u));
                self.counters.commands += 1;
            }
            Some(k) if c.tick <= k => self.counters.commands_stale += 1,
            _ => self.counters.commands_future += 1,
        }
    }

    /// The device's own safe state: 0 V from now on, whatever comes.
    pub fn go_safe(&mut self) {
        self.safe = true;
        self.pending = Some(0.0);
        self.u_prev = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn core(encoding: Encoding) -> DeviceCore {
        DeviceCore::new(
            &CylinderParams::default(),
            &PlantParams::default(),
            &UncertaintyParams::default(),
            &SensorParams::default(),
            &UdpParams { encoding, ..UdpParams::default() },
            500e-6,
            100e-6,
        )
    }
    fn cmd(k: u64, u: f64) -> CommandFrame {
        CommandFrame { tick: k, flags: 0, dac_code: 0, valve_voltage_v: u, bridge_time_ns: 0 }
    }

    #[test]
    fn over_si_frames_the_device_is_the_sim_backend_bit_for_bit() {
        let mut d = core(Encoding::Si);
        let mut sim = SimIo::new(
            &CylinderParams::default(),
            &PlantParams::default(),
            &UncertaintyParams::default(),
            &SensorParams::default(),
            500e-6,
            100e-6,
        );
        let mut u_prev = 0.0;
        for k in 0..400u64 {
            let f = d.sample(k, 0);
            let Read::Sampled(s) = sim.read(k) else { panic!() };
            let Channels::Si { position_m, p1_pa, .. } = f.channels else { panic!() };
            assert_eq!((position_m, p1_pa, f.truth), (s.reading.position_m, s.reading.p1_pa, s.truth.unwrap()), "{k}");
            sim.hold(u_prev);
            let u = (k as f64 * 0.02).sin() * 2.0;
            if k % 11 != 5 {
                d.command(&cmd(k, u));
                sim.write(k, u).unwrap();
                u_prev = u;
            } else {
                // a command that never came: both hold
                sim.write(k, u_prev).unwrap();
            }
        }
        assert_eq!(d.counters().commands_missed, (0..399).filter(|k| k % 11 == 5).count() as u64);
    }

    #[test]
    fn late_duplicated_and_future_commands_are_counted_and_dropped_and_safe_is_for_good() {
        let mut d = core(Encoding::Si);
        d.sample(0, 0);
        d.command(&cmd(0, 1.0));
        d.command(&cmd(0, 9.0));
        d.command(&cmd(3, 9.0));
        d.sample(1, 0);
        assert_eq!(d.valve_v(), 1.0, "the first command of tick 0 acts");
        d.command(&cmd(0, 5.0));
        let c = d.counters();
        assert_eq!((c.commands, c.commands_stale, c.commands_future), (1, 2, 1));
        d.command(&CommandFrame { flags: command_flags::SAFE, ..cmd(1, 3.0) });
        let f = d.sample(2, 0);
        assert_eq!(d.valve_v(), 0.0);
        assert_ne!(f.status & device_status::DEVICE_FAULT, 0);
        d.command(&cmd(2, 4.0));
        d.sample(3, 0);
        assert_eq!(d.valve_v(), 0.0, "safe for good");
    }

    #[test]
    fn a_counts_device_quantises_its_readings_and_its_dac() {
        let mut d = core(Encoding::Counts);
        let c = Calibration::default();
        d.sample(0, 0);
        d.command(&CommandFrame { dac_code: c.valve.code(1.23456), ..cmd(0, 99.0) });
        let f = d.sample(1, 0);
        assert_eq!(d.valve_v(), c.valve.volts(c.valve.code(1.23456)), "the D/A's voltage, not the volts field");
        let Channels::Counts { position, p1, p2 } = f.channels else { panic!() };
        assert!((c.position.si(position).unwrap() - f.truth[0]).abs() <= 0.5e-7 + 1e-15);
        assert!((c.p1.si(p1).unwrap() - f.truth[2]).abs() <= 0.5 * 20e6 / 65535.0 + 1e-6);
        assert!((c.p2.si(p2).unwrap() - f.truth[3]).abs() <= 0.5 * 20e6 / 65535.0 + 1e-6);
    }
}
