//! Drawing the terminal workstation: the tabs, the open screen (each screen draws itself, in
//! [`crate::screens`]), the prompt, the status line and the help overlay — all pure functions
//! of the [`App`] state (so `TestBackend` renders exactly what a terminal shows).

use crate::app::App;
use crate::screens::{self, Screen, ACCENT};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style, Stylize};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Clear, Paragraph, Tabs, Wrap};
use ratatui::Frame;
use wam_core::workstation::Job;

/// Draws the whole workstation.
pub fn draw(f: &mut Frame, app: &App) {
    let prompt_h = if app.prompt.is_some() { 3 } else { 0 };
    let [tabs, body, prompt, status] = Layout::vertical([Constraint::Length(1), Constraint::Min(5), Constraint::Length(prompt_h), Constraint::Length(1)]).areas(f.area());
    draw_tabs(f, app, tabs);
    match app.screen {
        Screen::Demos => screens::demos::draw(f, app, body),
        Screen::Adapt => screens::adapt::draw(f, app, body),
        Screen::Preview => screens::preview::draw(f, app, body),
        Screen::Rollout => screens::rollout::draw(f, app, body),
        Screen::Library => screens::library::draw(f, app, body),
    }
    if let Some(p) = &app.prompt {
        crate::prompt::draw(f, p, prompt);
    }
    status_line(f, app, status);
    if app.help {
        help(f, f.area());
    }
}

fn draw_tabs(f: &mut Frame, app: &App, area: Rect) {
    let [l, r] = Layout::horizontal([Constraint::Min(10), Constraint::Length(24)]).areas(area);
    let titles: Vec<&str> = Screen::ALL.iter().map(|s| s.title()).collect();
    f.render_widget(Tabs::new(titles).select(app.screen.index()).highlight_style(Style::new().fg(Color::Black).bg(ACCENT)).divider("│"), l);
    f.render_widget(Paragraph::new("?: keys  q: quit").right_aligned().dim(), r);
}

fn status_line(f: &mut Frame, app: &App, area: Rect) {
    let s = app.ws.with_session(|s| {
        let mem = match &s.memory {
            None => "none".to_string(),
            Some(m) if m.meta.name.is_empty() => "unsaved*".to_string(),
            Some(m) => m.meta.name.clone(),
        };
        (mem, s.job)
    });
    let worker = match (s.1, app.demos.countdown_left()) {
        (_, Some(n)) => format!("recording in {n}"),
        (None, _) => "idle".into(),
        (Some(Job::Adapt), _) => format!("adapting {}/{}", app.adapt.trace.len().saturating_sub(1), app.adapt.cfg.steps),
        (Some(Job::Rollout), _) => format!("rollout step {}", app.rollout.live_step),
        (Some(Job::Preview), _) => format!("imagining {} frames", app.preview.frames.len()),
        (Some(Job::Record), _) => "recording".into(),
        (Some(Job::Replay), _) => format!("replaying step {}", app.rollout.live_step),
        (Some(Job::Scene), _) => "building a scene".into(),
        (Some(Job::SaveVideo), _) => "saving the rollout video".into(),
        (Some(Job::Load), _) => match app.decoding {
            Some((read, total)) if total > 0 => format!("decoding {read}/{total} frames"),
            Some((read, _)) => format!("decoding {read} frames"),
            None => "decoding".into(),
        },
    };
    let mut spans = vec![
        Span::styled(format!(" model {} ", &app.ws.model().fingerprint), Style::new().fg(Color::Black).bg(Color::Gray)),
        Span::raw(format!(" memory {} │ ", s.0)),
        Span::raw(format!("viewer {} │ ", app.viewer_url.as_deref().unwrap_or("off"))),
        Span::styled(format!("{worker} "), if s.1.is_some() { Style::new().fg(Color::Yellow) } else { Style::new() }),
    ];
    if let Some(m) = &app.message {
        spans.push(Span::raw("│ "));
        spans.push(if m.error { Span::styled(m.text.clone(), Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)) } else { Span::raw(m.text.clone()) });
    }
    f.render_widget(Paragraph::new(Line::from(spans)), area);
}

fn help(f: &mut Frame, area: Rect) {
    let w = area.width.clamp(20, 112);
    let h = area.height.clamp(8, 40);
    let pop = Rect::new(area.x + (area.width - w) / 2, area.y + (area.height - h) / 2, w, h);
    let mut lines = crate::keys::help_lines();
    lines.push(String::new());
    lines.push("The loop: load a demo (1), adapt (2), preview (3), roll out (4), save the memory (5, S).".into());
    lines.push("Press any key to close.".into());
    let text = lines.join("\n");
    f.render_widget(Clear, pop);
    f.render_widget(Paragraph::new(text).wrap(Wrap { trim: false }).block(Block::bordered().title(" Keys ").border_style(Style::new().fg(ACCENT))), pop);
}

/// The text of a rendered buffer, line by line (for tests and captures).
pub fn buffer_text(buf: &ratatui::buffer::Buffer) -> String {
    let a = buf.area;
    (a.y..a.y + a.height).map(|y| (a.x..a.x + a.width).map(|x| buf[(x, y)].symbol().to_string()).collect::<String>().trim_end().to_string()).collect::<Vec<_>>().join("\n")
}
