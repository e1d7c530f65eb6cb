//! The session API: one [`Workstation`] owns the model, the simulator, the memory
//! library and the session (loaded demos, current memory, last preview, last rollout). The
//! TUI, the web viewer, the CLI and the tests all drive it.
//!
//! Quick commands (loading a video, trimming, library operations) run on the caller's thread
//! and return their result. Long ones (adapt, preview, rollout, record) run on one worker
//! thread and stream [`Event`]s to every subscriber; while one runs, another is refused with
//! [`WorkstationError::Busy`] naming it (never queued silently, never lost). Every job can be
//! cancelled and leaves the session consistent.

mod events;

pub use events::{Event, Job, Outcome};

use crate::data::replay::Replayed;
use crate::memory::library::Trashed;
use crate::memory::{self, Library, Memory, MemoryError, MemoryMeta, SourceVideo};
use crate::model::adapt::{memory_stats, AdaptConfig};
use crate::model::ae::TrainedAe;
use crate::model::checkpoint::CheckpointError;
use crate::model::pipeline::{self, PipelineEvent};
use crate::model::policy::{self, Combine, Policy, RolloutEvent};
use crate::model::samples::{goal_index, goal_of};
use crate::model::stages::TrainedWam;
use crate::sim::describe::{describe, poses, PoseFrame, SceneDescription};
use crate::sim::rubric::{Milestone, Score};
use crate::sim::world::Image;
use crate::sim::{Embodiment, SceneSpec, Setting, SimError, Task, World, CONTROL_HZ};
use crate::video::{self, DecodeOptions, VideoError};
use candle_core::Device;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Instant;

