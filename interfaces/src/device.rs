//! The datagram protocol between a DAQ bridge (the plant process with `plant.io = "udp"`)
//! and an I/O device: a real-time target, a microcontroller, a PLC, or `hil device`.
//!
//! One UDP datagram is one frame: a 16-byte [`Header`] and a body fixed by the kind. All
//! fields are little-endian; byte offsets are from the start of the datagram and are the
//! ones `interfaces/README.md` tabulates per frame (offset, type, unit, field), which
//! `tests/readme_tables.rs` checks against [`SensorFrame::encode`], [`CommandFrame::encode`]
//! and the bit constants here. Version 1:
//!
//! | kind | from | frame | bytes |
//! |---|---|---|---|
//! | 1 `SENSOR_SI` | device | readings in SI units ([`SensorFrame`]) | 96 |
//! | 2 `SENSOR_COUNTS` | device | raw A/D and encoder counts ([`SensorFrame`]) | 96 |
//! | 3 `COMMAND` | bridge | valve command for tick k, volts or D/A counts ([`CommandFrame`]) | 40 |
//! | 4 `TRIGGER` | bridge | "sample tick k now" (bridge's clock, and lockstep) | 16 |
//!
//! The tick is the sequence number: the device numbers its samples 0, 1, 2, … and a
//! command or trigger names the tick it belongs to. Decoding checks the magic, the
//! version, the kind, the exact length and that every SI value is finite; where a frame's
//! tick stands against the awaited one is [`place`]'s to judge.
//!
//! Pure: no sockets here, only bytes.

/// First four bytes of every frame: `HILD`.
pub const MAGIC: [u8; 4] = *b"HILD";
/// The protocol version this build speaks.
pub const VERSION: u16 = 1;
/// Size of the header.
pub const HEADER_BYTES: usize = 16;
/// Size of a sensor frame (either encoding).
pub const SENSOR_FRAME_BYTES: usize = 96;
/// Size of a command frame.
pub const COMMAND_FRAME_BYTES: usize = 40;
/// Size of a trigger frame (the header alone).
pub const TRIGGER_FRAME_BYTES: usize = HEADER_BYTES;
/// Largest frame: a receive buffer of this size holds any valid one (a longer datagram is
/// refused as such, not truncated silently).
pub const MAX_FRAME_BYTES: usize = SENSOR_FRAME_BYTES;

/// Frame kinds (header bytes 6..8).
pub mod kind {
    /// Device → bridge: readings in SI units (m, Pa, m/s).
    pub const SENSOR_SI: u16 = 1;
    /// Device → bridge: raw counts (encoder, 16-bit A/D), calibrated by the bridge.
    pub const SENSOR_COUNTS: u16 = 2;
    /// Bridge → device: the valve command of tick k.
    pub const COMMAND: u16 = 3;
    /// Bridge → device: sample tick k now.
    pub const TRIGGER: u16 = 4;
}

/// Status bits of a sensor frame (bytes 16..20).
pub mod device_status {
    /// The piston rests on the lower end stop (an emulator knows; a rig with limit switches).
    pub const END_STOP_LOW: u32 = 1 << 0;
    /// The piston rests on the upper end stop.
    pub const END_STOP_HIGH: u32 = 1 << 1;
    /// The velocity channel holds a measurement.
    pub const VELOCITY_VALID: u32 = 1 << 2;
    /// The truth block holds the emulated plant's true state (an emulator only: a real
    /// device has no truth and leaves it zero).
    pub const TRUTH_VALID: u32 = 1 << 3;
    /// The device held the previous command over the last period: command k−1 did not
    /// reach it in time.
    pub const COMMAND_MISSED: u32 = 1 << 4;
    /// The device is in its own fault state (valve at its safe output); it will not act on
    /// commands.
    pub const DEVICE_FAULT: u32 = 1 << 5;
}

/// Status bits of a command frame (bytes 16..20).
pub mod command_flags {
    /// Drive the valve to the safe state (0 V) and keep it there: the bridge's last frame.
    pub const SAFE: u32 = 1 << 0;
}

