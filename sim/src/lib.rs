//! The whole loop in one thread: the clock owner's loop of the processes
//! ([`hil_node::OwnerLoop`], the same code `run_clock_owner` runs) over in-process ports —
//! the trajectory and controller cores answer each sample at once — and a
//! [`FakeClock`], with the scenario's own mode, timing and miss rules. It drives the very
//! cycle cores the processes drive ([`PlantCycle`], [`ControllerCycle`], [`Generator`]), so a
//! lockstep run through the processes and a `Sim` of the same scenario compute the same
//! ticks. It is the stack's compute limit and a quick way to try gains.

pub mod linear;

use hil_controller::{ControllerCycle, ControllerParams, InputLimits};
use hil_interfaces::{Command, EndReason, PlantState, SensorSample, Setpoint, Telemetry};
use hil_model::CylinderParams;
use hil_node::{Awaited, CommandWait, Followers, OwnerLoop, OwnerPorts, RunSettings, Step};
use hil_plant::{CycleConfig, PlantCycle, PlantParams, SafetyParams, SensorParams, UncertaintyParams};
use hil_runtime::{Clock, FakeClock};
use hil_scenario::{FaultParams, Scenario};
use hil_trajectory::{Generator, SetpointPlan, TrajectoryParams};

/// Everything one in-process run needs.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Nominal model (the controller's), also the plant's base.
    pub model: CylinderParams,
    /// Plant parameters.
    pub plant: PlantParams,
    /// Plant deviations from the model.
    pub uncertainty: UncertaintyParams,
    /// Sensor model.
    pub sensor: SensorParams,
    /// Controller.
    pub controller: ControllerParams,
    /// Desired motion.
    pub trajectory: TrajectoryParams,
    /// The mode, timing contract (T, τ_io, the miss limits) of the run.
    pub settings: RunSettings,
    /// The plant's safety envelope (as in the processes).
    pub safety: SafetyParams,
    /// Deliberate faults (as in the processes).
    pub faults: FaultParams,
}

impl SimConfig {
    /// The sample period T in seconds.
    pub fn period_s(&self) -> f64 {
        self.settings.timing.period_s()
    }

    /// τ_io in seconds.
    pub fn io_delay_s(&self) -> f64 {
        self.settings.timing.io_delay_s()
    }
}

impl From<&Scenario> for SimConfig {
    fn from(s: &Scenario) -> Self {
        Self {
            model: s.model,
            plant: s.plant,
            uncertainty: s.uncertainty,
            sensor: s.sensor,
            controller: s.controller,
            trajectory: s.trajectory.clone(),
            settings: s.settings(),
            safety: s.safety,
            faults: s.faults,
        }
    }
}

impl From<&Scenario> for linear::LoopSpec {
    fn from(s: &Scenario) -> Self {
        Self {
            model: s.model,
            plant: s.plant,
            uncertainty: s.uncertainty,
            sensor: s.sensor,
            controller: s.controller,
            period_s: s.timing.period_s(),
            io_delay_s: s.timing.io_delay_s(),
        }
    }
}

/// One tick's record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimTick {
    /// Desired position.
    pub x_d_m: f64,
    /// Measured position.
    pub x_meas_m: f64,
    /// True position.
    pub x_m: f64,
    /// Command k.
    pub u_v: f64,
    /// Set when this tick faulted (the valve is at 0 V from here on).
    pub end: Option<EndReason>,
}

/// The samples of one tick, as the processes would publish them (stamped on the loop's
/// fake clock).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimSamples {
    /// Sample k of the sensors.
    pub sensor: SensorSample,
    /// Setpoint k.
    pub setpoint: Setpoint,
    /// Command k.
    pub command: Command,
    /// The plant's true state at t_k (the instant of sensor sample k).
    pub state: PlantState,
}

/// The in-process peers of the clock owner: the trajectory's and the controller's cores
/// answer sample k at once (setpoint k, then command k), and every sample of the tick is
/// kept for the caller.
struct Peers {
    controller: ControllerCycle,
    generator: Generator,
    plan: SetpointPlan,
    period_ns: u64,
    x_d_m: f64,
    samples: SimSamples,
}

