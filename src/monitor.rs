//! `hil monitor --domain NAME`: a terminal dashboard of a running domain (started by the
//! launcher or by hand). It reads the logger's `hil/monitor` snapshots and the accepted
//! changes on `hil/params` — topics with safe overflow, published off the tick (every 100 ms,
//! and once per change), that no loop process waits on — and iceoryx2's node list, so
//! attaching it can neither slow a lockstep run nor cause a real-time miss. Its tuning form
//! and nudge keys send a change exactly as `hil tune` does ([`crate::tune::request`]), on a
//! thread of their own so the screen keeps refreshing while the answer is awaited.
use std::collections::VecDeque;
use std::ops::Range;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use hil_interfaces::monitor::{list_nodes, monitor_reader, Monitor, PHASE_FINISHED, PHASE_WAITING};
use hil_interfaces::{topic, Domain, EndReason, Inbox, TuneAck, PARAMS_HISTORY};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Cell, Gauge, Paragraph, Row, Sparkline, Table, Wrap};
use ratatui::Frame;

use crate::tune::Change;

/// Command line of `hil monitor`.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// The run's iceoryx2 domain (`hil domains` lists them).
    #[arg(long)]
    pub domain: String,
    /// Screen refresh period in ms.
    #[arg(long, default_value_t = 250)]
    pub refresh_ms: u64,
    /// Once the run has ended, show its end for this many seconds, then leave (any key
    /// leaves at once); 0: stay until `q`.
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    pub exit_after_end: f64,
}

/// What the screen shows.
#[derive(Default)]
struct View {
    domain: String,
    last: Option<Monitor>,
    received_at: Option<Instant>,
    /// (latency p99 µs, lateness p99 µs, |z1| max nm, misses in the last second) per snapshot.
    history: VecDeque<[u64; 4]>,
    /// The run's tick at each snapshot of `history`.
    history_ticks: VecDeque<u64>,
    nodes: Vec<(String, bool)>,
    attached: bool,
    tune: Tuning,
}

/// The tuning part: the run's gains, its accepted changes, the form and the change in flight.
#[derive(Default)]
struct Tuning {
    /// The running law's tunable keys (full) and their values now.
    gains: Vec<(String, f64)>,
    /// The logger whose run `gains` was read for (its scenario.toml and params.csv).
    gains_of: Option<u64>,
    /// Why `gains` is unknown.
    gains_error: Option<String>,
    /// The accepted changes seen on `hil/params`, in tick order.
    changes: Vec<TuneAck>,
    /// The form's line while it is open.
    form: Option<String>,
    /// The gain `+`/`-` scales (index into `gains`).
    selected: usize,
    /// Index into [`STEPS`].
    step: usize,
    /// The change sent and not answered yet: what, since when, where its answer comes.
    pending: Option<(String, Instant, mpsc::Receiver<Answer>)>,
    /// The last change's outcome, shown until the next action.
    outcome: Option<(String, Color)>,
}

/// What [`crate::tune::request`] returns.
type Answer = anyhow::Result<(String, Result<TuneAck, String>)>;

const HISTORY: usize = 240;
/// The factors `+` multiplies (and `-` divides) the selected gain by, `s` cycles them.
const STEPS: [f64; 4] = [1.10, 1.25, 1.01, 1.05];
/// How long the form waits for an answer: an `@TICK` far ahead is answered only when the run
/// reaches it (the screen keeps refreshing meanwhile).
const FORM_TIMEOUT_MS: u64 = 120_000;

fn fmt(v: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{v:.prec$}")
    } else {
        "-".into()
    }
}

/// A key without the `controller.` every gain starts with.
fn short(key: &str) -> &str {
    key.strip_prefix("controller.").unwrap_or(key)
}

/// The form's line `KEY=VALUE [KEY=VALUE …] [@TICK] [--force]` as a change; the error names
/// the word at fault.
fn parse_form(line: &str) -> anyhow::Result<Change> {
    let (mut set, mut at_tick, mut force) = (Vec::new(), None, false);
    for word in line.split_whitespace() {
        if let Some(t) = word.strip_prefix('@') {
            let k = t
                .parse::<u64>()
                .map_err(|_| crate::exit::invalid(format!("{word}: expected @TICK, a tick number (e.g. @120000)")))?;
            if at_tick.replace(k).is_some() {
                return Err(crate::exit::invalid(format!("{word}: one @TICK per change")));
            }
        } else if word == "--force" {
            force = true;
        } else {
            set.push(word.to_string());
        }
    }
    if set.is_empty() {
        return Err(crate::exit::invalid("no KEY=VALUE given (e.g. circ.k1=2000 @120000)"));
    }
    Ok(Change { entries: crate::tune::entries_of(&set)?, at_tick, force, scenario: None, timeout_ms: FORM_TIMEOUT_MS })
}

