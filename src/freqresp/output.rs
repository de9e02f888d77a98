//! freqresp.json, freqresp.csv, report.html and the printed table.
use std::path::Path;

use anyhow::Context;
use hil_scenario::Scenario;
use serde::Serialize;

use super::analyse::{hydraulic_natural_frequency_hz, model, Quantity};
use super::estimate::{gain_db, phase_deg};
use super::{log_spaced, Args, Excitation, Point};
use crate::report::{esc, log_x_chart, page, Series};

/// One quantity at one point: the row of freqresp.csv and an entry of `points[]`.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub controller: String,
    pub quantity: &'static str,
    /// The frequency played (the asked one moved to whole samples; the asked one if unmeasured).
    pub frequency_hz: f64,
    pub asked_frequency_hz: f64,
    pub amplitude_mm: f64,
    /// Why the amplitude is below the asked one.
    pub amplitude_cut: Option<String>,
    pub attempts: u32,
    pub gain_db: Option<f64>,
    pub phase_deg: Option<f64>,
    pub coherence: Option<f64>,
    pub distortion: Option<f64>,
    pub model_gain_db: Option<f64>,
    pub model_phase_deg: Option<f64>,
    /// Measured − model.
    pub diff_db: Option<f64>,
    pub diff_deg: Option<f64>,
    /// max |u| over the point's segment (ramps and settling included), V.
    pub peak_u_v: Option<f64>,
    /// max |ẋ| (true) over the segment.
    pub peak_velocity_m_per_s: Option<f64>,
    /// `measured`, or why not.
    pub status: String,
    /// The run folder of the measurement.
    pub run: Option<String>,
}

/// The figures of one controller's closed loop (and its plant), measured and predicted.
#[derive(Debug, Clone, Serialize)]
pub struct Figures {
    pub controller: String,
    /// First −3 dB crossing of |T| (log-interpolated); none inside the band.
    pub bandwidth_hz: Option<f64>,
    /// First −90° crossing of arg T.
    pub phase90_hz: Option<f64>,
    /// The largest |T| and its frequency.
    pub peak_db: Option<f64>,
    pub peak_hz: Option<f64>,
    /// |T| at the lowest measured frequency.
    pub dc_gain_db: Option<f64>,
    /// Where |G|·2πf (the plant's velocity response) peaks: its resonance, if inside the band.
    pub plant_resonance_hz: Option<f64>,
    /// |U/X_d| at the bandwidth (null when the bandwidth is outside the band): the effort of
    /// tracking that fast.
    pub effort_db_at_bandwidth: Option<f64>,
    /// The same from the model.
    pub model_bandwidth_hz: Option<f64>,
    pub model_phase90_hz: Option<f64>,
    pub model_peak_db: Option<f64>,
    pub model_plant_resonance_hz: Option<f64>,
}

/// Everything `hil freqresp` writes.
#[derive(Debug, Clone, Serialize)]
pub struct Result {
    pub excitation: Excitation,
    pub mode: String,
    pub from_hz: f64,
    pub to_hz: f64,
    pub amplitude_mm: f64,
    pub max_valve_fraction: f64,
    pub envelope_fraction: f64,
    /// ω_h/2π of the true plant at mid-stroke.
    pub hydraulic_natural_frequency_hz: f64,
    pub points: Vec<Row>,
    pub figures: Vec<Figures>,
    /// The model on a fine grid, per controller: (frequency, T, U/X_d, G) in dB and degrees.
    #[serde(skip)]
    pub model_lines: Vec<(String, Vec<[f64; 7]>)>,
    pub base_scenario: String,
}

/// Where the piecewise-linear (in log f) `y(f)` first falls through `level`.
fn crossing(pts: &[(f64, f64)], level: f64) -> Option<f64> {
    pts.windows(2).find(|w| w[0].1 > level && w[1].1 <= level).map(|w| {
        let (l0, l1) = (w[0].0.ln(), w[1].0.ln());
        (l0 + (level - w[0].1) / (w[1].1 - w[0].1) * (l1 - l0)).exp()
    })
}

/// Phases unwrapped along frequency (no jump over 180° between neighbours).
fn unwrap(mut pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    for i in 1..pts.len() {
        while pts[i].1 - pts[i - 1].1 > 180.0 {
            pts[i].1 -= 360.0;
        }
        while pts[i].1 - pts[i - 1].1 < -180.0 {
            pts[i].1 += 360.0;
        }
    }
    pts
}

