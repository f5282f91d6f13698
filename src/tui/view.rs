//! Drawing: a pure function of the `AppState` snapshot, so every view is
//! tested with ratatui's `TestBackend`.

use ratatui::Frame;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style as TStyle};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Borders, Chart, Clear, Dataset, Gauge, GraphType, Paragraph, Row, Table, Wrap,
};

use super::state::{AppState, RatingDialog, Series, TripPhase, View};
use crate::policy::Style;
use crate::vehicle::Yields;

/// The smallest screen the full layout needs; below it a one-line notice.
pub(crate) const MIN_WIDTH: u16 = 60;
pub(crate) const MIN_HEIGHT: u16 = 16;

/// Every key, for the `?` screen and the README.
pub(crate) const KEYS: [(&str, &str); 12] = [
    ("type + Enter", "say what you want (typed instruction)"),
    ("Ctrl-T", "push-to-talk: start / stop recording"),
    ("Tab", "next view: passenger, safety monitor, memory"),
    ("F2 / F3 / F4", "passenger / safety monitor / memory view"),
    ("Ctrl-E", "engage / disengage (disengage = takeover)"),
    ("Ctrl-X or F12", "EMERGENCY STOP (hardest allowed braking)"),
    ("1-5", "rating, in the post-trip dialog (or say it: Ctrl-T)"),
    ("Enter / Esc", "dialog: save / skip the rating"),
    ("n", "next trip, after rating"),
    ("? or F1", "this help (any key closes it)"),
    ("Esc", "clear the typed instruction"),
    ("Ctrl-C / Ctrl-Q", "quit (the terminal is restored)"),
];

/// Colours that read on light and dark terminals (the 8 standard ones, bold
/// for emphasis), or none at all.
struct Theme {
    color: bool,
}

impl Theme {
    fn fg(&self, c: Color) -> TStyle {
        if self.color {
            TStyle::default().fg(c)
        } else {
            TStyle::default()
        }
    }
    fn bold(&self) -> TStyle {
        TStyle::default().add_modifier(Modifier::BOLD)
    }
    fn alert(&self) -> TStyle {
        let s = TStyle::default().add_modifier(Modifier::BOLD | Modifier::REVERSED);
        if self.color { s.fg(Color::Red) } else { s }
    }
    fn style_color(&self, s: Option<Style>) -> TStyle {
        match s {
            Some(Style::Conservative) => self.fg(Color::Green),
            Some(Style::Moderate) => self.fg(Color::Cyan),
            Some(Style::Aggressive) => self.fg(Color::Magenta),
            None => TStyle::default(),
        }
    }
}

fn block<'a>(title: &'a str) -> Block<'a> {
    Block::default().borders(Borders::ALL).title(title)
}

pub fn draw(f: &mut Frame, s: &AppState) {
    let area = f.area();
    let theme = Theme { color: s.color };
    if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
        let msg = format!(
            "drivetune: {} | window {}x{}, needs {MIN_WIDTH}x{MIN_HEIGHT} | Ctrl-X stop",
            s.status, area.width, area.height
        );
        f.render_widget(Paragraph::new(msg).wrap(Wrap { trim: true }), area);
        return;
    }
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(1),
            Constraint::Min(8),
            Constraint::Length(1),
            Constraint::Length(1),
        ])
        .split(area);
    draw_title(f, rows[0], s, &theme);
    match s.view {
        View::Passenger => draw_passenger(f, rows[1], s, &theme),
        View::Monitor => draw_monitor(f, rows[1], s, &theme),
        View::Memory => draw_memory(f, rows[1], s, &theme),
    }
    draw_status(f, rows[2], s, &theme);
    f.render_widget(
        Paragraph::new(Line::from(vec![
            Span::styled(" Ctrl-X EMERGENCY STOP ", theme.alert()),
            Span::raw(" Ctrl-E engage/disengage  Tab view  ? help  Ctrl-C quit"),
        ])),
        rows[3],
    );
    if let Some(t) = s.takeovers.iter().rev().find(|t| t.yields == Yields::All)
        && matches!(s.trip, TripPhase::Ended { .. } | TripPhase::Done)
    {
        let banner = Rect {
            x: rows[1].x + 1,
            y: rows[1].y,
            width: rows[1].width.saturating_sub(2),
            height: 1,
        };
        f.render_widget(Clear, banner);
        f.render_widget(
            Paragraph::new(format!(" TAKEOVER at {:.2} s: {} ", t.time_s, t.reason))
                .style(theme.alert()),
            banner,
        );
    }
    if let Some(d) = &s.rating {
        draw_rating(f, area, s, d, &theme);
    }
    if s.help {
        draw_help(f, area);
    }
}

