//! The evaluation harness (paper Table 1/2, §4.4): trials of (method, task, setting, index),
//! each a fresh scene seed and a shown variant, human videos of that variant recorded in the
//! deployment setting, adaptation for the methods that adapt, a closed-loop rollout scored by
//! the task's rubric, and which variant the robot actually performed. Trials are independent
//! and keyed, so a run resumes from its JSONL file and runs in parallel.

use crate::model::adapt::AdaptConfig;
use crate::model::ae::TrainedAe;
use crate::model::pipeline::{memory_from_videos, videos_to_clips, weights_digest, DEMO_CLIPS};
use crate::model::policy::{rollout, Combine, Policy, RolloutEvent};
use crate::model::samples::goal_index;
use crate::model::stages::TrainedWam;
use crate::model::ttt::FastWeights;
use crate::sim::expert::{human_episode, robot_episode, RecordOptions};
use crate::sim::rubric::{score, Frame};
use crate::sim::scene::Layout;
use crate::sim::world::ACTION_DIM;
use crate::sim::{Embodiment, SceneSpec, Setting, Task, World};
use candle_core::Device;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// The comparison set: the paper's methods and ablations, plus the `oracle` diagnostic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The pretrained WAM, no human data at test time.
    NoTtt,
    /// Co-trained on robot data + human videos, no TTT branch.
    Cotrain,
    /// Human video tokens in context.
    Icl,
    /// Low-rank adapters adapted at test time.
    Lora,
    /// TTT branch adapted at test time, never meta-trained.
    NoMeta,
    /// WAM-TTT with λ = 0.
    NoKvm,
    /// The full method.
    WamTtt,
    /// Diagnostic, not a paper baseline: the WAM told the variant in its goal (the ceiling
    /// that steering by a human video aims for); no human data.
    Oracle,
}

impl Method {
    /// Every method, in the report's order.
    pub const ALL: [Method; 8] = [Method::NoTtt, Method::Cotrain, Method::Icl, Method::Lora, Method::NoMeta, Method::NoKvm, Method::WamTtt, Method::Oracle];

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Method::NoTtt => "no-ttt",
            Method::Cotrain => "cotrain",
            Method::Icl => "icl",
            Method::Lora => "lora",
            Method::NoMeta => "no-meta",
            Method::NoKvm => "no-kvm",
            Method::WamTtt => "wam-ttt",
            Method::Oracle => "oracle",
        }
    }

    /// The checkpoint it runs (in the model folder) and what it does with the human videos.
    pub fn recipe(self) -> (&'static str, Uses) {
        match self {
            Method::NoTtt => ("wam-pretrain.safetensors", Uses::Nothing),
            Method::Cotrain => ("wam-cotrain.safetensors", Uses::Nothing),
            Method::Icl => ("wam-icl.safetensors", Uses::Context),
            Method::Lora => ("wam-lora.safetensors", Uses::Memory { kvm: false }),
            Method::NoMeta => ("wam-pretrain.safetensors", Uses::Memory { kvm: true }),
            Method::NoKvm => ("wam-no-kvm.safetensors", Uses::Memory { kvm: false }),
            Method::WamTtt => ("wam.safetensors", Uses::Memory { kvm: true }),
            Method::Oracle => ("wam-oracle.safetensors", Uses::Nothing),
        }
    }
}

/// What a method does with the human videos at test time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Uses {
    /// Nothing: they are not recorded.
    Nothing,
    /// Adapts fast weights (TTT memory or low-rank adapter) with N SGD steps of L_vg + λ L_KVM.
    Memory {
        /// Whether the KVM term is used (with the model's meta-training λ, else the paper's
        /// 0.04); without it λ = 0.
        kvm: bool,
    },
    /// Reads their clips in context.
    Context,
}

impl std::str::FromStr for Method {
    type Err = EvalError;
    fn from_str(s: &str) -> Result<Method, EvalError> {
        Method::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| EvalError::UnknownMethod(s.into()))
    }
}

