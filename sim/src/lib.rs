//! The plant, controller and trajectory cores stepped in one thread under the same timing
//! contract as the multi-process stack (sensor at t_k, command k applied at t_k + τ_io),
//! without IPC. It is the stack's compute limit and a quick way to try gains.

pub mod linear;

use hil_controller::{Controller, ControllerParams, Measurement, Reference, VelocityEstimator};
use hil_model::CylinderParams;
use hil_plant::{Plant, PlantParams, SensorParams, Sensors, UncertaintyParams};
use hil_trajectory::{Generator, TrajectoryParams};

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
}

/// The loop state.
pub struct Sim {
    cfg: SimConfig,
    plant: Plant,
    sensors: Sensors,
    controller: Controller,
    velocity: VelocityEstimator,
    generator: Generator,
    u_prev: f64,
    tick: u64,
}

impl Sim {
    /// A loop at tick 0.
    pub fn new(cfg: SimConfig) -> Self {
        Self {
            plant: Plant::new(&cfg.model, &cfg.plant, &cfg.uncertainty),
            sensors: Sensors::new(&cfg.sensor),
            controller: Controller::new(&cfg.controller, &cfg.model, cfg.period_s),
            velocity: VelocityEstimator::new(cfg.period_s, cfg.controller.velocity.filter_cutoff_hz),
            generator: cfg.trajectory.generator(
                cfg.period_s,
                &hil_trajectory::MotionBounds {
                    stroke_min_m: cfg.plant.stroke_min_m,
                    stroke_max_m: cfg.plant.stroke_max_m,
                    valve_velocity_limit_m_per_s: cfg.model.max_velocity_m_per_s(cfg.plant.valve_limit_v),
                },
            ),
            u_prev: 0.0,
            tick: 0,
            cfg,
        }
    }

    /// Runs tick k: sample, control, apply over the period.
    pub fn step(&mut self) -> SimTick {
        let x_true = self.plant.state()[0];
        let r = self.sensors.read(&self.plant.state());
        let v_est = self.velocity.update(r.position_m);
        let v = match r.velocity_m_per_s {
            Some(v) if self.cfg.controller.velocity.use_sensor => v,
            _ => v_est,
        };
        let sp = self.generator.sample(self.tick);
        let out = self.controller.update(
            &Measurement { position_m: r.position_m, velocity_m_per_s: v, p1_pa: r.p1_pa, p2_pa: r.p2_pa },
            &Reference {
                position_m: sp.position_m,
                velocity_m_per_s: sp.velocity_m_per_s,
                acceleration_m_per_s2: sp.acceleration_m_per_s2,
                jerk_m_per_s3: sp.jerk_m_per_s3,
            },
        );
        let u = out.valve_voltage_v;
        self.plant.tick(self.u_prev, u, self.cfg.period_s, self.cfg.io_delay_s);
        self.u_prev = u;
        self.tick += 1;
        SimTick { x_d_m: sp.position_m, x_meas_m: r.position_m, x_m: x_true, u_v: u }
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