/// Errors of workstation commands.
#[derive(Debug, thiserror::Error)]
pub enum WorkstationError {
    /// A long command is already running.
    #[error("the workstation is busy with {0}; wait for it to finish or cancel it")]
    Busy(Job),
    /// The model files could not be loaded or do not belong together.
    #[error("{0}")]
    Model(String),
    /// A video could not be read, or no camera.
    #[error(transparent)]
    Video(#[from] VideoError),
    /// A memory or library operation failed.
    #[error(transparent)]
    Memory(#[from] MemoryError),
    /// The simulator failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A command that cannot be carried out as given.
    #[error("{0}")]
    Invalid(String),
    /// Inside the model.
    #[error("model computation failed: {0}")]
    Compute(String),
}

impl From<crate::model::policy::PolicyError> for WorkstationError {
    fn from(e: crate::model::policy::PolicyError) -> Self {
        match e {
            crate::model::policy::PolicyError::Sim(e) => WorkstationError::Sim(e),
            crate::model::policy::PolicyError::Model(e) => WorkstationError::Compute(e.to_string()),
            e @ (crate::model::policy::PolicyError::NoVideo | crate::model::policy::PolicyError::TooShort { .. } | crate::model::policy::PolicyError::Diverged { .. }) => {
                WorkstationError::Invalid(e.to_string())
            }
        }
    }
}

impl From<candle_core::Error> for WorkstationError {
    fn from(e: candle_core::Error) -> Self {
        WorkstationError::Compute(e.to_string())
    }
}

type Res<T> = Result<T, WorkstationError>;

/// A file in `assets/`: under `$WAM_ASSETS` if set, else `./assets` if it is there, else the
/// source tree this binary was built from (so `wam` works from any directory of a clone).
pub fn asset_path(name: &str) -> PathBuf {
    if let Some(d) = std::env::var_os("WAM_ASSETS").filter(|d| !d.is_empty()) {
        return PathBuf::from(d).join(name);
    }
    let local = Path::new("assets").join(name);
    if local.exists() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("assets").join(name)
}

/// A loaded WAM and its autoencoder, checked to belong together.
pub struct Model {
    /// The WAM.
    pub wam: TrainedWam,
    /// Its frame autoencoder.
    pub ae: TrainedAe,
    /// The WAM's fingerprint (what memories are bound to).
    pub fingerprint: String,
    /// Where the WAM was loaded from.
    pub path: PathBuf,
}

impl Model {
    /// Loads a WAM checkpoint and its autoencoder.
    pub fn load(model: &Path, ae: &Path) -> Res<Model> {
        let dev = Device::Cpu;
        let what = |p: &Path, e: CheckpointError| WorkstationError::Model(format!("loading {}: {e}", p.display()));
        // Frozen: at test time only the fast weights ever carry a gradient.
        let frozen = |p: &Path, e: candle_core::Error| WorkstationError::Model(format!("loading {}: {e}", p.display()));
        let ae_m = TrainedAe::load(ae, &dev).map_err(|e| what(ae, e))?.frozen(&dev).map_err(|e| frozen(ae, e))?;
        let wam = TrainedWam::load(model, &dev).map_err(|e| what(model, e))?.frozen().map_err(|e| frozen(model, e))?;
        let afp = ae_m.fingerprint.clone().unwrap_or_default();
        if wam.ae_fingerprint != afp {
            return Err(WorkstationError::Model(format!(
                "{} was trained on autoencoder {}, but {} is {afp}; use the autoencoder it was trained with",
                model.display(),
                wam.ae_fingerprint,
                ae.display()
            )));
        }
        if wam.wam.cfg.action_dim != crate::sim::world::ACTION_DIM || wam.wam.cfg.state_dim != crate::sim::world::STATE_DIM {
            return Err(WorkstationError::Model(format!("{} acts in {} dimensions, the robot in {}", model.display(), wam.wam.cfg.action_dim, crate::sim::world::ACTION_DIM)));
        }
        let fingerprint = wam.fingerprint.clone().unwrap_or_default();
        Ok(Model { wam, ae: ae_m, fingerprint, path: model.into() })
    }

    /// The shipped model (`assets/wam.safetensors` and `assets/ae.safetensors`).
    pub fn load_default() -> Res<Model> {
        Model::load(&asset_path("wam.safetensors"), &asset_path("ae.safetensors"))
    }

    /// Camera resolution the model works at.
    pub fn resolution(&self) -> u32 {
        self.ae.ae.cfg.resolution as u32
    }
}

/// Settings of a session.
#[derive(Debug, Clone)]
pub struct Options {
    /// Euler steps of the sampler.
    pub ode_steps: usize,
    /// Memory guidance weight (1: the paper's sampler; [`crate::model::wam::Guidance`]).
    pub guidance: f64,
    /// Clips per demo at most, for adaptation (`None`: the model's own,
    /// [`crate::model::stages::TrainedWam::clips_per_video`]).
    pub max_clips: Option<usize>,
    /// Where camera recordings are saved.
    pub recordings: PathBuf,
}

impl Options {
    /// Defaults, with recordings beside the library folder.
    pub fn for_library(library: &Path) -> Options {
        let recordings = library.parent().map(|p| p.join("recordings")).unwrap_or_else(|| PathBuf::from("recordings"));
        Options { ode_steps: 8, guidance: 1.0, max_clips: None, recordings }
    }
}

/// A loaded or recorded human video.
#[derive(Debug, Clone)]
pub struct Demo {
    /// Its id in this session.
    pub id: u64,
    /// Where it came from.
    pub source: String,
    /// SHA-256 of the source file (first 16 hex digits; empty for folders).
    pub sha256: String,
    /// Every decoded frame (at the model's resolution, at most the control rate).
    pub decoded: Arc<Vec<Image>>,
    /// Frame rate of `decoded`.
    pub fps: f64,
    /// Frame rate of the source.
    pub source_fps: f64,
    /// The part used, `[start, end)` in `decoded`.
    pub range: (usize, usize),
    /// Keep every `every`-th frame of the range (>1 speeds up a slow demonstration).
    pub every: usize,
}

impl Demo {
    /// The frames adaptation sees.
    pub fn frames(&self) -> Vec<Image> {
        self.decoded[self.range.0..self.range.1].iter().step_by(self.every.max(1)).cloned().collect()
    }

    /// Frame `i` of what adaptation sees (without copying), if there is one.
    pub fn frame(&self, i: usize) -> Option<&Image> {
        if i >= self.len() {
            return None;
        }
        self.decoded.get(self.range.0 + i * self.every.max(1))
    }

    /// How many frames adaptation sees.
    pub fn len(&self) -> usize {
        (self.range.1 - self.range.0).div_ceil(self.every.max(1))
    }

    /// Whether no frame is left.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Seconds, at the demo's frame rate.
    pub fn seconds(&self) -> f64 {
        self.len() as f64 / self.fps.max(1e-9)
    }
}

/// The last rollout, for replay.
#[derive(Debug, Clone)]
pub struct RolloutRecord {
    /// Task.
    pub task: Task,
    /// The variant the rubric judged against (the shown one, else the performed one).
    pub variant: usize,
    /// The variant the demos show, if known.
    pub shown: Option<usize>,
    /// The variant the robot performed, if one.
    pub performed: Option<usize>,
    /// Setting.
    pub setting: Setting,
    /// Scene seed.
    pub seed: u64,
    /// Whether the memory was used.
    pub with_memory: Option<String>,
    /// The scene.
    pub scene: Arc<SceneDescription>,
    /// Body poses per control step.
    pub poses: Vec<Arc<PoseFrame>>,
    /// Camera frames per control step.
    pub frames: Vec<Arc<Image>>,
    /// The score.
    pub score: Score,
    /// Whether it was cancelled before its last step.
    pub cancelled: bool,
}

/// The session's state. Read a snapshot with [`Workstation::session`]; change it through
/// commands. (Frames and poses are shared `Arc`s, so a snapshot is cheap.)
#[derive(Debug, Default, Clone)]
pub struct Session {
    /// Loaded and recorded demos.
    pub demos: Vec<Demo>,
    /// The current memory (none: the WAM without memory). Its name is empty until saved.
    pub memory: Option<Memory>,
    /// The last preview's frames.
    pub preview: Option<Vec<Arc<Image>>>,
    /// The last rollout.
    pub rollout: Option<RolloutRecord>,
    /// The running job.
    pub job: Option<Job>,
    /// The last job's failure, if it failed.
    pub last_error: Option<String>,
}

/// What to adapt from.
#[derive(Debug, Clone)]
pub struct AdaptRequest {
    /// Demo ids (empty: every demo).
    pub demos: Vec<u64>,
    /// The task shown.
    pub task: Task,
    /// The variant shown, if known (lets a rollout run "as shown").
    pub variant: Option<usize>,
    /// N, η, λ, seed.
    pub cfg: AdaptConfig,
    /// Start from the current memory instead of W_init (continue adapting with more videos).
    pub continue_current: bool,
}

impl AdaptRequest {
    /// The paper's test-time settings (N = 1, η = 0.01, λ = 0.04) on every demo.
    pub fn new(task: Task) -> AdaptRequest {
        AdaptRequest { demos: vec![], task, variant: None, cfg: AdaptConfig::PAPER, continue_current: false }
    }
}

/// What to preview.
#[derive(Debug, Clone)]
pub struct PreviewRequest {
    /// Task.
    pub task: Task,
    /// Setting of the scene.
    pub setting: Setting,
    /// Scene and sampler seed.
    pub seed: u64,
    /// Policy calls to imagine.
    pub chunks: usize,
    /// Read the current memory (else the WAM alone).
    pub use_memory: bool,
}

/// Which variant the rubric expects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VariantChoice {
    /// The one the current memory's demos showed.
    AsShown,
    /// This one.
    Index(usize),
}

/// What to roll out.
#[derive(Debug, Clone)]
pub struct RolloutRequest {
    /// Task.
    pub task: Task,
    /// The variant the rubric expects.
    pub variant: VariantChoice,
    /// Setting.
    pub setting: Setting,
    /// Scene and sampler seed.
    pub seed: u64,
    /// Control steps.
    pub max_steps: usize,
    /// Actions executed from each sampled chunk.
    pub execute: usize,
    /// Read the current memory (else the WAM alone).
    pub use_memory: bool,
}

impl RolloutRequest {
    /// 200 steps, 4 actions per chunk, with the memory, as shown.
    pub fn new(task: Task, setting: Setting, seed: u64) -> RolloutRequest {
        RolloutRequest { task, variant: VariantChoice::AsShown, setting, seed, max_steps: task.horizon(), execute: 4, use_memory: true }
    }
}

/// What to record.
#[derive(Debug, Clone)]
pub struct RecordRequest {
    /// OpenCV camera index.
    pub camera: i32,
    /// Length in seconds.
    pub seconds: f64,
}

struct Shared {
    model: Model,
    library: Library,
    options: Options,
    session: Mutex<Session>,
    subscribers: Mutex<Vec<Sender<Event>>>,
    cancel: Mutex<Arc<AtomicBool>>,
    next_id: AtomicU64,
}

impl Shared {
    fn emit(&self, e: Event) {
        let mut subs = self.subscribers.lock().unwrap_or_else(|p| p.into_inner());
        subs.retain(|s| s.send(e.clone()).is_ok());
    }

