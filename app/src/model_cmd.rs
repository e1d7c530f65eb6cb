//! `wam train-ae`: train the frame autoencoder.

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;
use wam_core::model::ae::AeConfig;
use wam_core::model::candle_core::{Device, Tensor};
use wam_core::model::train::{self, JsonlLog, TrainOptions};
use wam_core::video;

/// Train the frame autoencoder on a paired dataset's frames (robot and human, both settings).
///
/// Example: `wam train-ae --data data/paired --steps 3000 --out assets/ae.safetensors`
#[derive(Args, Debug)]
pub struct TrainAeArgs {
    /// A paired dataset from `wam datagen`.
    #[arg(long)]
    data: PathBuf,
    /// Optimiser steps.
    #[arg(long, default_value_t = 3000)]
    steps: usize,
    /// Batch size.
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Peak learning rate (AdamW, cosine schedule with warmup).
    #[arg(long, default_value_t = 2e-3)]
    lr: f64,
    /// Warmup steps.
    #[arg(long, default_value_t = 100)]
    warmup: usize,
    /// Gradient clipping (global norm).
    #[arg(long, default_value_t = 1.0)]
    clip: f64,
    /// Use every n-th frame of each episode.
    #[arg(long, default_value_t = 2)]
    stride: usize,
    /// Trunk width of the convolutions.
    #[arg(long, default_value_t = AeConfig::cpu_small().width)]
    width: usize,
    /// Latent channels.
    #[arg(long, default_value_t = AeConfig::cpu_small().channels)]
    channels: usize,
    /// Weight of small detail in the loss (0: plain MSE): each pixel counts 1 + DETAIL · s / mean(s),
    /// s its difference from its 7×7 neighbourhood, so the few pixels of an object or a moving
    /// hand are not drowned by the flat table (a cube is 0.1 % of a frame).
    #[arg(long, default_value_t = 0.0)]
    detail: f32,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output checkpoint.
    #[arg(long, default_value = "assets/ae.safetensors")]
    out: PathBuf,
    /// Loss log (JSON lines).
    #[arg(long)]
    log: Option<PathBuf>,
    /// Also write originals (top) over reconstructions (bottom) as a PNG.
    #[arg(long)]
    samples: Option<PathBuf>,
}

pub fn train_ae(a: TrainAeArgs) -> Result<()> {
    let t0 = Instant::now();
    if !(a.detail.is_finite() && a.detail >= 0.0) {
        anyhow::bail!("--detail wants a weight of 0 (plain MSE) or more, got {}", a.detail);
    }
    let frames = train::dataset_frames(&a.data, a.stride).with_context(|| format!("reading frames from {}", a.data.display()))?;
    let res = frames.first().map(|f| f.width as usize).context("the dataset has no frames")?;
    let cfg = AeConfig { resolution: res, width: a.width, channels: a.channels, ..AeConfig::cpu_small() };
    cfg.validate().map_err(anyhow::Error::msg)?;
    println!("train-ae: {} frames of {res}×{res} → latents {}×{}×{}; {} steps of {}", frames.len(), cfg.latent, cfg.latent, cfg.channels, a.steps, a.batch);
    let opts = TrainOptions { steps: a.steps, batch: a.batch, lr: a.lr, min_lr: a.lr * 0.02, warmup: a.warmup, weight_decay: 1e-4, clip: a.clip, seed: a.seed, action_weight: 1.0 };
    let bar = ProgressBar::new(a.steps as u64);
    bar.set_style(ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} steps  {elapsed_precise} elapsed, ETA {eta}").unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> "));
    let mut log = JsonlLog::open(a.log.as_deref())?;
    let mut ema = None::<f64>;
    let dev = Device::Cpu;
    let mut model = train::train_ae(
        cfg,
        &frames,
        &opts,
        a.detail,
        &dev,
        &mut |s| {
            let e = ema.map_or(s.loss, |e| 0.95 * e + 0.05 * s.loss);
            ema = Some(e);
            bar.set_message(format!("loss {e:.4}"));
            bar.set_position(s.step as u64 + 1);
            log.write(&serde_json::to_value(s).unwrap_or_default());
        },
        &AtomicBool::new(false),
    )?;
    bar.finish_and_clear();
    let held: Vec<_> = frames.iter().step_by((frames.len() / 256).max(1)).cloned().collect();
    let mse = train::ae_error(&model, &held, &dev)?;
    let mut extra = BTreeMap::new();
    extra.insert("command".into(), std::env::args().collect::<Vec<_>>().join(" "));
    extra.insert("train_mse".into(), format!("{mse:.6}"));
    let fp = model.save(&a.out, &extra)?;
    println!("wrote {} (fingerprint {fp}): reconstruction MSE {mse:.5} ([−1,1] units, PSNR {:.1} dB) after {:.0} s", a.out.display(), 10.0 * (4.0 / mse).log10(), t0.elapsed().as_secs_f64());
    if let Some(p) = &a.samples {
        let picks: Vec<_> = frames.iter().step_by((frames.len() / 8).max(1)).take(8).cloned().collect();
        let rec = train::reconstruct(&model, &picks, &dev)?;
        let mut all = picks.clone();
        all.extend(rec);
        video::write_png(p, &video::montage(&all, picks.len())?)?;
        println!("wrote {} (originals above reconstructions)", p.display());
    }
    Ok(())
}

use wam_core::data::lerobot::Dataset;
use wam_core::data::paired::PairedDataset;
use wam_core::model::ae::TrainedAe;
use wam_core::model::meta::{MetaConfig, VgGrad};
use wam_core::model::samples::{encode_dataset, encode_pairs, EncodedEpisode, EncodedPairs, SampleSpec};
use wam_core::model::stages::{optimizer, train_stage, StageData, TrainedWam, WamStep};
use wam_core::model::ttt::FastKind;
use wam_core::model::wam::{state_on_table, StateNorm, WamConfig};

