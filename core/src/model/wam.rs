//! The world-action model: an MM-DiT in the shape of LDA (paper §3.1).
//!
//! Two token streams — video (latent patches of context and future frames) and action (a
//! proprioception token and an action chunk) — each with its own expert (norm modulation,
//! projections, MLP), coupled by joint attention over the concatenated tokens. Every block is
//! conditioned by AdaLN-Zero on c = time embedding + goal (task) embedding + mode embedding.
//! Flow matching on both streams: x_t = t·x₁ + (1 − t)·ε, the network predicts the velocity
//! x₁ − ε. In *video generation* mode the action stream is absent (what human videos train).
//!
//! TTT blocks add θ_O f_W(θ_Q z^(ℓ)) to the video stream after the block (eq. 1–2); keys and
//! values come from context tokens given to [`Wam::forward`] per block (e.g. the human video's
//! tokens at that block), and the action stream is never touched by the residual: what a TTT
//! residual adds reaches the actions only through the joint attention of the blocks after it
//! (after the last block, the video head alone).

use super::ttt::{FastWeights, TttConfig, TttLayer};
use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

/// Sizes of the WAM.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WamConfig {
    /// Hidden width D.
    pub dim: usize,
    /// Blocks L.
    pub blocks: usize,
    /// Attention heads.
    pub heads: usize,
    /// MLP hidden width as a multiple of D.
    pub mlp_ratio: usize,
    /// Latent channels c of the autoencoder.
    pub latent_channels: usize,
    /// Latent grid size (square).
    pub latent_grid: usize,
    /// Patch size over the latent grid (tokens per frame = (grid / patch)²).
    pub patch: usize,
    /// Observed (context) frames.
    pub context_frames: usize,
    /// Predicted future frames.
    pub future_frames: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Action chunk length k.
    pub chunk: usize,
    /// Proprioception dimension.
    pub state_dim: usize,
    /// Number of goals (task instructions) in the embedding table.
    pub goals: usize,
    /// The TTT branch, if any: its sizes and the blocks that carry it.
    pub ttt: Option<(TttConfig, Vec<usize>)>,
    /// Clips per human video the model reads in its context (the `icl` baseline; 0: none).
    /// They join the video stream for attention, marked by a learned embedding, and are not
    /// predicted.
    #[serde(default)]
    pub icl_clips: usize,
    /// How proprioception enters the model: standardised per dimension from the training data,
    /// heights relative to the table top. `None` (checkpoints from before it existed): raw,
    /// with heights less a fixed 0.75 m.
    #[serde(default)]
    pub state_norm: Option<StateNorm>,
    /// The goal names the variant as well as the task (one goal per task × variant): the
    /// `oracle` diagnostic, told what a human video would have to show.
    #[serde(default)]
    pub variant_goals: bool,
    /// A diagnostic form of the oracle (`pretrain --oracle --variant-at-ttt`): the variant
    /// enters where a memory's read-out does — a learned vector per task × variant added to the
    /// video tokens after each TTT block — and the AdaLN conditioning is given the task only.
    /// Whether such a policy acts on its variant says whether that path can carry a clean
    /// variant signal to the actions at all. (Not written when false.)
    #[serde(default, skip_serializing_if = "is_false")]
    pub variant_at_ttt: bool,
    /// Control steps between the frames of a clip (context, future and human clips alike), as
    /// the model was trained: test time must cut clips the same way, so it is read from here.
    /// (Not written when 4, the stride of every checkpoint from before it was recorded.)
    #[serde(default = "default_frame_stride", skip_serializing_if = "is_default_frame_stride")]
    pub frame_stride: usize,
    /// The proprioception token also gets the episode's clock: the control steps since the
    /// episode started, as [`clock_features`] (`pretrain --clock`). A robot knows how long it
    /// has been acting; the camera and the arms do not always say it (once both arms are back
    /// home, swap-place's scene differs from its start only in where two 4-cm cubes stand).
    /// (Not written when false.)
    #[serde(default, skip_serializing_if = "is_false")]
    pub clock: bool,
    /// The oldest context frame is the episode's first frame, whatever the step; the other
    /// context frames end at the step as before (`pretrain --first-frame` adds it as one more
    /// context frame). What a scene looked like at the start is gone from the last frames once
    /// objects have moved: swap-place's second phase carries B to where A *was*.
    /// (Not written when false.)
    #[serde(default, skip_serializing_if = "is_false")]
    pub first_frame: bool,
    /// The proprioception token also gets the arms' recent path: where each hand was, and
    /// whether it held, [`MOTION_LAGS`] control steps ago, as [`motion_features`]
    /// (`pretrain --motion-history`). Two frames 4 steps apart alias states that recur in an
    /// episode: stamp-paper's hand lifts the stamp where it found it and, at the end, lowers it
    /// there again; it hovers above the ink pad before and after the dip. The path since then
    /// tells them apart from what happened, not from how long it took. (Not written when false.)
    #[serde(default, skip_serializing_if = "is_false")]
    pub motion_history: bool,
}

/// How many values [`clock_features`] gives.
pub const CLOCK_FEATURES: usize = 6;