    fn session(&self) -> MutexGuard<'_, Session> {
        self.session.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The goal a policy for `task` gets. An `oracle` model's goals name the variant as well
    /// (`wam pretrain --oracle`), so it needs one; any other model's name the task.
    fn goal(&self, task: Task, variant: Option<usize>) -> Res<u32> {
        let cfg = &self.model.wam.wam.cfg;
        match (cfg.variant_goals, variant) {
            (false, _) => Ok(goal_of(task.name())),
            (true, Some(v)) => Ok(goal_index(cfg, task.name(), v)),
            (true, None) => Err(WorkstationError::Invalid(format!("this model is an oracle: its goal names the variant, so choose one of {}", task.variants().join(", ")))),
        }
    }

    fn policy(&self, goal: u32, memory: Option<&Memory>) -> Policy<'_> {
        Policy {
            wam: &self.model.wam.wam,
            ae: &self.model.ae,
            fast: memory.map(|m| m.fast.clone()),
            context: None,
            stride: self.model.wam.wam.cfg.frame_stride,
            ode_steps: self.options.ode_steps,
            goal,
            samples: 1,
            combine: Combine::Mean,
            temperature: 1.0,
            guidance: self.options.guidance,
        }
    }

    fn spec(&self, task: Task, setting: Setting, seed: u64) -> SceneSpec {
        SceneSpec { task, setting, embodiment: Embodiment::Robot, seed, resolution: self.model.resolution() }
    }
}

/// The workstation: see the module documentation.
pub struct Workstation {
    shared: Arc<Shared>,
    worker: Mutex<Option<JoinHandle<()>>>,
}

impl Workstation {
    /// A session on a loaded model and a library folder.
    pub fn new(model: Model, library: &Path, options: Options) -> Res<Workstation> {
        let library = Library::open(library)?;
        let shared = Shared {
            model,
            library,
            options,
            session: Mutex::new(Session::default()),
            subscribers: Mutex::new(Vec::new()),
            cancel: Mutex::new(Arc::new(AtomicBool::new(false))),
            next_id: AtomicU64::new(1),
        };
        Ok(Workstation { shared: Arc::new(shared), worker: Mutex::new(None) })
    }

    /// A new observer: every event from now on, in order.
    pub fn subscribe(&self) -> Receiver<Event> {
        let (tx, rx) = channel();
        self.shared.subscribers.lock().unwrap_or_else(|p| p.into_inner()).push(tx);
        rx
    }

    /// A snapshot of the session's state.
    pub fn session(&self) -> Session {
        self.shared.session().clone()
    }

    /// Reads part of the session's state without copying the rest (`f` must not call back
    /// into the workstation).
    pub fn with_session<T>(&self, f: impl FnOnce(&Session) -> T) -> T {
        f(&self.shared.session())
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.shared.model
    }