/// Options shared by the WAM's training stages.
#[derive(Args, Debug)]
pub struct StageArgs {
    /// A paired dataset from `wam datagen` (pretraining reads its robot episodes); repeat the
    /// flag to train on several, e.g. `--data data/train --data data/dagger` (`wam dagger`).
    #[arg(long, required = true)]
    data: Vec<PathBuf>,
    /// The frozen frame autoencoder.
    #[arg(long, default_value = "assets/ae.safetensors")]
    ae: PathBuf,
    /// Total optimiser steps of the stage.
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    /// Batch size.
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Peak learning rate (AdamW, cosine with warmup).
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// Warmup steps.
    #[arg(long, default_value_t = 100)]
    warmup: usize,
    /// Gradient clipping (global norm).
    #[arg(long, default_value_t = 1.0)]
    clip: f64,
    /// Control steps between the video frames of an example, recorded in the checkpoint
    /// (test time reads it from there) [default: the model's; 4 for a new one].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=64))]
    frame_stride: Option<u64>,
    /// Seed (weights, batches, noise).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Model size (tiny: for tests).
    #[arg(long, value_enum, default_value_t = Preset::CpuSmall)]
    preset: Preset,
    /// Continue from this checkpoint of the same stage, with the AdamW moments saved beside
    /// it (`NAME.optim.safetensors`, written with every checkpoint).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Fraction of training examples drawn from the first `--early-steps` steps of their
    /// episode (0: uniform over the episode). The variant decides the first actions of three
    /// of the five tasks, and a uniform draw rarely lands there.
    #[arg(long, default_value_t = 0.0)]
    early_frac: f64,
    /// The window of `--early-frac` and `--decision-frac`, in control steps.
    #[arg(long, default_value_t = 16)]
    early_steps: usize,
    /// Fraction of training examples drawn from the `--early-steps` steps from the step where
    /// their episode's variant parts from the task's other variants (found in the data; 0:
    /// none). Three variants are chosen after the first grasp — deliver-drink's pad, transfer-
    /// bottle's box, stamp-paper's mark — where uniform draws rarely land either.
    #[arg(long, default_value_t = 0.0)]
    decision_frac: f64,
    /// Learning-rate factor of the TTT branch's slow weights (θ_K, θ_V, θ_Q, θ_O, W_init)
    /// against the rest of the WAM: a branch attached to a converged model can learn fast
    /// while the model around it moves slowly.
    #[arg(long, default_value_t = 1.0)]
    ttt_lr_scale: f64,
    /// Weight of the action flow-matching loss (the video loss has weight 1): the 9 action
    /// tokens would otherwise be outweighed by the 64 video tokens' loss in the shared layers.
    #[arg(long, default_value_t = 1.0)]
    action_weight: f64,
    /// Save a checkpoint every this many steps (and at the end).
    #[arg(long, default_value_t = 500)]
    save_every: usize,
    /// Output checkpoint.
    #[arg(long)]
    out: PathBuf,
    /// Loss log (JSON lines).
    #[arg(long)]
    log: Option<PathBuf>,
}

impl StageArgs {
    /// The robot episodes of every `--data`, encoded, in order.
    fn robot_episodes(&self, ae: &TrainedAe, dev: &Device) -> Result<Vec<EncodedEpisode>> {
        let mut eps = Vec::new();
        for d in &self.data {
            let ds = Dataset::open(&d.join("robot")).or_else(|_| Dataset::open(d)).with_context(|| format!("reading {}", d.display()))?;
            let mut e = encode_dataset(&ds, ae, dev)?;
            wam_core::dagger::apply_draw_steps(d, &mut e)?;
            eps.extend(e);
        }
        Ok(eps)
    }

    /// Every `--data` as paired data, encoded, in order.
    fn pairs(&self, ae: &TrainedAe, dev: &Device) -> Result<EncodedPairs> {
        let mut all: Option<EncodedPairs> = None;
        for d in &self.data {
            let p = PairedDataset::open(d).with_context(|| format!("reading {}", d.display()))?;
            let mut e = encode_pairs(&p, ae, dev)?;
            wam_core::dagger::apply_draw_steps(d, &mut e.robot)?;
            match &mut all {
                Some(a) => a.extend(e),
                None => all = Some(e),
            }
        }
        all.context("no --data given")
    }
}

/// Pretrain the WAM on robot episodes: video + action flow matching, no TTT branch in use.
///
/// Example: `wam pretrain --data data/paired --steps 2000 --out assets/wam-pretrain.safetensors`
#[derive(Args, Debug)]
pub struct PretrainArgs {
    #[command(flatten)]
    stage: StageArgs,
    /// Feed the proprioception raw (heights less 0.75 m), as models before standardisation
    /// did, instead of standardised from the data's statistics with heights relative to the
    /// table top (for comparing the two).
    #[arg(long)]
    raw_state: bool,
    /// Train the `oracle` diagnostic: the goal names the variant as well as the task (what
    /// steering by a human video aims to match). Not a baseline of the paper.
    #[arg(long)]
    oracle: bool,
    /// With `--oracle`: give the variant where a memory's read-out enters (a learned vector per
    /// task × variant added to the video tokens after each TTT block) and the conditioning the
    /// task only — a diagnostic of whether that path can steer the actions at all.
    #[arg(long, requires = "oracle")]
    variant_at_ttt: bool,
    /// The blocks that carry a TTT branch, e.g. `1,2` (a new model only; default: the
    /// preset's, `1,3` for cpu-small). A read-out reaches the actions only through the joint
    /// attention of the blocks after it, so a branch on the last block feeds the video head
    /// alone.
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["init", "resume"])]
    ttt_blocks: Option<Vec<usize>>,
    /// Give the policy the episode's clock (control steps since the start, as saturating
    /// ramps) beside its proprioception. With `--init`, a model without one gets it with a
    /// zero-initialised input, so training starts from the same actions.
    #[arg(long)]
    clock: bool,
    /// A new model: one more context frame, the episode's first, beside the preset's (which
    /// end at the current step), so the policy sees where things stood at the start.
    #[arg(long, conflicts_with_all = ["init", "resume"])]
    first_frame: bool,
    /// A new model: give the policy the arms' recent path beside its proprioception (where each
    /// hand was, and whether it held, 8, 16, …, 128 control steps ago), so states that recur in
    /// an episode (a hand over the spot it started from, before and after its errand) are told
    /// apart by what happened since.
    #[arg(long, conflicts_with_all = ["init", "resume"])]
    motion_history: bool,
    /// Continue training this pretrained model on `--data` as a new run (step 0, a fresh
    /// learning-rate schedule, its own proprioception statistics kept): e.g. fine-tuning on
    /// more or noisier demonstrations.
    #[arg(long, conflicts_with_all = ["resume", "raw_state", "oracle"])]
    init: Option<PathBuf>,
}