/// The clock of a [`WamConfig::clock`] model at control step `t`: ramps min(t / T, 1) for
/// T = 8, 16, …, 256 steps, each mapped to [−1, 1]. They saturate instead of growing or
/// wrapping, so a rollout slower than any training episode (swap-place may run 400 steps, its
/// demonstrations 200) feeds values seen in training; the short ramps resolve the first steps,
/// the long ones the phases of the longest task.
pub fn clock_features(t: usize) -> [f32; CLOCK_FEATURES] {
    let mut f = [0f32; CLOCK_FEATURES];
    for (i, v) in f.iter_mut().enumerate() {
        let span = (8usize << i) as f32;
        *v = 2.0 * (t as f32 / span).min(1.0) - 1.0;
    }
    f
}

/// How far back [`motion_features`] looks, in control steps: doubling, so the recent past is
/// resolved finely and a whole phase of the longest task (swap-place's ≈ 65) coarsely. Nothing
/// nearer than 8 steps: the experts move in straight segments, so the last step or two would
/// hand the policy its previous action, which it could copy instead of deciding (behaviour
/// cloning's copycat shortcut), and the two context frames already show the last 4 steps.
pub const MOTION_LAGS: [usize; 5] = [8, 16, 32, 64, 128];

/// How many values [`motion_features`] gives: per lag and arm, the hand's displacement (3)
/// and its gripper command (1).
pub const MOTION_FEATURES: usize = MOTION_LAGS.len() * 8;

/// The scale of [`motion_features`]' displacements: a hand's moves across the workspace are
/// 0.1–0.3 m, so they enter at order one.
const MOTION_SCALE: f32 = 0.1;

/// The arms' path before control step `t` of an episode whose proprioception (two arms, each
/// x, y, z, yaw, gripper; robot units) is `states[0..=t]`: for each of [`MOTION_LAGS`] and each arm,
/// the hand's position then minus now over [`MOTION_SCALE`] and its gripper then mapped to
/// [−1, 1]. Steps before the episode's start read as its first state (the arm stood still).
/// Differences, so the table's height cancels.
pub fn motion_features(states: &[Vec<f32>], t: usize) -> Vec<f32> {
    let now = &states[t];
    let mut f = Vec::with_capacity(MOTION_FEATURES);
    for lag in MOTION_LAGS {
        let then = &states[t.saturating_sub(lag)];
        for arm in 0..2 {
            let o = 5 * arm;
            f.extend((0..3).map(|k| (then[o + k] - now[o + k]) / MOTION_SCALE));
            f.push(2.0 * then[o + 4] - 1.0);
        }
    }
    f
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// The frame stride of checkpoints that do not record one.
pub const DEFAULT_FRAME_STRIDE: usize = 4;

fn default_frame_stride() -> usize {
    DEFAULT_FRAME_STRIDE
}

fn is_default_frame_stride(s: &usize) -> bool {
    *s == DEFAULT_FRAME_STRIDE
}

/// Per-dimension mean and standard deviation of the proprioception (heights relative to the
/// table top) over a model's training episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateNorm {
    /// Means.
    pub mean: Vec<f32>,
    /// Standard deviations (at least [`StateNorm::MIN_STD`]).
    pub std: Vec<f32>,
}

impl StateNorm {
    /// A dimension that barely varies (yaw, here) is scaled as if it varied by this much, so
    /// the noise of a new scene is not blown up.
    pub const MIN_STD: f32 = 0.01;

    /// The statistics of `states` (already relative to the table top).
    pub fn of(states: &[Vec<f32>], dim: usize) -> StateNorm {
        let n = states.len().max(1) as f64;
        let mean: Vec<f64> = (0..dim).map(|i| states.iter().map(|s| s[i] as f64).sum::<f64>() / n).collect();
        let std = (0..dim).map(|i| ((states.iter().map(|s| (s[i] as f64 - mean[i]).powi(2)).sum::<f64>() / n).sqrt() as f32).max(StateNorm::MIN_STD)).collect();
        StateNorm { mean: mean.into_iter().map(|m| m as f32).collect(), std }
    }
}

/// Proprioception (per arm x, y, z, yaw, gripper) with heights relative to a table top at
/// `table_h`: the robot's own frame, mounted on the table.
pub fn state_on_table(s: &[f32], table_h: f64) -> Vec<f32> {
    s.iter().enumerate().map(|(i, v)| if i % 5 == 2 { v - table_h as f32 } else { *v }).collect()
}

impl WamConfig {
    /// Proprioception to the model's input units (see [`WamConfig::state_norm`]).
    pub fn normalize_state(&self, s: &[f32], table_h: f64) -> Vec<f32> {
        match &self.state_norm {
            Some(n) => state_on_table(s, table_h).iter().zip(n.mean.iter().zip(&n.std)).map(|(v, (m, sd))| (v - m) / sd).collect(),
            None => s.iter().enumerate().map(|(i, v)| if i % 5 == 2 { v - 0.75 } else { *v }).collect(),
        }
    }

    /// Width of the model's proprioception input: the state, then the clock's features for a
    /// [`WamConfig::clock`] model, then the arms' path for a [`WamConfig::motion_history`] one.
    pub fn state_input_dim(&self) -> usize {
        self.state_dim + if self.clock { CLOCK_FEATURES } else { 0 } + if self.motion_history { MOTION_FEATURES } else { 0 }
    }

