//! Test-time adaptation (paper §3.3, eqs. 7–9): the WAM, θ and W_init frozen, only the fast
//! weights W of the TTT blocks move, by N SGD steps on
//! L_TTT(W) = L_vg(human videos; W) + λ Σ_ℓ L_KVM^(ℓ)(W), starting from W_init. All the videos
//! share one memory (batch 1), which is the same as one long context of their tokens.

use super::ttt::FastWeights;
use super::wam::{flow_loss, FlowBatch, Mode, Wam};
use candle_core::{Result, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};

/// Settings of the inner loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdaptConfig {
    /// Inner SGD steps N (paper: 1).
    pub steps: usize,
    /// Step size η (paper: 0.01 at test time).
    pub eta: f64,
    /// Weight λ of the KVM loss (paper: 0.04).
    pub lambda: f64,
    /// Seed of the diffusion times and noise of L_vg.
    pub seed: u64,
    /// Weight of L_vg in the objective the step descends (the paper's eq. 7: 1). At 0 the
    /// step is the KVM write alone, what meta-training's `--vg off` inner loop writes (L_vg
    /// is still evaluated for the trace). Memory files from before this field have 1.
    #[serde(default = "one")]
    pub vg_weight: f64,
}

fn one() -> f64 {
    1.0
}

impl AdaptConfig {
    /// The paper's test-time inner loop: N = 1, η = 0.01, λ = 0.04, L_vg + λ L_KVM (a model
    /// meta-trained with other values carries its own, [`super::stages::TrainedWam::adapt_config`]).
    pub const PAPER: AdaptConfig = AdaptConfig { steps: 1, eta: 0.01, lambda: 0.04, seed: 0, vg_weight: 1.0 };

    /// The objective the step descends: w L_vg + λ Σ L_KVM (w = [`AdaptConfig::vg_weight`]).
    pub fn objective(&self, lvg: &Tensor, kvm: &Tensor) -> Result<Tensor> {
        let k = (kvm * self.lambda)?;
        if self.vg_weight == 0.0 {
            Ok(k)
        } else {
            (lvg * self.vg_weight)? + k
        }
    }
}

/// Losses of one adaptation step, before the update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdaptStep {
    /// Step index.
    pub step: usize,
    /// L_vg on the human videos.
    pub loss_vg: f64,
    /// Σ_ℓ L_KVM^(ℓ).
    pub loss_kvm: f64,
    /// The objective the step descends ([`AdaptConfig::objective`]): w L_vg + λ Σ L_KVM.
    pub total: f64,
}

/// Keys and values of the TTT blocks for a set of videos: per block (layer, K, V).
pub type ContextKv<'a> = Vec<(&'a super::ttt::TttLayer, Tensor, Tensor)>;

/// The adaptation objective for `fast` on human video tokens `[M, Lv, token_dim]`:
/// (L_vg, Σ_ℓ L_KVM^(ℓ)), with the diffusion noise drawn from `seed` (so the objective is a
/// deterministic function of W for a given seed).
pub fn adapt_losses(wam: &Wam, videos: &Tensor, goal: &Tensor, fast: &[FastWeights], seed: u64) -> Result<(Tensor, Tensor)> {
    let kv = context_keys_values(wam, videos, goal)?;
    adapt_losses_with(wam, videos, goal, &kv, fast, seed)
}

/// [`adapt_losses`] with the keys and values computed once beforehand (they do not depend on W).
pub fn adapt_losses_with(wam: &Wam, videos: &Tensor, goal: &Tensor, kv: &ContextKv, fast: &[FastWeights], seed: u64) -> Result<(Tensor, Tensor)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let batch = FlowBatch { video: videos, state: None, actions: None, goal, context: None };
    let (lvg, _) = flow_loss(wam, &batch, Mode::VideoGen, Some(fast), &mut rng)?;
    // Keys and values: the human tokens at each TTT block, all videos as one context (B = 1).
    let mut kvm = Tensor::zeros((), videos.dtype(), videos.device())?;
    for (fi, (layer, k, v)) in kv.iter().enumerate() {
        let (b, h, l, d) = k.dims4()?;
        let one = |t: &Tensor| -> Result<Tensor> { t.transpose(0, 1)?.contiguous()?.reshape((1, h, b * l, d)) };
        kvm = (kvm + layer.kvm_loss(&fast[fi], &one(k)?, &one(v)?)?.sum_all()?)?;
    }
    Ok((lvg, kvm))
}

