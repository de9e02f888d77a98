//! `hil bridge check`: commissioning of a DAQ bridge before the loop is closed, as on a real
//! rig. With the valve held at 0 V it reads the device for `--hold-ms` and prints every
//! channel in counts and SI (mean, spread, range) and the drift of the position — the valve's
//! null offset shows as a creep at 0 V. With `--step VOLTS --ms N` it then applies one
//! open-loop pulse, back to 0 V after it, and reports the direction and speed of the motion
//! (the sign check: a positive command should move the piston towards +x) and the null
//! offset estimate u_0 = v(0 V)/(v(step)/VOLTS) — what 0 V acts as, the valve taken as
//! linear near null; −u_0 holds the piston still. v(0 V) is the least-squares slope of the
//! position over the hold window, so sensor noise averages out.
//! Nothing here closes a loop; the safety envelope still guards every sample (a breach ends
//! the check at 0 V). With `--emulate`, `hil device` is started on a free loopback port.
use std::process::ExitCode;

use anyhow::{bail, Context};
use hil_interfaces::device::Channels;
use hil_interfaces::FaultDetail;
use hil_node::{Awaited, CommandWait, Followers, OwnerLoop, OwnerPorts, Step};
use hil_plant::{IoParams, PlantCycle, PlantIo};
use hil_plant_node::udp::UdpIo;
use hil_runtime::{monotonic_ns, Clock, MonotonicClock};
use hil_scenario::{Mode, ScenarioArgs};

use crate::exit::invalid;

/// `hil bridge check`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// How long to read with the valve at 0 V.
    #[arg(long, default_value_t = 200)]
    pub hold_ms: u32,
    /// Then apply this voltage open loop (|V| ≤ plant.valve_limit_v).
    #[arg(long, allow_negative_numbers = true)]
    pub step: Option<f64>,
    /// For this long (1 ..= 1000 ms).
    #[arg(long, default_value_t = 20)]
    pub ms: u32,
    /// Start the emulated device (`hil device`) on a free loopback port.
    #[arg(long)]
    pub emulate: bool,
}

/// One channel's statistics over a window.
#[derive(Debug, Default, Clone, Copy)]
struct Channel {
    n: u64,
    sum: f64,
    sq: f64,
    min: f64,
    max: f64,
}

impl Channel {
    fn add(&mut self, v: f64) {
        if self.n == 0 {
            (self.min, self.max) = (v, v);
        }
        self.n += 1;
        self.sum += v;
        self.sq += v * v;
        self.min = self.min.min(v);
        self.max = self.max.max(v);
    }
    fn mean(&self) -> f64 {
        self.sum / self.n.max(1) as f64
    }
    fn std(&self) -> f64 {
        (self.sq / self.n.max(1) as f64 - self.mean().powi(2)).max(0.0).sqrt()
    }
}

/// What one tick read: SI, and the raw counts if the device sends them.
struct Tick {
    x: f64,
    p1: f64,
    p2: f64,
    counts: Option<[i32; 3]>,
}

pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    // the check is of a UDP device: the scenario's `[plant.io]` block taken as a udp one,
    // so that `--set plant.io.encoding=counts` needs no `--set plant.io=udp`
    let mut args = a.scenario.clone();
    args.set.insert(0, "plant.io=udp".into());
    let mut s = args.load().map_err(|e| invalid(e.to_string()))?;
    if s.plant.io.udp().is_none() {
        s.plant.io = IoParams::Udp(Default::default());
    }
    let limit = s.plant.valve_limit_v;
    if let Some(v) = a.step {
        if !v.is_finite() || v.abs() > limit {
            return Err(invalid(format!(
                "--step {v} is out of range: allowed -{limit} ..= {limit} V (plant.valve_limit_v)"
            )));
        }
    }
    if !(1..=1000).contains(&a.ms) {
        return Err(invalid(format!("--ms {} is out of range: allowed 1 ..= 1000", a.ms)));
    }
    if !(10..=60_000).contains(&a.hold_ms) {
        return Err(invalid(format!("--hold-ms {} is out of range: allowed 10 ..= 60000", a.hold_ms)));
    }
    // a device that takes its time to start (or answer the first trigger) is not silent
    // yet; raised before the emulated device reads the file, so its watchdog (twice the
    // bridge's limit) still outlasts the bridge's
    {
        let udp = s.plant.io.udp_mut().expect("set above");
        udp.timeout_ms = udp.timeout_ms.max(2000);
    }
    let mut device = None;
    if a.emulate {
        let addr = crate::launch::free_udp_port(std::net::Ipv4Addr::LOCALHOST.into())?;
        s.plant.io.udp_mut().expect("set above").addr = addr;
        let file = std::env::temp_dir().join(format!("hil-bridge-check-{}.toml", std::process::id()));
        std::fs::write(&file, s.to_toml()).with_context(|| format!("cannot write {}", file.display()))?;
        device = Some(crate::launch::device_command(&file)?.spawn().context("hil device")?);
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    // the link waits for each frame (retrying triggers) unless the device owns the clock
    let mut link = s.clone();
    if !s.device_clock() {
        link.run.mode = Mode::Lockstep;
    }
    let params = *link.plant.io.udp_mut().expect("set above");
    // the clock owner's own cycle over the run's backend, driven open loop: the envelope,
    // the safe state and the device faults are the run's, not re-implemented here
    let mut cycle = PlantCycle::<UdpIo>::configure(&params, &link).context("plant.io")?;
    cycle.activate().context("plant.io")?;
    let result = check(a, &s, &mut cycle);
    cycle.deactivate();
    if let Some(mut d) = device {
        std::thread::sleep(std::time::Duration::from_millis(300));
        let _ = d.kill();
        let _ = d.wait();
    }
    result
}

/// The open-loop "controller" of the check: command k is whatever voltage the check
/// applies now; sample k and the tick's state are kept for it.
#[derive(Default)]
struct OpenLoop {
    u_v: f64,
    sample: Option<hil_interfaces::SensorSample>,
    state: hil_interfaces::PlantState,
}

impl OwnerPorts for OpenLoop {
    fn send_sensor(&mut self, sample: hil_interfaces::SensorSample) -> Result<(), hil_node::Error> {
        self.sample = Some(sample);
        Ok(())
    }
    fn await_command<C: Clock>(&mut self, k: u64, _: CommandWait, clock: &mut C) -> Result<Awaited, hil_node::Error> {
        let command = hil_interfaces::Command { tick: k, valve_voltage_v: self.u_v, ..Default::default() };
        Ok(Awaited::Command { command, received_ns: clock.now_ns() })
    }
    fn wake_followers(&mut self, _: Followers) {}
    fn send_tick<C: Clock>(
        &mut self,
        state: &hil_interfaces::PlantState,
        _: hil_interfaces::Telemetry,
        _: &mut C,
    ) -> Result<(), hil_node::Error> {
        self.state = *state;
        Ok(())
    }
    fn announce(&mut self, _: &hil_interfaces::RunStatus) -> Result<(), hil_node::Error> {
        Ok(())
    }
}

