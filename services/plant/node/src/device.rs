//! `hil device`: an emulated I/O device that speaks `hil_interfaces::device` on UDP — the
//! plant's cylinder physics ([`DeviceCore`]) behind a socket — with seeded network faults,
//! so that a bridge's handling of loss, delay, jitter, duplicates and reordering can be
//! shown and tested. With `plant.clock = "external"` it owns the clock: it samples at T on
//! its own absolute-deadline timer from the first trigger on; otherwise every trigger
//! samples. It answers the address the bridge's frames come from.
//!
//! Its own watchdog: once started, no frame from the bridge for twice the bridge's silence
//! limit (`Scenario::device_watchdog_ms`: 2 × `plant.io.timeout_ms` in real time) and it
//! drives its valve to 0 V and exits ([`ExitStatus::Fault`], code 3) — longer than the
//! bridge's own limit, so the bridge's `SAFE` finds it still listening. A `SAFE` command
//! (the bridge's last frame) puts it at 0 V; it exits 200 ms later, or on
//! SIGTERM/SIGINT/SIGHUP.
use std::net::{SocketAddr, UdpSocket};
use std::process::ExitCode;

use hil_interfaces::device::*;
use hil_plant::{DeviceCore, NetFaultParams};
use hil_runtime::{monotonic_ns, shutdown_flag, ExitStatus, Pacer};
use hil_scenario::Scenario;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Command line of `hil device`.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-device", about = "Emulated I/O device (cylinder physics behind UDP) for the DAQ bridge")]
pub struct Args {
    #[command(flatten)]
    pub scenario: hil_scenario::ScenarioArgs,
    /// Address to listen on (default: the scenario's plant.io.addr).
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Share of datagrams lost, each way (0 ..= 1) [plant.io.faults.loss].
    #[arg(long)]
    pub loss: Option<f64>,
    /// Delay added to every sensor frame, µs [plant.io.faults.delay_us].
    #[arg(long)]
    pub delay_us: Option<u64>,
    /// Uniform random extra delay 0 ..= this, µs [plant.io.faults.jitter_us].
    #[arg(long)]
    pub jitter_us: Option<u64>,
    /// Share of sensor frames sent twice (0 ..= 1) [plant.io.faults.duplicate].
    #[arg(long)]
    pub duplicate: Option<f64>,
    /// Share of sensor frames held back and sent after the next one (0 ..= 1)
    /// [plant.io.faults.reorder].
    #[arg(long)]
    pub reorder: Option<f64>,
    /// Share of sensor frames preceded by a damaged datagram (truncated, wrong version,
    /// wrong magic, random bytes) [plant.io.faults.garbage].
    #[arg(long)]
    pub garbage: Option<f64>,
    /// Seed of the fault generator [plant.io.faults.seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Fault: stop sending after this tick (the device falls silent)
    /// [plant.io.faults.silent_after_tick].
    #[arg(long)]
    pub silent_after: Option<u64>,
}

impl Args {
    /// The scenario's faults with the command line's overrides.
    pub fn faults(&self, s: &Scenario) -> NetFaultParams {
        let f = link(s).faults;
        NetFaultParams {
            loss: self.loss.unwrap_or(f.loss),
            delay_us: self.delay_us.unwrap_or(f.delay_us),
            jitter_us: self.jitter_us.unwrap_or(f.jitter_us),
            duplicate: self.duplicate.unwrap_or(f.duplicate),
            reorder: self.reorder.unwrap_or(f.reorder),
            garbage: self.garbage.unwrap_or(f.garbage),
            seed: self.seed.unwrap_or(f.seed),
            silent_after_tick: self.silent_after.or(f.silent_after_tick),
            fault_after_tick: f.fault_after_tick,
        }
    }
}

/// The scenario's UDP block (the defaults when its backend is another).
pub fn link(s: &Scenario) -> hil_plant::UdpParams {
    s.plant.io.udp().copied().unwrap_or_default()
}

/// What the network does to one datagram. Pure and seeded.
#[derive(Debug, Clone)]
pub struct NetFaults {
    rng: ChaCha8Rng,
    loss: f64,
    delay_ns: u64,
    jitter_ns: u64,
    duplicate: f64,
    reorder: f64,
    garbage: f64,
}

