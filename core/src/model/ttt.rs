//! Fast-weight TTT layers (paper eqs. 1–5 and appendix A).
//!
//! A TTT layer has slow projections θ_K, θ_V, θ_Q (D → H·d) and θ_O (H·d → D) and a per-head
//! fast network f_W with initial weights W_init. Keys and values come from context (human)
//! tokens, queries from the current video tokens; the layer adds θ_O f_W(θ_Q z) to the video
//! stream only (eq. 1–2). Fast weights are adapted by SGD on
//! L_adapt = L_vg + λ Σ_ℓ L_KVM^(ℓ), with L_KVM = ‖f_W(K) − V‖² / (B·L_h·d) (eq. 3).
//!
//! Conventions: tokens are row vectors; per-head tensors are `[B, H, L, d]`; fast weights carry
//! a batch dimension (one memory per example in meta-training; one memory for all the videos at
//! test time, which is the same as concatenating their tokens along L with B = 1). The norm
//! sums over heads, so L_KVM of an example is its total squared error over (L_h·d).
//!
//! The fast network is linear, f_W(x) = x W (the witness of appendix A), a residual MLP,
//! f_W(x) = x + gelu(x W₁) W₂, or TTT-MLP with its LayerNorm, f_W(x) = x + LN(gelu(x W₁) W₂).
//! GELU is our fused kernel ([`super::kernels`]), differentiable twice; the LayerNorm is written
//! with tensor ops so its analytic gradient is differentiable too.

use super::kernels::bmm;
use candle_core::{DType, Result, Tensor, D};
use candle_nn::{Init, VarBuilder};

/// Which fast network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FastKind {
    /// f_W(x) = x W, W: d × d per head.
    Linear,
    /// f_W(x) = x + gelu(x W₁) W₂, W₁: d × f_h, W₂: f_h × d per head.
    Mlp,
    /// f_W(x) = x + LN(gelu(x W₁) W₂) (TTT-MLP with its LayerNorm, no affine): the memory's
    /// part of the read-out is O(1) whatever the scale of W₂, so what the memory stores is not
    /// drowned by the identity path.
    MlpLn,
    /// f_W(x) = x W₁ W₂, W₁: d × r, W₂: r × d per head, r = `fast_hidden`: a low-rank adapter
    /// on the video stream in place of the memory (the `lora` baseline, adapted with λ = 0).
    LowRank,
}

/// Sizes of a TTT layer.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TttConfig {
    /// Model width D of the video stream.
    pub dim: usize,
    /// Heads H.
    pub heads: usize,
    /// Head dimension d (paper: 48).
    pub head_dim: usize,
    /// Hidden width f_h of the fast MLP (paper: 128), or the rank r of a low-rank adapter.
    pub fast_hidden: usize,
    /// The fast network.
    pub kind: FastKind,
    /// Keys and queries RMS-normalised per head and token (‖k‖² = d): the inner step's
    /// curvature, and so the η λ it tolerates without overshooting, no longer follows the scale
    /// of θ_K and of the block's input, which meta-training moves. Off in checkpoints from
    /// before it existed.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub qk_norm: bool,
    /// The branch reads the memory's change only, θ_O (f_W(q) − f_{W_init}(q)) (a diagnostic,
    /// not the paper's read-out): at W_init it adds nothing, so all it adds comes from what the
    /// human video wrote, not from the identity path and W_init that every example shares.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub read_delta: bool,
    /// The read-out sees the memory's change amplified, f_{W_init + α (W − W_init)}(q) with
    /// α = `read_gain` (1: the paper's read-out). The write is untouched (the inner step and
    /// its KVM fit are the same), only how strongly what it wrote reaches the video stream:
    /// L_KVM is a mean over the context's L_h·d entries, so one step writes each human token
    /// with weight ∝ η λ / (L_h d), and what differs between demos reaches the stream at
    /// 1e-4–1e-3 of a block's output. With one inner step (N = 1) it is the same as an
    /// α times larger η (W_init − α η ∇ either way; tested): only the logged KVM loss after
    /// the step and the saved W_N differ. Not written when 1.
    #[serde(default = "unit", skip_serializing_if = "is_unit")]
    pub read_gain: f64,
}

fn unit() -> f64 {
    1.0
}

fn is_unit(x: &f64) -> bool {
    *x == 1.0
}

impl TttConfig {
    /// H · d.
    pub fn inner(&self) -> usize {
        self.heads * self.head_dim
    }
}

/// Fast weights of one layer, one memory per batch element.
#[derive(Debug, Clone)]
pub struct FastWeights {
    /// Linear: W `[B, H, d, d]`; MLP: W₁ `[B, H, d, f_h]`.
    pub w1: Tensor,
    /// MLP only: W₂ `[B, H, f_h, d]`.
    pub w2: Option<Tensor>,
}