    /// The memory library.
    pub fn library(&self) -> &Library {
        &self.shared.library
    }

    /// The session options.
    pub fn options(&self) -> &Options {
        &self.shared.options
    }

    /// The running job, if any.
    pub fn busy(&self) -> Option<Job> {
        self.with_session(|s| s.job)
    }

    /// Asks the running job to stop; returns whether one was running.
    pub fn cancel(&self) -> bool {
        let running = self.busy().is_some();
        self.shared.cancel.lock().unwrap_or_else(|p| p.into_inner()).store(true, Ordering::Relaxed);
        running
    }

    /// Blocks until the running job (if any) has finished.
    pub fn wait(&self) {
        let h = self.worker.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(h) = h {
            let _ = h.join();
        }
    }

    fn spawn(&self, job: Job, work: impl FnOnce(&Shared, &AtomicBool, Instant) -> Res<()> + Send + 'static) -> Res<u64> {
        let mut worker = self.worker.lock().unwrap_or_else(|p| p.into_inner());
        {
            let mut s = self.shared.session();
            if let Some(j) = s.job {
                return Err(WorkstationError::Busy(j));
            }
            s.job = Some(job);
        }
        // The previous job has cleared `job` before its last event: joining it is immediate.
        if let Some(h) = worker.take() {
            let _ = h.join();
        }
        let cancel = Arc::new(AtomicBool::new(false));
        *self.shared.cancel.lock().unwrap_or_else(|p| p.into_inner()) = cancel.clone();
        let id = self.shared.next_id.fetch_add(1, Ordering::Relaxed);
        let shared = self.shared.clone();
        shared.emit(Event::Started { job, id });
        *worker = Some(std::thread::spawn(move || {
            let t0 = Instant::now();
            let result = crate::model::on_compute_pool(|| work(&shared, &cancel, t0));
            let outcome = match result {
                Ok(()) if cancel.load(Ordering::Relaxed) => Outcome::Cancelled,
                Ok(()) => Outcome::Done,
                Err(e) => Outcome::Failed(e.to_string()),
            };
            {
                let mut s = shared.session();
                s.job = None;
                s.last_error = match &outcome {
                    Outcome::Failed(e) => Some(e.clone()),
                    _ => None,
                };
            }
            shared.emit(Event::Finished { job, id, outcome });
        }));
        Ok(id)
    }

    // ----- demos -----

    /// Loads a human video (file or image folder) as a demo, here and now; returns its id.
    /// (Front ends that must stay responsive run [`Workstation::load`], the same as a job.)
    pub fn load_video(&self, path: &Path) -> Res<u64> {
        decode_demo(&self.shared, path, &mut |_, _| true)
    }

    /// Loads a human video as a demo (a job): [`Event::Decoding`] while it decodes (a phone
    /// video takes seconds to a minute), then [`Event::DemosChanged`]; cancelling stops the
    /// decode and adds nothing.
    pub fn load(&self, path: &Path) -> Res<u64> {
        let path = path.to_path_buf();
        self.spawn(Job::Load, move |sh, cancel, _| {
            decode_demo(sh, &path, &mut |read, total| {
                sh.emit(Event::Decoding { read, total });
                !cancel.load(Ordering::Relaxed)
            })
            .map(|_| ())
            .or_else(|e| if cancel.load(Ordering::Relaxed) { Ok(()) } else { Err(e) })
        })
    }

    /// Encodes the last rollout's camera frames to `path` (the container follows the
    /// extension) on the worker; a cancelled or failed save leaves no partial file.
    pub fn save_rollout_video(&self, path: &Path) -> Res<u64> {
        let frames: Vec<Arc<Image>> = self.with_session(|s| s.rollout.as_ref().map(|r| r.frames.clone())).unwrap_or_default();
        if frames.is_empty() {
            return Err(WorkstationError::Invalid("there is no rollout to save yet: roll one out first".into()));
        }
        let path = path.to_path_buf();
        self.spawn(Job::SaveVideo, move |_, cancel, _| {
            let first = &frames[0];
            let written = video::VideoWriter::create(&path, first.width, first.height, CONTROL_HZ as f64).and_then(|mut w| {
                for f in frames.iter().take_while(|_| !cancel.load(Ordering::Relaxed)) {
                    w.write(f)?;
                }
                w.finish()
            });
            if written.is_err() || cancel.load(Ordering::Relaxed) {
                let _ = std::fs::remove_file(&path);
            }
            written.map_err(WorkstationError::from)
        })
    }

    /// Makes a human demo with the built-in avatar: the scripted human performs `variant` of
    /// `task` in the scene (`setting`, `seed`), filmed by the egocentric camera; returns its id.
    /// A newcomer has no human video at hand: this is one, in a second.
    pub fn avatar_demo(&self, task: Task, variant: usize, setting: Setting, seed: u64) -> Res<u64> {
        if variant >= task.variants().len() {
            return Err(WorkstationError::Invalid(format!("task {task} has no variant {variant}; its variants are {}", task.variants().join(", "))));
        }
        let spec = SceneSpec { task, setting, embodiment: Embodiment::Human, seed, resolution: self.shared.model.resolution() };
        let ep = crate::sim::expert::human_episode(spec, variant, seed, crate::sim::expert::RecordOptions::default())?;
        let frames: Vec<_> = ep.steps.into_iter().filter_map(|s| s.image).collect();
        let sha = memory::bytes_hash(frames.iter().map(|f| f.rgb.as_slice()));
        let fps = CONTROL_HZ as f64;
        let source = format!("avatar: {task} / {} / {setting} / seed {seed}", task.variants()[variant]);
        Ok(self.add_demo(source, sha, video::Video { frames, fps, source_fps: fps }))
    }