/// A damaged datagram sent ahead of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Garbage {
    /// The frame cut to this many bytes.
    Truncated(usize),
    /// The frame as protocol version 2.
    Version,
    /// The frame with a wrong magic.
    Magic,
    /// This many random bytes.
    Random(usize),
}

/// The fate of one outgoing datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    /// Lost.
    Lost,
    /// Sent after `delay_ns`; `twice`: a duplicate follows; `held`: sent only after the next.
    Sent {
        /// Delay.
        delay_ns: u64,
        /// A second copy.
        twice: bool,
        /// Reordered behind the next datagram.
        held: bool,
        /// A damaged datagram goes first.
        garbage: Option<Garbage>,
    },
}

/// A share of datagrams (`--loss`, `--duplicate`, `--reorder`, `--garbage`) outside 0 ..= 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShareOutOfRange {
    /// The option.
    pub option: &'static str,
    /// Its value.
    pub value: f64,
}

impl std::fmt::Display for ShareOutOfRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {} is out of range: allowed 0 ..= 1", self.option, self.value)
    }
}

impl std::error::Error for ShareOutOfRange {}

impl NetFaults {
    /// Faults of the command line; refuses shares outside 0 ..= 1, naming the option.
    pub fn new(a: &NetFaultParams) -> Result<Self, ShareOutOfRange> {
        for (option, value) in
            [("--loss", a.loss), ("--duplicate", a.duplicate), ("--reorder", a.reorder), ("--garbage", a.garbage)]
        {
            if !(0.0..=1.0).contains(&value) {
                return Err(ShareOutOfRange { option, value });
            }
        }
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(a.seed),
            loss: a.loss,
            delay_ns: a.delay_us * 1000,
            jitter_ns: a.jitter_us * 1000,
            duplicate: a.duplicate,
            reorder: a.reorder,
            garbage: a.garbage,
        })
    }

    /// Whether an incoming datagram is lost.
    pub fn lose_incoming(&mut self) -> bool {
        self.loss > 0.0 && self.rng.gen_bool(self.loss)
    }

    /// The fate of an outgoing one.
    pub fn outgoing(&mut self) -> Fate {
        if self.loss > 0.0 && self.rng.gen_bool(self.loss) {
            return Fate::Lost;
        }
        let jitter = if self.jitter_ns > 0 { self.rng.gen_range(0..=self.jitter_ns) } else { 0 };
        let garbage = (self.garbage > 0.0 && self.rng.gen_bool(self.garbage)).then(|| match self.rng.gen_range(0..4) {
            0 => Garbage::Truncated(self.rng.gen_range(0..SENSOR_FRAME_BYTES)),
            1 => Garbage::Version,
            2 => Garbage::Magic,
            _ => Garbage::Random(self.rng.gen_range(0..GARBAGE_BYTES)),
        });
        Fate::Sent {
            delay_ns: self.delay_ns + jitter,
            twice: self.duplicate > 0.0 && self.rng.gen_bool(self.duplicate),
            held: self.reorder > 0.0 && self.rng.gen_bool(self.reorder),
            garbage,
        }
    }

    /// The bytes of a damaged datagram made from `frame`.
    fn damage(&mut self, g: Garbage, frame: &[u8; SENSOR_FRAME_BYTES]) -> Datagram {
        let mut d = Datagram::of(frame);
        match g {
            Garbage::Truncated(n) => d.len = n,
            Garbage::Version => d.bytes[4..6].copy_from_slice(&2u16.to_le_bytes()),
            Garbage::Magic => d.bytes[0] ^= 0x20,
            Garbage::Random(n) => {
                self.rng.fill(&mut d.bytes[..n]);
                d.len = n;
            }
        }
        d
    }
}

/// Longest damaged datagram.
const GARBAGE_BYTES: usize = 128;

/// One datagram to send.
#[derive(Clone, Copy)]
struct Datagram {
    bytes: [u8; GARBAGE_BYTES],
    len: usize,
}

impl Datagram {
    fn of(frame: &[u8; SENSOR_FRAME_BYTES]) -> Self {
        let mut d = Self { bytes: [0; GARBAGE_BYTES], len: SENSOR_FRAME_BYTES };
        d.bytes[..SENSOR_FRAME_BYTES].copy_from_slice(frame);
        d
    }
}

