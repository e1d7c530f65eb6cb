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

use super::adapt::context_keys_values;
use super::ttt::FastWeights;
use super::wam::{flow_loss, FlowBatch, Mode, Wam};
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
}

fn is_zero(n: &usize) -> bool {
    *n == 0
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
    if cfg.vg == VgGrad::Exact && !second_order_enabled() {
        candle_core::bail!("exact second-order meta-gradients need CANDLE_GRAD_DO_NOT_DETACH=1 in the environment when the process starts");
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
    let kv = context_keys_values(wam, &clips, &clip_goal)?;
    // Keys and values of an example's clips as one context `[B, H, n·Lv, d]`.
    let kv: Vec<_> = kv
        .into_iter()
        .map(|(layer, k, v)| {
            let (_, h, _, d) = k.dims4()?;
            let group = |t: Tensor| -> Result<Tensor> { t.reshape((b, n, h, lv, d))?.transpose(1, 2)?.contiguous()?.reshape((b, h, n * lv, d)) };
            Ok((layer, group(k)?, group(v)?))
        })
        .collect::<Result<_>>()?;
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
    Ok((w, vg0, kvm0, kvm_n))
}

/// The meta-training loss of a batch: adapt on `human` (per example, its phase-synchronised
/// clip or n spread clips, see [`MetaConfig::human_clips`]), then the robot flow-matching loss
/// with the adapted weights.
pub fn meta_loss(wam: &Wam, human: &Tensor, robot: &FlowBatch, cfg: &MetaConfig, rng: &mut impl rand::Rng) -> Result<MetaLoss> {
    let (w, inner_vg, inner_kvm, inner_kvm_after) = inner_adapt(wam, human, robot.goal, cfg, rng)?;
    let (lv, la) = flow_loss(wam, robot, Mode::Policy, Some(&w), rng)?;
    let la = la.ok_or_else(|| candle_core::Error::Msg("the robot batch needs actions".into()))?;
    Ok(MetaLoss { video: scalar(&lv)?, action: scalar(&la)?, outer: (lv + &la)?, action_loss: la, inner_vg, inner_kvm, inner_kvm_after })
}
