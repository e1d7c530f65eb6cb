//! The one-line text prompt: what it asks for, its keys (typing, Tab completion of paths,
//! Enter, Esc) and what each answer does, and how it is drawn above the status line.

use crate::app::{ok, App};
use crate::screens::ACCENT;
use ratatui::crossterm::event::{KeyCode, KeyEvent};
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph};
use ratatui::Frame;
use std::path::{Path, PathBuf};
use wam_core::sim::{Setting, Task};
use wam_core::workstation::VariantChoice;

/// What a text prompt is for.
#[derive(Debug, Clone, PartialEq)]
pub enum Ask {
    /// A video file or image folder to load.
    LoadPath,
    /// `task variant setting seed` of a demo by the built-in human avatar.
    Avatar,
    /// `start end` frames of a demo.
    Trim(u64),
    /// Keep every k-th frame of a demo.
    Subsample(u64),
    /// A name to save the current memory under.
    SaveMemory,
    /// A new name for a memory.
    Rename(String),
    /// Tags to add (`+tag`) or remove (`-tag`).
    Tag(String),
    /// `other weight name` to blend with.
    Blend(String),
    /// A file to export to.
    Export(String),
    /// Text to filter the library by.
    Filter,
    /// The name of a deleted memory to restore.
    Restore,
    /// A path to save the last rollout's video to.
    SaveVideo,
}

/// A one-line text prompt.
#[derive(Debug, Clone)]
pub struct Prompt {
    /// What it is for.
    pub ask: Ask,
    /// The question shown.
    pub label: String,
    /// What has been typed.
    pub input: String,
    /// Path completions offered by the last Tab.
    pub completions: Vec<String>,
}

impl App {
    /// Opens a prompt.
    pub(crate) fn ask(&mut self, ask: Ask, label: &str, input: &str) {
        self.prompt = Some(Prompt { ask, label: label.into(), input: input.into(), completions: vec![] });
    }

    pub(crate) fn prompt_key(&mut self, k: KeyEvent) {
        let Some(p) = self.prompt.as_mut() else { return };
        match k.code {
            KeyCode::Esc => self.prompt = None,
            KeyCode::Backspace => {
                p.input.pop();
            }
            KeyCode::Tab if matches!(p.ask, Ask::LoadPath | Ask::Export(_) | Ask::SaveVideo) => {
                let (done, options) = complete_path(&p.input);
                p.input = done;
                p.completions = options;
            }
            KeyCode::Char(c) => p.input.push(c),
            KeyCode::Enter => {
                let p = self.prompt.take().expect("prompt");
                let r = self.answer(p.ask, p.input.trim());
                self.report(r);
            }
            _ => {}
        }
    }

