//! The controller's side of a tick as pure bookkeeping: setpoints arrive ahead into a ring,
//! sensor sample k wakes the controller, and command k is computed once both are there.
//! If sample k+1 arrives before k could be answered, k is skipped (the plant has already
//! counted it as missed). No I/O, no clock, no allocation: the process shell and the
//! in-process loop (`hil-sim`) drive the same code.
use hil_interfaces::{
    command_status, sensor_status, Command, SensorSample, ServiceId, Setpoint, Telemetry, SETPOINT_BUFFER,
};
use hil_model::CylinderParams;

use crate::{Controller, ControllerParams, Measurement, Reference, VelocityEstimator};

const RING: usize = SETPOINT_BUFFER;

/// The velocity the law uses: the sensor's when it flags one valid and the scenario asks
/// for it (`controller.velocity.use_sensor`), else the controller's own estimate. The one
/// place this rule lives (the gain check's linearisation uses it too).
#[inline]
pub fn use_measured_velocity(use_sensor: bool, sensor_status_bits: u32) -> bool {
    use_sensor && sensor_status_bits & sensor_status::VELOCITY_VALID != 0
}

/// The range a sensor sample's finite readings must lie in for the law to use them: a
/// foreign or broken plant may send anything. Outside it the controller answers 0 V flagged
/// `FAULT_INPUT_RANGE` (non-finite readings are `FAULT_NON_FINITE`, judged by the law).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputLimits {
    /// Allowed position (m), inclusive: the stroke with a margin for sensor noise.
    pub position_m: (f64, f64),
    /// Allowed chamber pressures (Pa), inclusive.
    pub pressure_pa: (f64, f64),
}

/// Which reading of a sample was out of range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputFault {
    /// `position_m`.
    Position,
    /// `p1_pa`.
    P1,
    /// `p2_pa`.
    P2,
}

impl InputFault {
    /// The field's name on the wire.
    pub const fn field(self) -> &'static str {
        match self {
            InputFault::Position => "position_m",
            InputFault::P1 => "p1_pa",
            InputFault::P2 => "p2_pa",
        }
    }
}

impl InputLimits {
    /// The first finite reading of `s` outside its range, if any.
    pub fn check(&self, s: &SensorSample) -> Option<InputFault> {
        let out = |x: f64, (lo, hi): (f64, f64)| x.is_finite() && !(lo..=hi).contains(&x);
        if out(s.position_m, self.position_m) {
            Some(InputFault::Position)
        } else if out(s.p1_pa, self.pressure_pa) {
            Some(InputFault::P1)
        } else if out(s.p2_pa, self.pressure_pa) {
            Some(InputFault::P2)
        } else {
            None
        }
    }
}

/// What [`ControllerCycle::on_sensor`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SensorNews {
    /// Ticks given up because a later sample superseded them, or were never seen.
    pub skipped: u64,
}

/// Setpoint ring, pending sample, skip accounting and the velocity source around a
/// [`Controller`].
#[derive(Debug, Clone)]
pub struct ControllerCycle {
    controller: Controller,
    velocity: VelocityEstimator,
    use_sensor_velocity: bool,
    ring: [Option<Setpoint>; RING],
    pending: Option<(SensorSample, u64)>,
    seen_upto: u64,
    skipped: u64,
    answered: u64,
    estimated: u64,
    limits: Option<InputLimits>,
    rejected: Option<InputFault>,
    model: CylinderParams,
    period_s: f64,
    params: ControllerParams,
    retune: Option<(u64, ControllerParams)>,
    retuned: Option<u64>,
    stepped: bool,
}

/// Why [`ControllerCycle::retune`] refused a change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RetuneRefused {
    /// Another change is waiting for its tick.
    Pending,
    /// The tick was answered already.
    Past {
        /// The first tick not yet answered.
        next: u64,
    },
    /// The change selects another law (only the running law's gains are tunable).
    OtherLaw,
}

