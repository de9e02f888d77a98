//! The rules of a tick, over the loop the processes run (`hil_node::OwnerLoop`), the plant's
//! own cycle (`PlantCycle`: the miss rules, the envelope, the safe state) and in-memory
//! ports on a fake clock: no process, the exact tick sequence asserted.
use hil_interfaces::{plant_status, EndReason, FaultDetail, PlantState, SensorSample, ServiceId};
use hil_model::CylinderParams;
use hil_node::{Liveness, MemoryPorts, Mode, Outcome, OwnerLoop, Reply, RunSettings, Sent};
use hil_plant::{
    CycleConfig, Emulation, IoError, PlantCycle, PlantIo, PlantParams, Read, SafetyParams, SensorParams, SimIo,
    UncertaintyParams,
};
use hil_runtime::FakeClock;

const T_US: u32 = 500;
const TAU_US: u32 = 100;

fn settings(mode: Mode, ticks: u64, max_misses: u32) -> RunSettings {
    let mut s = RunSettings { mode, ticks, logger_stall_ms: 200, ..Default::default() };
    (s.timing.period_us, s.timing.io_delay_us, s.timing.max_consecutive_misses) = (T_US, TAU_US, max_misses);
    s
}

fn config(s: &RunSettings, safety: SafetyParams) -> CycleConfig {
    CycleConfig::of(s, &Default::default(), safety)
}

fn sim_io(s: &RunSettings) -> SimIo {
    let sensor = SensorParams { ideal: true, ..Default::default() };
    let (m, p, u) = (CylinderParams::default(), PlantParams::default(), UncertaintyParams::default());
    SimIo::new(&m, &p, &u, &sensor, s.timing.period_s(), s.timing.io_delay_s())
}

fn plant(s: &RunSettings, safety: SafetyParams) -> PlantCycle {
    let p = PlantParams::default();
    let mut c = PlantCycle::with_io(sim_io(s), p.valve_limit_v, &CylinderParams::default(), config(s, safety));
    c.activate().unwrap();
    c
}

fn run<Io: PlantIo + Emulation, R: FnMut(&SensorSample) -> Reply>(
    s: &RunSettings,
    cycle: &mut PlantCycle<Io>,
    ports: &mut MemoryPorts<R>,
    clock: &mut FakeClock,
) -> Outcome {
    OwnerLoop::new(s, false, clock.peek_ns()).run(ports, clock, cycle).expect("in-memory ports do not fail")
}

/// (applied voltage, status without the fault bit) of every completed tick.
fn applied(states: &[PlantState]) -> Vec<(f64, u32)> {
    states.iter().map(|st| (st.applied_voltage_v, st.status & !plant_status::FAULT)).collect()
}

/// The last tick went to 0 V for `detail`.
fn ended_safe(states: &[PlantState], detail: FaultDetail) {
    let last = states.last().expect("a tick");
    assert_eq!(
        (last.applied_voltage_v, FaultDetail::from_wire(last.fault_detail), last.status & plant_status::FAULT),
        (0.0, Some(detail), plant_status::FAULT),
        "tick {}",
        last.tick
    );
}

#[test]
fn real_time_holds_the_last_command_on_a_miss_and_the_third_in_a_row_is_a_dead_peer() {
    let s = settings(Mode::Realtime, 20, 3);
    let mut ports = MemoryPorts::new(|x: &SensorSample| match x.tick {
        // late twice, answered, then silent
        2 | 3 => Reply::Command { u_v: 9.0, after_ns: TAU_US as u64 * 1000 + 1 },
        5.. => Reply::Silent,
        k => Reply::at_once(0.1 * (k + 1) as f64),
    });
    let out = run(&s, &mut plant(&s, SafetyParams::default()), &mut ports, &mut FakeClock::at(0));
    assert_eq!((out.reason, out.ticks, out.misses), (EndReason::DeadPeer, 8, 5));
    let miss = plant_status::DEADLINE_MISS;
    let got = applied(&ports.states());
    let expected = [(0.1, 0), (0.2, 0), (0.2, miss), (0.2, miss), (0.5, 0), (0.5, miss), (0.5, miss), (0.0, miss)];
    assert_eq!(got.len(), expected.len());
    for (k, ((u, st), (eu, est))) in got.iter().zip(expected).enumerate() {
        assert!((u - eu).abs() < 1e-12 && *st == est, "tick {k}: {u} V {st:#x}, expected {eu} V {est:#x}");
    }
    ended_safe(&ports.states(), FaultDetail::DeadPeer);
    let fin = ports.finished().unwrap();
    assert_eq!((fin.ticks, fin.deadline_misses, fin.valve_voltage_v), (8, 5, 0.0));
}

#[test]
fn misses_the_plant_caused_itself_never_make_a_dead_peer() {
    // every sample goes out after t_k + τ_io: the timer wakes the plant 150 µs late, and
    // no early wake-up absorbs it
    let mut s = settings(Mode::Realtime, 100, 3);
    s.timing.wake_early_us = 0;
    let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::Command { u_v: 1.0, after_ns: 10_000 });
    let mut clock = FakeClock::at(0).with_lateness(150_000);
    let out = run(&s, &mut plant(&s, SafetyParams::default()), &mut ports, &mut clock);
    assert_eq!((out.reason, out.ticks, out.misses), (EndReason::Completed, 100, 100));
    let late = plant_status::DEADLINE_MISS | plant_status::PLANT_LATE;
    assert!(ports.states().iter().all(|st| st.status == late && st.applied_voltage_v == 0.0));
}