    /// The proprioception input at step `t` of states `states[0..=t]` (robot units) and clock
    /// `clock` (control steps since the episode started; `t` itself in a recorded episode): the
    /// state in the model's units ([`WamConfig::normalize_state`]), then the clock and the
    /// arms' path if the model reads them.
    pub fn state_input(&self, states: &[Vec<f32>], t: usize, clock: usize, table_h: f64) -> Vec<f32> {
        let mut v: Vec<f32> = self.normalize_state(&states[t], table_h).into_iter().take(self.state_dim).collect();
        if self.clock {
            v.extend(clock_features(clock));
        }
        if self.motion_history {
            v.extend(motion_features(states, t));
        }
        v
    }

    /// Tokens per frame.
    pub fn tokens_per_frame(&self) -> usize {
        (self.latent_grid / self.patch).pow(2)
    }
    /// Values per video token (c · p²).
    pub fn token_dim(&self) -> usize {
        self.latent_channels * self.patch * self.patch
    }
    /// Video tokens in a sequence (context + future).
    pub fn video_tokens(&self) -> usize {
        (self.context_frames + self.future_frames) * self.tokens_per_frame()
    }
    /// Bytes of the keys and values (f32) that attention keeps for `tokens` context tokens at
    /// every block: what an in-context model pays for its human clips.
    pub fn context_bytes(&self, tokens: usize) -> usize {
        tokens * 2 * self.dim * self.blocks * 4
    }
    /// The CPU default: D 128, 4 blocks, 4 heads, 8×8×8 latents in 2×2 patches
    /// (16 tokens a frame), 2 context + 2 future frames, chunks of 8 actions, TTT on blocks 1 and
    /// 3 (4 heads of d = 32, f_h = 64).
    pub fn cpu_small() -> WamConfig {
        WamConfig {
            dim: 128,
            blocks: 4,
            heads: 4,
            mlp_ratio: 4,
            latent_channels: 8,
            latent_grid: 8,
            patch: 2,
            context_frames: 2,
            future_frames: 2,
            action_dim: 10,
            chunk: 8,
            state_dim: 10,
            goals: 5,
            ttt: Some((TttConfig { dim: 128, heads: 4, head_dim: 32, fast_hidden: 64, kind: super::ttt::FastKind::Mlp, qk_norm: false, read_delta: false, read_gain: 1.0 }, vec![1, 3])),
            icl_clips: 0,
            state_norm: None,
            variant_goals: false,
            variant_at_ttt: false,
            frame_stride: DEFAULT_FRAME_STRIDE,
            clock: false,
            motion_history: false,
            first_frame: false,
        }
    }

    /// A test-sized model.
    pub fn tiny() -> WamConfig {
        WamConfig {
            dim: 16,
            blocks: 2,
            heads: 2,
            mlp_ratio: 2,
            latent_channels: 2,
            latent_grid: 4,
            patch: 2,
            context_frames: 1,
            future_frames: 1,
            action_dim: 3,
            chunk: 4,
            state_dim: 3,
            goals: 2,
            ttt: Some((TttConfig { dim: 16, heads: 2, head_dim: 4, fast_hidden: 6, kind: super::ttt::FastKind::Mlp, qk_norm: false, read_delta: false, read_gain: 1.0 }, vec![1])),
            icl_clips: 0,
            state_norm: None,
            variant_goals: false,
            variant_at_ttt: false,
            frame_stride: DEFAULT_FRAME_STRIDE,
            clock: false,
            motion_history: false,
            first_frame: false,
        }
    }
}

/// Which streams run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// Video and action streams (the robot policy).
    Policy,
    /// Video stream only (video generation; what human videos train).
    VideoGen,
}

/// A linear map `[.., in] → [.., out]` with weight `[in, out]` (named `weight`, `bias`).
#[derive(Debug, Clone)]
pub struct Lin {
    w: Tensor,
    b: Tensor,
}

impl Lin {
    /// Creates or loads the layer.
    pub fn new(i: usize, o: usize, vb: VarBuilder) -> Result<Lin> {
        Ok(Lin { w: vb.get((i, o), "weight")?, b: vb.get(o, "bias")? })
    }
    /// Applies it. A `[B, L, in]` input runs as one `[B·L, in] × [in, out]` GEMM: candle's
    /// broadcast matmul would run B small ones (and B more in the backward pass). The bias add is
    /// fused ([`super::kernels::bias_add`]: its gradient is a parallel column sum).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        match *x.dims() {
            [b, l, i] => super::kernels::bias_add(&x.reshape((b * l, i))?.matmul(&self.w)?, &self.b)?.reshape((b, l, self.w.dim(1)?)),
            [_, _] => super::kernels::bias_add(&x.matmul(&self.w)?, &self.b),
            _ => x.broadcast_matmul(&self.w)?.broadcast_add(&self.b),
        }
    }
}

/// LayerNorm without affine parameters (candle's fused one has no backward), fused for
/// `[B, L, D]` inputs ([`super::kernels::ln_modulate`] with no modulation) in processes that
/// take first-order gradients only.
pub fn layer_norm(x: &Tensor) -> Result<Tensor> {
    match x.dims() {
        &[b, _, d] if !super::meta::second_order_enabled() => {
            let zero = Tensor::zeros((b, 1, d), x.dtype(), x.device())?;
            super::kernels::ln_modulate(x, &zero, &zero)
        }
        _ => super::kernels::layer_norm_composed(x),
    }
}

fn gelu(x: &Tensor) -> Result<Tensor> {
    super::kernels::gelu(x)
}

/// One stream's expert inside a block.
#[derive(Debug, Clone)]
struct Expert {
    ada: Lin,
    qkv: Lin,
    proj: Lin,
    fc1: Lin,
    fc2: Lin,
}