impl FastWeights {
    /// `self − η · grad`, elementwise per tensor (eq. 5).
    pub fn sgd(&self, grad: &FastWeights, eta: f64) -> Result<FastWeights> {
        let w1 = (&self.w1 - (&grad.w1 * eta)?)?;
        let w2 = match (&self.w2, &grad.w2) {
            (Some(a), Some(g)) => Some((a - (g * eta)?)?),
            _ => None,
        };
        Ok(FastWeights { w1, w2 })
    }

    /// `self + other`.
    pub fn add(&self, other: &FastWeights) -> Result<FastWeights> {
        let w2 = match (&self.w2, &other.w2) {
            (Some(a), Some(b)) => Some((a + b)?),
            _ => None,
        };
        Ok(FastWeights { w1: (&self.w1 + &other.w1)?, w2 })
    }

    /// A copy cut from the autodiff graph (test time: the adapted memory is a plain value).
    pub fn detach(&self) -> FastWeights {
        FastWeights { w1: self.w1.detach(), w2: self.w2.as_ref().map(|t| t.detach()) }
    }

    /// Bytes of the weights (what a memory costs to keep, whatever the number of videos).
    pub fn bytes(&self) -> usize {
        self.tensors().iter().map(|t| t.elem_count() * t.dtype().size_in_bytes()).sum()
    }

    /// The tensors, W₁ first.
    pub fn tensors(&self) -> Vec<&Tensor> {
        std::iter::once(&self.w1).chain(self.w2.iter()).collect()
    }
}

/// GELU (tanh form), fused ([`super::kernels`]).
pub use super::kernels::{gelu, gelu_grad};

/// Slow parameters of one TTT layer.
#[derive(Debug, Clone)]
pub struct TttLayer {
    /// Sizes.
    pub cfg: TttConfig,
    /// θ_K `[D, H·d]`.
    pub theta_k: Tensor,
    /// θ_V `[D, H·d]`.
    pub theta_v: Tensor,
    /// θ_Q `[D, H·d]`.
    pub theta_q: Tensor,
    /// θ_O `[H·d, D]`.
    pub theta_o: Tensor,
    /// W_init: W − I `[H, d, d]` (linear) or W₁ `[H, d, f_h]` (MLP).
    pub w1_init: Tensor,
    /// W₂,init `[H, f_h, d]` (MLP only).
    pub w2_init: Option<Tensor>,
}

impl TttLayer {
    /// Creates (or loads, through the VarBuilder) the layer's slow parameters. Names are stable:
    /// `theta_k`, `theta_v`, `theta_q`, `theta_o`, `w1_init`, `w2_init`.
    pub fn new(cfg: TttConfig, vb: VarBuilder) -> Result<TttLayer> {
        let (dm, hd, h, d, f) = (cfg.dim, cfg.inner(), cfg.heads, cfg.head_dim, cfg.fast_hidden);
        let proj = |name: &str, a: usize, b: usize| vb.get_with_hints((a, b), name, Init::Randn { mean: 0.0, stdev: (1.0 / a as f64).sqrt() });
        let theta_k = proj("theta_k", dm, hd)?;
        let theta_v = proj("theta_v", dm, hd)?;
        let theta_q = proj("theta_q", dm, hd)?;
        // θ_O starts at zero, so a freshly attached TTT branch leaves the WAM's output unchanged.
        let theta_o = vb.get_with_hints((hd, dm), "theta_o", Init::Const(0.0))?;
        let (w1_init, w2_init) = match cfg.kind {
            // Stored as the offset from the identity (added in `init_fast`), so a zero offset is
            // the identity map and the stored tensor is the variable itself.
            FastKind::Linear => (vb.get_with_hints((h, d, d), "w1_init", Init::Const(0.0))?, None),
            // Low rank: W₂ starts small but not zero, or with θ_O = 0 no gradient reaches anything.
            FastKind::Mlp | FastKind::MlpLn | FastKind::LowRank => (
                vb.get_with_hints((h, d, f), "w1_init", Init::Randn { mean: 0.0, stdev: (1.0 / d as f64).sqrt() })?,
                Some(vb.get_with_hints((h, f, d), "w2_init", Init::Randn { mean: 0.0, stdev: 0.02 })?),
            ),
        };
        Ok(TttLayer { cfg, theta_k, theta_v, theta_q, theta_o, w1_init, w2_init })
    }