/// Meta-train the TTT memory on paired human/robot episodes (paper algorithm 1).
///
/// Example: `wam meta-train --data data/paired --init assets/wam-pretrain.safetensors --out assets/wam.safetensors`
#[derive(Args, Debug)]
pub struct MetaTrainArgs {
    #[command(flatten)]
    stage: StageArgs,
    /// The pretrained checkpoint to start from (unless --resume), as a new run at step 0; a
    /// meta-trained one continues as a fine-tune (e.g. on `wam dagger` data) with its own
    /// model settings.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Inner SGD steps N.
    #[arg(long, default_value_t = 1)]
    inner_steps: usize,
    /// Inner step size η.
    #[arg(long, default_value_t = 0.1)]
    eta: f64,
    /// KVM weight λ.
    #[arg(long, default_value_t = 0.04)]
    lambda: f64,
    /// The L_vg gradient in the inner step: off, first-order, or exact (exact needs
    /// CANDLE_GRAD_DO_NOT_DETACH=1 in the environment).
    #[arg(long, value_enum, default_value_t = VgArg::FirstOrder)]
    vg: VgArg,
    /// The fast network of the TTT layers, when starting from --init: `mlp`
    /// (f_W(x) = x + gelu(x W₁) W₂, the pretrained model's) or `mlp-ln`
    /// (x + LN(gelu(x W₁) W₂), TTT-MLP with its LayerNorm). Default: the --init model's.
    #[arg(long, value_enum)]
    fast: Option<FastArg>,
    /// The human context each robot example's memory is adapted on: 0, its phase-synchronised
    /// clip (the paper's §3.2); N ≥ 1, N clips spread over the whole paired human video, as a
    /// demo is cut at test time (the early steps, where the robot's own frames do not yet show
    /// the variant, then see the whole demonstration). Costs N× the inner loop's human pass.
    #[arg(long, default_value_t = 0)]
    human_clips: usize,
    /// RMS-normalise the TTT layers' keys and queries per head (when starting from --init):
    /// the inner step then tolerates the same η λ whatever the scale meta-training gives θ_K
    /// and the blocks' inputs (without it the step can overshoot: the KVM loss rises).
    #[arg(long)]
    qk_norm: bool,
    /// A diagnostic read-out (when starting from --init): the TTT branch adds θ_O (f_W(q) −
    /// f_{W_init}(q)), the memory's change only, instead of the paper's θ_O f_W(q).
    #[arg(long)]
    read_delta: bool,
    /// A diagnostic read-out gain α (when starting from --init): the TTT branch reads
    /// f_{W_init + α (W − W_init)}(q), the memory's change amplified α times (1: the paper's).
    /// The inner step is unchanged; one step of a mean loss over the context's tokens writes
    /// what differs between demos at 1e-4–1e-3 of a block's output (`open-loop --memory
    /// paired` prints it), and this tests whether that size is why nothing reads it. With one
    /// inner step it is the same as an α times larger --eta (only the logged KVM loss after the
    /// step and the W_N a memory file holds differ).
    #[arg(long, value_parser = positive_gain)]
    read_gain: Option<f64>,
    /// Give the policy the episode's clock (when starting from --init; see `pretrain
    /// --clock`): a model without one gets it with a zero-initialised input.
    #[arg(long)]
    clock: bool,
    /// A training-only teacher for the memory's read-out: a backbone pretrained with `pretrain
    /// --oracle --variant-at-ttt` (usually the --init model itself). Its variant vectors, the
    /// ones --init's model loses, become targets: each TTT block's read-out of the adapted
    /// memory on the robot clip is pulled towards the vector of the variant the example
    /// performs (a squared error relative to the vectors' size, weighted --teacher-weight, on
    /// the TTT branch only). Test time does not change: the memory is written from the human
    /// video alone. A resumed run needs it again.
    #[arg(long)]
    variant_teacher: Option<PathBuf>,
    /// Weight of the variant teacher's term in the outer loss (with --variant-teacher).
    #[arg(long, default_value_t = 1.0, requires = "variant_teacher")]
    teacher_weight: f64,
}

/// The variant vectors of a `--variant-teacher` checkpoint, checked against the model they
/// will teach (the same TTT blocks and width).
fn teacher_vectors(path: &Path, model: &TrainedWam, dev: &Device) -> Result<Vec<Tensor>> {
    let t = TrainedWam::load(path, dev).with_context(|| format!("loading the variant teacher {}", path.display()))?;
    if !t.wam.cfg.variant_at_ttt {
        anyhow::bail!("--variant-teacher {} was not pretrained with --oracle --variant-at-ttt: it has no variant vectors", path.display());
    }
    if t.wam.ttt_blocks() != model.wam.ttt_blocks() || t.wam.cfg.dim != model.wam.cfg.dim {
        anyhow::bail!(
            "--variant-teacher {} has TTT blocks {:?} of width {}; the model meta-trained has {:?} of width {}",
            path.display(),
            t.wam.ttt_blocks(),
            t.wam.cfg.dim,
            model.wam.ttt_blocks(),
            model.wam.cfg.dim
        );
    }
    let vectors = t.wam.variant_vectors();
    let goals = wam_core::model::samples::variant_goal_count();
    if let Some(v) = vectors.iter().find(|v| v.dim(0).ok() != Some(goals)) {
        anyhow::bail!("--variant-teacher {}: a variant vector table has {:?} rows, not one per task × variant ({goals})", path.display(), v.dims());
    }
    // Constants: the teacher does not train.
    Ok(vectors.iter().map(|v| v.detach()).collect())
}

fn positive_gain(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not a positive number")),
    }
}

/// Train one of the paper's baselines from the pretrained WAM, on the same paired data
/// and (by default) the same step budget as meta-training:
///
/// - `cotrain`: the robot loss plus the video-generation loss on the human clips; no TTT
///   branch in use (run at test time without human videos).
/// - `icl`: the robot loss with `--clips` clips of a paired human video in the context (joint
///   attention; a learned marker embedding tells them from the robot's frames); given the
///   human videos' clips in context at test time.
/// - `lora`: a low-rank adapter (rank `--rank` per head) in place of the TTT memory, meta-
///   trained by algorithm 1 with λ = 0 (inner SGD on the adapter with the human-video loss, no
///   key-value memory) and adapted the same way at test time.
/// - `oracle` (a diagnostic, not a paper baseline): the robot loss with the variant named in
///   the goal (one goal per task × variant, each starting from its task's embedding); the
///   ceiling that steering by a human video aims for.
///
/// Example: `wam train-baseline icl --data data/train --init assets/wam-pretrain.safetensors --steps 3000 --early-frac 0.5 --lr 1e-4 --out assets/wam-icl.safetensors`
#[derive(Args, Debug)]
pub struct TrainBaselineArgs {
    /// The baseline.
    #[arg(value_enum)]
    method: Baseline,
    #[command(flatten)]
    stage: StageArgs,
    /// The pretrained checkpoint to start from (unless --resume).
    #[arg(long)]
    init: Option<PathBuf>,
    /// icl: clips of the human video in context (spread over it).
    #[arg(long, default_value_t = 2)]
    clips: usize,
    /// lora: rank of the adapter per head.
    #[arg(long, default_value_t = 4)]
    rank: usize,
    /// lora: inner step size η.
    #[arg(long, default_value_t = 0.1)]
    eta: f64,
}

pub fn train_baseline(a: TrainBaselineArgs) -> Result<()> {
    let dev = Device::Cpu;
    let Some(init) = a.stage.resume.as_ref().or(a.init.as_ref()) else {
        anyhow::bail!("train-baseline starts from a pretrained model: pass --init CKPT (or --resume CKPT)");
    };
    let ae = TrainedAe::load(&a.stage.ae, &dev).with_context(|| format!("loading the autoencoder {}", a.stage.ae.display()))?;
    let pairs = a.stage.pairs(&ae, &dev)?;
    let mut model = if a.stage.resume.is_some() {
        start_model(&a.stage, None, &ae, &dev)?
    } else {
        let base = TrainedWam::load(init, &dev).with_context(|| format!("loading {}", init.display()))?;
        let mut cfg = base.wam.cfg.clone();
        if a.method == Baseline::Oracle && cfg.variant_goals {
            anyhow::bail!("{} already names the variant in its goal", init.display());
        }
        match a.method {
            Baseline::Cotrain => {}
            Baseline::Oracle => {
                cfg.variant_goals = true;
                cfg.goals = wam_core::model::samples::variant_goal_count();
            }
            Baseline::Icl if a.clips == 0 => anyhow::bail!("--clips must be at least 1"),
            Baseline::Icl => cfg.icl_clips = a.clips,
            Baseline::Lora => {
                let Some((tc, _)) = cfg.ttt.as_mut() else { anyhow::bail!("{} has no TTT blocks to put the adapters in place of", init.display()) };
                if a.rank == 0 || a.rank > tc.head_dim {
                    anyhow::bail!("--rank must be between 1 and the head dimension {}", tc.head_dim);
                }
                tc.kind = FastKind::LowRank;
                tc.fast_hidden = a.rank;
            }
        }
        let (m, mut fresh) = TrainedWam::adopt(init, cfg, &dev, a.stage.seed).with_context(|| format!("starting from {}", init.display()))?;
        if m.wam.cfg.variant_goals && !base.wam.cfg.variant_goals {
            // Each task × variant goal starts as its task's goal: the oracle begins as the
            // pretrained policy and learns only what the variant adds.
            m.seed_variant_goals(&base)?;
            fresh.retain(|n| n != "goal_emb");
            println!("goal_emb: one goal per task × variant, each from its task's goal");
        }
        if !fresh.is_empty() {
            println!("new parameters (seeded): {}", fresh.join(", "));
        }
        same_ae(&m, &a.stage, &ae)?;
        m
    };
    println!("train-baseline {}: {} robot / {} human episodes; model {} parameters", arg_name(a.method), pairs.robot.len(), pairs.human.len(), count(&model));
    match a.method {
        Baseline::Cotrain => run_stage(&a.stage, "cotrain", &mut model, StageData::Cotrain(&pairs)),
        Baseline::Oracle => run_stage(&a.stage, "oracle", &mut model, StageData::Robot(&pairs.robot)),
        Baseline::Icl => {
            let clips = model.wam.cfg.icl_clips;
            run_stage(&a.stage, "icl-train", &mut model, StageData::InContext(&pairs, clips))
        }
        Baseline::Lora => {
            let meta = MetaConfig { steps: 1, eta: a.eta, lambda: 0.0, vg: VgGrad::FirstOrder, human_clips: 0, teacher_weight: 0.0 };
            model.inner = Some(meta);
            run_stage(&a.stage, "meta-train", &mut model, StageData::Paired(&pairs, meta, None))
        }
    }
}

