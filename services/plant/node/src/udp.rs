//! The UDP bridge: [`PlantIo`] over the datagram protocol of `hil_interfaces::device`, to
//! `hil device` or to hardware that speaks it. The clock owner's loop, the timing contract,
//! the envelope and the safe state stay the harness's; this file only moves frames.
//!
//! * **Internal clock** (`plant.clock = "internal"`, and lockstep): `read(k)` sends
//!   TRIGGER k and waits for frame k — in real time at most τ_io (then the tick has no
//!   reading: a miss), in lockstep re-sending the trigger every `plant.device.retry_ms`.
//! * **External clock**: the device samples on its own clock (started by TRIGGER 0); frame
//!   k defines t_k. A frame that skips ticks leaves them without a reading.
//! * Either way: no valid frame for `plant.device_timeout_ms` and the device is lost
//!   (0 V, `DeviceSilent`); a frame flagged `DEVICE_FAULT` ends the run (`DeviceFault`);
//!   a raw count outside its calibration ends it (`SensorCountRange`). Malformed,
//!   wrong-version and replayed datagrams are counted and dropped.
use std::net::{SocketAddr, UdpSocket};

use hil_interfaces::device::*;
use hil_interfaces::FaultDetail;
use hil_model::EndStop;
use hil_plant::{Calibration, PlantIo, Read, Reading, Sampled};
use hil_runtime::monotonic_ns;
use hil_scenario::{Mode, Scenario};

/// Waits until `sock` has a datagram or `timeout_ns` passed; `true` when readable. A
/// socket's own read time-out (`SO_RCVTIMEO`) counts in scheduler ticks (4 ms at HZ = 250),
/// far too coarse for a 500 µs period: `ppoll` takes nanoseconds.
pub fn wait_readable(sock: &UdpSocket, timeout_ns: u64) -> bool {
    use std::os::fd::AsRawFd;
    let mut fd = libc::pollfd { fd: sock.as_raw_fd(), events: libc::POLLIN, revents: 0 };
    let ts = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask
    let n = unsafe { libc::ppoll(&mut fd, 1, &ts, std::ptr::null()) };
    n > 0 && fd.revents & libc::POLLIN != 0
}

/// How far ahead of the awaited tick a frame may be in real time (lost frames); anything
/// further is not this device's sequence and is dropped ([`place`]). Lockstep: none.
pub const MAX_FRAME_LEAD: u64 = 16;

/// What the bridge counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeCounters {
    /// Sensor frames taken (for their tick or one ahead of it).
    pub frames: u64,
    /// Datagrams refused by the decoder (truncated, oversized, bad magic, unknown kind,
    /// non-finite).
    pub malformed: u64,
    /// Frames of another protocol version.
    pub wrong_version: u64,
    /// Frames for a tick already past (duplicates, reordered, late, replayed).
    pub replayed: u64,
    /// Frames too far ahead to be lost ones' successors (a restarted device, a stray
    /// datagram).
    pub out_of_sequence: u64,
    /// Ticks without a reading (lost or late frames).
    pub missing: u64,
    /// Frames in which the device said it held the previous command.
    pub device_missed_commands: u64,
    /// Triggers sent again (lockstep).
    pub retries: u64,
}

/// The bridge's end of the link.
pub struct UdpIo {
    sock: UdpSocket,
    device: SocketAddr,
    external: bool,
    lockstep: bool,
    calibration: Calibration,
    valve_limit_v: f64,
    timeout_ns: u64,
    retry_ns: u64,
    tau_ns: u64,
    max_lead: u64,
    newest: Option<u64>,
    stash: Option<SensorFrame>,
    last_valid_ns: Option<u64>,
    heard: bool,
    shut: bool,
    counters: BridgeCounters,
    last: Option<SensorFrame>,
    buf: [u8; MAX_FRAME_BYTES + 1],
}