/// Datagrams waiting for their time (delay, jitter, reordering).
struct Outgoing {
    queue: Vec<(u64, Datagram)>,
    held: Option<Datagram>,
}

impl Outgoing {
    fn push(&mut self, faults: &mut NetFaults, frame: [u8; SENSOR_FRAME_BYTES], now: u64) {
        match faults.outgoing() {
            Fate::Lost => {}
            Fate::Sent { delay_ns, twice, held, garbage } => {
                if let Some(g) = garbage {
                    let d = faults.damage(g, &frame);
                    self.queue.push((now + delay_ns, d));
                }
                let d = Datagram::of(&frame);
                if held && self.held.is_none() {
                    self.held = Some(d);
                    return;
                }
                self.queue.push((now + delay_ns + 1, d));
                if twice {
                    self.queue.push((now + delay_ns + 20_000, d));
                }
                // a held frame goes right behind the next one
                if let Some(h) = self.held.take() {
                    self.queue.push((now + delay_ns + 2, h));
                }
            }
        }
    }

    fn send_due(&mut self, sock: &UdpSocket, to: SocketAddr, now: u64) {
        // stable: equal times keep their order
        self.queue.sort_by_key(|(t, _)| *t);
        let due = self.queue.iter().take_while(|(t, _)| *t <= now).count();
        for (_, d) in self.queue.drain(..due) {
            let _ = sock.send_to(&d.bytes[..d.len], to);
        }
    }

    fn next_due(&self) -> Option<u64> {
        self.queue.iter().map(|(t, _)| *t).min()
    }
}

/// Entry point of `hil device`.
pub fn main(args: Args) -> ExitCode {
    // the emulator is a UDP device whatever the scenario's backend: its `[plant.io]` block
    // taken as a udp one
    let mut chosen = args.scenario.clone();
    chosen.set.insert(0, "plant.io=udp".into());
    let s = match chosen.load() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: device: {e}");
            return ExitStatus::Invalid.into();
        }
    };
    let wanted = args.faults(&s);
    let mut faults = match NetFaults::new(&wanted) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("error: device: {e}");
            return ExitStatus::Invalid.into();
        }
    };
    let listen = args.listen.unwrap_or(link(&s).addr);
    let sock = match UdpSocket::bind(listen).and_then(|s| s.set_nonblocking(true).map(|()| s)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: device: cannot listen on {listen} (plant.io.addr): {e}");
            return ExitStatus::Error.into();
        }
    };
    // the emulated device is the plant's physics: it runs where and as the plant would
    // (on a small VM a wake-up across CPUs costs more than the whole tick)
    let granted = hil_runtime::apply_realtime(
        "device",
        hil_runtime::RtRequest {
            priority: s.realtime.priority,
            cpu: usize::try_from(s.realtime.cpu_plant).ok(),
            lock_memory: false,
            background: false,
        },
    );
    tracing::debug!("device: granted {granted:?}");
    match serve(&s, &sock, &mut faults, wanted.silent_after_tick) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: device: {e}");
            ExitStatus::Error.into()
        }
    }
}

/// How long the device keeps answering after a `SAFE` command before it exits.
const SAFE_LINGER_NS: u64 = 200_000_000;

/// The longest one wait for a datagram lasts (the loop then checks its stop flag again).
const MAX_WAIT_NS: u64 = 20_000_000;

/// The device while it serves: the physics, its outgoing datagrams and what it knows of the
/// bridge.
struct Device<'a> {
    sock: &'a UdpSocket,
    faults: &'a mut NetFaults,
    /// Fault: no sensor frame after this tick.
    silent_after: Option<u64>,
    /// Fault: the device's own fault state after this tick.
    fault_after: Option<u64>,
    /// Whether the device owns the clock (samples on its own timer).
    external: bool,
    period_ns: u64,
    /// The watchdog's limit on the bridge's silence.
    timeout_ms: u64,
    core: DeviceCore,
    out: Outgoing,
    /// Where the bridge's frames come from, once one came.
    bridge: Option<SocketAddr>,
    /// The own clock, from the first trigger on (external clock only).
    pacer: Option<Pacer>,
    last_heard: u64,
    /// When a `SAFE` command put the valve at 0 V.
    safe_since: Option<u64>,
}

