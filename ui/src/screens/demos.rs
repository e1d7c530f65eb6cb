//! 1 Demos: the human videos of the session — load, make with the avatar, record, trim,
//! subsample, play, include in adaptation or not.

use super::{footer, picture, Screen};
use crate::app::{ok, App};
use crate::keys::Action;
use crate::prompt::Ask;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, List, ListItem, ListState, Paragraph};
use ratatui::Frame;
use std::collections::HashSet;
use std::sync::Arc;
use std::time::{Duration, Instant};
use wam_core::sim::world::Image;
use wam_core::sim::CONTROL_HZ;
use wam_core::workstation::RecordRequest;

/// What the Demos screen holds.
#[derive(Default)]
pub struct Demos {
    /// Selected demo (index in the session's list).
    pub sel: usize,
    /// Playback position (frames) of the selected demo, if playing.
    pub play: Option<f64>,
    /// Demos left out of adaptation (by id); every other demo is adapted on.
    pub excluded: HashSet<u64>,
    /// The camera's latest frame while recording.
    pub camera: Option<Arc<Image>>,
    /// Recording countdown end, before the camera starts.
    pub countdown: Option<Instant>,
}

impl Demos {
    /// Seconds left of the recording countdown.
    pub fn countdown_left(&self) -> Option<u64> {
        self.countdown.map(|t| t.saturating_duration_since(Instant::now()).as_secs() + 1)
    }
}

impl App {
    /// The selected demo's id.
    pub(crate) fn selected_demo(&self) -> Option<u64> {
        self.ws.with_session(|s| s.demos.get(self.demos.sel).map(|d| d.id))
    }

    pub(crate) fn demos_key(&mut self, a: Action) {
        let n = self.ws.with_session(|s| s.demos.len());
        match a {
            Action::Load => self.ask(Ask::LoadPath, "load a video file or image folder (Tab completes)", ""),
            Action::Avatar => {
                let default = format!("{} {} {} {}", self.task, self.task.variants()[0], self.setting, self.seed);
                self.ask(Ask::Avatar, "human avatar demo: TASK VARIANT SETTING SEED (`wam tasks` lists them)", &default);
            }
            Action::Record => {
                self.demos.countdown = Some(Instant::now() + Duration::from_secs(3));
                self.info("recording from camera 0 in 3 s — get ready (c cancels)");
            }
            Action::Up => {
                self.demos.sel = self.demos.sel.saturating_sub(1);
                self.demos.play = None;
            }
            Action::Down => {
                self.demos.sel = (self.demos.sel + 1).min(n.saturating_sub(1));
                self.demos.play = None;
            }
            Action::PlayDemo if n > 0 => self.demos.play = if self.demos.play.is_some() { None } else { Some(0.0) },
            Action::RemoveDemo => {
                if let Some(id) = self.selected_demo() {
                    let r = ok(self.ws.remove_demo(id)).map(|_| "demo removed".to_string());
                    self.report(r);
                }
            }
            Action::Trim => {
                if let Some((id, len)) = self.ws.with_session(|s| s.demos.get(self.demos.sel).map(|d| (d.id, d.decoded.len()))) {
                    self.ask(Ask::Trim(id), &format!("keep frames START END of 0..{len}"), &format!("0 {len}"));
                }
            }
            Action::Subsample => {
                if let Some(id) = self.selected_demo() {
                    self.ask(Ask::Subsample(id), "keep every k-th frame (2 plays a slow demo twice as fast)", "2");
                }
            }
            Action::ToggleUse => {
                if let Some(id) = self.selected_demo() {
                    if !self.demos.excluded.remove(&id) {
                        self.demos.excluded.insert(id);
                    }
                }
            }
            _ => {}
        }
    }

    /// Advances the selected demo's playback by `dt` seconds, and starts the recording when
    /// its countdown ends.
    pub(crate) fn demos_tick(&mut self, dt: f64) {
        if let Some(p) = self.demos.play.as_mut() {
            let n = self.ws.with_session(|s| s.demos.get(self.demos.sel).map(|d| d.len()).unwrap_or(0));
            *p += dt * CONTROL_HZ as f64;
            if n == 0 || *p >= n as f64 {
                self.demos.play = None;
            }
        }
        if let Some(t) = self.demos.countdown {
            if Instant::now() >= t {
                self.demos.countdown = None;
                let r = ok(self.ws.record(RecordRequest { camera: 0, seconds: 5.0 })).map(|_| "recording 5 s from camera 0 (c cancels)".to_string());
                self.report(r);
            }
        }
    }
}

pub(crate) fn draw(f: &mut Frame, app: &App, area: Rect) {
    let st = &app.demos;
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
                let used = if st.excluded.contains(&d.id) { "[ ] " } else { "[x] " };
                ListItem::new(vec![
                    Line::from(vec![Span::raw(used), Span::styled(name, Style::new().bold())]),
                    Line::from(format!("  {} frames · {:.1} s · {:.0} fps (source {:.0}){cut}", d.len(), d.seconds(), d.fps / d.every as f64, d.source_fps)).dim(),
                ])
            })
            .collect();
        let mut ls = ListState::default().with_selected(Some(st.sel));
        f.render_stateful_widget(List::new(items).block(block).highlight_style(Style::new().bg(Color::DarkGray)).highlight_symbol("▶ "), list_a, &mut ls);
    }
    let pic_block = Block::bordered();
    let inner = pic_block.inner(pic_a);
    if let Some(n) = st.countdown_left() {
        f.render_widget(pic_block.title(" Camera "), pic_a);
        f.render_widget(Paragraph::new(format!("\n\nrecording starts in {n}…")).centered().bold(), inner);
    } else if let Some(cam) = &st.camera {
        f.render_widget(pic_block.title(" Camera — recording (c stops) ").border_style(Style::new().fg(Color::Red)), pic_a);
        picture(f, app, cam, inner);
    } else if let Some(d) = demos.get(st.sel) {
        let n = d.len();
        let i = st.play.map(|p| p as usize).unwrap_or(n / 2).min(n.saturating_sub(1));
        let title = if st.play.is_some() { format!(" Playing {}/{n} ", i + 1) } else { " Thumbnail (space plays) ".into() };
        f.render_widget(pic_block.title(title), pic_a);
        if let Some(img) = d.frame(i) {
            picture(f, app, img, inner);
        }
    } else {
        f.render_widget(pic_block, pic_a);
    }
    footer(f, hint, Screen::Demos);
}