fn draw_title(f: &mut Frame, area: Rect, s: &AppState, theme: &Theme) {
    let tab = |v: View, name: &'static str| {
        if s.view == v {
            Span::styled(format!("[{name}]"), theme.bold())
        } else {
            Span::raw(format!(" {name} "))
        }
    };
    // Tabs first (a click on one picks it: columns 0-10, 11-19, 20-27).
    let line = Line::from(vec![
        tab(View::Passenger, "Passenger"),
        tab(View::Monitor, "Monitor"),
        tab(View::Memory, "Memory"),
        Span::styled(" drivetune ", theme.bold()),
        Span::raw(format!(
            "| {} | {} | {} | trip {} | {} | model {}",
            s.passenger_display, s.scenario, s.weather, s.trip_number, s.link, s.model
        )),
    ]);
    f.render_widget(Paragraph::new(line), area);
}

fn draw_status(f: &mut Frame, area: Rect, s: &AppState, theme: &Theme) {
    let state = if s.telemetry.engaged {
        Span::styled(
            " ENGAGED ",
            theme.fg(Color::Green).add_modifier(Modifier::BOLD),
        )
    } else {
        Span::styled(
            " DISENGAGED ",
            theme.fg(Color::Yellow).add_modifier(Modifier::BOLD),
        )
    };
    let mut spans = vec![
        state,
        Span::raw(format!(
            " {:5.1} km/h | {}",
            s.telemetry.speed_mps * 3.6,
            s.status
        )),
    ];
    // The latest problem stays in sight until something newer replaces it.
    if let Some(e) = s.errors.last()
        && !s.status.contains(e.as_str())
    {
        spans.push(Span::styled(format!(" | ! {e}"), theme.fg(Color::Red)));
    }
    f.render_widget(Paragraph::new(Line::from(spans)), area);
}

fn matrix_table<'a>(s: &'a AppState, theme: &Theme) -> Table<'a> {
    let rows = s.matrix.params.iter().map(|p| {
        let delta = if p.delta.abs() < 1e-9 {
            "=".to_string()
        } else {
            format!("{:+.3}", p.delta)
        };
        Row::new(vec![
            p.param.name().to_string(),
            format!("{:.3}", p.value),
            p.band.map_or("-".to_string(), |b| b.to_string()),
            delta,
        ])
        .style(theme.style_color(p.band))
    });
    let title = format!(
        "Matrix in force{}",
        s.matrix
            .style
            .map_or(String::new(), |st| format!(" ({st})"))
    );
    Table::new(
        rows,
        [
            Constraint::Length(9),
            Constraint::Length(6),
            Constraint::Length(12),
            Constraint::Length(6),
        ],
    )
    .header(Row::new(vec!["param", "value", "band", "change"]).style(theme.bold()))
    .block(Block::default().borders(Borders::ALL).title(title))
}

fn draw_passenger(f: &mut Frame, area: Rect, s: &AppState, theme: &Theme) {
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(52), Constraint::Percentage(48)])
        .split(area);
    let left = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(4),
            Constraint::Min(3),
            Constraint::Length(3),
        ])
        .split(cols[0]);
    let meter_len = (s.level.clamp(0.0, 1.0) * 10.0).round() as usize;
    let heard = s.heard.as_deref().unwrap_or("-");
    let input = Paragraph::new(vec![
        Line::from(vec![
            Span::styled("> ", theme.bold()),
            Span::raw(s.input.clone()),
            Span::styled("_", theme.bold()),
        ]),
        Line::from(format!(
            "heard: \"{heard}\"  mic [{}{}] {}",
            "#".repeat(meter_len),
            ".".repeat(10 - meter_len),
            s.speech
        )),
    ])
    .block(block("Say or type what you want (Enter)"));
    f.render_widget(input, left[0]);
    let reasoning = if s.thinking && s.reasoning.is_empty() {
        "thinking ...".to_string()
    } else if s.thinking {
        // The model is still writing it.
        format!("{} ...", s.reasoning)
    } else if s.reasoning.is_empty() {
        "Ask for anything about the ride: \"I'm late\", \"I feel sick\", \"take the turn slowly\"."
            .to_string()
    } else {
        s.reasoning.clone()
    };
    f.render_widget(
        Paragraph::new(reasoning)
            .wrap(Wrap { trim: true })
            .block(block(if s.thinking && !s.reasoning.is_empty() {
                "Reasoning (the model is writing)"
            } else {
                "Reasoning"
            })),
        left[1],
    );
    f.render_widget(
        Paragraph::new(s.scene.clone())
            .wrap(Wrap { trim: true })
            .block(block("Scene as understood")),
        left[2],
    );
    let right = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(9),
            Constraint::Min(3),
            Constraint::Length(3),
        ])
        .split(cols[1]);
    f.render_widget(matrix_table(s, theme), right[0]);
    let clamps: Vec<Line> = if s.clamps.is_empty() {
        vec![Line::from("none")]
    } else {
        s.clamps
            .iter()
            .map(|c| {
                Line::from(format!(
                    "{} {:?}: {:.3} -> {:.3}",
                    c.param, c.reason, c.proposed, c.applied
                ))
            })
            .collect()
    };
    f.render_widget(
        Paragraph::new(clamps)
            .wrap(Wrap { trim: true })
            .block(block("Safety envelope clamps")),
        right[1],
    );
    let label = match &s.trip {
        TripPhase::Starting => "starting".to_string(),
        TripPhase::Driving => format!("{:.0} %", s.telemetry.progress * 100.0),
        TripPhase::Ended { why } => format!("ended: {why}"),
        TripPhase::Done => "done: n = next trip".to_string(),
    };
    f.render_widget(
        Gauge::default()
            .block(block("Trip"))
            .ratio(s.telemetry.progress.clamp(0.0, 1.0))
            .label(label),
        right[2],
    );
}