impl<'a> Device<'a> {
    fn new(s: &Scenario, sock: &'a UdpSocket, faults: &'a mut NetFaults, silent_after: Option<u64>) -> Self {
        // longer than the bridge's own silence limit by rule; in lockstep beyond what the
        // bridge may wait for a starved controller or a full logger without sending
        let udp = link(s);
        let timeout_ms = s.device_watchdog_ms(&udp);
        Self {
            sock,
            faults,
            silent_after,
            fault_after: udp.faults.fault_after_tick,
            external: s.device_clock(),
            period_ns: s.timing.period_ns(),
            timeout_ms,
            core: DeviceCore::new(
                &s.model,
                &s.plant,
                &s.uncertainty,
                &s.sensor,
                &udp,
                s.timing.period_s(),
                s.timing.io_delay_s(),
            ),
            out: Outgoing { queue: Vec::new(), held: None },
            bridge: None,
            pacer: None,
            last_heard: monotonic_ns(),
            safe_since: None,
        }
    }

    /// Queues a sensor frame through the network faults (none after a silent tick).
    fn send(&mut self, f: &SensorFrame, now: u64) {
        if self.silent_after.is_some_and(|n| f.tick > n) {
            return;
        }
        let mut b = [0u8; SENSOR_FRAME_BYTES];
        f.encode(&mut b);
        self.out.push(self.faults, b, now);
    }

    /// Samples tick `k` and sends its frame.
    fn sample_and_send(&mut self, k: u64, now: u64) {
        if self.fault_after.is_some_and(|n| k > n) && !self.core.is_safe() {
            tracing::warn!(
                "device: its own fault state from tick {k} (plant.io.faults.fault_after_tick): valve at 0 V"
            );
            self.core.go_safe();
        }
        let f = self.core.sample(k, now);
        self.send(&f, now);
    }

    /// Whether the valve has been at 0 V for a `SAFE` command long enough to exit.
    fn safe_long_enough(&self, now: u64) -> bool {
        self.safe_since.is_some_and(|t| now - t > SAFE_LINGER_NS)
    }

    /// Whether the bridge, once heard, has been silent past the watchdog's limit.
    fn bridge_lost(&self, now: u64) -> bool {
        self.bridge.is_some() && self.safe_since.is_none() && now - self.last_heard > self.timeout_ms * 1_000_000
    }

    /// The next tick on the own clock, once it runs.
    fn next_own_tick(&self) -> Option<(u64, u64)> {
        let k = self.core.tick().map_or(0, |k| k + 1);
        self.pacer.map(|p| (k, p.deadline_ns(k)))
    }

    /// External clock: samples tick k+1 when the own timer reaches it. Until then the
    /// socket is read (a command arriving up to t_(k+1) still acts from t_k + τ_io in the
    /// emulation). Whether it sampled.
    fn own_tick(&mut self, now: u64) -> bool {
        match self.next_own_tick() {
            Some((k, due)) if now >= due => {
                self.sample_and_send(k, now);
                true
            }
            _ => false,
        }
    }

    /// A datagram from the socket, or `None` after waiting for one until the next thing is
    /// due (an own tick, an outgoing datagram, at most [`MAX_WAIT_NS`]).
    fn receive(&self, buf: &mut [u8], now: u64) -> Option<(usize, SocketAddr)> {
        match self.sock.recv_from(buf) {
            Ok(x) => Some(x),
            Err(_) => {
                let next_tick = self.next_own_tick().map(|(_, due)| due);
                let until = [next_tick, self.out.next_due(), Some(now + MAX_WAIT_NS)]
                    .into_iter()
                    .flatten()
                    .min()
                    .unwrap_or(now);
                let wait = until.saturating_sub(monotonic_ns());
                crate::udp::wait_readable(self.sock, wait.clamp(1_000, MAX_WAIT_NS));
                None
            }
        }
    }