    /// W_0 = W_init for a batch of `b` memories (differentiable w.r.t. W_init). For the linear
    /// kind W_init = I + the stored offset.
    pub fn init_fast(&self, b: usize) -> Result<FastWeights> {
        let rep = |t: &Tensor| -> Result<Tensor> {
            let dims = t.dims();
            t.unsqueeze(0)?.broadcast_as((b, dims[0], dims[1], dims[2]))?.contiguous()
        };
        let w1 = match self.cfg.kind {
            FastKind::Linear => {
                let d = self.cfg.head_dim;
                let eye = Tensor::eye(d, self.w1_init.dtype(), self.w1_init.device())?;
                self.w1_init.broadcast_add(&eye)?
            }
            FastKind::Mlp | FastKind::MlpLn | FastKind::LowRank => self.w1_init.clone(),
        };
        Ok(FastWeights { w1: rep(&w1)?, w2: self.w2_init.as_ref().map(rep).transpose()? })
    }

    /// `[B, L, D]` tokens through a projection `[D, H·d]`, split into heads `[B, H, L, d]`.
    pub fn heads(&self, x: &Tensor, theta: &Tensor) -> Result<Tensor> {
        let (b, l, dm) = x.dims3()?;
        // One [B·L, D] GEMM rather than B broadcast ones.
        x.reshape((b * l, dm))?.matmul(theta)?.reshape((b, l, self.cfg.heads, self.cfg.head_dim))?.transpose(1, 2)?.contiguous()
    }

    /// Keys and values of context tokens `h` `[B, L_h, D]`.
    pub fn keys_values(&self, h: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((self.key_norm(self.heads(h, &self.theta_k)?)?, self.heads(h, &self.theta_v)?))
    }

    /// A key or query per head `[B, H, L, d]`, RMS-normalised when the config asks for it.
    fn key_norm(&self, x: Tensor) -> Result<Tensor> {
        if !self.cfg.qk_norm {
            return Ok(x);
        }
        // Composed from tensor ops: differentiable twice, like the rest of the inner step.
        x.broadcast_div(&(x.sqr()?.mean_keepdim(D::Minus1)? + 1e-6)?.sqrt()?)
    }

    /// f_W(x) for per-head inputs `[B, H, L, d]`.
    pub fn apply(&self, fast: &FastWeights, x: &Tensor) -> Result<Tensor> {
        // Broadcasting products: one memory (batch 1) can be read by many queries' batches.
        match (&self.cfg.kind, &fast.w2) {
            (FastKind::Linear, _) => bmm(x, &fast.w1),
            (FastKind::Mlp, Some(w2)) => x + bmm(&gelu(&bmm(x, &fast.w1)?)?, w2)?,
            (FastKind::MlpLn, Some(w2)) => x + head_norm(&bmm(&gelu(&bmm(x, &fast.w1)?)?, w2)?)?.0,
            (FastKind::LowRank, Some(w2)) => bmm(&bmm(x, &fast.w1)?, w2),
            (_, None) => candle_core::bail!("MLP and low-rank fast weights need W2"),
        }
    }

    /// Eq. 3 per example: L_KVM = ‖f_W(K) − V‖² / (L_h · d), summed over heads; `[B]`.
    pub fn kvm_loss(&self, fast: &FastWeights, k: &Tensor, v: &Tensor) -> Result<Tensor> {
        let (_, _, l, d) = k.dims4()?;
        let r = (self.apply(fast, k)? - v)?;
        // eq. 3: L_KVM = ‖f_W(K_h) − V_h‖² / (B·L_h·d), one memory per example (B = 1 each)
        r.sqr()?.sum((1, 2, 3))? / (l * d) as f64
    }