impl ControllerCycle {
    /// A controller at tick 0.
    pub fn new(params: &ControllerParams, model: &CylinderParams, period_s: f64) -> Self {
        Self {
            controller: Controller::new(params, model, period_s),
            velocity: VelocityEstimator::new(period_s, params.velocity.filter_cutoff_hz),
            use_sensor_velocity: params.velocity.use_sensor,
            ring: [None; RING],
            pending: None,
            seen_upto: 0,
            skipped: 0,
            answered: 0,
            estimated: 0,
            limits: None,
            rejected: None,
            model: *model,
            period_s,
            params: *params,
            retune: None,
            retuned: None,
            stepped: false,
        }
    }

    /// The parameters the law runs with now.
    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// The first tick not yet answered.
    pub fn next_tick(&self) -> u64 {
        self.pending.map_or(self.seen_upto, |(s, _)| s.tick)
    }

    /// Schedules `params` (the same law, new gains) from tick `at` on (`None`: the next tick
    /// answered): applied as one at that tick boundary by [`Self::answer`], the law's state
    /// carried over. Allocation-free, so a change never costs the tick anything.
    pub fn retune(&mut self, at: Option<u64>, params: ControllerParams) -> Result<(), RetuneRefused> {
        if params.kind != self.params.kind {
            return Err(RetuneRefused::OtherLaw);
        }
        if self.retune.is_some() {
            return Err(RetuneRefused::Pending);
        }
        let next = self.next_tick();
        let at = at.unwrap_or(next);
        if at < next {
            return Err(RetuneRefused::Past { next });
        }
        self.retune = Some((at, params));
        Ok(())
    }

    /// The tick a scheduled change took effect at, once (then forgotten).
    pub fn take_retuned(&mut self) -> Option<u64> {
        self.retuned.take()
    }

    /// Drops a change still waiting for its tick (the run ended first); its tick.
    pub fn cancel_retune(&mut self) -> Option<u64> {
        self.retune.take().map(|(at, _)| at)
    }

    /// Applies a scheduled change due at `tick`: the new law takes over the old one's state.
    #[inline]
    fn apply_due(&mut self, tick: u64) {
        if let Some((at, params)) = self.retune {
            if at <= tick {
                let state = self.controller.state();
                let started = self.stepped;
                self.controller = Controller::new(&params, &self.model, self.period_s);
                if started {
                    self.controller.set_state(state);
                }
                self.params = params;
                self.retune = None;
                self.retuned = Some(tick);
            }
        }
    }

    /// Refuses samples outside `limits` (0 V, `FAULT_INPUT_RANGE`) instead of using them.
    pub fn with_input_limits(mut self, limits: InputLimits) -> Self {
        self.limits = Some(limits);
        self
    }

    /// The reading the last answered sample was refused for, if it was.
    pub fn rejected(&self) -> Option<InputFault> {
        self.rejected
    }

    /// Stores a setpoint (published ahead by the trajectory).
    #[inline]
    pub fn on_setpoint(&mut self, sp: Setpoint) {
        self.ring[(sp.tick as usize) % RING] = Some(sp);
    }

    /// Takes sensor sample `s`, received at `woke_ns` (host time, for the command's stamp).
    pub fn on_sensor(&mut self, s: SensorSample, woke_ns: u64) -> SensorNews {
        let before = self.skipped;
        // ticks overwritten in the buffer before we woke were never seen: skipped too
        if s.tick > self.seen_upto {
            self.skipped += s.tick - self.seen_upto;
        }
        self.seen_upto = self.seen_upto.max(s.tick + 1);
        if let Some((old, _)) = self.pending {
            if s.tick > old.tick {
                // the plant has moved on: answering k now would only be dropped as late
                self.skipped += 1;
            }
        }
        self.pending = Some((s, woke_ns));
        SensorNews { skipped: self.skipped - before }
    }

