//! The logger's cost per tick: the samples of simulated ticks (plant, controller and
//! trajectory telemetry included, as a run delivers them) pushed through the logger
//! process's writer — join, statistics, `ticks.csv` and `run.mcap`, one thread as in the
//! logger — timed in CPU (the whole process) and in wall time. In lockstep the logger has to
//! keep up with the loop on the same cores, so this is what the recording costs the loop's
//! tick rate; it is measured with `run.mcap` off and in each encoding.
use std::path::Path;

use anyhow::Context;
use hil_interfaces::{RunStatus, ServiceId, Telemetry};
use hil_logger::{McapEncoding, Sample};
use hil_logger_node::TickWriter;
use hil_runtime::monotonic_ns;
use hil_scenario::{Mode, Scenario};

/// The recordings measured: `run.mcap` off, CDR, JSON.
pub const RECORDINGS: [(Option<McapEncoding>, &str); 3] = [
    (None, "ticks.csv only"),
    (Some(McapEncoding::Cdr), "+ run.mcap CDR"),
    (Some(McapEncoding::Json), "+ run.mcap JSON"),
];

/// What recording one tick cost.
#[derive(Debug, Clone, Copy)]
pub struct WriterCost {
    /// CPU of the process (both writer threads) per tick, µs.
    pub cpu_us: f64,
    /// Wall time per tick until both threads were done, µs.
    pub wall_us: f64,
}

/// CPU time of this process so far, ns.
fn process_cpu_ns() -> u64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid out-pointer for clock_gettime
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// What recording `ticks` ticks into `dir` (created) costs per tick, with `run.mcap` in
/// `mcap`'s encoding or none.
pub fn writer_cost(ticks: u64, dir: &Path, mcap: Option<McapEncoding>) -> anyhow::Result<WriterCost> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut s = Scenario::default();
    s.run.mode = Mode::Lockstep;
    s.run.duration_s = ticks as f64 * s.timing.period_s();
    s.logger.mcap = mcap.is_some();
    s.logger.mcap_encoding = mcap.unwrap_or_default();
    let period_ns = s.timing.period_ns();
    // the samples first, so only the writer is timed
    let mut sim = hil_sim::Sim::new(hil_sim::SimConfig::from(&s));
    let t0 = 1_000_000_000u64;
    let samples: Vec<[Sample; 7]> = (0..ticks)
        .map(|k| {
            let (_, x) = sim.step_samples();
            // stamps of a lockstep run at ~10 µs per tick, with a little spread
            let at = t0 + k * 10_000 + (k * 7919) % 1_500;
            let tm = |service: ServiceId, wake: u64, done: u64| Telemetry {
                tick: k,
                service: service as u32,
                wake_mono_ns: wake,
                peer_mono_ns: if service == ServiceId::Plant { at + 4_100 } else { at + 1_300 },
                done_mono_ns: done,
                compute_ns: 800 + (k * 31) % 200,
                ..Default::default()
            };
            let mut sensor = x.sensor;
            sensor.published_mono_ns = at + 900;
            let mut setpoint = x.setpoint;
            setpoint.published_mono_ns = at - 2_000_000;
            let mut command = x.command;
            command.sensor_received_mono_ns = at + 2_000;
            command.published_mono_ns = at + 2_700;
            command.compute_ns = 110 + (k * 13) % 40;
            [
                Sample::Setpoint(setpoint),
                Sample::Sensor(sensor),
                Sample::Command(command),
                Sample::State(x.state),
                Sample::Telemetry(tm(ServiceId::Trajectory, at - 2_100_000, at - 2_000_000)),
                Sample::Telemetry(tm(ServiceId::Controller, at + 2_000, at + 2_700)),
                Sample::Telemetry(tm(ServiceId::Plant, at, at + 5_000)),
            ]
        })
        .collect();
    let status = |phase: u32| RunStatus {
        phase,
        reason: if phase == 2 { 1 } else { 0 },
        t0_mono_ns: t0,
        period_ns,
        ticks,
        ..Default::default()
    };
    let mut w = TickWriter::create(dir, &s).context("logger writer")?;
    let (start, cpu) = (monotonic_ns(), process_cpu_ns());
    w.push(Sample::Status(status(1)), monotonic_ns())?;
    for (k, tick) in samples.into_iter().enumerate() {
        // the receiver stamps what it drains with the time of its wake-up, one per tick
        let received = monotonic_ns();
        for x in tick {
            w.push(x, received)?;
        }
        // the writer flushes every `logger.flush_ms` (100 ms ≈ 10 000 ticks at this rate)
        if k % 10_000 == 9_999 {
            w.flush()?;
        }
    }
    w.push(Sample::Status(status(2)), monotonic_ns())?;
    w.finish()?;
    let per_tick = |ns: u64| ns as f64 * 1e-3 / ticks as f64;
    Ok(WriterCost { cpu_us: per_tick(process_cpu_ns() - cpu), wall_us: per_tick(monotonic_ns() - start) })
}
