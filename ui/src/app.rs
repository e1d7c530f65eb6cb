//! The terminal workstation's shared state — the session, the open screen, the prompt, the
//! status line, the task/setting/seed that several screens act on — and the routing of keys
//! and workstation events to the screens ([`crate::screens`]). It talks to the core only
//! through the [`Workstation`] API and its events.

use crate::keys::{self, Action};
use crate::prompt::Prompt;
use crate::screens::adapt::{Adapt, LossPoint};
use crate::screens::demos::Demos;
use crate::screens::library::Library;
use crate::screens::preview::Preview;
use crate::screens::rollout::Rollout;
pub use crate::screens::Screen;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use std::sync::mpsc::Receiver;
use std::sync::Arc;
use std::time::Instant;
use wam_core::sim::{Setting, Task};
use wam_core::workstation::{Event, Job, Outcome, VariantChoice, Workstation};

/// The status-line message.
#[derive(Debug, Clone)]
pub struct Message {
    /// The text.
    pub text: String,
    /// Whether it is an error.
    pub error: bool,
}

/// The terminal workstation.
pub struct App {
    /// The session (shared with the browser viewer).
    pub ws: Arc<Workstation>,
    events: Receiver<Event>,
    /// The screen shown.
    pub screen: Screen,
    /// The help overlay is open.
    pub help: bool,
    /// The user asked to quit.
    pub quit: bool,
    /// An open prompt.
    pub prompt: Option<Prompt>,
    /// The status-line message.
    pub message: Option<Message>,
    /// The browser viewer's address, if one is serving.
    pub viewer_url: Option<String>,
    /// The terminal's graphics protocol, if it has one (else frames are half blocks).
    pub graphics: Option<crate::image::Graphics>,
    /// Task of adaptation, preview and rollout.
    pub task: Task,
    /// Setting of preview and rollout scenes.
    pub setting: Setting,
    /// Scene seed of preview and rollout.
    pub seed: u64,
    /// Video being decoded (source frames read, total; 0: unknown).
    pub decoding: Option<(usize, usize)>,
    /// When the running job started.
    pub job_started: Option<Instant>,
    /// 1 Demos.
    pub demos: Demos,
    /// 2 Adapt.
    pub adapt: Adapt,
    /// 3 Preview.
    pub preview: Preview,
    /// 4 Rollout.
    pub rollout: Rollout,
    /// 5 Library.
    pub library: Library,
    last_tick: Instant,
}

/// A result with its error as display text (what the status line shows).
pub(crate) fn ok<T>(r: Result<T, impl std::fmt::Display>) -> Result<T, String> {
    r.map_err(|e| e.to_string())
}

impl App {
    /// The workstation on a session.
    pub fn new(ws: Arc<Workstation>) -> App {
        let events = ws.subscribe();
        // Adapt as the model was meta-trained (N, η, λ), unless the user changes them.
        let adapt = Adapt::new(ws.adapt_config());
        let mut app = App {
            ws,
            events,
            screen: Screen::Demos,
            help: false,
            quit: false,
            prompt: None,
            message: Some(Message { text: "welcome: press h for a human demo by the built-in avatar, o to load a video, ? for every key".into(), error: false }),
            viewer_url: None,
            graphics: None,
            task: Task::DeliverDrink,
            setting: Setting::New,
            seed: 0,
            decoding: None,
            job_started: None,
            demos: Demos::default(),
            adapt,
            preview: Preview::default(),
            rollout: Rollout::default(),
            library: Library::default(),
            last_tick: Instant::now(),
        };
        app.refresh_library();
        app
    }

    pub(crate) fn info(&mut self, s: impl Into<String>) {
        self.message = Some(Message { text: s.into(), error: false });
    }

    pub(crate) fn error(&mut self, s: impl Into<String>) {
        self.message = Some(Message { text: s.into(), error: true });
    }

    pub(crate) fn report(&mut self, r: Result<String, String>) {
        match r {
            Ok(s) => self.info(s),
            Err(e) => self.error(e),
        }
    }

    /// Selects the demo just loaded and says what it is.
    fn loaded_message(&mut self) -> String {
        let s = self.ws.session();
        self.demos.sel = s.demos.len().saturating_sub(1);
        match s.demos.last() {
            Some(d) => format!("loaded {}: {} frames, {:.1} s at {:.0} fps", d.source, d.len(), d.seconds(), d.fps),
            None => "loaded".into(),
        }
    }

    /// Applies every workstation event that has arrived; returns whether any did.
    pub fn pump(&mut self) -> bool {
        let mut any = false;
        while let Ok(e) = self.events.try_recv() {
            any = true;
            self.on_event(e);
        }
        any
    }

    /// Blocks until the running job has finished and its events are applied (for scripts and
    /// tests).
    pub fn settle(&mut self) {
        self.ws.wait();
        self.pump();
    }

