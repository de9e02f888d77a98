//! The tick join: samples of the per-tick topics, arriving in any interleaving, become one
//! row per tick, released in tick order as soon as no missing sample can still come.
use std::collections::BTreeMap;

use hil_interfaces::{
    plant_status, Command, PlantState, RunStatus, SensorSample, ServiceId, ServiceInfo, Setpoint, Telemetry, TuneAck,
};

use crate::stats::SequenceTracker;

/// Most rows held back waiting for samples (a dead publisher must not grow memory).
pub const MAX_PENDING_ROWS: usize = 65_536;

/// One received sample of any topic the logger subscribes to.
#[derive(Debug, Clone)]
pub enum Sample {
    /// Sensor sample.
    Sensor(SensorSample),
    /// Setpoint.
    Setpoint(Setpoint),
    /// Command.
    Command(Command),
    /// Plant truth.
    State(PlantState),
    /// Telemetry.
    Telemetry(Telemetry),
    /// Run status.
    Status(RunStatus),
    /// A service's end-of-loop report.
    Info(ServiceInfo),
    /// An accepted parameter change, as the process that applied it answered it.
    Params(Box<TuneAck>),
    /// The logger itself took the plant for dead: no tick for `silence_ms`.
    PlantSilent {
        /// How long the plant had been silent.
        silence_ms: u64,
    },
}

/// The per-tick topics a row joins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TickTopic {
    /// `SensorSample`.
    Sensor = 0,
    /// `Setpoint`.
    Setpoint = 1,
    /// `Command`.
    Command = 2,
    /// `PlantState`.
    PlantState = 3,
    /// `Telemetry` of the plant (the controller's is not per tick).
    PlantTelemetry = 4,
}

impl TickTopic {
    /// Every joined topic, in index order.
    pub const ALL: [TickTopic; 5] =
        [TickTopic::Sensor, TickTopic::Setpoint, TickTopic::Command, TickTopic::PlantState, TickTopic::PlantTelemetry];

    /// The topic and tick of a sample, `None` for those that are not part of a row.
    pub fn of(sample: &Sample) -> Option<(TickTopic, u64)> {
        match sample {
            Sample::Sensor(x) => Some((TickTopic::Sensor, x.tick)),
            Sample::Setpoint(x) => Some((TickTopic::Setpoint, x.tick)),
            Sample::Command(x) => Some((TickTopic::Command, x.tick)),
            Sample::State(x) => Some((TickTopic::PlantState, x.tick)),
            Sample::Telemetry(x) if x.service == (ServiceId::Plant as u32) => Some((TickTopic::PlantTelemetry, x.tick)),
            _ => None,
        }
    }
}

/// The samples of one tick, as far as they arrived.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct Tick {
    /// The tick.
    pub tick: u64,
    /// Sensor sample k.
    pub sensor: Option<SensorSample>,
    /// Setpoint k.
    pub setpoint: Option<Setpoint>,
    /// Command k.
    pub command: Option<Command>,
    /// Plant truth at k.
    pub state: Option<PlantState>,
    /// The plant's telemetry of tick k.
    pub plant_tm: Option<Telemetry>,
}

impl Tick {
    fn has(&self, topic: TickTopic) -> bool {
        match topic {
            TickTopic::Sensor => self.sensor.is_some(),
            TickTopic::Setpoint => self.setpoint.is_some(),
            TickTopic::Command => self.command.is_some(),
            TickTopic::PlantState => self.state.is_some(),
            TickTopic::PlantTelemetry => self.plant_tm.is_some(),
        }
    }

    fn set(&mut self, sample: &Sample) {
        match *sample {
            Sample::Sensor(x) => self.sensor = Some(x),
            Sample::Setpoint(x) => self.setpoint = Some(x),
            Sample::Command(x) => self.command = Some(x),
            Sample::State(x) => self.state = Some(x),
            Sample::Telemetry(x) => self.plant_tm = Some(x),
            Sample::Status(_) | Sample::Info(_) | Sample::Params(_) | Sample::PlantSilent { .. } => {}
        }
    }