fn peak(pts: &[(f64, f64)]) -> Option<(f64, f64)> {
    pts.iter().copied().max_by(|a, b| a.1.total_cmp(&b.1))
}

/// The resonance of a plant curve |G| in dB: the peak of |G|·2πf, if it is not at an end.
fn resonance(pts: &[(f64, f64)]) -> Option<f64> {
    let v: Vec<(f64, f64)> =
        pts.iter().map(|&(f, g)| (f, g + 20.0 * (2.0 * std::f64::consts::PI * f).log10())).collect();
    let (i, _) = v.iter().enumerate().max_by(|a, b| a.1 .1.total_cmp(&b.1 .1))?;
    (i > 0 && i + 1 < v.len()).then_some(v[i].0)
}

/// The figures of one curve set (T with its phase, |U/X_d|, |G|, all in dB over f).
struct Curves {
    bandwidth: Option<f64>,
    phase90: Option<f64>,
    peak: Option<(f64, f64)>,
    dc: Option<f64>,
    resonance: Option<f64>,
    effort: Option<f64>,
}

fn figures(t: &[(f64, f64, f64)], u: &[(f64, f64)], g: &[(f64, f64)]) -> Curves {
    let gains: Vec<(f64, f64)> = t.iter().map(|p| (p.0, p.1)).collect();
    let phases = unwrap(t.iter().map(|p| (p.0, p.2)).collect());
    let bw = crossing(&gains, -3.0);
    let p90 = crossing(&phases, -90.0);
    let pk = peak(&gains);
    let dc = gains.first().map(|p| p.1);
    let res = resonance(g);
    // at the bandwidth only: with the bandwidth outside the band, so is the figure (null, as
    // every figure of the band's edge; the top of the band is no bandwidth)
    let effort = bw.and_then(|f| {
        let lf = f.ln();
        u.windows(2)
            .find(|w| w[0].0.ln() <= lf && lf <= w[1].0.ln())
            .map(|w| {
                let s = (lf - w[0].0.ln()) / (w[1].0.ln() - w[0].0.ln()).max(1e-300);
                w[0].1 + s * (w[1].1 - w[0].1)
            })
            .or(u.last().map(|p| p.1))
    });
    Curves { bandwidth: bw, phase90: p90, peak: pk, dc, resonance: res, effort }
}

