//! The logger process. A receiver (the harness's woken loop) drains every topic of the run
//! whenever the plant signals a tick and hands the samples over a channel (unbounded in real
//! time), so file writing never blocks it, in batches ([`BATCH`] samples or [`HAND_OFF`],
//! whichever comes first: a hand-off per sample cost more CPU than recording it); a writer
//! thread records every sample into `run.mcap`, joins them by tick into `ticks.csv` (and its
//! rows into `run.mcap`'s `/hil/ticks`), accounts for gaps per topic and, at the end, writes
//! `summary.json` with the paper's tracking indices (eqs 31–33) and the timing percentiles.
//!
//! The record is streamed: the writer flushes its files at least every `logger.flush_ms`
//! and at the plant's end of run, so a killed logger loses at most the last interval and
//! the batch not handed over yet. Every
//! 100 ms (or flush) it also leaves a [`Monitor`] snapshot that the receiver publishes on
//! `hil/monitor` (safe overflow, never waited for) for `hil run`'s progress line and
//! `hil monitor`.

mod record;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam::channel::{bounded, unbounded, Receiver, RecvTimeoutError, Sender};
use hil_interfaces::monitor::{Monitor, MonitorOutbox, PHASE_FINISHED};
use hil_interfaces::*;
use hil_node::{run_service, run_woken, Cx, Ended, Error, Flow, Node, NodeArgs, Woken};
use hil_scenario::ScenarioArgs;

pub use hil_logger::Sample;
pub use record::{spec, Summary, TickWriter};

/// Samples the receiver gathers before it hands them to the writer; in lockstep the queue
/// between them holds [`QUEUE`] batches before the receiver waits (the data rule: a slow
/// logger slows the run down, and the logger's memory stays flat however far the writer
/// falls behind).
pub const BATCH: usize = 256;
/// Longest a received sample waits for its batch to be handed over.
pub const HAND_OFF: Duration = Duration::from_millis(10);
/// Batches queued for the writer in lockstep (in real time the queue is unbounded).
pub const QUEUE: usize = 256;

/// A batch of samples, each with the time it was received (CLOCK_MONOTONIC).
type Batch = Vec<(Sample, u64)>;

/// Command line of the logger process.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "hil-logger", about = "Logger process of the HIL stack")]
pub struct Args {
    #[command(flatten)]
    pub node: NodeArgs,
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Output folder (created if missing): ticks.csv and summary.json.
    #[arg(long)]
    pub out: PathBuf,
}

/// Entry point shared by `hil-logger` and `hil logger`.
pub fn main(args: Args) -> ExitCode {
    run_service("logger", &args.node.domain, args.scenario.load_or_report(), |s| {
        std::fs::create_dir_all(&args.out)
            .map_err(|e| Error::service(format!("cannot create {}", args.out.display()), e))?;
        let writer = TickWriter::create(&args.out, s).map_err(record_error)?;
        // real time: the receiver never blocks (a full subscriber would lose samples); lockstep:
        // the data rule is "a slow logger slows the run down", so the queue is bounded
        let (tx, rx) =
            if s.run.mode == hil_scenario::Mode::Lockstep { bounded::<Batch>(QUEUE) } else { unbounded::<Batch>() };
        // the writer hands emptied batches back, so the receiver allocates none per tick
        let (spare_tx, spare_rx) = bounded::<Batch>(QUEUE);
        let out = args.out.clone();
        let slot: Slot = Arc::default();
        let every = Duration::from_millis(s.logger.flush_ms.max(1) as u64);
        let to_publish = slot.clone();
        let place = record::thread_placement(s);
        let handle = std::thread::Builder::new()
            .name("hil-logger-writer".into())
            .spawn(move || {
                place();
                write_all(writer, rx, spare_tx, out, every, slot)
            })
            .map_err(|e| Error::service("cannot start the writer thread", e))?;
        let received = receive(&args, s, tx, spare_rx, to_publish);
        let written = handle.join().map_err(|_| Error::Panicked("writer"))?;
        let ended = received?;
        // the writer's error first (a full disk): it is why the receiver left
        written?;
        Ok(ended.exit())
    })
}

/// The error of a record that could not be written, typed: a full disk is
/// [`Error::DiskFull`] (the logger's exit code then names it to the launcher).
pub fn record_error(e: hil_logger::RecordError) -> Error {
    if e.is_disk_full() {
        Error::DiskFull { what: "the record".into(), source: e.into() }
    } else {
        Error::service("the record", e)
    }
}