/// `--preset`: the model sizes.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// The shipped size (2.6 M parameters).
    CpuSmall,
    /// For tests.
    Tiny,
}

impl Preset {
    fn config(self) -> WamConfig {
        match self {
            Preset::CpuSmall => WamConfig::cpu_small(),
            Preset::Tiny => WamConfig { latent_channels: 8, latent_grid: 8, patch: 4, action_dim: 10, state_dim: 10, goals: 5, ..WamConfig::tiny() },
        }
    }
}

/// `--vg`: the L_vg gradient in meta-training's inner step.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum VgArg {
    /// No L_vg term (λ Σ L_KVM only).
    Off,
    /// ∇_W L_vg as a constant in the outer backward.
    FirstOrder,
    /// ∇_W L_vg differentiated through (needs CANDLE_GRAD_DO_NOT_DETACH=1).
    Exact,
}

impl From<VgArg> for VgGrad {
    fn from(v: VgArg) -> VgGrad {
        match v {
            VgArg::Off => VgGrad::Off,
            VgArg::FirstOrder => VgGrad::FirstOrder,
            VgArg::Exact => VgGrad::Exact,
        }
    }
}

/// `--fast`: the fast network of the TTT layers.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum FastArg {
    /// f_W(x) = x + gelu(x W₁) W₂.
    Mlp,
    /// x + LN(gelu(x W₁) W₂) (TTT-MLP with its LayerNorm).
    MlpLn,
}

/// The baselines `train-baseline` trains.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Baseline {
    /// Co-training on robot and human video.
    Cotrain,
    /// Human clips in context.
    Icl,
    /// A low-rank adapter adapted at test time.
    Lora,
    /// The variant in the goal (a diagnostic ceiling, not a baseline of the paper).
    Oracle,
}

/// `open-loop --memory`: what each validation example's memory was adapted on.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum MemoryArg {
    /// No memory (W_init).
    None,
    /// Its episode's paired human video (same task and variant).
    Paired,
    /// A human video of the same task and setting showing another variant.
    Other,
    /// Paired and other on the same examples and sampler noise.
    Contrast,
}

/// The name clap gives a value on the command line.
fn arg_name(v: impl clap::ValueEnum) -> String {
    v.to_possible_value().map(|p| p.get_name().to_string()).unwrap_or_default()
}

fn start_model(a: &StageArgs, init: Option<&PathBuf>, ae: &TrainedAe, dev: &Device) -> Result<TrainedWam> {
    let ae_fp = ae.fingerprint.clone().unwrap_or_default();
    let m = match a.resume.as_ref().or(init) {
        Some(p) => TrainedWam::load(p, dev).with_context(|| format!("loading {}", p.display()))?,
        None => TrainedWam::new(a.preset.config(), dev, a.seed, &ae_fp)?,
    };
    same_ae(&m, a, ae)?;
    Ok(m)
}

/// A model works on the latents of the autoencoder it was trained with, and no other.
fn same_ae(m: &TrainedWam, a: &StageArgs, ae: &TrainedAe) -> Result<()> {
    let ae_fp = ae.fingerprint.clone().unwrap_or_default();
    if m.ae_fingerprint != ae_fp {
        anyhow::bail!("the model was trained on autoencoder {} but {} is {}; pass the matching --ae", m.ae_fingerprint, a.ae.display(), ae_fp);
    }
    Ok(())
}

/// Where the optimiser state of a checkpoint is kept: `NAME.optim.safetensors` beside `NAME.safetensors`.
fn optim_path(ckpt: &std::path::Path) -> PathBuf {
    let stem = ckpt.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    ckpt.with_file_name(format!("{stem}.optim.safetensors"))
}