impl Result {
    /// The result of a finished sweep.
    pub fn new(base: &Scenario, scenarios: &[Scenario], points: &[Point], a: &Args) -> Self {
        let mut rows = Vec::new();
        let mut figs = Vec::new();
        let mut lines = Vec::new();
        for (ci, s) in scenarios.iter().enumerate() {
            let kind = s.controller.kind.key().to_string();
            let mine: Vec<&Point> = points.iter().filter(|p| p.controller == ci).collect();
            for p in &mine {
                let f = p.measured.as_ref().map_or(p.frequency_hz, |m| m.frequency_hz);
                let m = model(s, f).ok();
                for q in Quantity::ALL {
                    let est = p.measured.as_ref().and_then(|m| m.estimates.iter().find(|e| e.quantity == q));
                    let mv = m.as_ref().map(|m| q.of_model(m));
                    let (g, ph) = (est.map(|e| gain_db(e.value)), est.map(|e| phase_deg(e.value)));
                    let (mg, mp) = (mv.map(gain_db), mv.map(phase_deg));
                    let wrap = |d: f64| (d + 180.0).rem_euclid(360.0) - 180.0;
                    rows.push(Row {
                        controller: kind.clone(),
                        quantity: q.key(),
                        frequency_hz: f,
                        asked_frequency_hz: p.frequency_hz,
                        amplitude_mm: p.amplitude_m * 1e3,
                        amplitude_cut: p
                            .cut
                            .map(|c| format!("{c} (model)"))
                            .or_else(|| (p.attempts > 1).then(|| "halved on a rerun".to_string())),
                        attempts: p.attempts,
                        gain_db: g,
                        phase_deg: ph,
                        coherence: est.map(|e| e.coherence),
                        distortion: est.and_then(|e| e.distortion),
                        model_gain_db: mg,
                        model_phase_deg: mp,
                        diff_db: g.zip(mg).map(|(a, b)| a - b),
                        diff_deg: ph.zip(mp).map(|(a, b)| wrap(a - b)),
                        peak_u_v: p.measured.as_ref().map(|m| m.peaks.u_v),
                        peak_velocity_m_per_s: p.measured.as_ref().map(|m| m.peaks.velocity_m_per_s),
                        status: p.unmeasured.clone().unwrap_or_else(|| "measured".into()),
                        run: p.measured.as_ref().map(|m| m.run.clone()),
                    });
                }
            }
            let pick = |q: Quantity| -> Vec<&Row> {
                let mut v: Vec<&Row> = rows
                    .iter()
                    .filter(|r| r.controller == kind && r.quantity == q.key() && r.gain_db.is_some())
                    .collect();
                v.sort_by(|x, y| x.frequency_hz.total_cmp(&y.frequency_hz));
                v
            };
            let t: Vec<(f64, f64, f64)> = pick(Quantity::ClosedLoop)
                .iter()
                .map(|r| (r.frequency_hz, r.gain_db.unwrap(), r.phase_deg.unwrap()))
                .collect();
            let u: Vec<(f64, f64)> =
                pick(Quantity::Effort).iter().map(|r| (r.frequency_hz, r.gain_db.unwrap())).collect();
            let g: Vec<(f64, f64)> =
                pick(Quantity::Plant).iter().map(|r| (r.frequency_hz, r.gain_db.unwrap())).collect();
            let c = figures(&t, &u, &g);
            // the model on a fine grid
            let grid = log_spaced(a.from, a.to, 240);
            let line: Vec<[f64; 7]> = grid
                .iter()
                .filter_map(|&f| {
                    model(s, f).ok().map(|m| {
                        [
                            f,
                            gain_db(m.closed_loop),
                            phase_deg(m.closed_loop),
                            gain_db(m.effort),
                            phase_deg(m.effort),
                            gain_db(m.plant),
                            phase_deg(m.plant),
                        ]
                    })
                })
                .collect();
            let mt: Vec<(f64, f64, f64)> = line.iter().map(|l| (l[0], l[1], l[2])).collect();
            let mu: Vec<(f64, f64)> = line.iter().map(|l| (l[0], l[3])).collect();
            let mg: Vec<(f64, f64)> = line.iter().map(|l| (l[0], l[5])).collect();
            let m = figures(&mt, &mu, &mg);
            figs.push(Figures {
                controller: kind.clone(),
                bandwidth_hz: c.bandwidth,
                phase90_hz: c.phase90,
                peak_db: c.peak.map(|p| p.1),
                peak_hz: c.peak.map(|p| p.0),
                dc_gain_db: c.dc,
                plant_resonance_hz: c.resonance,
                effort_db_at_bandwidth: c.effort,
                model_bandwidth_hz: m.bandwidth,
                model_phase90_hz: m.phase90,
                model_peak_db: m.peak.map(|p| p.1),
                model_plant_resonance_hz: m.resonance,
            });
            lines.push((kind, line));
        }
        Result {
            excitation: a.excitation,
            mode: base.run.mode.as_str().to_string(),
            from_hz: a.from,
            to_hz: a.to,
            amplitude_mm: a.amplitude_mm,
            max_valve_fraction: a.max_valve_fraction,
            envelope_fraction: a.envelope_fraction,
            hydraulic_natural_frequency_hz: hydraulic_natural_frequency_hz(base),
            points: rows,
            figures: figs,
            model_lines: lines,
            base_scenario: base.to_toml(),
        }
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".into(), |x| format!("{x:.digits$}"))
}

/// The figures table on stdout.
pub fn print(r: &Result) {
    println!(
        "{:<6} {:>10} {:>10} {:>9} {:>9} {:>9} {:>11} {:>11}   (model: bandwidth, −90°)",
        "law", "−3 dB Hz", "−90° Hz", "peak dB", "at Hz", "dc dB", "effort dB", "plant res Hz"
    );
    for f in &r.figures {
        println!(
            "{:<6} {:>10} {:>10} {:>9} {:>9} {:>9} {:>11} {:>11}   ({}, {})",
            f.controller,
            opt(f.bandwidth_hz, 2),
            opt(f.phase90_hz, 2),
            opt(f.peak_db, 3),
            opt(f.peak_hz, 2),
            opt(f.dc_gain_db, 3),
            opt(f.effort_db_at_bandwidth, 1),
            opt(f.plant_resonance_hz, 1),
            opt(f.model_bandwidth_hz, 2),
            opt(f.model_phase90_hz, 2)
        );
    }
    println!(
        "hydraulic natural frequency at mid-stroke (Table 1, true plant): {:.1} Hz",
        r.hydraulic_natural_frequency_hz
    );
    let unmeasured: Vec<&Row> =
        r.points.iter().filter(|p| p.quantity == "closed_loop" && p.status != "measured").collect();
    for p in &unmeasured {
        println!("not measured: {} at {:.3} Hz: {}", p.controller, p.asked_frequency_hz, p.status);
    }
}

/// Writes freqresp.json, freqresp.csv and report.html into `out`.
pub fn write(r: &Result, out: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
    let json = out.join("freqresp.json");
    hil_logger::write_atomically(&json, (serde_json::to_string_pretty(r)? + "\n").as_bytes())
        .with_context(|| json.display().to_string())?;
    let mut w = csv::Writer::from_writer(Vec::new());
    for row in &r.points {
        w.serialize(row)?;
    }
    let csv_path = out.join("freqresp.csv");
    hil_logger::write_atomically(&csv_path, &w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?)
        .with_context(|| csv_path.display().to_string())?;
    let html = out.join("report.html");
    hil_logger::write_atomically(&html, report(r)?.as_bytes()).with_context(|| html.display().to_string())?;
    println!("files: {}, {}, {}", json.display(), csv_path.display(), html.display());
    Ok(())
}

/// The Bode plots of one quantity: model lines (columns `gain`, `phase` of the fine grid)
/// and measured points.
fn bode(r: &Result, q: Quantity, title: &str, cols: Option<(usize, usize)>) -> anyhow::Result<String> {
    let mut mag_lines = Vec::new();
    let mut ph_lines = Vec::new();
    let mut mag_dots = Vec::new();
    let mut ph_dots = Vec::new();
    let mut coh = Vec::new();
    for (kind, line) in &r.model_lines {
        let rows: Vec<&Row> =
            r.points.iter().filter(|p| &p.controller == kind && p.quantity == q.key() && p.gain_db.is_some()).collect();
        if let Some((g, p)) = cols {
            mag_lines
                .push(Series { name: format!("{kind} model"), points: line.iter().map(|l| (l[0], l[g])).collect() });
            ph_lines.push(Series {
                name: format!("{kind} model"),
                points: unwrap(line.iter().map(|l| (l[0], l[p])).collect()),
            });
        }
        mag_dots.push(Series {
            name: format!("{kind} measured"),
            points: rows.iter().map(|r| (r.frequency_hz, r.gain_db.unwrap())).collect(),
        });
        ph_dots.push(Series {
            name: format!("{kind} measured"),
            points: unwrap(rows.iter().map(|r| (r.frequency_hz, r.phase_deg.unwrap())).collect()),
        });
        coh.push(Series {
            name: kind.clone(),
            points: rows.iter().map(|r| (r.frequency_hz, r.coherence.unwrap_or(f64::NAN))).collect(),
        });
    }
    let mut s = log_x_chart(&format!("{title}: magnitude"), "f [Hz]", "gain [dB]", &mag_lines, &mag_dots)?;
    s += &log_x_chart(&format!("{title}: phase"), "f [Hz]", "phase [°]", &ph_lines, &ph_dots)?;
    s += &log_x_chart(&format!("{title}: coherence of the measurement"), "f [Hz]", "coherence", &[], &coh)?;
    Ok(s)
}

fn report(r: &Result) -> anyhow::Result<String> {
    let mut body = format!(
        "<p>{} through the four processes ({} mode), {} … {} Hz, x_d amplitude {} mm (cut per point to keep the command within {} of the valve's range and {} of the safety envelope). \
Dots: measured by correlation over whole periods; lines: the linearised sampled loop at mid-stroke. \
Hydraulic natural frequency of the true plant at mid-stroke: <b>{:.1} Hz</b>.</p>",
        match r.excitation { Excitation::Sinestream => "Stepped sines", Excitation::Chirp => "A logarithmic chirp" },
        esc(&r.mode),
        r.from_hz,
        r.to_hz,
        r.amplitude_mm,
        r.max_valve_fraction,
        r.envelope_fraction,
        r.hydraulic_natural_frequency_hz
    );
    body += "<h2>Figures</h2><table><tr><th>controller</th><th>−3 dB [Hz]</th><th>−90° [Hz]</th><th>peak [dB] at [Hz]</th><th>low-frequency gain [dB]</th><th>|U/X_d| at the bandwidth [dB V/m]</th><th>plant resonance [Hz]</th><th>model: −3 dB, −90°, resonance [Hz]</th></tr>";
    for f in &r.figures {
        body += &format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{} at {}</td><td>{}</td><td>{}</td><td>{}</td><td>{}, {}, {}</td></tr>",
            esc(&f.controller),
            opt(f.bandwidth_hz, 2),
            opt(f.phase90_hz, 2),
            opt(f.peak_db, 3),
            opt(f.peak_hz, 2),
            opt(f.dc_gain_db, 3),
            opt(f.effort_db_at_bandwidth, 1),
            opt(f.plant_resonance_hz, 1),
            opt(f.model_bandwidth_hz, 2),
            opt(f.model_phase90_hz, 2),
            opt(f.model_plant_resonance_hz, 1)
        );
    }
    body += "</table><p>– : not inside the band measured.</p>";
    body += "<h2>Closed loop T = X/X_d</h2>";
    body += &bode(r, Quantity::ClosedLoop, "T = X/X_d", Some((1, 2)))?;
    body += "<h2>Plant G = X/U (indirect, from the closed loop)</h2>";
    body += &bode(r, Quantity::Plant, "G = X/U", Some((5, 6)))?;
    body += "<h2>Control effort U/X_d</h2>";
    body += &bode(r, Quantity::Effort, "U/X_d", Some((3, 4)))?;
    body += "<h2>Tracking error E/X_d (E = x − x_d)</h2>";
    body += &bode(r, Quantity::Error, "E/X_d", None)?;
    let unmeasured: Vec<&Row> =
        r.points.iter().filter(|p| p.quantity == "closed_loop" && p.status != "measured").collect();
    if !unmeasured.is_empty() {
        body += "<h2>Not measured</h2><ul>";
        for p in unmeasured {
            body += &format!("<li>{} at {:.3} Hz: {}</li>", esc(&p.controller), p.asked_frequency_hz, esc(&p.status));
        }
        body += "</ul>";
    }
    body += "<h2>Points</h2><table><tr><th>controller</th><th>f [Hz]</th><th>amplitude [mm]</th><th>|T| [dB]</th><th>∠T [°]</th><th>model [dB, °]</th><th>coherence</th><th>distortion</th></tr>";
    for p in r.points.iter().filter(|p| p.quantity == "closed_loop") {
        body += &format!(
            "<tr><td>{}</td><td>{:.3}</td><td>{:.4}{}</td><td>{}</td><td>{}</td><td>{}, {}</td><td>{}</td><td>{}</td></tr>",
            esc(&p.controller),
            p.frequency_hz,
            p.amplitude_mm,
            p.amplitude_cut.as_ref().map_or(String::new(), |c| format!(" ({})", esc(c))),
            opt(p.gain_db, 3),
            opt(p.phase_deg, 2),
            opt(p.model_gain_db, 3),
            opt(p.model_phase_deg, 2),
            opt(p.coherence, 4),
            opt(p.distortion, 4)
        );
    }
    body += "</table>";
    body += &format!("<h2>Base scenario</h2><pre>{}</pre>", esc(&r.base_scenario));
    Ok(page("Frequency response", &body))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_effort_is_given_at_the_bandwidth_only() {
        let u = [(1.0, 10.0), (10.0, 20.0), (100.0, 30.0)];
        let g = [(1.0, 0.0), (10.0, 0.0), (100.0, 0.0)];
        let falling = [(1.0, 0.0, 0.0), (10.0, -1.0, -10.0), (100.0, -6.0, -80.0)];
        let c = figures(&falling, &u, &g);
        let (bw, effort) = (c.bandwidth.unwrap(), c.effort.unwrap());
        assert!(10.0 < bw && bw < 100.0 && 20.0 < effort && effort < 30.0, "{bw} {effort}");
        // |T| never 3 dB down inside the band: no bandwidth, so no effort at it
        let flat = [(1.0, 0.0, 0.0), (10.0, -0.5, -10.0), (100.0, -1.0, -40.0)];
        let c = figures(&flat, &u, &g);
        assert_eq!((c.bandwidth, c.effort), (None, None));
    }
}
