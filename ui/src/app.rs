//! The terminal workstation's state and what every key does. It talks to the core only
//! through the [`Workstation`] API and its events; drawing is in [`crate::view`].

use crate::keys::{self, Action};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use std::path::{Path, PathBuf};
use std::sync::mpsc::Receiver;
use std::sync::Arc;
use std::time::{Duration, Instant};
use wam_core::memory::library::{Entry, Filter, SortBy};
use wam_core::model::adapt::AdaptConfig;
use wam_core::sim::rubric::{Milestone, Score};
use wam_core::sim::world::Image;
use wam_core::sim::{Setting, Task, CONTROL_HZ};
use wam_core::workstation::{AdaptRequest, Event, Job, Outcome, PreviewRequest, RecordRequest, RolloutRequest, VariantChoice, Workstation};

/// The screens, in tab order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Screen {
    /// Loaded and recorded human videos.
    Demos,
    /// Test-time adaptation.
    Adapt,
    /// The imagined robot video beside the demo.
    Preview,
    /// Closed-loop rollout in the simulator.
    Rollout,
    /// Saved skill memories.
    Library,
}

impl Screen {
    /// Every screen, in tab order.
    pub const ALL: [Screen; 5] = [Screen::Demos, Screen::Adapt, Screen::Preview, Screen::Rollout, Screen::Library];

    /// Its tab title.
    pub fn title(self) -> &'static str {
        match self {
            Screen::Demos => "1 Demos",
            Screen::Adapt => "2 Adapt",
            Screen::Preview => "3 Preview",
            Screen::Rollout => "4 Rollout",
            Screen::Library => "5 Library",
        }
    }
}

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

/// The status-line message.
#[derive(Debug, Clone)]
pub struct Message {
    /// The text.
    pub text: String,
    /// Whether it is an error.
    pub error: bool,
}

/// One adaptation step as plotted.
#[derive(Debug, Clone, Copy)]
pub struct LossPoint {
    /// Step.
    pub step: usize,
    /// L_vg.
    pub vg: f64,
    /// Σ L_KVM.
    pub kvm: f64,
    /// Total.
    pub total: f64,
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
    /// Selected demo (index in the session's list).
    pub demo_sel: usize,
    /// Playback position (frames) of the selected demo, if playing.
    pub demo_play: Option<f64>,
    /// Demos left out of adaptation (by id); every other demo is adapted on.
    pub excluded: std::collections::HashSet<u64>,
    /// The camera's latest frame while recording.
    pub camera: Option<Arc<Image>>,
    /// Recording countdown end, before the camera starts.
    pub countdown: Option<Instant>,
    /// Task of adaptation, preview and rollout.
    pub task: Task,
    /// The variant the demos show, if the user says (adaptation).
    pub shown: Option<usize>,
    /// TTT settings.
    pub cfg: AdaptConfig,
    /// Continue from the current memory instead of W_init.
    pub continue_current: bool,
    /// The adaptation's loss trace so far.
    pub trace: Vec<LossPoint>,
    /// Demo being encoded (index, count).
    pub encoding: Option<(usize, usize)>,
    /// Video being decoded (source frames read, total; 0: unknown).
    pub decoding: Option<(usize, usize)>,
    /// When the running job started.
    pub job_started: Option<Instant>,
    /// Preview frames (streamed).
    pub preview: Vec<Arc<Image>>,
    /// Preview playback position (frames).
    pub preview_pos: f64,
    /// Preview is playing.
    pub preview_playing: bool,
    /// The variant a rollout is scored against.
    pub roll_variant: VariantChoice,
    /// Setting of preview and rollout scenes.
    pub setting: Setting,
    /// Scene seed.
    pub seed: u64,
    /// Control steps of a rollout.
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
    /// Library listing.
    pub library: Vec<Entry>,
    /// Selected memory (index in the listing).
    pub lib_sel: usize,
    /// Library filter.
    pub filter: Filter,
    /// Library order.
    pub sort: SortBy,
    last_tick: Instant,
}

fn ok<T>(r: Result<T, impl std::fmt::Display>) -> Result<T, String> {
    r.map_err(|e| e.to_string())
}

