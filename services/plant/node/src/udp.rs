//! The UDP bridge: [`PlantIo`] over the datagram protocol of `hil_interfaces::device`, to
//! `hil device` or to hardware that speaks it. The clock owner's loop, the timing contract,
//! the envelope and the safe state stay the harness's; this file only moves frames.
//!
//! * **Internal clock** (`plant.clock = "internal"`, and lockstep): `read(k)` sends
//!   TRIGGER k and waits for frame k — in real time at most τ_io (then the tick has no
//!   reading: a miss), in lockstep re-sending the trigger every `plant.device.retry_ms`.
//! * **External clock**: the device samples on its own clock (started by TRIGGER 0); frame
//!   k defines t_k. A frame that skips ticks leaves them without a reading. A frame older
//!   than one period when the bridge reads it (the bridge fell behind, e.g. a host stall
//!   left frames queued in its socket; [`FrameClock`]) is dropped and counted as stale:
//!   the bridge catches up instead of working through the past.
//! * Either way: no valid frame for the bridge's silence limit (`plant.io.timeout_ms`; in
//!   lockstep at least `timing.watchdog_ms`) and the device is lost (0 V, `DeviceSilent`);
//!   a frame flagged `DEVICE_FAULT` ends the run (`DeviceFault`, end reason
//!   `device_fault`); a raw count outside its calibration ends it (`SensorCountRange`); a
//!   command that cannot be sent ends it (`DeviceWrite`). Malformed, wrong-version and
//!   replayed datagrams are counted and dropped.
use std::net::{SocketAddr, UdpSocket};

use hil_interfaces::device::*;
use hil_interfaces::FaultDetail;
use hil_model::EndStop;
use hil_plant::{Calibration, Emulation, IoError, PlantIo, Read, Reading, Sampled, UdpParams};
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
    /// Frames older than one period when read (external clock): dropped, their ticks held.
    pub stale: u64,
    /// Triggers the socket refused to send (a lost trigger: the tick waits or misses).
    pub send_errors: u64,
}

/// The device's clock as the bridge sees it (external clock): a frame stamped
/// `device_time_ns` and read at `now_ns` (the bridge's clock) is
/// `now − device_time − offset` old, the offset being the least transit seen so far (the
/// frame that came quickest). The estimate creeps up by [`FrameClock::CREEP_PPM`] of a
/// period per frame, so a device clock that runs slower than the bridge's is followed;
/// one that runs faster lowers the least transit by itself. Pure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameClock {
    offset_ns: Option<i128>,
    creep_ns: i128,
    period_ns: u64,
}

impl FrameClock {
    /// Drift followed, in parts per million of the period per frame: 1000 ppm follows a
    /// device clock up to 0.1 % slower than the bridge's (crystals are within ±50 ppm),
    /// while a backlog of n frames read at once lets the estimate creep by only n·T/1000.
    pub const CREEP_PPM: u64 = 1000;

    /// A device sampling every `period_ns`.
    pub fn new(period_ns: u64) -> Self {
        Self { offset_ns: None, creep_ns: (period_ns * Self::CREEP_PPM / 1_000_000) as i128, period_ns }
    }

    /// How old the frame stamped `device_time_ns` is, read at `now_ns`.
    pub fn age_ns(&mut self, now_ns: u64, device_time_ns: u64) -> u64 {
        let transit = now_ns as i128 - device_time_ns as i128;
        let offset = self.offset_ns.map_or(transit, |o| (o + self.creep_ns).min(transit));
        self.offset_ns = Some(offset);
        (transit - offset) as u64
    }

    /// Whether that frame is stale: older than one period, so a newer one is already due.
    pub fn stale(&mut self, now_ns: u64, device_time_ns: u64) -> bool {
        self.age_ns(now_ns, device_time_ns) > self.period_ns
    }
}