/// `value` scaled by `factor` (or divided, `up` false), to 4 significant digits: the numbers
/// an engineer types, and `+` then `-` returns to the start.
fn nudged(value: f64, factor: f64, up: bool) -> f64 {
    let v = if up { value * factor } else { value / factor };
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(3 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// The line an answer shows, and its colour.
fn outcome_of(answer: &Answer) -> (String, Color) {
    match answer {
        Ok((_, Ok(ack))) => {
            let what: Vec<String> = ack.changes().map(|(k, o, n)| format!("{} {o} → {n}", short(k))).collect();
            (format!("accepted from tick {}: {}", ack.effective_tick, what.join(", ")), Color::Green)
        }
        Ok((_, Err(why))) => (format!("refused by the controller: {why}"), Color::Red),
        Err(e) if crate::exit::status_of(e) == crate::exit::ExitStatus::Invalid => {
            (format!("refused: {e:#}"), Color::Red)
        }
        Err(e) => (format!("error: {e:#}"), Color::Red),
    }
}

/// The samples a plot `width` columns wide shows out of `len`: the latest.
fn window(len: usize, width: usize) -> Range<usize> {
    len.saturating_sub(width)..len
}

/// The columns of a plot of the samples `shown` (taken at the run's ticks `ticks`) that mark
/// a change from tick `k`: the first sample at or after `k`, if the sample before it was
/// before `k`. A change before the first sample, or after the last, has no column.
fn marker_columns(ticks: &[u64], shown: Range<usize>, changes: impl Iterator<Item = u64>) -> Vec<usize> {
    let mut cols: Vec<usize> = changes
        .filter_map(|k| {
            let i = ticks.partition_point(|&t| t < k);
            let inside = i < ticks.len() && (i > 0 || ticks[0] == k);
            (inside && shown.contains(&i)).then(|| i - shown.start)
        })
        .collect();
    cols.dedup();
    cols
}

impl View {
    fn take(&mut self, m: Monitor) {
        let h = |v: f64| if v.is_finite() { v.max(0.0).round() as u64 } else { 0 };
        self.history.push_back([h(m.latency_us[1]), h(m.lateness_us[1]), h(m.z1_abs_max_m * 1e9), m.recent_misses]);
        self.history_ticks.push_back(m.ticks);
        while self.history.len() > HISTORY {
            self.history.pop_front();
            self.history_ticks.pop_front();
        }
        self.last = Some(m);
        self.received_at = Some(Instant::now());
        if m.logger_pid != 0 && m.phase != PHASE_WAITING && self.tune.gains_of != Some(m.logger_pid) {
            self.read_gains(m.logger_pid);
        }
    }

    /// The run's gains and changes from its files, with every change seen since on top
    /// (newer than what the logger may have written yet).
    fn read_gains(&mut self, logger_pid: u64) {
        self.tune.gains_of = Some(logger_pid);
        for ack in crate::tune::recorded_changes(logger_pid).unwrap_or_default() {
            self.take_change(ack);
        }
        match crate::tune::gains_now(logger_pid) {
            Ok(g) => {
                self.tune.gains = g;
                self.tune.gains_error = None;
                for ack in self.tune.changes.clone() {
                    self.tune.apply(&ack);
                }
            }
            Err(e) => self.tune.gains_error = Some(format!("{e:#}")),
        }
        self.tune.selected = self.tune.selected.min(self.tune.gains.len().saturating_sub(1));
    }

    /// An accepted change from `hil/params` (its history repeats earlier ones).
    fn take_change(&mut self, ack: TuneAck) {
        let t = &mut self.tune;
        if ack.accepted != 1
            || t.changes.iter().any(|c| (c.request_id, c.effective_tick) == (ack.request_id, ack.effective_tick))
        {
            return;
        }
        let at = t.changes.partition_point(|c| c.effective_tick <= ack.effective_tick);
        t.changes.insert(at, ack);
        t.apply(&ack);
    }

    /// Sends `change` on a thread of its own; `what` is shown until it is answered.
    fn send(&mut self, what: String, change: Change) {
        let (tx, rx) = mpsc::channel();
        let domain = self.domain.clone();
        std::thread::spawn(move || {
            let _ = tx.send(crate::tune::request(&domain, &change));
        });
        self.tune.pending = Some((what, Instant::now(), rx));
        self.tune.outcome = None;
    }

    /// The answer of the change in flight, if it has come.
    fn poll_answer(&mut self) {
        let Some((_, _, rx)) = &self.tune.pending else { return };
        let answer = match rx.try_recv() {
            Ok(a) => a,
            Err(mpsc::TryRecvError::Empty) => return,
            Err(mpsc::TryRecvError::Disconnected) => Err(anyhow::anyhow!("the request ended without an answer")),
        };
        if let Ok((_, Ok(ack))) = &answer {
            self.take_change(*ack);
        }
        self.tune.outcome = Some(outcome_of(&answer));
        self.tune.pending = None;
    }

    /// A key pressed; `true`: leave the monitor.
    fn key(&mut self, k: KeyEvent, ended: bool) -> bool {
        let ctrl = k.modifiers.contains(KeyModifiers::CONTROL);
        if ctrl && k.code == KeyCode::Char('c') {
            return true;
        }
        if let Some(line) = &mut self.tune.form {
            // the form takes every key: q, +, - and the rest are text here
            match k.code {
                KeyCode::Esc => self.tune.form = None,
                // one change at a time: the line waits in the form for the previous answer
                KeyCode::Enter if self.tune.pending.is_none() => {
                    let line = std::mem::take(line);
                    self.tune.form = None;
                    self.submit(&line);
                }
                KeyCode::Backspace => {
                    line.pop();
                }
                KeyCode::Char('u') if ctrl => line.clear(),
                KeyCode::Char(c) if !ctrl => line.push(c),
                _ => {}
            }
            return false;
        }
        if ended {
            return true;
        }
        match k.code {
            KeyCode::Char('q') | KeyCode::Esc => return true,
            KeyCode::Char('t') => {
                self.tune.outcome = None;
                if let Some(pid) = self.last.map(|m| m.logger_pid).filter(|p| *p != 0) {
                    self.read_gains(pid);
                }
                self.tune.form = Some(String::new());
            }
            KeyCode::Up | KeyCode::Down if !self.tune.gains.is_empty() => {
                let n = self.tune.gains.len();
                let d = if k.code == KeyCode::Up { n - 1 } else { 1 };
                self.tune.selected = (self.tune.selected + d) % n;
            }
            KeyCode::Char('s') => self.tune.step = (self.tune.step + 1) % STEPS.len(),
            KeyCode::Char(c @ ('+' | '-')) => self.nudge(c == '+'),
            _ => {}
        }
        false
    }

    /// The form's line sent, or why not; nothing while a change is in flight (one at a time).
    fn submit(&mut self, line: &str) {
        if self.tune.pending.is_some() {
            return;
        }
        match parse_form(line) {
            Ok(change) => self.send(line.trim().to_string(), change),
            Err(e) => self.tune.outcome = Some(outcome_of(&Err(e))),
        }
    }

    /// The selected gain scaled by the step, sent as a change of its own.
    fn nudge(&mut self, up: bool) {
        let Some((key, value)) = self.tune.gains.get(self.tune.selected).cloned() else {
            self.tune.outcome = Some(("no gains known to nudge (t opens the form)".into(), Color::Red));
            return;
        };
        let new = nudged(value, STEPS[self.tune.step], up);
        self.submit(&format!("{key}={new}"));
    }

    fn status(&self, leaving_in: Option<f64>) -> (String, Color) {
        let Some(m) = &self.last else {
            return if self.attached {
                ("waiting for the logger's first snapshot".into(), Color::Yellow)
            } else {
                ("waiting for the domain".into(), Color::Yellow)
            };
        };
        let age = self.received_at.map_or(0.0, |t| t.elapsed().as_secs_f64());
        match m.phase {
            PHASE_FINISHED => {
                let reason = EndReason::from_wire(m.end_reason).map_or("unknown", EndReason::describe);
                let leave = match leaving_in {
                    Some(s) => format!("leaving in {:.0} s, or on any key", s.max(0.0).ceil()),
                    None => "any key leaves".into(),
                };
                (format!("END OF RUN: {reason}   ({leave})"), Color::Cyan)
            }
            _ if age > 2.0 => (format!("no snapshot for {age:.0} s (logger gone?)"), Color::Red),
            PHASE_WAITING => ("waiting for tick 0".into(), Color::Yellow),
            _ => ("RUNNING".into(), Color::Green),
        }
    }

    fn draw(&self, f: &mut Frame, leaving_in: Option<f64>) {
        let t = &self.tune;
        // two lines: the form and its hint, or an outcome (a refusal's reason may wrap)
        let form_rows = if t.form.is_some() || t.pending.is_some() || t.outcome.is_some() { 4 } else { 0 };
        let [head, gauge, body, tuning, spark, form, foot] = Layout::vertical([
            Constraint::Length(3),
            Constraint::Length(3),
            Constraint::Length(10),
            Constraint::Length(7),
            Constraint::Min(5),
            Constraint::Length(form_rows),
            Constraint::Length(1),
        ])
        .areas(f.area());
        let form = (form_rows > 0).then_some(form);
        let (status, color) = self.status(leaving_in);
        let m = self.last.unwrap_or(Monitor::empty());
        let mode = if self.last.is_none() {
            "-"
        } else if m.realtime == 1 {
            "realtime"
        } else {
            "lockstep"
        };
        let title = Line::from(vec![
            Span::styled(format!(" domain {} ", self.domain), Style::default().add_modifier(Modifier::BOLD)),
            Span::raw(format!(" mode {mode}  T {} µs  logger pid {} ", m.period_ns / 1000, m.logger_pid)),
        ]);
        f.render_widget(
            Paragraph::new(Span::styled(status, Style::default().fg(color).add_modifier(Modifier::BOLD)))
                .block(Block::default().borders(Borders::ALL).title(title)),
            head,
        );
        let t = m.period_ns as f64 * 1e-9;
        let ratio = if m.ticks_planned > 0 { (m.ticks as f64 / m.ticks_planned as f64).clamp(0.0, 1.0) } else { 0.0 };
        f.render_widget(
            Gauge::default()
                .block(Block::default().borders(Borders::ALL).title(" progress "))
                .gauge_style(Style::default().fg(Color::Blue))
                .ratio(ratio)
                .label(format!(
                    "tick {} / {}   {:.1} / {:.1} s",
                    m.ticks,
                    m.ticks_planned,
                    m.ticks as f64 * t,
                    m.ticks_planned as f64 * t
                )),
            gauge,
        );
        let [table, side] = Layout::horizontal([Constraint::Percentage(62), Constraint::Percentage(38)]).areas(body);
        let us = |v: [f64; 3]| [fmt(v[0], 1), fmt(v[1], 1), fmt(v[2], 1)];
        let row = |name: &str, v: [String; 3]| {
            Row::new(vec![
                Cell::from(name.to_string()),
                Cell::from(v[0].clone()),
                Cell::from(v[1].clone()),
                Cell::from(v[2].clone()),
            ])
        };
        let rows = vec![row("wake-up lateness µs", us(m.lateness_us)), row("loop latency µs", us(m.latency_us))];
        f.render_widget(
            Table::new(
                rows,
                [Constraint::Length(22), Constraint::Length(9), Constraint::Length(9), Constraint::Length(9)],
            )
            .header(
                Row::new(vec!["last second", "p50", "p99", "max"]).style(Style::default().add_modifier(Modifier::BOLD)),
            )
            .block(Block::default().borders(Borders::ALL).title(" timing ")),
            table,
        );
        let miss_style =
            if m.deadline_misses > 0 { Style::default().fg(Color::Red) } else { Style::default().fg(Color::Green) };
        let mut lines = vec![
            Line::from(format!("tick rate     {} Hz", fmt(m.tick_rate_hz, 0))),
            Line::styled(format!("misses        {} (last s {})", m.deadline_misses, m.recent_misses), miss_style),
            Line::from(format!("longest run   {}", m.max_consecutive_misses)),
            Line::from(format!("samples lost  {}", m.samples_lost)),
            Line::from(format!("z1 now        {} mm", fmt(m.z1_m * 1e3, 5))),
            Line::from(format!("|z1| max 1 s  {} mm", fmt(m.z1_abs_max_m * 1e3, 5))),
            Line::from(""),
        ];
        let procs: Vec<Span> = self
            .nodes
            .iter()
            .filter(|(n, _)| !crate::domains::OBSERVERS.contains(&n.as_str()))
            .map(|(n, alive)| {
                Span::styled(
                    format!("{n}{} ", if *alive { "" } else { "✗" }),
                    Style::default().fg(if *alive { Color::Green } else { Color::Red }),
                )
            })
            .collect();
        lines.push(Line::from(procs));
        f.render_widget(Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" run ")), side);
        self.draw_tuning(f, tuning);
        let [s1, s2, s3] = Layout::horizontal([Constraint::Ratio(1, 3); 3]).areas(spark);
        let ticks: Vec<u64> = self.history_ticks.iter().copied().collect();
        let last = |i: usize| self.history.back().map_or(0, |h| h[i]);
        for (area, i, name, color) in [
            (s1, 0, "latency p99 µs", Color::Magenta),
            (s2, 2, "|z1| max nm", Color::Blue),
            (s3, 3, "misses / s", Color::Red),
        ] {
            let block = Block::default().borders(Borders::ALL).title(format!(" {name}: {} ", last(i)));
            let inner = block.inner(area);
            f.render_widget(block, area);
            let [plot, marks] = Layout::vertical([Constraint::Min(1), Constraint::Length(1)]).areas(inner);
            let shown = window(self.history.len(), plot.width as usize);
            let data: Vec<u64> = self.history.range(shown.clone()).map(|h| h[i]).collect();
            f.render_widget(Sparkline::default().data(&data).style(Style::default().fg(color)), plot);
            let cols = marker_columns(&ticks, shown, self.tune.changes.iter().map(|c| c.effective_tick));
            draw_markers(f, plot, marks, &cols);
        }
        if let Some(area) = form {
            self.draw_form(f, area);
        }
        let age = self.received_at.map_or("-".into(), |t| format!("{:.1} s", t.elapsed().as_secs_f64()));
        let keys = if self.tune.form.is_some() {
            " Enter send   Esc cancel   Ctrl-U clear".to_string()
        } else {
            format!(" q quit   t tune   ↑↓ gain   +/- ×{}   s step", STEPS[self.tune.step])
        };
        f.render_widget(
            Paragraph::new(format!("{keys}   snapshot #{}  age {age}   reads hil/monitor, hil/params", m.sequence)),
            foot,
        );
    }

    /// The running law's gains (the selected one marked) and the latest changes, newest first.
    fn draw_tuning(&self, f: &mut Frame, area: Rect) {
        let [gains, changes] = Layout::horizontal([Constraint::Percentage(38), Constraint::Percentage(62)]).areas(area);
        let t = &self.tune;
        let w = t.gains.iter().map(|(k, _)| short(k).chars().count()).max().unwrap_or(0);
        let mut lines: Vec<Line> = t
            .gains
            .iter()
            .enumerate()
            .map(|(i, (k, v))| {
                let text = format!("{} {:<w$}  {v}", if i == t.selected { "▸" } else { " " }, short(k));
                if i == t.selected {
                    Line::styled(text, Style::default().add_modifier(Modifier::BOLD))
                } else {
                    Line::from(text)
                }
            })
            .collect();
        if let Some(e) = &t.gains_error {
            lines.push(Line::styled(format!("gains unknown: {e}"), Style::default().fg(Color::Yellow)));
        }
        f.render_widget(
            Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" gains now ")),
            gains,
        );
        let lines: Vec<Line> = t
            .changes
            .iter()
            .rev()
            .map(|c| {
                let what: Vec<String> = c.changes().map(|(k, o, n)| format!("{} {o} → {n}", short(k))).collect();
                Line::from(vec![
                    Span::styled(format!("▲ tick {} ", c.effective_tick), Style::default().fg(Color::Yellow)),
                    Span::raw(what.join(", ")),
                ])
            })
            .collect();
        f.render_widget(
            Paragraph::new(lines)
                .block(Block::default().borders(Borders::ALL).title(format!(" changes: {} ", t.changes.len()))),
            changes,
        );
    }

    /// The form (the line typed, the gains as a hint) or the change in flight, or its outcome.
    fn draw_form(&self, f: &mut Frame, area: Rect) {
        let t = &self.tune;
        let (title, lines) = if let Some(line) = &t.form {
            let hint: Vec<String> = t.gains.iter().map(|(k, v)| format!("{}={v}", short(k))).collect();
            let hint = if hint.is_empty() { "controller.<law>.<key>=VALUE".to_string() } else { hint.join(" ") };
            (
                if t.pending.is_some() {
                    " tune: waiting for the previous change's answer (one at a time) "
                } else {
                    " tune: KEY=VALUE [KEY=VALUE …] [@TICK] [--force] "
                },
                vec![
                    Line::from(vec![
                        Span::raw(format!("> {line}")),
                        Span::styled("█", Style::default().fg(Color::Gray)),
                    ]),
                    Line::styled(format!("now: {hint}"), Style::default().fg(Color::DarkGray)),
                ],
            )
        } else if let Some((what, since, _)) = &t.pending {
            let s = since.elapsed().as_secs_f64();
            let text = format!("sending {what} … {s:.1} s (one change at a time)");
            (" tune ", vec![Line::styled(text, Style::default().fg(Color::Yellow))])
        } else if let Some((text, color)) = &t.outcome {
            (" tune ", vec![Line::styled(text.clone(), Style::default().fg(*color))])
        } else {
            return;
        };
        f.render_widget(
            Paragraph::new(lines).wrap(Wrap { trim: false }).block(Block::default().borders(Borders::ALL).title(title)),
            area,
        );
    }
}