/// Why a method cannot be loaded or a trial cannot run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Not one of [`Method::ALL`].
    #[error("unknown method {0:?}; the methods are {all}", all = Method::ALL.map(|m| m.name()).join(", "))]
    UnknownMethod(String),
    /// The method's checkpoint is not in the model folder.
    #[error("{method} needs {} (not trained yet: scripts/train-default.sh makes it)", path.display())]
    NotTrained {
        /// The method's name.
        method: &'static str,
        /// The checkpoint it needs.
        path: PathBuf,
    },
    /// A checkpoint could not be read.
    #[error(transparent)]
    Checkpoint(#[from] crate::model::checkpoint::CheckpointError),
    /// An in-context method's checkpoint has no context clips.
    #[error("{0} is not an in-context model")]
    NotInContext(&'static str),
    /// The human demo could not be recorded.
    #[error("recording the human demo: {0}")]
    Sim(#[from] crate::sim::SimError),
    /// A tensor operation failed (adaptation, encoding).
    #[error(transparent)]
    Model(#[from] candle_core::Error),
    /// The test-time pipeline or the rollout failed.
    #[error(transparent)]
    Policy(#[from] crate::model::policy::PolicyError),
}

/// Which variant a rollout performed: the one whose rubric it satisfies strictly best, or
/// none when no variant-specific milestone separates them (e.g. it only grasped).
pub fn performed_variant(layout: &Layout, frames: &[Frame]) -> Option<usize> {
    let n = layout.task.variants().len();
    let p: Vec<f64> = (0..n).map(|v| score(layout, v, frames).progress).collect();
    let best = p.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let winners: Vec<usize> = (0..n).filter(|v| (p[*v] - best).abs() < 1e-9).collect();
    (winners.len() == 1).then_some(winners[0])
}

/// One trial's identity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct TrialKey {
    /// Method.
    pub method: Method,
    /// Task.
    pub task: Task,
    /// Setting of the rollout (and the human videos).
    pub setting: Setting,
    /// Index within (method, task, setting).
    pub index: usize,
    /// Human videos shown (the same scene and variant for every count: demo d is the same
    /// video in every trial that has it).
    #[serde(default = "one")]
    pub demos: usize,
    /// The memory-swap partner of trial `index`: the same scene, shown the next variant
    /// instead (so the pair tells whether what the robot does follows what it was shown).
    #[serde(default)]
    pub swap: bool,
}

fn one() -> usize {
    1
}

fn unit() -> f64 {
    1.0
}

/// Settings of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Seed of the test seed range: trial i uses scene seed `seed + i` (the same scene and
    /// variant for every method, so methods are compared on identical trials).
    pub seed: u64,
    /// Control steps per rollout (`None`: the task's horizon).
    pub max_steps: Option<usize>,
    /// Actions executed per chunk.
    pub execute: usize,
    /// Euler steps.
    pub ode_steps: usize,
    /// Action chunks sampled per policy call.
    #[serde(default = "one")]
    pub samples: usize,
    /// How they become the chunk executed (absent in runs made before it existed: the mean).
    #[serde(default)]
    pub combine: Combine,
    /// Scale of the sampler's starting noise (1: a draw from the learned distribution).
    #[serde(default = "unit")]
    pub temperature: f64,
    /// Memory guidance weight (1: the plain sampler; [`crate::model::wam::Guidance`]).
    #[serde(default = "unit")]
    pub guidance: f64,
    /// TTT inner steps N and step size η.
    pub steps: usize,
    /// Step size η (`None`: each model's meta-training η).
    pub eta: Option<f64>,
    /// KVM weight λ (`None`: each model's meta-training λ; `no-kvm` and `lora` always 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lambda: Option<f64>,
    /// Clips each human video writes into a memory, evenly spread over it (`None`: each
    /// model's own, [`TrainedWam::clips_per_video`]). Not serialised when unset, so runs made
    /// before it existed resume (those with a model meta-trained on spread clips then used 16).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clips: Option<usize>,
    /// Weight of L_vg in the test-time inner objective (`None`: each model's,
    /// [`AdaptConfig::vg_weight`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vg_weight: Option<f64>,
    /// A diagnostic, not the benchmark: the scripted expert of the shown variant acts for the
    /// first this many control steps, then the policy takes over (a rollout that then does the
    /// task fails by compounding error before that step, not at the decision after it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert_prefix: Option<usize>,
}

impl EvalConfig {
    /// `wam eval`'s defaults from scene seed `seed`: the task's horizon, 4 of each 8-action
    /// chunk executed, one draw of 8 Euler steps at temperature 1, one inner step, and every
    /// model's own inner loop.
    pub fn with_seed(seed: u64) -> EvalConfig {
        EvalConfig {
            seed,
            max_steps: None,
            execute: 4,
            ode_steps: 8,
            samples: 1,
            combine: Combine::Mean,
            temperature: 1.0,
            guidance: 1.0,
            steps: 1,
            eta: None,
            lambda: None,
            clips: None,
            vg_weight: None,
            expert_prefix: None,
        }
    }
}

/// A finished trial.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrialResult {
    /// Which trial.
    pub key: TrialKey,
    /// Scene seed.
    pub seed: u64,
    /// The variant the human videos showed (and the rubric judged against).
    pub shown: String,
    /// The variant performed, if one was.
    pub performed: Option<String>,
    /// Rubric progress in [0, 1].
    pub progress: f64,
    /// The control step at which each of the shown variant's milestones was reached, in the
    /// rubric's order (`None`: never): where a rollout that fell short stopped.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub reached_at: Vec<Option<usize>>,
    /// Adaptation time (s), 0 for methods that do not adapt.
    pub adapt_s: f64,
    /// Bytes of what the method keeps from the videos at test time: the fast weights, or for
    /// `icl` the keys and values of the context tokens at every block (its KV cache).
    pub memory_bytes: usize,
    /// The memory's weights digest ([`weights_digest`]), for the methods that adapt one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub memory_digest: Option<String>,
    /// Rollout time (s).
    pub rollout_s: f64,
}

impl TrialResult {
    /// Whether the robot performed the shown variant.
    pub fn steered(&self) -> bool {
        self.performed.as_deref() == Some(self.shown.as_str())
    }
}

/// The scene seed and shown variant of trial `index` (method-independent).
pub fn trial_scene(cfg: &EvalConfig, task: Task, index: usize) -> (u64, usize) {
    let seed = cfg.seed + index as u64;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5445_5354);
    (seed, rng.gen_range(0..task.variants().len()))
}

