//! Drawing the terminal workstation: one function per screen, all pure functions of the
//! [`App`] state (so `TestBackend` renders exactly what a terminal shows).

use crate::app::{App, Screen};
use crate::image::Frame as Picture;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style, Stylize};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Cell, Chart, Clear, Dataset, Gauge, GraphType, List, ListItem, ListState, Paragraph, Row, Table, TableState, Tabs, Wrap};
use ratatui::Frame;
use wam_core::data::phase_sync;
use wam_core::memory::library::Entry;
use wam_core::memory::utc;
use wam_core::workstation::{Job, VariantChoice};

const ACCENT: Color = Color::Cyan;

/// Draws the whole workstation.
pub fn draw(f: &mut Frame, app: &App) {
    let prompt_h = if app.prompt.is_some() { 3 } else { 0 };
    let [tabs, body, prompt, status] = Layout::vertical([Constraint::Length(1), Constraint::Min(5), Constraint::Length(prompt_h), Constraint::Length(1)]).areas(f.area());
    draw_tabs(f, app, tabs);
    match app.screen {
        Screen::Demos => demos(f, app, body),
        Screen::Adapt => adapt(f, app, body),
        Screen::Preview => preview(f, app, body),
        Screen::Rollout => rollout(f, app, body),
        Screen::Library => library(f, app, body),
    }
    if let Some(p) = &app.prompt {
        let mut text = vec![Line::from(vec![Span::raw("> "), Span::raw(p.input.clone()), Span::raw("█")])];
        if !p.completions.is_empty() {
            text[0].spans.push(Span::styled(format!("   {}", p.completions.join("  ")), Style::new().dim()));
        }
        f.render_widget(Paragraph::new(text).block(Block::bordered().title(format!(" {} (Enter: ok, Esc: cancel) ", p.label)).border_style(Style::new().fg(ACCENT))), prompt);
    }
    status_line(f, app, status);
    if app.help {
        help(f, f.area());
    }
}

