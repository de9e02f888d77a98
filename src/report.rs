//! Self-contained HTML reports with SVG figures (plotters' SVG backend; the DejaVu font is
//! compiled in for text layout, so nothing is read from the system or the network).
use std::path::{Path, PathBuf};
use std::sync::Once;

use hil_logger::Summary;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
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

/// What can keep a run's report from being written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// `ticks.csv` cannot be opened, or a line of it (not the last) does not parse.
    #[error("{}", path.display())]
    Ticks {
        /// The file.
        path: PathBuf,
        /// What the CSV reader said.
        #[source]
        source: csv::Error,
    },
    /// A figure cannot be drawn.
    #[error(transparent)]
    Chart(#[from] ChartError),
    /// `report.html` cannot be written.
    #[error("report.html")]
    Write(#[source] std::io::Error),
}

/// Reads `ticks.csv` of a run folder. A torn last line (the logger killed in the middle of
/// a write) is left out; a malformed line anywhere else is an error.
pub fn read_ticks(dir: &Path) -> Result<Vec<TickRow>, ReportError> {
    let path = dir.join("ticks.csv");
    let mut r = csv::Reader::from_path(&path).map_err(|source| ReportError::Ticks { path: path.clone(), source })?;
    let mut rows: Vec<Result<TickRow, csv::Error>> = r.deserialize().collect();
    if matches!(rows.last(), Some(Err(_))) {
        rows.pop();
    }
    rows.into_iter().map(|row| row.map_err(|source| ReportError::Ticks { path: path.clone(), source })).collect()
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
pub fn decimate(points: Vec<(f64, f64)>, buckets: usize) -> Vec<(f64, f64)> {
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

/// The size of every figure in pixels.
const FIGURE_SIZE: (u32, u32) = (900, 340);

/// What drawing a figure can fail with: plotters' error behind the figure's title.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw the figure '{title}'")]
pub struct ChartError {
    /// The figure's title.
    pub title: String,
    /// What plotters reported.
    #[source]
    pub source: DrawingAreaErrorKind<std::io::Error>,
}

/// The result of a drawing step of a figure.
type Drawn = Result<(), DrawingAreaErrorKind<std::io::Error>>;

/// The plotting area of a figure, both axes in f64 (linear or log).
type Chart<'a, 'b, X, Y> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<X, Y>>;

/// The axis texts of a figure.
struct Axes<'a> {
    /// Description of the x axis.
    x: &'a str,
    /// Description of the y axis.
    y: &'a str,
    /// How the y axis labels its ticks (default: plotters' own).
    y_labels: Option<&'a dyn Fn(&f64) -> String>,
}

/// One figure as an SVG string: the frame every figure shares (white background, title,
/// margins, label areas, light mesh, legend at the upper right) around what `draw` puts on
/// the plotting area spanned by `x_spec` × `y_spec`.
fn svg_chart<XS, YS>(
    title: &str,
    x_spec: XS,
    y_spec: YS,
    axes: Axes<'_>,
    draw: impl FnOnce(&mut Chart<'_, '_, XS::CoordDescType, YS::CoordDescType>) -> Drawn,
) -> Result<String, ChartError>
where
    XS: AsRangedCoord<Value = f64>,
    YS: AsRangedCoord<Value = f64>,
    XS::CoordDescType: ValueFormatter<f64>,
    YS::CoordDescType: ValueFormatter<f64>,
{
    register_font();
    let mut svg = String::new();
    let drawn = (|| -> Drawn {
        let root = SVGBackend::with_string(&mut svg, FIGURE_SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x_spec, y_spec)?;
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(axes.x).y_desc(axes.y);
        if let Some(f) = axes.y_labels {
            mesh.y_label_formatter(f);
        }
        mesh.label_style(("sans-serif", 12)).light_line_style(RGBColor(235, 235, 235)).draw()?;
        draw(&mut chart)?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()?;
        root.present()
    })();
    drawn.map_err(|source| ChartError { title: title.into(), source })?;
    Ok(svg)
}

/// Draws `points` as a line of `color` with its legend entry `name`.
fn draw_line<X, Y>(
    chart: &mut Chart<'_, '_, X, Y>,
    name: &str,
    points: impl IntoIterator<Item = (f64, f64)>,
    color: RGBColor,
) -> Drawn
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    chart
        .draw_series(LineSeries::new(points, color.stroke_width(1)))?
        .label(name.to_string())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    Ok(())
}

/// A line chart as an SVG string.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Result<String, ChartError> {
    line_chart_marked(title, x_label, y_label, series, &[])
}