    /// Acts on a frame from the bridge at `from`.
    fn on_frame(&mut self, frame: Frame, from: SocketAddr, now: u64) {
        self.last_heard = now;
        self.bridge = Some(from);
        match frame {
            Frame::Command(c) => {
                self.core.command(&c);
                if self.core.is_safe() && self.safe_since.is_none() {
                    self.safe_since = Some(now);
                }
            }
            Frame::Trigger(k) if self.external => {
                if self.pacer.is_none() && k == 0 {
                    // start of the run: tick 0 now, then every T on the own clock
                    self.pacer = Some(Pacer::new(now, self.period_ns));
                    self.sample_and_send(0, now);
                }
            }
            Frame::Trigger(k) => match self.core.tick() {
                // a repeated trigger (its answer was lost): the same frame again
                Some(t) if t == k => {
                    if let Some(f) = self.core.last_frame() {
                        self.send(&f, now);
                    }
                }
                Some(t) if k < t => {}
                last => {
                    // triggers lost on the way: the physics still runs through those ticks
                    for j in last.map_or(0, |t| t + 1)..k {
                        self.core.sample(j, now);
                    }
                    self.sample_and_send(k, now);
                }
            },
            Frame::Sensor(_) => {}
        }
    }

    fn log_counters(&self) {
        let c = self.core.counters();
        tracing::info!(
            "device: {} samples, {} commands applied, {} periods held (command missing), {} stale and {} future commands dropped; valve at {} V",
            c.samples,
            c.commands,
            c.commands_missed,
            c.commands_stale,
            c.commands_future,
            self.core.valve_v()
        );
    }
}

/// Serves the bridge until a stop signal, the end after a `SAFE` command, or the watchdog.
fn serve(
    s: &Scenario,
    sock: &UdpSocket,
    faults: &mut NetFaults,
    silent_after: Option<u64>,
) -> std::io::Result<ExitCode> {
    let stop = shutdown_flag();
    let mut d = Device::new(s, sock, faults, silent_after);
    let mut buf = [0u8; MAX_FRAME_BYTES + 1];
    tracing::info!(
        "device: listening on {} ({} clock)",
        sock.local_addr()?,
        if d.external { "own" } else { "bridge's" }
    );
    loop {
        let now = monotonic_ns();
        if stop.load(std::sync::atomic::Ordering::SeqCst) || d.safe_long_enough(now) {
            break;
        }
        if d.bridge_lost(now) {
            d.core.go_safe();
            tracing::error!(
                "device: no frame from the bridge for {} ms (its watchdog: twice the bridge's silence limit, plant.io.timeout_ms): valve at 0 V",
                d.timeout_ms
            );
            return Ok(ExitStatus::Fault.into());
        }
        if let Some(to) = d.bridge {
            d.out.send_due(sock, to, now);
        }
        if d.own_tick(now) {
            continue;
        }
        let Some((n, from)) = d.receive(&mut buf, now) else { continue };
        if d.faults.lose_incoming() {
            continue;
        }
        let Ok(frame) = decode(&buf[..n]) else { continue };
        d.on_frame(frame, from, monotonic_ns());
    }
    d.log_counters();
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn the_faults_are_seeded_and_near_their_shares() {
        let a = Args::parse_from([
            "hil-device",
            "--loss",
            "0.05",
            "--duplicate",
            "0.1",
            "--reorder",
            "0.02",
            "--jitter-us",
            "50",
        ]);
        let a = a.faults(&Scenario::default());
        let (mut f, mut g) = (NetFaults::new(&a).unwrap(), NetFaults::new(&a).unwrap());
        let fates: Vec<Fate> = (0..20_000).map(|_| f.outgoing()).collect();
        assert_eq!(fates, (0..20_000).map(|_| g.outgoing()).collect::<Vec<_>>(), "same seed, same faults");
        let lost = fates.iter().filter(|f| **f == Fate::Lost).count() as f64 / 20_000.0;
        assert!((lost - 0.05).abs() < 0.01, "{lost}");
        let twice = fates.iter().filter(|f| matches!(f, Fate::Sent { twice: true, .. })).count() as f64 / 19_000.0;
        assert!((twice - 0.1).abs() < 0.015, "{twice}");
        assert!(fates.iter().all(|f| match f {
            Fate::Sent { delay_ns, .. } => *delay_ns <= 50_000,
            Fate::Lost => true,
        }));
        let bad = Args::parse_from(["hil-device", "--loss", "1.5"]).faults(&Scenario::default());
        let e = NetFaults::new(&bad).unwrap_err();
        assert_eq!(e, ShareOutOfRange { option: "--loss", value: 1.5 });
        assert_eq!(e.to_string(), "--loss 1.5 is out of range: allowed 0 ..= 1");
    }
}