impl OwnerPorts for Peers {
    #[inline]
    fn send_sensor(&mut self, sample: SensorSample) -> Result<(), hil_node::Error> {
        self.samples.sensor = sample;
        Ok(())
    }

    #[inline]
    fn await_command<C: Clock>(&mut self, k: u64, _: CommandWait, clock: &mut C) -> Result<Awaited, hil_node::Error> {
        let x = self.generator.sample(k);
        self.x_d_m = x.position_m;
        let setpoint = self.plan.setpoint(k, &x, self.period_ns);
        self.samples.setpoint = setpoint;
        self.controller.on_setpoint(setpoint);
        self.controller.on_sensor(self.samples.sensor, 0);
        Ok(match self.controller.answer() {
            Some(command) => {
                self.samples.command = command;
                Awaited::Command { command, received_ns: clock.now_ns() }
            }
            None => Awaited::Missed,
        })
    }

    #[inline]
    fn wake_followers(&mut self, _: Followers) {}

    #[inline]
    fn send_tick<C: Clock>(&mut self, state: &PlantState, _: Telemetry, _: &mut C) -> Result<(), hil_node::Error> {
        self.samples.state = *state;
        Ok(())
    }

    #[inline]
    fn announce(&mut self, _: &hil_interfaces::RunStatus) -> Result<(), hil_node::Error> {
        Ok(())
    }
}

/// The loop state.
pub struct Sim {
    plant: PlantCycle,
    peers: Peers,
    owner: OwnerLoop,
    clock: FakeClock,
    tick: u64,
    bounds: hil_trajectory::MotionBounds,
}

impl Sim {
    /// A loop at tick 0.
    pub fn new(cfg: SimConfig) -> Self {
        let period_s = cfg.period_s();
        let bounds = hil_trajectory::MotionBounds {
            stroke_min_m: cfg.plant.stroke_min_m,
            stroke_max_m: cfg.plant.stroke_max_m,
            valve_velocity_limit_m_per_s: cfg.model.max_velocity_m_per_s(cfg.plant.valve_limit_v),
        };
        let cycle = CycleConfig::of(&cfg.settings, &cfg.faults, cfg.safety);
        Self {
            plant: PlantCycle::new(&cfg.model, &cfg.plant, &cfg.uncertainty, &cfg.sensor, cycle),
            peers: Peers {
                controller: ControllerCycle::new(&cfg.controller, &cfg.model, period_s),
                generator: Generator::new(&cfg.trajectory, period_s, &bounds),
                plan: SetpointPlan::new(0, u64::MAX),
                period_ns: cfg.settings.timing.period_ns(),
                x_d_m: 0.0,
                samples: SimSamples::default(),
            },
            owner: OwnerLoop::new(&cfg.settings, false, 0),
            clock: FakeClock::at(0),
            tick: 0,
            bounds,
        }
    }

    /// The controller refuses samples outside `limits` as the controller process does
    /// (`hil replay --closed-loop` re-simulates a record with the process's limits).
    pub fn with_input_limits(mut self, limits: InputLimits) -> Self {
        self.peers.controller = self.peers.controller.with_input_limits(limits);
        self
    }

    /// Schedules a controller parameter change from tick `at` on, as `hil tune` does in a
    /// process run ([`ControllerCycle::retune`]); allocation-free.
    pub fn retune(&mut self, at: Option<u64>, params: ControllerParams) -> Result<(), hil_controller::RetuneRefused> {
        self.peers.controller.retune(at, params)
    }

    /// Changes the running trajectory (an arctan-sine or sine) to `p` from tick `from` on, as
    /// `hil tune trajectory.*` does in a process run ([`Generator::retune`]): call it before
    /// stepping tick `from`. The tick from which the new profile holds exactly.
    pub fn retune_trajectory(&mut self, p: &TrajectoryParams, from: u64) -> Result<u64, hil_trajectory::RetuneRefused> {
        self.peers.generator.retune(p, from)
    }

