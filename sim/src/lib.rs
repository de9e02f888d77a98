//! The plant, controller and trajectory cores stepped in one thread under the same timing
//! contract as the multi-process stack (sensor at t_k, command k applied at t_k + τ_io),
//! without IPC. It drives the very cycle cores the processes drive ([`PlantCycle`],
//! [`ControllerCycle`]), so a lockstep run through the processes and a `Sim` of the same
//! scenario compute the same ticks. It is the stack's compute limit and a quick way to try
//! gains.

pub mod linear;

use hil_controller::{ControllerCycle, ControllerParams};
use hil_interfaces::{Command, EndReason, PlantState, SensorSample, Setpoint};
use hil_model::CylinderParams;
use hil_plant::{Arrival, CycleConfig, PlantCycle, PlantParams, SafetyParams, SensorParams, UncertaintyParams};
use hil_scenario::Scenario;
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
    /// Sample period T.
    pub period_s: f64,
    /// τ_io.
    pub io_delay_s: f64,
    /// The plant's safety envelope (as in the processes).
    pub safety: SafetyParams,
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
            period_s: s.timing.period_s(),
            io_delay_s: s.timing.io_delay_s(),
            safety: s.safety,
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

/// The samples of one tick, as the processes would publish them (unstamped).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSamples {
    /// Sample k of the sensors.
    pub sensor: SensorSample,
    /// Setpoint k.
    pub setpoint: Setpoint,
    /// Command k.
    pub command: Command,
    /// The plant's true state at t_k+1.
    pub state: PlantState,
}

/// The loop state.
pub struct Sim {
    plant: PlantCycle,
    controller: ControllerCycle,
    generator: Generator,
    plan: SetpointPlan,
    period_ns: u64,
    tick: u64,
}

impl Sim {
    /// A loop at tick 0.
    pub fn new(cfg: SimConfig) -> Self {
        let bounds = hil_trajectory::MotionBounds {
            stroke_min_m: cfg.plant.stroke_min_m,
            stroke_max_m: cfg.plant.stroke_max_m,
            valve_velocity_limit_m_per_s: cfg.model.max_velocity_m_per_s(cfg.plant.valve_limit_v),
        };
        let cycle = CycleConfig {
            period_s: cfg.period_s,
            io_delay_s: cfg.io_delay_s,
            lockstep: true,
            max_consecutive_misses: 1,
            sensor_nan_at_tick: None,
            safety: cfg.safety,
        };
        Self {
            plant: PlantCycle::new(&cfg.model, &cfg.plant, &cfg.uncertainty, &cfg.sensor, cycle),
            controller: ControllerCycle::new(&cfg.controller, &cfg.model, cfg.period_s),
            generator: Generator::new(&cfg.trajectory, cfg.period_s, &bounds),
            plan: SetpointPlan::new(0, u64::MAX),
            period_ns: (cfg.period_s * 1e9).round() as u64,
            tick: 0,
        }
    }

    /// Runs tick k: sample, control, apply over the period — the processes' order.
    pub fn step(&mut self) -> SimTick {
        self.step_samples().0
    }

    /// [`Sim::step`], with the samples the processes would have exchanged.
    pub fn step_samples(&mut self) -> (SimTick, SimSamples) {
        let k = self.tick;
        let sensor = self.plant.sample(k).expect("the emulated plant always has a reading");
        let x = self.generator.sample(k);
        let setpoint = self.plan.setpoint(k, &x, self.period_ns);
        self.controller.on_setpoint(setpoint);
        self.controller.on_sensor(sensor, 0);
        let command = self.controller.answer().expect("setpoint k was given before sample k");
        self.plant.first_segment();
        let r = self.plant.complete(&Arrival::Command(command));
        self.tick += 1;
        let tick = SimTick {
            x_d_m: x.position_m,
            x_meas_m: sensor.position_m,
            x_m: r.state.position_m,
            u_v: command.valve_voltage_v,
            end: r.end,
        };
        (tick, SimSamples { sensor, setpoint, command, state: r.state })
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
            period_s: 500e-6,
            io_delay_s,
            safety: hil_plant::SafetyParams::default(),
        }
    }

    fn max_error_last_two_periods(cfg: SimConfig, seconds: f64) -> f64 {
        let (n, window) = ((seconds / cfg.period_s) as usize, (4.0 / cfg.period_s) as usize);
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
    fn circ_tracks_the_nominal_plant() {
        let me = max_error_last_two_periods(nominal(100e-6), 10.0);
        println!("CIRC nominal ideal τ=100 µs: ME = {:.6} mm", me * 1e3);
        assert!(me < 1e-5, "ME {me}");
    }
}
