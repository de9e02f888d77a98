//! One case in process: the loop of [`hil_sim::Sim`] (the cores the processes drive, bit
//! for bit), its tracking indices taken exactly as the logger takes them (z₁ = sensor
//! position − setpoint position, [`hil_logger::Tracking`] over the ticks from
//! [`hil_logger::RecordSpec::window_start_tick`]), and the gain check's spectral radius.
use hil_interfaces::{command_status, EndReason};
use hil_logger::{RecordSpec, Tracking};
use hil_scenario::{Mode, Scenario};
use hil_sim::linear::{jacobian, linear_law, spectral_radius, LoopSpec};
use hil_sim::{Sim, SimConfig};

/// What a case measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Metrics {
    /// ME over the window (mm); none when no tick of the window ran.
    pub me_mm: Option<f64>,
    /// μ over the window (mm).
    pub mu_mm: Option<f64>,
    /// σ over the window (mm).
    pub sigma_mm: Option<f64>,
    /// max |u| over the run (V).
    pub max_abs_u_v: f64,
    /// Share of the run's commands the law saturated.
    pub saturated_share: f64,
    /// How the run ended (an `EndReason` key).
    pub end_reason: &'static str,
    /// Spectral radius of the linearised sampled loop (none: the law cannot be linearised).
    pub spectral_radius: Option<f64>,
    /// Ticks run.
    pub ticks: u64,
}

impl Metrics {
    /// The gain check's verdict.
    pub fn stable(&self) -> Option<bool> {
        self.spectral_radius.map(|r| r < 1.0)
    }

    /// A numeric metric by name (see [`super::spec::NUMERIC`]).
    pub fn value(&self, name: &str) -> Option<f64> {
        match name {
            "me_mm" => self.me_mm,
            "mu_mm" => self.mu_mm,
            "sigma_mm" => self.sigma_mm,
            "max_abs_u_v" => Some(self.max_abs_u_v),
            "saturated_share" => Some(self.saturated_share),
            "spectral_radius" => self.spectral_radius,
            _ => None,
        }
    }
}

/// The window of the logger's indices for a scenario (the logger's own rule).
pub fn window_start_tick(s: &Scenario) -> u64 {
    RecordSpec {
        scenario: String::new(),
        realtime: s.run.mode == Mode::Realtime,
        period_us: s.timing.period_us,
        ticks_planned: s.ticks(),
        window_s: s.window_s(),
        valve_limit_v: s.plant.valve_limit_v,
    }
    .window_start_tick()
}

/// Runs one case to its end (planned, or the first fault).
pub fn run(s: &Scenario) -> Metrics {
    let ticks = s.ticks();
    let start = window_start_tick(s);
    let mut sim = Sim::new(SimConfig::from(s));
    let mut window = Tracking::default();
    let (mut max_u, mut saturated, mut ran) = (0.0f64, 0u64, 0u64);
    let mut end = EndReason::Completed;
    for k in 0..ticks {
        let (t, x) = sim.step_samples();
        ran += 1;
        if k >= start {
            window.push(x.sensor.position_m - x.setpoint.position_m);
        }
        max_u = max_u.max(x.command.valve_voltage_v.abs());
        saturated += (x.command.status & command_status::SATURATED != 0) as u64;
        if let Some(reason) = t.end {
            end = reason;
            break;
        }
    }
    let indices = window.indices();
    let spec = LoopSpec::from(s);
    let rho = linear_law(&spec, &s.controller).ok().map(|law| spectral_radius(&jacobian(&spec, &law)));
    Metrics {
        me_mm: indices.map(|i| i.me_mm),
        mu_mm: indices.map(|i| i.mu_mm),
        sigma_mm: indices.map(|i| i.sigma_mm),
        max_abs_u_v: max_u,
        saturated_share: if ran > 0 { saturated as f64 / ran as f64 } else { 0.0 },
        end_reason: end.key(),
        spectral_radius: rho,
        ticks: ran,
    }
}