/// The 16-byte header of every frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// [`kind`].
    pub kind: u16,
    /// The tick the frame belongs to (its sequence number).
    pub tick: u64,
}

/// The channels of a sensor frame, in the encoding its kind says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Channels {
    /// SI: position (m), P1, P2 (Pa), velocity (m/s; valid with `VELOCITY_VALID`).
    Si {
        /// Position.
        position_m: f64,
        /// P1.
        p1_pa: f64,
        /// P2.
        p2_pa: f64,
        /// Velocity.
        velocity_m_per_s: f64,
    },
    /// Raw counts: encoder (signed), and the two pressure A/D converters.
    Counts {
        /// Position encoder count.
        position: i32,
        /// P1 A/D code.
        p1: i32,
        /// P2 A/D code.
        p2: i32,
    },
}

/// A sensor frame: device → bridge, once per tick.
///
/// | bytes | field |
/// |---|---|
/// | 0..16 | header (kind 1 or 2, tick k) |
/// | 16..20 | status u32 ([`device_status`]) |
/// | 20..24 | reserved, 0 |
/// | 24..32 | device_time_ns u64: the device's own clock at sampling |
/// | 32..64 | SI: position_m, p1_pa, p2_pa, velocity_m_per_s (f64); counts: position, p1, p2 (i32), 20 bytes 0 |
/// | 64..96 | truth (f64): x_m, v_m_per_s, p1_pa, p2_pa, valid with `TRUTH_VALID` |
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFrame {
    /// Tick k.
    pub tick: u64,
    /// [`device_status`] bits.
    pub status: u32,
    /// The device's clock at sampling (any epoch; differences are what count).
    pub device_time_ns: u64,
    /// The readings.
    pub channels: Channels,
    /// The emulated plant's true state at t_k (x, ẋ, P1, P2), if it has one.
    pub truth: [f64; 4],
}

/// A command frame: bridge → device, once per tick.
///
/// | bytes | field |
/// |---|---|
/// | 0..16 | header (kind 3, tick k) |
/// | 16..20 | flags u32 ([`command_flags`]) |
/// | 20..24 | D/A code i32 (the calibrated valve output) |
/// | 24..32 | valve_voltage_v f64 (the same command in volts) |
/// | 32..40 | bridge_time_ns u64: the bridge's clock when it sent the frame |
///
/// Both encodings travel: a device with a D/A converter writes the code, one with an
/// analogue output stage of its own (or an emulator) takes the volts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandFrame {
    /// Tick k.
    pub tick: u64,
    /// [`command_flags`].
    pub flags: u32,
    /// D/A code.
    pub dac_code: i32,
    /// Volts.
    pub valve_voltage_v: f64,
    /// The bridge's clock at sending.
    pub bridge_time_ns: u64,
}

/// Any frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Frame {
    /// Kind 1 or 2.
    Sensor(SensorFrame),
    /// Kind 3.
    Command(CommandFrame),
    /// Kind 4: sample tick k now.
    Trigger(u64),
}

/// Why a datagram is not a frame. Each is counted by the receiver, never fatal by itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Shorter than its header or its kind's body.
    #[error("truncated: {got} bytes, a frame of this kind has {want}")]
    Truncated {
        /// Received length.
        got: usize,
        /// Required length.
        want: usize,
    },
    /// Longer than its kind's frame.
    #[error("oversized: {got} bytes, a frame of this kind has {want}")]
    Oversized {
        /// Received length.
        got: usize,
        /// Required length.
        want: usize,
    },
    /// Not `HILD`.
    #[error("bad magic (not a frame of this protocol)")]
    Magic,
    /// Another protocol version.
    #[error("protocol version {0}, this build speaks {VERSION}")]
    Version(u16),
    /// Unknown kind.
    #[error("unknown frame kind {0}")]
    Kind(u16),
    /// An SI value (or the command's volts) is NaN or infinite.
    #[error("non-finite value in an SI field")]
    NonFinite,
}

