//! Human–robot meta-training (paper §3.2, algorithm 1): per paired example, adapt the fast
//! weights on the phase-synchronised human clip (L_vg in video-generation mode + λ Σ L_KVM with
//! human keys/values), then compute the WAM's robot loss (video + action flow matching) with the
//! adapted W_N, and backpropagate through the inner update into the WAM, θ and W_init. The
//! adapted weights are per example and discarded.
//!
//! The KVM term's gradient is analytic ([`super::ttt::TttLayer::kvm_grad`]), so the outer
//! gradient is exact for it with first-order autodiff. The L_vg term's gradient needs a backward
//! inside the forward pass: [`VgGrad::FirstOrder`] treats it as a constant (stop-gradient);
//! [`VgGrad::Exact`] keeps it differentiable, which candle does only when the process starts
//! with `CANDLE_GRAD_DO_NOT_DETACH=1`.

use super::adapt::context_inputs;
use super::ttt::FastWeights;
use super::wam::{flow_loss, flow_loss_with_inputs, FlowBatch, Mode, Wam};
use candle_core::{Result, Tensor, Var};
use serde::{Deserialize, Serialize};

/// How the inner step uses L_vg's gradient.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VgGrad {
    /// Inner objective λ Σ L_KVM only (the `no-vg` ablation; also what the two paths share).
    Off,
    /// ∇_W L_vg as a constant in the outer backward (first-order approximation).
    FirstOrder,
    /// ∇_W L_vg differentiated through (exact second order; needs CANDLE_GRAD_DO_NOT_DETACH=1).
    Exact,
}

/// Settings of meta-training's inner loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MetaConfig {
    /// Inner steps N (paper: 1).
    pub steps: usize,
    /// Inner step size η (paper: 0.1 at meta-training).
    pub eta: f64,
    /// KVM weight λ (paper: 0.04).
    pub lambda: f64,
    /// The L_vg gradient.
    pub vg: VgGrad,
    /// The human context each example's memory is adapted on: 0, the phase-synchronised clip
    /// (paper §3.2); n ≥ 1, n clips spread over the whole paired human video, one memory over
    /// all of them, as a demo is cut and adapted on at test time. (Not written when 0, so the
    /// configurations of models from before it existed read back unchanged.)
    #[serde(default, skip_serializing_if = "is_zero")]
    pub human_clips: usize,
    /// Weight of the variant teacher's term in the outer loss ([`VariantTeacher`]; 0: none,
    /// the paper's outer loss; not written when 0).
    #[serde(default, skip_serializing_if = "is_zero_f64")]
    pub teacher_weight: f64,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

fn is_zero_f64(x: &f64) -> bool {
    *x == 0.0
}

/// A training-only signal for the memory's read-out: the variant vectors of a backbone
/// pretrained with the variant added where the read-out enters ([`super::wam::WamConfig::variant_at_ttt`]),
/// one `[task × variant goals, D]` per TTT block. Its term pulls each TTT block's read-out
/// θ_O f_{W_N}(θ_Q z) on the robot clip towards the vector of the variant the example performs,
/// so that the memory written from the human video hands the policy what the vector handed it
/// during pretraining. It reaches the TTT branch only (the read-out's input z and the human
/// clips' tokens the memory is written from are held fixed), and nothing of it exists at test
/// time: the memory is still written from the human video alone.
pub struct VariantTeacher<'a> {
    /// The vectors, one tensor per TTT block in block order (constants).
    pub vectors: &'a [Tensor],
    /// Each example's task × variant goal `[B]` (u32).
    pub goal: &'a Tensor,
}

/// Whether this process computes exact second-order gradients (read by candle per thread).
pub fn second_order_enabled() -> bool {
    std::env::var("CANDLE_GRAD_DO_NOT_DETACH").is_ok_and(|s| !s.is_empty() && s != "0")
}