    /// The analytic gradient of [`TttLayer::kvm_loss`] w.r.t. the fast weights, written with
    /// tensor ops so that it is itself differentiable w.r.t. K, V and W (the outer gradient of
    /// meta-training flows through it with first-order autodiff alone).
    pub fn kvm_grad(&self, fast: &FastWeights, k: &Tensor, v: &Tensor) -> Result<FastWeights> {
        let (_, _, l, d) = k.dims4()?;
        let scale = 2.0 / (l * d) as f64;
        let kt = k.t()?;
        match (&self.cfg.kind, &fast.w2) {
            (FastKind::Linear, _) => {
                // L = ‖K W − V‖² / (L d):  ∂L/∂W = (2 / (L d)) Kᵀ (K W − V)
                let r = (bmm(k, &fast.w1)? - v)?;
                Ok(FastWeights { w1: (bmm(&kt, &r)? * scale)?, w2: None })
            }
            (FastKind::Mlp, Some(w2)) => {
                let z = bmm(k, &fast.w1)?;
                let a = gelu(&z)?;
                let r = ((k + bmm(&a, w2)?)? - v)?;
                let g = (r * scale)?; // ∂L/∂f
                let gw2 = bmm(&a.t()?, &g)?; // aᵀ g
                let ga = bmm(&g, &w2.t()?)?; // g W₂ᵀ
                let gz = (ga * gelu_grad(&z)?)?;
                Ok(FastWeights { w1: bmm(&kt, &gz)?, w2: Some(gw2) })
            }
            (FastKind::MlpLn, Some(w2)) => {
                let z = bmm(k, &fast.w1)?;
                let a = gelu(&z)?;
                let (n, inv) = head_norm(&bmm(&a, w2)?)?;
                // ∂L/∂LN(y), then through the LayerNorm: ∂L/∂y = (g − mean(g) − n · mean(g ⊙ n)) / σ.
                let g = (((k + &n)? - v)? * scale)?;
                let gn = (&g * &n)?.mean_keepdim(D::Minus1)?;
                let gy = g.broadcast_sub(&g.mean_keepdim(D::Minus1)?)?.sub(&n.broadcast_mul(&gn)?)?.broadcast_mul(&inv)?;
                let gw2 = bmm(&a.t()?, &gy)?;
                let ga = bmm(&gy, &w2.t()?)?;
                let gz = (ga * gelu_grad(&z)?)?;
                Ok(FastWeights { w1: bmm(&kt, &gz)?, w2: Some(gw2) })
            }
            (FastKind::LowRank, Some(w2)) => {
                // L = ‖K W₁ W₂ − V‖² / (L d):  ∂L/∂W₂ = (K W₁)ᵀ g,  ∂L/∂W₁ = Kᵀ g W₂ᵀ
                let a = bmm(k, &fast.w1)?;
                let g = ((bmm(&a, w2)? - v)? * scale)?;
                let gw2 = bmm(&a.t()?, &g)?;
                let gw1 = bmm(&kt, &bmm(&g, &w2.t()?)?)?;
                Ok(FastWeights { w1: gw1, w2: Some(gw2) })
            }
            (_, None) => candle_core::bail!("MLP and low-rank fast weights need W2"),
        }
    }

    /// The residual the layer adds to the video stream (eq. 2): θ_O f_W(θ_Q z), `[B, L, D]`
    /// (see [`TttConfig::read_delta`] and [`TttConfig::read_gain`] for the diagnostic forms).
    pub fn readout(&self, fast: &FastWeights, z: &Tensor) -> Result<Tensor> {
        let (b, l, _) = z.dims3()?;
        let q = self.key_norm(self.heads(z, &self.theta_q)?)?;
        let gained;
        let read = if self.cfg.read_gain == 1.0 {
            fast
        } else {
            // W_init + α (W − W_init), as two SGD-shaped updates: (W − W_init), then W_init − (−α)·it.
            let init = self.init_fast(fast.w1.dim(0)?)?;
            gained = init.sgd(&fast.sgd(&init, 1.0)?, -self.cfg.read_gain)?;
            &gained
        };
        let mut y = self.apply(read, &q)?;
        if self.cfg.read_delta {
            y = (y - self.apply(&self.init_fast(1)?, &q)?)?;
        }
        let y = y.transpose(1, 2)?.contiguous()?.reshape((b * l, self.cfg.inner()))?;
        y.matmul(&self.theta_o)?.reshape((b, l, self.cfg.dim))
    }

    /// The slow parameters, for optimisers and gradient checks.
    pub fn slow_params(&self) -> Vec<&Tensor> {
        let mut v = vec![&self.theta_k, &self.theta_v, &self.theta_q, &self.theta_o, &self.w1_init];
        v.extend(self.w2_init.iter());
        v
    }
}

/// LayerNorm without affine over the head dimension (last axis) of `[B, H, L, d]`: the normed
/// tensor and 1/σ `[B, H, L, 1]`. Composed of tensor ops, so it is differentiable twice.
fn head_norm(y: &Tensor) -> Result<(Tensor, Tensor)> {
    let c = y.broadcast_sub(&y.mean_keepdim(D::Minus1)?)?;
    let inv = (c.sqr()?.mean_keepdim(D::Minus1)? + 1e-5)?.sqrt()?.recip()?;
    Ok((c.broadcast_mul(&inv)?, inv))
}

/// `n` inner SGD steps on λ·L_KVM alone (eq. 5 with the L_vg term left to the caller), from `w0`.
/// The result stays differentiable w.r.t. W_init, θ_K and θ_V through the analytic gradient.
pub fn adapt_kvm(layer: &TttLayer, w0: &FastWeights, k: &Tensor, v: &Tensor, steps: usize, eta: f64, lambda: f64) -> Result<FastWeights> {
    let mut w = w0.clone();
    for _ in 0..steps {
        let g = layer.kvm_grad(&w, k, v)?;
        w = w.sgd(&g, eta * lambda)?;
    }
    Ok(w)
}

/// Mean over the batch of a per-example loss `[B]`, as a scalar.
pub fn batch_mean(per_example: &Tensor) -> Result<Tensor> {
    per_example.mean(D::Minus1)
}

/// Whether a dtype is a float type the analytic paths support.
pub fn supported(dtype: DType) -> bool {
    matches!(dtype, DType::F32 | DType::F64)
}