impl UdpIo {
    /// Binds `plant.device.bind` and aims at `plant.device.addr`.
    pub fn open(s: &Scenario) -> std::io::Result<Self> {
        let p = &s.plant;
        let sock = UdpSocket::bind(p.device.bind)?;
        sock.set_nonblocking(true)?;
        Ok(Self {
            sock,
            device: p.device.addr,
            external: s.device_clock(),
            lockstep: s.run.mode == Mode::Lockstep,
            calibration: p.device.calibration,
            valve_limit_v: p.valve_limit_v,
            timeout_ns: p.device_timeout_ms as u64 * 1_000_000,
            retry_ns: p.device.retry_ms as u64 * 1_000_000,
            tau_ns: s.timing.io_delay_us as u64 * 1000,
            max_lead: if s.run.mode == Mode::Lockstep { 0 } else { MAX_FRAME_LEAD },
            newest: None,
            stash: None,
            last_valid_ns: None,
            heard: false,
            shut: false,
            counters: BridgeCounters::default(),
            last: None,
            buf: [0; MAX_FRAME_BYTES + 1],
        })
    }

    /// Counters so far.
    pub fn counters(&self) -> BridgeCounters {
        self.counters
    }

    fn send(&self, bytes: &[u8]) {
        // a send that fails (no route, buffer full) is a lost datagram, like on the wire
        let _ = self.sock.send_to(bytes, self.device);
    }

    fn trigger(&self, k: u64) {
        let mut b = [0u8; TRIGGER_FRAME_BYTES];
        let n = encode_trigger(k, &mut b);
        self.send(&b[..n]);
    }

    /// The next sensor frame for tick `k` or a little ahead of it, until `until_ns`. Only
    /// such a frame is a sign of life: late and stray ones are counted and dropped.
    fn receive(&mut self, k: u64, until_ns: u64) -> Option<SensorFrame> {
        if let Some(f) = self.stash.take() {
            if f.tick >= k {
                return Some(f);
            }
        }
        loop {
            let now = monotonic_ns();
            if now >= until_ns {
                return None;
            }
            let n = match self.sock.recv_from(&mut self.buf) {
                Ok((n, _)) => n,
                Err(_) => {
                    // nothing there (non-blocking): wait for it, to the nanosecond
                    wait_readable(&self.sock, until_ns - now);
                    continue;
                }
            };
            match decode(&self.buf[..n]) {
                Ok(Frame::Sensor(f)) => match place(k, f.tick, self.max_lead) {
                    Placement::Now | Placement::Ahead => {
                        self.counters.frames += 1;
                        self.heard = true;
                        self.newest = Some(f.tick);
                        self.last_valid_ns = Some(monotonic_ns());
                        return Some(f);
                    }
                    Placement::Stale => self.counters.replayed += 1,
                    Placement::OutOfSequence => self.counters.out_of_sequence += 1,
                },
                Ok(_) => self.counters.malformed += 1, // a bridge → device kind: not for us
                Err(FrameError::Version(_)) => self.counters.wrong_version += 1,
                Err(_) => self.counters.malformed += 1,
            }
        }
    }

    fn silent_since(&self, now: u64) -> bool {
        now.saturating_sub(self.last_valid_ns.unwrap_or(now)) >= self.timeout_ns
    }

    /// The last sensor frame taken as a reading (its raw counts, for commissioning).
    pub fn last_frame(&self) -> Option<SensorFrame> {
        self.last
    }

    /// Frame `f` as the reading of its tick, or the fault it carries.
    fn reading(&mut self, f: &SensorFrame) -> Read {
        self.last = Some(*f);
        if f.status & device_status::DEVICE_FAULT != 0 {
            return Read::Fault(FaultDetail::DeviceFault);
        }
        if f.status & device_status::COMMAND_MISSED != 0 {
            self.counters.device_missed_commands += 1;
        }
        let c = &self.calibration;
        let (position_m, p1_pa, p2_pa, velocity) = match f.channels {
            Channels::Si { position_m, p1_pa, p2_pa, velocity_m_per_s } => {
                (position_m, p1_pa, p2_pa, Some(velocity_m_per_s))
            }
            Channels::Counts { position, p1, p2 } => match (c.position.si(position), c.p1.si(p1), c.p2.si(p2)) {
                (Some(x), Some(p1), Some(p2)) => (x, p1, p2, None),
                _ => return Read::Fault(FaultDetail::SensorCountRange),
            },
        };
        let velocity_m_per_s = velocity.filter(|_| f.status & device_status::VELOCITY_VALID != 0);
        let end_stop = if f.status & device_status::END_STOP_LOW != 0 {
            EndStop::Lower
        } else if f.status & device_status::END_STOP_HIGH != 0 {
            EndStop::Upper
        } else {
            EndStop::Free
        };
        Read::Sampled(Sampled {
            reading: Reading { position_m, p1_pa, p2_pa, velocity_m_per_s },
            end_stop,
            truth: (f.status & device_status::TRUTH_VALID != 0).then_some(f.truth),
        })
    }
}