fn check(a: &Args, s: &hil_scenario::Scenario, cycle: &mut PlantCycle<UdpIo>) -> anyhow::Result<ExitCode> {
    let external = cycle.io().paces_loop();
    let udp = s.plant.io.udp().copied().unwrap_or_default();
    let period_ns = s.timing.period_ns();
    let t_s = s.timing.period_s();
    // the clock owner's own loop, paced in real time on the bridge's timer (or the
    // device's frames), with the check's open-loop commands in the controller's place
    let mut settings = s.settings();
    settings.mode = Mode::Realtime;
    // as a commissioning check always paced: tick 0 10 ms from now, no early wake-up (its
    // spin would cost a third of a CPU beside the emulated device)
    (settings.timing.start_delay_ms, settings.timing.wake_early_us) = (10, 0);
    let mut owner = OwnerLoop::new(&settings, external, monotonic_ns());
    let mut ports = OpenLoop::default();
    let mut clock = MonotonicClock;
    let hold_ticks = (a.hold_ms as u64 * 1_000_000).div_ceil(period_ns);
    let step_ticks = a.step.map_or(0, |_| (a.ms as u64 * 1_000_000).div_ceil(period_ns));
    let mut read_tick = |k: u64, u: f64| -> anyhow::Result<Option<Tick>> {
        (ports.u_v, ports.sample) = (u, None);
        if let Step::End(_) = owner.tick(k, &mut ports, &mut clock, cycle)? {
            let detail = FaultDetail::from_wire(ports.state.fault_detail).unwrap_or(FaultDetail::None);
            bail!("tick {k}: {} — valve at 0 V", detail.describe());
        }
        let counts = cycle.io().last_frame().and_then(|f| match f.channels {
            Channels::Counts { position, p1, p2 } => Some([position, p1, p2]),
            Channels::Si { .. } => None,
        });
        Ok(ports.sample.map(|x| Tick { x: x.position_m, p1: x.p1_pa, p2: x.p2_pa, counts }))
    };

    // 1. hold at 0 V: every channel, and the drift of x
    let (mut x, mut p1, mut p2) = (Channel::default(), Channel::default(), Channel::default());
    let mut raw = [Channel::default(); 3];
    // least-squares slope of x over the hold: Σ(t − t̄)(x − x̄)/Σ(t − t̄)², accumulated
    let (mut n, mut st, mut sx, mut stt, mut stx) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let (mut missing, mut x0) = (0u64, None);
    for k in 0..hold_ticks {
        match read_tick(k, 0.0)? {
            Some(t) => {
                x.add(t.x);
                p1.add(t.p1);
                p2.add(t.p2);
                if let Some(c) = t.counts {
                    for i in 0..3 {
                        raw[i].add(c[i] as f64);
                    }
                }
                let tk = k as f64 * t_s;
                // relative to the first reading, for the conditioning of the sums
                let dx = t.x - *x0.get_or_insert(t.x);
                (n, st, sx, stt, stx) = (n + 1.0, st + tk, sx + dx, stt + tk * tk, stx + tk * dx);
            }
            None => missing += 1,
        }
    }
    if n < 2.0 {
        bail!("no reading from the device at {}", udp.addr);
    }
    println!(
        "bridge check: device {} ({} clock, {:?} frames), {} ticks at 0 V, {} without a reading",
        udp.addr,
        if external { "external" } else { "internal" },
        udp.encoding,
        hold_ticks,
        missing
    );
    println!(
        "{:<10}{:>16}{:>14}{:>16}{:>16}{:>16}",
        "channel", "mean (counts)", "std (counts)", "mean (SI)", "std (SI)", "range (SI)"
    );
    for (name, unit, si, r) in [("position", "m", x, raw[0]), ("p1", "Pa", p1, raw[1]), ("p2", "Pa", p2, raw[2])] {
        let counts =
            if r.n > 0 { (format!("{:.1}", r.mean()), format!("{:.2}", r.std())) } else { ("-".into(), "-".into()) };
        println!(
            "{name:<10}{:>16}{:>14}{:>14.6e} {unit:<2}{:>13.3e} {unit:<2}{:>13.3e} {unit}",
            counts.0,
            counts.1,
            si.mean(),
            si.std(),
            si.max - si.min
        );
    }
    let den = n * stt - st * st;
    let drift = if den > 0.0 { (n * stx - st * sx) / den } else { 0.0 };
    println!("position drift at 0 V: {drift:.3e} m/s");

    // 2. the pulse, then 0 V again
    if let Some(v) = a.step {
        let k0 = hold_ticks;
        let mut start = None;
        let mut end = None;
        for k in k0..k0 + step_ticks {
            if let Some(t) = read_tick(k, v)? {
                start.get_or_insert((k, t.x));
                end = Some((k, t.x));
            }
        }
        // one more tick to read where the pulse left the piston, at 0 V
        let after = read_tick(k0 + step_ticks, 0.0)?;
        let end = after.map(|t| (k0 + step_ticks, t.x)).or(end);
        let (Some(s0), Some(s1)) = (start, end) else { bail!("no reading during the pulse") };
        let dt = (s1.0 - s0.0) as f64 * t_s;
        let v_step = if dt > 0.0 { (s1.1 - s0.1) / dt } else { 0.0 };
        let direction = if v_step.abs() < 1e-6 {
            "no motion"
        } else if (v_step > 0.0) == (v > 0.0) {
            "as commanded (sign OK)"
        } else {
            "AGAINST the command: check the sign of the valve or of the position channel"
        };
        println!("pulse {v} V for {} ms: Δx {:.4e} m, mean speed {v_step:.4e} m/s, {direction}", a.ms, s1.1 - s0.1);
        if v_step.abs() >= 1e-6 {
            let gain = v_step / v;
            println!(
                "valve null offset estimate: {:.4} V (0 V acts as this; command {:.4} V to hold still)",
                drift / gain,
                -drift / gain
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
