//! Self-contained HTML reports with SVG figures (plotters' SVG backend; the DejaVu font is
//! compiled in for text layout, so nothing is read from the system or the network).
use std::path::Path;
use std::sync::Once;

use hil_logger::Summary;
use plotters::prelude::*;
use serde::Deserialize;

/// The columns of `ticks.csv` the figures use.
#[derive(Debug, Clone, Deserialize)]
pub struct TickRow {
    /// Run time.
    pub t_s: f64,
    /// Desired position.
    pub x_d_m: Option<f64>,
    /// True position.
    pub x_m: Option<f64>,
    /// Command.
    pub u_v: Option<f64>,
    /// Tracking error.
    pub z1_m: Option<f64>,
    /// Measured P1.
    pub p1_pa: Option<f64>,
    /// Measured P2.
    pub p2_pa: Option<f64>,
}

/// Reads `ticks.csv` of a run folder.
pub fn read_ticks(dir: &Path) -> Result<Vec<TickRow>, String> {
    let path = dir.join("ticks.csv");
    let mut r = csv::Reader::from_path(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    r.deserialize().map(|row| row.map_err(|e| format!("{}: {e}", path.display()))).collect()
}

/// One line of a figure.
pub struct Series {
    /// Legend text.
    pub name: String,
    /// (x, y) points.
    pub points: Vec<(f64, f64)>,
}

impl Series {
    /// A series from rows, with `y` in the figure's unit, skipping missing or non-finite values.
    pub fn from_rows(name: &str, rows: &[TickRow], y: impl Fn(&TickRow) -> Option<f64>) -> Self {
        let points = rows.iter().filter_map(|r| y(r).filter(|v| v.is_finite()).map(|v| (r.t_s, v))).collect();
        Series { name: name.into(), points: decimate(points, 1500) }
    }
}

/// Keeps the minimum and maximum of each of `buckets` equal slices, so peaks survive.
fn decimate(points: Vec<(f64, f64)>, buckets: usize) -> Vec<(f64, f64)> {
    if points.len() <= 2 * buckets {
        return points;
    }
    let per = points.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets);
    for chunk in points.chunks(per) {
        let (mut lo, mut hi) = (chunk[0], chunk[0]);
        for &p in chunk {
            if p.1 < lo.1 {
                lo = p;
            }
            if p.1 > hi.1 {
                hi = p;
            }
        }
        if lo.0 <= hi.0 {
            out.extend([lo, hi]);
        } else {
            out.extend([hi, lo]);
        }
    }
    out
}

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(90, 90, 90),
];

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

/// A line chart as an SVG string.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Result<String, String> {
    register_font();
    let all = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return Ok(format!("<p>{title}: no data</p>"));
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let pad = if y1 > y0 { 0.05 * (y1 - y0) } else { y0.abs().max(1e-9) * 0.1 };
    let (y0, y1) = (y0 - pad, y1 + pad);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 340)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| format!("{e:?}"))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| format!("{e:?}"))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 12))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| format!("{e:?}"))?;
        for (i, s) in series.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), color.stroke_width(1)))
                .map_err(|e| format!("{e:?}"))?
                .label(s.name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(|e| format!("{e:?}"))?;
        root.present().map_err(|e| format!("{e:?}"))?;
    }
    Ok(svg)
}

/// Escapes text for HTML.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// A complete page around `body`.
pub fn page(title: &str, body: &str) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title><style>\
body{{font-family:sans-serif;max-width:960px;margin:2em auto;color:#222}}\
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #bbb;padding:4px 8px;text-align:right}}\
th{{background:#f0f0f0}}td:first-child,th:first-child{{text-align:left}}.paper{{color:#777}}.rank{{color:#1f77b4;font-weight:bold}}\
figure{{margin:1em 0}}pre{{background:#f6f6f6;padding:8px;overflow:auto}}\
</style></head><body><h1>{t}</h1>\n{body}\n</body></html>\n",
        t = esc(title)
    )
}

/// The figures of one run: position tracking, tracking error, control input, pressures.
pub fn run_figures(rows: &[TickRow]) -> Result<String, String> {
    let mut html = String::new();
    html += &line_chart(
        "Position tracking",
        "t [s]",
        "position [mm]",
        &[
            Series::from_rows("desired x_d", rows, |r| r.x_d_m.map(|v| v * 1e3)),
            Series::from_rows("actual x", rows, |r| r.x_m.map(|v| v * 1e3)),
        ],
    )?;
    html += &line_chart(
        "Tracking error z1 = x_meas − x_d",
        "t [s]",
        "z1 [mm]",
        &[Series::from_rows("z1", rows, |r| r.z1_m.map(|v| v * 1e3))],
    )?;
    html += &line_chart("Control input", "t [s]", "u [V]", &[Series::from_rows("u", rows, |r| r.u_v)])?;
    html += &line_chart(
        "Measured chamber pressures",
        "t [s]",
        "pressure [MPa]",
        &[
            Series::from_rows("P1", rows, |r| r.p1_pa.map(|v| v * 1e-6)),
            Series::from_rows("P2", rows, |r| r.p2_pa.map(|v| v * 1e-6)),
        ],
    )?;
    Ok(html)
}

/// `report.html` of a single run.
pub fn write_run_report(dir: &Path, summary: &Summary, scenario_toml: &str) -> Result<(), String> {
    let rows = read_ticks(dir)?;
    let f = |v: Option<f64>| v.map_or("–".into(), |v| format!("{v:.5}"));
    let t = &summary.tracking;
    let mut body = format!(
        "<p>mode {} · {} ticks · end: {}</p><table><tr><th>window</th><th>ME [mm]</th><th>μ [mm]</th><th>σ [mm]</th></tr>\
<tr><td>last {} s</td><td>{}</td><td>{}</td><td>{}</td></tr></table>",
        esc(&summary.mode),
        summary.ticks,
        esc(&summary.end_reason),
        f(Some(t.window_s)),
        f(t.me_mm),
        f(t.mu_mm),
        f(t.sigma_mm)
    );
    body += &run_figures(&rows)?;
    body += &format!("<h2>Scenario</h2><pre>{}</pre>", esc(scenario_toml));
    std::fs::write(dir.join("report.html"), page(&format!("HIL run: {}", summary.scenario), &body))
        .map_err(|e| format!("report.html: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_the_extremes() {
        let pts: Vec<(f64, f64)> =
            (0..100_000).map(|i| (i as f64, if i == 54_321 { 9.0 } else { (i as f64 * 0.01).sin() })).collect();
        let d = decimate(pts, 1000);
        assert!(d.len() <= 2000);
        assert!(d.iter().any(|p| p.1 == 9.0));
        assert!(d.windows(2).all(|w| w[0].0 <= w[1].0));
    }

    #[test]
    fn charts_are_svg_with_text() {
        let s = Series { name: "a<b".into(), points: vec![(0.0, 1.0), (1.0, 2.0)] };
        let svg = line_chart("T", "x", "y", &[s]).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.contains("<text") && svg.contains("polyline"),
            "{}",
            &svg[..200.min(svg.len())]
        );
    }
}
