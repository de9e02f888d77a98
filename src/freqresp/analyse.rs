//! From a record to the frequency response: the signals of a run, the estimates per point
//! and quantity, and the model's prediction beside them.
use std::f64::consts::PI;

use hil_scenario::Scenario;
use hil_sim::linear::{frequency_response, linear_law, reference_law, LoopResponse, LoopSpec};
use hil_trajectory::Segment;
use nalgebra::Complex;
use serde::Serialize;

use super::estimate::{periodic, transfer, Periodic};

/// The signals of one run, one value per tick (from ticks.csv, or an in-process loop).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Signals {
    /// x_d(t_k).
    pub x_d: Vec<f64>,
    /// Position sample k.
    pub x_meas: Vec<f64>,
    /// True position at t_k.
    pub x_true: Vec<f64>,
    /// True velocity at t_k.
    pub v_true: Vec<f64>,
    /// Command k.
    pub u: Vec<f64>,
    /// z_1 = x_meas − x_d.
    pub z1: Vec<f64>,
}

impl Signals {
    /// Appends tick k's values.
    pub fn push(&mut self, x_d: f64, x_meas: f64, x_true: f64, v_true: f64, u: f64) {
        self.x_d.push(x_d);
        self.x_meas.push(x_meas);
        self.x_true.push(x_true);
        self.v_true.push(v_true);
        self.u.push(u);
        self.z1.push(x_meas - x_d);
    }

    /// Number of ticks.
    pub fn len(&self) -> usize {
        self.x_d.len()
    }
}

/// A quantity of the response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Quantity {
    /// T = X/X_d, X the position sample (what the controller sees).
    ClosedLoop,
    /// T with the true position.
    ClosedLoopTrue,
    /// E/X_d, E = z_1 = x − x_d.
    Error,
    /// U/X_d.
    Effort,
    /// G = X/U = T/(U/X_d), the indirect estimate from the closed loop.
    Plant,
}

impl Quantity {
    /// Every quantity, in the order of the outputs.
    pub const ALL: [Quantity; 5] =
        [Quantity::ClosedLoop, Quantity::ClosedLoopTrue, Quantity::Error, Quantity::Effort, Quantity::Plant];

    /// As in freqresp.json.
    pub fn key(self) -> &'static str {
        match self {
            Quantity::ClosedLoop => "closed_loop",
            Quantity::ClosedLoopTrue => "closed_loop_true",
            Quantity::Error => "error",
            Quantity::Effort => "effort",
            Quantity::Plant => "plant",
        }
    }

    /// The model's value of this quantity.
    pub fn of_model(self, m: &LoopResponse) -> Complex<f64> {
        match self {
            Quantity::ClosedLoop | Quantity::ClosedLoopTrue => m.closed_loop,
            Quantity::Error => m.error,
            Quantity::Effort => m.effort,
            Quantity::Plant => m.plant,
        }
    }
}

/// One quantity's estimate at one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The quantity.
    pub quantity: Quantity,
    /// Its complex value.
    pub value: Complex<f64>,
    /// See [`Periodic::coherence`] (stepped sines) or [`transfer`] (chirp).
    pub coherence: f64,
    /// See [`Periodic::distortion`]; not defined for a chirp.
    pub distortion: Option<f64>,
}

/// What a point's segment asked of the rig: the largest |u|, |ẋ| and excursion of x from
/// the offset over the whole segment (ramps and settling included).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Peaks {
    /// max |u| in V.
    pub u_v: f64,
    /// max |ẋ| (true) in m/s.
    pub velocity_m_per_s: f64,
    /// max |x − offset| (true) in m.
    pub excursion_m: f64,
}

/// The peaks over ticks [from, to).
pub fn peaks(s: &Signals, from: usize, to: usize, offset_m: f64) -> Peaks {
    let to = to.min(s.len());
    let max = |v: &[f64], f: &dyn Fn(f64) -> f64| v[from.min(to)..to].iter().map(|&x| f(x)).fold(0.0, f64::max);
    Peaks {
        u_v: max(&s.u, &|x| x.abs()),
        velocity_m_per_s: max(&s.v_true, &|x| x.abs()),
        excursion_m: max(&s.x_true, &|x| (x - offset_m).abs()),
    }
}

/// The estimates of segment `seg` (its measured whole periods) of a sinestream run.
pub fn sinestream_point(s: &Signals, seg: &Segment) -> Option<Vec<Estimate>> {
    let (a, n) = (seg.measure_start_tick as usize, seg.measure_ticks as usize);
    if a + n > s.len() {
        return None;
    }
    let m = seg.measure_periods;
    let w = |v: &[f64]| periodic(&v[a..a + n], m);
    let (xd, x, xn, u, e) = (w(&s.x_d), w(&s.x_meas), w(&s.x_true), w(&s.u), w(&s.z1));
    let over = |y: &Periodic| y.fundamental / xd.fundamental;
    let est = |quantity, value, c: f64, d: f64| Estimate { quantity, value, coherence: c, distortion: Some(d) };
    Some(vec![
        est(Quantity::ClosedLoop, over(&x), x.coherence, x.distortion),
        est(Quantity::ClosedLoopTrue, over(&xn), xn.coherence, xn.distortion),
        est(Quantity::Error, over(&e), e.coherence, e.distortion),
        est(Quantity::Effort, over(&u), u.coherence, u.distortion),
        est(
            Quantity::Plant,
            x.fundamental / u.fundamental,
            x.coherence.min(u.coherence),
            x.distortion.max(u.distortion),
        ),
    ])
}