impl Expert {
    fn new(cfg: &WamConfig, vb: VarBuilder) -> Result<Expert> {
        let d = cfg.dim;
        Ok(Expert {
            ada: Lin::new(d, 6 * d, vb.pp("ada"))?,
            qkv: Lin::new(d, 3 * d, vb.pp("qkv"))?,
            proj: Lin::new(d, d, vb.pp("proj"))?,
            fc1: Lin::new(d, cfg.mlp_ratio * d, vb.pp("fc1"))?,
            fc2: Lin::new(cfg.mlp_ratio * d, d, vb.pp("fc2"))?,
        })
    }
    /// The six AdaLN-Zero modulations `[B, 1, D]` each: shift, scale, gate (attention), and the
    /// same for the MLP.
    fn modulation(&self, c: &Tensor) -> Result<Vec<Tensor>> {
        self.ada.forward(&c.silu()?)?.unsqueeze(1)?.chunk(6, D::Minus1)
    }
}

fn modulate(x: &Tensor, shift: &Tensor, scale: &Tensor) -> Result<Tensor> {
    super::kernels::ln_modulate(x, shift, scale)
}

fn gated_add(z: &Tensor, y: &Tensor, gate: &Tensor) -> Result<Tensor> {
    super::kernels::gated_add(z, y, gate)
}

/// An MM-DiT block: a video expert and an action expert coupled by joint attention.
#[derive(Debug, Clone)]
pub struct Block {
    heads: usize,
    video: Expert,
    action: Expert,
    /// The TTT branch on the video stream, if this block has one.
    pub ttt: Option<TttLayer>,
    /// The variant vectors `[goals, D]` of a [`WamConfig::variant_at_ttt`] model (TTT blocks only).
    variant_read: Option<Tensor>,
}

impl Block {
    fn new(cfg: &WamConfig, index: usize, vb: VarBuilder) -> Result<Block> {
        let ttt = match &cfg.ttt {
            Some((tc, blocks)) if blocks.contains(&index) => Some(TttLayer::new(*tc, vb.pp("ttt"))?),
            _ => None,
        };
        let variant_read = if cfg.variant_at_ttt && ttt.is_some() { Some(vb.get((cfg.goals, cfg.dim), "variant_read")?) } else { None };
        Ok(Block { heads: cfg.heads, video: Expert::new(cfg, vb.pp("video"))?, action: Expert::new(cfg, vb.pp("action"))?, ttt, variant_read })
    }

    /// Joint attention over the concatenation of the streams' tokens: each stream projects its
    /// own q, k, v, attention runs over all of them ([`super::kernels::attention`]), and each
    /// stream projects its own slice of the result.
    fn attention(&self, parts: &[(Tensor, &Expert)]) -> Result<Vec<Tensor>> {
        let qkv: Vec<Tensor> = parts.iter().map(|(h, e)| e.qkv.forward(h)).collect::<Result<_>>()?;
        let qkv = if qkv.len() == 1 { qkv[0].clone() } else { Tensor::cat(&qkv, 1)? };
        let o = super::kernels::attention(&qkv, self.heads)?;
        let mut out = Vec::new();
        let mut start = 0;
        for (h, e) in parts {
            let len = h.dim(1)?;
            // A contiguous slice: the projection then runs as one GEMM.
            out.push(e.proj.forward(&o.narrow(1, start, len)?.contiguous()?)?);
            start += len;
        }
        Ok(out)
    }

    /// One block: `z` video tokens `[B, Lv, D]`, `x` action tokens `[B, La, D]` (absent in video
    /// generation), `c` conditioning `[B, D]`. Returns (ẑ, x̂) before any TTT residual.
    fn forward_base(&self, z: &Tensor, x: Option<&Tensor>, c: &Tensor) -> Result<(Tensor, Option<Tensor>)> {
        let mv = self.video.modulation(c)?;
        let hv = modulate(z, &mv[0], &mv[1])?;
        let (mut parts, ma) = (
            vec![(hv, &self.video)],
            match x {
                Some(x) => {
                    let ma = self.action.modulation(c)?;
                    Some((modulate(x, &ma[0], &ma[1])?, ma))
                }
                None => None,
            },
        );
        if let Some((ha, _)) = &ma {
            parts.push((ha.clone(), &self.action));
        }
        let att = self.attention(&parts)?;
        let z = gated_add(z, &att[0], &mv[2])?;
        let z = gated_add(&z, &self.video.fc2.forward(&gelu(&self.video.fc1.forward(&modulate(&z, &mv[3], &mv[4])?)?)?)?, &mv[5])?;
        let x = match (x, ma) {
            (Some(x), Some((_, ma))) => {
                let x = gated_add(x, &att[1], &ma[2])?;
                Some(gated_add(&x, &self.action.fc2.forward(&gelu(&self.action.fc1.forward(&modulate(&x, &ma[3], &ma[4])?)?)?)?, &ma[5])?)
            }
            _ => None,
        };
        Ok((z, x))
    }
}

/// Sinusoidal embedding of diffusion times `[B]` → `[B, dim]`.
pub fn time_embedding(t: &Tensor, dim: usize) -> Result<Tensor> {
    let half = dim / 2;
    let freqs: Vec<f32> = (0..half).map(|i| (-(1000f32.ln()) * i as f32 / half as f32).exp() * 100.0).collect();
    let f = Tensor::new(freqs.as_slice(), t.device())?.to_dtype(t.dtype())?;
    let a = t.unsqueeze(1)?.broadcast_mul(&f.unsqueeze(0)?)?;
    Tensor::cat(&[a.sin()?, a.cos()?], 1)
}

