//! `wam adapt`, `wam imagine`, `wam rollout`: use a trained WAM, through the same
//! `Workstation` session the TUI and the web viewer drive.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::mpsc::Receiver;
use wam_core::memory::Library;
use wam_core::model::adapt::AdaptConfig;
use wam_core::sim::{Setting, Task, CONTROL_HZ};
use wam_core::video::{self, DecodeOptions};
use wam_core::workstation::{asset_path, AdaptRequest, Event, Model, Options, Outcome, PreviewRequest, RolloutRequest, VariantChoice, Workstation};

/// The model files every command loads.
#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// The WAM checkpoint [default: the shipped assets/wam.safetensors].
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Its frame autoencoder [default: the shipped assets/ae.safetensors].
    #[arg(long)]
    pub ae: Option<PathBuf>,
}

impl Default for ModelArgs {
    /// What the flags default to (for `wam` without a subcommand).
    fn default() -> Self {
        ModelArgs { model: None, ae: None }
    }
}

impl ModelArgs {
    /// The WAM checkpoint's path.
    pub fn model_path(&self) -> PathBuf {
        self.model.clone().unwrap_or_else(|| asset_path("wam.safetensors"))
    }
    fn ae_path(&self) -> PathBuf {
        self.ae.clone().unwrap_or_else(|| asset_path("ae.safetensors"))
    }
}

/// Where the skill memory library is.
#[derive(Args, Debug, Clone, Default)]
pub struct LibraryArgs {
    /// The memory library folder [default: $WAM_LIBRARY, else ~/.local/share/wam-ttt/memories].
    #[arg(long)]
    pub library: Option<PathBuf>,
}

impl LibraryArgs {
    /// The folder.
    pub fn dir(&self) -> PathBuf {
        self.library.clone().unwrap_or_else(Library::default_dir)
    }
}

/// A session on the model and library of the arguments.
pub fn session(m: &ModelArgs, l: &LibraryArgs, configure: impl FnOnce(&mut Options)) -> Result<Workstation> {
    let model = Model::load(&m.model_path(), &m.ae_path())?;
    let dir = l.dir();
    let mut opts = Options::for_library(&dir);
    configure(&mut opts);
    Ok(Workstation::new(model, &dir, opts)?)
}

/// Prints a job's events until it finishes; an error unless it finished.
fn follow(rx: &Receiver<Event>, print: &mut dyn FnMut(&Event)) -> Result<()> {
    for e in rx.iter() {
        print(&e);
        if let Event::Finished { outcome, .. } = e {
            return match outcome {
                Outcome::Done => Ok(()),
                Outcome::Cancelled => bail!("cancelled"),
                Outcome::Failed(why) => bail!(why),
            };
        }
    }
    bail!("the workstation stopped without finishing the job")
}

/// Adapt a skill memory from human videos (test-time training; only the fast weights move).
///
/// Example: `wam adapt --videos demo1.mp4 demo2.mp4 --task deliver-drink --variant right --save drink-right`
#[derive(Args, Debug)]
pub struct AdaptArgs {
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    library: LibraryArgs,
    /// Human videos (files or image folders).
    #[arg(long, num_args = 1.., required = true)]
    videos: Vec<PathBuf>,
    /// The task shown.
    #[arg(long)]
    task: Task,
    /// The variant the videos show, if known (lets `rollout` run "as shown").
    #[arg(long)]
    variant: Option<String>,
    /// Inner SGD steps N.
    #[arg(long, default_value_t = 1)]
    steps: usize,
    /// Step size η (default: the one the model was meta-trained with; the paper uses 0.01 at
    /// test time).
    #[arg(long)]
    eta: Option<f64>,
    /// KVM weight λ (default: the model's meta-training λ, else the paper's 0.04).
    #[arg(long)]
    lambda: Option<f64>,
    /// Weight of L_vg in the inner objective w L_vg + λ L_KVM (default 1, the paper's; 0: the
    /// KVM write alone).
    #[arg(long)]
    vg_weight: Option<f64>,
    /// Clips per video at most, evenly spread over it (default: as many as the model's
    /// meta-training wrote from each paired video, 4 for the shipped wam; else 16).
    #[arg(long)]
    max_clips: Option<usize>,
    /// Seed of the diffusion noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Continue adapting this library memory instead of starting from W_init.
    #[arg(long)]
    continue_from: Option<String>,
    /// Save the memory in the library under this name.
    #[arg(long)]
    save: Option<String>,
    /// Also (or instead) write it to this file.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace an existing memory or file of that name.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    rerun: crate::rerun_log::RerunArgs,
}