    fn add_demo(&self, source: String, sha256: String, v: video::Video) -> u64 {
        add_demo(&self.shared, source, sha256, v)
    }

    /// Removes a demo.
    pub fn remove_demo(&self, id: u64) -> Res<()> {
        let mut s = self.shared.session();
        let i = s.demos.iter().position(|d| d.id == id).ok_or_else(|| WorkstationError::Invalid(format!("no demo with id {id}")))?;
        s.demos.remove(i);
        drop(s);
        self.shared.emit(Event::DemosChanged);
        Ok(())
    }

    /// Keeps frames `[start, end)` of a demo's decoded frames.
    pub fn trim_demo(&self, id: u64, start: usize, end: usize) -> Res<()> {
        self.edit_demo(id, |d| {
            let n = d.decoded.len();
            if start >= end || end > n {
                return Err(WorkstationError::Invalid(format!("cannot trim to frames {start}..{end}: the demo has frames 0..{n} and the range must not be empty")));
            }
            d.range = (start, end);
            Ok(())
        })
    }

    /// Keeps every `every`-th frame (1: all).
    pub fn subsample_demo(&self, id: u64, every: usize) -> Res<()> {
        self.edit_demo(id, |d| {
            if every == 0 || every > d.range.1 - d.range.0 {
                return Err(WorkstationError::Invalid(format!("cannot keep every {every}th frame of {} frames", d.range.1 - d.range.0)));
            }
            d.every = every;
            Ok(())
        })
    }

    fn edit_demo(&self, id: u64, f: impl FnOnce(&mut Demo) -> Res<()>) -> Res<()> {
        let mut s = self.shared.session();
        let d = s.demos.iter_mut().find(|d| d.id == id).ok_or_else(|| WorkstationError::Invalid(format!("no demo with id {id}")))?;
        f(d)?;
        drop(s);
        self.shared.emit(Event::DemosChanged);
        Ok(())
    }

    /// Records a demo from a camera (a job: frames stream as [`Event::CameraFrame`]); the
    /// recording is saved under the recordings folder and added as a demo.
    pub fn record(&self, req: RecordRequest) -> Res<u64> {
        if !(req.seconds > 0.0 && req.seconds <= 600.0) {
            return Err(WorkstationError::Invalid(format!("record between 0 and 600 seconds, not {}", req.seconds)));
        }
        self.spawn(Job::Record, move |sh, cancel, _| {
            let res = sh.model.resolution();
            let frames = (req.seconds * CONTROL_HZ as f64).ceil() as usize;
            let v = video::record(req.camera, CONTROL_HZ as f64, frames, Some((res, res)), &mut |i, f| sh.emit(Event::CameraFrame { step: i, frame: Arc::new(f.clone()) }), cancel)?;
            std::fs::create_dir_all(&sh.options.recordings).map_err(|e| WorkstationError::Invalid(format!("{}: {e}", sh.options.recordings.display())))?;
            let path = sh.options.recordings.join(format!("camera{}-{}.mp4", req.camera, memory::now()));
            video::encode(&path, &v.frames, v.fps)?;
            add_demo(sh, format!("camera {} ({})", req.camera, path.display()), memory::file_hash(&path), v);
            Ok(())
        })
    }

    // ----- model work -----

    /// The loaded model's test-time inner loop ([`TrainedWam::adapt_config`]).
    pub fn adapt_config(&self) -> AdaptConfig {
        self.shared.model.wam.adapt_config()
    }