/// Inputs of one forward pass.
pub struct WamInput<'a> {
    /// Video tokens `[B, Lv, token_dim]`: context frames clean, future frames noised.
    pub video: &'a Tensor,
    /// Proprioception `[B, state_input_dim]` (policy mode; [`WamConfig::state_input`]).
    pub state: Option<&'a Tensor>,
    /// Noised action chunk `[B, k, action_dim]` (policy mode).
    pub actions: Option<&'a Tensor>,
    /// Diffusion time `[B]` in [0, 1].
    pub t: &'a Tensor,
    /// Goal indices `[B]` (u32).
    pub goal: &'a Tensor,
    /// Mode.
    pub mode: Mode,
    /// Human video clips in context `[B, M·Lv, token_dim]` (M whole clips; `icl` models only).
    pub context: Option<&'a Tensor>,
}

/// What a forward pass returns.
pub struct WamOutput {
    /// Predicted velocity of the future video tokens `[B, Lf, token_dim]` (the context tokens
    /// are given, so the output head never runs on them).
    pub video: Tensor,
    /// Predicted velocity of the action chunk `[B, k, action_dim]` (policy mode).
    pub actions: Option<Tensor>,
    /// The video stream's input to every block `[B, Lv, D]` (for keys/values of TTT layers
    /// when this pass runs on context video).
    pub block_inputs: Vec<Tensor>,
    /// The action stream's input to every block, and its final output (policy mode).
    pub action_inputs: Vec<Tensor>,
    /// The video stream's output of every block `[B, Lv, D]` (TTT residual included).
    pub block_outputs: Vec<Tensor>,
}

/// The world-action model.
#[derive(Debug, Clone)]
pub struct Wam {
    /// Sizes.
    pub cfg: WamConfig,
    video_in: Lin,
    state_in: Lin,
    /// The clock's features into the proprioception token ([`WamConfig::clock`]).
    clock_in: Option<Lin>,
    /// The arms' path into the proprioception token ([`WamConfig::motion_history`]).
    motion_in: Option<Lin>,
    action_in: Lin,
    video_pos: Tensor,
    action_pos: Tensor,
    time: Lin,
    time2: Lin,
    goal: Tensor,
    /// The task of each goal, for a [`WamConfig::variant_at_ttt`] model's conditioning.
    goal_task: Option<Tensor>,
    mode: Tensor,
    context_emb: Option<Tensor>,
    /// The blocks.
    pub blocks: Vec<Block>,
    video_out: Lin,
    action_out: Lin,
}

impl Wam {
    /// Creates or loads the model.
    pub fn new(cfg: WamConfig, vb: VarBuilder) -> Result<Wam> {
        let d = cfg.dim;
        if cfg.motion_history && cfg.state_dim != 10 {
            candle_core::bail!("the arms' path (motion_history) reads two arms' proprioception, 10 values, not {}", cfg.state_dim);
        }
        Ok(Wam {
            video_in: Lin::new(cfg.token_dim(), d, vb.pp("video_in"))?,
            state_in: Lin::new(cfg.state_dim, d, vb.pp("state_in"))?,
            clock_in: if cfg.clock { Some(Lin::new(CLOCK_FEATURES, d, vb.pp("clock_in"))?) } else { None },
            motion_in: if cfg.motion_history { Some(Lin::new(MOTION_FEATURES, d, vb.pp("motion_in"))?) } else { None },
            action_in: Lin::new(cfg.action_dim, d, vb.pp("action_in"))?,
            video_pos: vb.get((cfg.video_tokens(), d), "video_pos")?,
            action_pos: vb.get((cfg.chunk + 1, d), "action_pos")?,
            time: Lin::new(d, d, vb.pp("time"))?,
            time2: Lin::new(d, d, vb.pp("time2"))?,
            goal: vb.get((if cfg.variant_at_ttt { crate::sim::Task::ALL.len() } else { cfg.goals }, d), "goal_emb")?,
            goal_task: if cfg.variant_at_ttt {
                let rows = super::samples::task_of_variant_goals();
                if rows.len() != cfg.goals || !cfg.variant_goals {
                    candle_core::bail!("variant_at_ttt needs one goal per task × variant ({}), not {}", rows.len(), cfg.goals);
                }
                Some(Tensor::new(rows.as_slice(), vb.device())?)
            } else {
                None
            },
            mode: vb.get((2, d), "mode_emb")?,
            context_emb: if cfg.icl_clips > 0 { Some(vb.get((1, d), "context_emb")?) } else { None },
            blocks: (0..cfg.blocks).map(|i| Block::new(&cfg, i, vb.pp(format!("block{i}")))).collect::<Result<_>>()?,
            video_out: Lin::new(d, cfg.token_dim(), vb.pp("video_out"))?,
            action_out: Lin::new(d, cfg.action_dim, vb.pp("action_out"))?,
            cfg,
        })
    }