fn chart<'a>(title: &'a str, series: &'a [(f64, f64)], bounds: (f64, f64), t: f64) -> Chart<'a> {
    let ds = Dataset::default()
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .data(series);
    let t0 = (t - super::state::CHART_WINDOW_S).max(0.0);
    Chart::new(vec![ds])
        .block(block(title))
        .x_axis(Axis::default().bounds([t0, t.max(t0 + 1.0)]))
        .y_axis(Axis::default().bounds([bounds.0, bounds.1]).labels(vec![
            Span::raw(format!("{:.1}", bounds.0)),
            Span::raw(format!("{:.1}", bounds.1)),
        ]))
}

fn series_vec(s: &Series) -> Vec<(f64, f64)> {
    s.points.iter().copied().collect()
}

fn draw_monitor(f: &mut Frame, area: Rect, s: &AppState, theme: &Theme) {
    let cols = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Length(40), Constraint::Min(20)])
        .split(area);
    let t = &s.telemetry;
    let watchdog = if t.feedback_age_periods >= crate::vehicle::WATCHDOG_PERIODS {
        Span::styled("FIRED", theme.alert())
    } else {
        Span::raw(format!(
            "ok (feedback age {} periods)",
            t.feedback_age_periods
        ))
    };
    let mut lines = vec![
        Line::from(vec![
            Span::raw("state      "),
            if t.engaged {
                Span::styled(
                    "ENGAGED",
                    theme.fg(Color::Green).add_modifier(Modifier::BOLD),
                )
            } else {
                Span::styled(
                    "DISENGAGED",
                    theme.fg(Color::Yellow).add_modifier(Modifier::BOLD),
                )
            },
        ]),
        Line::from(format!("link       {}", s.link)),
        Line::from(format!(
            "frames     rx {}  tx {}",
            t.frames_received, t.frames_sent
        )),
        Line::from(format!("dropped    {} bad frames", t.frames_dropped)),
        Line::from(format!(
            "integrity  {} wrong counters, oldest msg {:.2} s, speed mismatch {}",
            t.wrong_counters, t.oldest_message_s, t.speed_disagreement_run
        )),
        Line::from(if t.driver_has_pedals {
            "control    driver has the pedals, we steer".to_string()
        } else if t.transition {
            "control    engaging: transition limits".to_string()
        } else {
            "control    pedals and steering".to_string()
        }),
        Line::from(vec![Span::raw("watchdog   "), watchdog]),
        Line::from(format!(
            "loop       {:.1} ms, compute {:.2} ms, {} late",
            t.period_ms, t.compute_ms, t.late_periods
        )),
    ];
    // Asked for with `--realtime`: what the loop's thread got.
    if let Some(got) = t.realtime {
        let shown = match got {
            (true, true) => "SCHED_FIFO, memory locked",
            (true, false) => "SCHED_FIFO, not locked",
            (false, _) => "refused: normal priority",
        };
        lines.push(Line::from(format!("real-time  {shown}")));
    }
    lines.extend([
        Line::from(format!(
            "speed      {:.1} km/h, cmd {:+.2} m/s2",
            t.speed_mps * 3.6,
            t.accel_cmd
        )),
        Line::from(format!(
            "steer      {:+.2} deg, e_y {:+.3} m",
            t.steer_rad.to_degrees(),
            t.lateral_error_m
        )),
        Line::from(format!(
            "screen     {:.0} fps{}",
            s.fps,
            if s.thinking { " (model running)" } else { "" }
        )),
        Line::from(format!("clamps     {}", s.clamps.len())),
        Line::from(format!("takeovers  {}", s.takeovers.len())),
    ]);
    for tk in s.takeovers.iter().rev().take(3) {
        lines.push(Line::from(format!("  {:.2} s {}", tk.time_s, tk.reason)));
    }
    f.render_widget(Paragraph::new(lines).block(block("Safety driver")), cols[0]);
    let charts = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Ratio(1, 4); 4])
        .split(cols[1]);
    let data = [
        (
            "speed km/h",
            series_vec(&s.charts.speed),
            s.charts.speed.bounds(),
        ),
        (
            "accel cmd m/s2",
            series_vec(&s.charts.accel),
            s.charts.accel.bounds(),
        ),
        (
            "steering deg",
            series_vec(&s.charts.steer),
            s.charts.steer.bounds(),
        ),
        (
            "lateral error m",
            series_vec(&s.charts.lateral_error),
            s.charts.lateral_error.bounds(),
        ),
    ];
    for (i, (title, pts, b)) in data.iter().enumerate() {
        f.render_widget(chart(title, pts, *b, t.t), charts[i]);
    }
}