pub fn adapt(a: AdaptArgs) -> Result<()> {
    if a.save.is_none() && a.out.is_none() {
        bail!("nothing would keep the memory: pass --save NAME (library) or --out FILE");
    }
    if let Some(n) = &a.save {
        wam_core::memory::library::validate_name(n)?;
    }
    let variant = a.variant.as_deref().map(|v| a.task.variant(v)).transpose()?;
    let ws = session(&a.model, &a.library, |o| o.max_clips = a.max_clips)?;
    let log = a.rerun.start(&ws)?;
    let rx = ws.subscribe();
    for v in &a.videos {
        let bar = indicatif::ProgressBar::new(0);
        bar.set_style(
            indicatif::ProgressStyle::with_template("decoding {msg} [{bar:30}] {pos}/{len} frames, ETA {eta}").unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()).progress_chars("=> "),
        );
        bar.set_message(v.display().to_string());
        ws.load(v)?;
        let done = follow(&rx, &mut |e| {
            if let Event::Decoding { read, total } = e {
                bar.set_length(*total as u64);
                bar.set_position(*read as u64);
            }
        });
        bar.finish_and_clear();
        done?;
        let s = ws.session();
        let d = s.demos.last().context("demo just loaded")?;
        println!("{}: {} frames at {:.0} fps (source {:.0} fps)", v.display(), d.len(), d.fps, d.source_fps);
    }
    if let Some(c) = &a.continue_from {
        ws.apply_memory(c)?;
        println!("continuing from memory {c}");
    }
    let own = ws.adapt_config();
    let (eta, lambda, vg_weight) = (a.eta.unwrap_or(own.eta), a.lambda.unwrap_or(own.lambda), a.vg_weight.unwrap_or(own.vg_weight));
    let req = AdaptRequest { demos: vec![], task: a.task, variant, cfg: AdaptConfig { steps: a.steps, eta, lambda, seed: a.seed, vg_weight }, continue_current: a.continue_from.is_some() };
    println!("adapting (N = {}, η = {eta}, λ = {lambda}, L_vg weight {vg_weight})", a.steps);
    ws.adapt(req)?;
    follow(&rx, &mut |e| match e {
        Event::AdaptEncoding { demo, demos } => println!("  encoding video {}/{demos}", demo + 1),
        Event::AdaptProgress { step, loss_vg, loss_kvm, total, elapsed, .. } => {
            println!("  step {step:>3}: L_vg {loss_vg:.5}  L_KVM {loss_kvm:.5}  total {total:.5}  ({:.1} s)", elapsed.as_secs_f64())
        }
        Event::AdaptDone { loss_before, loss_after, stats } => {
            println!("L_adapt {loss_before:.5} → {loss_after:.5}");
            if loss_after > loss_before {
                // A rising objective reads like a failure; say when it is the trained behaviour.
                if (a.steps, eta, lambda) == (own.steps, own.eta, own.lambda) {
                    println!("  (the objective rises: this is the inner step the model was meta-trained with, which overshoots the KVM fit; the memory is what meta-training taught the step to write, docs/results.md §12)");
                } else {
                    println!("  (the objective rises: the step overshoots; a smaller --eta writes a memory that fits the demos better, though not the one the model was meta-trained to read)");
                }
            }
            let list = |v: &[f64]| v.iter().map(|x| format!("{x:.2e}")).collect::<Vec<_>>().join(", ");
            println!("memory: ‖W_N − W_init‖ / ‖W_init‖ per TTT block: {}; TTT residual / block output on the demos: {}", list(&stats.change), list(&stats.residual_share));
        }
        _ => {}
    })?;
    let fp = ws.model().fingerprint.clone();
    if let Some(n) = &a.save {
        let p = ws.save_memory(n, a.force)?;
        println!("saved memory {n} for model {fp} in {}", p.display());
    }
    if let Some(out) = &a.out {
        let m = ws.session().memory.clone().context("no memory after adaptation")?;
        m.write(out, a.force).map_err(|e| match e {
            wam_core::memory::MemoryError::Exists(_) => wam_core::memory::MemoryError::FileExists(out.clone()),
            e => e,
        })?;
        println!("wrote {} for model {fp}", out.display());
    }
    finish_log(log, &a.rerun)
}

/// What the policy commands share: the model, the memory, the task and scene, the sampler.
#[derive(Args, Debug)]
pub struct PolicyArgs {
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    library: LibraryArgs,
    /// Memory to read: a library name or a .safetensors file (none: the WAM without memory).
    #[arg(long)]
    memory: Option<String>,
    /// Task.
    #[arg(long)]
    task: Task,
    /// Setting of the scene.
    #[arg(long, default_value = "new")]
    setting: Setting,
    /// Scene seed (of the first episode, for rollouts).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Euler steps of the sampler.
    #[arg(long, default_value_t = 8)]
    ode_steps: usize,
    /// Memory guidance weight w (1: the paper's sampler): each Euler step also runs the model
    /// with the unwritten memory and follows v_init + w·(v_memory − v_init). Needs --memory.
    #[arg(long, default_value_t = 1.0)]
    guidance: f64,
    #[command(flatten)]
    rerun: crate::rerun_log::RerunArgs,
}