    /// Tracking error z_1 = x_meas − x_d, the quantity of eqs (31)–(33).
    pub fn z1_m(&self) -> Option<f64> {
        Some(self.sensor?.position_m - self.setpoint?.position_m)
    }

    /// The command of this tick missed t_k + τ_io (as the plant saw it).
    pub fn deadline_miss(&self) -> bool {
        self.state.is_some_and(|s| s.status & plant_status::DEADLINE_MISS != 0)
    }

    /// The plant itself published sensor k after t_k + τ_io.
    pub fn plant_late(&self) -> bool {
        self.state.is_some_and(|s| s.status & plant_status::PLANT_LATE != 0)
    }

    /// Plant wake-up after t_k in ns (meaningful in real time only).
    pub fn wake_lateness_ns(&self) -> Option<i64> {
        self.plant_tm.map(|tm| tm.wake_mono_ns as i64 - tm.deadline_mono_ns as i64)
    }

    /// Sensor k published → command k received by the plant, in ns.
    pub fn loop_latency_ns(&self) -> Option<i64> {
        let (s, tm) = (self.sensor?, self.plant_tm.filter(|t| t.peer_mono_ns != 0)?);
        Some(tm.peer_mono_ns as i64 - s.published_mono_ns as i64)
    }
}

/// Joins samples by tick. Each topic delivers its ticks in order, so a row is final once
/// every topic either delivered its sample or already delivered a later tick: a late
/// command still arrives before the next command and lands in its own row, while a
/// command the controller never sent is known missing as soon as the next one comes.
#[derive(Debug, Default)]
pub struct Join {
    pending: BTreeMap<u64, Tick>,
    next_row: u64,
    /// Newest tick received per topic.
    newest: [Option<u64>; 5],
    seq: [SequenceTracker; 5],
    closed: bool,
}

impl Join {
    /// Takes a sample; returns whether it belongs to a row (controller telemetry, run status
    /// and service infos do not). A sample for a row already released is late: it is
    /// counted but cannot be joined.
    pub fn push(&mut self, sample: &Sample) -> bool {
        let Some((topic, tick)) = TickTopic::of(sample) else { return false };
        let i = topic as usize;
        self.seq[i].observe(tick);
        self.newest[i] = Some(self.newest[i].map_or(tick, |t| t.max(tick)));
        if tick >= self.next_row {
            self.pending.entry(tick).or_insert_with(|| Tick { tick, ..Tick::default() }).set(sample);
        }
        true
    }

    /// The next row in tick order, once it is final (or held back too long, or the join is
    /// closed).
    pub fn pop_ready(&mut self) -> Option<Tick> {
        let (&tick, row) = self.pending.first_key_value()?;
        if !(self.closed || self.is_final(row) || self.pending.len() > MAX_PENDING_ROWS) {
            return None;
        }
        let row = *row;
        self.pending.remove(&tick);
        self.next_row = tick + 1;
        Some(row)
    }

    fn is_final(&self, row: &Tick) -> bool {
        TickTopic::ALL.iter().all(|&t| row.has(t) || self.newest[t as usize].is_some_and(|n| n > row.tick))
    }

    /// Ends the run after `ticks` ticks: rows from `ticks` on are dropped (setpoints the
    /// trajectory published ahead of a run that ended early are not ticks), ticks never
    /// received up to the last are counted lost, and every remaining row becomes ready.
    pub fn close(&mut self, ticks: u64) {
        self.pending.retain(|&t, _| t < ticks);
        if ticks > 0 {
            for s in self.seq.iter_mut() {
                s.close(ticks - 1);
            }
        }
        self.closed = true;
    }

    /// Newest tick received on `topic`.
    pub fn newest(&self, topic: TickTopic) -> Option<u64> {
        self.newest[topic as usize]
    }

    /// Sample accounting of `topic` (final after [`Join::close`]).
    pub fn sequence(&self, topic: TickTopic) -> SequenceTracker {
        self.seq[topic as usize]
    }

    /// Rows waiting for samples.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }
}