    /// Command k, once sample k and setpoint k are both there; `None` while waiting for the
    /// setpoint. The host-time fields are left for the caller, except
    /// `sensor_received_mono_ns` (the `woke_ns` of the sample).
    pub fn answer(&mut self) -> Option<Command> {
        let (s, woke_ns) = self.pending?;
        let sp = self.ring[(s.tick as usize) % RING].filter(|sp| sp.tick == s.tick)?;
        self.apply_due(s.tick);
        self.rejected = self.limits.and_then(|l| l.check(&s));
        if self.rejected.is_some() {
            // not fed to the law or the estimator: a refused sample leaves no trace in them
            self.pending = None;
            self.answered += 1;
            return Some(Command {
                tick: s.tick,
                valve_voltage_v: 0.0,
                status: command_status::FAULT_INPUT_RANGE,
                spin_us: 0,
                compute_ns: 0,
                sensor_received_mono_ns: woke_ns,
                published_mono_ns: 0,
            });
        }
        let v_est = self.velocity.update(s.position_m);
        let v = if use_measured_velocity(self.use_sensor_velocity, s.status) {
            s.velocity_m_per_s
        } else {
            self.estimated += 1;
            v_est
        };
        let m = Measurement { position_m: s.position_m, velocity_m_per_s: v, p1_pa: s.p1_pa, p2_pa: s.p2_pa };
        let r = Reference {
            position_m: sp.position_m,
            velocity_m_per_s: sp.velocity_m_per_s,
            acceleration_m_per_s2: sp.acceleration_m_per_s2,
            jerk_m_per_s3: sp.jerk_m_per_s3,
        };
        let out = self.controller.update(&m, &r);
        self.stepped = true;
        let mut status = 0;
        if out.saturated {
            status |= command_status::SATURATED;
        }
        if out.non_finite {
            status |= command_status::FAULT_NON_FINITE;
        }
        self.pending = None;
        self.answered += 1;
        Some(Command {
            tick: s.tick,
            valve_voltage_v: out.valve_voltage_v,
            status,
            spin_us: 0,
            compute_ns: 0,
            sensor_received_mono_ns: woke_ns,
            published_mono_ns: 0,
        })
    }

    /// Ends the run: a sample still pending was never answered and counts as skipped.
    pub fn finish(&mut self) -> Option<(SensorSample, u64)> {
        let p = self.pending.take();
        self.skipped += p.is_some() as u64;
        p
    }

    /// The law once on a throw-away copy (the pre-roll's rehearsal: warm caches, no effect).
    pub fn rehearse(&self) {
        let mut c = self.controller.clone();
        std::hint::black_box(c.update(
            &Measurement { position_m: 0.0, velocity_m_per_s: 0.0, p1_pa: 5e6, p2_pa: 5e6 },
            &Reference::default(),
        ));
    }

    /// Ticks skipped so far.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
    /// Commands computed so far.
    pub fn answered(&self) -> u64 {
        self.answered
    }
    /// Commands computed with the controller's own velocity estimate although the scenario
    /// asked for the sensor's (`use_sensor`, but the samples carry no `VELOCITY_VALID`).
    pub fn velocity_fallbacks(&self) -> u64 {
        if self.use_sensor_velocity {
            self.estimated
        } else {
            0
        }
    }
    /// The sample waiting to be answered and when it was received, if any.
    pub fn pending(&self) -> Option<(SensorSample, u64)> {
        self.pending
    }
}

/// The controller's telemetry of sample `s`, received at `woke_ns` and done at `done_ns`;
/// `misses_total` is the skip count so far.
pub fn controller_telemetry(
    s: &SensorSample,
    woke_ns: u64,
    done_ns: u64,
    status: u32,
    compute_ns: u64,
    skipped: u64,
) -> Telemetry {
    Telemetry {
        tick: s.tick,
        service: ServiceId::Controller as u32,
        status,
        deadline_mono_ns: 0,
        wake_mono_ns: woke_ns,
        peer_mono_ns: s.published_mono_ns,
        done_mono_ns: done_ns,
        compute_ns,
        misses_total: skipped,
    }
}