/// [`line_chart`] with a vertical grey line at each of `markers_x` (the run's parameter
/// changes), so "before / after" reads off every figure.
pub fn line_chart_marked(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    markers_x: &[f64],
) -> Result<String, ChartError> {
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
    let axes = Axes { x: x_label, y: y_label, y_labels: None };
    svg_chart(title, x0..x1, y0..y1, axes, |chart| {
        for (i, s) in series.iter().enumerate() {
            draw_line(chart, &s.name, s.points.iter().copied(), COLORS[i % COLORS.len()])?;
        }
        for (i, &x) in markers_x.iter().enumerate() {
            let grey = RGBColor(140, 140, 140);
            let line = chart.draw_series(LineSeries::new([(x, y0), (x, y1)], grey.stroke_width(1)))?;
            if i == 0 {
                line.label("parameter change").legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], grey));
            }
        }
        Ok(())
    })
}

/// Points of the exceedance curve P(X > x) of `values` (x > 0 only, as a log axis needs):
/// about 600 points spread over the distribution plus every one of the 300 largest values,
/// so the tail is exact.
pub fn exceedance_points(values: &[f64]) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let step = (n / 600).max(1);
    (0..n)
        .filter(|&i| i % step == 0 || i + 300 >= n)
        .map(|i| (v[i], (n - i) as f64 / n as f64))
        .filter(|p| p.0 > 0.0)
        .collect()
}

/// A log-log chart of exceedance curves: x (µs) on a log axis so the region below 200 µs is
/// as readable as the tail, P(X > x) on a log axis down to 1/N.
pub fn exceedance_chart(title: &str, x_label: &str, series: &[(&str, &[f64])]) -> Result<String, ChartError> {
    let curves: Vec<(String, Vec<(f64, f64)>)> =
        series.iter().map(|(n, v)| (n.to_string(), exceedance_points(v))).filter(|c| !c.1.is_empty()).collect();
    let pts = curves.iter().flat_map(|c| c.1.iter());
    let (mut x0, mut x1, mut y0) = (f64::INFINITY, f64::NEG_INFINITY, 1.0f64);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
    }
    if !x0.is_finite() {
        return Ok(format!("<p>{}: no data</p>", esc(title)));
    }
    let (x0, x1) = (x0 / 1.3, (x1 * 1.3).max(x0 * 2.0));
    let powers = |y: &f64| format!("{y:.0e}");
    let axes = Axes { x: x_label, y: "P(X > x)", y_labels: Some(&powers) };
    svg_chart(title, (x0..x1).log_scale(), (y0 / 2.0..1.5).log_scale(), axes, |chart| {
        for (i, (name, points)) in curves.iter().enumerate() {
            draw_line(chart, name, points.iter().copied(), COLORS[i % COLORS.len()])?;
        }
        Ok(())
    })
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
pub fn run_figures(rows: &[TickRow], markers_x: &[f64]) -> Result<String, ChartError> {
    let line_chart =
        |title: &str, x: &str, y: &str, series: &[Series]| line_chart_marked(title, x, y, series, markers_x);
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

/// The timing columns of `ticks.csv` (absent in records from before they existed).
#[derive(Debug, Clone, Deserialize)]
struct TimingRow {
    tick: u64,
    t_s: f64,
    #[serde(default)]
    deadline_miss: u8,
    #[serde(default)]
    wake_lateness_us: Option<f64>,
    #[serde(default)]
    loop_latency_us: Option<f64>,
    #[serde(default)]
    controller_compute_us: Option<f64>,
    #[serde(default)]
    period_error_us: Option<f64>,
    #[serde(default)]
    stage_sensor_to_controller_us: Option<f64>,
    #[serde(default)]
    stage_controller_us: Option<f64>,
    #[serde(default)]
    stage_command_to_plant_us: Option<f64>,
    #[serde(default)]
    plant_compute_us: Option<f64>,
}

/// Misses separated by at most this many ticks belong to one burst.
pub const BURST_GAP_TICKS: u64 = 20;

/// How the deadline misses of a run are spread over it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Bursts {
    /// Bursts (groups of misses at most [`BURST_GAP_TICKS`] apart).
    pub bursts: u64,
    /// Misses in the largest burst.
    pub largest: u64,
    /// Misses in bursts of three or more.
    pub clustered: u64,
}

