//! The logger process. A receiver thread drains every topic of the run whenever the plant
//! signals a tick and hands the samples over an unbounded channel, so file writing never
//! blocks it; a writer thread joins the samples by tick into `ticks.csv`, accounts for
//! gaps per topic and, at the end, writes `summary.json` with the paper's tracking indices
//! (eqs 31–33) and the timing percentiles.

mod record;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crossbeam::channel::{unbounded, Receiver, Sender};
use hil_interfaces::*;
use hil_runtime::{apply_realtime, monotonic_ns, shutdown_flag, RtRequest};
use hil_scenario::{Mode, Scenario, ScenarioArgs};

pub use hil_logger::Sample;
pub use record::{Summary, TickWriter};

/// Command line of the logger process.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-logger", about = "Logger process of the HIL stack")]
pub struct Args {
    /// iceoryx2 domain of the run.
    #[arg(long)]
    pub domain: String,
    /// Output folder (created if missing): ticks.csv and summary.json.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
}

/// Entry point shared by `hil-logger` and `hil logger`.
pub fn main(args: Args) -> ExitCode {
    args.scenario.run_service("logger", |s| run(&args, s).map(|()| ExitCode::SUCCESS))
}

fn run(args: &Args, s: &Scenario) -> Result<(), Error> {
    std::fs::create_dir_all(&args.out).map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
    let writer = TickWriter::create(&args.out, s)?;
    let (tx, rx) = unbounded::<Sample>();
    let out = args.out.clone();
    let handle = std::thread::Builder::new()
        .name("hil-logger-writer".into())
        .spawn(move || write_all(writer, rx, out))
        .map_err(|e| format!("writer thread: {e}"))?;
    let received = receive(args, s, tx);
    let written = handle.join().map_err(|_| "writer thread panicked")?;
    received?;
    written
}

fn write_all(mut writer: TickWriter, rx: Receiver<Sample>, out: PathBuf) -> Result<(), Error> {
    for sample in rx {
        writer.push(sample)?;
    }
    let summary = writer.finish()?;
    let path = out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    tracing::info!("logger: wrote {} ({} ticks, {} samples lost)", path.display(), summary.ticks, summary.samples.lost);
    Ok(())
}

fn receive(args: &Args, s: &Scenario, tx: Sender<Sample>) -> Result<(), Error> {
    let stop = shutdown_flag();
    let domain = Domain::open(&args.domain, "logger", s.run.mode == Mode::Lockstep)?;
    let t_sensor = domain.topic::<SensorSample>(names::SENSOR)?;
    let t_setpoint = domain.topic::<Setpoint>(names::SETPOINT)?;
    let t_command = domain.topic::<Command>(names::COMMAND)?;
    let t_state = domain.topic::<PlantState>(names::PLANT_STATE)?;
    let t_telemetry = domain.topic::<Telemetry>(names::TELEMETRY)?;
    let t_status = domain.topic::<RunStatus>(names::RUN_STATUS)?;
    let wake = domain.event(names::WAKE_LOGGER)?;
    let sensor = domain.subscriber(&t_sensor, names::SENSOR, LOG_BUFFER)?;
    let setpoint = domain.subscriber(&t_setpoint, names::SETPOINT, LOG_BUFFER)?;
    let command = domain.subscriber(&t_command, names::COMMAND, LOG_BUFFER)?;
    let telemetry = domain.subscriber(&t_telemetry, names::TELEMETRY, LOG_BUFFER)?;
    let status = domain.subscriber(&t_status, names::RUN_STATUS, 4)?;
    let t_info = domain.topic::<ServiceInfo>(names::SERVICE_INFO)?;
    let info = domain.subscriber(&t_info, names::SERVICE_INFO, 16)?;
    // created last: the plant takes (listener, plant-state subscriber) as "logger present"
    let listener = wake.listener_builder().create().map_err(|e| format!("listener: {e:?}"))?;
    let state = domain.subscriber(&t_state, names::PLANT_STATE, LOG_BUFFER)?;
    apply_realtime(
        "logger",
        RtRequest {
            priority: s.realtime.priority.saturating_sub(1),
            cpu: usize::try_from(s.realtime.cpu_logger).ok(),
            lock_memory: false,
        },
    );

    let send = |x: Sample| {
        let _ = tx.send(x);
    };
    let mut finished_at: Option<u64> = None;
    let mut stop_at: Option<u64> = None;
    loop {
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(20));
        let mut got = 0usize;
        macro_rules! drain {
            ($sub:expr, $variant:ident) => {
                while let Some(x) = $sub.receive().map_err(|e| format!("receive: {e:?}"))? {
                    got += 1;
                    send(Sample::$variant(*x));
                }
            };
        }
        drain!(sensor, Sensor);
        drain!(setpoint, Setpoint);
        drain!(command, Command);
        drain!(state, State);
        drain!(telemetry, Telemetry);
        drain!(info, Info);
        while let Some(x) = status.receive().map_err(|e| format!("receive: {e:?}"))? {
            if x.phase == run_phase::RUNNING {
                warm_up(&[&sensor, &setpoint, &command, &state, &telemetry]);
            }
            if x.phase == run_phase::FINISHED {
                finished_at.get_or_insert(monotonic_ns());
            }
            send(Sample::Status(*x));
        }
        let now = monotonic_ns();
        // after FINISHED, drain until 100 ms pass without a sample (late telemetry)
        if let Some(t) = finished_at {
            if got == 0 && now - t > 100_000_000 {
                break;
            }
        }
        // interrupted: wait for the plant's FINISHED (it stops within a tick), at most 2 s
        if stop.load(Ordering::SeqCst) && finished_at.is_none() && now - *stop_at.get_or_insert(now) > 2_000_000_000 {
            tracing::warn!("logger: interrupted without the plant's end of run; writing what was received");
            break;
        }
    }
    Ok(())
}