/// The estimates of a chirp run at `frequency_hz`, over its window [from, to) (from rest to
/// rest about the offset).
pub fn chirp_point(
    s: &Signals,
    from: usize,
    to: usize,
    offset_m: f64,
    frequency_hz: f64,
    period_s: f64,
) -> Vec<Estimate> {
    let to = to.min(s.len());
    let dev = |v: &[f64]| v[from..to].iter().map(|x| x - offset_m).collect::<Vec<f64>>();
    let (xd, x, xn) = (dev(&s.x_d), dev(&s.x_meas), dev(&s.x_true));
    let (u, e) = (&s.u[from..to], &s.z1[from..to]);
    let t = |y: &[f64]| transfer(&xd, y, frequency_hz, period_s, 4);
    let est =
        |quantity, (value, coherence): (Complex<f64>, f64)| Estimate { quantity, value, coherence, distortion: None };
    let (tx, tu) = (t(&x), t(u));
    let (txn, c) = t(&xn);
    vec![
        est(Quantity::ClosedLoop, tx),
        est(Quantity::ClosedLoopTrue, (txn, c)),
        est(Quantity::Error, t(e)),
        est(Quantity::Effort, tu),
        est(Quantity::Plant, (tx.0 / tu.0, tx.1.min(tu.1))),
    ]
}

/// The model of scenario `s`'s loop at `frequency_hz` (see [`frequency_response`]).
pub fn model(s: &Scenario, frequency_hz: f64) -> Result<LoopResponse, hil_sim::linear::LinearisationError> {
    let spec = LoopSpec::from(s);
    let law = linear_law(&spec, &spec.controller)?;
    let dr = reference_law(&spec, &spec.controller)?;
    Ok(frequency_response(&spec, &law, &dr, frequency_hz))
}

/// ω_h = √(β·A²·(1/V_1 + 1/V_2)/m) of the true plant at mid-stroke (V_i = V_0i), in Hz.
pub fn hydraulic_natural_frequency_hz(s: &Scenario) -> f64 {
    let c = s.uncertainty.true_cylinder(&s.model);
    let k = c.bulk_modulus_pa * c.area_m2 * c.area_m2 * (1.0 / c.v01_m3 + 1.0 / c.v02_m3);
    (k / c.mass_kg).sqrt() / (2.0 * PI)
}

#[cfg(test)]
mod tests {
    use super::super::estimate::{gain_db, phase_deg};
    use super::*;
    use hil_sim::{Sim, SimConfig};
    use hil_trajectory::{SinestreamParams, TrajectoryParams};

    /// An in-process lockstep run (bit-identical to the processes) of scenario `s`.
    pub(crate) fn simulate(s: &Scenario) -> Signals {
        let n = (s.run.duration_s / s.timing.period_s()).round() as usize;
        let mut sim = Sim::new(SimConfig::from(s));
        let mut out = Signals::default();
        for _ in 0..n {
            let (t, x) = sim.step_samples();
            out.push(t.x_d_m, t.x_meas_m, x.state.position_m, x.state.velocity_m_per_s, t.u_v);
            assert!(t.end.is_none(), "the run ended: {:?}", t.end);
        }
        out
    }

    fn nominal_lockstep() -> Scenario {
        Scenario::load(None, &["run.mode=lockstep".into()]).unwrap()
    }

    /// Stepped sines on `s` at `freqs`, amplitudes cut to 0.1 m/s of x_d's peak speed.
    fn stepped(s: &Scenario, freqs: &[f64]) -> (Scenario, Vec<Segment>) {
        let amps: Vec<f64> = freqs.iter().map(|f| (1e-3f64).min(0.1 / (2.0 * PI * f))).collect();
        let p = SinestreamParams {
            offset_m: 0.0,
            amplitude_m: 1e-3,
            frequencies_hz: freqs.to_vec(),
            amplitudes_m: amps,
            onset_periods: 2.0,
            settle_periods: 3.0,
            settle_s: 0.5,
            measure_periods: 4,
            measure_s: 0.25,
        };
        let mut s = s.clone();
        let segs = p.segments(s.timing.period_s());
        s.trajectory = TrajectoryParams::Sinestream(p);
        s.run.duration_s = s.trajectory.natural_duration_s(s.timing.period_s()).unwrap();
        s.validate().unwrap();
        (s, segs)
    }