impl Bursts {
    /// Groups the ticks of the misses (increasing).
    pub fn of(miss_ticks: &[u64]) -> Self {
        let mut b = Bursts::default();
        let mut size = 0u64;
        let close = |size: u64, b: &mut Bursts| {
            if size > 0 {
                b.bursts += 1;
                b.largest = b.largest.max(size);
                if size >= 3 {
                    b.clustered += size;
                }
            }
        };
        for (i, &t) in miss_ticks.iter().enumerate() {
            if i > 0 && t - miss_ticks[i - 1] > BURST_GAP_TICKS {
                close(size, &mut b);
                size = 0;
            }
            size += 1;
        }
        close(size, &mut b);
        b
    }
}

type Bucket = (u64, (f64, f64), (f64, f64));

/// Values of the timing columns, one pass over the file, f32 each (a long soak fits).
#[derive(Default)]
struct TimingColumns {
    over_time: Vec<(f64, f64)>,
    /// The open pixel column: its id, the (t, value) of its minimum and of its maximum.
    bucket: Option<Bucket>,
    per_bucket: u64,
    miss_t: Vec<f64>,
    miss_ticks: Vec<u64>,
    cols: [Vec<f32>; 8],
    last: (u64, f64),
}

impl TimingColumns {
    fn add(&mut self, r: &TimingRow, realtime: bool) {
        self.last = (r.tick, r.t_s);
        let v = if realtime { r.wake_lateness_us } else { r.loop_latency_us };
        if let Some(v) = v.filter(|v| v.is_finite()) {
            let b = r.tick / self.per_bucket;
            match &mut self.bucket {
                Some((id, lo, hi)) if *id == b => {
                    if v < lo.1 {
                        *lo = (r.t_s, v);
                    }
                    if v > hi.1 {
                        *hi = (r.t_s, v);
                    }
                }
                _ => {
                    self.close_bucket();
                    self.bucket = Some((b, (r.t_s, v), (r.t_s, v)));
                }
            }
        }
        if r.deadline_miss != 0 && self.miss_ticks.len() < 1_000_000 {
            self.miss_ticks.push(r.tick);
            self.miss_t.push(r.t_s);
        }
        let vals = [
            r.wake_lateness_us,
            r.loop_latency_us,
            r.stage_sensor_to_controller_us,
            r.stage_controller_us,
            r.stage_command_to_plant_us,
            r.period_error_us.map(f64::abs),
            r.controller_compute_us,
            r.plant_compute_us,
        ];
        for (c, v) in self.cols.iter_mut().zip(vals) {
            if let Some(v) = v {
                c.push(v as f32);
            }
        }
    }

    fn close_bucket(&mut self) {
        if let Some((_, lo, hi)) = self.bucket.take() {
            if lo.0 <= hi.0 {
                self.over_time.extend([lo, hi]);
            } else {
                self.over_time.extend([hi, lo]);
            }
        }
    }

    fn col(&self, i: usize) -> Vec<f64> {
        self.cols[i].iter().map(|&v| v as f64).collect()
    }
}