impl PolicyArgs {
    fn session(&self) -> Result<Workstation> {
        crate::eval_cmd::check_guidance(self.guidance)?;
        if self.guidance != 1.0 && self.memory.is_none() {
            anyhow::bail!("--guidance {} guides the policy by its memory: give one with --memory", self.guidance);
        }
        let ws = session(&self.model, &self.library, |o| {
            o.ode_steps = self.ode_steps;
            o.guidance = self.guidance;
        })?;
        if let Some(m) = &self.memory {
            let as_file = Path::new(m);
            let meta = if m.ends_with(".safetensors") || m.contains('/') { ws.apply_memory_file(as_file).with_context(|| format!("loading the memory file {m}"))? } else { ws.apply_memory(m)? };
            println!(
                "memory {}: {} ({}), L_adapt {}",
                if meta.name.is_empty() { m } else { &meta.name },
                meta.task,
                meta.variant.as_deref().unwrap_or("variant unknown"),
                meta.loss_after.map(|l| format!("{l:.4}")).unwrap_or("-".into())
            );
        }
        Ok(ws)
    }
}

/// Preview the robot video the WAM imagines (with a memory, if given), decoded to pixels.
///
/// Example: `wam imagine --memory drink-right --task deliver-drink --setting new --out preview.mp4`
#[derive(Args, Debug)]
pub struct ImagineArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    /// Policy calls to imagine.
    #[arg(long, default_value_t = 6)]
    chunks: usize,
    /// A human demo to show side by side.
    #[arg(long)]
    demo: Option<PathBuf>,
    /// Output video.
    #[arg(long, default_value = "preview.mp4")]
    out: PathBuf,
}

pub fn imagine(a: ImagineArgs) -> Result<()> {
    let p = &a.policy;
    let ws = p.session()?;
    let log = p.rerun.start(&ws)?;
    let rx = ws.subscribe();
    ws.preview(PreviewRequest { task: p.task, setting: p.setting, seed: p.seed, chunks: a.chunks, use_memory: true })?;
    follow(&rx, &mut |_| {})?;
    let mut frames: Vec<_> = ws.session().preview.clone().context("no preview")?.iter().map(|f| (**f).clone()).collect();
    if let Some(d) = &a.demo {
        let res = ws.model().resolution();
        let demo = video::decode(d, &DecodeOptions { size: Some((res, res)), fps: Some(CONTROL_HZ as f64), ..Default::default() })?.frames;
        frames = frames.iter().enumerate().map(|(i, f)| video::montage(&[demo[i.min(demo.len() - 1)].clone(), f.clone()], 2)).collect::<Result<_, _>>()?;
    }
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    video::encode(&a.out, &frames, CONTROL_HZ as f64)?;
    println!("wrote {}: {} frames imagined{}", a.out.display(), frames.len(), if a.demo.is_some() { " (human demo on the left)" } else { "" });
    finish_log(log, &p.rerun)
}

/// Roll the policy out closed-loop in the simulator and score it with the task's rubric.
///
/// Example: `wam rollout --memory drink-right --task deliver-drink --setting new --episodes 3 --video out.mp4`
#[derive(Args, Debug)]
pub struct RolloutArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    /// The variant the rubric expects (name or index) [default: the one the memory's demos show].
    #[arg(long)]
    variant: Option<String>,
    /// Episodes (scene seeds seed, seed+1, …).
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Control steps per episode (default: the task's horizon, about twice the expert's).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Actions executed from each sampled chunk.
    #[arg(long, default_value_t = 4)]
    execute: usize,
    /// Video of the first episode.
    #[arg(long)]
    video: Option<PathBuf>,
    /// Write every control step of every episode to this JSON-lines file: episode, seed, step,
    /// progress, proprioception (`observation.state`), the action executed, each object's
    /// position (the bodies named `obj_*`) and each fixture's (`fix_*`: pads, marks, boxes), to
    /// see where a rollout goes wrong.
    #[arg(long)]
    trace: Option<PathBuf>,
}

