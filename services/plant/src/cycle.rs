//! One tick of the clock owner as pure decisions: sample at t_k, integrate [t_k, t_k + τ_io)
//! with command k−1, then — once command k has arrived or its deadline passed — apply,
//! hold (a miss) or fault, and integrate the rest of the period. No I/O, no clock, no
//! allocation: the process shell and the in-process loop (`hil-sim`) drive the same code,
//! which is what makes their streams bit-identical.
use hil_interfaces::{plant_status, sensor_status, FaultDetail, PlantState, SensorSample};
// What a tick is given and returns belongs to the loop that runs it (`hil-node`).
use hil_model::CylinderParams;
pub use hil_node::{Arrival, LoggerWatch, TickResult};

use crate::envelope::{Envelope, SafetyParams};
use crate::io::{Emulation, IoError, Lifecycle, PlantIo, Read, SimIo};
use crate::physics::StateVec;
use hil_scenario::plant::{PlantParams, SensorParams, UncertaintyParams};

/// What the plant does over [t_k + τ_io, t_(k+1)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Apply command k.
    Apply(f64),
    /// Hold command k−1 (a deadline miss).
    Hold,
    /// Drive the valve to its safe state and end the run.
    Fault(FaultDetail),
}

/// The miss / hold / fault / dead-peer rules of the timing contract (`interfaces/README.md`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissRules {
    lockstep: bool,
    valve_limit_v: f64,
    max_consecutive: u32,
    consecutive: u32,
    misses: u64,
}

impl MissRules {
    /// Rules for a run; `max_consecutive` is `timing.max_consecutive_misses` (real time),
    /// `valve_limit_v` the valve's range (a command beyond it breaks the contract: the
    /// controller limits its output).
    pub fn new(lockstep: bool, max_consecutive: u32, valve_limit_v: f64) -> Self {
        Self { lockstep, valve_limit_v, max_consecutive, consecutive: 0, misses: 0 }
    }

    /// Judges command k. Returns the verdict and the [`plant_status`] bits it sets.
    ///
    /// * A command flagged `FAULT_NON_FINITE` or with a non-finite voltage: fault; one
    ///   beyond the valve's range (more than rounding) or for a future tick: invalid input.
    /// * A miss holds k−1 and is counted. In lockstep the watchdog already waited for it:
    ///   the peer is dead. In real time `max_consecutive` misses in a row are a dead peer,
    ///   but a miss the plant caused itself (`plant_late`) does not count towards that.
    pub fn judge(&mut self, arrival: &Arrival) -> (Verdict, u32) {
        match *arrival {
            Arrival::Command(c) => {
                if c.status & hil_interfaces::command_status::FAULT_NON_FINITE != 0 || !c.valve_voltage_v.is_finite() {
                    (Verdict::Fault(FaultDetail::CommandNonFinite), plant_status::FAULT)
                } else if c.status & hil_interfaces::command_status::FAULT_INPUT_RANGE != 0 {
                    (Verdict::Fault(FaultDetail::SensorRefused), plant_status::FAULT)
                } else if c.valve_voltage_v.abs() > self.valve_limit_v * (1.0 + 1e-9) {
                    (Verdict::Fault(FaultDetail::CommandOutOfRange), plant_status::FAULT)
                } else {
                    self.consecutive = 0;
                    (Verdict::Apply(c.valve_voltage_v), 0)
                }
            }
            Arrival::Missed { plant_late } => {
                self.misses += 1;
                let mut status = plant_status::DEADLINE_MISS;
                if !self.lockstep && plant_late {
                    status |= plant_status::PLANT_LATE;
                } else {
                    self.consecutive += 1;
                }
                if self.lockstep || self.consecutive >= self.max_consecutive {
                    (Verdict::Fault(FaultDetail::DeadPeer), status | plant_status::FAULT)
                } else {
                    (Verdict::Hold, status)
                }
            }
            Arrival::Invalid(detail) | Arrival::PeerLost(detail) => (Verdict::Fault(detail), plant_status::FAULT),
        }
    }

    /// Misses so far.
    pub fn misses(&self) -> u64 {
        self.misses
    }
}