/// A method's model, loaded.
pub struct Loaded {
    /// The WAM.
    pub wam: TrainedWam,
    /// Its autoencoder.
    pub ae: TrainedAe,
}

/// Loads the checkpoint a method runs from a model folder; a missing one says how to make it.
pub fn load_method(dir: &Path, m: Method) -> Result<Loaded, EvalError> {
    let (file, _) = m.recipe();
    let p: PathBuf = dir.join(file);
    if !p.exists() {
        return Err(EvalError::NotTrained { method: m.name(), path: p });
    }
    let dev = Device::Cpu;
    // Frozen: at test time only the fast weights ever carry a gradient.
    let wam = TrainedWam::load(&p, &dev)?.frozen()?;
    let ae = TrainedAe::load(&dir.join("ae.safetensors"), &dev)?.frozen(&dev)?;
    Ok(Loaded { wam, ae })
}

/// The memory a trial of a memory method adapts from its human videos: the test-time pipeline
/// with the model's own inner loop (η, λ) unless `cfg` overrides η, λ = 0 without the KVM
/// term (`no-kvm`), and the trial's scene seed as the inner loop's noise seed.
pub fn trial_memory(model: &Loaded, cfg: &EvalConfig, kvm: bool, task: Task, videos: &[Vec<crate::sim::world::Image>], seed: u64) -> Result<Vec<FastWeights>, EvalError> {
    let pol = Policy {
        wam: &model.wam.wam,
        ae: &model.ae,
        fast: None,
        context: None,
        stride: model.wam.wam.cfg.frame_stride,
        ode_steps: cfg.ode_steps,
        goal: 0,
        samples: 1,
        combine: Combine::Mean,
        temperature: 1.0,
        guidance: 1.0,
    };
    let (acfg, clips) = trial_inner_loop(&model.wam, cfg, kvm);
    let adapted = memory_from_videos(&pol, videos, task, &AdaptConfig { seed, ..acfg }, clips, None, &mut |_| {}, &AtomicBool::new(false))?;
    Ok(adapted.ok_or_else(never_cancelled)?.fast)
}