/// A time chart on a log axis with every deadline miss marked as a red tick along the
/// bottom of the same time axis (clusters show as dense bands).
fn time_chart_with_misses(
    title: &str,
    y_label: &str,
    name: &str,
    points: &[(f64, f64)],
    miss_t: &[f64],
    t_end: f64,
) -> Result<String, ChartError> {
    let pos: Vec<(f64, f64)> = points.iter().map(|&(t, v)| (t, v.max(0.1))).collect();
    if pos.is_empty() && miss_t.is_empty() {
        return Ok(format!("<p>{}: no data</p>", esc(title)));
    }
    let y1 = pos.iter().map(|p| p.1).fold(1.0f64, f64::max) * 1.5;
    let y0 = (pos.iter().map(|p| p.1).fold(f64::INFINITY, f64::min) / 3.0).clamp(0.05, 1.0);
    let x1 = t_end.max(pos.last().map_or(0.0, |p| p.0)).max(1e-3);
    let axes = Axes { x: "t [s]", y: y_label, y_labels: None };
    svg_chart(title, 0.0..x1, (y0..y1).log_scale(), axes, |chart| {
        draw_line(chart, name, pos.iter().copied(), COLORS[0])?;
        let red = COLORS[1];
        // one mark per pixel column is enough to show where misses are
        let mut marks: Vec<f64> = miss_t.iter().map(|t| (t / x1 * 800.0).round() / 800.0 * x1).collect();
        marks.dedup();
        let top = y0 * (y1 / y0).powf(0.08);
        chart
            .draw_series(marks.iter().map(|&t| PathElement::new(vec![(t, y0), (t, top)], red.stroke_width(1))))?
            .label(format!("deadline miss ({})", miss_t.len()))
            .legend(move |(x, y)| PathElement::new(vec![(x + 9, y - 6), (x + 9, y + 6)], red.stroke_width(2)));
        Ok(())
    })
}

/// The timing section of a run's report, from the summary and one pass over `ticks.csv`.
pub fn timing_section(dir: &Path, summary: &Summary) -> Result<String, ReportError> {
    let realtime = summary.mode == "realtime";
    let path = dir.join("ticks.csv");
    let mut r = csv::Reader::from_path(&path).map_err(|source| ReportError::Ticks { path: path.clone(), source })?;
    let mut c = TimingColumns { per_bucket: summary.ticks.div_ceil(1500).max(1), ..Default::default() };
    for row in r.deserialize::<TimingRow>() {
        match row {
            Ok(row) => c.add(&row, realtime),
            Err(_) => break, // a torn last line of a partial record
        }
    }
    c.close_bucket();
    let tm = &summary.timing;
    let b = Bursts::of(&c.miss_ticks);
    let spread = match (tm.deadline_misses, b.bursts) {
        (0, _) => "no deadline miss".to_string(),
        (n, k) if b.clustered * 2 >= n => format!(
            "misses cluster: {} of {n} are in bursts of 3 or more (host stalls); {k} bursts, the largest {} misses",
            b.clustered, b.largest
        ),
        (n, k) => format!("misses are spread: {k} bursts for {n} misses, the largest {}", b.largest),
    };
    let mut html = format!(
        "<h2>Timing</h2><table><tr><th>deadline misses</th><th>longest run</th><th>plant late</th><th>bursts (≤ {BURST_GAP_TICKS} ticks apart)</th><th>largest burst</th><th>samples lost</th><th>ticks/s</th></tr>\
<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr></table><p><b>{}</b></p>",
        tm.deadline_misses,
        tm.max_consecutive_misses,
        tm.misses_plant_late,
        b.bursts,
        b.largest,
        summary.samples.lost,
        tm.ticks_per_s.map_or("–".into(), |v| format!("{v:.0}")),
        esc(&spread)
    );
    html += "<table><tr><th>µs</th><th>p50</th><th>p99</th><th>p99.9</th><th>max</th><th>avg</th><th>count</th></tr>";
    let rows = tm.latency_rows();
    for (name, p) in rows {
        html += &format!("<tr><td>{}</td>", esc(name));
        match p {
            Some(p) => {
                for v in [p.p50, p.p99, p.p999, p.max, p.avg] {
                    html += &format!("<td>{v:.1}</td>");
                }
                html += &format!("<td>{}</td></tr>", p.count);
            }
            None => html += "<td colspan=\"6\">n/a</td></tr>",
        }
    }
    html += "</table>";
    // the planned end, so a record that stops early shows where
    let t_end = if c.last.0 > 0 { c.last.1 / c.last.0 as f64 * summary.ticks_planned as f64 } else { c.last.1 };
    let (title, label, name) = if realtime {
        (
            "Plant wake-up lateness over the run, deadline misses marked",
            "lateness [µs]",
            "wake-up lateness (min/max per pixel)",
        )
    } else {
        (
            "Loop latency over the run (lockstep: no wake-up clock), deadline misses marked",
            "latency [µs]",
            "loop latency (min/max per pixel)",
        )
    };
    html += &time_chart_with_misses(title, label, name, &c.over_time, &c.miss_t, t_end)?;
    html += &exceedance_chart(
        "Loop latency and its three stages (exceedance)",
        "latency [µs]",
        &[
            ("sensor → command (loop)", &c.col(1)),
            ("sensor → controller woke", &c.col(2)),
            ("controller woke → command", &c.col(3)),
            ("command → plant", &c.col(4)),
        ],
    )?;
    if realtime {
        html += &exceedance_chart(
            "Wake-up lateness and period error (exceedance)",
            "µs",
            &[("wake-up lateness", &c.col(0)), ("period error |Δ|", &c.col(5))],
        )?;
    }
    html += &exceedance_chart(
        "Compute per tick (exceedance)",
        "compute [µs]",
        &[("controller (control law)", &c.col(6)), ("plant (physics)", &c.col(7))],
    )?;
    Ok(html)
}