/// The losses of a meta-training batch.
pub struct MetaLoss {
    /// The outer loss L_WAM^robot (video + action), to backpropagate.
    pub outer: Tensor,
    /// Its action part, as a tensor (to weight it).
    pub action_loss: Tensor,
    /// Its video part.
    pub video: f64,
    /// Its action part.
    pub action: f64,
    /// Inner L_vg at W_0.
    pub inner_vg: f64,
    /// Inner Σ L_KVM at W_0 (mean over examples).
    pub inner_kvm: f64,
    /// Inner Σ L_KVM at W_N: below `inner_kvm` when the inner step writes the human keys and
    /// values into the memory, above it when the step overshoots (η λ too large for the keys).
    pub inner_kvm_after: f64,
    /// The variant teacher's term (unweighted, a relative squared error: 1 is a read-out of
    /// zero, 0 the vectors exactly), when a teacher is given.
    pub teacher: Option<Tensor>,
}

impl MetaLoss {
    /// What meta-training descends: the outer loss, plus the variant teacher's term at its
    /// weight when there is one.
    pub fn with_teacher(&self, weight: f64) -> Result<Tensor> {
        match &self.teacher {
            Some(t) => &self.outer + (t * weight)?,
            None => Ok(self.outer.clone()),
        }
    }
}

fn scalar(t: &Tensor) -> Result<f64> {
    t.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()
}

/// `[B, …]` → `[B·n, …]`, each example repeated n times in a row (differentiable: the backward
/// sums the copies).
fn repeat_each(t: &Tensor, n: usize) -> Result<Tensor> {
    if n == 1 {
        return Ok(t.clone());
    }
    let mut dims = t.dims().to_vec();
    let mut wide = dims.clone();
    wide.insert(1, n);
    dims[0] *= n;
    t.unsqueeze(1)?.broadcast_as(wide)?.contiguous()?.reshape(dims)
}

/// The adapted fast weights of a batch of human context `[B, n·Lv, token_dim]` (n clips per
/// example, n = 1 for the phase-synchronised clip), one memory per example over all its clips,
/// differentiable w.r.t. the slow parameters (see [`VgGrad`]). Also returns the inner losses
/// at W_0.
pub fn inner_adapt(wam: &Wam, human: &Tensor, goal: &Tensor, cfg: &MetaConfig, rng: &mut impl rand::Rng) -> Result<(Vec<FastWeights>, f64, f64, f64)> {
    let a = adapt_inner(wam, human, goal, cfg, false, rng)?;
    Ok((a.w, a.vg0, a.kvm0, a.kvm_n))
}

/// What the inner loop of a batch gives.
struct Inner {
    /// W_N, differentiable w.r.t. the WAM and θ.
    w: Vec<FastWeights>,
    /// W_N again, with the human clips' tokens at the TTT blocks held fixed: differentiable
    /// w.r.t. the TTT branch alone (θ_K, θ_V, W_init), for the variant teacher's term.
    branch_only: Option<Vec<FastWeights>>,
    vg0: f64,
    kvm0: f64,
    kvm_n: f64,
}

