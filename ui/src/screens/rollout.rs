//! 4 Rollout: the policy closed-loop in the simulator (or a replay started from the viewer) —
//! the robot camera live, the rubric ticked as milestones arrive, the last rollout replayable.

use super::{footer, picture, Screen};
use crate::app::{ok, App};
use crate::keys::Action;
use crate::prompt::Ask;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Gauge, Paragraph, Wrap};
use ratatui::Frame;
use std::sync::Arc;
use wam_core::sim::rubric::{Milestone, Score};
use wam_core::sim::world::Image;
use wam_core::workstation::{Job, RolloutRequest, VariantChoice};

/// What the Rollout screen holds.
pub struct Rollout {
    /// The variant a rollout is scored against.
    pub variant: VariantChoice,
    /// Control steps of a rollout (None: the task's horizon).
    pub max_steps: Option<usize>,
    /// Latest robot camera frame.
    pub live: Option<Arc<Image>>,
    /// Latest control step.
    pub live_step: usize,
    /// Rubric progress now.
    pub live_progress: f64,
    /// The rubric checklist of the rollout (ticked as milestones arrive).
    pub checklist: Vec<Milestone>,
    /// The final score of the last rollout.
    pub score: Option<Score>,
    /// Replay position in the last rollout (None: live).
    pub replay: Option<usize>,
}

impl Default for Rollout {
    fn default() -> Rollout {
        Rollout { variant: VariantChoice::AsShown, max_steps: None, live: None, live_step: 0, live_progress: 0.0, checklist: Vec::new(), score: None, replay: None }
    }
}

impl Rollout {
    /// Clears what the last rollout showed (a rollout or replay starts).
    pub(crate) fn reset(&mut self) {
        *self = Rollout { variant: self.variant, max_steps: self.max_steps, ..Rollout::default() };
    }
}

impl App {
    pub(crate) fn rollout_key(&mut self, a: Action) {
        let st = &mut self.rollout;
        match a {
            Action::Rollout => {
                let req = RolloutRequest { variant: st.variant, max_steps: st.max_steps.unwrap_or(self.task.horizon()), ..RolloutRequest::new(self.task, self.setting, self.seed) };
                let r = ok(self.ws.rollout(req)).map(|_| "rolling out (c stops)".to_string());
                self.report(r);
            }
            Action::CycleTask => self.cycle_task(),
            Action::CycleVariant => {
                let n = self.task.variants().len();
                st.variant = match st.variant {
                    VariantChoice::AsShown => VariantChoice::Index(0),
                    VariantChoice::Index(v) if v + 1 < n => VariantChoice::Index(v + 1),
                    VariantChoice::Index(_) => VariantChoice::AsShown,
                };
            }
            Action::ToggleSetting => self.toggle_setting(),
            Action::SeedUp => self.seed += 1,
            Action::SeedDown => self.seed = self.seed.saturating_sub(1),
            Action::SaveVideo if self.ws.with_session(|s| s.rollout.is_some()) => self.ask(Ask::SaveVideo, "save the rollout video to", "rollout.mp4"),
            Action::Back | Action::Forward => {
                let n = self.ws.with_session(|s| s.rollout.as_ref().map(|r| r.frames.len()).unwrap_or(0));
                if n > 0 && self.ws.busy() != Some(Job::Rollout) {
                    let cur = st.replay.unwrap_or(n - 1);
                    st.replay = Some(if a == Action::Back { cur.saturating_sub(5) } else { (cur + 5).min(n - 1) });
                }
            }
            _ => {}
        }
    }
}

pub(crate) fn draw(f: &mut Frame, app: &App, area: Rect) {
    let st = &app.rollout;
    let [main, gauge, hint] = Layout::vertical([Constraint::Min(6), Constraint::Length(3), Constraint::Length(1)]).areas(area);
    let [cam, side] = Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(main);
    let rec = app.ws.with_session(|s| s.rollout.clone());
    let (img, title) = match (st.replay, &rec) {
        (Some(i), Some(r)) if i < r.frames.len() => (Some(r.frames[i].clone()), format!(" Replay step {}/{} (←→) ", i + 1, r.frames.len())),
        _ => (st.live.clone(), format!(" Robot camera — step {} ", st.live_step)),
    };
    let cb = Block::bordered().title(title);
    let ci = cb.inner(cam);
    f.render_widget(cb, cam);
    match img {
        Some(img) => picture(f, app, &img, ci),
        None => f.render_widget(Paragraph::new("Enter starts a rollout in the simulator").dim(), ci),
    }
    let variant = match st.variant {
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
        Line::from(format!("setting  {} (s)   seed {} (+/-)   {} steps", app.setting, app.seed, st.max_steps.unwrap_or(app.task.horizon()))),
        Line::from(""),
        Line::from(Span::styled("Rubric", Style::new().bold().underlined())),
    ];
    if st.checklist.is_empty() {
        lines.push(Line::from("the checklist appears when a rollout starts").dim());
    }
    for m in &st.checklist {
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
            .ratio(st.live_progress.clamp(0.0, 1.0))
            .label(format!("{:.2}", st.live_progress)),
        gauge,
    );
    footer(f, hint, Screen::Rollout);
}