fn put_header(buf: &mut [u8], kind: u16, tick: u64) {
    buf[0..4].copy_from_slice(&MAGIC);
    buf[4..6].copy_from_slice(&VERSION.to_le_bytes());
    buf[6..8].copy_from_slice(&kind.to_le_bytes());
    buf[8..16].copy_from_slice(&tick.to_le_bytes());
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}
fn i32_at(b: &[u8], at: usize) -> i32 {
    i32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}
fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}
fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

impl SensorFrame {
    /// Writes the frame into `buf` (at least [`SENSOR_FRAME_BYTES`]); returns its length.
    pub fn encode(&self, buf: &mut [u8]) -> usize {
        let b = &mut buf[..SENSOR_FRAME_BYTES];
        b.fill(0);
        let k = match self.channels {
            Channels::Si { position_m, p1_pa, p2_pa, velocity_m_per_s } => {
                for (i, v) in [position_m, p1_pa, p2_pa, velocity_m_per_s].iter().enumerate() {
                    b[32 + 8 * i..40 + 8 * i].copy_from_slice(&v.to_le_bytes());
                }
                kind::SENSOR_SI
            }
            Channels::Counts { position, p1, p2 } => {
                for (i, v) in [position, p1, p2].iter().enumerate() {
                    b[32 + 4 * i..36 + 4 * i].copy_from_slice(&v.to_le_bytes());
                }
                kind::SENSOR_COUNTS
            }
        };
        put_header(b, k, self.tick);
        b[16..20].copy_from_slice(&self.status.to_le_bytes());
        b[24..32].copy_from_slice(&self.device_time_ns.to_le_bytes());
        for (i, v) in self.truth.iter().enumerate() {
            b[64 + 8 * i..72 + 8 * i].copy_from_slice(&v.to_le_bytes());
        }
        SENSOR_FRAME_BYTES
    }
}

impl CommandFrame {
    /// Writes the frame into `buf` (at least [`COMMAND_FRAME_BYTES`]); returns its length.
    pub fn encode(&self, buf: &mut [u8]) -> usize {
        let b = &mut buf[..COMMAND_FRAME_BYTES];
        b.fill(0);
        put_header(b, kind::COMMAND, self.tick);
        b[16..20].copy_from_slice(&self.flags.to_le_bytes());
        b[20..24].copy_from_slice(&self.dac_code.to_le_bytes());
        b[24..32].copy_from_slice(&self.valve_voltage_v.to_le_bytes());
        b[32..40].copy_from_slice(&self.bridge_time_ns.to_le_bytes());
        COMMAND_FRAME_BYTES
    }
}

/// Writes a trigger for tick `k` into `buf`; returns its length.
pub fn encode_trigger(k: u64, buf: &mut [u8]) -> usize {
    put_header(&mut buf[..TRIGGER_FRAME_BYTES], kind::TRIGGER, k);
    TRIGGER_FRAME_BYTES
}

