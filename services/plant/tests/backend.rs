//! A backend added the way hardware is: this file is the whole backend — its parameter
//! block and its `PlantIo` — and the test plays the plant process's part (a backend in
//! production adds its block's variant to `hil_scenario::device::IoParams` and its arm to
//! the plant process's `run_backend`). It is driven through its lifecycle and through the
//! loop the processes run (`hil_node::OwnerLoop` over `PlantCycle`), with in-memory ports on
//! a fake clock: the policy (saturation, the safe state) is the cycle's, and a write the
//! device refuses ends the run at 0 V, named.
use hil_interfaces::{plant_status, EndReason, FaultDetail};
use hil_model::EndStop;
use hil_node::{MemoryPorts, Mode, OwnerLoop, Reply};
use hil_plant::{Emulation, IoError, IoState, PlantCycle, PlantIo, Read, Reading, Sampled};
use hil_runtime::FakeClock;
use hil_scenario::Scenario;

/// The scripted device's block.
#[derive(Debug, Clone, Copy)]
struct ScriptParams {
    /// The position it reads, m per tick (a ramp).
    ramp_m_per_tick: f64,
    /// The write of this tick fails (the driver refuses it).
    fail_write_at: Option<u64>,
}

/// A device whose readings are a ramp and whose writes are recorded.
#[derive(Debug)]
struct ScriptedIo {
    p: ScriptParams,
    written: Vec<f64>,
    activated: bool,
    safe_outputs: u32,
}

impl PlantIo for ScriptedIo {
    type Params = ScriptParams;
    fn configure(p: &ScriptParams, _run: &Scenario) -> Result<Self, IoError> {
        Ok(Self { p: *p, written: Vec::new(), activated: false, safe_outputs: 0 })
    }
    fn activate(&mut self) -> Result<(), IoError> {
        self.activated = true;
        Ok(())
    }
    fn read(&mut self, k: u64) -> Read {
        let reading =
            Reading { position_m: k as f64 * self.p.ramp_m_per_tick, p1_pa: 5e6, p2_pa: 5e6, velocity_m_per_s: None };
        Read::Sampled(Sampled { reading, end_stop: EndStop::Free, truth: None })
    }
    fn write(&mut self, k: u64, u_v: f64) -> Result<(), IoError> {
        if self.p.fail_write_at == Some(k) {
            return Err(IoError::Write(std::io::Error::other("driver refused the write")));
        }
        self.written.push(u_v);
        Ok(())
    }
    fn deactivate(&mut self) {
        self.safe_outputs += 1;
    }
}

impl Emulation for ScriptedIo {}

fn scenario(ticks: u64) -> Scenario {
    let mut s = Scenario::default();
    s.run.mode = Mode::Lockstep;
    s.run.duration_s = ticks as f64 * s.timing.period_s();
    s
}

#[test]
fn a_scripted_backend_runs_its_lifecycle_and_a_refused_write_ends_the_run_at_0v_named() {
    let s = scenario(50);
    let params = ScriptParams { ramp_m_per_tick: 1e-6, fail_write_at: Some(20) };
    let mut cycle = PlantCycle::<ScriptedIo>::configure(&params, &s).unwrap();
    // configured, not active: nothing is read or written yet
    assert_eq!(cycle.lifecycle().state(), IoState::Inactive);
    assert_eq!(cycle.sample(0), None, "no reading before activate");
    cycle.first_segment();
    let r = cycle.complete(&hil_node::Arrival::Missed { plant_late: true });
    assert_eq!(FaultDetail::from_wire(r.state.fault_detail), Some(FaultDetail::IoNotActive));
    assert_eq!(r.end, Some(EndReason::DeviceFault));
    assert!(cycle.io().written.is_empty());

    let mut cycle = PlantCycle::<ScriptedIo>::configure(&params, &s).unwrap();
    cycle.activate().unwrap();
    assert!(cycle.io().activated);
    assert_eq!(cycle.lifecycle().state(), IoState::Active);
    // the controller's 10 V plus rounding: the cycle saturates at the valve's 10 V (more
    // than rounding beyond it breaks the contract), the backend only moves the value
    let over = 10.0 * (1.0 + 1e-10);
    let mut ports =
        MemoryPorts::new(move |x: &hil_interfaces::SensorSample| Reply::at_once(if x.tick < 5 { over } else { 2.0 }));
    let mut clock = FakeClock::at(0);
    let out = OwnerLoop::new(&s.settings(), false, clock.peek_ns()).run(&mut ports, &mut clock, &mut cycle).unwrap();
    assert_eq!((out.reason, out.ticks), (EndReason::DeviceFault, 21));
    let io = cycle.io();
    assert_eq!(io.written.len(), 20, "ticks 0..20 written, tick 20 refused");
    assert!(io.written[..5].iter().all(|u| *u == 10.0), "saturated by the cycle: {:?}", &io.written[..5]);
    assert!(io.written[5..].iter().all(|u| *u == 2.0));
    let states = ports.states();
    let last = states.last().unwrap();
    assert_eq!(last.tick, 20);
    assert_eq!(last.applied_voltage_v, 0.0);
    assert_eq!(FaultDetail::from_wire(last.fault_detail), Some(FaultDetail::DeviceWrite));
    assert_ne!(last.status & plant_status::FAULT, 0);
    assert_eq!(FaultDetail::DeviceWrite.end_reason(), EndReason::DeviceFault);
    // the loop's end deactivated it (its safe output), once, and it stays finalized
    assert_eq!(cycle.lifecycle().state(), IoState::Finalized);
    cycle.deactivate();
    assert_eq!(cycle.io().safe_outputs, 1);
}