impl Tuning {
    /// The gains with an accepted change's new values.
    fn apply(&mut self, ack: &TuneAck) {
        for (k, _, new) in ack.changes() {
            if let Some(g) = self.gains.iter_mut().find(|(g, _)| g == k) {
                g.1 = new;
            }
        }
    }
}

/// A change's marker: a dotted line through the empty cells of its column in `plot` and `▲`
/// under it in `marks`.
fn draw_markers(f: &mut Frame, plot: Rect, marks: Rect, cols: &[usize]) {
    let buf = f.buffer_mut();
    for &c in cols {
        let x = plot.x + c as u16;
        if x >= plot.right() {
            continue;
        }
        for y in plot.top()..plot.bottom() {
            let cell = &mut buf[(x, y)];
            if cell.symbol() == " " {
                cell.set_symbol("┊").set_fg(Color::DarkGray);
            }
        }
        buf[(x, marks.y)].set_symbol("▲").set_fg(Color::Yellow);
    }
}

/// `hil monitor`. It leaves on `q`, Esc (the form closed) or Ctrl-C, on SIGINT, SIGTERM or SIGHUP, a few
/// seconds after the run's end (`--exit-after-end`), and at once when its terminal is gone
/// (hung up, or a write fails): it never outlives the terminal it draws on.
pub fn run(args: &Args) -> anyhow::Result<std::process::ExitCode> {
    hil_interfaces::validate_domain(&args.domain).map_err(|e| crate::exit::invalid(e.to_string()))?;
    if !(args.exit_after_end.is_finite() && args.exit_after_end >= 0.0) {
        return Err(crate::exit::invalid(format!(
            "--exit-after-end {}: expected seconds >= 0 (0: stay until q)",
            args.exit_after_end
        )));
    }
    // before ratatui takes the terminal: the signals only raise a flag, checked every turn
    let stop = hil_runtime::shutdown_flag();
    // the terminal crossterm reads: standard input when it is one, else /dev/tty
    // SAFETY: isatty only reads its argument.
    let input = if unsafe { libc::isatty(libc::STDIN_FILENO) } == 1 {
        None
    } else {
        Some(
            std::fs::File::open("/dev/tty")
                .map_err(|e| crate::exit::invalid(format!("no terminal to draw on: {e}")))?,
        )
    };
    let fd = input.as_ref().map_or(libc::STDIN_FILENO, std::os::fd::AsRawFd::as_raw_fd);
    let mut terminal = ratatui::init();
    let result = show(&mut terminal, args, &stop, fd);
    // on a terminal that is gone the writes fail at once (EIO) and change nothing
    ratatui::restore();
    match result {
        Ok(()) | Err(Leave::TerminalGone) => Ok(std::process::ExitCode::SUCCESS),
        Err(Leave::Error(e)) => Err(e),
    }
}