/// The timing and fault settings of a [`PlantCycle`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleConfig {
    /// T.
    pub period_s: f64,
    /// τ_io.
    pub io_delay_s: f64,
    /// Lockstep (a miss is a dead peer) or real time.
    pub lockstep: bool,
    /// `timing.max_consecutive_misses`.
    pub max_consecutive_misses: u32,
    /// `faults.sensor_nan_at_tick`: the position reading of this tick is NaN.
    pub sensor_nan_at_tick: Option<u64>,
    /// `[safety]`: the envelope every sample is checked against.
    pub safety: SafetyParams,
}

impl CycleConfig {
    /// The cycle of a run with `settings` (mode, T, τ_io, the miss limit), its deliberate
    /// `faults` and its envelope: one rule for the process, the in-process loop and tests.
    pub fn of(settings: &hil_node::RunSettings, faults: &hil_scenario::FaultParams, safety: SafetyParams) -> Self {
        Self {
            period_s: settings.timing.period_s(),
            io_delay_s: settings.timing.io_delay_s(),
            lockstep: settings.mode == hil_node::Mode::Lockstep,
            max_consecutive_misses: settings.timing.misses_limit(),
            sensor_nan_at_tick: faults.sensor_nan_at_tick,
            safety,
        }
    }

    /// The cycle of a scenario's clock owner, whatever its I/O.
    pub fn of_scenario(s: &hil_scenario::Scenario) -> Self {
        Self::of(&s.settings(), &s.faults, s.safety)
    }
}

/// The valve voltage of the safe state: 0 V, the spool centred.
pub const SAFE_VOLTAGE_V: f64 = 0.0;

/// The clock owner's side of one tick, in the order the timing contract prescribes, over
/// an I/O backend: the emulated plant ([`SimIo`], the default) or a DAQ bridge. The policy
/// is the cycle's, whatever the backend: the valve's saturation, the miss rules, the
/// envelope, the safe state.
#[derive(Debug, Clone)]
pub struct PlantCycle<Io: PlantIo + Emulation = SimIo> {
    io: Lifecycle<Io>,
    valve_limit_v: f64,
    rules: MissRules,
    envelope: Envelope,
    breach: Option<FaultDetail>,
    io_fault: bool,
    missing_in_a_row: u32,
    cfg: CycleConfig,
    period_ns: u64,
    u_prev: f64,
    tick: u64,
    at_sample: (StateVec, u32),
}

impl PlantCycle<SimIo> {
    /// The emulated plant at rest at tick 0, active.
    pub fn new(
        model: &CylinderParams,
        plant: &PlantParams,
        uncertainty: &UncertaintyParams,
        sensor: &SensorParams,
        cfg: CycleConfig,
    ) -> Self {
        let io = SimIo::new(model, plant, uncertainty, sensor, cfg.period_s, cfg.io_delay_s);
        let mut c = Self::with_io(io, plant.valve_limit_v, &uncertainty.true_cylinder(model), cfg);
        c.activate().expect("the emulated plant has nothing to start");
        c
    }

    /// The emulated plant.
    pub fn plant(&self) -> &crate::Plant {
        self.io.io().plant()
    }
}

impl<Io: PlantIo + Emulation> PlantCycle<Io> {
    /// The cycle of scenario `s` over the backend configured from its block `params`,
    /// inactive ([`PlantCycle::activate`] before tick 0).
    pub fn configure(params: &Io::Params, s: &hil_scenario::Scenario) -> Result<Self, IoError> {
        let io = Io::configure(params, s)?;
        Ok(Self::with_io(
            io,
            s.plant.valve_limit_v,
            &s.uncertainty.true_cylinder(&s.model),
            CycleConfig::of_scenario(s),
        ))
    }

    /// The cycle over the configured backend `io`, inactive: `valve_limit_v` is the valve's
    /// range, `cylinder` the one the envelope's pressure limits come from (P_r, P_s).
    pub fn with_io(io: Io, valve_limit_v: f64, cylinder: &CylinderParams, cfg: CycleConfig) -> Self {
        Self {
            io: Lifecycle::new(io),
            valve_limit_v,
            rules: MissRules::new(cfg.lockstep, cfg.max_consecutive_misses, valve_limit_v),
            envelope: Envelope::new(&cfg.safety, cylinder, cfg.period_s),
            breach: None,
            io_fault: false,
            missing_in_a_row: 0,
            period_ns: (cfg.period_s * 1e9).round() as u64,
            cfg,
            u_prev: 0.0,
            tick: 0,
            at_sample: ([0.0; 4], 0),
        }
    }