fn draw_tabs(f: &mut Frame, app: &App, area: Rect) {
    let [l, r] = Layout::horizontal([Constraint::Min(10), Constraint::Length(24)]).areas(area);
    let idx = Screen::ALL.iter().position(|s| *s == app.screen).unwrap_or(0);
    let titles: Vec<&str> = Screen::ALL.iter().map(|s| s.title()).collect();
    f.render_widget(Tabs::new(titles).select(idx).highlight_style(Style::new().fg(Color::Black).bg(ACCENT)).divider("│"), l);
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
    let worker = match (s.1, app.countdown_left()) {
        (_, Some(n)) => format!("recording in {n}"),
        (None, _) => "idle".into(),
        (Some(Job::Adapt), _) => format!("adapting {}/{}", app.trace.len().saturating_sub(1), app.cfg.steps),
        (Some(Job::Rollout), _) => format!("rollout step {}", app.live_step),
        (Some(Job::Preview), _) => format!("imagining {} frames", app.preview.len()),
        (Some(Job::Record), _) => "recording".into(),
        (Some(Job::Replay), _) => format!("replaying step {}", app.live_step),
        (Some(Job::Scene), _) => "building a scene".into(),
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

/// A frame, through the terminal's graphics protocol if it has one, else in half blocks.
fn picture(f: &mut Frame, app: &App, img: &wam_core::sim::world::Image, area: Rect) {
    match &app.graphics {
        Some(g) => g.draw(f, img, area),
        None => f.render_widget(Picture(img), area),
    }
}

fn keys(f: &mut Frame, area: Rect, text: &str) {
    f.render_widget(Paragraph::new(text).dim().wrap(Wrap { trim: true }), area);
}

fn demos(f: &mut Frame, app: &App, area: Rect) {
    let [main, hint] = Layout::vertical([Constraint::Min(3), Constraint::Length(1)]).areas(area);
    let [list_a, pic_a] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(main);
    let demos = app.ws.with_session(|s| s.demos.clone());
    let block = Block::bordered().title(format!(" Human demos ({}) ", demos.len()));
    if demos.is_empty() {
        let t = "No demos yet.\n\n  o  load a video file or image folder (mp4, avi, webm, mkv, png…)\n  h  make one with the built-in human avatar (task, variant, setting, seed)\n  r  record 5 s from the camera\n\nThen go to 2 Adapt.";
        f.render_widget(Paragraph::new(t).block(block), list_a);
    } else {
        let items: Vec<ListItem> = demos
            .iter()
            .map(|d| {
                let name = std::path::Path::new(&d.source).file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or(d.source.clone());
                let cut = if d.range != (0, d.decoded.len()) || d.every > 1 { format!("  [{}..{} /{}]", d.range.0, d.range.1, d.every) } else { String::new() };
                let used = if app.excluded.contains(&d.id) { "[ ] " } else { "[x] " };
                ListItem::new(vec![
                    Line::from(vec![Span::raw(used), Span::styled(name, Style::new().bold())]),
                    Line::from(format!("  {} frames · {:.1} s · {:.0} fps (source {:.0}){cut}", d.len(), d.seconds(), d.fps / d.every as f64, d.source_fps)).dim(),
                ])
            })
            .collect();
        let mut st = ListState::default().with_selected(Some(app.demo_sel));
        f.render_stateful_widget(List::new(items).block(block).highlight_style(Style::new().bg(Color::DarkGray)).highlight_symbol("▶ "), list_a, &mut st);
    }
    let pic_block = Block::bordered();
    let inner = pic_block.inner(pic_a);
    if let Some(n) = app.countdown_left() {
        f.render_widget(pic_block.title(" Camera "), pic_a);
        f.render_widget(Paragraph::new(format!("\n\nrecording starts in {n}…")).centered().bold(), inner);
    } else if let Some(cam) = &app.camera {
        f.render_widget(pic_block.title(" Camera — recording (c stops) ").border_style(Style::new().fg(Color::Red)), pic_a);
        picture(f, app, cam, inner);
    } else if let Some(d) = demos.get(app.demo_sel) {
        let n = d.len();
        let i = app.demo_play.map(|p| p as usize).unwrap_or(n / 2).min(n.saturating_sub(1));
        let title = if app.demo_play.is_some() { format!(" Playing {}/{n} ", i + 1) } else { " Thumbnail (space plays) ".into() };
        f.render_widget(pic_block.title(title), pic_a);
        if let Some(img) = d.frame(i) {
            picture(f, app, img, inner);
        }
    } else {
        f.render_widget(pic_block, pic_a);
    }
    keys(f, hint, &crate::keys::footer(Screen::Demos));
}

fn adapt(f: &mut Frame, app: &App, area: Rect) {
    let [info, gauge, chart, hint] = Layout::vertical([Constraint::Length(7), Constraint::Length(3), Constraint::Min(6), Constraint::Length(1)]).areas(area);
    let used = app.adapt_demos();
    let (n_demos, frames) = app.ws.with_session(|s| (s.demos.len(), s.demos.iter().filter(|d| used.contains(&d.id)).map(|d| d.len()).sum::<usize>()));
    let shown = app.shown.map(|v| app.task.variants()[v]).unwrap_or("not said");
    // What the model was meta-trained with (the starting values; the paper's N = 1, η = 0.01, λ = 0.04 for older models).
    let own = app.ws.adapt_config();
    let lines = vec![
        Line::from(vec![Span::raw("task      "), Span::styled(app.task.name(), Style::new().bold()), Span::raw("  (t)")]),
        Line::from(format!("          {}", app.task.instruction())).dim(),
        Line::from(format!("shown     {shown}  (v)")),
        Line::from(format!("TTT       N = {} (n/N)   η = {} (e/E)   λ = {} (l/L)   the model's N = {}, η = {}, λ = {}", app.cfg.steps, app.cfg.eta, app.cfg.lambda, own.steps, own.eta, own.lambda)),
        Line::from(format!(
            "demos     {} of {n_demos} ({frames} frames; u on 1 Demos includes/excludes)   start from {}  (m)",
            used.len(),
            if app.continue_current { "the current memory" } else { "W_init" }
        )),
    ];
    f.render_widget(Paragraph::new(lines).block(Block::bordered().title(" Adapt a skill memory ")), info);
    let running = app.ws.busy() == Some(Job::Adapt);
    let done = app.trace.len().saturating_sub(1);
    let (ratio, label) = match app.encoding {
        Some((i, n)) if running => (i as f64 / n.max(1) as f64, format!("encoding video {}/{n}", i + 1)),
        _ if app.trace.is_empty() => (0.0, if running { "starting…".into() } else { "Enter adapts on the demos marked [x]".into() }),
        _ => {
            let elapsed = app.job_started.map(|t| t.elapsed().as_secs_f64());
            let eta = match elapsed {
                Some(e) if running && done > 0 => format!("  ·  {:.1} s, about {:.0} s left", e, e / done as f64 * (app.cfg.steps - done.min(app.cfg.steps)) as f64),
                Some(e) => format!("  ·  {e:.1} s"),
                None => String::new(),
            };
            (done as f64 / app.cfg.steps.max(1) as f64, format!("step {done}/{}{eta}", app.cfg.steps))
        }
    };
    f.render_widget(Gauge::default().block(Block::bordered().title(" Progress ")).gauge_style(Style::new().fg(ACCENT)).ratio(ratio.clamp(0.0, 1.0)).label(label), gauge);
    loss_chart(f, app, chart);
    keys(f, hint, &crate::keys::footer(Screen::Adapt));
}

fn loss_chart(f: &mut Frame, app: &App, area: Rect) {
    let block = Block::bordered().title(" L_TTT = L_vg + λ·L_KVM per inner step ");
    if app.trace.is_empty() {
        f.render_widget(Paragraph::new("the loss curves appear here while adapting").dim().block(block), area);
        return;
    }
    let vg: Vec<(f64, f64)> = app.trace.iter().map(|p| (p.step as f64, p.vg)).collect();
    let kvm: Vec<(f64, f64)> = app.trace.iter().map(|p| (p.step as f64, p.kvm * app.cfg.lambda)).collect();
    let tot: Vec<(f64, f64)> = app.trace.iter().map(|p| (p.step as f64, p.total)).collect();
    let all = vg.iter().chain(&kvm).chain(&tot).map(|p| p.1);
    let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let pad = ((hi - lo) * 0.1).max(1e-6);
    let xmax = app.cfg.steps.max(1) as f64;
    let last = app.trace.last().copied();
    let ds = vec![
        Dataset::default().name("total").marker(Marker::Braille).graph_type(GraphType::Line).style(Style::new().fg(Color::White)).data(&tot),
        Dataset::default().name("L_vg").marker(Marker::Braille).graph_type(GraphType::Line).style(Style::new().fg(Color::Green)).data(&vg),
        Dataset::default().name("λ·L_KVM").marker(Marker::Braille).graph_type(GraphType::Line).style(Style::new().fg(Color::Magenta)).data(&kvm),
    ];
    let title = last.map(|l| format!(" L_TTT {:.4} → {:.4} ", app.trace[0].total, l.total)).unwrap_or_default();
    let chart = Chart::new(ds)
        .block(block.title_bottom(title))
        .x_axis(Axis::default().title("step").bounds([0.0, xmax]).labels(["0".to_string(), format!("{}", app.cfg.steps)]))
        .y_axis(Axis::default().bounds([lo - pad, hi + pad]).labels([format!("{:.3}", lo - pad), format!("{:.3}", hi + pad)]));
    f.render_widget(chart, area);
}

fn preview(f: &mut Frame, app: &App, area: Rect) {
    let [pics, bar, hint] = Layout::vertical([Constraint::Min(6), Constraint::Length(1), Constraint::Length(1)]).areas(area);
    let [l, r] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(pics);
    let n = app.preview.len();
    let i = (app.preview_pos as usize).min(n.saturating_sub(1));
    let demo = app.ws.with_session(|s| s.demos.get(app.demo_sel).cloned());
    let lb = Block::bordered().title(" Human demo (phase-aligned) ");
    let li = lb.inner(l);
    f.render_widget(lb, l);
    match demo.as_ref().filter(|d| !d.is_empty()) {
        Some(d) => {
            let j = if n > 1 { phase_sync(i, n, d.len()) } else { 0 };
            if let Some(img) = d.frame(j) {
                picture(f, app, img, li);
            }
        }
        None => f.render_widget(Paragraph::new("no demo loaded").dim(), li),
    }
    let memory = app.ws.with_session(|s| s.memory.as_ref().map(|m| if m.meta.name.is_empty() { "unsaved memory".to_string() } else { m.meta.name.clone() }));
    let rb = Block::bordered().title(format!(" Imagined robot video — {} ", memory.as_deref().unwrap_or("no memory")));
    let ri = rb.inner(r);
    f.render_widget(rb, r);
    if n == 0 {
        let t = if app.ws.busy() == Some(Job::Preview) { "imagining…" } else { "Enter imagines what the robot will do with the current memory" };
        f.render_widget(Paragraph::new(t).dim().wrap(Wrap { trim: true }), ri);
    } else {
        picture(f, app, &app.preview[i], ri);
    }
    let state = if app.preview_playing { "▶" } else { "⏸" };
    f.render_widget(Paragraph::new(format!(" {state} frame {}/{n}   {} · {} · seed {}", if n == 0 { 0 } else { i + 1 }, app.task, app.setting, app.seed)), bar);
    keys(f, hint, &crate::keys::footer(Screen::Preview));
}

fn rollout(f: &mut Frame, app: &App, area: Rect) {
    let [main, gauge, hint] = Layout::vertical([Constraint::Min(6), Constraint::Length(3), Constraint::Length(1)]).areas(area);
    let [cam, side] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(main);
    let rec = app.ws.with_session(|s| s.rollout.clone());
    let (img, title) = match (app.replay, &rec) {
        (Some(i), Some(r)) if i < r.frames.len() => (Some(r.frames[i].clone()), format!(" Replay step {}/{} (←→) ", i + 1, r.frames.len())),
        _ => (app.live.clone(), format!(" Robot camera — step {} ", app.live_step)),
    };
    let cb = Block::bordered().title(title);
    let ci = cb.inner(cam);
    f.render_widget(cb, cam);
    match img {
        Some(img) => picture(f, app, &img, ci),
        None => f.render_widget(Paragraph::new("Enter starts a rollout in the simulator").dim(), ci),
    }
    let variant = match app.roll_variant {
        VariantChoice::AsShown => match app.ws.resolve_variant(app.task, VariantChoice::AsShown) {
            Ok(Some(v)) => format!("as shown ({})", app.task.variants()[v]),
            Ok(None) => "as shown (not recorded: judged by what the robot does)".into(),
            Err(_) => "as shown (unknown: press v)".into(),
        },
        VariantChoice::Index(v) => app.task.variants().get(v).copied().unwrap_or("?").to_string(),
    };
    let mut lines = vec![
        Line::from(vec![Span::raw("task     "), Span::styled(app.task.name(), Style::new().bold()), Span::raw(" (t)")]),
        Line::from(format!("variant  {variant} (v)")),
        Line::from(format!("setting  {} (s)   seed {} (+/-)   {} steps", app.setting, app.seed, app.max_steps.unwrap_or(app.task.horizon()))),
        Line::from(""),
        Line::from(Span::styled("Rubric", Style::new().bold().underlined())),
    ];
    if app.checklist.is_empty() {
        lines.push(Line::from("the checklist appears when a rollout starts").dim());
    }
    for m in &app.checklist {
        let (mark, style) = match m.reached_at {
            Some(_) => ("[x]", Style::new().fg(Color::Green)),
            None => ("[ ]", Style::new()),
        };
        let at = m.reached_at.map(|s| format!("  step {s}")).unwrap_or_default();
        lines.push(Line::from(Span::styled(format!("{mark} {:.2}  {}{at}", m.weight, m.name), style)));
    }
    if let Some(r) = &rec {
        lines.push(Line::from(""));
        let v = r.task.variants();
        let performed = r.performed.map(|p| v[p]).unwrap_or("none");
        let shown = r.shown.map(|s| v[s]).unwrap_or("unknown");
        lines.push(Line::from(format!("last: {} — shown {shown}, performed {performed} — progress {:.2}{}", r.task, r.score.progress, if r.cancelled { " (stopped)" } else { "" })).dim());
    }
    f.render_widget(Paragraph::new(lines).block(Block::bordered().title(" Rollout ")).wrap(Wrap { trim: false }), side);
    f.render_widget(
        Gauge::default()
            .block(Block::bordered().title(" Progress (rubric) "))
            .gauge_style(Style::new().fg(Color::Green))
            .ratio(app.live_progress.clamp(0.0, 1.0))
            .label(format!("{:.2}", app.live_progress)),
        gauge,
    );
    keys(f, hint, &crate::keys::footer(Screen::Rollout));
}

fn library(f: &mut Frame, app: &App, area: Rect) {
    let [main, hint] = Layout::vertical([Constraint::Min(4), Constraint::Length(1)]).areas(area);
    let [table_a, detail_a] = Layout::horizontal([Constraint::Percentage(60), Constraint::Percentage(40)]).areas(main);
    let filter = app.filter.text.as_ref().map(|t| format!(", matching {t:?}")).unwrap_or_default();
    let block = Block::bordered().title(format!(" Library — {} ({} memories, by {:?}{filter}) ", app.ws.library().dir().display(), app.library.len(), app.sort));
    if app.library.is_empty() {
        f.render_widget(Paragraph::new("No memories yet: adapt one (2 Adapt), then S saves it here.").dim().block(block), table_a);
    } else {
        let rows: Vec<Row> = app
            .library
            .iter()
            .map(|e| match e {
                Entry::Ok { meta: m, .. } => Row::new(vec![
                    Cell::from(m.name.clone()),
                    Cell::from(m.task.clone()),
                    Cell::from(m.variant.clone().unwrap_or("?".into())),
                    Cell::from(m.loss_after.map(|l| format!("{l:.4}")).unwrap_or("-".into())),
                    Cell::from(utc(m.created)),
                    Cell::from(m.tags.join(",")),
                ]),
                Entry::Corrupt { name, .. } => Row::new(vec![Cell::from(name.clone()), Cell::from("CORRUPT — not loaded")]).style(Style::new().fg(Color::Red)),
            })
            .collect();
        let widths = [Constraint::Length(20), Constraint::Length(15), Constraint::Length(10), Constraint::Length(8), Constraint::Length(16), Constraint::Min(6)];
        let header = Row::new(["name", "task", "variant", "L_after", "created", "tags"]).style(Style::new().bold());
        let mut st = TableState::default().with_selected(Some(app.lib_sel));
        f.render_stateful_widget(Table::new(rows, widths).header(header).block(block).row_highlight_style(Style::new().bg(Color::DarkGray)).highlight_symbol("▶ "), table_a, &mut st);
    }
    let db = Block::bordered().title(" Memory ");
    let di = db.inner(detail_a);
    f.render_widget(db, detail_a);
    match app.library.get(app.lib_sel) {
        Some(Entry::Ok { meta: m, thumbnail, .. }) => {
            let [text_a, thumb_a] = Layout::vertical([Constraint::Min(6), Constraint::Percentage(45)]).areas(di);
            let mut lines = vec![
                Line::from(Span::styled(m.name.clone(), Style::new().bold())),
                Line::from(m.instruction.clone()).dim(),
                Line::from(format!("model {}{}", m.model_fingerprint, if m.model_fingerprint == app.ws.model().fingerprint { " (this model)" } else { " — ANOTHER MODEL" })),
                Line::from(format!("N = {}, η = {}, λ = {}", m.ttt.steps, m.ttt.eta, m.ttt.lambda)),
                Line::from(format!("L_TTT {} → {}", m.loss_before.map(|l| format!("{l:.4}")).unwrap_or("-".into()), m.loss_after.map(|l| format!("{l:.4}")).unwrap_or("-".into()))),
            ];
            for s in &m.sources {
                lines.push(
                    Line::from(format!("• {} [{}..{}]", std::path::Path::new(&s.path).file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or(s.path.clone()), s.frames.0, s.frames.1)).dim(),
                );
            }
            for l in &m.lineage {
                lines.push(Line::from(l.clone()).italic());
            }
            if !m.notes.is_empty() {
                lines.push(Line::from(format!("notes: {}", m.notes)));
            }
            f.render_widget(Paragraph::new(lines).wrap(Wrap { trim: true }), text_a);
            if let Some(t) = thumbnail {
                picture(f, app, t, thumb_a);
            }
        }
        Some(Entry::Corrupt { name, error }) => f.render_widget(Paragraph::new(format!("{name}\n\n{error}")).fg(Color::Red).wrap(Wrap { trim: true }), di),
        None => {}
    }
    keys(f, hint, &crate::keys::footer(Screen::Library));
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
