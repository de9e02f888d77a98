//! The I/O backend of the clock owner, in the shape of ros2_control's `hardware_interface`:
//! a lifecycle — [`PlantIo::configure`] from the backend's own typed block of `[plant.io]`
//! (validated with the scenario, before any process starts), [`PlantIo::activate`], then per
//! tick [`PlantIo::read`] at t_k and [`PlantIo::write`] from t_k + τ_io, and
//! [`PlantIo::deactivate`] to the rig's safe output. A backend only moves values: saturation,
//! the miss rules and the safety envelope are [`PlantCycle`](crate::PlantCycle)'s, whatever
//! the backend. [`Lifecycle`] holds a backend and its state, and refuses a call out of order.
//!
//! Adding hardware (Comedi, EtherCAT, a vendor SDK) is one file — its parameter block and an
//! `impl PlantIo` — and a line in each of the two lists of backends: the block's variant in
//! `hil_scenario::device::IoParams` (what the scenario parses and validates) and its arm in
//! the plant process's `run_backend` (what it runs). [`SimIo`] is the emulated cylinder; the
//! UDP bridge (`hil_plant_node::udp`) talks to a device; `services/plant/tests/backend.rs`
//! adds a scripted one.
use hil_interfaces::FaultDetail;
use hil_model::{CylinderParams, EndStop};

use crate::physics::{Plant, StateVec};
use crate::sensor::{Reading, Sensors};
use hil_scenario::device::SimIoParams;
use hil_scenario::plant::{PlantParams, SensorParams, UncertaintyParams};
use hil_scenario::Scenario;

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
    /// the valve holds, the run goes on; as many in a row as the miss rules allow a peer
    /// end it (`NoReading`).
    Missing,
    /// Tick k's reading came, but older than a period (the bridge fell behind the device's
    /// clock, e.g. after a host stall) and was dropped: the tick holds like a missing one but
    /// is the bridge's own lateness, not the device's, and does not count towards the
    /// no-reading limit. The device's silence limit still bounds it.
    Stale,
    /// The device is lost or broken: the run ends at 0 V with this cause.
    Fault(FaultDetail),
}

/// Where a backend is in its lifecycle. A backend that exists is configured (configure is
/// its constructor): there is no value of an unconfigured one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IoState {
    /// Configured, outputs not driven: activate next.
    Inactive,
    /// Running: read and write are allowed.
    Active,
    /// Deactivated for good at the end of the run (the safe output).
    Finalized,
}

/// Why a backend call failed.
#[derive(Debug)]
pub enum IoError {
    /// The block was refused or the device could not be opened (`configure`, `activate`).
    Configure {
        /// What was being set up, with the scenario key (e.g. `plant.io.bind 127.0.0.1:0`).
        what: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A lifecycle call out of order (read or write outside `active`, ...).
    State {
        /// The call.
        call: &'static str,
        /// The state it was made in.
        state: IoState,
    },
    /// The valve command could not be written: the output no longer follows the loop.
    Write(std::io::Error),
}

impl IoError {
    /// The fault a failed call is at run time.
    pub fn detail(&self) -> FaultDetail {
        match self {
            IoError::Configure { .. } | IoError::Write(_) => FaultDetail::DeviceWrite,
            IoError::State { .. } => FaultDetail::IoNotActive,
        }
    }
}

impl std::fmt::Display for IoError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IoError::Configure { what, .. } => write!(f, "{what}"),
            IoError::State { call, state } => write!(f, "{call} in state {state:?}: allowed only when active"),
            IoError::Write(_) => write!(f, "the valve command could not be written"),
        }
    }
}

impl std::error::Error for IoError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            IoError::Configure { source, .. } | IoError::Write(source) => Some(source),
            IoError::State { .. } => None,
        }
    }
}

/// A clock owner's I/O: one backend of `[plant.io]`.
pub trait PlantIo: Sized {
    /// The backend's block of `[plant.io]` (validated with the scenario).
    type Params;
    /// Sets the backend up from its block and the run around it (open the device, bind a
    /// socket); nothing is driven yet.
    fn configure(params: &Self::Params, run: &Scenario) -> Result<Self, IoError>;
    /// Just before tick 0: start driving the outputs (enable the amplifier, arm the DAC).
    fn activate(&mut self) -> Result<(), IoError> {
        Ok(())
    }
    /// t_k: the channels of tick `k`.
    fn read(&mut self, k: u64) -> Read;
    /// From t_k + τ_io: drive the valve with `u_v` (already judged and saturated). An error
    /// ends the run at 0 V (`DeviceWrite`).
    fn write(&mut self, k: u64, u_v: f64) -> Result<(), IoError>;
    /// The end of the run (also after a fault): the valve to the rig's safe output.
    fn deactivate(&mut self);
    /// The device defines t_k (an external device clock): the loop must not pace itself.
    fn paces_loop(&self) -> bool {
        false
    }
    /// Counters of the backend, for the end-of-run report (`None`: it has none).
    fn report(&self) -> Option<String> {
        None
    }
}