/// The inner loop (seed 0; each trial uses its scene seed) and the clips per video a memory
/// method's trials write their memories with: the model's own unless `cfg` overrides them.
pub fn trial_inner_loop(wam: &TrainedWam, cfg: &EvalConfig, kvm: bool) -> (AdaptConfig, usize) {
    let own = wam.adapt_config();
    let acfg =
        AdaptConfig { steps: cfg.steps, eta: cfg.eta.unwrap_or(own.eta), lambda: if kvm { cfg.lambda.unwrap_or(own.lambda) } else { 0.0 }, seed: 0, vg_weight: cfg.vg_weight.unwrap_or(own.vg_weight) };
    (acfg, cfg.clips.unwrap_or(wam.clips_per_video()))
}

/// What a method's trials in a run came from: its checkpoint and, for a memory method, the
/// inner loop and clip count its memories were written with. Two runs with equal
/// [`EvalConfig`]s still differ when a checkpoint was retrained or a model default changed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodRecord {
    /// The checkpoint's fingerprint.
    pub checkpoint: String,
    /// The test-time inner loop (memory methods).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inner: Option<AdaptConfig>,
    /// Clips per human video (memory methods).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clips: Option<usize>,
}

impl MethodRecord {
    /// The record of a loaded method under `cfg`.
    pub fn of(m: Method, wam: &TrainedWam, cfg: &EvalConfig) -> MethodRecord {
        let checkpoint = wam.fingerprint.clone().unwrap_or_default();
        match m.recipe().1 {
            Uses::Memory { kvm } => {
                let (inner, clips) = trial_inner_loop(wam, cfg, kvm);
                MethodRecord { checkpoint, inner: Some(inner), clips: Some(clips) }
            }
            _ => MethodRecord { checkpoint, inner: None, clips: None },
        }
    }
}

/// A run's `config.json`: its settings and what each method's trials came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// The run's settings.
    pub config: EvalConfig,
    /// Per method.
    pub methods: std::collections::BTreeMap<Method, MethodRecord>,
}

impl RunRecord {
    /// Whether the trials recorded under `self` can be resumed by a run recorded as `new`:
    /// the settings are the same and so is every method both ran. On success, the record of
    /// the resumed run (methods of either); else why not.
    pub fn resume_with(&self, new: &RunRecord) -> Result<RunRecord, String> {
        if self.config != new.config {
            return Err("its trials were run with other settings".into());
        }
        let mut methods = self.methods.clone();
        for (m, r) in &new.methods {
            match self.methods.get(m) {
                Some(old) if old != r => {
                    return Err(format!(
                        "its {} trials came from {} (checkpoint {}), this run's would come from {} (checkpoint {})",
                        m.name(),
                        describe(old),
                        old.checkpoint,
                        describe(r),
                        r.checkpoint
                    ))
                }
                _ => {
                    methods.insert(*m, r.clone());
                }
            }
        }
        Ok(RunRecord { config: new.config.clone(), methods })
    }
}

fn describe(r: &MethodRecord) -> String {
    match (&r.inner, r.clips) {
        (Some(i), Some(c)) => format!("N = {}, η = {}, λ = {}, L_vg weight {}, {c} clips a video", i.steps, i.eta, i.lambda, i.vg_weight),
        _ => "no memory".into(),
    }
}

// Trials are never cancelled: the pipeline's flag stays down, so its `None` cannot come back.
fn never_cancelled() -> EvalError {
    EvalError::Model(candle_core::Error::Msg("adaptation stopped although nothing cancelled it".into()))
}