fn run_stage(a: &StageArgs, stage: &str, model: &mut TrainedWam, data: StageData) -> Result<()> {
    let opts = TrainOptions { steps: a.steps, batch: a.batch, lr: a.lr, min_lr: a.lr * 0.02, warmup: a.warmup, weight_decay: 1e-8, clip: a.clip, seed: a.seed, action_weight: a.action_weight };
    if !(0.0..=1.0).contains(&a.early_frac) {
        anyhow::bail!("--early-frac wants a fraction between 0 and 1, got {}", a.early_frac);
    }
    if !(0.0..=1.0).contains(&a.decision_frac) || a.early_frac + a.decision_frac > 1.0 {
        anyhow::bail!("--decision-frac wants a fraction between 0 and 1 - --early-frac, got {} with --early-frac {}", a.decision_frac, a.early_frac);
    }
    if a.decision_frac > 0.0 {
        println!("decision steps (where a variant parts from its task's others): {}", decision_steps(data.robot()));
    }
    if let Some(s) = a.frame_stride.map(|s| s as usize) {
        if a.resume.is_some() && s != model.wam.cfg.frame_stride {
            anyhow::bail!("the run being resumed was trained with --frame-stride {}; a resumed run keeps it", model.wam.cfg.frame_stride);
        }
        model.wam.cfg.frame_stride = s;
    }
    let spec = SampleSpec { early_frac: a.early_frac, early_steps: a.early_steps, decision_frac: a.decision_frac, ..SampleSpec::uniform(model.wam.cfg.frame_stride) };
    if model.stage != stage {
        model.stage = stage.into();
        model.step = 0;
    }
    let bar = ProgressBar::new(a.steps as u64);
    bar.set_style(ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} steps  {elapsed_precise} elapsed, ETA {eta}").unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> "));
    bar.set_position(model.step as u64);
    let mut log = JsonlLog::open(a.log.as_deref())?;
    let t0 = Instant::now();
    let mut last = None;
    let mut extra = BTreeMap::new();
    extra.insert("command".into(), std::env::args().collect::<Vec<_>>().join(" "));
    let cancel = AtomicBool::new(false);
    let mut opt = optimizer(model, &opts, a.ttt_lr_scale)?;
    if let Some(from) = &a.resume {
        let side = optim_path(from);
        let restored = wam_core::model::candle_core::safetensors::load(&side, &Device::Cpu)
            .map_err(anyhow::Error::from)
            .and_then(|st| opt.load_state(&st).map_err(anyhow::Error::from))
            .and_then(|_| if opt.t == model.step { Ok(()) } else { anyhow::bail!("it is at step {}, the checkpoint at {}", opt.t, model.step) });
        match restored {
            Ok(()) => println!("resuming at step {} with the optimiser state of {}", model.step, side.display()),
            Err(e) => {
                eprintln!("warning: AdamW moments restart: the optimiser state {} cannot be used ({e:#})", side.display());
                opt = optimizer(model, &opts, a.ttt_lr_scale)?;
            }
        }
    }
    while model.step < a.steps {
        // Checkpoints every `save_every` steps, so an interrupted run can --resume.
        let stop_at = (model.step + a.save_every.max(1)).min(a.steps);
        let mut cb = |s: &WamStep| {
            bar.set_message(if s.teacher > 0.0 { format!("{stage} loss {:.4} teacher {:.3}", s.loss, s.teacher) } else { format!("{stage} loss {:.4}", s.loss) });
            bar.set_position(s.step as u64 + 1);
            log.write(&serde_json::to_value(s).unwrap_or_default());
            last = Some(*s);
        };
        train_stage(model, stage, data, &opts, &spec, &mut opt, stop_at, &mut cb, &cancel)?;
        model.save(&a.out, &extra)?;
        // The moments beside the checkpoint (not in it: a shipped model does not carry them).
        let side = optim_path(&a.out);
        let tmp = side.with_extension("tmp");
        wam_core::model::candle_core::safetensors::save(&opt.state()?, &tmp)
            .map_err(anyhow::Error::from)
            .and_then(|_| std::fs::rename(&tmp, &side).map_err(anyhow::Error::from))
            .with_context(|| format!("writing the optimiser state {}", side.display()))?;
    }
    bar.finish_and_clear();
    let fp = model.fingerprint.clone().unwrap_or_default();
    match last {
        Some(s) => println!(
            "{stage}: step {} of {}, loss {:.4} (video {:.4}, action {:.4}) in {:.0} s; wrote {} (fingerprint {fp})",
            model.step,
            a.steps,
            s.loss,
            s.video,
            s.action,
            t0.elapsed().as_secs_f64(),
            a.out.display()
        ),
        None => println!("{stage}: nothing to do: the checkpoint is already at step {} of {}", model.step, a.steps),
    }
    if let Some(s) = last.filter(|s| s.inner_kvm > 0.0) {
        // Whether the inner step writes the memory (falls) or overshoots (rises).
        println!("{stage}: inner Σ L_KVM at the last step: {:.4} at W_0 → {:.4} after the inner step", s.inner_kvm, s.inner_kvm_after);
    }
    Ok(())
}

/// `task variant step, …` for each task × variant of the episodes, in order.
fn decision_steps(eps: &[EncodedEpisode]) -> String {
    let steps: BTreeMap<(&str, &str), usize> = eps.iter().map(|e| ((e.task.as_str(), e.variant.as_str()), e.decision_step)).collect();
    steps.iter().map(|((t, v), s)| format!("{t} {v} {s}")).collect::<Vec<_>>().join(", ")
}

/// `--ttt-blocks`: distinct block indices of the model, in block order.
fn set_ttt_blocks(cfg: &mut WamConfig, blocks: &[usize]) -> Result<()> {
    let Some((_, at)) = cfg.ttt.as_mut() else { anyhow::bail!("--ttt-blocks: this preset has no TTT branch") };
    let mut sorted = blocks.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.is_empty() || sorted.len() != blocks.len() {
        anyhow::bail!("--ttt-blocks wants distinct block indices, got {blocks:?}");
    }
    if let Some(&b) = sorted.iter().find(|&&b| b >= cfg.blocks) {
        anyhow::bail!("--ttt-blocks: block {b} does not exist (the model has blocks 0..{})", cfg.blocks - 1);
    }
    *at = sorted;
    Ok(())
}

pub fn pretrain(a: PretrainArgs) -> Result<()> {
    let dev = Device::Cpu;
    if a.variant_at_ttt && (a.init.is_some() || a.stage.resume.is_some()) {
        anyhow::bail!("--variant-at-ttt builds a new model: it cannot start from --init or --resume (a resumed run keeps its own)");
    }
    let ae = TrainedAe::load(&a.stage.ae, &dev).with_context(|| format!("loading the autoencoder {}", a.stage.ae.display()))?;
    let eps = a.stage.robot_episodes(&ae, &dev)?;
    if a.clock && a.stage.resume.is_some() {
        anyhow::bail!("--clock changes the model: a resumed run keeps its own (it has a clock if it was started with one)");
    }
    let mut model = if let Some(init) = &a.init {
        let mut m = start_model(&a.stage, Some(init), &ae, &dev)?;
        if m.stage != "pretrain" {
            anyhow::bail!("--init wants a pretrained model; {} is from stage {:?}", init.display(), m.stage);
        }
        if a.clock && !m.wam.cfg.clock {
            let cfg = WamConfig { clock: true, ..m.wam.cfg.clone() };
            let (adopted, fresh) = TrainedWam::adopt(init, cfg, &dev, a.stage.seed).with_context(|| format!("starting from {}", init.display()))?;
            println!("pretrain: {} gets a clock; new (zero) weights: {}", init.display(), fresh.join(", "));
            m = TrainedWam { stage: m.stage, ..adopted };
        }
        m.step = 0;
        m
    } else if a.stage.resume.is_none() && (!a.raw_state || a.oracle || a.ttt_blocks.is_some() || a.clock || a.first_frame || a.motion_history) {
        let mut cfg = a.stage.preset.config();
        if !a.raw_state {
            // Standardised proprioception: the statistics of the training episodes, heights
            // relative to each scene's table top, stored in the model's configuration.
            let states: Vec<Vec<f32>> = eps.iter().flat_map(|e| e.states.iter().map(|s| state_on_table(s, e.table_h))).collect();
            cfg.state_norm = Some(StateNorm::of(&states, cfg.state_dim));
        }
        if let Some(blocks) = &a.ttt_blocks {
            set_ttt_blocks(&mut cfg, blocks)?;
        }
        if a.oracle {
            cfg.variant_goals = true;
            cfg.goals = wam_core::model::samples::variant_goal_count();
        }
        cfg.clock = a.clock;
        cfg.motion_history = a.motion_history;
        if a.first_frame {
            cfg.first_frame = true;
            cfg.context_frames += 1;
        }
        if a.variant_at_ttt {
            if cfg.ttt.as_ref().is_none_or(|(_, blocks)| blocks.is_empty()) {
                anyhow::bail!("--variant-at-ttt needs a model with TTT blocks");
            }
            cfg.variant_at_ttt = true;
        }
        TrainedWam::new(cfg, &dev, a.stage.seed, ae.fingerprint.as_deref().unwrap_or(""))?
    } else {
        start_model(&a.stage, None, &ae, &dev)?
    };
    println!("pretrain: {} robot episodes, {} frames; model {} parameters", eps.len(), eps.iter().map(|e| e.len()).sum::<usize>(), count(&model));
    run_stage(&a.stage, "pretrain", &mut model, StageData::Robot(&eps))
}