impl App {
    /// The workstation on a session.
    pub fn new(ws: Arc<Workstation>) -> App {
        let events = ws.subscribe();
        // Adapt as the model was meta-trained (N, η, λ), unless the user changes them.
        let cfg = ws.adapt_config();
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
            demo_sel: 0,
            demo_play: None,
            excluded: Default::default(),
            camera: None,
            countdown: None,
            task: Task::DeliverDrink,
            shown: None,
            cfg,
            continue_current: false,
            trace: Vec::new(),
            encoding: None,
            decoding: None,
            job_started: None,
            preview: Vec::new(),
            preview_pos: 0.0,
            preview_playing: false,
            roll_variant: VariantChoice::AsShown,
            setting: Setting::New,
            seed: 0,
            max_steps: None,
            live: None,
            live_step: 0,
            live_progress: 0.0,
            checklist: Vec::new(),
            score: None,
            replay: None,
            library: Vec::new(),
            lib_sel: 0,
            filter: Filter::default(),
            sort: SortBy::Created,
            last_tick: Instant::now(),
        };
        app.refresh_library();
        app
    }

    fn info(&mut self, s: impl Into<String>) {
        self.message = Some(Message { text: s.into(), error: false });
    }

    fn error(&mut self, s: impl Into<String>) {
        self.message = Some(Message { text: s.into(), error: true });
    }

    fn report(&mut self, r: Result<String, String>) {
        match r {
            Ok(s) => self.info(s),
            Err(e) => self.error(e),
        }
    }

    /// Selects the demo just loaded and says what it is.
    fn loaded_message(&mut self) -> String {
        let s = self.ws.session();
        self.demo_sel = s.demos.len().saturating_sub(1);
        match s.demos.last() {
            Some(d) => format!("loaded {}: {} frames, {:.1} s at {:.0} fps", d.source, d.len(), d.seconds(), d.fps),
            None => "loaded".into(),
        }
    }

    /// Re-reads the library listing.
    pub fn refresh_library(&mut self) {
        match self.ws.library().list(&self.filter, self.sort) {
            Ok(l) => self.library = l,
            Err(e) => self.error(e.to_string()),
        }
        self.lib_sel = self.lib_sel.min(self.library.len().saturating_sub(1));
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
                        self.trace.clear();
                        self.encoding = None;
                    }
                    Job::Preview => {
                        self.preview.clear();
                        self.preview_pos = 0.0;
                        self.preview_playing = true;
                    }
                    // A replay (started from the viewer's side) plays on the Rollout screen.
                    Job::Rollout | Job::Replay => {
                        self.live = None;
                        self.score = None;
                        self.replay = None;
                        self.checklist.clear();
                        self.live_progress = 0.0;
                    }
                    Job::Record => self.camera = None,
                    Job::Load => self.decoding = None,
                    Job::Scene => {}
                }
            }
            Event::Finished { job, outcome, .. } => {
                self.job_started = None;
                self.encoding = None;
                match outcome {
                    Outcome::Done => {
                        let what = match job {
                            Job::Adapt => "adapted: the memory is current (press S on Library to save it)".to_string(),
                            Job::Preview => format!("preview ready: {} frames (space plays)", self.preview.len()),
                            Job::Rollout => format!("rollout done: progress {:.2}", self.score.as_ref().map(|s| s.progress).unwrap_or(0.0)),
                            Job::Record => "recorded a demo".to_string(),
                            Job::Load => self.loaded_message(),
                            Job::Replay => format!("replay done: progress {:.2}", self.score.as_ref().map(|s| s.progress).unwrap_or(0.0)),
                            Job::Scene => "scene shown in the viewer".to_string(),
                        };
                        self.info(what);
                    }
                    Outcome::Cancelled => self.info(format!("{job} cancelled")),
                    // A load's error names the file already, which is what the line needs room for.
                    Outcome::Failed(why) if job == Job::Load => self.error(why),
                    Outcome::Failed(why) => self.error(format!("{job} failed: {why}")),
                }
                if job == Job::Record {
                    self.camera = None;
                }
                self.decoding = None;
            }
            Event::AdaptEncoding { demo, demos } => self.encoding = Some((demo, demos)),
            Event::Decoding { read, total } => self.decoding = Some((read, total)),
            Event::AdaptProgress { step, loss_vg, loss_kvm, total, .. } => {
                self.encoding = None;
                self.trace.push(LossPoint { step, vg: loss_vg, kvm: loss_kvm, total });
            }
            Event::AdaptDone { .. } => {}
            Event::PreviewFrame { frame, .. } => self.preview.push(frame),
            Event::Scene { checklist, .. } => self.checklist = checklist,
            Event::SimState { progress, poses, .. } => {
                self.live_progress = progress;
                self.live_step = poses.step;
            }
            Event::CameraFrame { frame, .. } => {
                if self.ws.busy() == Some(Job::Record) {
                    self.camera = Some(frame);
                } else {
                    self.live = Some(frame);
                }
            }
            Event::Milestone { step, name, progress } => {
                self.live_progress = progress;
                if let Some(m) = self.checklist.iter_mut().find(|m| m.name == name) {
                    m.reached_at = Some(step);
                }
            }
            Event::RolloutScore { score, .. } => {
                self.checklist = score.milestones.clone();
                self.live_progress = score.progress;
                self.score = Some(score);
            }
            Event::DemosChanged => {
                let n = self.ws.with_session(|s| s.demos.len());
                self.demo_sel = self.demo_sel.min(n.saturating_sub(1));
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
        let fps = CONTROL_HZ as f64;
        if let Some(p) = self.demo_play.as_mut() {
            let n = self.ws.with_session(|s| s.demos.get(self.demo_sel).map(|d| d.len()).unwrap_or(0));
            *p += dt * fps;
            if n == 0 || *p >= n as f64 {
                self.demo_play = None;
            }
        }
        if self.preview_playing && !self.preview.is_empty() {
            self.preview_pos += dt * fps;
            if self.preview_pos >= self.preview.len() as f64 {
                // At the end: wait for more frames while imagining, else stop on the last.
                self.preview_pos = (self.preview.len() - 1) as f64;
                self.preview_playing = self.ws.busy() == Some(Job::Preview);
            }
        }
        if let Some(t) = self.countdown {
            if now >= t {
                self.countdown = None;
                let r = ok(self.ws.record(RecordRequest { camera: 0, seconds: 5.0 })).map(|_| "recording 5 s from camera 0 (c cancels)".to_string());
                self.report(r);
            }
        }
    }

    /// Seconds left of the recording countdown.
    pub fn countdown_left(&self) -> Option<u64> {
        self.countdown.map(|t| t.saturating_duration_since(Instant::now()).as_secs() + 1)
    }

    /// Handles one key press: the prompt's, the help's, then the binding table's
    /// ([`crate::keys`]).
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
        match action {
            Action::Help => self.help = true,
            Action::Quit => self.quit = true,
            Action::NextScreen => self.screen = Screen::ALL[(self.index() + 1) % 5],
            Action::PrevScreen => self.screen = Screen::ALL[(self.index() + 4) % 5],
            Action::GoTo => {
                if let KeyCode::Char(c @ '1'..='5') = k.code {
                    self.screen = Screen::ALL[c as usize - '1' as usize];
                }
            }
            Action::Cancel => {
                if self.ws.busy().is_some() || self.countdown.is_some() {
                    self.countdown = None;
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

    fn index(&self) -> usize {
        Screen::ALL.iter().position(|s| *s == self.screen).unwrap_or(0)
    }

    fn ask(&mut self, ask: Ask, label: &str, input: &str) {
        self.prompt = Some(Prompt { ask, label: label.into(), input: input.into(), completions: vec![] });
    }

    fn selected_demo(&self) -> Option<u64> {
        self.ws.with_session(|s| s.demos.get(self.demo_sel).map(|d| d.id))
    }

    fn selected_memory(&self) -> Option<String> {
        match self.library.get(self.lib_sel) {
            Some(Entry::Ok { meta, .. }) => Some(meta.name.clone()),
            _ => None,
        }
    }

    fn demos_key(&mut self, a: Action) {
        let n = self.ws.with_session(|s| s.demos.len());
        match a {
            Action::Load => self.ask(Ask::LoadPath, "load a video file or image folder (Tab completes)", ""),
            Action::Avatar => {
                let default = format!("{} {} {} {}", self.task, self.task.variants()[0], self.setting, self.seed);
                self.ask(Ask::Avatar, "human avatar demo: TASK VARIANT SETTING SEED (`wam tasks` lists them)", &default);
            }
            Action::Record => {
                self.countdown = Some(Instant::now() + Duration::from_secs(3));
                self.info("recording from camera 0 in 3 s — get ready (c cancels)");
            }
            Action::Up => {
                self.demo_sel = self.demo_sel.saturating_sub(1);
                self.demo_play = None;
            }
            Action::Down => {
                self.demo_sel = (self.demo_sel + 1).min(n.saturating_sub(1));
                self.demo_play = None;
            }
            Action::PlayDemo if n > 0 => self.demo_play = if self.demo_play.is_some() { None } else { Some(0.0) },
            Action::RemoveDemo => {
                if let Some(id) = self.selected_demo() {
                    let r = ok(self.ws.remove_demo(id)).map(|_| "demo removed".to_string());
                    self.report(r);
                }
            }
            Action::Trim => {
                if let Some((id, len)) = self.ws.with_session(|s| s.demos.get(self.demo_sel).map(|d| (d.id, d.decoded.len()))) {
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
                    if !self.excluded.remove(&id) {
                        self.excluded.insert(id);
                    }
                }
            }
            _ => {}
        }
    }

    fn adapt_key(&mut self, a: Action) {
        match a {
            Action::CycleTask => self.cycle_task(),
            Action::CycleShown => {
                let n = self.task.variants().len();
                self.shown = match self.shown {
                    None => Some(0),
                    Some(v) if v + 1 < n => Some(v + 1),
                    Some(_) => None,
                };
            }
            Action::StepsUp => self.cfg.steps = (self.cfg.steps + 1).min(100),
            Action::StepsDown => self.cfg.steps = self.cfg.steps.saturating_sub(1).max(1),
            Action::EtaUp => self.cfg.eta *= 2.0,
            Action::EtaDown => self.cfg.eta /= 2.0,
            Action::LambdaUp => self.cfg.lambda *= 2.0,
            Action::LambdaDown => self.cfg.lambda /= 2.0,
            Action::ToggleContinue => self.continue_current = !self.continue_current,
            Action::Adapt => {
                let demos = self.adapt_demos();
                if demos.is_empty() {
                    self.error("no demo is selected for adaptation: load one (1 Demos, o) or include one (u)");
                    return;
                }
                let n = demos.len();
                let req = AdaptRequest { demos, task: self.task, variant: self.shown, cfg: self.cfg, continue_current: self.continue_current };
                let r = ok(self.ws.adapt(req)).map(|_| format!("adapting on {n} demo(s) (N = {}, η = {}, λ = {})", self.cfg.steps, self.cfg.eta, self.cfg.lambda));
                self.report(r);
            }
            _ => {}
        }
    }

    /// The demos adaptation uses: every loaded one not left out.
    pub fn adapt_demos(&self) -> Vec<u64> {
        self.ws.with_session(|s| s.demos.iter().map(|d| d.id).filter(|id| !self.excluded.contains(id)).collect())
    }

    fn cycle_task(&mut self) {
        let i = Task::ALL.iter().position(|t| *t == self.task).unwrap_or(0);
        self.task = Task::ALL[(i + 1) % Task::ALL.len()];
        self.shown = None;
        self.roll_variant = VariantChoice::AsShown;
    }

    fn preview_key(&mut self, a: Action) {
        let n = self.preview.len();
        match a {
            Action::Imagine => {
                let req = PreviewRequest { task: self.task, setting: self.setting, seed: self.seed, chunks: 6, use_memory: true };
                let r = ok(self.ws.preview(req)).map(|_| "imagining the robot video…".to_string());
                self.report(r);
            }
            Action::PlayPause if n > 0 => {
                if !self.preview_playing && self.preview_pos as usize + 1 >= n {
                    self.preview_pos = 0.0;
                }
                self.preview_playing = !self.preview_playing;
            }
            Action::Restart if n > 0 => {
                self.preview_pos = 0.0;
                self.preview_playing = true;
            }
            Action::Back if n > 0 => {
                self.preview_playing = false;
                self.preview_pos = (self.preview_pos.floor() - 1.0).max(0.0);
            }
            Action::Forward if n > 0 => {
                self.preview_playing = false;
                self.preview_pos = (self.preview_pos.floor() + 1.0).min((n - 1) as f64);
            }
            Action::CycleTask => self.cycle_task(),
            Action::ToggleSetting => self.toggle_setting(),
            _ => {}
        }
    }

    fn toggle_setting(&mut self) {
        self.setting = if self.setting == Setting::New { Setting::Orig } else { Setting::New };
    }

    fn rollout_key(&mut self, a: Action) {
        match a {
            Action::Rollout => {
                let req = RolloutRequest { variant: self.roll_variant, max_steps: self.max_steps.unwrap_or(self.task.horizon()), ..RolloutRequest::new(self.task, self.setting, self.seed) };
                let r = ok(self.ws.rollout(req)).map(|_| "rolling out (c stops)".to_string());
                self.report(r);
            }
            Action::CycleTask => self.cycle_task(),
            Action::CycleVariant => {
                let n = self.task.variants().len();
                self.roll_variant = match self.roll_variant {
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
                    let cur = self.replay.unwrap_or(n - 1);
                    self.replay = Some(if a == Action::Back { cur.saturating_sub(5) } else { (cur + 5).min(n - 1) });
                }
            }
            _ => {}
        }
    }

    fn library_key(&mut self, a: Action) {
        let n = self.library.len();
        let sel = self.selected_memory();
        match a {
            Action::Up => self.lib_sel = self.lib_sel.saturating_sub(1),
            Action::Down => self.lib_sel = (self.lib_sel + 1).min(n.saturating_sub(1)),
            Action::Apply => {
                if let Some(name) = sel {
                    let r = ok(self.ws.apply_memory(&name)).map(|m| {
                        if let Ok(t) = m.task.parse::<Task>() {
                            self.task = t;
                            self.roll_variant = VariantChoice::AsShown;
                        }
                        format!("applied {name}: rollouts and previews read it")
                    });
                    self.report(r);
                }
            }
            Action::SaveMemory => self.ask(Ask::SaveMemory, "save the current memory as", ""),
            Action::NoMemory => {
                self.ws.clear_memory();
                self.info("no memory: the WAM acts alone");
            }
            Action::Rename => {
                if let Some(name) = sel {
                    self.ask(Ask::Rename(name.clone()), &format!("rename {name} to"), &name);
                }
            }
            Action::Tag => {
                if let Some(name) = sel {
                    self.ask(Ask::Tag(name.clone()), &format!("tags for {name}: +add -remove"), "+");
                }
            }
            Action::Blend => {
                if let Some(name) = sel {
                    self.ask(Ask::Blend(name.clone()), &format!("blend {name} with: OTHER WEIGHT NAME"), "");
                }
            }
            Action::Export => {
                if let Some(name) = sel {
                    self.ask(Ask::Export(name.clone()), &format!("export {name} to"), &format!("{name}.safetensors"));
                }
            }
            Action::Delete => {
                if let Some(name) = sel {
                    let r = ok(self.ws.delete_memory(&name)).map(|_| format!("{name} moved to the trash (u restores)"));
                    self.report(r);
                }
            }
            Action::Restore => {
                let last = self.ws.library().trash().first().map(|t| t.name.clone()).unwrap_or_default();
                self.ask(Ask::Restore, "restore which deleted memory", &last);
            }
            Action::Filter => self.ask(Ask::Filter, "show memories containing", &self.filter.text.clone().unwrap_or_default()),
            Action::Sort => {
                self.sort = match self.sort {
                    SortBy::Created => SortBy::Name,
                    SortBy::Name => SortBy::Task,
                    SortBy::Task => SortBy::Loss,
                    SortBy::Loss => SortBy::Created,
                };
                self.refresh_library();
            }
            _ => {}
        }
    }

    fn prompt_key(&mut self, k: KeyEvent) {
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
                self.demo_sel = s.demos.iter().position(|d| d.id == id).unwrap_or(0);
                let n = s.demos[self.demo_sel].len();
                drop(s);
                // Adapt and roll out the task the demo shows; its variant is not passed on:
                // what the robot does is to come from the video alone.
                self.task = task;
                self.setting = setting;
                self.seed = seed;
                self.shown = None;
                self.roll_variant = VariantChoice::AsShown;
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
                self.filter.text = (!input.is_empty()).then(|| input.to_string());
                self.refresh_library();
                Ok(format!("{} memories shown", self.library.len()))
            }
            Ask::Restore => {
                ok(self.ws.restore_memory(input, false))?;
                Ok(format!("restored {input}"))
            }
            Ask::SaveVideo => {
                let to = expand(input);
                let frames: Vec<Image> = self.ws.with_session(|s| s.rollout.as_ref().map(|r| r.frames.iter().map(|f| (**f).clone()).collect())).unwrap_or_default();
                ok(wam_core::video::encode(&to, &frames, CONTROL_HZ as f64))?;
                Ok(format!("wrote {} ({} frames)", to.display(), frames.len()))
            }
        }
    }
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