/// The bridge's end of the link.
pub struct UdpIo {
    sock: UdpSocket,
    device: SocketAddr,
    external: bool,
    lockstep: bool,
    calibration: Calibration,
    timeout_ns: u64,
    retry_ns: u64,
    tau_ns: u64,
    max_lead: u64,
    newest: Option<u64>,
    /// A frame read ahead of its tick, and whether it was stale when read.
    stash: Option<(SensorFrame, bool)>,
    frame_clock: FrameClock,
    last_valid_ns: Option<u64>,
    /// When the current tick's frame was first asked for (internal clock: the silence
    /// counts from the request, not from a wait for a command in between).
    asked_ns: u64,
    heard: bool,
    shut: bool,
    counters: BridgeCounters,
    last: Option<SensorFrame>,
    buf: [u8; MAX_FRAME_BYTES + 1],
}

impl UdpIo {
    /// Binds `plant.io.bind` and aims at `plant.io.addr`.
    pub fn open(p: &UdpParams, s: &Scenario) -> std::io::Result<Self> {
        let sock = UdpSocket::bind(p.bind)?;
        sock.set_nonblocking(true)?;
        Ok(Self {
            sock,
            device: p.addr,
            external: s.device_clock(),
            lockstep: s.run.mode == Mode::Lockstep,
            calibration: p.calibration,
            timeout_ns: s.bridge_silence_ms(p) * 1_000_000,
            retry_ns: p.retry_ms as u64 * 1_000_000,
            tau_ns: s.timing.io_delay_us as u64 * 1000,
            max_lead: if s.run.mode == Mode::Lockstep { 0 } else { MAX_FRAME_LEAD },
            newest: None,
            stash: None,
            frame_clock: FrameClock::new(s.timing.period_ns()),
            last_valid_ns: None,
            asked_ns: 0,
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

    fn send(&self, bytes: &[u8]) -> std::io::Result<()> {
        self.sock.send_to(bytes, self.device).map(|_| ())
    }

    fn trigger(&mut self, k: u64) {
        let mut b = [0u8; TRIGGER_FRAME_BYTES];
        let n = encode_trigger(k, &mut b);
        // a trigger that cannot go out is a lost one: the tick retries (lockstep) or misses
        if self.send(&b[..n]).is_err() {
            self.counters.send_errors += 1;
        }
    }

    /// The next sensor frame for tick `k` or a little ahead of it, until `until_ns`, and
    /// whether it is stale. Only a fresh such frame is a sign of life: late and stray ones
    /// are counted and dropped.
    fn receive(&mut self, k: u64, until_ns: u64) -> Option<(SensorFrame, bool)> {
        if let Some((f, stale)) = self.stash.take() {
            if f.tick >= k {
                return Some((f, stale));
            }
        }
        loop {
            // the socket first: a bridge that wakes late (a host stall) takes what is queued
            // before it calls the device silent
            let n = match self.sock.recv_from(&mut self.buf) {
                Ok((n, _)) => n,
                Err(_) => {
                    let now = monotonic_ns();
                    if now >= until_ns {
                        return None;
                    }
                    // nothing there (non-blocking): wait for it, to the nanosecond
                    wait_readable(&self.sock, until_ns - now);
                    continue;
                }
            };
            match decode(&self.buf[..n]) {
                Ok(Frame::Sensor(f)) => match place(k, f.tick, self.max_lead) {
                    Placement::Now | Placement::Ahead => {
                        let now = monotonic_ns();
                        let stale = self.external && self.frame_clock.stale(now, f.device_time_ns);
                        if stale {
                            self.counters.stale += 1;
                        } else {
                            self.counters.frames += 1;
                            self.last_valid_ns = Some(now);
                        }
                        self.heard = true;
                        self.newest = Some(f.tick);
                        return Some((f, stale));
                    }
                    Placement::Stale => self.counters.replayed += 1,
                    Placement::OutOfSequence => self.counters.out_of_sequence += 1,
                },
                Ok(_) => self.counters.malformed += 1, // a bridge → device kind: not for us
                Err(FrameError::Version(_)) => self.counters.wrong_version += 1,
                Err(_) => self.counters.malformed += 1,
            }
            // a flood of datagrams that are not ours does not hold the bridge past its time
            if monotonic_ns() >= until_ns {
                return None;
            }
        }
    }

    /// Whether the device has been silent for the limit: since its last fresh frame, and
    /// (internal clock) since the bridge asked for this tick's.
    fn silent_since(&self, now: u64) -> bool {
        let mut since = self.last_valid_ns.unwrap_or(now);
        if !self.external {
            since = since.max(self.asked_ns);
        }
        now.saturating_sub(since) >= self.timeout_ns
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
    type Params = UdpParams;

    fn configure(p: &UdpParams, s: &Scenario) -> Result<Self, IoError> {
        Self::open(p, s).map_err(|source| IoError::Configure { what: format!("plant.io.bind {}", p.bind), source })
    }

    fn read(&mut self, k: u64) -> Read {
        let called = monotonic_ns();
        self.asked_ns = called;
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
                // the bridge is behind the device's clock: drop the past, catch up
                Some((f, true)) if f.tick == k => {
                    self.last = Some(f);
                    // a device in its fault state ends the run, stale frame or not
                    if f.status & device_status::DEVICE_FAULT != 0 {
                        return Read::Fault(FaultDetail::DeviceFault);
                    }
                    return Read::Stale;
                }
                Some((f, false)) if f.tick == k => return self.reading(&f),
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

    fn write(&mut self, k: u64, u_v: f64) -> Result<(), IoError> {
        let frame = CommandFrame {
            tick: k,
            flags: 0,
            dac_code: self.calibration.valve.code(u_v),
            valve_voltage_v: u_v,
            bridge_time_ns: monotonic_ns(),
        };
        let mut b = [0u8; COMMAND_FRAME_BYTES];
        let n = frame.encode(&mut b);
        // a command that does not leave the host (no route, a full buffer, a firewall)
        // leaves the valve on an old command: a fault of the backend, not a lost datagram
        self.send(&b[..n]).map_err(IoError::Write)
    }

    fn deactivate(&mut self) {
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
        // watchdog is the last line; a send that fails here has nothing left to fall back on)
        for _ in 0..3 {
            if self.send(&b[..n]).is_err() {
                self.counters.send_errors += 1;
            }
        }
    }

    fn paces_loop(&self) -> bool {
        self.external
    }

    fn report(&self) -> Option<String> {
        let c = self.counters;
        Some(format!(
            "udp bridge to {}: {} frames, {} ticks without a reading, {} stale (older than a period, dropped), {} replayed, {} out of sequence, {} malformed, {} wrong version, {} retries, {} send errors, {} commands the device missed",
            self.device,
            c.frames,
            c.missing,
            c.stale,
            c.replayed,
            c.out_of_sequence,
            c.malformed,
            c.wrong_version,
            c.retries,
            c.send_errors,
            c.device_missed_commands
        ))
    }
}

/// A device has no physics of its own to step between reads and writes.
impl Emulation for UdpIo {}

impl Drop for UdpIo {
    /// A bridge that ends by an error path still leaves the valve at 0 V.
    fn drop(&mut self) {
        if !self.shut {
            self.deactivate();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: u64 = 500_000;

    #[test]
    fn a_frame_older_than_a_period_is_stale_whatever_the_clocks_offset() {
        // the device's clock 7 s behind the bridge's, 80 µs in transit
        let (offset, transit) = (7_000_000_000u64, 80_000u64);
        let mut c = FrameClock::new(T);
        let dev = |k: u64| 1_000_000 + k * T;
        let bridge = |k: u64| dev(k) + offset + transit;
        for k in 0..100 {
            assert!(!c.stale(bridge(k) + (k % 5) * 50_000, dev(k)), "on time (jitter up to 200 µs): {k}");
        }
        // a stall of 20 periods: frames 100..=119 are read one after another at once
        let woke = bridge(120);
        let stale: Vec<bool> = (100..=120).map(|k| c.stale(woke, dev(k))).collect();
        assert_eq!(stale.iter().filter(|s| **s).count(), 19, "{stale:?}");
        assert!(!stale[19] && !stale[20], "the last period's frame and the current one are fresh");
        // a device clock 50 ppm slower than the bridge's is followed, not taken for staleness
        let mut c = FrameClock::new(T);
        for k in 0..200_000u64 {
            let drift = k * T * 50 / 1_000_000;
            assert!(!c.stale(bridge(k) + drift, dev(k)), "{k}");
        }
    }

    /// A bridge that wakes past its deadline (a host stall) first takes what waits in its
    /// socket: a queued frame is a reading, not silence.
    #[test]
    fn a_frame_queued_during_a_stall_is_taken_even_past_the_deadline() {
        let device = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut s = Scenario::default();
        let udp = UdpParams { addr: device.local_addr().unwrap(), ..UdpParams::default() };
        s.plant.io = hil_scenario::device::IoParams::Udp(udp);
        let mut io = UdpIo::configure(&udp, &s).unwrap();
        let f = SensorFrame {
            tick: 0,
            status: 0,
            device_time_ns: 0,
            channels: Channels::Si { position_m: 0.001, p1_pa: 5e6, p2_pa: 5e6, velocity_m_per_s: 0.0 },
            truth: [0.0; 4],
        };
        let mut b = [0u8; SENSOR_FRAME_BYTES];
        f.encode(&mut b);
        device.send_to(&b, io.sock.local_addr().unwrap()).unwrap();
        // the datagram is in the socket once it is readable
        assert!(wait_readable(&io.sock, 5_000_000_000));
        let got = io.receive(0, 0).map(|(f, stale)| (f.tick, stale));
        assert_eq!(got, Some((0, false)));
        assert_eq!(io.receive(1, 0).map(|(f, _)| f.tick), None, "nothing more queued");
    }

    /// The bridge with an external clock against a device socket the test drives: after a
    /// stall, the frames queued meanwhile are dropped as stale and counted, the ticks held
    /// (not counted towards the no-reading limit), and the bridge goes on with the fresh one.
    #[test]
    fn after_a_stall_the_frames_queued_are_dropped_as_stale_and_counted() {
        let device = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut s = Scenario::default();
        // a 50 ms period: the test thread may be descheduled for far longer than the run's
        // 500 µs between sending a frame and reading it on a busy host
        s.timing.period_us = 50_000;
        const T: u64 = 50_000_000;
        let udp = UdpParams {
            addr: device.local_addr().unwrap(),
            clock: hil_scenario::device::ClockSource::External,
            timeout_ms: 5000,
            ..UdpParams::default()
        };
        s.plant.io = hil_scenario::device::IoParams::Udp(udp);
        let mut io = UdpIo::configure(&udp, &s).unwrap();
        let bridge = io.sock.local_addr().unwrap();
        let send = |k: u64, device_time_ns: u64| {
            let f = SensorFrame {
                tick: k,
                status: device_status::VELOCITY_VALID,
                device_time_ns,
                channels: Channels::Si { position_m: 0.0, p1_pa: 5e6, p2_pa: 5e6, velocity_m_per_s: 0.0 },
                truth: [0.0; 4],
            };
            let mut b = [0u8; SENSOR_FRAME_BYTES];
            f.encode(&mut b);
            device.send_to(&b, bridge).unwrap();
        };
        // on time: each frame stamped as it is sent (the same clock here)
        for k in 0..5 {
            send(k, monotonic_ns());
            assert!(matches!(io.read(k), Read::Sampled(_)), "{k}");
        }
        // the bridge was away for 10 periods: frames 5..=14 wait in its socket, then 15
        let t0 = monotonic_ns();
        for k in 5..15 {
            send(k, t0 - (15 - k) * T);
        }
        send(15, t0);
        let reads: Vec<Read> = (5..=15).map(|k| io.read(k)).collect();
        assert!(reads[..9].iter().all(|r| *r == Read::Stale), "{reads:?}");
        assert!(matches!(reads[10], Read::Sampled(_)), "the current frame is taken: {reads:?}");
        let c = io.counters();
        assert!((9..=10).contains(&c.stale), "{c:?}");
        assert_eq!((c.frames + c.stale, c.missing), (16, 0));
        assert!(io.report().unwrap().contains(&format!("{} stale", c.stale)));
    }
}