    /// Adapts a memory from demos (a job). The result becomes the current memory, unsaved;
    /// a cancelled or failed adaptation leaves the current memory as it was.
    pub fn adapt(&self, req: AdaptRequest) -> Res<u64> {
        let (demos, start) = {
            let s = self.shared.session();
            let demos: Vec<Demo> = if req.demos.is_empty() {
                s.demos.clone()
            } else {
                req.demos.iter().map(|id| s.demos.iter().find(|d| d.id == *id).cloned().ok_or_else(|| WorkstationError::Invalid(format!("no demo with id {id}")))).collect::<Res<_>>()?
            };
            let start = if req.continue_current {
                Some(s.memory.clone().ok_or_else(|| WorkstationError::Invalid("there is no current memory to continue adapting; adapt or apply one first".into()))?)
            } else {
                None
            };
            (demos, start)
        };
        if demos.is_empty() {
            return Err(WorkstationError::Invalid("no demos to adapt from: load a human video first".into()));
        }
        if let Some(v) = req.variant {
            if v >= req.task.variants().len() {
                return Err(WorkstationError::Invalid(format!("task {} has no variant {v}", req.task)));
            }
        }
        let goal = self.shared.goal(req.task, req.variant)?;
        self.spawn(Job::Adapt, move |sh, cancel, t0| {
            let wam = &sh.model.wam.wam;
            let pol = sh.policy(goal, None);
            let need = wam.cfg.context_frames.max(1);
            if let Some(d) = demos.iter().find(|d| d.len() < need) {
                return Err(WorkstationError::Invalid(format!("demo {} has too few frames ({}) to adapt from", d.source, d.len())));
            }
            let videos: Vec<Vec<Image>> = demos.iter().map(|d| d.frames()).collect();
            let steps = req.cfg.steps;
            let adapted = pipeline::memory_from_videos(
                &pol,
                &videos,
                req.task,
                &req.cfg,
                sh.options.max_clips.unwrap_or(sh.model.wam.clips_per_video()),
                start.as_ref().map(|m| m.fast.as_slice()),
                &mut |e| match e {
                    PipelineEvent::Encoding { video, videos } => sh.emit(Event::AdaptEncoding { demo: video, demos: videos }),
                    PipelineEvent::Step(s) => sh.emit(Event::AdaptProgress { step: s.step, steps, loss_vg: s.loss_vg, loss_kvm: s.loss_kvm, total: s.total, elapsed: t0.elapsed() }),
                },
                cancel,
            )?;
            let Some(pipeline::Adapted { fast, trace, clips: videos, goal }) = adapted else { return Ok(()) };
            let (before, after) = (trace[0].total, trace[trace.len() - 1].total);
            let stats = memory_stats(wam, &videos, &goal, &fast)?;
            let mut meta = MemoryMeta {
                name: String::new(),
                task: req.task.name().into(),
                instruction: req.task.instruction().into(),
                variant: req.variant.map(|v| req.task.variants()[v].to_string()),
                model_fingerprint: sh.model.fingerprint.clone(),
                ttt: req.cfg,
                loss_before: Some(before),
                loss_after: Some(after),
                sources: demos.iter().map(|d| SourceVideo { path: d.source.clone(), sha256: d.sha256.clone(), frames: d.range, fps: d.fps / d.every.max(1) as f64 }).collect(),
                created: memory::now(),
                notes: String::new(),
                tags: vec![],
                lineage: vec![],
            };
            if let Some(s) = &start {
                meta.sources = s.meta.sources.iter().cloned().chain(meta.sources).collect();
                meta.lineage = s.meta.lineage.clone();
                meta.lineage.push(format!("continued from {}", if s.meta.name.is_empty() { "an unsaved memory" } else { &s.meta.name }));
                if meta.variant.is_none() {
                    meta.variant = s.meta.variant.clone();
                }
            }
            let thumbnail = demos[0].frames().get(demos[0].len() / 2).cloned();
            sh.session().memory = Some(Memory { fast, meta, thumbnail });
            sh.emit(Event::MemoryChanged);
            sh.emit(Event::AdaptDone { loss_before: before, loss_after: after, stats });
            Ok(())
        })
    }

    /// Imagines the robot video from the first frame of a scene (a job); frames stream as
    /// [`Event::PreviewFrame`] and are kept as the session's preview when it completes.
    pub fn preview(&self, req: PreviewRequest) -> Res<u64> {
        let memory = if req.use_memory { self.shared.session().memory.clone() } else { None };
        if req.chunks == 0 {
            return Err(WorkstationError::Invalid("preview at least one chunk".into()));
        }
        // An oracle imagines the variant of the memory's demos, when it records one.
        let shown = memory.as_ref().and_then(|m| m.meta.variant.as_deref()).and_then(|v| req.task.variant(v).ok());
        let goal = self.shared.goal(req.task, shown)?;
        self.spawn(Job::Preview, move |sh, cancel, _| {
            let pol = sh.policy(goal, memory.as_ref());
            let mut frames = Vec::new();
            policy::imagine(
                &pol,
                sh.spec(req.task, req.setting, req.seed),
                req.chunks,
                req.seed,
                &mut |i, f| {
                    let f = Arc::new(f.clone());
                    frames.push(f.clone());
                    sh.emit(Event::PreviewFrame { index: i, frame: f });
                },
                cancel,
            )?;
            if !cancel.load(Ordering::Relaxed) {
                sh.session().preview = Some(frames);
            }
            Ok(())
        })
    }

    /// The variant a rollout request resolves to; `None`: "as shown" with a memory that does
    /// not record its demos' variant, so the rollout is judged by the variant it performs.
    pub fn resolve_variant(&self, task: Task, choice: VariantChoice) -> Res<Option<usize>> {
        match choice {
            VariantChoice::Index(v) if v < task.variants().len() => Ok(Some(v)),
            VariantChoice::Index(v) => Err(WorkstationError::Invalid(format!("task {task} has no variant {v}; its variants are {}", task.variants().join(", ")))),
            VariantChoice::AsShown => {
                let s = self.shared.session();
                let m = s.memory.as_ref().ok_or_else(|| WorkstationError::Invalid("\"as shown\" needs a memory: adapt or apply one, or choose a variant".into()))?;
                if m.meta.task != task.name() {
                    return Err(WorkstationError::Invalid(format!("the current memory shows {}, not {task}; choose a variant", m.meta.task)));
                }
                match &m.meta.variant {
                    Some(v) => Ok(Some(task.variant(v)?)),
                    None => Ok(None),
                }
            }
        }
    }