    fn on_event(&mut self, e: Event) {
        match e {
            Event::Started { job, .. } => {
                self.job_started = Some(Instant::now());
                match job {
                    Job::Adapt => {
                        self.adapt.trace.clear();
                        self.adapt.encoding = None;
                    }
                    Job::Preview => self.preview = Preview { playing: true, ..Preview::default() },
                    // A replay (started from the viewer's side) plays on the Rollout screen.
                    Job::Rollout | Job::Replay => self.rollout.reset(),
                    Job::Record => self.demos.camera = None,
                    Job::Load => self.decoding = None,
                    Job::Scene | Job::SaveVideo => {}
                }
            }
            Event::Finished { job, outcome, .. } => {
                self.job_started = None;
                self.adapt.encoding = None;
                match outcome {
                    Outcome::Done => {
                        let progress = self.rollout.score.as_ref().map(|s| s.progress).unwrap_or(0.0);
                        let what = match job {
                            Job::Adapt => "adapted: the memory is current (press S on Library to save it)".to_string(),
                            Job::Preview => format!("preview ready: {} frames (space plays)", self.preview.frames.len()),
                            Job::Rollout => format!("rollout done: progress {progress:.2}"),
                            Job::Record => "recorded a demo".to_string(),
                            Job::Load => self.loaded_message(),
                            Job::Replay => format!("replay done: progress {progress:.2}"),
                            Job::Scene => "scene shown in the viewer".to_string(),
                            Job::SaveVideo => "saved the rollout video".to_string(),
                        };
                        self.info(what);
                    }
                    Outcome::Cancelled => self.info(format!("{job} cancelled")),
                    // A load's error names the file already, which is what the line needs room for.
                    Outcome::Failed(why) if job == Job::Load => self.error(why),
                    Outcome::Failed(why) => self.error(format!("{job} failed: {why}")),
                }
                if job == Job::Record {
                    self.demos.camera = None;
                }
                self.decoding = None;
            }
            Event::AdaptEncoding { demo, demos } => self.adapt.encoding = Some((demo, demos)),
            Event::Decoding { read, total } => self.decoding = Some((read, total)),
            Event::AdaptProgress { step, loss_vg, loss_kvm, total, .. } => {
                self.adapt.encoding = None;
                self.adapt.trace.push(LossPoint { step, vg: loss_vg, kvm: loss_kvm, total });
            }
            Event::AdaptDone { .. } => {}
            Event::PreviewFrame { frame, .. } => self.preview.frames.push(frame),
            Event::Scene { checklist, .. } => self.rollout.checklist = checklist,
            Event::SimState { progress, poses, .. } => {
                self.rollout.live_progress = progress;
                self.rollout.live_step = poses.step;
            }
            Event::CameraFrame { frame, .. } => {
                if self.ws.busy() == Some(Job::Record) {
                    self.demos.camera = Some(frame);
                } else {
                    self.rollout.live = Some(frame);
                }
            }
            Event::Milestone { step, name, progress } => {
                self.rollout.live_progress = progress;
                if let Some(m) = self.rollout.checklist.iter_mut().find(|m| m.name == name) {
                    m.reached_at = Some(step);
                }
            }
            Event::RolloutScore { score, .. } => {
                self.rollout.checklist = score.milestones.clone();
                self.rollout.live_progress = score.progress;
                self.rollout.score = Some(score);
            }
            Event::DemosChanged => {
                let n = self.ws.with_session(|s| s.demos.len());
                self.demos.sel = self.demos.sel.min(n.saturating_sub(1));
            }
            Event::MemoryChanged => {}
            Event::LibraryChanged => self.refresh_library(),
        }
    }

    /// Advances playback and countdowns by the time since the last tick.
    pub fn tick(&mut self) {
        let now = Instant::now();
        let dt = now.duration_since(self.last_tick).as_secs_f64();
        self.last_tick = now;
        self.demos_tick(dt);
        self.preview_tick(dt);
    }

    /// Handles one key press: the prompt's, the help's, then the binding table's
    /// ([`crate::keys`]), global actions here and the rest by the screen shown.
    pub fn on_key(&mut self, k: KeyEvent) {
        if k.modifiers.contains(KeyModifiers::CONTROL) && k.code == KeyCode::Char('c') {
            self.quit = true;
            return;
        }
        if self.prompt.is_some() {
            self.prompt_key(k);
            return;
        }
        if self.help {
            self.help = false;
            return;
        }
        let Some(action) = keys::lookup(self.screen, k.code) else { return };
        let n = Screen::ALL.len();
        match action {
            Action::Help => self.help = true,
            Action::Quit => self.quit = true,
            Action::NextScreen => self.screen = Screen::ALL[(self.screen.index() + 1) % n],
            Action::PrevScreen => self.screen = Screen::ALL[(self.screen.index() + n - 1) % n],
            Action::GoTo => {
                if let KeyCode::Char(c @ '1'..='5') = k.code {
                    self.screen = Screen::ALL[c as usize - '1' as usize];
                }
            }
            Action::Cancel => {
                if self.ws.busy().is_some() || self.demos.countdown.is_some() {
                    self.demos.countdown = None;
                    if self.ws.cancel() {
                        self.info("cancelling…");
                    }
                }
            }
            a => match self.screen {
                Screen::Demos => self.demos_key(a),
                Screen::Adapt => self.adapt_key(a),
                Screen::Preview => self.preview_key(a),
                Screen::Rollout => self.rollout_key(a),
                Screen::Library => self.library_key(a),
            },
        }
    }

    /// The next task (adaptation, preview and rollout act on it); what was said about the
    /// previous one's variant no longer applies.
    pub(crate) fn cycle_task(&mut self) {
        let i = Task::ALL.iter().position(|t| *t == self.task).unwrap_or(0);
        self.task = Task::ALL[(i + 1) % Task::ALL.len()];
        self.adapt.shown = None;
        self.rollout.variant = VariantChoice::AsShown;
    }

    pub(crate) fn toggle_setting(&mut self) {
        self.setting = if self.setting == Setting::New { Setting::Orig } else { Setting::New };
    }
}