#[test]
fn in_lockstep_one_missing_command_is_a_dead_peer() {
    let s = settings(Mode::Lockstep, 50, 20);
    let mut ports = MemoryPorts::new(|x: &SensorSample| if x.tick == 7 { Reply::Silent } else { Reply::at_once(1.0) });
    let out = run(&s, &mut plant(&s, SafetyParams::default()), &mut ports, &mut FakeClock::at(0));
    assert_eq!((out.reason, out.ticks, out.misses), (EndReason::DeadPeer, 8, 1));
    assert_eq!(applied(&ports.states())[..7], [(1.0, 0); 7]);
    ended_safe(&ports.states(), FaultDetail::DeadPeer);
}

#[test]
fn a_command_from_the_future_drives_the_valve_to_0v() {
    let s = settings(Mode::Lockstep, 50, 20);
    let mut ports =
        MemoryPorts::new(|x: &SensorSample| if x.tick == 3 { Reply::FromTheFuture(4) } else { Reply::at_once(2.0) });
    let out = run(&s, &mut plant(&s, SafetyParams::default()), &mut ports, &mut FakeClock::at(0));
    assert_eq!((out.reason, out.ticks), (EndReason::InvalidInput, 4));
    assert_eq!(applied(&ports.states())[..3], [(2.0, 0); 3]);
    ended_safe(&ports.states(), FaultDetail::CommandFromTheFuture);
}

#[test]
fn a_lost_logger_drives_the_valve_to_0v_whatever_the_command() {
    let s = settings(Mode::Lockstep, 50, 20);
    let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::at_once(3.0));
    ports.give_up = Some((5, ServiceId::Logger, Liveness::Gone));
    let out = run(&s, &mut plant(&s, SafetyParams::default()), &mut ports, &mut FakeClock::at(0));
    assert_eq!((out.reason, out.ticks, out.logger_lost), (EndReason::DeadPeer, 6, true));
    ended_safe(&ports.states(), FaultDetail::LoggerSilent);
}

/// The emulated cylinder, without a reading at the ticks listed.
struct Gaps {
    io: SimIo,
    missing: std::ops::Range<u64>,
}

impl PlantIo for Gaps {
    type Params = std::ops::Range<u64>;
    fn configure(missing: &Self::Params, s: &hil_scenario::Scenario) -> Result<Self, IoError> {
        Ok(Self { io: SimIo::configure(&Default::default(), s)?, missing: missing.clone() })
    }
    fn read(&mut self, k: u64) -> Read {
        if self.missing.contains(&k) {
            Read::Missing
        } else {
            self.io.read(k)
        }
    }
    fn write(&mut self, k: u64, u_v: f64) -> Result<(), IoError> {
        self.io.write(k, u_v)
    }
    fn deactivate(&mut self) {}
}

impl Emulation for Gaps {
    fn hold(&mut self, u_prev_v: f64) {
        self.io.hold(u_prev_v)
    }
}

#[test]
fn ticks_without_a_reading_hold_the_valve_until_the_miss_limit_then_0v() {
    let s = settings(Mode::Realtime, 50, 4);
    let p = PlantParams::default();
    let io = Gaps { io: sim_io(&s), missing: 10..40 };
    let mut cycle =
        PlantCycle::with_io(io, p.valve_limit_v, &CylinderParams::default(), config(&s, SafetyParams::DEFAULT));
    cycle.activate().unwrap();
    let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::at_once(0.5));
    let out = run(&s, &mut cycle, &mut ports, &mut FakeClock::at(0));
    // three ticks without a reading hold 0.5 V; the fourth in a row is the device lost
    assert_eq!((out.reason, out.ticks), (EndReason::DeadPeer, 14));
    let st = ports.states();
    let none = plant_status::NO_READING | plant_status::DEADLINE_MISS | plant_status::PLANT_LATE;
    assert_eq!(applied(&st)[9..13], [(0.5, 0), (0.5, none), (0.5, none), (0.5, none)]);
    ended_safe(&st, FaultDetail::NoReading);
    let sensors = ports.sent.iter().filter(|x| matches!(x, Sent::Sensor(_))).count();
    assert_eq!(sensors, 10, "no sample is sent for a tick without a reading");
}

#[test]
fn the_end_stop_is_reported_and_the_envelope_ends_the_run_before_it() {
    // open loop at +10 V: the piston runs into its upper end stop
    let s = settings(Mode::Lockstep, 4000, 20);
    let off = SafetyParams { enabled: false, ..SafetyParams::DEFAULT };
    let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::at_once(10.0));
    let out = run(&s, &mut plant(&s, off), &mut ports, &mut FakeClock::at(0));
    assert_eq!(out.reason, EndReason::Completed, "an end stop is no fault");
    let st = ports.states();
    let first = st.iter().position(|x| x.status & plant_status::END_STOP_HIGH != 0).expect("the end stop is reached");
    let stroke_max = PlantParams::default().stroke_max_m;
    assert!(st[..first].iter().all(|x| x.position_m < stroke_max), "no end stop reported before it is reached");
    assert!(st[first..].iter().all(|x| x.status & plant_status::END_STOP_HIGH != 0));
    // with the envelope on, its soft limit ends the run at 0 V first
    let mut ports = MemoryPorts::new(|_: &SensorSample| Reply::at_once(10.0));
    let out = run(&s, &mut plant(&s, SafetyParams::DEFAULT), &mut ports, &mut FakeClock::at(0));
    assert_eq!(out.reason, EndReason::Envelope);
    assert!((out.ticks as usize) < first, "ended at tick {} before the end stop at tick {first}", out.ticks - 1);
    let st = ports.states();
    ended_safe(&st, FaultDetail::Position);
    assert!(st[..st.len() - 1].iter().all(|x| x.position_m <= SafetyParams::DEFAULT.position_max_m));
}
