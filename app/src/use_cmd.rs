//! `wam adapt`, `wam imagine`, `wam rollout`: use a trained WAM.

use anyhow::{Context, Result};
use clap::Args;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;
use wam_core::model::adapt::{adapt as run_adapt, AdaptConfig};
use wam_core::model::ae::TrainedAe;
use wam_core::model::candle_core::{Device, Tensor};
use wam_core::model::memory;
use wam_core::model::policy::{self, Policy};
use wam_core::model::samples::{goal_of, video_clips};
use wam_core::model::stages::TrainedWam;
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task, CONTROL_HZ};
use wam_core::video::{self, DecodeOptions};

/// The model files every command loads.
#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// The WAM checkpoint.
    #[arg(long, default_value = "assets/wam.safetensors")]
    model: PathBuf,
    /// Its frame autoencoder.
    #[arg(long, default_value = "assets/ae.safetensors")]
    ae: PathBuf,
    /// Control steps between context frames (as in training).
    #[arg(long, default_value_t = 4)]
    frame_stride: usize,
}

struct Loaded {
    wam: TrainedWam,
    ae: TrainedAe,
}

fn load(m: &ModelArgs) -> Result<Loaded> {
    let dev = Device::Cpu;
    let ae = TrainedAe::load(&m.ae, &dev).with_context(|| format!("loading the autoencoder {}", m.ae.display()))?;
    let wam = TrainedWam::load(&m.model, &dev).with_context(|| format!("loading the model {}", m.model.display()))?;
    let afp = ae.fingerprint.clone().unwrap_or_default();
    if wam.ae_fingerprint != afp {
        anyhow::bail!("{} was trained on autoencoder {}, but {} is {afp}", m.model.display(), wam.ae_fingerprint, m.ae.display());
    }
    Ok(Loaded { wam, ae })
}

/// Adapt a skill memory from human videos (test-time training; only the fast weights move).
///
/// Example: `wam adapt --videos demo1.mp4 demo2.mp4 --task deliver-drink --out mem.safetensors`
#[derive(Args, Debug)]
pub struct AdaptArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Human videos (files or image folders).
    #[arg(long, num_args = 1.., required = true)]
    videos: Vec<PathBuf>,
    /// The task shown.
    #[arg(long)]
    task: Task,
    /// Inner SGD steps N.
    #[arg(long, default_value_t = 1)]
    steps: usize,
    /// Step size η (paper: 0.01 at test time).
    #[arg(long, default_value_t = 0.01)]
    eta: f64,
    /// KVM weight λ.
    #[arg(long, default_value_t = 0.04)]
    lambda: f64,
    /// Clips per video at most.
    #[arg(long, default_value_t = 16)]
    max_clips: usize,
    /// Seed of the diffusion noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output memory file.
    #[arg(long)]
    out: PathBuf,
}

fn file_hash(p: &Path) -> String {
    let mut h = Sha256::new();
    if p.is_file() {
        if let Ok(b) = std::fs::read(p) {
            h.update(&b);
        }
    }
    h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect()
}

pub fn adapt(a: AdaptArgs) -> Result<()> {
    let t0 = Instant::now();
    let l = load(&a.model)?;
    let res = l.ae.ae.cfg.resolution as u32;
    let pol = Policy { wam: &l.wam.wam, ae: &l.ae, fast: None, stride: a.model.frame_stride, ode_steps: 1, goal: goal_of(a.task.name()) };
    let mut clips = Vec::new();
    let mut frames_total = 0;
    for v in &a.videos {
        let vid = video::decode(v, &DecodeOptions { size: Some((res, res)), fps: Some(CONTROL_HZ as f64), ..Default::default() })?;
        frames_total += vid.frames.len();
        let lat = Tensor::stack(&vid.frames.iter().map(|f| pol.encode(f)).collect::<Result<Vec<_>, _>>()?, 0)?;
        clips.push(video_clips(&lat, &l.wam.wam.cfg, a.model.frame_stride, a.max_clips)?);
        println!("{}: {} frames at {:.0} fps (source {:.0} fps)", v.display(), vid.frames.len(), vid.fps, vid.source_fps);
    }
    let videos = Tensor::cat(&clips, 0)?;
    let goal = Tensor::new(vec![goal_of(a.task.name()); videos.dim(0)?].as_slice(), &Device::Cpu)?;
    let cfg = AdaptConfig { steps: a.steps, eta: a.eta, lambda: a.lambda, seed: a.seed };
    println!("adapting on {} clips (N = {}, η = {}, λ = {})", videos.dim(0)?, cfg.steps, cfg.eta, cfg.lambda);
    let (mem, trace) = run_adapt(&l.wam.wam, &videos, &goal, &cfg, &mut |s| {
        println!("  step {:>3}: L_vg {:.5}  L_KVM {:.5}  total {:.5}", s.step, s.loss_vg, s.loss_kvm, s.total);
    }, &AtomicBool::new(false))?;
    let mut meta = BTreeMap::new();
    meta.insert("task".into(), a.task.name().into());
    meta.insert("instruction".into(), a.task.instruction().into());
    meta.insert("steps".into(), cfg.steps.to_string());
    meta.insert("eta".into(), cfg.eta.to_string());
    meta.insert("lambda".into(), cfg.lambda.to_string());
    meta.insert("loss_before".into(), format!("{:.6}", trace[0].total));
    meta.insert("loss_after".into(), format!("{:.6}", trace[trace.len() - 1].total));
    meta.insert("videos".into(), a.videos.iter().map(|v| format!("{} ({})", v.display(), file_hash(v))).collect::<Vec<_>>().join("; "));
    meta.insert("created".into(), std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0).to_string());
    let fp = l.wam.fingerprint.clone().unwrap_or_default();
    memory::save(&a.out, &mem, &fp, &meta)?;
    println!("wrote {} for model {fp}: {frames_total} frames, L_adapt {:.5} → {:.5} in {:.1} s", a.out.display(), trace[0].total, trace[trace.len() - 1].total, t0.elapsed().as_secs_f64());
    Ok(())
}