    /// The standard deviation each parameter starts from (for [`super::seeded_init`]):
    /// AdaLN modulations, output heads, θ_O, the variant vectors and the inputs of the clock
    /// and the arms' path at zero (AdaLN-Zero: each block starts as the identity, a fresh TTT
    /// branch adds nothing, and a clock added to a trained model leaves its actions as they
    /// were), embeddings small,
    /// weights He-normal.
    pub fn init_std(name: &str, dims: &[usize]) -> f64 {
        if name.ends_with("bias")
            || name.contains(".ada.")
            || name.contains("_out.")
            || name.ends_with("theta_o")
            || name.ends_with("variant_read")
            || name.starts_with("clock_in.")
            || name.starts_with("motion_in.")
        {
            0.0
        } else if name.ends_with("_pos") || name.ends_with("_emb") || name.ends_with("w2_init") {
            0.02
        } else {
            (1.0 / dims[0] as f64).sqrt()
        }
    }

    /// The device the weights live on.
    pub fn video_pos_device(&self) -> candle_core::Device {
        self.video_pos.device().clone()
    }

    /// Indices of the blocks with a TTT branch.
    pub fn ttt_blocks(&self) -> Vec<usize> {
        self.blocks.iter().enumerate().filter(|(_, b)| b.ttt.is_some()).map(|(i, _)| i).collect()
    }

    /// The variant vectors `[goals, D]` of every TTT block of a [`WamConfig::variant_at_ttt`]
    /// model, in block order (empty for any other model).
    pub fn variant_vectors(&self) -> Vec<Tensor> {
        self.blocks.iter().filter_map(|b| b.variant_read.clone()).collect()
    }

    /// W_init of every TTT block, for `b` memories.
    pub fn init_fast(&self, b: usize) -> Result<Vec<FastWeights>> {
        self.blocks.iter().filter_map(|bl| bl.ttt.as_ref()).map(|t| t.init_fast(b)).collect()
    }

    /// One forward pass. `fast` gives the fast weights of each TTT block (in block order);
    /// `None` runs the WAM without its TTT residuals.
    pub fn forward(&self, inp: &WamInput, fast: Option<&[FastWeights]>) -> Result<WamOutput> {
        self.run(inp, fast, None)
    }

    /// The video stream's input to every block up to and including `last` (`[B, Lv, D]` each),
    /// without TTT residuals: all that the keys and values of context videos need. The blocks
    /// after `last` and the output heads do not run.
    pub fn block_inputs_upto(&self, inp: &WamInput, last: usize) -> Result<Vec<Tensor>> {
        Ok(self.run(inp, None, Some(last))?.block_inputs)
    }

    fn run(&self, inp: &WamInput, fast: Option<&[FastWeights]>, stop_after: Option<usize>) -> Result<WamOutput> {
        let c = self.conditioning(inp.t, inp.goal, inp.mode)?;
        let mut z = self.video_in.forward(inp.video)?.broadcast_add(&self.video_pos)?;
        let mut x = match inp.mode {
            Mode::Policy => {
                let (Some(s), Some(a)) = (inp.state, inp.actions) else { candle_core::bail!("policy mode needs the state and the noised action chunk") };
                let width = s.dim(D::Minus1)?;
                if width != self.cfg.state_input_dim() {
                    candle_core::bail!("the proprioception input has {width} values; this model reads {}", self.cfg.state_input_dim());
                }
                // The state, the clock and the arms' path lie side by side in `s`, each with
                // its own input (the extras zero-initialised), summed into one token.
                let mut st = self.state_in.forward(&s.narrow(1, 0, self.cfg.state_dim)?.contiguous()?)?;
                let mut at = self.cfg.state_dim;
                for (lin, n) in [(&self.clock_in, CLOCK_FEATURES), (&self.motion_in, MOTION_FEATURES)] {
                    if let Some(lin) = lin {
                        st = (st + lin.forward(&s.narrow(1, at, n)?.contiguous()?)?)?;
                        at += n;
                    }
                }
                let tokens = Tensor::cat(&[st.unsqueeze(1)?, self.action_in.forward(a)?], 1)?;
                Some(tokens.broadcast_add(&self.action_pos)?)
            }
            Mode::VideoGen => None,
        };
        // In-context human clips go in front of the video tokens: embedded like video clips,
        // plus a marker, through the same video expert; cut off again before the output.
        let lc = match (inp.context, &self.context_emb) {
            (Some(h), Some(mark)) => {
                let l = h.dim(1)?;
                let lv = self.cfg.video_tokens();
                if l == 0 || l % lv != 0 {
                    candle_core::bail!("context of {l} tokens is not a whole number of {lv}-token clips");
                }
                let pos = self.video_pos.unsqueeze(0)?.broadcast_as((l / lv, lv, self.cfg.dim))?.reshape((l, self.cfg.dim))?;
                let hc = self.video_in.forward(h)?.broadcast_add(&pos)?.broadcast_add(mark)?;
                z = Tensor::cat(&[hc, z], 1)?;
                l
            }
            (Some(_), None) => candle_core::bail!("this model does not read human videos in context (it is not an icl model)"),
            (None, _) => 0,
        };
        let lv = z.dim(1)? - lc;
        let mut block_inputs = Vec::with_capacity(self.blocks.len());
        let mut action_inputs = Vec::new();
        let mut ti = 0;
        let mut block_outputs = Vec::with_capacity(self.blocks.len());
        for (bi, b) in self.blocks.iter().enumerate() {
            block_inputs.push(z.narrow(1, lc, lv)?);
            action_inputs.extend(x.iter().cloned());
            if stop_after == Some(bi) {
                let none = Tensor::zeros(0, z.dtype(), z.device())?;
                return Ok(WamOutput { video: none, actions: None, block_inputs, action_inputs, block_outputs: Vec::new() });
            }
            let (zh, xh) = b.forward_base(&z, x.as_ref(), &c)?;
            z = match (&b.ttt, fast) {
                // eq. 1–2: z^(ℓ+1) = ẑ^(ℓ+1) + θ_O f_W(θ_Q z^(ℓ)); x^(ℓ+1) = x̂^(ℓ+1)
                (Some(t), Some(f)) => {
                    let w = f.get(ti).ok_or_else(|| candle_core::Error::Msg("fewer fast weights than TTT blocks".into()))?;
                    (zh + t.readout(w, &z)?)?
                }
                _ => zh,
            };
            if let Some(v) = &b.variant_read {
                z = z.broadcast_add(&v.index_select(inp.goal, 0)?.unsqueeze(1)?)?;
            }
            if b.ttt.is_some() {
                ti += 1;
            }
            block_outputs.push(z.narrow(1, lc, lv)?);
            x = xh;
        }
        // Only the future tokens are predicted: the head skips the context frames.
        let ctx = self.cfg.context_frames * self.cfg.tokens_per_frame();
        let video = self.video_out.forward(&layer_norm(&z.narrow(1, lc + ctx, lv - ctx)?.contiguous()?)?)?;
        action_inputs.extend(x.iter().cloned());
        let actions = match x {
            Some(x) => Some(self.action_out.forward(&layer_norm(&x.narrow(1, 1, self.cfg.chunk)?.contiguous()?)?)?),
            None => None,
        };
        Ok(WamOutput { video, actions, block_inputs, action_inputs, block_outputs })
    }