    /// Activates the backend (just before tick 0).
    pub fn activate(&mut self) -> Result<(), IoError> {
        self.io.activate()
    }

    /// t_k: reads the sensors for tick `k`; `None` when the backend has no reading for it
    /// (the tick is then completed as a miss of the plant's own, or the backend's fault).
    /// `published_mono_ns` is left 0 for the caller.
    pub fn sample(&mut self, k: u64) -> Option<SensorSample> {
        self.tick = k;
        let s = match self.io.read(k) {
            Read::Sampled(s) => s,
            // real time: a few lost frames hold the valve; as many in a row as the miss
            // rules allow a peer, and the valve is not left acting on no feedback
            Read::Missing if self.missing_in_a_row + 1 < self.cfg.max_consecutive_misses.max(1) => {
                self.missing_in_a_row += 1;
                self.at_sample.1 = plant_status::NO_READING;
                self.breach = None;
                return None;
            }
            Read::Missing => {
                self.at_sample.1 = plant_status::NO_READING;
                self.breach = Some(FaultDetail::NoReading);
                self.io_fault = true;
                return None;
            }
            // the bridge's own lateness (a dropped stale frame): held, not counted
            Read::Stale => {
                self.at_sample.1 = plant_status::NO_READING;
                self.breach = None;
                return None;
            }
            Read::Fault(detail) => {
                self.at_sample.1 = plant_status::NO_READING;
                self.breach = Some(detail);
                self.io_fault = true;
                return None;
            }
        };
        self.missing_in_a_row = 0;
        let mut r = s.reading;
        if self.cfg.sensor_nan_at_tick == Some(k) {
            r.position_m = f64::NAN;
        }
        let stop = s.end_stop;
        let x = s.truth.unwrap_or([r.position_m, r.velocity_m_per_s.unwrap_or(f64::NAN), r.p1_pa, r.p2_pa]);
        self.at_sample = (x, plant_status::of_end_stop(stop));
        let mut status = sensor_status::of_end_stop(stop);
        if r.velocity_m_per_s.is_some() {
            status |= sensor_status::VELOCITY_VALID;
        }
        let sample = SensorSample {
            tick: k,
            sample_time_ns: k * self.period_ns,
            position_m: r.position_m,
            p1_pa: r.p1_pa,
            p2_pa: r.p2_pa,
            velocity_m_per_s: r.velocity_m_per_s.unwrap_or(0.0),
            status,
            spin_us: 0,
            published_mono_ns: 0,
        };
        // a non-finite reading goes to the controller (which answers 0 V, flagged) and ends
        // the run as non-finite; every other breach ends it here, at this tick
        self.breach = self.envelope.check(&sample, self.u_prev);
        Some(sample)
    }

    /// [t_k, t_k + τ_io): command k−1 still acts.
    pub fn first_segment(&mut self) {
        self.io.io_mut().hold(self.u_prev);
    }