/// Runs one trial.
pub fn run_trial(model: &Loaded, cfg: &EvalConfig, key: TrialKey) -> Result<TrialResult, EvalError> {
    run_trial_observed(model, cfg, key, &mut |_| {}, &mut |_| None, &AtomicBool::new(false))
}

/// [`run_trial`], with `on_event` hearing every step of the rollout (the world before each
/// action), `takeover` acting instead of the policy where it gives an action (after
/// `cfg.expert_prefix`; see [`rollout`]) and `cancel` ending it early (the result then scores
/// the steps run).
pub fn run_trial_observed(
    model: &Loaded,
    cfg: &EvalConfig,
    key: TrialKey,
    on_event: &mut dyn FnMut(RolloutEvent),
    takeover: &mut dyn FnMut(&World) -> Option<[f64; ACTION_DIM]>,
    cancel: &AtomicBool,
) -> Result<TrialResult, EvalError> {
    let (seed, shown) = trial_scene(cfg, key.task, key.index);
    let shown = if key.swap { (shown + 1) % key.task.variants().len() } else { shown };
    let res = model.ae.ae.cfg.resolution as u32;
    let (_, uses) = key.method.recipe();
    let wcfg = &model.wam.wam.cfg;
    let mut pol = Policy {
        wam: &model.wam.wam,
        ae: &model.ae,
        fast: None,
        context: None,
        stride: wcfg.frame_stride,
        ode_steps: cfg.ode_steps,
        goal: goal_index(wcfg, key.task.name(), shown),
        samples: cfg.samples,
        combine: cfg.combine,
        temperature: cfg.temperature,
        guidance: cfg.guidance,
    };
    let t0 = std::time::Instant::now();
    let mut memory_bytes = 0;
    let mut memory_digest = None;
    if uses != Uses::Nothing {
        // Human videos of the shown variant, recorded in the trial's own scene (the paper
        // re-records the human in the deployment scene); each video its own human motion.
        let per_video = match uses {
            Uses::Context if wcfg.icl_clips == 0 => return Err(EvalError::NotInContext(key.method.name())),
            Uses::Context => wcfg.icl_clips,
            _ => DEMO_CLIPS,
        };
        let mut videos = Vec::new();
        for d in 0..key.demos.max(1) {
            let hseed = seed.wrapping_mul(31).wrapping_add(1000 + d as u64);
            let spec = SceneSpec { task: key.task, setting: key.setting, embodiment: Embodiment::Human, seed, resolution: res };
            let ep = human_episode(spec, shown, hseed, RecordOptions::default())?;
            videos.push(ep.steps.into_iter().filter_map(|s| s.image).collect::<Vec<_>>());
        }
        match uses {
            Uses::Memory { kvm } => {
                let fast = trial_memory(model, cfg, kvm, key.task, &videos, seed)?;
                memory_bytes = fast.iter().map(|f| f.bytes()).sum();
                memory_digest = Some(weights_digest(&fast)?);
                pol.fast = Some(fast);
            }
            _ => {
                // All the videos' clips as one context; its keys and values at every block are
                // what attention keeps, so that is what it costs.
                let clips = videos_to_clips(&pol, &videos, per_video, &mut |_| {}, &AtomicBool::new(false))?.ok_or_else(never_cancelled)?;
                let (m, lv, td) = clips.dims3()?;
                memory_bytes = wcfg.context_bytes(m * lv);
                pol.context = Some(clips.reshape((1, m * lv, td))?);
            }
        }
    }
    let adapt_s = t0.elapsed().as_secs_f64();
    let spec = SceneSpec { task: key.task, setting: key.setting, embodiment: Embodiment::Robot, seed, resolution: res };
    let t1 = std::time::Instant::now();
    let prefix: Vec<[f32; ACTION_DIM]> = match cfg.expert_prefix {
        Some(n) if n > 0 => robot_episode(spec, shown, RecordOptions { render: false, max_steps: n, action_noise: 0.0 })?.steps.iter().filter_map(|s| s.action).collect(),
        _ => Vec::new(),
    };
    let mut act = |w: &World| prefix.get(w.steps()).map(|p| p.map(f64::from)).or_else(|| takeover(w));
    let r = rollout(&pol, spec, shown, cfg.max_steps.unwrap_or(key.task.horizon()), cfg.execute, &mut act, seed, false, on_event, cancel)?;
    let layout = Layout::sample(key.task, key.setting, seed);
    let performed = performed_variant(&layout, &r.rubric_frames);
    let v = key.task.variants();
    Ok(TrialResult {
        key,
        seed,
        shown: v[shown].into(),
        performed: performed.map(|p| v[p].to_string()),
        progress: r.score.progress,
        reached_at: r.score.milestones.iter().map(|m| m.reached_at).collect(),
        adapt_s,
        memory_bytes,
        memory_digest,
        rollout_s: t1.elapsed().as_secs_f64(),
    })
}