    fn conditioning(&self, t: &Tensor, goal: &Tensor, mode: Mode) -> Result<Tensor> {
        let te = self.time2.forward(&self.time.forward(&time_embedding(t, self.cfg.dim)?)?.silu()?)?;
        let g = match &self.goal_task {
            Some(task) => self.goal.index_select(&task.index_select(goal, 0)?, 0)?,
            None => self.goal.index_select(goal, 0)?,
        };
        let m = self.mode.narrow(0, if mode == Mode::Policy { 0 } else { 1 }, 1)?;
        (te + g)?.broadcast_add(&m)
    }
}

/// Draws standard normal values from a seeded RNG into a tensor (candle's CPU `randn` is not
/// seeded).
pub fn randn(shape: &[usize], rng: &mut impl rand::Rng, device: &candle_core::Device) -> Result<Tensor> {
    use rand_distr::{Distribution, StandardNormal};
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_vec(v, shape, device)
}

fn randn_like(t: &Tensor, rng: &mut impl rand::Rng) -> Result<Tensor> {
    randn(t.dims(), rng, t.device())?.to_dtype(t.dtype())
}

/// Latents `[B, F, g, g, c]` (channels-last, as the autoencoder gives them) → tokens
/// `[B, F·(g/p)², c·p²]`.
pub fn patchify(lat: &Tensor, p: usize) -> Result<Tensor> {
    let (b, f, g, _, c) = lat.dims5()?;
    let n = g / p;
    lat.reshape((b * f, n, p, n, p, c))?.permute((0, 1, 3, 2, 4, 5))?.contiguous()?.reshape((b, f * n * n, p * p * c))
}

/// The inverse of [`patchify`]: tokens → latents `[B, F, g, g, c]`.
pub fn unpatchify(tokens: &Tensor, frames: usize, g: usize, p: usize) -> Result<Tensor> {
    let (b, _, pc) = tokens.dims3()?;
    let (n, c) = (g / p, pc / (p * p));
    tokens.reshape((b * frames, n, n, p, p, c))?.permute((0, 1, 3, 2, 4, 5))?.contiguous()?.reshape((b, frames, g, g, c))
}

/// A training example for the flow-matching losses.
pub struct FlowBatch<'a> {
    /// Clean video tokens `[B, Lv, token_dim]` (context then future frames).
    pub video: &'a Tensor,
    /// Proprioception `[B, state_input_dim]` (policy mode; [`WamConfig::state_input`]).
    pub state: Option<&'a Tensor>,
    /// Clean action chunk `[B, k, action_dim]` (policy mode).
    pub actions: Option<&'a Tensor>,
    /// Goal indices `[B]` (u32).
    pub goal: &'a Tensor,
    /// Human clips in context (`icl` models), see [`WamInput::context`].
    pub context: Option<&'a Tensor>,
}

/// The flow-matching losses of a batch: (video, action) mean squared velocity errors, the
/// video loss over future tokens only. Times and noise come from `rng`.
pub fn flow_loss(wam: &Wam, batch: &FlowBatch, mode: Mode, fast: Option<&[FastWeights]>, rng: &mut impl rand::Rng) -> Result<(Tensor, Option<Tensor>)> {
    let (lv, la, _) = flow_loss_with_inputs(wam, batch, mode, fast, rng)?;
    Ok((lv, la))
}