    fn answer(&mut self, ask: Ask, input: &str) -> Result<String, String> {
        match ask {
            Ask::LoadPath => {
                // Decoded on the worker (a phone video takes seconds to a minute): the status
                // line counts frames, and the demo is selected when the job finishes.
                let path = expand(input);
                ok(self.ws.load(&path))?;
                Ok(format!("loading {} (c cancels)", path.display()))
            }
            Ask::Avatar => {
                let w: Vec<&str> = input.split_whitespace().collect();
                let [task, variant, setting, seed] = w[..] else { return Err("type four words: TASK VARIANT SETTING SEED, e.g. deliver-drink right new 0".into()) };
                let task: Task = ok(task.parse())?;
                let v = ok(task.variant(variant))?;
                let setting: Setting = ok(setting.parse())?;
                let seed: u64 = seed.parse().map_err(|_| format!("{seed:?} is not a seed (a whole number)"))?;
                let id = ok(self.ws.avatar_demo(task, v, setting, seed))?;
                let s = self.ws.session();
                self.demos.sel = s.demos.iter().position(|d| d.id == id).unwrap_or(0);
                let n = s.demos[self.demos.sel].len();
                drop(s);
                // Adapt and roll out the task the demo shows; its variant is not passed on:
                // what the robot does is to come from the video alone.
                self.task = task;
                self.setting = setting;
                self.seed = seed;
                self.adapt.shown = None;
                self.rollout.variant = VariantChoice::AsShown;
                Ok(format!("made a human demo of {task} / {variant} in {setting} (seed {seed}): {n} frames; now 2 Adapt"))
            }
            Ask::Trim(id) => {
                let v: Vec<usize> = input.split_whitespace().filter_map(|s| s.parse().ok()).collect();
                let [a, b] = v[..] else { return Err("type two frame numbers: START END".into()) };
                ok(self.ws.trim_demo(id, a, b))?;
                Ok(format!("trimmed to frames {a}..{b}"))
            }
            Ask::Subsample(id) => {
                let k: usize = input.parse().map_err(|_| format!("{input:?} is not a whole number"))?;
                ok(self.ws.subsample_demo(id, k))?;
                Ok(format!("keeping every {k}th frame"))
            }
            Ask::SaveMemory => {
                let p = ok(self.ws.save_memory(input, false))?;
                Ok(format!("saved {input} ({})", p.display()))
            }
            Ask::Rename(from) => {
                ok(self.ws.rename_memory(&from, input, false))?;
                Ok(format!("renamed {from} → {input}"))
            }
            Ask::Tag(name) => {
                let (mut add, mut remove) = (vec![], vec![]);
                for t in input.split_whitespace() {
                    match t.strip_prefix('-') {
                        Some(r) => remove.push(r.to_string()),
                        None => add.push(t.trim_start_matches('+').to_string()),
                    }
                }
                add.retain(|t| !t.is_empty());
                let m = ok(self.ws.tag_memory(&name, &add, &remove))?;
                Ok(format!("{name}: tags {}", m.tags.join(", ")))
            }
            Ask::Blend(a) => {
                let parts: Vec<&str> = input.split_whitespace().collect();
                let [b, w, name] = parts[..] else { return Err("type OTHER WEIGHT NAME, e.g. drink-left 0.5 drink-mix".into()) };
                let w: f64 = w.parse().map_err(|_| format!("{w:?} is not a weight in [0, 1]"))?;
                ok(self.ws.blend(&a, b, w, name, false))?;
                Ok(format!("saved {name} = {w}·{a} + {}·{b}", 1.0 - w))
            }
            Ask::Export(name) => {
                let to = expand(input);
                ok(self.ws.library().export(&name, &to, false))?;
                Ok(format!("exported {name} to {}", to.display()))
            }
            Ask::Filter => {
                self.library.filter.text = (!input.is_empty()).then(|| input.to_string());
                self.refresh_library();
                Ok(format!("{} memories shown", self.library.entries.len()))
            }
            Ask::Restore => {
                ok(self.ws.restore_memory(input, false))?;
                Ok(format!("restored {input}"))
            }
            Ask::SaveVideo => {
                // Encoded on the worker, as a job (c cancels).
                let to = expand(input);
                ok(self.ws.save_rollout_video(&to))?;
                Ok(format!("saving the rollout video to {}", to.display()))
            }
        }
    }
}

/// Draws the open prompt.
pub(crate) fn draw(f: &mut Frame, p: &Prompt, area: Rect) {
    let mut text = vec![Line::from(vec![Span::raw("> "), Span::raw(p.input.clone()), Span::raw("█")])];
    if !p.completions.is_empty() {
        text[0].spans.push(Span::styled(format!("   {}", p.completions.join("  ")), Style::new().dim()));
    }
    f.render_widget(Paragraph::new(text).block(Block::bordered().title(format!(" {} (Enter: ok, Esc: cancel) ", p.label)).border_style(Style::new().fg(ACCENT))), area);
}

/// `~/x` → `$HOME/x`.
fn expand(s: &str) -> PathBuf {
    match (s.strip_prefix("~/"), std::env::var_os("HOME")) {
        (Some(rest), Some(h)) => Path::new(&h).join(rest),
        _ => PathBuf::from(s),
    }
}

/// Completes a path: the input extended by the longest common prefix of the matching entries
/// (a `/` after a single folder), and the matching names.
pub fn complete_path(input: &str) -> (String, Vec<String>) {
    let (dir, prefix) = match input.rfind('/') {
        Some(i) => (&input[..=i], &input[i + 1..]),
        None => ("", input),
    };
    let base = if dir.is_empty() { PathBuf::from(".") } else { expand(dir) };
    let mut names: Vec<(String, bool)> = std::fs::read_dir(&base)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| (e.file_name().to_string_lossy().to_string(), e.path().is_dir()))
        .filter(|(n, _)| n.starts_with(prefix) && (!n.starts_with('.') || prefix.starts_with('.')))
        .collect();
    names.sort();
    match names.len() {
        0 => (input.to_string(), vec![]),
        1 => (format!("{dir}{}{}", names[0].0, if names[0].1 { "/" } else { "" }), vec![]),
        _ => {
            let first = &names[0].0;
            let common = names.iter().fold(first.len(), |n, (s, _)| first.chars().zip(s.chars()).take(n).take_while(|(a, b)| a == b).count());
            (format!("{dir}{}", &first[..first.char_indices().nth(common).map(|(i, _)| i).unwrap_or(first.len())]), names.into_iter().map(|(n, d)| if d { n + "/" } else { n }).collect())
        }
    }
}