/// Mean and 95 % bootstrap interval (2 000 resamples, seeded) of values.
pub fn mean_ci(values: &[f64], seed: u64) -> (f64, f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n as f64;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..2000).map(|_| (0..n).map(|_| values[rng.gen_range(0..n)]).sum::<f64>() / n as f64).collect();
    means.sort_by(|a, b| a.total_cmp(b));
    (mean, means[49], means[1949])
}

/// A bar chart (PNG-ready image): for each group (method) one bar per series (setting), with
/// values in [0, 1] and labels.
pub fn bar_chart(title: &str, groups: &[(String, Vec<f64>)], series: &[&str]) -> Result<crate::sim::world::Image, crate::video::VideoError> {
    use opencv::core::{Mat, Point, Rect, Scalar, CV_8UC3};
    use opencv::imgproc;
    use opencv::prelude::*;
    let (w, h) = (120 + 110 * groups.len() as i32, 420);
    let mut m = Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::all(255.0))?;
    let colors = [Scalar::new(200.0, 120.0, 40.0, 0.0), Scalar::new(40.0, 140.0, 230.0, 0.0), Scalar::new(90.0, 180.0, 90.0, 0.0)];
    let black = Scalar::all(0.0);
    let (x0, y0, ph) = (70, 360, 300);
    let text = |m: &mut Mat, s: &str, x: i32, y: i32, scale: f64| imgproc::put_text(m, s, Point::new(x, y), imgproc::FONT_HERSHEY_SIMPLEX, scale, black, 1, imgproc::LINE_AA, false);
    text(&mut m, title, 10, 24, 0.6)?;
    for k in 0..=4 {
        let y = y0 - ph * k / 4;
        imgproc::line(&mut m, Point::new(x0, y), Point::new(w - 10, y), Scalar::all(220.0), 1, imgproc::LINE_8, 0)?;
        text(&mut m, &format!("{}", k * 25), 30, y + 5, 0.45)?;
    }
    for (g, (name, vals)) in groups.iter().enumerate() {
        let gx = x0 + 20 + 110 * g as i32;
        for (s, v) in vals.iter().enumerate() {
            let v = if v.is_finite() { v.clamp(0.0, 1.0) } else { 0.0 };
            let bh = ((ph as f64) * v).round() as i32;
            let x = gx + 35 * s as i32;
            imgproc::rectangle(&mut m, Rect::new(x, y0 - bh, 30, bh.max(1)), colors[s % 3], -1, imgproc::LINE_8, 0)?;
        }
        text(&mut m, name, gx, y0 + 22, 0.45)?;
    }
    for (s, name) in series.iter().enumerate() {
        let x = w - 200 + 90 * s as i32;
        imgproc::rectangle(&mut m, Rect::new(x, 40, 14, 14), colors[s % 3], -1, imgproc::LINE_8, 0)?;
        text(&mut m, name, x + 18, 52, 0.45)?;
    }
    text(&mut m, "progress %", 8, y0 - ph - 12, 0.45)?;
    let mut rgb = Mat::default();
    imgproc::cvt_color(&m, &mut rgb, imgproc::COLOR_BGR2RGB, 0)?;
    Ok(crate::sim::world::Image { width: w as u32, height: h as u32, rgb: rgb.data_bytes()?.to_vec() })
}
