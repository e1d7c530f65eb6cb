//! 3 Preview: the robot video the WAM imagines with the current memory, streamed as it is
//! decoded, beside the demo at the same phase.

use super::{footer, picture, Screen};
use crate::app::{ok, App};
use crate::keys::Action;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::Stylize;
use ratatui::widgets::{Block, Paragraph, Wrap};
use ratatui::Frame;
use std::sync::Arc;
use wam_core::data::phase_sync;
use wam_core::sim::world::Image;
use wam_core::sim::CONTROL_HZ;
use wam_core::workstation::{Job, PreviewRequest};

/// What the Preview screen holds.
#[derive(Default)]
pub struct Preview {
    /// The imagined frames so far.
    pub frames: Vec<Arc<Image>>,
    /// Playback position (frames).
    pub pos: f64,
    /// Playing.
    pub playing: bool,
}

impl App {
    pub(crate) fn preview_key(&mut self, a: Action) {
        let st = &mut self.preview;
        let n = st.frames.len();
        match a {
            Action::Imagine => {
                let req = PreviewRequest { task: self.task, setting: self.setting, seed: self.seed, chunks: 6, use_memory: true };
                let r = ok(self.ws.preview(req)).map(|_| "imagining the robot video…".to_string());
                self.report(r);
            }
            Action::PlayPause if n > 0 => {
                if !st.playing && st.pos as usize + 1 >= n {
                    st.pos = 0.0;
                }
                st.playing = !st.playing;
            }
            Action::Restart if n > 0 => {
                st.pos = 0.0;
                st.playing = true;
            }
            Action::Back if n > 0 => {
                st.playing = false;
                st.pos = (st.pos.floor() - 1.0).max(0.0);
            }
            Action::Forward if n > 0 => {
                st.playing = false;
                st.pos = (st.pos.floor() + 1.0).min((n - 1) as f64);
            }
            Action::CycleTask => self.cycle_task(),
            Action::ToggleSetting => self.toggle_setting(),
            _ => {}
        }
    }

    /// Advances playback by `dt` seconds; at the end it waits for more frames while imagining,
    /// else stops on the last.
    pub(crate) fn preview_tick(&mut self, dt: f64) {
        let imagining = self.ws.busy() == Some(Job::Preview);
        let st = &mut self.preview;
        if st.playing && !st.frames.is_empty() {
            st.pos += dt * CONTROL_HZ as f64;
            if st.pos >= st.frames.len() as f64 {
                st.pos = (st.frames.len() - 1) as f64;
                st.playing = imagining;
            }
        }
    }
}

pub(crate) fn draw(f: &mut Frame, app: &App, area: Rect) {
    let st = &app.preview;
    let [pics, bar, hint] = Layout::vertical([Constraint::Min(6), Constraint::Length(1), Constraint::Length(1)]).areas(area);
    let [l, r] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(pics);
    let n = st.frames.len();
    let i = (st.pos as usize).min(n.saturating_sub(1));
    let demo = app.ws.with_session(|s| s.demos.get(app.demos.sel).cloned());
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
        picture(f, app, &st.frames[i], ri);
    }
    let state = if st.playing { "▶" } else { "⏸" };
    f.render_widget(Paragraph::new(format!(" {state} frame {}/{n}   {} · {} · seed {}", if n == 0 { 0 } else { i + 1 }, app.task, app.setting, app.seed)), bar);
    footer(f, hint, Screen::Preview);
}