fn adapt_inner(wam: &Wam, human: &Tensor, goal: &Tensor, cfg: &MetaConfig, branch_only: bool, rng: &mut impl rand::Rng) -> Result<Inner> {
    if cfg.vg == VgGrad::Exact && !second_order_enabled() {
        candle_core::bail!("exact second-order meta-gradients need CANDLE_GRAD_DO_NOT_DETACH=1 in the environment when the process starts");
    }
    if branch_only && cfg.vg != VgGrad::Off {
        candle_core::bail!("the variant teacher needs an inner step of the KVM term alone (--vg off)");
    }
    let (b, l, td) = human.dims3()?;
    let lv = wam.cfg.video_tokens();
    if l % lv != 0 || l == 0 {
        candle_core::bail!("human context of {l} tokens is not a whole number of {lv}-token clips");
    }
    // The clips as a batch of their own `[B·n, Lv, ·]`, each with its example's goal.
    let n = l / lv;
    let clips = human.reshape((b * n, lv, td))?;
    let clip_goal = repeat_each(goal, n)?;
    let inputs = context_inputs(wam, &clips, &clip_goal)?;
    // Keys and values of an example's clips as one context `[B, H, n·Lv, d]`.
    let keys_values = |fixed: bool| -> Result<Vec<_>> {
        inputs
            .iter()
            .map(|(layer, h)| {
                let (k, v) = layer.keys_values(&if fixed { h.detach() } else { h.clone() })?;
                let (_, heads, _, d) = k.dims4()?;
                let group = |t: Tensor| -> Result<Tensor> { t.reshape((b, n, heads, lv, d))?.transpose(1, 2)?.contiguous()?.reshape((b, heads, n * lv, d)) };
                Ok((*layer, group(k)?, group(v)?))
            })
            .collect()
    };
    let kv = keys_values(false)?;
    let branch_only = if branch_only {
        let kv = keys_values(true)?;
        let mut w = wam.init_fast(b)?;
        for _ in 0..cfg.steps {
            w = kv.iter().zip(&w).map(|((layer, k, v), wi)| wi.sgd(&layer.kvm_grad(wi, k, v)?, cfg.eta * cfg.lambda)).collect::<Result<_>>()?;
        }
        Some(w)
    } else {
        None
    };
    let mut w = wam.init_fast(b)?;
    let (mut vg0, mut kvm0) = (0.0, 0.0);
    for step in 0..cfg.steps {
        let mut g_vg: Option<Vec<FastWeights>> = None;
        if cfg.vg != VgGrad::Off {
            // Candle keeps gradients only for variables, so W enters the human pass as W + P
            // with P a zero variable: ∂L_vg/∂P = ∂L_vg/∂W at W, and on the exact path that
            // gradient stays a differentiable function of W (and so of W_init and θ).
            let probe = |t: &Tensor| -> Result<(Var, Tensor)> {
                let p = Var::zeros(t.dims(), t.dtype(), t.device())?;
                let tp = (t + p.as_tensor())?;
                Ok((p, tp))
            };
            let mut probes = Vec::with_capacity(w.len());
            let mut wp = Vec::with_capacity(w.len());
            for f in &w {
                let (p1, t1) = probe(&f.w1)?;
                let (p2, t2) = match &f.w2 {
                    Some(t) => {
                        let (p, tp) = probe(t)?;
                        (Some(p), Some(tp))
                    }
                    None => (None, None),
                };
                probes.push((p1, p2));
                // Every clip of an example reads that example's memory.
                wp.push(FastWeights { w1: repeat_each(&t1, n)?, w2: t2.as_ref().map(|t| repeat_each(t, n)).transpose()? });
            }
            let batch = FlowBatch { video: &clips, state: None, actions: None, goal: &clip_goal, context: None };
            let (lvg, _) = flow_loss(wam, &batch, Mode::VideoGen, Some(&wp), rng)?;
            if step == 0 {
                vg0 = scalar(&lvg)?;
            }
            let grads = lvg.backward()?;
            // L_vg is a mean over the B·n clips; each memory affects its own example's n clips:
            // scale by B, so that its gradient is the mean over its clips.
            let pick = |p: &Var| -> Result<Tensor> {
                let g = grads.get(p.as_tensor()).cloned().unwrap_or(p.as_tensor().zeros_like()?);
                let g = if cfg.vg == VgGrad::FirstOrder { g.detach() } else { g };
                g * b as f64
            };
            g_vg = Some(probes.iter().map(|(p1, p2)| Ok(FastWeights { w1: pick(p1)?, w2: p2.as_ref().map(pick).transpose()? })).collect::<Result<_>>()?);
        }
        let mut next = Vec::with_capacity(w.len());
        for (i, (layer, k, v)) in kv.iter().enumerate() {
            if step == 0 {
                kvm0 += scalar(&layer.kvm_loss(&w[i], k, v)?.mean_all()?)?;
            }
            let gk = layer.kvm_grad(&w[i], k, v)?;
            // eq. 5: W_{i+1} = W_i − η ∇_W (L_vg + λ Σ L_KVM)
            let mut step_w = w[i].sgd(&gk, cfg.eta * cfg.lambda)?;
            if let Some(g) = &g_vg {
                step_w = step_w.sgd(&g[i], cfg.eta)?;
            }
            next.push(step_w);
        }
        w = next;
    }
    // Σ L_KVM at W_N, for the log only (cut from the graph).
    let mut kvm_n = 0.0;
    for (i, (layer, k, v)) in kv.iter().enumerate() {
        kvm_n += scalar(&layer.kvm_loss(&w[i].detach(), &k.detach(), &v.detach())?.mean_all()?)?;
    }
    Ok(Inner { w, branch_only, vg0, kvm0, kvm_n })
}