    /// Rolls the policy out in the simulator (a job): the scene, then per control step the
    /// poses and the camera frame, milestones as they are reached, and the final score. The
    /// rollout is kept for replay, also when cancelled.
    pub fn rollout(&self, req: RolloutRequest) -> Res<u64> {
        let variant = self.resolve_variant(req.task, req.variant)?;
        let memory = if req.use_memory { self.shared.session().memory.clone() } else { None };
        if req.max_steps == 0 || req.execute == 0 {
            return Err(WorkstationError::Invalid("a rollout needs at least one step and one action per chunk".into()));
        }
        let goal = self.shared.goal(req.task, variant)?;
        self.spawn(Job::Rollout, move |sh, cancel, _| {
            let pol = sh.policy(goal, memory.as_ref());
            let spec = sh.spec(req.task, req.setting, req.seed);
            let world = World::new(spec)?;
            let scene = Arc::new(describe(&world));
            // Unknown variant: the live checklist follows the first variant's rubric; the
            // final score is the performed variant's.
            let live = variant.unwrap_or(0);
            let layout = world.layout().clone();
            let checklist = crate::sim::rubric::Tracker::new(world.layout(), live).score().milestones;
            drop(world);
            sh.emit(Event::Scene { task: req.task, variant, setting: req.setting, seed: req.seed, description: scene.clone(), checklist });
            let mut all_poses = Vec::new();
            let mut frames = Vec::new();
            let r = policy::rollout(
                &pol,
                spec,
                live,
                req.max_steps,
                req.execute,
                &mut |_| None,
                req.seed,
                false,
                &mut |e| match e {
                    RolloutEvent::Step { step, world, frame, progress, action } => {
                        let p = Arc::new(poses(world));
                        let f = Arc::new(frame.clone());
                        all_poses.push(p.clone());
                        frames.push(f.clone());
                        sh.emit(Event::SimState { poses: p, progress, state: world.proprio().to_vec(), action: action.to_vec() });
                        sh.emit(Event::CameraFrame { step, frame: f });
                    }
                    RolloutEvent::Milestone { step, name, progress } => sh.emit(Event::Milestone { step, name: name.into(), progress }),
                },
                cancel,
            )?;
            let performed = crate::eval::performed_variant(&layout, &r.rubric_frames);
            let (judged, score) = match variant {
                Some(v) => (v, r.score),
                None => {
                    // Un-gated: the performed variant's rubric, or the best one when none wins.
                    let all: Vec<crate::sim::rubric::Score> = (0..req.task.variants().len()).map(|v| crate::sim::rubric::score(&layout, v, &r.rubric_frames)).collect();
                    let best = performed.unwrap_or_else(|| (0..all.len()).max_by(|a, b| all[*a].progress.total_cmp(&all[*b].progress)).unwrap_or(0));
                    (best, all[best].clone())
                }
            };
            sh.emit(Event::RolloutScore { score: score.clone(), steps: r.steps, shown: variant, performed });
            sh.session().rollout = Some(RolloutRecord {
                task: req.task,
                variant: judged,
                shown: variant,
                performed,
                setting: req.setting,
                seed: req.seed,
                with_memory: memory.map(|m| if m.meta.name.is_empty() { "(unsaved)".into() } else { m.meta.name }),
                scene,
                poses: all_poses,
                frames,
                score,
                cancelled: r.cancelled,
            });
            Ok(())
        })
    }

    /// Plays a recorded robot episode, replayed in its scene, to every observer at the control
    /// rate (a job, so a rollout cannot interleave with it and `cancel` stops it): its scene
    /// and checklist, then each step's poses, camera frame and milestones, then its score.
    pub fn replay(&self, r: Replayed) -> Res<u64> {
        self.spawn(Job::Replay, move |sh, cancel, _| {
            let checklist = r.score.milestones.iter().map(|m| Milestone { reached_at: None, ..m.clone() }).collect();
            sh.emit(Event::Scene { task: r.spec.task, variant: Some(r.variant), setting: r.spec.setting, seed: r.spec.seed, description: Arc::new(r.description), checklist });
            let dt = std::time::Duration::from_secs_f64(1.0 / CONTROL_HZ as f64);
            let steps = r.poses.len();
            for (t, p) in r.poses.into_iter().enumerate() {
                if cancel.load(Ordering::Relaxed) {
                    return Ok(());
                }
                let progress: f64 = r.score.milestones.iter().filter(|m| m.reached_at.is_some_and(|s| s <= t)).map(|m| m.weight).sum();
                for m in r.score.milestones.iter().filter(|m| m.reached_at == Some(t)) {
                    sh.emit(Event::Milestone { step: t, name: m.name.clone(), progress });
                }
                sh.emit(Event::SimState { poses: Arc::new(p), progress, state: vec![], action: vec![] });
                if let Some(f) = r.frames.get(t) {
                    sh.emit(Event::CameraFrame { step: t, frame: Arc::new(f.clone()) });
                }
                std::thread::sleep(dt);
            }
            sh.emit(Event::RolloutScore { score: r.score, steps, shown: Some(r.variant), performed: Some(r.variant) });
            Ok(())
        })
    }

