//! The I/O backend of the clock owner (ros2_control's `hardware_interface` shape: read at
//! t_k, write at t_k + τ_io, a safe state). [`PlantCycle`](crate::PlantCycle) owns the
//! timing contract, the miss rules and the safety envelope; a backend only moves values.
//!
//! Adding hardware (Comedi, EtherCAT, a vendor SDK) is one file: implement [`PlantIo`] —
//! `read` the channels of tick k in SI units, `apply` the decided voltage, `shutdown` to the
//! rig's safe output — and select it in the plant process. [`SimIo`] is the emulated
//! cylinder; the UDP bridge (`hil_plant_node::udp`) talks to a device.
use hil_interfaces::FaultDetail;
use hil_model::{CylinderParams, EndStop};

use crate::physics::{Plant, StateVec};
use crate::sensor::{Reading, Sensors};
use hil_scenario::plant::{PlantParams, SensorParams, UncertaintyParams};

/// What a backend read at t_k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampled {
    /// The readings in SI units.
    pub reading: Reading,
    /// End-stop contact, where the backend knows it.
    pub end_stop: EndStop,
    /// The true state (x, ẋ, P1, P2) where the backend has one (an emulator); a real rig
    /// has none, and the plant state it reports is then its readings.
    pub truth: Option<StateVec>,
}

/// The outcome of [`PlantIo::read`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Read {
    /// The readings of tick k.
    Sampled(Sampled),
    /// No reading for tick k (a frame lost or late): the tick is a miss of the bridge's own,
    /// the valve holds, the run goes on.
    Missing,
    /// The device is lost or broken: the run ends at 0 V with this cause.
    Fault(FaultDetail),
}

/// A clock owner's I/O.
pub trait PlantIo {
    /// t_k: the channels of tick `k`.
    fn read(&mut self, k: u64) -> Read;
    /// [t_k, t_k + τ_io): command k−1 (`u_prev_v`) still acts. An emulator integrates it; a
    /// device's output simply holds.
    fn hold(&mut self, _u_prev_v: f64) {}
    /// From t_k + τ_io: drive the valve with `u_v` (already judged and saturated).
    fn apply(&mut self, k: u64, u_v: f64);
    /// The voltage `u_v` becomes at the valve (saturation; NaN → 0 V).
    fn saturate(&self, u_v: f64) -> f64;
    /// The safe state's voltage: 0 V, the spool centred.
    fn safe_voltage_v(&self) -> f64 {
        0.0
    }
    /// Whether the backend's own state is still finite (an emulator's integration).
    fn is_finite(&self) -> bool {
        true
    }
    /// The end of the run: the valve to the safe state, for good.
    fn shutdown(&mut self) {}
    /// A throw-away step for the pre-roll (warm caches), without effect.
    fn rehearse(&self) {}
    /// The backend defines t_k (an external device clock): the loop must not pace itself.
    fn paced_by_device(&self) -> bool {
        false
    }
    /// Counters of the backend, for the end-of-run report (`None`: it has none).
    fn report(&self) -> Option<String> {
        None
    }
}

/// The emulated cylinder and its sensors as the clock owner's I/O: today's plant.
#[derive(Debug, Clone)]
pub struct SimIo {
    plant: Plant,
    sensors: Sensors,
    period_s: f64,
    io_delay_s: f64,
}

impl SimIo {
    /// The plant of a scenario at rest.
    pub fn new(
        model: &CylinderParams,
        plant: &PlantParams,
        uncertainty: &UncertaintyParams,
        sensor: &SensorParams,
        period_s: f64,
        io_delay_s: f64,
    ) -> Self {
        Self { plant: Plant::new(model, plant, uncertainty), sensors: Sensors::new(sensor), period_s, io_delay_s }
    }

    /// The emulated plant.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
}

impl PlantIo for SimIo {
    fn read(&mut self, _k: u64) -> Read {
        let x = self.plant.state();
        Read::Sampled(Sampled { reading: self.sensors.read(&x), end_stop: self.plant.end_stop(), truth: Some(x) })
    }
    fn hold(&mut self, u_prev_v: f64) {
        self.plant.tick_first_segment(u_prev_v, self.period_s, self.io_delay_s);
    }
    fn apply(&mut self, _k: u64, u_v: f64) {
        self.plant.tick_second_segment(u_v, self.period_s, self.io_delay_s);
    }
    fn saturate(&self, u_v: f64) -> f64 {
        self.plant.saturate(u_v)
    }
    fn safe_voltage_v(&self) -> f64 {
        self.plant.safe_voltage_v()
    }
    fn is_finite(&self) -> bool {
        self.plant.is_finite()
    }
    fn rehearse(&self) {
        let mut p = self.plant.clone();
        p.tick(0.0, 0.0, self.period_s, self.io_delay_s);
        std::hint::black_box(p.state());
    }
}