/// What an emulated backend does besides I/O, which the cycle calls where the physics needs
/// it: integrate [t_k, t_k + τ_io) under the command still acting, say whether its state is
/// still finite, step a throw-away copy in the pre-roll. Hardware has no physics of its own:
/// `impl Emulation for MyIo {}`.
pub trait Emulation {
    /// [t_k, t_k + τ_io): command k−1 (`u_prev_v`) still acts.
    fn hold(&mut self, _u_prev_v: f64) {}
    /// Whether the backend's own state is still finite.
    fn is_finite(&self) -> bool {
        true
    }
    /// A throw-away step for the pre-roll (warm caches), without effect.
    fn rehearse(&self) {}
}

/// A backend and its lifecycle state: read and write only while active, deactivation once.
#[derive(Debug, Clone)]
pub struct Lifecycle<Io: PlantIo> {
    io: Io,
    state: IoState,
}

impl<Io: PlantIo> Lifecycle<Io> {
    /// A configured backend, inactive.
    pub fn new(io: Io) -> Self {
        Self { io, state: IoState::Inactive }
    }

    /// Configures a backend from its block.
    pub fn configure(params: &Io::Params, run: &Scenario) -> Result<Self, IoError> {
        Io::configure(params, run).map(Self::new)
    }

    /// The state.
    pub fn state(&self) -> IoState {
        self.state
    }

    /// Inactive → active.
    pub fn activate(&mut self) -> Result<(), IoError> {
        if self.state != IoState::Inactive {
            return Err(IoError::State { call: "activate", state: self.state });
        }
        self.io.activate()?;
        self.state = IoState::Active;
        Ok(())
    }

    /// Tick k's channels; a read outside `active` is a fault of the tick.
    pub fn read(&mut self, k: u64) -> Read {
        match self.state {
            IoState::Active => self.io.read(k),
            _ => Read::Fault(FaultDetail::IoNotActive),
        }
    }

    /// Drives the valve; refused outside `active`.
    pub fn write(&mut self, k: u64, u_v: f64) -> Result<(), IoError> {
        match self.state {
            IoState::Active => self.io.write(k, u_v),
            state => Err(IoError::State { call: "write", state }),
        }
    }

    /// The safe output, for good (once; later calls do nothing).
    pub fn deactivate(&mut self) {
        if self.state != IoState::Finalized {
            self.io.deactivate();
            self.state = IoState::Finalized;
        }
    }

    /// The backend.
    pub fn io(&self) -> &Io {
        &self.io
    }

    /// The backend, mutably (for what is not I/O: a test's script, a commissioning read-out).
    pub fn io_mut(&mut self) -> &mut Io {
        &mut self.io
    }
}

/// A backend dropped while active (a panic, an early return) goes to its safe output: a
/// new hardware backend gets this without a `Drop` of its own.
impl<Io: PlantIo> Drop for Lifecycle<Io> {
    fn drop(&mut self) {
        if self.state == IoState::Active {
            self.deactivate();
        }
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
    type Params = SimIoParams;
    fn configure(_: &SimIoParams, s: &Scenario) -> Result<Self, IoError> {
        Ok(Self::new(&s.model, &s.plant, &s.uncertainty, &s.sensor, s.timing.period_s(), s.timing.io_delay_s()))
    }
    fn read(&mut self, _k: u64) -> Read {
        let x = self.plant.state();
        Read::Sampled(Sampled { reading: self.sensors.read(&x), end_stop: self.plant.end_stop(), truth: Some(x) })
    }
    fn write(&mut self, _k: u64, u_v: f64) -> Result<(), IoError> {
        self.plant.tick_second_segment(u_v, self.period_s, self.io_delay_s);
        Ok(())
    }
    /// The emulated valve is simply no longer stepped.
    fn deactivate(&mut self) {}
}

impl Emulation for SimIo {
    fn hold(&mut self, u_prev_v: f64) {
        self.plant.tick_first_segment(u_prev_v, self.period_s, self.io_delay_s);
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

#[cfg(test)]
mod tests {
    use super::*;

    fn sim() -> Lifecycle<SimIo> {
        Lifecycle::configure(&SimIoParams {}, &Scenario::default()).unwrap()
    }

    #[test]
    fn read_and_write_are_refused_outside_active_and_deactivation_is_for_good() {
        let mut io = sim();
        assert_eq!(io.state(), IoState::Inactive);
        assert_eq!(io.read(0), Read::Fault(FaultDetail::IoNotActive));
        let e = io.write(0, 1.0).unwrap_err();
        assert!(matches!(e, IoError::State { call: "write", state: IoState::Inactive }), "{e}");
        assert_eq!(e.detail(), FaultDetail::IoNotActive);
        assert_eq!(e.to_string(), "write in state Inactive: allowed only when active");
        io.activate().unwrap();
        assert!(matches!(io.read(0), Read::Sampled(_)));
        io.write(0, 1.0).unwrap();
        assert!(matches!(io.activate(), Err(IoError::State { call: "activate", state: IoState::Active })));
        io.deactivate();
        assert_eq!(io.state(), IoState::Finalized);
        assert_eq!(io.read(1), Read::Fault(FaultDetail::IoNotActive));
        assert!(matches!(io.write(1, 0.0), Err(IoError::State { state: IoState::Finalized, .. })));
        assert!(io.activate().is_err(), "no way back from finalized");
        io.deactivate();
        assert_eq!(io.state(), IoState::Finalized);
    }
}