pub fn rollout(a: RolloutArgs) -> Result<()> {
    let p = &a.policy;
    let ws = p.session()?;
    let choice = match &a.variant {
        Some(v) => VariantChoice::Index(p.task.variant(v)?),
        None => VariantChoice::AsShown,
    };
    let variant = ws.resolve_variant(p.task, choice).map_err(|e| anyhow::anyhow!("{e} (--variant)"))?;
    let log = p.rerun.start(&ws)?;
    let rx = ws.subscribe();
    let mut trace = match &a.trace {
        Some(path) => {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)?;
            }
            Some(std::io::BufWriter::new(std::fs::File::create(path).with_context(|| format!("creating the trace {}", path.display()))?))
        }
        None => None,
    };
    let mut total = 0.0;
    let episodes = a.episodes.max(1);
    for e in 0..episodes {
        let seed = p.seed + e as u64;
        let t0 = std::time::Instant::now();
        let choice = variant.map(VariantChoice::Index).unwrap_or(VariantChoice::AsShown);
        let req = RolloutRequest { variant: choice, max_steps: a.max_steps.unwrap_or(p.task.horizon()), execute: a.execute, ..RolloutRequest::new(p.task, p.setting, seed) };
        ws.rollout(req)?;
        let mut steps = Vec::new();
        follow(&rx, &mut |e| match e {
            Event::Milestone { step, name, .. } => println!("  step {step:>4}: {name}"),
            Event::SimState { poses, progress, state, action } if trace.is_some() && !action.is_empty() => steps.push((poses.clone(), *progress, state.clone(), action.clone())),
            _ => {}
        })?;
        let s = ws.session();
        let r = s.rollout.as_ref().context("no rollout")?;
        if let Some(w) = trace.as_mut() {
            write_trace(w, e, seed, &r.scene, &steps).context("writing the trace")?;
        }
        total += r.score.progress;
        let v = r.task.variants();
        let performed = r.performed.map(|p| v[p]).unwrap_or("none");
        match r.shown {
            Some(s) => {
                println!("episode {e} (seed {seed}): progress {:.2} after {} steps ({:.1} s); shown {}, performed {performed}", r.score.progress, r.poses.len(), t0.elapsed().as_secs_f64(), v[s])
            }
            None => println!(
                "episode {e} (seed {seed}): performed {performed}, un-gated progress {:.2} after {} steps ({:.1} s) (the memory does not record its demos' variant)",
                r.score.progress,
                r.poses.len(),
                t0.elapsed().as_secs_f64()
            ),
        }
        for m in &r.score.milestones {
            println!("  [{}] {:.2}  {}", if m.reached_at.is_some() { "x" } else { " " }, m.weight, m.name);
        }
        if let (Some(path), 0) = (&a.video, e) {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)?;
            }
            let frames: Vec<_> = r.frames.iter().map(|f| (**f).clone()).collect();
            video::encode(path, &frames, CONTROL_HZ as f64)?;
            println!("wrote {}", path.display());
        }
    }
    println!("mean progress {:.3} over {episodes} episodes ({} / {} / {})", total / episodes as f64, p.task, variant.map(|v| p.task.variants()[v]).unwrap_or("variant as performed"), p.setting);
    if let (Some(mut w), Some(path)) = (trace, &a.trace) {
        std::io::Write::flush(&mut w)?;
        println!("wrote the trace of every step to {}", path.display());
    }
    finish_log(log, &p.rerun)
}

/// One rollout step as the trace records it: the body poses, progress, state and action.
type TraceStep = (std::sync::Arc<wam_core::sim::describe::PoseFrame>, f64, Vec<f32>, Vec<f64>);

/// Writes one episode's steps as JSON lines (see `RolloutArgs::trace`).
fn write_trace(w: &mut impl std::io::Write, episode: usize, seed: u64, scene: &wam_core::sim::describe::SceneDescription, steps: &[TraceStep]) -> Result<()> {
    let bodies = |prefix: &str| -> Vec<(usize, String)> { scene.bodies.iter().enumerate().filter_map(|(i, b)| b.name.strip_prefix(prefix).map(|n| (i, n.to_string()))).collect() };
    let (objects, fixtures) = (bodies("obj_"), bodies("fix_"));
    let positions = |poses: &wam_core::sim::describe::PoseFrame, named: &[(usize, String)]| -> serde_json::Map<String, serde_json::Value> {
        named.iter().filter_map(|(i, n)| poses.poses.get(*i).map(|p| (n.clone(), serde_json::json!(p.pos)))).collect()
    };
    for (poses, progress, state, action) in steps {
        let line = serde_json::json!({"episode": episode, "seed": seed, "step": poses.step, "progress": progress, "state": state, "action": action,
            "objects": positions(poses, &objects), "fixtures": positions(poses, &fixtures)});
        writeln!(w, "{line}")?;
    }
    Ok(())
}

/// Flushes a Rerun log and says where it went.
pub fn finish_log(log: Option<crate::rerun_log::Logger>, a: &crate::rerun_log::RerunArgs) -> Result<()> {
    if let Some(l) = log {
        l.finish()?;
        match (&a.rerun, &a.rerun_connect) {
            (Some(f), _) => println!("logged the session to {} (open it with `rerun {}`)", f.display(), f.display()),
            (None, Some(addr)) => println!("streamed the session to the Rerun viewer at {addr}"),
            _ => {}
        }
    }
    Ok(())
}