/// `report.html` of a single run.
pub fn write_run_report(dir: &Path, summary: &Summary, scenario_toml: &str) -> Result<(), ReportError> {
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
    let changes = param_changes(summary);
    let markers: Vec<f64> = changes.iter().filter_map(|(tick, _)| rows.get(*tick as usize).map(|r| r.t_s)).collect();
    body += &run_figures(&rows, &markers)?;
    if let Some(tuning) = &summary.tuning {
        body += "<h2>Parameter changes (params.csv)</h2><ul>";
        for (tick, what) in &changes {
            body += &format!("<li>tuned at tick {tick}: {}</li>", esc(what));
        }
        body += "</ul><table><tr><th>between changes</th><th>ME [mm]</th><th>μ [mm]</th><th>σ [mm]</th></tr>";
        for st in &tuning.stretches {
            let ix = st.indices;
            let late = if st.late { " (the change's answer came late: from here)" } else { "" };
            body += &format!(
                "<tr><td>ticks {}–{}{late}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                st.from_tick,
                st.to_tick,
                f(ix.map(|i| i.me_mm)),
                f(ix.map(|i| i.mu_mm)),
                f(ix.map(|i| i.sigma_mm))
            );
        }
        body += "</table>";
    }
    body += &timing_section(dir, summary)?;
    body += &format!("<h2>Scenario</h2><pre>{}</pre>", esc(scenario_toml));
    hil_logger::write_atomically(
        &dir.join("report.html"),
        page(&format!("HIL run: {}", summary.scenario), &body).as_bytes(),
    )
    .map_err(ReportError::Write)
}

/// The run's parameter changes (its summary's `tuning`, the same as its params.csv): tick
/// and "key old → new, …".
fn param_changes(summary: &Summary) -> Vec<(u64, String)> {
    let Some(t) = &summary.tuning else { return Vec::new() };
    t.changes
        .iter()
        .map(|c| {
            let what: Vec<String> = c.keys.iter().map(|k| format!("{} {} → {}", k.key, k.old, k.new)).collect();
            (c.tick, what.join(", "))
        })
        .collect()
}