/// Why the dashboard stopped other than by its own choice.
enum Leave {
    /// The terminal hung up or refused a write.
    TerminalGone,
    /// Anything else.
    Error(anyhow::Error),
}

impl From<std::io::Error> for Leave {
    fn from(e: std::io::Error) -> Self {
        if terminal_gone(&e) {
            Leave::TerminalGone
        } else {
            Leave::Error(e.into())
        }
    }
}

/// The errors of a write to (or read from) a terminal that has been closed.
fn terminal_gone(e: &std::io::Error) -> bool {
    matches!(e.raw_os_error(), Some(libc::EIO | libc::ENXIO | libc::EBADF | libc::EPIPE))
        || e.kind() == std::io::ErrorKind::BrokenPipe
}

/// What the terminal's input says within `timeout`.
#[derive(Debug, PartialEq, Eq)]
enum Input {
    /// Bytes to read.
    Ready,
    /// Nothing (the time-out, or a signal).
    Idle,
    /// Hung up, or no longer a terminal.
    Gone,
}

/// Waits up to `timeout` for the terminal's input with poll(2) on `fd`, the one crossterm
/// reads (standard input, or `/dev/tty`). crossterm's own wait reads a hung-up terminal's end of file in a busy
/// loop for ever, so it is asked only once this says there is something to read.
fn wait_input(fd: libc::c_int, timeout: Duration) -> Input {
    let mut fd = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
    let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
    // SAFETY: one valid pollfd, its count 1.
    let n = unsafe { libc::poll(&mut fd, 1, ms) };
    if n < 0 {
        let e = std::io::Error::last_os_error();
        return if e.kind() == std::io::ErrorKind::Interrupted { Input::Idle } else { Input::Gone };
    }
    if fd.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0 {
        return Input::Gone;
    }
    if fd.revents & libc::POLLIN != 0 {
        Input::Ready
    } else {
        Input::Idle
    }
}