/// The meta-training loss of a batch: adapt on `human` (per example, its phase-synchronised
/// clip or n spread clips, see [`MetaConfig::human_clips`]), then the robot flow-matching loss
/// with the adapted weights.
pub fn meta_loss(wam: &Wam, human: &Tensor, robot: &FlowBatch, cfg: &MetaConfig, teacher: Option<&VariantTeacher>, rng: &mut impl rand::Rng) -> Result<MetaLoss> {
    let a = adapt_inner(wam, human, robot.goal, cfg, teacher.is_some(), rng)?;
    let (lv, la, inputs) = flow_loss_with_inputs(wam, robot, Mode::Policy, Some(&a.w), rng)?;
    let la = la.ok_or_else(|| candle_core::Error::Msg("the robot batch needs actions".into()))?;
    let teacher = match (teacher, &a.branch_only) {
        (Some(t), Some(w)) => Some(teacher_loss(wam, w, &inputs, t)?),
        _ => None,
    };
    Ok(MetaLoss { video: scalar(&lv)?, action: scalar(&la)?, outer: (lv + &la)?, action_loss: la, inner_vg: a.vg0, inner_kvm: a.kvm0, inner_kvm_after: a.kvm_n, teacher })
}

/// The variant teacher's term: per TTT block, the mean squared difference between the
/// read-out of the adapted memory on the robot clip's tokens and the example's variant vector,
/// relative to the vectors' mean square; averaged over the blocks.
pub fn teacher_loss(wam: &Wam, fast: &[FastWeights], block_inputs: &[Tensor], teacher: &VariantTeacher) -> Result<Tensor> {
    let layers: Vec<_> = wam.blocks.iter().enumerate().filter_map(|(i, b)| b.ttt.as_ref().map(|t| (i, t))).collect();
    if teacher.vectors.len() != layers.len() || fast.len() != layers.len() {
        candle_core::bail!("the variant teacher has vectors for {} TTT blocks; this model has {}", teacher.vectors.len(), layers.len());
    }
    let mut total: Option<Tensor> = None;
    for (((bi, layer), w), v) in layers.into_iter().zip(fast).zip(teacher.vectors) {
        let z = block_inputs.get(bi).ok_or_else(|| candle_core::Error::Msg(format!("no input of block {bi}")))?.detach();
        let r = layer.readout(w, &z)?;
        let target = v.index_select(teacher.goal, 0)?.unsqueeze(1)?;
        let scale = scalar(&v.sqr()?.mean_all()?)?.max(1e-12);
        let l = (r.broadcast_sub(&target)?.sqr()?.mean_all()? / scale)?;
        total = Some(match total {
            Some(t) => (t + l)?,
            None => l,
        });
    }
    let n = teacher.vectors.len() as f64;
    total.ok_or_else(|| candle_core::Error::Msg("no TTT blocks to teach".into()))? / n
}