fn draw_memory(f: &mut Frame, area: Rect, s: &AppState, theme: &Theme) {
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Percentage(40), Constraint::Percentage(60)])
        .split(area);
    let retrieved: Vec<Line> = if s.retrieved.is_empty() {
        vec![Line::from("nothing retrieved for the current decision")]
    } else {
        s.retrieved
            .iter()
            .map(|r| {
                Line::from(format!(
                    "{:.2}  \"{}\"  rating {}  {}",
                    r.similarity,
                    r.entry.instruction,
                    r.entry.rating.map_or("-".into(), |x| x.to_string()),
                    r.entry.feedback.as_deref().unwrap_or("")
                ))
            })
            .collect()
    };
    f.render_widget(
        Paragraph::new(retrieved)
            .wrap(Wrap { trim: true })
            .block(block("Retrieved for this decision (history H)")),
        rows[0],
    );
    let recent: Vec<Row> = s
        .memory_recent
        .iter()
        .rev()
        .map(|e| {
            Row::new(vec![
                e.scenario.clone().unwrap_or_else(|| "-".into()),
                e.style.clone().unwrap_or_else(|| "-".into()),
                e.rating.map_or("-".into(), |r| r.to_string()),
                if e.takeover { "yes".into() } else { "".into() },
                e.instruction.clone(),
                e.feedback.clone().unwrap_or_default(),
            ])
        })
        .collect();
    f.render_widget(
        Table::new(
            recent,
            [
                Constraint::Length(13),
                Constraint::Length(13),
                Constraint::Length(6),
                Constraint::Length(8),
                Constraint::Percentage(45),
                Constraint::Percentage(30),
            ],
        )
        .header(
            Row::new(vec![
                "scenario",
                "style",
                "rating",
                "takeover",
                "instruction",
                "feedback",
            ])
            .style(theme.bold()),
        )
        .block(block("Recent memory of this passenger")),
        rows[1],
    );
}

fn centered(area: Rect, w: u16, h: u16) -> Rect {
    let w = w.min(area.width);
    let h = h.min(area.height);
    Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    }
}

fn draw_rating(f: &mut Frame, area: Rect, s: &AppState, d: &RatingDialog, theme: &Theme) {
    let r = centered(area, 60, 8);
    f.render_widget(Clear, r);
    let why = match &s.trip {
        TripPhase::Ended { why } => why.clone(),
        _ => String::new(),
    };
    let stars: String = (1..=5)
        .map(|i| {
            if d.rating.is_some_and(|x| x >= i) {
                '*'
            } else {
                '.'
            }
        })
        .collect();
    let text = vec![
        Line::from(format!("Trip over: {why}")),
        Line::from(vec![
            Span::raw("Rate this trip (1-5): "),
            Span::styled(
                format!(
                    "{stars} {}",
                    d.rating.map_or("-".to_string(), |x| x.to_string())
                ),
                theme.bold(),
            ),
        ]),
        Line::from(format!("Words (optional): {}_", d.words)),
        Line::from("Enter saves, Esc skips (kept as unrated); Ctrl-T: say it"),
    ];
    f.render_widget(
        Paragraph::new(text)
            .wrap(Wrap { trim: true })
            .block(block("How was the ride?")),
        r,
    );
}

fn draw_help(f: &mut Frame, area: Rect) {
    let r = centered(area, 72, KEYS.len() as u16 + 2);
    f.render_widget(Clear, r);
    let lines: Vec<Line> = KEYS
        .iter()
        .map(|(k, what)| Line::from(format!("{k:<16} {what}")))
        .collect();
    f.render_widget(Paragraph::new(lines).block(block("Keys")), r);
}
