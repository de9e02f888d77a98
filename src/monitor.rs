//! `hil monitor --domain NAME`: a terminal dashboard of a running domain (started by the
//! launcher or by hand). It reads only the logger's `hil/monitor` snapshots — a topic with
//! safe overflow that no loop process publishes or waits on — and iceoryx2's node list, so
//! attaching it can neither slow a lockstep run nor cause a real-time miss.
use std::collections::VecDeque;
use std::time::{Duration, Instant};

use hil_interfaces::monitor::{list_nodes, monitor_reader, Monitor, PHASE_FINISHED, PHASE_WAITING};
use hil_interfaces::{Domain, EndReason, Inbox};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Cell, Gauge, Paragraph, Row, Sparkline, Table};
use ratatui::Frame;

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
    nodes: Vec<(String, bool)>,
    attached: bool,
}

const HISTORY: usize = 240;

fn fmt(v: f64, prec: usize) -> String {
    if v.is_finite() {
        format!("{v:.prec$}")
    } else {
        "-".into()
    }
}

impl View {
    fn take(&mut self, m: Monitor) {
        let h = |v: f64| if v.is_finite() { v.max(0.0).round() as u64 } else { 0 };
        self.history.push_back([h(m.latency_us[1]), h(m.lateness_us[1]), h(m.z1_abs_max_m * 1e9), m.recent_misses]);
        while self.history.len() > HISTORY {
            self.history.pop_front();
        }
        self.last = Some(m);
        self.received_at = Some(Instant::now());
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
        let [head, gauge, body, spark, foot] = Layout::vertical([
            Constraint::Length(3),
            Constraint::Length(3),
            Constraint::Length(10),
            Constraint::Min(5),
            Constraint::Length(1),
        ])
        .areas(f.area());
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
        let [s1, s2, s3] = Layout::horizontal([Constraint::Ratio(1, 3); 3]).areas(spark);
        let series = |i: usize| -> Vec<u64> { self.history.iter().map(|h| h[i]).collect() };
        let last = |i: usize| self.history.back().map_or(0, |h| h[i]);
        for (area, i, name, color) in [
            (s1, 0, "latency p99 µs", Color::Magenta),
            (s2, 2, "|z1| max nm", Color::Blue),
            (s3, 3, "misses / s", Color::Red),
        ] {
            let data = series(i);
            f.render_widget(
                Sparkline::default()
                    .block(Block::default().borders(Borders::ALL).title(format!(" {name}: {} ", last(i))))
                    .data(&data)
                    .style(Style::default().fg(color)),
                area,
            );
        }
        let age = self.received_at.map_or("-".into(), |t| format!("{:.1} s", t.elapsed().as_secs_f64()));
        f.render_widget(
            Paragraph::new(format!(" q quit   snapshot #{}  age {age}   reads hil/monitor only", m.sequence)),
            foot,
        );
    }
}

/// `hil monitor`. It leaves on `q`, Esc or Ctrl-C, on SIGINT, SIGTERM or SIGHUP, a few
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
            }
        }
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
                        let ctrl_c = k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                        if ended || ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) {
                            return Ok(());
                        }
                    }
                }
            }
        }
    }
}

/// A headless reader that does what `hil monitor` does to a domain — attach, read every
/// snapshot of `hil/monitor`, list the nodes once a second — for `hil bench` to measure
/// that a dashboard costs the loop nothing.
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
                    }
                }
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