    /// Retargets the running Ruckig trajectory from tick `from` on, as `hil tune
    /// trajectory.target_m` (or `hil target`) does in a process run
    /// ([`Generator::retarget`]); `Err` (the limits cannot hold from the motion then) leaves
    /// the motion unchanged. Call it before stepping tick `from`.
    pub fn retarget_trajectory(
        &mut self,
        r: &hil_trajectory::Retarget,
        from: u64,
    ) -> Result<(), hil_trajectory::Refused> {
        debug_assert_eq!(from, self.tick, "a retarget holds from the next tick stepped");
        self.peers.generator.retarget(r, &self.bounds)
    }

    /// The tick the last scheduled change took effect at, once.
    pub fn take_retuned(&mut self) -> Option<u64> {
        self.peers.controller.take_retuned()
    }

    /// Runs tick k: sample, control, apply over the period — the processes' order, in the
    /// processes' loop ([`OwnerLoop::tick`]).
    pub fn step(&mut self) -> SimTick {
        self.step_samples().0
    }

    /// [`Sim::step`], with the samples the processes would have exchanged.
    pub fn step_samples(&mut self) -> (SimTick, SimSamples) {
        let k = self.tick;
        let step = self.owner.tick(k, &mut self.peers, &mut self.clock, &mut self.plant);
        self.tick += 1;
        let end = match step.expect("the in-process ports cannot fail") {
            Step::Next => None,
            Step::End(reason) => Some(reason),
        };
        let x = &self.peers.samples;
        let tick = SimTick {
            x_d_m: self.peers.x_d_m,
            x_meas_m: x.sensor.position_m,
            x_m: x.state.position_m,
            u_v: x.command.valve_voltage_v,
            end,
        };
        (tick, *x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nominal(io_delay_s: f64) -> SimConfig {
        SimConfig {
            model: CylinderParams::default(),
            plant: PlantParams::default(),
            uncertainty: UncertaintyParams::default(),
            sensor: SensorParams::default(),
            controller: ControllerParams::default(),
            trajectory: TrajectoryParams::default(),
            settings: RunSettings {
                mode: hil_scenario::Mode::Lockstep,
                timing: hil_node::TimingParams {
                    period_us: 500,
                    io_delay_us: (io_delay_s * 1e6) as u32,
                    ..Default::default()
                },
                ..Default::default()
            },
            safety: hil_plant::SafetyParams::default(),
            faults: FaultParams::default(),
        }
    }

    fn max_error_last_two_periods(cfg: SimConfig, seconds: f64) -> f64 {
        let (n, window) = ((seconds / cfg.period_s()) as usize, (4.0 / cfg.period_s()) as usize);
        let mut sim = Sim::new(cfg);
        let mut me = 0.0f64;
        for k in 0..n {
            let t = sim.step();
            if k >= n - window {
                me = me.max((t.x_meas_m - t.x_d_m).abs());
            }
        }
        me
    }

    #[test]
    fn input_limits_refuse_a_sample_as_the_controller_process_does() {
        let limits = hil_controller::InputLimits { position_m: (0.01, 0.02), pressure_pa: (-1e9, 1e9) };
        let (_, free) = Sim::new(nominal(100e-6)).step_samples();
        let (_, refused) = Sim::new(nominal(100e-6)).with_input_limits(limits).step_samples();
        assert_eq!(free.command.status & hil_interfaces::command_status::FAULT_INPUT_RANGE, 0);
        assert_eq!(refused.command.status, hil_interfaces::command_status::FAULT_INPUT_RANGE);
        assert_eq!(refused.command.valve_voltage_v, 0.0);
    }

    #[test]
    fn circ_tracks_the_nominal_plant() {
        let me = max_error_last_two_periods(nominal(100e-6), 10.0);
        println!("CIRC nominal ideal τ=100 µs: ME = {:.6} mm", me * 1e3);
        assert!(me < 1e-5, "ME {me}");
    }
}