fn show(
    terminal: &mut ratatui::DefaultTerminal,
    args: &Args,
    stop: &std::sync::atomic::AtomicBool,
    input_fd: libc::c_int,
) -> Result<(), Leave> {
    let mut view = View { domain: args.domain.clone(), ..View::default() };
    let mut port: Option<(Domain, Inbox<Monitor>)> = None;
    let mut params: Option<Inbox<TuneAck>> = None;
    let mut nodes_at = Instant::now() - Duration::from_secs(10);
    let mut ended_at: Option<Instant> = None;
    let refresh = Duration::from_millis(args.refresh_ms.clamp(20, 5000));
    let stay = Duration::from_secs_f64(args.exit_after_end);
    loop {
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            return Ok(());
        }
        if port.is_none() {
            port = Domain::open(&args.domain, "monitor", false)
                .ok()
                .and_then(|d| monitor_reader(&d, true).ok().map(|r| (d, r)));
            view.attached = port.is_some();
        }
        if let Some((d, r)) = &port {
            while let Ok(Some(m)) = r.next() {
                view.take(m);
            }
            if nodes_at.elapsed() > Duration::from_secs(1) {
                view.nodes = list_nodes(d).unwrap_or_default();
                nodes_at = Instant::now();
                params = params.or_else(|| params_reader(d));
            }
        }
        while let Some(Ok(Some(ack))) = params.as_ref().map(Inbox::next) {
            view.take_change(ack);
        }
        view.poll_answer();
        let ended = view.last.is_some_and(|m| m.phase == PHASE_FINISHED);
        let leaving_in = if ended && !stay.is_zero() {
            let at = *ended_at.get_or_insert_with(Instant::now);
            Some(stay.saturating_sub(at.elapsed()).as_secs_f64())
        } else {
            None
        };
        terminal.draw(|f| view.draw(f, leaving_in))?;
        if leaving_in.is_some_and(|s| s <= 0.0) {
            return Ok(());
        }
        match wait_input(input_fd, refresh) {
            Input::Gone => return Err(Leave::TerminalGone),
            Input::Idle => {}
            Input::Ready => {
                while event::poll(Duration::ZERO)? {
                    if let Event::Key(k) = event::read()? {
                        if k.kind != KeyEventKind::Release && view.key(k, ended) {
                            return Ok(());
                        }
                    }
                }
            }
        }
    }
}