/// The newest snapshot for `hil/monitor`, left by the writer for the receiver.
type Slot = Arc<Mutex<Option<Monitor>>>;

/// Longest time between two `hil/monitor` snapshots, whatever `logger.flush_ms`.
const SNAPSHOT_EVERY: Duration = Duration::from_millis(100);

fn write_all(
    mut writer: TickWriter,
    rx: Receiver<Batch>,
    spare: Sender<Batch>,
    out: PathBuf,
    every: Duration,
    slot: Slot,
) -> Result<(), Error> {
    let now = Instant::now();
    let (mut next_flush, mut next_snapshot) = (now + every, now + SNAPSHOT_EVERY.min(every));
    let mut sequence = 0;
    loop {
        let end_of_run = match rx.recv_deadline(next_flush.min(next_snapshot)) {
            Ok(mut batch) => {
                let mut end = false;
                for (sample, received_ns) in batch.drain(..) {
                    end |= matches!(sample, Sample::Status(st) if st.phase() == Some(RunPhase::Finished));
                    writer.push(sample, received_ns).map_err(record_error)?;
                }
                let _ = spare.try_send(batch);
                end
            }
            Err(RecvTimeoutError::Timeout) => false,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let now = Instant::now();
        if end_of_run || now >= next_flush {
            writer.flush().map_err(record_error)?;
            next_flush = now + every;
        }
        if end_of_run || now >= next_snapshot {
            sequence += 1;
            let m = writer.snapshot(sequence);
            if let Ok(mut s) = slot.lock() {
                *s = Some(m);
            }
            next_snapshot = now + SNAPSHOT_EVERY.min(every);
        }
    }
    let summary = writer.finish().map_err(record_error)?;
    let path = out.join("summary.json");
    let text = serde_json::to_string_pretty(&summary).map_err(|e| Error::service("summary.json", e))? + "\n";
    // whole or not at all: a reader never finds an empty summary.json
    hil_logger::write_atomically(&path, text.as_bytes()).map_err(|e| {
        let what = format!("cannot write {}", path.display());
        if hil_logger::disk_full(&e) {
            Error::DiskFull { what, source: e.into() }
        } else {
            Error::service(what, e)
        }
    })?;
    tracing::info!("logger: wrote {} ({} ticks, {} samples lost)", path.display(), summary.ticks, summary.samples.lost);
    Ok(())
}

fn receive(
    args: &Args,
    s: &hil_scenario::Scenario,
    tx: Sender<Batch>,
    spare: Receiver<Batch>,
    slot: Slot,
) -> Result<Ended, Error> {
    let mut node = Node::join(ServiceId::Logger, &args.node.domain, &s.settings())?;
    let d = &node.domain;
    let mut task = Task {
        sensor: d.subscriber(&topic::SENSOR, LOG_TICK_BUFFER)?,
        setpoint: d.subscriber(&topic::SETPOINT, LOG_BUFFER)?,
        command: d.subscriber(&topic::COMMAND, LOG_TICK_BUFFER)?,
        state: d.subscriber(&topic::PLANT_STATE, LOG_TICK_BUFFER)?,
        telemetry: d.subscriber(&topic::TELEMETRY, LOG_TICK_BUFFER)?,
        info: d.subscriber(&topic::SERVICE_INFO, 16)?,
        monitor: MonitorOutbox::create(d)?,
        slot,
        last_published: None,
        tx,
        batch: Vec::with_capacity(BATCH),
        spare,
        handed_ns: 0,
        writer_gone: false,
        status_sent: (false, false),
        quiet_since: None,
        stop_at: None,
        params: d.subscriber(&topic::PARAMS, PARAMS_HISTORY)?,
    };
    let waker = d.waker(ServiceId::Logger)?;
    let ended = run_woken(&mut node, &waker, &mut task);
    // what the last wake-ups gathered
    task.hand_over();
    let ended = ended?;
    if let Ended::PlantSilent { silence_ms } = ended {
        // the record says what the logger saw: the plant's own end never came
        let _ = task.tx.send(vec![(Sample::PlantSilent { silence_ms }, 0)]);
    }
    Ok(ended)
}

struct Task {
    sensor: Inbox<SensorSample>,
    setpoint: Inbox<Setpoint>,
    command: Inbox<Command>,
    state: Inbox<PlantState>,
    telemetry: Inbox<Telemetry>,
    info: Inbox<ServiceInfo>,
    monitor: MonitorOutbox,
    slot: Slot,
    last_published: Option<Monitor>,
    tx: Sender<Batch>,
    /// Samples received and not handed over yet; emptied batches come back on `spare`.
    batch: Batch,
    spare: Receiver<Batch>,
    /// When the last batch was handed over.
    handed_ns: u64,
    writer_gone: bool,
    status_sent: (bool, bool),
    quiet_since: Option<u64>,
    stop_at: Option<u64>,
    params: Inbox<TuneAck>,
}

impl Task {
    /// Hands the samples gathered so far to the writer.
    fn hand_over(&mut self) {
        if self.batch.is_empty() {
            return;
        }
        let fresh = self.spare.try_recv().unwrap_or_else(|_| Vec::with_capacity(BATCH));
        if self.tx.send(std::mem::replace(&mut self.batch, fresh)).is_err() {
            self.writer_gone = true;
        }
    }

    /// Publishes the writer's newest snapshot (never blocks: `try_lock`, safe overflow); at
    /// the end, the last one again with the plant's end of run.
    fn publish_monitor(&mut self, cx: &Cx, last: bool) {
        let fresh = self.slot.try_lock().ok().and_then(|mut s| s.take());
        let Some(mut m) = fresh.or(if last { self.last_published } else { None }) else { return };
        if let Some(f) = cx.run.finished {
            m.phase = PHASE_FINISHED;
            m.end_reason = f.reason;
            // the plant's own count: the last rows may still wait in the join (a late
            // command) when this, the run's last snapshot, goes out
            m.ticks = m.ticks.max(f.ticks);
        }
        self.monitor.publish(m);
        self.last_published = Some(m);
    }
}

impl Woken for Task {
    fn warm(&self) {
        warm_up(&[&self.sensor, &self.setpoint, &self.command, &self.state, &self.telemetry]);
    }

    fn poll_interval(&self) -> Duration {
        Duration::from_millis(20)
    }

    fn on_wake(&mut self, cx: &Cx) -> Result<Flow, Error> {
        // the wake-up is the receive time of what it drains
        let (batch, now) = (&mut self.batch, cx.now_ns);
        let mut got = self.sensor.drain(|x| batch.push((Sample::Sensor(x), now)))?;
        got += self.setpoint.drain(|x| batch.push((Sample::Setpoint(x), now)))?;
        got += self.command.drain(|x| batch.push((Sample::Command(x), now)))?;
        got += self.state.drain(|x| batch.push((Sample::State(x), now)))?;
        got += self.telemetry.drain(|x| batch.push((Sample::Telemetry(x), now)))?;
        got += self.info.drain(|x| batch.push((Sample::Info(x), now)))?;
        // a parameter change is rare: handed to the writer at once (params.csv, run.mcap)
        let changes = self.params.drain(|x| batch.push((Sample::Params(Box::new(x)), now)))?;
        got += changes;
        let mut status = changes > 0;
        if let (Some(st), false) = (cx.run.running, self.status_sent.0) {
            self.status_sent.0 = true;
            batch.push((Sample::Status(st), now));
            status = true;
        }
        if let (Some(st), false) = (cx.run.finished, self.status_sent.1) {
            self.status_sent.1 = true;
            batch.push((Sample::Status(st), now));
            status = true;
        }
        // the run's start and end and a change at once (the progress line, the end of the
        // record and the next `hil tune` wait for them), everything else by the batch
        if status || self.batch.len() >= BATCH || now.saturating_sub(self.handed_ns) >= HAND_OFF.as_nanos() as u64 {
            self.hand_over();
            self.handed_ns = now;
        }
        if self.writer_gone {
            // the writer stopped on an error (a full disk): the record cannot go on, so the
            // logger leaves at once and its exit code names the cause to the launcher
            tracing::error!("logger: ticks.csv cannot be written any more; leaving the run");
            return Ok(Flow::Done);
        }
        self.publish_monitor(cx, false);
        // after FINISHED, drain until 100 ms pass without a sample (late telemetry)
        if cx.run.finished.is_some() {
            let since = if got > 0 { cx.now_ns } else { *self.quiet_since.get_or_insert(cx.now_ns) };
            self.quiet_since = Some(since);
            if cx.now_ns - since > 100_000_000 {
                self.hand_over();
                self.publish_monitor(cx, true);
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