/// The bounded spin window `(open, close)` of `timing.controller_wait = "spin"` for sample
/// `next_tick` in real time: it opens `spin_ns` before the sample is due at t0 + k·T.
/// (Lockstep has its own strategy, `timing.lockstep_wait`.)
pub fn spin_window(t0_ns: u64, next_tick: u64, period_ns: u64, spin_ns: u64) -> (u64, u64) {
    let open = (t0_ns + next_tick * period_ns).saturating_sub(spin_ns);
    (open, open + 2 * spin_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor(k: u64, status: u32) -> SensorSample {
        SensorSample {
            tick: k,
            sample_time_ns: k * 500_000,
            position_m: 1e-4 * k as f64,
            p1_pa: 5e6,
            p2_pa: 5e6,
            velocity_m_per_s: 0.01,
            status,
            spin_us: 0,
            published_mono_ns: 0,
        }
    }
    fn setpoint(k: u64) -> Setpoint {
        Setpoint {
            tick: k,
            sample_time_ns: k * 500_000,
            position_m: 0.0,
            velocity_m_per_s: 0.0,
            acceleration_m_per_s2: 0.0,
            jerk_m_per_s3: 0.0,
            status: 0,
            reserved: 0,
            published_mono_ns: 0,
        }
    }
    fn cycle() -> ControllerCycle {
        ControllerCycle::new(&ControllerParams::default(), &CylinderParams::default(), 500e-6)
    }

    #[test]
    fn a_sample_outside_the_input_limits_is_refused_with_0v_and_the_field_named() {
        let limits = InputLimits { position_m: (-0.041, 0.041), pressure_pa: (-1e6, 11e6) };
        let mut c = cycle().with_input_limits(limits);
        let mut reference = cycle();
        for (k, (x, p1, p2, bad)) in [
            (0.0, 5e6, 5e6, None),
            (1.0, 5e6, 5e6, Some(InputFault::Position)),
            (-0.042, 5e6, 5e6, Some(InputFault::Position)),
            (0.041, 5e6, 5e6, None),
            (0.0, -2e6, 5e6, Some(InputFault::P1)),
            (0.0, 5e6, 12e6, Some(InputFault::P2)),
            (f64::NAN, 5e6, 5e6, None),
        ]
        .into_iter()
        .enumerate()
        {
            let k = k as u64;
            let s = SensorSample { position_m: x, p1_pa: p1, p2_pa: p2, ..sensor(k, 0) };
            c.on_setpoint(setpoint(k));
            c.on_sensor(s, 0);
            let cmd = c.answer().unwrap();
            assert_eq!(c.rejected(), bad, "tick {k}");
            if bad.is_some() {
                assert_eq!((cmd.valve_voltage_v, cmd.status), (0.0, command_status::FAULT_INPUT_RANGE), "tick {k}");
            } else {
                // an accepted sample is answered as without limits (a refused one left no trace)
                reference.on_setpoint(setpoint(k));
                reference.on_sensor(s, 0);
                let r = reference.answer().unwrap();
                assert_eq!(cmd.status & command_status::FAULT_INPUT_RANGE, 0, "tick {k}");
                assert_eq!(cmd.valve_voltage_v.to_bits(), r.valve_voltage_v.to_bits(), "tick {k}");
            }
        }
        assert_eq!(InputFault::P2.field(), "p2_pa");
    }

    /// Answers ticks `from..to` with a moving sensor (so the law's state matters).
    fn drive(c: &mut ControllerCycle, from: u64, to: u64) -> Vec<u64> {
        (from..to)
            .map(|k| {
                c.on_setpoint(setpoint(k));
                c.on_sensor(sensor(k, 0), 0);
                c.answer().unwrap().valve_voltage_v.to_bits()
            })
            .collect()
    }

    #[test]
    fn a_retune_lands_whole_at_its_tick_and_keeps_the_laws_state() {
        let base = ControllerParams::default();
        let mut tuned = base;
        tuned.circ.k1 *= 1.5;
        tuned.circ.k2 *= 0.8;
        let mut c = cycle();
        let mut plain = cycle();
        assert_eq!(drive(&mut c, 0, 10), drive(&mut plain, 0, 10));
        assert_eq!(c.next_tick(), 10);
        assert_eq!(c.retune(Some(5), tuned), Err(RetuneRefused::Past { next: 10 }));
        let other = ControllerParams { kind: crate::ControllerKind::REGISTERED[1], ..base };
        assert_eq!(c.retune(None, other), Err(RetuneRefused::OtherLaw));
        c.retune(Some(15), tuned).unwrap();
        assert_eq!(c.retune(Some(16), tuned), Err(RetuneRefused::Pending));
        assert_eq!(drive(&mut c, 10, 15), drive(&mut plain, 10, 15), "unchanged before its tick");
        assert_eq!(c.take_retuned(), None);
        // from tick 15 on: the new gains, continuing from the state the old law left
        let mut expected = plain.clone();
        expected.controller = Controller::new(&tuned, &CylinderParams::default(), 500e-6);
        expected.controller.set_state(plain.controller.state());
        let after = drive(&mut c, 15, 20);
        assert_eq!(after, drive(&mut expected, 15, 20));
        assert_ne!(after, drive(&mut plain, 15, 20), "the gains changed the command");
        assert_eq!((c.take_retuned(), c.take_retuned()), (Some(15), None));
        assert_eq!(*c.params(), tuned);
        assert_eq!(c.cancel_retune(), None);
    }

    #[test]
    fn a_sample_is_answered_once_its_setpoint_is_there() {
        let mut c = cycle();
        c.on_sensor(sensor(0, sensor_status::VELOCITY_VALID), 77);
        assert_eq!(c.answer(), None, "no setpoint yet");
        assert_eq!(c.pending().map(|p| p.0.tick), Some(0));
        c.on_setpoint(setpoint(0));
        let cmd = c.answer().unwrap();
        assert_eq!((cmd.tick, cmd.sensor_received_mono_ns), (0, 77));
        assert_eq!(c.answer(), None, "answered once");
        assert_eq!((c.answered(), c.skipped()), (1, 0));
    }

    #[test]
    fn a_superseded_sample_is_skipped_not_answered_late() {
        let mut c = cycle();
        c.on_sensor(sensor(0, 0), 0);
        assert_eq!(c.on_sensor(sensor(1, 0), 0).skipped, 1);
        c.on_setpoint(setpoint(0));
        assert_eq!(c.answer(), None, "setpoint 0 does not answer sample 1");
        c.on_setpoint(setpoint(1));
        assert_eq!(c.answer().unwrap().tick, 1);
        // samples never seen (overwritten in the buffer) are skipped too
        assert_eq!(c.on_sensor(sensor(5, 0), 0).skipped, 3);
        assert_eq!(c.skipped(), 4);
        assert!(c.finish().is_some());
        assert_eq!(c.skipped(), 5, "pending at the end");
    }

    #[test]
    fn a_stale_setpoint_in_the_ring_is_not_used() {
        let mut c = cycle();
        c.on_setpoint(setpoint(0));
        c.on_sensor(sensor(RING as u64, 0), 0);
        assert_eq!(c.answer(), None, "slot holds tick 0, not tick RING");
    }

    #[test]
    fn the_velocity_source_follows_the_sensor_flag() {
        assert!(use_measured_velocity(true, sensor_status::VELOCITY_VALID));
        assert!(!use_measured_velocity(true, 0));
        assert!(!use_measured_velocity(false, sensor_status::VELOCITY_VALID));
        let mut c = cycle();
        for k in 0..3 {
            c.on_setpoint(setpoint(k));
            c.on_sensor(sensor(k, if k == 1 { sensor_status::VELOCITY_VALID } else { 0 }), 0);
            c.answer().unwrap();
        }
        assert_eq!(c.velocity_fallbacks(), 2);
    }

    #[test]
    fn the_spin_window_opens_before_the_sample_is_due() {
        assert_eq!(spin_window(1_000_000, 3, 500_000, 50_000), (2_450_000, 2_550_000));
        assert_eq!(spin_window(0, 0, 500_000, 50_000), (0, 100_000), "never before t0");
    }

    #[test]
    fn a_non_finite_reading_is_answered_with_0v_and_flagged() {
        let mut c = cycle();
        c.on_setpoint(setpoint(0));
        let mut s = sensor(0, 0);
        s.position_m = f64::NAN;
        c.on_sensor(s, 0);
        let cmd = c.answer().unwrap();
        assert_eq!(cmd.valve_voltage_v, 0.0);
        assert_ne!(cmd.status & command_status::FAULT_NON_FINITE, 0);
    }
}