/// Reads one datagram.
pub fn decode(b: &[u8]) -> Result<Frame, FrameError> {
    if b.len() < HEADER_BYTES {
        // a short datagram with the wrong magic is not ours at all
        return Err(if b.len() >= 4 && b[0..4] != MAGIC {
            FrameError::Magic
        } else {
            FrameError::Truncated { got: b.len(), want: HEADER_BYTES }
        });
    }
    if b[0..4] != MAGIC {
        return Err(FrameError::Magic);
    }
    let version = u16::from_le_bytes([b[4], b[5]]);
    if version != VERSION {
        return Err(FrameError::Version(version));
    }
    let k = u16::from_le_bytes([b[6], b[7]]);
    let want = match k {
        kind::SENSOR_SI | kind::SENSOR_COUNTS => SENSOR_FRAME_BYTES,
        kind::COMMAND => COMMAND_FRAME_BYTES,
        kind::TRIGGER => TRIGGER_FRAME_BYTES,
        other => return Err(FrameError::Kind(other)),
    };
    if b.len() < want {
        return Err(FrameError::Truncated { got: b.len(), want });
    }
    if b.len() > want {
        return Err(FrameError::Oversized { got: b.len(), want });
    }
    let tick = u64_at(b, 8);
    let frame = match k {
        kind::SENSOR_SI | kind::SENSOR_COUNTS => {
            let channels = if k == kind::SENSOR_SI {
                Channels::Si {
                    position_m: f64_at(b, 32),
                    p1_pa: f64_at(b, 40),
                    p2_pa: f64_at(b, 48),
                    velocity_m_per_s: f64_at(b, 56),
                }
            } else {
                Channels::Counts { position: i32_at(b, 32), p1: i32_at(b, 36), p2: i32_at(b, 40) }
            };
            let status = u32_at(b, 16);
            let truth = [f64_at(b, 64), f64_at(b, 72), f64_at(b, 80), f64_at(b, 88)];
            let si_finite = match channels {
                Channels::Si { position_m, p1_pa, p2_pa, velocity_m_per_s } => {
                    [position_m, p1_pa, p2_pa, velocity_m_per_s].iter().all(|v| v.is_finite())
                }
                Channels::Counts { .. } => true,
            };
            let truth_finite = status & device_status::TRUTH_VALID == 0 || truth.iter().all(|v| v.is_finite());
            if !si_finite || !truth_finite {
                return Err(FrameError::NonFinite);
            }
            Frame::Sensor(SensorFrame { tick, status, device_time_ns: u64_at(b, 24), channels, truth })
        }
        kind::COMMAND => {
            let valve_voltage_v = f64_at(b, 24);
            if !valve_voltage_v.is_finite() {
                return Err(FrameError::NonFinite);
            }
            Frame::Command(CommandFrame {
                tick,
                flags: u32_at(b, 16),
                dac_code: i32_at(b, 20),
                valve_voltage_v,
                bridge_time_ns: u64_at(b, 32),
            })
        }
        _ => Frame::Trigger(tick),
    };
    Ok(frame)
}

/// Where a received frame's tick stands against the tick `k` a receiver awaits. Pure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// Tick k itself.
    Now,
    /// Up to `max_lead` ticks ahead: the ticks in between never came (lost frames).
    Ahead,
    /// Before k: a duplicate, a reordered or late datagram, or a replay. Dropped.
    Stale,
    /// Further ahead than any loss explains (a device restarted with another count, a stray
    /// datagram): dropped, and never taken for the sequence.
    OutOfSequence,
}