/// Keys and values of context (human) videos `[B, Lv, token_dim]` at every TTT block, per
/// example `[B, H, Lv, d]`: the clean videos' tokens at the block's input, in
/// video-generation mode, from the WAM *without* its TTT residuals. Keys that do not depend on
/// the fast weights keep L_KVM's dependence on W exactly f_W (so its gradient is analytic), and
/// the memory's keys do not shift while it is being written. The pass stops at the last TTT
/// block's input.
pub fn context_keys_values<'a>(wam: &'a Wam, videos: &Tensor, goal: &Tensor) -> Result<ContextKv<'a>> {
    context_inputs(wam, videos, goal)?
        .into_iter()
        .map(|(layer, h)| {
            let (k, v) = layer.keys_values(&h)?;
            Ok((layer, k, v))
        })
        .collect()
}

/// Each TTT layer and the context videos' tokens at its block's input `[B, Lv, D]`, what
/// [`context_keys_values`] projects (see there).
pub fn context_inputs<'a>(wam: &'a Wam, videos: &Tensor, goal: &Tensor) -> Result<Vec<(&'a super::ttt::TttLayer, Tensor)>> {
    let blocks = wam.ttt_blocks();
    let Some(&last) = blocks.last() else { return Ok(Vec::new()) };
    let b = videos.dim(0)?;
    let t1 = Tensor::ones(b, videos.dtype(), videos.device())?;
    let inputs = wam.block_inputs_upto(&super::wam::WamInput { video: videos, state: None, actions: None, t: &t1, goal, mode: Mode::VideoGen, context: None }, last)?;
    blocks
        .into_iter()
        .map(|bi| {
            let layer = wam.blocks[bi].ttt.as_ref().ok_or_else(|| candle_core::Error::Msg("TTT block without layer".into()))?;
            Ok((layer, inputs[bi].clone()))
        })
        .collect()
}