    /// Judges command k, integrates [t_k + τ_io, t_(k+1)) with what was decided and reports
    /// the tick. A breach of the safety envelope at t_k, or a non-finite plant state after
    /// the step, is a fault too.
    pub fn complete(&mut self, arrival: &Arrival) -> TickResult {
        let (mut verdict, mut status) = self.rules.judge(arrival);
        // a lost device is the cause, whatever the miss rules make of the missing tick
        if let Some(b) = self.breach.filter(|_| self.io_fault || !matches!(verdict, Verdict::Fault(_))) {
            verdict = Verdict::Fault(b);
            status |= plant_status::FAULT;
        }
        status |= self.at_sample.1;
        let (mut u_k, mut detail) = match verdict {
            Verdict::Apply(u) => (crate::physics::saturate_valve(u, self.valve_limit_v), None),
            Verdict::Hold => (self.u_prev, None),
            Verdict::Fault(detail) => (SAFE_VOLTAGE_V, Some(detail)),
        };
        if let Err(e) = self.io.write(self.tick, u_k) {
            // the output no longer follows the loop: the run ends here, the backend is
            // deactivated (its safe output) by the loop's shutdown
            status |= plant_status::FAULT;
            detail = detail.or(Some(e.detail()));
            u_k = SAFE_VOLTAGE_V;
        }
        if !self.io.io().is_finite() {
            status |= plant_status::FAULT;
            detail = detail.or(Some(FaultDetail::PlantNonFinite));
        }
        self.u_prev = u_k;
        let x = self.at_sample.0;
        let k = self.tick;
        TickResult {
            state: PlantState {
                tick: k,
                sample_time_ns: k * self.period_ns,
                position_m: x[0],
                velocity_m_per_s: x[1],
                p1_pa: x[2],
                p2_pa: x[3],
                applied_voltage_v: u_k,
                status,
                fault_detail: detail.map_or(0, |d| d as u32),
            },
            end: detail.map(FaultDetail::end_reason),
        }
    }

    /// A throw-away step (the pre-roll's rehearsal: warm caches, no effect).
    pub fn rehearse(&self) {
        self.io.io().rehearse();
    }

    /// Deadline misses so far.
    pub fn misses(&self) -> u64 {
        self.rules.misses()
    }

    /// The valve voltage of the safe state (0 V: the spool centred).
    pub fn safe_voltage_v(&self) -> f64 {
        SAFE_VOLTAGE_V
    }

    /// The backend.
    pub fn io(&self) -> &Io {
        self.io.io()
    }

    /// The backend, mutably.
    pub fn io_mut(&mut self) -> &mut Io {
        self.io.io_mut()
    }

    /// The backend's lifecycle.
    pub fn lifecycle(&self) -> &Lifecycle<Io> {
        &self.io
    }

    /// The end of the run: the backend deactivated, its output safe, for good.
    pub fn deactivate(&mut self) {
        self.io.deactivate()
    }
}