/// A subscriber of the accepted changes (with their history), `None` while the domain has
/// none to give (retried once a second).
fn params_reader(d: &Domain) -> Option<Inbox<TuneAck>> {
    d.subscriber(&topic::PARAMS, PARAMS_HISTORY).ok()
}

/// A headless reader that does what `hil monitor` does to a domain — attach, read every
/// snapshot of `hil/monitor` and every change of `hil/params`, list the nodes once a
/// second — for `hil bench` to measure that a dashboard costs the loop nothing.
pub struct Headless {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    handle: std::thread::JoinHandle<u64>,
}

impl Headless {
    /// Attaches to `domain` (waiting for it to appear), refreshing every `refresh`.
    pub fn attach(domain: &str, refresh: Duration) -> Self {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let domain = domain.to_string();
        let handle = std::thread::spawn(move || {
            let mut port: Option<(Domain, Inbox<Monitor>)> = None;
            let mut params: Option<Inbox<TuneAck>> = None;
            let mut seen = 0;
            let mut nodes_at = Instant::now();
            while !flag.load(Ordering::SeqCst) {
                if port.is_none() {
                    port = Domain::open(&domain, "monitor", false)
                        .ok()
                        .and_then(|d| monitor_reader(&d, true).ok().map(|r| (d, r)));
                }
                if let Some((d, r)) = &port {
                    while let Ok(Some(_)) = r.next() {
                        seen += 1;
                    }
                    if nodes_at.elapsed() > Duration::from_secs(1) {
                        let _ = list_nodes(d);
                        nodes_at = Instant::now();
                        params = params.or_else(|| params_reader(d));
                    }
                }
                while let Some(Ok(Some(_))) = params.as_ref().map(Inbox::next) {}
                std::thread::sleep(refresh);
            }
            seen
        });
        Self { stop, handle }
    }