pub fn meta_train(a: MetaTrainArgs) -> Result<()> {
    let dev = Device::Cpu;
    let vg = VgGrad::from(a.vg);
    if a.stage.resume.is_none() && a.init.is_none() {
        anyhow::bail!("meta-train starts from a pretrained model: pass --init CKPT (or --resume CKPT)");
    }
    let ae = TrainedAe::load(&a.stage.ae, &dev).with_context(|| format!("loading the autoencoder {}", a.stage.ae.display()))?;
    let pairs = a.stage.pairs(&ae, &dev)?;
    let changes_layers = a.fast.is_some() || a.qk_norm || a.read_delta || a.read_gain.is_some() || a.clock;
    // The model started from (a new run), read once: its configuration decides how to adopt it.
    let base = match (&a.init, &a.stage.resume) {
        (Some(init), None) => Some(TrainedWam::load(init, &dev).with_context(|| format!("loading {}", init.display()))?),
        _ => None,
    };
    let from_variant_at_ttt = base.as_ref().is_some_and(|b| b.wam.cfg.variant_at_ttt);
    let mut model = match (changes_layers || from_variant_at_ttt, &a.init, base) {
        (true, Some(init), Some(base)) => {
            let mut cfg = base.wam.cfg.clone();
            if cfg.variant_at_ttt {
                // A policy pretrained to act on a variant vector added where the TTT read-out
                // enters: the vectors and the goal's variant go, so that only the memory,
                // written from the human video, can tell the policy what they told it.
                cfg.variant_at_ttt = false;
                cfg.variant_goals = false;
                cfg.goals = wam_core::sim::Task::ALL.len();
                println!("meta-train: {} was pretrained with the variant at the TTT blocks; its variant vectors are dropped and its goals name the task only", init.display());
            }
            let Some((tc, _)) = cfg.ttt.as_mut() else { anyhow::bail!("{} has no TTT blocks to meta-train", init.display()) };
            if let Some(fast) = a.fast {
                tc.kind = match fast {
                    FastArg::Mlp => FastKind::Mlp,
                    FastArg::MlpLn => FastKind::MlpLn,
                };
            }
            tc.qk_norm |= a.qk_norm;
            tc.read_delta |= a.read_delta;
            if let Some(g) = a.read_gain {
                tc.read_gain = g;
            }
            let new_clock = a.clock && !cfg.clock;
            cfg.clock |= a.clock;
            // The fast network's weights keep their shapes: every tensor carries over, but for
            // a new clock's input (zero, so the policy starts as it was).
            let (m, fresh) = TrainedWam::adopt(init, cfg, &dev, a.stage.seed).with_context(|| format!("starting from {}", init.display()))?;
            let missing: Vec<&String> = fresh.iter().filter(|n| !(new_clock && n.starts_with("clock_in."))).collect();
            if !missing.is_empty() {
                anyhow::bail!("{} lacks {} for this model", init.display(), missing.iter().map(|n| n.as_str()).collect::<Vec<_>>().join(", "));
            }
            if new_clock {
                println!("meta-train: {} gets a clock (a zero-initialised input)", init.display());
            }
            same_ae(&m, &a.stage, &ae)?;
            m
        }
        (true, _, _) => anyhow::bail!("--fast, --qk-norm, --read-delta, --read-gain and --clock change the model started from --init; a resumed run keeps its own"),
        (false, _, _) => start_model(&a.stage, a.init.as_ref(), &ae, &dev)?,
    };
    if model.wam.ttt_blocks().is_empty() {
        anyhow::bail!("this model has no TTT blocks to meta-train");
    }
    if a.stage.resume.is_none() {
        // --init starts a new run, also from a model meta-trained already.
        model.step = 0;
    }
    if !(a.teacher_weight.is_finite() && a.teacher_weight > 0.0) {
        anyhow::bail!("--teacher-weight wants a positive number, got {}", a.teacher_weight);
    }
    if a.variant_teacher.is_some() && vg != VgGrad::Off {
        anyhow::bail!("--variant-teacher needs an inner step of the KVM term alone: pass --vg off");
    }
    let teacher = a.variant_teacher.as_deref().map(|p| teacher_vectors(p, &model, &dev)).transpose()?;
    let meta = MetaConfig { steps: a.inner_steps, eta: a.eta, lambda: a.lambda, vg, human_clips: a.human_clips, teacher_weight: if teacher.is_some() { a.teacher_weight } else { 0.0 } };
    // A resumed run is the interrupted run: it may not change its inner loop on the way.
    if let (Some(from), Some(saved)) = (&a.stage.resume, model.inner) {
        if saved != meta {
            let vg = serde_json::to_value(saved.vg).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
            let teacher = if saved.teacher_weight > 0.0 { format!(" --variant-teacher CKPT --teacher-weight {}", saved.teacher_weight) } else { String::new() };
            anyhow::bail!(
                "{} was meta-trained with --inner-steps {} --eta {} --lambda {} --vg {vg} --human-clips {}{teacher}; a resumed run continues with the same inner loop, so pass those (or start a new run with --init)",
                from.display(),
                saved.steps,
                saved.eta,
                saved.lambda,
                saved.human_clips
            );
        }
    }
    model.inner = Some(meta);
    let context = if meta.human_clips == 0 { "the phase-synchronised human clip".to_string() } else { format!("{} human clips spread over the paired video", meta.human_clips) };
    println!("meta-train: {} robot / {} human episodes; inner N={} η={} λ={} ({:?}) on {context}", pairs.robot.len(), pairs.human.len(), meta.steps, meta.eta, meta.lambda, meta.vg);
    if meta.teacher_weight > 0.0 {
        println!("meta-train: the variant teacher's vectors pull the memory's read-out, weight {}", meta.teacher_weight);
    }
    run_stage(&a.stage, "meta-train", &mut model, StageData::Paired(&pairs, meta, teacher.as_deref()))
}

fn count(m: &TrainedWam) -> usize {
    m.varmap.all_vars().iter().map(|v| v.elem_count()).sum()
}