/// The plant's cycle is the clock owner's task in the harness's loop (`hil_node::run_clock_owner`,
/// and the in-process loop of `hil-sim`).
impl<Io: PlantIo + Emulation> hil_node::ClockTask for PlantCycle<Io> {
    fn sample(&mut self, k: u64) -> Option<SensorSample> {
        PlantCycle::sample(self, k)
    }
    fn paced_by_device(&self) -> bool {
        self.io().paces_loop()
    }
    fn shutdown(&mut self) {
        self.deactivate()
    }
    fn report(&self) -> Option<String> {
        self.io().report()
    }
    fn first_segment(&mut self) {
        PlantCycle::first_segment(self)
    }
    fn complete(&mut self, arrival: &Arrival) -> TickResult {
        PlantCycle::complete(self, arrival)
    }
    fn rehearse(&self) {
        PlantCycle::rehearse(self)
    }
    fn misses(&self) -> u64 {
        PlantCycle::misses(self)
    }
    fn safe_voltage_v(&self) -> f64 {
        PlantCycle::safe_voltage_v(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_interfaces::{command_status, Command, EndReason};

    fn cmd(k: u64, u: f64, status: u32) -> Arrival {
        Arrival::Command(Command {
            tick: k,
            valve_voltage_v: u,
            status,
            spin_us: 0,
            compute_ns: 0,
            sensor_received_mono_ns: 0,
            published_mono_ns: 0,
        })
    }
    const MISS: Arrival = Arrival::Missed { plant_late: false };
    const LATE: Arrival = Arrival::Missed { plant_late: true };

    #[test]
    fn a_logger_silent_for_stall_ms_is_lost_and_one_that_speaks_is_not() {
        const MS: u64 = 1_000_000;
        let mut w = LoggerWatch::new(2000);
        // silence counts from the first tick when nothing was heard yet
        assert_eq!(w.judge(10 * MS, false), None);
        assert_eq!(w.judge(2009 * MS, false), None);
        assert_eq!(w.judge(2010 * MS, false), Some(2000 * MS));
        // every snapshot restarts the count
        let mut w = LoggerWatch::new(2000);
        for t in (0..10_000).step_by(100) {
            assert_eq!(w.judge(t * MS, true), None, "{t} ms");
            assert_eq!(w.judge(t * MS + 50 * MS, false), None, "{t} ms");
        }
        // a stall of 1.9 s is absorbed, one of 2 s is not
        assert_eq!(w.judge(11_800 * MS, false), None);
        assert_eq!(w.judge(11_800 * MS, true), None);
        assert_eq!(w.judge(13_799 * MS, false), None);
        assert_eq!(w.judge(13_800 * MS, false), Some(2000 * MS));
        // a clock read that goes backwards (another thread's stamp) is no silence
        let mut w = LoggerWatch::new(200);
        w.judge(500 * MS, true);
        assert_eq!(w.judge(400 * MS, false), None);
        // the lost logger is a fault of the tick: 0 V, dead peer, its own detail
        let mut r = MissRules::new(false, 3, 10.0);
        let (v, s) = r.judge(&LoggerWatch::fault());
        assert_eq!((v, s), (Verdict::Fault(FaultDetail::LoggerSilent), plant_status::FAULT));
        assert_eq!(FaultDetail::LoggerSilent.end_reason(), EndReason::DeadPeer);
        // a sample the controller refused: 0 V, invalid input
        let (v, _) = r.judge(&cmd(0, 0.0, command_status::FAULT_INPUT_RANGE));
        assert_eq!(v, Verdict::Fault(FaultDetail::SensorRefused));
        assert_eq!(FaultDetail::SensorRefused.end_reason(), EndReason::InvalidInput);
    }

    #[test]
    fn a_command_in_time_is_applied_and_resets_the_miss_count() {
        let mut r = MissRules::new(false, 3, 10.0);
        assert_eq!(r.judge(&MISS), (Verdict::Hold, plant_status::DEADLINE_MISS));
        assert_eq!(r.judge(&MISS).0, Verdict::Hold);
        assert_eq!(r.judge(&cmd(2, 1.5, 0)), (Verdict::Apply(1.5), 0));
        // two more misses do not reach 3 in a row
        assert_eq!(r.judge(&MISS).0, Verdict::Hold);
        assert_eq!(r.judge(&MISS).0, Verdict::Hold);
        assert_eq!(r.misses(), 4);
    }

    #[test]
    fn consecutive_misses_are_a_dead_peer_in_real_time() {
        let mut r = MissRules::new(false, 3, 10.0);
        r.judge(&MISS);
        r.judge(&MISS);
        let (v, s) = r.judge(&MISS);
        assert_eq!(v, Verdict::Fault(FaultDetail::DeadPeer));
        assert_eq!(s, plant_status::DEADLINE_MISS | plant_status::FAULT);
    }

    #[test]
    fn misses_the_plant_caused_do_not_count_towards_a_dead_peer() {
        let mut r = MissRules::new(false, 2, 10.0);
        for _ in 0..10 {
            assert_eq!(r.judge(&LATE), (Verdict::Hold, plant_status::DEADLINE_MISS | plant_status::PLANT_LATE));
        }
        assert_eq!(r.judge(&MISS).0, Verdict::Hold);
        assert_eq!(r.judge(&MISS).0, Verdict::Fault(FaultDetail::DeadPeer));
        assert_eq!(r.misses(), 12);
    }

    #[test]
    fn in_lockstep_one_miss_is_a_dead_peer_and_lateness_does_not_exist() {
        let mut r = MissRules::new(true, 100, 10.0);
        let (v, s) = r.judge(&LATE);
        assert_eq!(v, Verdict::Fault(FaultDetail::DeadPeer));
        assert_eq!(s & plant_status::PLANT_LATE, 0);
    }

    #[test]
    fn a_faulted_or_non_finite_command_is_a_fault() {
        let mut r = MissRules::new(false, 3, 10.0);
        assert_eq!(
            r.judge(&cmd(0, 0.0, command_status::FAULT_NON_FINITE)).0,
            Verdict::Fault(FaultDetail::CommandNonFinite)
        );
        for u in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(r.judge(&cmd(0, u, 0)), (Verdict::Fault(FaultDetail::CommandNonFinite), plant_status::FAULT));
        }
        // a saturated command at the limit is applied; one beyond it breaks the contract
        assert_eq!(r.judge(&cmd(0, -10.0, command_status::SATURATED)).0, Verdict::Apply(-10.0));
        assert_eq!(r.judge(&cmd(0, 10.5, 0)).0, Verdict::Fault(FaultDetail::CommandOutOfRange));
        assert_eq!(
            r.judge(&Arrival::Invalid(FaultDetail::CommandFromTheFuture)).0,
            Verdict::Fault(FaultDetail::CommandFromTheFuture)
        );
        assert_eq!(FaultDetail::CommandOutOfRange.end_reason(), EndReason::InvalidInput);
    }

    fn cycle(cfg: CycleConfig) -> PlantCycle {
        PlantCycle::new(
            &CylinderParams::default(),
            &PlantParams::default(),
            &UncertaintyParams::default(),
            &SensorParams::default(),
            cfg,
        )
    }
    const CFG: CycleConfig = CycleConfig {
        period_s: 500e-6,
        io_delay_s: 100e-6,
        lockstep: false,
        max_consecutive_misses: 20,
        sensor_nan_at_tick: None,
        safety: SafetyParams::DEFAULT,
    };

    #[test]
    fn the_cycle_is_the_plants_tick_with_the_held_command_on_a_miss() {
        let mut c = cycle(CFG);
        let mut reference =
            crate::Plant::new(&CylinderParams::default(), &PlantParams::default(), &UncertaintyParams::default());
        let mut u_prev = 0.0;
        for k in 0..200u64 {
            let s = c.sample(k).unwrap();
            assert_eq!((s.tick, s.sample_time_ns), (k, k * 500_000));
            assert_eq!(s.position_m, reference.state()[0]);
            c.first_segment();
            let miss = k % 7 == 3;
            let u = (k as f64 * 0.01).sin();
            let r = c.complete(&if miss { MISS } else { cmd(k, u, 0) });
            let u_k = if miss { u_prev } else { u };
            reference.tick(u_prev, u_k, 500e-6, 100e-6);
            u_prev = u_k;
            assert_eq!(r.state.applied_voltage_v, u_k);
            assert_eq!(r.state.status & plant_status::DEADLINE_MISS != 0, miss);
            assert_eq!(r.end, None);
        }
        assert_eq!(c.plant().state(), reference.state(), "bit for bit");
        assert_eq!(c.misses(), (0..200).filter(|k| k % 7 == 3).count() as u64);
    }

    #[test]
    fn a_fault_applies_the_safe_voltage_and_ends_the_run() {
        let mut c = cycle(CycleConfig { max_consecutive_misses: 2, ..CFG });
        c.sample(0);
        c.first_segment();
        assert_eq!(c.complete(&cmd(0, 3.0, 0)).end, None);
        c.sample(1);
        c.first_segment();
        assert_eq!(c.complete(&MISS).state.applied_voltage_v, 3.0, "held");
        c.sample(2);
        c.first_segment();
        let r = c.complete(&MISS);
        assert_eq!(r.end, Some(EndReason::DeadPeer));
        assert_eq!(r.state.applied_voltage_v, 0.0);
        assert_ne!(r.state.status & plant_status::FAULT, 0);
    }

    #[test]
    fn a_lost_logger_drives_the_valve_to_0v_whatever_the_command() {
        let mut c = cycle(CFG);
        c.sample(0);
        c.first_segment();
        assert_eq!(c.complete(&cmd(0, 3.0, 0)).state.applied_voltage_v, 3.0);
        c.sample(1);
        c.first_segment();
        let r = c.complete(&LoggerWatch::fault());
        assert_eq!(r.end, Some(EndReason::DeadPeer));
        assert_eq!(r.state.applied_voltage_v, 0.0);
        assert_eq!(r.state.fault_detail, FaultDetail::LoggerSilent as u32);
        assert_ne!(r.state.status & plant_status::FAULT, 0);
    }

    #[test]
    fn an_injected_nan_reading_reaches_the_sample() {
        let mut c = cycle(CycleConfig { sensor_nan_at_tick: Some(1), ..CFG });
        assert!(c.sample(0).unwrap().position_m.is_finite());
        c.first_segment();
        c.complete(&cmd(0, 0.0, 0));
        assert!(c.sample(1).unwrap().position_m.is_nan());
    }

    #[test]
    fn leaving_the_envelope_ends_the_run_at_0v_with_the_limit_named() {
        // full valve towards the upper stop: the soft limit at 38 mm trips before the stop
        let mut c = cycle(CFG);
        let mut end = None;
        for k in 0..2000 {
            let s = c.sample(k).unwrap();
            c.first_segment();
            let r = c.complete(&cmd(k, 5.0, 0));
            if let Some(e) = r.end {
                assert!(s.position_m > 0.038, "{}", s.position_m);
                assert_eq!(r.state.applied_voltage_v, 0.0);
                assert_eq!(FaultDetail::from_wire(r.state.fault_detail), Some(FaultDetail::Position));
                end = Some(e);
                break;
            }
        }
        assert_eq!(end, Some(EndReason::Envelope));
    }

    /// A backend that reads from `missing_from` on nothing (a device whose frames stopped
    /// coming in time), recording what it was told to apply.
    struct Lossy {
        missing_from: u64,
        applied: Vec<f64>,
    }
    impl PlantIo for Lossy {
        type Params = u64;
        fn configure(missing_from: &u64, _: &hil_scenario::Scenario) -> Result<Self, IoError> {
            Ok(Self { missing_from: *missing_from, applied: Vec::new() })
        }
        fn read(&mut self, k: u64) -> Read {
            if k >= self.missing_from {
                return Read::Missing;
            }
            let reading = crate::Reading { position_m: 0.0, p1_pa: 5e6, p2_pa: 5e6, velocity_m_per_s: Some(0.0) };
            Read::Sampled(crate::Sampled { reading, end_stop: hil_model::EndStop::Free, truth: None })
        }
        fn write(&mut self, _k: u64, u_v: f64) -> Result<(), IoError> {
            self.applied.push(u_v);
            Ok(())
        }
        fn deactivate(&mut self) {}
    }
    impl Emulation for Lossy {}

    #[test]
    fn ticks_without_a_reading_hold_the_valve_until_the_miss_limit_then_0v() {
        let io = Lossy { missing_from: 2, applied: Vec::new() };
        let cfg = CycleConfig { max_consecutive_misses: 3, ..CFG };
        let mut c = PlantCycle::with_io(io, 10.0, &CylinderParams::default(), cfg);
        c.activate().unwrap();
        let mut ends = Vec::new();
        for k in 0..5 {
            let s = c.sample(k);
            assert_eq!(s.is_some(), k < 2, "{k}");
            c.first_segment();
            let arrival = if s.is_some() { cmd(k, 2.0, 0) } else { LATE };
            let r = c.complete(&arrival);
            assert_eq!(r.state.status & plant_status::NO_READING != 0, k >= 2);
            ends.push(r.end);
            if r.end.is_some() {
                assert_eq!(FaultDetail::from_wire(r.state.fault_detail), Some(FaultDetail::NoReading));
                break;
            }
        }
        assert_eq!(ends, [None, None, None, None, Some(EndReason::DeadPeer)], "the third in a row ends it");
        assert_eq!(c.io().applied, [2.0, 2.0, 2.0, 2.0, 0.0], "held, then 0 V");
    }

    #[test]
    fn the_end_stop_is_reported_in_both_encodings() {
        let plant = PlantParams { initial_position_m: 0.039, ..PlantParams::default() };
        let safety = SafetyParams { enabled: false, ..CFG.safety };
        let mut c = PlantCycle::new(
            &CylinderParams::default(),
            &plant,
            &UncertaintyParams::default(),
            &SensorParams::default(),
            CycleConfig { safety, ..CFG },
        );
        let mut seen = false;
        for k in 0..400 {
            let s = c.sample(k).unwrap();
            c.first_segment();
            let r = c.complete(&cmd(k, 5.0, 0));
            let high = s.status & sensor_status::END_STOP_HIGH != 0;
            assert_eq!(high, r.state.status & plant_status::END_STOP_HIGH != 0);
            seen |= high;
        }
        assert!(seen, "the piston reached the upper stop");
    }
}