/// Runs test-time adaptation on human video tokens; returns the adapted fast weights W_N
/// (detached: a plain memory) and the per-step losses (one more entry than steps: the last is
/// the objective at W_N). The inner loop starts from W_init, or from `start` (continuing a
/// memory with more videos). `on_step` sees each entry as it is computed; `cancel` stops
/// early and returns what was adapted so far.
pub fn adapt(
    wam: &Wam,
    videos: &Tensor,
    goal: &Tensor,
    cfg: &AdaptConfig,
    start: Option<&[FastWeights]>,
    on_step: &mut dyn FnMut(&AdaptStep),
    cancel: &AtomicBool,
) -> Result<(Vec<FastWeights>, Vec<AdaptStep>)> {
    let init = wam.init_fast(1)?;
    if let Some(s) = start {
        let same = s.len() == init.len() && s.iter().zip(&init).all(|(a, b)| a.w1.dims() == b.w1.dims() && a.w2.as_ref().map(|t| t.dims().to_vec()) == b.w2.as_ref().map(|t| t.dims().to_vec()));
        if !same {
            candle_core::bail!("the memory to continue from does not fit this model's TTT layers");
        }
    }
    let mut w: Vec<FastWeights> = start.unwrap_or(&init).iter().map(|f| f.detach()).collect();
    // The videos' keys and values do not depend on W: once, outside the loop, cut from any graph.
    let kv: ContextKv = context_keys_values(wam, videos, goal)?.into_iter().map(|(l, k, v)| (l, k.detach(), v.detach())).collect();
    let mut trace = Vec::new();
    for step in 0..=cfg.steps {
        // Fresh leaves for this step: the gradient is w.r.t. W_i only, nothing else is touched.
        let vars: Vec<(Var, Option<Var>)> = w.iter().map(|f| Ok((Var::from_tensor(&f.w1)?, f.w2.as_ref().map(Var::from_tensor).transpose()?))).collect::<Result<_>>()?;
        let fw: Vec<FastWeights> = vars.iter().map(|(a, b)| FastWeights { w1: a.as_tensor().clone(), w2: b.as_ref().map(|v| v.as_tensor().clone()) }).collect();
        // The same noise at every step: the trace is one objective at successive W.
        let seed = cfg.seed;
        let (lvg, kvm) = adapt_losses_with(wam, videos, goal, &kv, &fw, seed)?;
        let total = cfg.objective(&lvg, &kvm)?;
        let s = AdaptStep {
            step,
            loss_vg: lvg.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?,
            loss_kvm: kvm.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?,
            total: total.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?,
        };
        on_step(&s);
        trace.push(s);
        if step == cfg.steps || cancel.load(Ordering::Relaxed) {
            break;
        }
        let grads = total.backward()?;
        let mut next = Vec::with_capacity(w.len());
        for (a, b) in &vars {
            let g1 = grads.get(a.as_tensor()).cloned().unwrap_or(a.as_tensor().zeros_like()?);
            let g2 = match b {
                Some(b) => Some(grads.get(b.as_tensor()).cloned().unwrap_or(b.as_tensor().zeros_like()?)),
                None => None,
            };
            // eq. 8: W_{i+1} = W_i − η ∇_W L_TTT(W_i)
            let cur = FastWeights { w1: a.as_tensor().detach(), w2: b.as_ref().map(|v| v.as_tensor().detach()) };
            next.push(cur.sgd(&FastWeights { w1: g1, w2: g2 }, cfg.eta)?.detach());
        }
        w = next;
    }
    Ok((w, trace))
}

/// How much a memory matters, per TTT block (issue: an inert memory cannot steer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemoryStats {
    /// ‖W_N − W_init‖ / ‖W_init‖ (W₁ and W₂ together), per TTT block.
    pub change: Vec<f64>,
    /// ‖θ_O f_W(θ_Q z)‖ / ‖block output‖ on the given clips, per TTT block: the residual's
    /// share of what the block passes on.
    pub residual_share: Vec<f64>,
}

/// [`MemoryStats`] of the memory `fast` on clips `[M, Lv, token_dim]` (clean, video generation).
pub fn memory_stats(wam: &Wam, videos: &Tensor, goal: &Tensor, fast: &[FastWeights]) -> Result<MemoryStats> {
    let norm = |ts: &[&Tensor]| -> Result<f64> {
        let mut s = 0.0;
        for t in ts {
            s += t.sqr()?.sum_all()?.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?;
        }
        Ok(s.sqrt())
    };
    let init = wam.init_fast(1)?;
    let mut change = Vec::new();
    for (w, w0) in fast.iter().zip(&init) {
        let d: Vec<Tensor> = w.tensors().iter().zip(w0.tensors()).map(|(a, b)| *a - b).collect::<Result<_>>()?;
        change.push(norm(&d.iter().collect::<Vec<_>>())? / norm(&w0.tensors())?.max(1e-12));
    }
    let b = videos.dim(0)?;
    let t1 = Tensor::ones(b, videos.dtype(), videos.device())?;
    let out = wam.forward(&super::wam::WamInput { video: videos, state: None, actions: None, t: &t1, goal, mode: Mode::VideoGen, context: None }, Some(fast))?;
    let mut residual_share = Vec::new();
    for (fi, bi) in wam.ttt_blocks().into_iter().enumerate() {
        let layer = wam.blocks[bi].ttt.as_ref().ok_or_else(|| candle_core::Error::Msg("TTT block without layer".into()))?;
        let r = layer.readout(&fast[fi], &out.block_inputs[bi])?;
        residual_share.push(norm(&[&r])? / norm(&[&out.block_outputs[bi]])?.max(1e-12));
    }
    Ok(MemoryStats { change, residual_share })
}

