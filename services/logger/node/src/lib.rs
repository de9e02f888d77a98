//! The logger process. A receiver (the harness's woken loop) drains every topic of the run
//! whenever the plant signals a tick and hands the samples over an unbounded channel, so
//! file writing never blocks it; a writer thread joins the samples by tick into
//! `ticks.csv`, accounts for gaps per topic and, at the end, writes `summary.json` with the
//! paper's tracking indices (eqs 31–33) and the timing percentiles.

mod record;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use crossbeam::channel::{unbounded, Receiver, Sender};
use hil_interfaces::*;
use hil_node::{run_service, run_woken, Cx, Ended, Error, Exit, Flow, Node, NodeArgs, Woken};

pub use hil_logger::Sample;
pub use record::{Summary, TickWriter};

/// Command line of the logger process.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-logger", about = "Logger process of the HIL stack")]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Output folder (created if missing): ticks.csv and summary.json.
    #[arg(long)]
    pub out: PathBuf,
}

/// Entry point shared by `hil-logger` and `hil logger`.
pub fn main(args: Args) -> ExitCode {
    run_service("logger", &args.node.scenario, |s| {
        std::fs::create_dir_all(&args.out)
            .map_err(|e| Error::Service(format!("cannot create {}: {e}", args.out.display())))?;
        let writer = TickWriter::create(&args.out, s).map_err(|e| Error::Service(e.to_string()))?;
        let (tx, rx) = unbounded::<Sample>();
        let out = args.out.clone();
        let handle = std::thread::Builder::new()
            .name("hil-logger-writer".into())
            .spawn(move || write_all(writer, rx, out))
            .map_err(|e| Error::Service(format!("writer thread: {e}")))?;
        let received = receive(&args, s, tx);
        let written = handle.join().map_err(|_| Error::Service("writer thread panicked".into()))?;
        let ended = received?;
        written.map_err(Error::Service)?;
        Ok(if ended == Ended::Done { Exit::Clean } else { Exit::Fault })
    })
}

fn write_all(mut writer: TickWriter, rx: Receiver<Sample>, out: PathBuf) -> Result<(), String> {
    for sample in rx {
        writer.push(sample).map_err(|e| e.to_string())?;
    }
    let summary = writer.finish().map_err(|e| e.to_string())?;
    let path = out.join("summary.json");
    let text = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())? + "\n";
    std::fs::write(&path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    tracing::info!("logger: wrote {} ({} ticks, {} samples lost)", path.display(), summary.ticks, summary.samples.lost);
    Ok(())
}

fn receive(args: &Args, s: &hil_scenario::Scenario, tx: Sender<Sample>) -> Result<Ended, Error> {
    let mut node = Node::join(ServiceId::Logger, &args.node.domain, s)?;
    let d = &node.domain;
    let mut task = Task {
        sensor: d.subscriber(&topic::SENSOR, LOG_BUFFER)?,
        setpoint: d.subscriber(&topic::SETPOINT, LOG_BUFFER)?,
        command: d.subscriber(&topic::COMMAND, LOG_BUFFER)?,
        state: d.subscriber(&topic::PLANT_STATE, LOG_BUFFER)?,
        telemetry: d.subscriber(&topic::TELEMETRY, LOG_BUFFER)?,
        info: d.subscriber(&topic::SERVICE_INFO, 16)?,
        tx,
        status_sent: (false, false),
        quiet_since: None,
        stop_at: None,
    };
    let waker = d.waker(ServiceId::Logger)?;
    run_woken(&mut node, &waker, &mut task)
}

struct Task {
    sensor: Inbox<SensorSample>,
    setpoint: Inbox<Setpoint>,
    command: Inbox<Command>,
    state: Inbox<PlantState>,
    telemetry: Inbox<Telemetry>,
    info: Inbox<ServiceInfo>,
    tx: Sender<Sample>,
    status_sent: (bool, bool),
    quiet_since: Option<u64>,
    stop_at: Option<u64>,
}

impl Woken for Task {
    fn warm(&self) {
        warm_up(&[&self.sensor, &self.setpoint, &self.command, &self.state, &self.telemetry]);
    }

    fn poll_interval(&self) -> Duration {
        Duration::from_millis(20)
    }

    fn on_wake(&mut self, cx: &Cx) -> Result<Flow, Error> {
        let tx = &self.tx;
        let send = |x| {
            let _ = tx.send(x);
        };
        let mut got = self.sensor.drain(|x| send(Sample::Sensor(x)))?;
        got += self.setpoint.drain(|x| send(Sample::Setpoint(x)))?;
        got += self.command.drain(|x| send(Sample::Command(x)))?;
        got += self.state.drain(|x| send(Sample::State(x)))?;
        got += self.telemetry.drain(|x| send(Sample::Telemetry(x)))?;
        got += self.info.drain(|x| send(Sample::Info(x)))?;
        if let (Some(st), false) = (cx.run.running, self.status_sent.0) {
            self.status_sent.0 = true;
            send(Sample::Status(st));
        }
        if let (Some(st), false) = (cx.run.finished, self.status_sent.1) {
            self.status_sent.1 = true;
            send(Sample::Status(st));
        }
        // after FINISHED, drain until 100 ms pass without a sample (late telemetry)
        if cx.run.finished.is_some() {
            let since = if got > 0 { cx.now_ns } else { *self.quiet_since.get_or_insert(cx.now_ns) };
            self.quiet_since = Some(since);
            if cx.now_ns - since > 100_000_000 {
                return Ok(Flow::Done);
            }
        }
        // interrupted: wait for the plant's FINISHED (it stops within a tick), at most 2 s
        if cx.stopping
            && cx.run.finished.is_none()
            && cx.now_ns - *self.stop_at.get_or_insert(cx.now_ns) > 2_000_000_000
        {
            tracing::warn!("logger: interrupted without the plant's end of run; writing what was received");
            return Ok(Flow::Done);
        }
        Ok(Flow::Continue)
    }
}