/// Places `tick` against the awaited `k`, allowing frames up to `max_lead` ticks ahead.
pub fn place(k: u64, tick: u64, max_lead: u64) -> Placement {
    if tick == k {
        Placement::Now
    } else if tick < k {
        Placement::Stale
    } else if tick - k <= max_lead {
        Placement::Ahead
    } else {
        Placement::OutOfSequence
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn si(k: u64) -> SensorFrame {
        SensorFrame {
            tick: k,
            status: device_status::VELOCITY_VALID | device_status::TRUTH_VALID,
            device_time_ns: 123_456_789,
            channels: Channels::Si { position_m: 0.0125, p1_pa: 5.1e6, p2_pa: 4.9e6, velocity_m_per_s: -0.02 },
            truth: [0.0124, -0.021, 5.11e6, 4.89e6],
        }
    }

    #[test]
    fn frames_round_trip_and_sit_at_the_documented_offsets() {
        let mut buf = [0u8; MAX_FRAME_BYTES];
        let f = si(7);
        assert_eq!(f.encode(&mut buf), 96);
        assert_eq!(&buf[0..4], b"HILD");
        assert_eq!(u16::from_le_bytes([buf[4], buf[5]]), 1);
        assert_eq!(u16::from_le_bytes([buf[6], buf[7]]), kind::SENSOR_SI);
        assert_eq!(u64_at(&buf, 8), 7);
        assert_eq!(u32_at(&buf, 16), 0b1100);
        assert_eq!(u64_at(&buf, 24), 123_456_789);
        assert_eq!(f64_at(&buf, 32), 0.0125);
        assert_eq!(f64_at(&buf, 56), -0.02);
        assert_eq!(f64_at(&buf, 64), 0.0124);
        assert_eq!(f64_at(&buf, 88), 4.89e6);
        assert_eq!(decode(&buf[..96]), Ok(Frame::Sensor(f)));

        let c = SensorFrame { channels: Channels::Counts { position: -25_000, p1: 13_107, p2: 65_535 }, ..si(8) };
        assert_eq!(c.encode(&mut buf), 96);
        assert_eq!(u16::from_le_bytes([buf[6], buf[7]]), kind::SENSOR_COUNTS);
        assert_eq!((i32_at(&buf, 32), i32_at(&buf, 36), i32_at(&buf, 40)), (-25_000, 13_107, 65_535));
        assert!(buf[44..64].iter().all(|&b| b == 0));
        assert_eq!(decode(&buf[..96]), Ok(Frame::Sensor(c)));

        let cmd = CommandFrame {
            tick: 9,
            flags: command_flags::SAFE,
            dac_code: 32_768,
            valve_voltage_v: -1.25,
            bridge_time_ns: 5,
        };
        assert_eq!(cmd.encode(&mut buf), 40);
        assert_eq!((u32_at(&buf, 16), i32_at(&buf, 20), f64_at(&buf, 24), u64_at(&buf, 32)), (1, 32_768, -1.25, 5));
        assert_eq!(decode(&buf[..40]), Ok(Frame::Command(cmd)));

        assert_eq!(encode_trigger(11, &mut buf), 16);
        assert_eq!(decode(&buf[..16]), Ok(Frame::Trigger(11)));
    }

    #[test]
    fn malformed_datagrams_are_refused_with_their_reason() {
        let mut buf = [0u8; MAX_FRAME_BYTES + 8];
        si(1).encode(&mut buf);
        assert_eq!(decode(&buf[..95]), Err(FrameError::Truncated { got: 95, want: 96 }));
        assert_eq!(decode(&buf[..97]), Err(FrameError::Oversized { got: 97, want: 96 }));
        assert_eq!(decode(&buf[..3]), Err(FrameError::Truncated { got: 3, want: 16 }));
        assert_eq!(decode(b"GET / HTTP/1.1"), Err(FrameError::Magic));
        let mut v = buf;
        v[4] = 2;
        assert_eq!(decode(&v[..96]), Err(FrameError::Version(2)));
        let mut v = buf;
        v[6] = 9;
        assert_eq!(decode(&v[..96]), Err(FrameError::Kind(9)));
        let mut v = buf;
        v[40..48].copy_from_slice(&f64::NAN.to_le_bytes());
        assert_eq!(decode(&v[..96]), Err(FrameError::NonFinite));
        // a NaN in the truth block counts only when the block claims to be valid
        let mut v = buf;
        v[72..80].copy_from_slice(&f64::INFINITY.to_le_bytes());
        assert_eq!(decode(&v[..96]), Err(FrameError::NonFinite));
        v[16..20].copy_from_slice(&device_status::VELOCITY_VALID.to_le_bytes());
        assert!(decode(&v[..96]).is_ok());
        let n = CommandFrame { tick: 0, flags: 0, dac_code: 0, valve_voltage_v: f64::NAN, bridge_time_ns: 0 }
            .encode(&mut buf);
        assert_eq!(decode(&buf[..n]), Err(FrameError::NonFinite));
    }

    #[test]
    fn frames_are_placed_against_the_awaited_tick() {
        assert_eq!(place(10, 10, 16), Placement::Now);
        assert_eq!(place(10, 9, 16), Placement::Stale, "duplicate or late");
        assert_eq!(place(10, 0, 16), Placement::Stale, "replayed");
        assert_eq!(place(10, 11, 16), Placement::Ahead, "tick 10 lost");
        assert_eq!(place(10, 26, 16), Placement::Ahead);
        assert_eq!(place(10, 27, 16), Placement::OutOfSequence, "a restarted device, a stray datagram");
        assert_eq!(place(10, u64::MAX, 16), Placement::OutOfSequence);
        assert_eq!(place(10, 11, 0), Placement::OutOfSequence, "lockstep: never ahead");
    }
}