impl PlantIo for UdpIo {
    fn read(&mut self, k: u64) -> Read {
        let called = monotonic_ns();
        if self.last_valid_ns.is_none() {
            // the silence is counted from the first request
            self.last_valid_ns = Some(called);
        }
        // real time, internal clock: the controller must have sample k before t_k + τ_io
        let give_up = if self.lockstep || self.external { u64::MAX } else { called + self.tau_ns };
        if !self.external || !self.heard {
            // external: trigger 0 starts the device's clock, sent until it answers
            self.trigger(if self.external { 0 } else { k });
        }
        let mut retry_at = called + self.retry_ns;
        loop {
            match self.receive(k, give_up.min(retry_at)) {
                Some(f) if f.tick == k => return self.reading(&f),
                Some(f) => {
                    // ticks before f never came: k is without a reading, f waits
                    self.stash = Some(f);
                    self.counters.missing += 1;
                    return Read::Missing;
                }
                None => {
                    let now = monotonic_ns();
                    if self.silent_since(now) {
                        return Read::Fault(FaultDetail::DeviceSilent);
                    }
                    if now >= give_up {
                        self.counters.missing += 1;
                        return Read::Missing;
                    }
                    if now >= retry_at {
                        // lockstep: the trigger or its answer was lost; external: the
                        // device has not started yet
                        if !self.external || !self.heard {
                            self.trigger(if self.external { 0 } else { k });
                            self.counters.retries += 1;
                        }
                        retry_at = now + self.retry_ns;
                    }
                }
            }
        }
    }

    fn apply(&mut self, k: u64, u_v: f64) {
        let frame = CommandFrame {
            tick: k,
            flags: 0,
            dac_code: self.calibration.valve.code(u_v),
            valve_voltage_v: u_v,
            bridge_time_ns: monotonic_ns(),
        };
        let mut b = [0u8; COMMAND_FRAME_BYTES];
        let n = frame.encode(&mut b);
        self.send(&b[..n]);
    }

    fn saturate(&self, u_v: f64) -> f64 {
        hil_plant::saturate_valve(u_v, self.valve_limit_v)
    }

    fn shutdown(&mut self) {
        self.shut = true;
        let frame = CommandFrame {
            tick: self.newest.map_or(0, |t| t + 1),
            flags: command_flags::SAFE,
            dac_code: self.calibration.valve.code(0.0),
            valve_voltage_v: 0.0,
            bridge_time_ns: monotonic_ns(),
        };
        let mut b = [0u8; COMMAND_FRAME_BYTES];
        let n = frame.encode(&mut b);
        // three times: a lost datagram must not leave the valve open (the device's own
        // watchdog is the last line)
        for _ in 0..3 {
            self.send(&b[..n]);
        }
    }

    fn paced_by_device(&self) -> bool {
        self.external
    }

    fn report(&self) -> Option<String> {
        let c = self.counters;
        Some(format!(
            "udp bridge to {}: {} frames, {} ticks without a reading, {} replayed, {} out of sequence, {} malformed, {} wrong version, {} retries, {} commands the device missed",
            self.device,
            c.frames,
            c.missing,
            c.replayed,
            c.out_of_sequence,
            c.malformed,
            c.wrong_version,
            c.retries,
            c.device_missed_commands
        ))
    }
}

impl Drop for UdpIo {
    /// A bridge that ends by an error path still leaves the valve at 0 V.
    fn drop(&mut self) {
        if !self.shut {
            self.shutdown();
        }
    }
}