/// A chart over a log-frequency axis (a Bode plot's half): `lines[i]` (the model) drawn as a
/// line and `dots[i]` (the measurement) as circles, both in colour i.
pub fn log_x_chart(
    title: &str,
    x_label: &str,
    y_label: &str,
    lines: &[Series],
    dots: &[Series],
) -> Result<String, ChartError> {
    let all = lines.iter().chain(dots).flat_map(|s| s.points.iter()).filter(|p| p.0 > 0.0 && p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in all {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !x0.is_finite() {
        return Ok(format!("<p>{}: no data</p>", esc(title)));
    }
    let (x0, x1) = (x0 / 1.1, (x1 * 1.1).max(x0 * 2.0));
    let pad = if y1 > y0 { 0.05 * (y1 - y0) } else { y0.abs().max(1.0) * 0.1 };
    let axes = Axes { x: x_label, y: y_label, y_labels: None };
    svg_chart(title, (x0..x1).log_scale(), (y0 - pad)..(y1 + pad), axes, |chart| {
        for (i, s) in lines.iter().enumerate() {
            draw_line(chart, &s.name, s.points.iter().copied(), COLORS[i % COLORS.len()])?;
        }
        for (i, s) in dots.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            chart
                .draw_series(s.points.iter().map(|&p| Circle::new(p, 3, color.filled())))?
                .label(s.name.clone())
                .legend(move |(x, y)| Circle::new((x + 9, y), 3, color.filled()));
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "tick,t_s,x_d_m,v_d_m_per_s,a_d_m_per_s2,j_d_m_per_s3,x_m,v_m_per_s,x_meas_m,v_meas_m_per_s,p1_pa,p2_pa,p1_true_pa,p2_true_pa,u_v,u_applied_v,z1_m,deadline_miss,sensor_status,command_status,plant_status,wake_lateness_us,loop_latency_us,controller_compute_us,period_error_us,stage_sensor_to_controller_us,stage_controller_us,stage_command_to_plant_us,plant_compute_us";
    const ROW0: &str = "0,0.0,0.0,0.0,0.16,-0.24000000000000002,0.0,0.0,0.0,0.0,5000000.0,5000000.0,5000000.0,5000000.0,0.014079613281052903,0.014079613281052903,0.0,0,1,0,0,51.616,79.589,0.252,,19.487,4.448,55.654,2.293";
    const ROW1: &str = "1,0.0005,1.9994976165430485e-8,0.00007996980933575594,0.159878856137974,-0.24457445639330905,4.160888987851044e-9,0.0000308731303471661,4.160888987851044e-9,0.0000308731303471661,5002566.106682679,4997433.893198878,5002566.106682679,4997433.893198878,0.0050922737340445895,0.0050922737340445895,-1.583408717757944e-8,0,1,0,0,40.116,52.122,0.286,-11.5,23.616,2.628,25.878,1.261";

    #[test]
    fn a_torn_last_line_is_left_out_and_a_torn_middle_one_is_an_error() {
        let dir = std::env::temp_dir().join(format!("hil-report-torn-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let torn = &ROW1[..ROW1.len() / 2];
        std::fs::write(dir.join("ticks.csv"), format!("{HEADER}\n{ROW0}\n{ROW1}\n{torn}")).unwrap();
        let rows = read_ticks(&dir).unwrap();
        assert_eq!(rows.len(), 2);
        std::fs::write(dir.join("ticks.csv"), format!("{HEADER}\n{ROW0}\n{torn}\n{ROW1}\n")).unwrap();
        let e = anyhow::Error::from(read_ticks(&dir).unwrap_err());
        assert!(format!("{e:#}").contains("ticks.csv: "), "{e:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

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
    fn bursts_tell_clustered_misses_from_spread_ones() {
        assert_eq!(Bursts::of(&[]), Bursts::default());
        // a stall: 5 misses within 20 ticks; then two lone ones
        let b = Bursts::of(&[100, 101, 102, 110, 120, 500, 900]);
        assert_eq!((b.bursts, b.largest, b.clustered), (3, 5, 5));
        let spread = Bursts::of(&[10, 100, 1000, 5000]);
        assert_eq!((spread.bursts, spread.largest, spread.clustered), (4, 1, 0));
    }

    #[test]
    fn exceedance_curves_keep_the_tail_and_positive_values_only() {
        let v: Vec<f64> = (0..100_000).map(|i| i as f64 / 10.0).collect();
        let p = exceedance_points(&v);
        assert!(p.len() < 1000 && p.iter().all(|&(x, y)| x > 0.0 && y > 0.0 && y <= 1.0));
        assert_eq!(p.last().unwrap(), &(9999.9, 1e-5), "the largest value at P = 1/N");
        let svg = exceedance_chart("E", "x [µs]", &[("a", &v)]).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("P(X &gt; x)"));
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