/// [`flow_loss`], and the video stream's input to every block of that pass (what a TTT
/// read-out reads there; meta-training's variant teacher compares it).
pub fn flow_loss_with_inputs(wam: &Wam, batch: &FlowBatch, mode: Mode, fast: Option<&[FastWeights]>, rng: &mut impl rand::Rng) -> Result<(Tensor, Option<Tensor>, Vec<Tensor>)> {
    let dev = batch.video.device();
    let (b, lv, td) = batch.video.dims3()?;
    let ctx = wam.cfg.context_frames * wam.cfg.tokens_per_frame();
    let tv: Vec<f32> = (0..b).map(|_| rng.gen_range(0.0..1.0)).collect();
    let t = Tensor::new(tv.as_slice(), dev)?.to_dtype(batch.video.dtype())?;
    let tb = t.reshape((b, 1, 1))?;
    let future = batch.video.narrow(1, ctx, lv - ctx)?;
    let eps = randn(&[b, lv - ctx, td], rng, dev)?.to_dtype(batch.video.dtype())?;
    // x_t = t·x₁ + (1 − t)·ε, velocity target x₁ − ε
    let noised = (future.broadcast_mul(&tb)? + eps.broadcast_mul(&(1.0 - &tb)?)?)?;
    let video_in = Tensor::cat(&[batch.video.narrow(1, 0, ctx)?, noised], 1)?;
    let (act_in, act_target) = match (mode, batch.actions) {
        (Mode::Policy, Some(a)) => {
            let e = randn_like(a, rng)?;
            ((Some((a.broadcast_mul(&tb)? + e.broadcast_mul(&(1.0 - &tb)?)?)?)), Some((a - e)?))
        }
        _ => (None, None),
    };
    let out = wam.forward(&WamInput { video: &video_in, state: batch.state, actions: act_in.as_ref(), t: &t, goal: batch.goal, mode, context: batch.context }, fast)?;
    let lv_loss = (out.video - (future - eps)?)?.sqr()?.mean_all()?;
    let la = match (out.actions, act_target) {
        (Some(p), Some(tgt)) => Some((p - tgt)?.sqr()?.mean_all()?),
        _ => None,
    };
    Ok((lv_loss, la, out.block_inputs))
}

/// Memory guidance, classifier-free guidance (Ho & Salimans 2022) with the memory as the
/// condition: every Euler step also runs the model with `reference`, a memory nothing was
/// written into (W_init), and follows v_ref + `weight` · (v_mem − v_ref). Weight 1 is the
/// plain sampler; above 1 the flow moves further in the direction the written memory moves
/// it, at the cost of a second forward pass a step. Not part of the paper's sampler.
#[derive(Clone, Copy)]
pub struct Guidance<'a> {
    /// The reference memory (in block order, as `fast`).
    pub reference: &'a [FastWeights],
    /// The guidance weight w.
    pub weight: f64,
}

/// Samples the future by Euler integration of the learned flow from noise (t = 0) to data
/// (t = 1): the imagined future video tokens `[B, Lf, token_dim]` and, in policy mode, the
/// action chunk `[B, k, action_dim]`, generated jointly. `human` are in-context clips
/// (`icl` models); `guidance` guides by the memory (`None`, or weight 1: the plain sampler).
#[allow(clippy::too_many_arguments)]
pub fn sample(
    wam: &Wam,
    context: &Tensor,
    human: Option<&Tensor>,
    state: Option<&Tensor>,
    goal: &Tensor,
    mode: Mode,
    fast: Option<&[FastWeights]>,
    guidance: Option<Guidance>,
    steps: usize,
    temperature: f64,
    rng: &mut impl rand::Rng,
) -> Result<(Tensor, Option<Tensor>)> {
    let guidance = guidance.filter(|g| g.weight != 1.0);
    let cfg = &wam.cfg;
    let (b, _, td) = context.dims3()?;
    let lf = cfg.future_frames * cfg.tokens_per_frame();
    // The starting noise, scaled by the temperature (1: a draw from the learned distribution;
    // below 1 the flow starts nearer its centre and lands nearer the likeliest chunk).
    let start = |shape: &[usize], rng: &mut _| -> Result<Tensor> {
        let z = randn(shape, rng, context.device())?.to_dtype(context.dtype())?;
        if temperature == 1.0 {
            Ok(z)
        } else {
            z.affine(temperature, 0.0)
        }
    };
    let mut x = start(&[b, lf, td], rng)?;
    let mut a = match mode {
        Mode::Policy => Some(start(&[b, cfg.chunk, cfg.action_dim], rng)?),
        Mode::VideoGen => None,
    };
    let n = steps.max(1);
    for i in 0..n {
        let t = Tensor::full(i as f32 / n as f32, b, context.device())?.to_dtype(context.dtype())?;
        let video = Tensor::cat(&[context, &x], 1)?;
        let inp = WamInput { video: &video, state, actions: a.as_ref(), t: &t, goal, mode, context: human };
        let mut out = wam.forward(&inp, fast)?;
        if let Some(g) = guidance {
            let r = wam.forward(&inp, Some(g.reference))?;
            let guide = |c: Tensor, r: Tensor| -> Result<Tensor> { &r + ((c - &r)? * g.weight)? };
            out.video = guide(out.video, r.video)?;
            out.actions = match (out.actions, r.actions) {
                (Some(c), Some(r)) => Some(guide(c, r)?),
                (c, _) => c,
            };
        }
        // Detached every step: nothing differentiates through the sampler, and a graph kept
        // across steps grows with steps × batch (a model loaded as variables records one).
        x = (x + (out.video / n as f64)?)?.detach();
        if let (Some(av), Some(pa)) = (a.as_ref(), out.actions.as_ref()) {
            a = Some((av + (pa / n as f64)?)?.detach());
        }
    }
    Ok((x.detach(), a.map(|t| t.detach())))
}