    /// The nominal plant, ideal sensors, lockstep, ≤ 1 mm: CIRC's measured closed loop,
    /// effort and plant agree with the linearised sampled loop within 0.5 dB and 3° at every
    /// point from 0.5 to 100 Hz (its −3 dB bandwidth lies beyond), and so do RFC's and FLC's
    /// (VFPI and PI are predicted unstable on this frictionless plant).
    #[test]
    fn the_measured_response_agrees_with_the_linearised_loop() {
        let freqs = super::super::log_spaced(0.5, 100.0, 12);
        for kind in ["circ", "rfc", "flc"] {
            let mut base = nominal_lockstep();
            base.controller.kind = hil_controller::ControllerKind::from_key(kind).unwrap();
            let (s, segs) = stepped(&base, &freqs);
            let sig = simulate(&s);
            let mut worst = (0.0f64, 0.0f64);
            for seg in &segs {
                let e = sinestream_point(&sig, seg).unwrap();
                let m = model(&s, seg.frequency_hz).unwrap();
                for q in e.iter().filter(|q| q.quantity != Quantity::Error) {
                    let mv = q.quantity.of_model(&m);
                    let (db, deg) = (gain_db(q.value) - gain_db(mv), phase_deg(q.value / mv));
                    worst = (worst.0.max(db.abs()), worst.1.max(deg.abs()));
                    assert!(
                        db.abs() < 0.5 && deg.abs() < 3.0,
                        "{kind} {:.3} Hz {}: {db:.3} dB, {deg:.2}°",
                        seg.frequency_hz,
                        q.quantity.key()
                    );
                    assert!(
                        q.coherence > 0.98,
                        "{kind} {:.3} Hz {}: coherence {}",
                        seg.frequency_hz,
                        q.quantity.key(),
                        q.coherence
                    );
                }
            }
            println!("{kind}: worst |measured − model| {:.4} dB, {:.3}°", worst.0, worst.1);
        }
    }

    /// The plant's resonance near ω_h: G = X/U of CIRC's loop, swept across ω_h, peaks (as
    /// |G|·2πf) within 15 % of ω_h/2π of Table 1 (the damping and the hold move it a little).
    #[test]
    fn the_plant_resonates_near_the_hydraulic_natural_frequency() {
        let s = nominal_lockstep();
        let wh = hydraulic_natural_frequency_hz(&s);
        assert!((wh - 155.93).abs() < 0.01, "{wh}");
        let grid = super::super::log_spaced(50.0, 380.0, 60);
        let peak = grid
            .iter()
            .map(|&f| (f, gain_db(model(&s, f).unwrap().plant) + 20.0 * (2.0 * PI * f).log10()))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert!((peak.0 / wh - 1.0).abs() < 0.15, "model's plant peaks at {} Hz, ω_h/2π = {wh} Hz", peak.0);
        // and the measurement shows it where the model does
        let freqs = [peak.0 * 0.7, peak.0, peak.0 * 1.4];
        let mut s2 = s.clone();
        s2.trajectory = TrajectoryParams::default();
        let (sm, segs) = stepped(&s2, &freqs);
        let sig = simulate(&sm);
        let g: Vec<f64> = segs
            .iter()
            .map(|seg| {
                let e = sinestream_point(&sig, seg).unwrap();
                gain_db(e[4].value) + 20.0 * (2.0 * PI * seg.frequency_hz).log10()
            })
            .collect();
        assert!(g[1] > g[0] && g[1] > g[2], "measured |G|·ω around the peak: {g:?}");
        println!("ω_h/2π = {wh:.2} Hz, the model's plant peaks at {:.1} Hz, measured {g:?}", peak.0);
    }

    /// The chirp and the stepped sines agree within 0.5 dB (and 3°) below the bandwidth.
    #[test]
    fn a_chirp_and_stepped_sines_agree() {
        let base = nominal_lockstep();
        let freqs = super::super::log_spaced(1.0, 60.0, 8);
        let (s, segs) = stepped(&base, &freqs);
        let sig = simulate(&s);
        let mut c = base.clone();
        let p = hil_trajectory::ChirpParams {
            offset_m: 0.0,
            amplitude_m: 0.2e-3,
            from_hz: 0.5,
            to_hz: 80.0,
            sweep_s: 40.0,
            onset_periods: 2.0,
            lead_s: 0.0,
            tail_s: 1.0,
        };
        c.trajectory = TrajectoryParams::Chirp(p);
        c.run.duration_s = c.trajectory.natural_duration_s(c.timing.period_s()).unwrap();
        c.validate().unwrap();
        let csig = simulate(&c);
        let (from, to) = p.window_ticks(c.timing.period_s());
        for seg in &segs {
            let a = sinestream_point(&sig, seg).unwrap()[0].value;
            let b = chirp_point(&csig, from as usize, to as usize, 0.0, seg.frequency_hz, c.timing.period_s())[0];
            let (db, deg) = (gain_db(a) - gain_db(b.value), phase_deg(a / b.value));
            assert!(
                db.abs() < 0.5 && deg.abs() < 3.0,
                "{:.3} Hz: {db:.3} dB {deg:.2}° (coherence {})",
                seg.frequency_hz,
                b.coherence
            );
            assert!(b.coherence > 0.9, "{:.3} Hz: chirp coherence {}", seg.frequency_hz, b.coherence);
        }
    }
}