/// Open-loop accuracy of a WAM's action chunks on recorded robot episodes: nMSE per action
/// dimension (1 = no better than the mean action, 0 = exact), over the whole chunk and its
/// first action, and the gripper's sign errors. Use a dataset the model was not trained on
/// (another `wam datagen --seed`) to see generalisation, its training data to see fit.
///
/// Example: `wam open-loop --model assets/wam-pretrain.safetensors --data data/val --examples 512`
#[derive(Args, Debug)]
pub struct OpenLoopArgs {
    /// The WAM checkpoint.
    #[arg(long, default_value = "assets/wam-pretrain.safetensors")]
    model: PathBuf,
    /// The frozen frame autoencoder it was trained on.
    #[arg(long, default_value = "assets/ae.safetensors")]
    ae: PathBuf,
    /// A dataset from `wam datagen` (its robot episodes are read).
    #[arg(long)]
    data: PathBuf,
    /// Only episodes of this setting (orig or new).
    #[arg(long)]
    setting: Option<String>,
    /// Only episodes of this task.
    #[arg(long)]
    task: Option<String>,
    /// Only episodes of this variant (with --task): whether the memory steers towards each
    /// variant, or the policy prefers one whatever it reads.
    #[arg(long, requires = "task")]
    variant: Option<String>,
    /// Examples (episode, step) drawn.
    #[arg(long, default_value_t = 512)]
    examples: usize,
    /// Euler steps of the sampler.
    #[arg(long, default_value_t = 8)]
    ode_steps: usize,
    /// Scale of the sampler's starting noise (1: a draw from the learned distribution; 0: the
    /// flow from the noise's centre, one deterministic chunk).
    #[arg(long, default_value_t = 1.0)]
    temperature: f64,
    /// Score the mean of this many sampled chunks per example (1: one sample, as the policy
    /// acts); the difference shows how much of the error is the sampler's randomness.
    #[arg(long, default_value_t = 1)]
    average: usize,
    /// Seed of the examples and the sampler's noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The memory each example reads: `none`; `paired`: adapted on its episode's paired human
    /// video (same task and variant); `other`: adapted on a human video of the same task and
    /// setting showing another variant, in the same scene when the data has one (so the two
    /// differ in the variant alone). paired < other means the memory decides the variant.
    /// `contrast`: both on the same examples and sampler noise, and how far the swap moves the
    /// actions (0: the memory changes nothing). `paired` and `contrast` also print a variant
    /// probe per task: whether the variant each demo shows can be told from the demo video, from
    /// its memory W_N − W_init and from the memory's read-out on a robot clip (scenes centred),
    /// and how large a share of the TTT blocks' outputs the part that differs between variants is.
    #[arg(long, value_enum, default_value_t = MemoryArg::None)]
    memory: MemoryArg,
    /// Test-time adaptation: inner steps N.
    #[arg(long, default_value_t = 1)]
    steps: usize,
    /// Test-time adaptation: step size η (default: the model's meta-training η).
    #[arg(long)]
    eta: Option<f64>,
    /// Test-time adaptation: KVM weight λ (default: the model's meta-training λ).
    #[arg(long)]
    lambda: Option<f64>,
    /// Test-time adaptation: weight of L_vg in the inner objective w L_vg + λ L_KVM (default
    /// 1, the paper's; 0: the KVM write alone).
    #[arg(long)]
    vg_weight: Option<f64>,
    /// Test-time adaptation: clips each human video writes into its memory, evenly spread over
    /// it (default: the model's own, as `wam eval`, `wam adapt` and the workstation write them).
    #[arg(long)]
    clips: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Only examples at steps before this one: the start of an episode, where the robot's own
    /// frames do not yet show the variant.
    #[arg(long)]
    before: Option<usize>,
    /// Only examples at this step or later: where the variants decided after the first grasp
    /// (deliver-drink's pad, transfer-bottle's box, stamp-paper's mark) differ. The variant
    /// probe then reads the memories on the clip at this step.
    #[arg(long)]
    after: Option<usize>,
    /// For a model whose goal names the variant (`oracle`): give each example the goal of its
    /// own variant (`shown`) or of another variant of its task (`other`). shown < other means
    /// the model reads the variant from its goal.
    #[arg(long, default_value = "shown", value_parser = ["shown", "other"])]
    goal_variant: String,
}

/// Per task, whether the paired memories hold their demos' variants (see
/// [`wam_core::model::adapt::VariantProbe`]): the write half of steering, read on the first
/// clip of the task's first robot episode, or with `at` on its clip at that step (a memory is
/// read with the queries of the frames it is read at, so its variant part can differ there).
fn print_variant_probe(
    wam: &wam_core::model::wam::Wam,
    pairs: &wam_core::model::samples::EncodedPairs,
    human_meta: &wam_core::data::lerobot::Dataset,
    memories: &BTreeMap<usize, Vec<wam_core::model::ttt::FastWeights>>,
    robot: &[wam_core::model::samples::EncodedEpisode],
    at: Option<usize>,
) -> Result<()> {
    let frame_stride = wam.cfg.frame_stride;
    use wam_core::model::adapt::{variant_probe, ProbeDemo};
    use wam_core::model::candle_core::Tensor;
    use wam_core::model::samples::video_clips;
    let tasks: std::collections::BTreeSet<&str> = robot.iter().map(|r| r.task.as_str()).collect();
    let on = at.map_or("its first clip".to_string(), |t| format!("its clip at step {t}"));
    println!("variant probe (leave-one-out nearest centroid, each scene centred; shares of the TTT blocks' outputs on one robot episode, {on}):");
    for task in tasks {
        let Some(r) = robot.iter().find(|r| r.task == task) else { continue };
        // The task's demos, each with the indices of its variant and scene (setting, seed).
        let index = |names: &mut Vec<String>, v: &str| -> usize {
            names.iter().position(|n| n == v).unwrap_or_else(|| {
                names.push(v.to_string());
                names.len() - 1
            })
        };
        let (mut variants, mut scenes) = (Vec::new(), Vec::new());
        let mut demos = Vec::new();
        for (&h, w) in memories.iter().filter(|(&h, _)| pairs.human[h].task == task) {
            let e = &pairs.human[h];
            let video = video_clips(&e.latents, &wam.cfg, frame_stride, 16)?.flatten_all()?.to_vec1::<f32>()?;
            let seed = human_meta.episodes[h].info.as_ref().map_or(0, |i| i.seed);
            let scene = format!("{}/{seed}", e.setting);
            demos.push(ProbeDemo { variant: index(&mut variants, &e.variant), group: index(&mut scenes, &scene), video, memory: w.clone() });
        }
        let clip = match at {
            Some(t) => wam_core::model::samples::video_tokens(r, t.min(r.len() - 1), &wam.cfg, frame_stride)?,
            None => video_clips(&r.latents, &wam.cfg, frame_stride, 1)?,
        };
        let goal = Tensor::new(&[r.goal], clip.device())?;
        let p = variant_probe(wam, &clip, &goal, &demos)?;
        println!(
            "  {task:<16} {} demos, {} variants: variant from the video {}/{n}, from ΔW {}/{n}, from the read-out {}/{n}; read-out change {:.3} %, between demos {:.3} %, between variants {:.3} %",
            p.memories,
            p.variants,
            p.from_video,
            p.from_weights,
            p.from_readout,
            p.readout_share * 100.0,
            p.demo_share * 100.0,
            p.variant_share * 100.0,
            n = p.memories
        );
    }
    Ok(())
}