    /// Detaches; returns the snapshots read.
    pub fn detach(self) -> u64 {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        self.handle.join().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ack(tick: u64, id: u64, changes: &[(&str, f64, f64)]) -> TuneAck {
        let mut a = TuneAck { request_id: id, effective_tick: tick, accepted: 1, ..TuneAck::default() };
        a.count = changes.len() as u32;
        for (i, (k, o, n)) in changes.iter().enumerate() {
            (a.keys[i], a.old[i], a.new[i]) = (hil_interfaces::tune_key(k), *o, *n);
        }
        a
    }

    #[test]
    fn the_form_line_becomes_one_change_with_its_tick_and_errors_name_the_word() {
        let c = parse_form("  circ.k1=2200 controller.circ.k2=700 @120000 ").unwrap();
        assert_eq!(
            c.entries,
            vec![("controller.circ.k1".to_string(), 2200.0), ("controller.circ.k2".to_string(), 700.0)]
        );
        assert_eq!((c.at_tick, c.force, c.scenario, c.timeout_ms), (Some(120000), false, None, FORM_TIMEOUT_MS));
        let c = parse_form("trajectory.sine.amplitude_m=0.002 --force").unwrap();
        assert_eq!(c.entries, vec![("trajectory.sine.amplitude_m".to_string(), 0.002)]);
        assert_eq!((c.at_tick, c.force), (None, true));
        let err = |line: &str| {
            let e = parse_form(line).unwrap_err();
            assert_eq!(crate::exit::status_of(&e), crate::exit::ExitStatus::Invalid, "{line}: a refusal");
            format!("{e:#}")
        };
        assert_eq!(err("circ.k1=fast"), "controller.circ.k1: \"fast\" is not a number");
        assert!(err("controller.kind=pi").starts_with("controller.kind: not tunable while running"));
        assert_eq!(err("circ.k1"), "\"circ.k1\": expected KEY=VALUE");
        assert!(err("circ.k1=1 @soon").starts_with("@soon: expected @TICK"), "{}", err("circ.k1=1 @soon"));
        assert_eq!(err("circ.k1=1 @5 @6"), "@6: one @TICK per change");
        assert!(err("").starts_with("no KEY=VALUE given"));
        assert!(err("@5").starts_with("no KEY=VALUE given"));
    }

    #[test]
    fn a_nudge_scales_to_four_digits_and_back() {
        assert_eq!(nudged(1800.0, 1.10, true), 1980.0);
        assert_eq!(nudged(1980.0, 1.10, false), 1800.0);
        assert_eq!(nudged(600.0, 1.25, false), 480.0);
        assert_eq!(nudged(0.0123456, 1.01, true), 0.01247);
        assert_eq!(nudged(0.0, 1.10, true), 0.0);
        assert_eq!(nudged(-2.0, 1.05, true), -2.1);
    }

    #[test]
    fn a_plot_shows_the_latest_samples_and_a_change_at_the_first_sample_after_it() {
        assert_eq!(window(240, 38), 202..240);
        assert_eq!(window(10, 38), 0..10);
        // snapshots every 200 ticks from tick 1000
        let ticks: Vec<u64> = (0..10).map(|i| 1000 + 200 * i).collect();
        let all = window(ticks.len(), 38);
        // at a sample's tick, between two samples (two in one column: one marker), before
        // the first, at the first, past the last
        assert_eq!(marker_columns(&ticks, all.clone(), [1400, 1401, 1599, 999, 1000, 2801].into_iter()), vec![2, 3, 0]);
        // a narrower plot: the columns shift, a change left of it has none
        let shown = window(ticks.len(), 4);
        assert_eq!(shown, 6..10);
        assert_eq!(marker_columns(&ticks, shown, [1400, 2201, 2800].into_iter()), vec![1, 3]);
        // a run that waits at tick 0 for a while: a change at tick 0 marks the first sample
        assert_eq!(marker_columns(&[0, 0, 0, 50], 0..4, [0, 10].into_iter()), vec![0, 3]);
        assert_eq!(marker_columns(&[], 0..0, [5].into_iter()), Vec::<usize>::new());
    }

    #[test]
    fn changes_are_kept_once_in_tick_order_and_update_the_gains() {
        let mut v = View::default();
        v.tune.gains = vec![("controller.circ.k1".into(), 1800.0), ("controller.circ.k2".into(), 600.0)];
        let late = ack(9000, 2, &[("controller.circ.k1", 2200.0, 2400.0)]);
        let early = ack(5000, 1, &[("controller.circ.k1", 1800.0, 2200.0), ("controller.circ.k2", 600.0, 700.0)]);
        v.take_change(late);
        v.take_change(early);
        // hil/params' history repeats a change to a subscriber that connects again
        v.take_change(early);
        v.take_change(TuneAck::refused(3, "no"));
        let ticks: Vec<u64> = v.tune.changes.iter().map(|c| c.effective_tick).collect();
        assert_eq!(ticks, vec![5000, 9000]);
        // the later change's value holds, although it came first
        assert_eq!(v.tune.gains, vec![("controller.circ.k1".into(), 2200.0), ("controller.circ.k2".into(), 700.0)]);
        let mut t = Tuning { gains: vec![("controller.circ.k1".into(), 1800.0)], ..Tuning::default() };
        for c in [early, late] {
            t.apply(&c);
        }
        assert_eq!(t.gains[0].1, 2400.0);
    }

    #[test]
    fn the_form_takes_every_key_and_esc_closes_only_it() {
        let key = |c: KeyCode| KeyEvent::new(c, KeyModifiers::NONE);
        let mut v = View::default();
        assert!(!v.key(key(KeyCode::Char('t')), false));
        for c in "q+-st".chars() {
            assert!(!v.key(key(KeyCode::Char(c)), false), "{c} is text in the form");
        }
        assert_eq!(v.tune.form.as_deref(), Some("q+-st"));
        assert_eq!(v.tune.step, 0, "s did not change the step");
        v.key(key(KeyCode::Backspace), false);
        assert_eq!(v.tune.form.as_deref(), Some("q+-s"));
        assert!(!v.key(key(KeyCode::Esc), false), "Esc closes the form, not the monitor");
        assert!(v.tune.form.is_none());
        // an unparsable line is refused here, nothing sent
        v.key(key(KeyCode::Char('t')), false);
        for c in "k1".chars() {
            v.key(key(KeyCode::Char(c)), false);
        }
        v.key(key(KeyCode::Enter), false);
        assert!(v.tune.pending.is_none());
        let (text, color) = v.tune.outcome.clone().unwrap();
        assert_eq!((text.as_str(), color), ("refused: \"k1\": expected KEY=VALUE", Color::Red));
        // one change at a time: while one is in flight, Enter keeps the line in the form
        let (_tx, rx) = mpsc::channel();
        v.tune.pending = Some(("circ.k1=2000".into(), Instant::now(), rx));
        v.key(key(KeyCode::Char('t')), false);
        v.key(key(KeyCode::Char('x')), false);
        v.key(key(KeyCode::Enter), false);
        assert_eq!(v.tune.form.as_deref(), Some("x"));
        v.key(key(KeyCode::Esc), false);
        v.tune.pending = None;
        // without the form: s steps, + with no gains known says so, q leaves
        v.key(key(KeyCode::Char('s')), false);
        assert_eq!(v.tune.step, 1);
        v.key(key(KeyCode::Char('+')), false);
        assert!(v.tune.outcome.as_ref().unwrap().0.starts_with("no gains known"));
        assert!(v.key(key(KeyCode::Char('q')), false));
        assert!(v.key(KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL), false));
    }

    #[test]
    fn an_answer_reads_as_accepted_refused_or_an_error() {
        let a = ack(48213, 1, &[("controller.circ.k1", 1800.0, 2200.0), ("controller.circ.k2", 600.0, 700.0)]);
        let ok: Answer = Ok(("gain check".into(), Ok(a)));
        assert_eq!(
            outcome_of(&ok),
            ("accepted from tick 48213: circ.k1 1800 → 2200, circ.k2 600 → 700".into(), Color::Green)
        );
        let no: Answer = Ok(("gain check".into(), Err("tick 5 answered already".into())));
        assert_eq!(outcome_of(&no).0, "refused by the controller: tick 5 answered already");
        assert_eq!(
            outcome_of(&Err(crate::exit::invalid("controller.circ.k1: -5 is out of range"))).0,
            "refused: controller.circ.k1: -5 is out of range"
        );
        assert_eq!(
            outcome_of(&Err(anyhow::anyhow!("no answer from the controller"))).0,
            "error: no answer from the controller"
        );
    }
}