/// Whether a set of memories holds the variants their demos show (the *write* half of
/// steering, apart from whether anything reads it). Each memory comes with its demo's variant
/// and a group — its scene (setting and seed): demos of one scene differ only by the variant
/// shown (and the human's motion), while scenes differ in layout and household whatever the
/// variant — and every feature is centred per group first, so only what differs *within* a
/// scene can tell variants apart. The read-out is measured on one fixed robot clip, so
/// memories differ only by what their demos wrote.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantProbe {
    /// Memories probed.
    pub memories: usize,
    /// Distinct variants among them (chance of the rules below ≈ 1 / variants; with no
    /// structure at all the leave-one-out rule scores *below* chance, since leaving a vector
    /// out moves its own class's centroid away from it).
    pub variants: usize,
    /// Demos whose variant the leave-one-out nearest-centroid rule recovers from the demo video
    /// itself (its clips' tokens): what there is to write.
    pub from_video: usize,
    /// The same from W_N − W_init: what was written.
    pub from_weights: usize,
    /// The same from the read-out's change θ_O (f_{W_N}(q) − f_{W_init}(q)) on the robot clip:
    /// what reaches the video stream.
    pub from_readout: usize,
    /// ‖read-out change‖ / ‖block output‖, RMS over memories and TTT blocks.
    pub readout_share: f64,
    /// The part of the read-out change that differs between memories of a scene, same measure.
    pub demo_share: f64,
    /// The part that differs between variants (each memory's variant centroid over the
    /// centred features): what a policy reading the memory could act on.
    pub variant_share: f64,
}

/// One demo of a [`variant_probe`].
pub struct ProbeDemo {
    /// Index of the variant it shows.
    pub variant: usize,
    /// Index of its group (scene).
    pub group: usize,
    /// Its clips' tokens, flattened.
    pub video: Vec<f32>,
    /// The memory adapted on it.
    pub memory: Vec<FastWeights>,
}

/// `features` minus the mean of their group.
fn center_by(features: &[Vec<f32>], groups: &[usize]) -> Vec<Vec<f32>> {
    let dim = features.first().map_or(0, Vec::len);
    let mut out = features.to_vec();
    for g in groups.iter().collect::<std::collections::BTreeSet<_>>() {
        let members: Vec<usize> = (0..features.len()).filter(|&i| groups[i] == *g).collect();
        for j in 0..dim {
            let m = members.iter().map(|&i| features[i][j] as f64).sum::<f64>() / members.len() as f64;
            members.iter().for_each(|&i| out[i][j] -= m as f32);
        }
    }
    out
}

/// Memories correctly labelled by the leave-one-out nearest-centroid rule (Euclidean): each
/// feature vector is given the label whose centroid over the *other* vectors is nearest. A
/// label with no other member cannot be predicted for its only vector.
pub fn leave_one_out_nearest_centroid(features: &[Vec<f32>], labels: &[usize]) -> usize {
    let classes = labels.iter().copied().max().map_or(0, |m| m + 1);
    let dim = features.first().map_or(0, Vec::len);
    let mut sum = vec![vec![0f64; dim]; classes];
    let mut count = vec![0usize; classes];
    for (f, &l) in features.iter().zip(labels) {
        count[l] += 1;
        sum[l].iter_mut().zip(f).for_each(|(s, &x)| *s += x as f64);
    }
    let mut correct = 0;
    for (f, &l) in features.iter().zip(labels) {
        let mut best: Option<(f64, usize)> = None;
        for c in 0..classes {
            let n = count[c] - usize::from(c == l);
            if n == 0 {
                continue;
            }
            let d: f64 = (0..dim)
                .map(|j| {
                    let m = (sum[c][j] - if c == l { f[j] as f64 } else { 0.0 }) / n as f64;
                    (f[j] as f64 - m).powi(2)
                })
                .sum();
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, c));
            }
        }
        correct += usize::from(best.map(|(_, c)| c) == Some(l));
    }
    correct
}