    /// Shows a scene to every observer without running anything in it (a quick job): its
    /// description, then its first poses.
    pub fn show_scene(&self, task: Task, setting: Setting, seed: u64) -> Res<u64> {
        self.spawn(Job::Scene, move |sh, _, _| {
            let world = World::new(sh.spec(task, setting, seed))?;
            sh.emit(Event::Scene { task, variant: None, setting, seed, description: Arc::new(describe(&world)), checklist: vec![] });
            sh.emit(Event::SimState { poses: Arc::new(poses(&world)), progress: 0.0, state: world.proprio().to_vec(), action: vec![] });
            Ok(())
        })
    }

    // ----- memories -----

    /// Saves the current memory in the library as `name`.
    pub fn save_memory(&self, name: &str, force: bool) -> Res<PathBuf> {
        let m = self.shared.session().memory.clone().ok_or_else(|| WorkstationError::Invalid("there is no memory to save: adapt one first".into()))?;
        let p = self.shared.library.save(name, &m, force)?;
        if let Some(cur) = self.shared.session().memory.as_mut() {
            cur.meta.name = name.into();
        }
        self.shared.emit(Event::LibraryChanged);
        self.shared.emit(Event::MemoryChanged);
        Ok(p)
    }

    /// Makes a library memory the current one (refused if it belongs to another model).
    pub fn apply_memory(&self, name: &str) -> Res<MemoryMeta> {
        let m = self.shared.library.load(name, &self.shared.model.fingerprint)?;
        let meta = m.meta.clone();
        self.shared.session().memory = Some(m);
        self.shared.emit(Event::MemoryChanged);
        Ok(meta)
    }

    /// Makes a memory file (outside the library) the current one.
    pub fn apply_memory_file(&self, path: &Path) -> Res<MemoryMeta> {
        let m = Memory::load(path, &self.shared.model.fingerprint)?;
        let meta = m.meta.clone();
        self.shared.session().memory = Some(m);
        self.shared.emit(Event::MemoryChanged);
        Ok(meta)
    }

    /// Goes back to the WAM without memory.
    pub fn clear_memory(&self) {
        self.shared.session().memory = None;
        self.shared.emit(Event::MemoryChanged);
    }

    /// Blends two library memories, `w·a + (1−w)·b`, and saves the result as `name`.
    pub fn blend(&self, a: &str, b: &str, w: f64, name: &str, force: bool) -> Res<MemoryMeta> {
        let fp = &self.shared.model.fingerprint;
        let (ma, mb) = (self.shared.library.load(a, fp)?, self.shared.library.load(b, fp)?);
        let m = memory::blend(&ma, &mb, w, name)?;
        self.shared.library.save(name, &m, force)?;
        self.shared.emit(Event::LibraryChanged);
        Ok(m.meta)
    }

    /// Renames a library memory.
    pub fn rename_memory(&self, from: &str, to: &str, force: bool) -> Res<()> {
        self.shared.library.rename(from, to, force)?;
        if let Some(m) = self.shared.session().memory.as_mut().filter(|m| m.meta.name == from) {
            m.meta.name = to.into();
        }
        self.shared.emit(Event::LibraryChanged);
        Ok(())
    }

    /// Adds and removes tags of a library memory.
    pub fn tag_memory(&self, name: &str, add: &[String], remove: &[String]) -> Res<MemoryMeta> {
        let m = self.shared.library.tag(name, add, remove)?;
        self.shared.emit(Event::LibraryChanged);
        Ok(m)
    }

    /// Moves a library memory to the trash.
    pub fn delete_memory(&self, name: &str) -> Res<Trashed> {
        let t = self.shared.library.delete(name)?;
        self.shared.emit(Event::LibraryChanged);
        Ok(t)
    }

    /// Restores the last deleted memory of that name.
    pub fn restore_memory(&self, name: &str, force: bool) -> Res<PathBuf> {
        let p = self.shared.library.restore(name, force)?;
        self.shared.emit(Event::LibraryChanged);
        Ok(p)
    }

    /// Imports a memory file into the library (refused if made for another model).
    pub fn import_memory(&self, from: &Path, name: Option<&str>, force: bool) -> Res<MemoryMeta> {
        let m = self.shared.library.import(from, name, Some(&self.shared.model.fingerprint), force)?;
        self.shared.emit(Event::LibraryChanged);
        Ok(m)
    }
}

/// Decodes a human video at the model's resolution and the control rate and adds it as a demo.
fn decode_demo(sh: &Shared, path: &Path, progress: &mut dyn FnMut(usize, usize) -> bool) -> Res<u64> {
    let res = sh.model.resolution();
    let opts = DecodeOptions { size: Some((res, res)), fps: Some(CONTROL_HZ as f64), folder_fps: Some(CONTROL_HZ as f64), ..Default::default() };
    let v = video::decode_with_progress(path, &opts, progress)?;
    Ok(add_demo(sh, path.display().to_string(), memory::file_hash(path), v))
}

fn add_demo(sh: &Shared, source: String, sha256: String, v: video::Video) -> u64 {
    let id = sh.next_id.fetch_add(1, Ordering::Relaxed);
    let n = v.frames.len();
    sh.session().demos.push(Demo { id, source, sha256, decoded: Arc::new(v.frames), fps: v.fps, source_fps: v.source_fps, range: (0, n), every: 1 });
    sh.emit(Event::DemosChanged);
    id
}

impl Drop for Workstation {
    fn drop(&mut self) {
        self.cancel();
        self.wait();
    }
}