fn load_memory(l: &Loaded, p: &Option<PathBuf>) -> Result<Option<Vec<wam_core::model::ttt::FastWeights>>> {
    match p {
        None => Ok(None),
        Some(p) => {
            let fp = l.wam.fingerprint.clone().unwrap_or_default();
            Ok(Some(memory::load(p, &fp, &Device::Cpu).with_context(|| format!("loading the memory {}", p.display()))?.0))
        }
    }
}

/// What the policy commands share: the model, the memory, the task and scene, the sampler.
#[derive(Args, Debug)]
pub struct PolicyArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Memory to read (none: the WAM without TTT memory).
    #[arg(long)]
    memory: Option<PathBuf>,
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
}

impl PolicyArgs {
    fn policy<'a>(&self, l: &'a Loaded) -> Result<Policy<'a>> {
        Ok(Policy { wam: &l.wam.wam, ae: &l.ae, fast: load_memory(l, &self.memory)?, stride: self.model.frame_stride, ode_steps: self.ode_steps, goal: goal_of(self.task.name()) })
    }
    fn spec(&self, l: &Loaded, seed: u64) -> SceneSpec {
        SceneSpec { task: self.task, setting: self.setting, embodiment: Embodiment::Robot, seed, resolution: l.ae.ae.cfg.resolution as u32 }
    }
}

/// Preview the robot video the WAM imagines (with a memory, if given), decoded to pixels.
///
/// Example: `wam imagine --memory mem.safetensors --task deliver-drink --setting new --out preview.mp4`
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
    let l = load(&a.policy.model)?;
    let pol = a.policy.policy(&l)?;
    let res = l.ae.ae.cfg.resolution as u32;
    let spec = a.policy.spec(&l, a.policy.seed);
    let mut frames = policy::imagine(&pol, spec, a.chunks, a.policy.seed).map_err(|e| anyhow::anyhow!("{e}"))?;
    if let Some(d) = &a.demo {
        let demo = video::decode(d, &DecodeOptions { size: Some((res, res)), fps: Some(CONTROL_HZ as f64), ..Default::default() })?.frames;
        frames = frames.iter().enumerate().map(|(i, f)| video::montage(&[demo[i.min(demo.len() - 1)].clone(), f.clone()], 2)).collect::<Result<_, _>>()?;
    }
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    video::encode(&a.out, &frames, CONTROL_HZ as f64)?;
    println!("wrote {}: {} frames imagined{}", a.out.display(), frames.len(), if a.demo.is_some() { " (human demo on the left)" } else { "" });
    Ok(())
}

/// Roll the policy out closed-loop in the simulator and score it with the task's rubric.
///
/// Example: `wam rollout --memory mem.safetensors --task deliver-drink --variant right --setting new --episodes 3 --video out.mp4`
#[derive(Args, Debug)]
pub struct RolloutArgs {
    #[command(flatten)]
    policy: PolicyArgs,
    /// The variant the rubric expects.
    #[arg(long, default_value = "0")]
    variant: String,
    /// Episodes (scene seeds seed, seed+1, …).
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Control steps per episode.
    #[arg(long, default_value_t = 200)]
    max_steps: usize,
    /// Actions executed from each sampled chunk.
    #[arg(long, default_value_t = 4)]
    execute: usize,
    /// Video of the first episode.
    #[arg(long)]
    video: Option<PathBuf>,
}

pub fn rollout(a: RolloutArgs) -> Result<()> {
    let l = load(&a.policy.model)?;
    let p = &a.policy;
    let variant = p.task.variant(&a.variant)?;
    let pol = p.policy(&l)?;
    let mut total = 0.0;
    for e in 0..a.episodes.max(1) {
        let seed = p.seed + e as u64;
        let spec = p.spec(&l, seed);
        let t0 = Instant::now();
        let r = policy::rollout(&pol, spec, variant, a.max_steps, a.execute, seed, e == 0 && a.video.is_some(), &mut |t, m| println!("  step {t:>4}: {m}"), &AtomicBool::new(false))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        total += r.score.progress;
        println!("episode {e} (seed {seed}): progress {:.2} after {} steps ({:.1} s)", r.score.progress, r.steps, t0.elapsed().as_secs_f64());
        for m in &r.score.milestones {
            println!("  [{}] {:.2}  {}", if m.reached_at.is_some() { "x" } else { " " }, m.weight, m.name);
        }
        if let (Some(p), false) = (&a.video, r.frames.is_empty()) {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)?;
            }
            video::encode(p, &r.frames, CONTROL_HZ as f64)?;
            println!("wrote {}", p.display());
        }
    }
    println!("mean progress {:.3} over {} episodes ({} / {} / {})", total / a.episodes.max(1) as f64, a.episodes.max(1), p.task, p.task.variants()[variant], p.setting);
    Ok(())
}