/// [`VariantProbe`] of `demos`, their memories read on the robot clip `[1, Lv, ·]`.
pub fn variant_probe(wam: &Wam, robot_clip: &Tensor, goal: &Tensor, demos: &[ProbeDemo]) -> Result<VariantProbe> {
    let init = wam.init_fast(1)?;
    let flat = |ts: &[Tensor]| -> Result<Vec<f32>> {
        let mut v = Vec::new();
        for t in ts {
            v.extend(t.flatten_all()?.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>()?);
        }
        Ok(v)
    };
    // The clip's stream through the blocks at W_init: every memory is read on the same inputs.
    let t1 = Tensor::ones(1, robot_clip.dtype(), robot_clip.device())?;
    let out = wam.forward(&super::wam::WamInput { video: robot_clip, state: None, actions: None, t: &t1, goal, mode: Mode::VideoGen, context: None }, Some(&init))?;
    let blocks = wam.ttt_blocks();
    let mut base = Vec::new();
    let mut out_norm = Vec::new();
    for (fi, &bi) in blocks.iter().enumerate() {
        let layer = wam.blocks[bi].ttt.as_ref().ok_or_else(|| candle_core::Error::Msg("TTT block without layer".into()))?;
        base.push(layer.readout(&init[fi], &out.block_inputs[bi])?);
        out_norm.push(out.block_outputs[bi].sqr()?.sum_all()?.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?.sqrt().max(1e-12));
    }
    let (mut weights, mut reads) = (Vec::new(), Vec::new());
    for demo in demos {
        let mut dw = Vec::new();
        let mut dr = Vec::new();
        for (fi, &bi) in blocks.iter().enumerate() {
            let layer = wam.blocks[bi].ttt.as_ref().ok_or_else(|| candle_core::Error::Msg("TTT block without layer".into()))?;
            for (a, b) in demo.memory[fi].tensors().into_iter().zip(init[fi].tensors()) {
                dw.push((a - b)?);
            }
            dr.push(((layer.readout(&demo.memory[fi], &out.block_inputs[bi])? - &base[fi])? / out_norm[fi])?);
        }
        weights.push(flat(&dw)?);
        reads.push(flat(&dr)?);
    }
    let labels: Vec<usize> = demos.iter().map(|d| d.variant).collect();
    let groups: Vec<usize> = demos.iter().map(|d| d.group).collect();
    let videos: Vec<Vec<f32>> = demos.iter().map(|d| d.video.clone()).collect();
    let n = demos.len();
    let dim = reads.first().map_or(0, Vec::len);
    let centred = center_by(&reads, &groups);
    // Each memory's variant centroid over the centred features (their overall mean is 0).
    let class_mean = |i: usize, j: usize| -> f64 {
        let members: Vec<usize> = (0..n).filter(|&m| labels[m] == labels[i]).collect();
        members.iter().map(|&m| centred[m][j] as f64).sum::<f64>() / members.len() as f64
    };
    // Shares are RMS over memories and blocks: each read-out change was already divided by
    // its block's output norm, so a sum of squares over its entries is Σ_blocks share².
    let blocks_n = blocks.len().max(1) as f64;
    let rms = |f: &dyn Fn(usize, usize) -> f64| -> f64 { ((0..n).map(|i| (0..dim).map(|j| f(i, j).powi(2)).sum::<f64>()).sum::<f64>() / (n.max(1) as f64 * blocks_n)).sqrt() };
    Ok(VariantProbe {
        memories: n,
        variants: labels.iter().collect::<std::collections::BTreeSet<_>>().len(),
        from_video: leave_one_out_nearest_centroid(&center_by(&videos, &groups), &labels),
        from_weights: leave_one_out_nearest_centroid(&center_by(&weights, &groups), &labels),
        from_readout: leave_one_out_nearest_centroid(&centred, &labels),
        readout_share: rms(&|i, j| reads[i][j] as f64),
        demo_share: rms(&|i, j| centred[i][j] as f64),
        variant_share: rms(&class_mean),
    })
}