pub fn open_loop(a: OpenLoopArgs) -> Result<()> {
    use wam_core::model::adapt::{adapt, AdaptConfig};
    use wam_core::model::candle_core::Tensor;
    use wam_core::model::openloop::{open_loop_contrast, open_loop_with, DIMS};
    use wam_core::model::samples::video_clips;
    use wam_core::model::ttt::FastWeights;
    crate::eval_cmd::check_temperature(a.temperature)?;
    if let (Some(t), Some(v)) = (&a.task, &a.variant) {
        let task: wam_core::sim::Task = t.parse()?;
        task.variant(v).map_err(|e| anyhow::anyhow!("{e} (--variant)"))?;
    }
    let dev = Device::Cpu;
    let ae = TrainedAe::load(&a.ae, &dev).with_context(|| format!("loading the autoencoder {}", a.ae.display()))?.frozen(&dev)?;
    let model = TrainedWam::load(&a.model, &dev).with_context(|| format!("loading {}", a.model.display()))?.frozen()?;
    if model.ae_fingerprint != ae.fingerprint.clone().unwrap_or_default() {
        anyhow::bail!("{} was trained on autoencoder {}, not {}; pass the matching --ae", a.model.display(), model.ae_fingerprint, a.ae.display());
    }
    let spec = SampleSpec { before: a.before, after: a.after, ..SampleSpec::uniform(model.wam.cfg.frame_stride) };
    let keep = |e: &wam_core::model::samples::EncodedEpisode| {
        a.setting.as_ref().is_none_or(|s| &e.setting == s) && a.task.as_ref().is_none_or(|t| &e.task == t) && a.variant.as_ref().is_none_or(|v| &e.variant == v)
    };
    let (eps, memories): (Vec<_>, Vec<Vec<Option<Vec<FastWeights>>>>) = match a.memory {
        MemoryArg::None => {
            let ds = Dataset::open(&a.data.join("robot")).or_else(|_| Dataset::open(&a.data)).with_context(|| format!("reading {}", a.data.display()))?;
            let eps: Vec<_> = encode_dataset(&ds, &ae, &dev)?.into_iter().filter(keep).collect();
            let n = eps.len();
            (eps, vec![vec![None; n]])
        }
        which => {
            if model.wam.ttt_blocks().is_empty() {
                anyhow::bail!("{} has no TTT memory to adapt", a.model.display());
            }
            let p = PairedDataset::open(&a.data).with_context(|| format!("reading {} (a paired dataset)", a.data.display()))?;
            let pairs = encode_pairs(&p, &ae, &dev)?;
            let own = model.adapt_config();
            let n_clips = a.clips.unwrap_or(model.clips_per_video());
            if n_clips == 0 {
                anyhow::bail!("--clips must be at least 1");
            }
            let cfg = AdaptConfig { steps: a.steps, eta: a.eta.unwrap_or(own.eta), lambda: a.lambda.unwrap_or(own.lambda), seed: a.seed, vg_weight: a.vg_weight.unwrap_or(own.vg_weight) };
            let kinds: &[MemoryArg] = if which == MemoryArg::Contrast { &[MemoryArg::Paired, MemoryArg::Other] } else { std::slice::from_ref(&a.memory) };
            let mut cache: BTreeMap<usize, Vec<FastWeights>> = BTreeMap::new();
            let mut paired_demos = BTreeMap::new();
            let (mut eps, mut mems) = (Vec::new(), vec![Vec::new(); kinds.len()]);
            // (from the robot episode's own scene, all) of the `other` memories.
            let mut others = (0usize, 0usize);
            for (ri, r) in pairs.robot.iter().enumerate().filter(|(_, r)| keep(r)) {
                let his: Option<Vec<usize>> = kinds
                    .iter()
                    .map(|k| {
                        if *k == MemoryArg::Paired {
                            pairs.pairs[ri].first().copied()
                        } else {
                            // Another variant shown in the same scene when the data has one, so
                            // that paired against other differs in the variant alone (not also
                            // in the household and layout).
                            let other = |h: &&wam_core::model::samples::EncodedEpisode| h.task == r.task && h.setting == r.setting && h.variant != r.variant;
                            pairs.human.iter().position(|h| other(&h) && h.seed.is_some() && h.seed == r.seed).or_else(|| pairs.human.iter().position(|h| other(&h)))
                        }
                    })
                    .collect();
                let Some(his) = his else { continue };
                for (k, &hi) in his.iter().enumerate() {
                    if kinds[k] == MemoryArg::Other {
                        others.0 += usize::from(r.seed.is_some() && pairs.human[hi].seed == r.seed);
                        others.1 += 1;
                    }
                    if let std::collections::btree_map::Entry::Vacant(slot) = cache.entry(hi) {
                        let h = &pairs.human[hi];
                        let clips = video_clips(&h.latents, &model.wam.cfg, model.wam.cfg.frame_stride, n_clips)?;
                        let goal = Tensor::new(vec![h.goal; clips.dim(0)?].as_slice(), &dev)?;
                        slot.insert(adapt(&model.wam, &clips, &goal, &cfg, None, &mut |_| {}, &AtomicBool::new(false))?.0);
                    }
                    mems[k].push(cache.get(&hi).cloned());
                    if kinds[k] == MemoryArg::Paired {
                        paired_demos.insert(hi, cache[&hi].clone());
                    }
                }
                eps.push(r.clone());
            }
            if !a.json {
                println!(
                    "adapted {} memories (N = {}, η = {}, λ = {}, {n_clips} clips a video) on {} human videos",
                    cache.len(),
                    cfg.steps,
                    cfg.eta,
                    cfg.lambda,
                    kinds.iter().map(|k| arg_name(*k)).collect::<Vec<_>>().join(" and ")
                );
                if others.1 > 0 {
                    println!("  other memories from the robot episode's own scene: {} of {}", others.0, others.1);
                }
                if !paired_demos.is_empty() {
                    print_variant_probe(&model.wam, &pairs, &p.human, &paired_demos, &eps, a.after)?;
                }
            }
            (eps, mems)
        }
    };
    if eps.is_empty() {
        anyhow::bail!("no robot episodes to score in {}", a.data.display());
    }
    let mut eps = eps;
    if a.goal_variant == "other" {
        if !model.wam.cfg.variant_goals {
            anyhow::bail!("--goal-variant other needs a model whose goal names the variant (oracle); {} has one goal per task", a.model.display());
        }
        for e in &mut eps {
            let vs = e.task.parse::<wam_core::sim::Task>().map(|t| t.variants()).unwrap_or_default();
            if let Some(i) = vs.iter().position(|v| *v == e.variant) {
                e.variant = vs[(i + 1) % vs.len()].to_string();
            }
        }
    }
    let row = |name: &str, v: &[f64; 5]| println!("  {name:<27}{}", v.iter().map(|v| format!(" {v:>6.3}")).collect::<String>());
    let header = || println!("  nMSE (1 = the mean action) {}", DIMS.iter().map(|d| format!(" {d:>6}")).collect::<String>());
    if let [ma, mb] = memories.as_slice() {
        if a.average > 1 {
            anyhow::bail!("--memory contrast scores one sample per example (the same noise under both memories); leave --average at 1");
        }
        let c = open_loop_contrast(&model.wam, &eps, &spec, a.examples, a.ode_steps, a.temperature, &|e| ma[e].clone(), &|e| mb[e].clone(), a.seed)?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&c)?);
            return Ok(());
        }
        println!("open loop: {} examples from {} episodes of {}, each with the same sampler noise under both memories", c.a.examples, eps.len(), a.data.display());
        header();
        row("paired memory, whole chunk", &c.a.chunk);
        row("other memory, whole chunk", &c.b.chunk);
        row("paired, first action", &c.a.first);
        row("other, first action", &c.b.first);
        println!("  {:<27}{}", "actions moved by the swap", c.moved.iter().map(|v| format!(" {v:>6.1e}")).collect::<String>());
        println!("  (moved: Σ (chunk_paired − chunk_other)² on the same scale; 0 = the memory changes nothing)");
        return Ok(());
    }
    let r = open_loop_with(&model.wam, &eps, &spec, a.examples, a.ode_steps, a.temperature, a.average, &|e| memories[0][e].clone(), a.seed)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!("open loop: {} examples from {} episodes of {}", r.examples, eps.len(), a.data.display());
    header();
    row("whole chunk", &r.chunk);
    row("first action", &r.first);
    println!("  gripper sign wrong: {:.1} %", r.grip_sign_error * 100.0);
    Ok(())
}
