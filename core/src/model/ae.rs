//! The frame autoencoder: LDA works on frozen DINOv3 features and has no pixel
//! decoder; we need pixels for the imagined-video preview, so a small convolutional autoencoder
//! trained on sim frames of both embodiments and settings maps 64×64×3 frames to 8×8×c latents
//! (the WAM's visual tokens) and back. It is trained once (`wam train-ae`) and frozen.

use super::checkpoint::{self, CheckpointError};
use crate::sim::world::Image;
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Checkpoint kind of an autoencoder.
pub const KIND: &str = "wam-autoencoder";

/// Sizes of the autoencoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AeConfig {
    /// Frame size (square).
    pub resolution: usize,
    /// Latent grid size (square); `resolution / latent` must be a power of two.
    pub latent: usize,
    /// Latent channels c.
    pub channels: usize,
    /// Width of the convolutional trunk.
    pub width: usize,
}

impl AeConfig {
    /// 64×64×3 → 8×8×8, trunk width 48: the CPU default.
    pub fn cpu_small() -> AeConfig {
        AeConfig { resolution: 64, latent: 8, channels: 8, width: 48 }
    }
    /// Stride-2 stages between frame and latent.
    pub fn stages(&self) -> usize {
        (self.resolution / self.latent).trailing_zeros() as usize
    }
    /// Checks the sizes.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let r = self.resolution / self.latent.max(1);
        if self.latent == 0 || !self.resolution.is_multiple_of(self.latent) || !r.is_power_of_two() || r < 4 {
            return Err(format!("resolution {} / latent {} must be a power of two ≥ 4", self.resolution, self.latent));
        }
        if self.channels == 0 || self.width == 0 {
            return Err("channels and width must be positive".into());
        }
        Ok(())
    }
}

/// A 3×3 convolution (stride 1, zero padding) on channels-last tensors `[B, H, W, C]`, written
/// as the nine shifted views concatenated along channels and one matmul. Candle's CPU conv2d
/// backward is a naive loop; this form trains about ten times faster on two cores and uses only
/// ops whose gradients are exact.
pub struct Conv3 {
    weight: Tensor,
    bias: Tensor,
}

impl Conv3 {
    /// `cin → cout` channels.
    pub fn new(cin: usize, cout: usize, vb: VarBuilder) -> Result<Conv3> {
        let fan_in = 9 * cin;
        let weight = vb.get_with_hints((fan_in, cout), "weight", candle_nn::Init::Randn { mean: 0.0, stdev: (2.0 / fan_in as f64).sqrt() })?;
        let bias = vb.get_with_hints(cout, "bias", candle_nn::Init::Const(0.0))?;
        Ok(Conv3 { weight, bias })
    }
    /// `[B, H, W, cin]` → `[B, H, W, cout]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let p = x.pad_with_zeros(1, 1, 1)?.pad_with_zeros(2, 1, 1)?;
        let mut views = Vec::with_capacity(9);
        for dy in 0..3 {
            for dx in 0..3 {
                views.push(p.narrow(1, dy, h)?.narrow(2, dx, w)?);
            }
        }
        let cols = Tensor::cat(&views, 3)?.reshape((b * h * w, 9 * c))?;
        cols.matmul(&self.weight)?.broadcast_add(&self.bias)?.reshape((b, h, w, ()))
    }
}

/// A per-position linear map (1×1 convolution) on channels-last tensors.
pub struct Pointwise {
    weight: Tensor,
    bias: Tensor,
}

impl Pointwise {
    /// `cin → cout` channels.
    pub fn new(cin: usize, cout: usize, vb: VarBuilder) -> Result<Pointwise> {
        let weight = vb.get_with_hints((cin, cout), "weight", candle_nn::Init::Randn { mean: 0.0, stdev: (2.0 / cin as f64).sqrt() })?;
        let bias = vb.get_with_hints(cout, "bias", candle_nn::Init::Const(0.0))?;
        Ok(Pointwise { weight, bias })
    }
    /// `[B, H, W, cin]` → `[B, H, W, cout]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        x.reshape((b * h * w, c))?.matmul(&self.weight)?.broadcast_add(&self.bias)?.reshape((b, h, w, ()))
    }
}

/// `[B, H, W, C]` → `[B, H/r, W/r, r·r·C]`: each r×r block becomes one position.
pub fn space_to_depth(x: &Tensor, r: usize) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    x.reshape((b, h / r, r, w / r, r, c))?.permute((0, 1, 3, 2, 4, 5))?.contiguous()?.reshape((b, h / r, w / r, r * r * c))
}

/// The inverse of [`space_to_depth`].
pub fn depth_to_space(x: &Tensor, r: usize) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    x.reshape((b, h, w, r, r, c / (r * r)))?.permute((0, 1, 3, 2, 4, 5))?.contiguous()?.reshape((b, h * r, w * r, c / (r * r)))
}

/// The autoencoder's layers. Channels-last throughout: frames `[B, R, R, 3]`, latents
/// `[B, r, r, c]` (each latent position is one WAM token before patchifying).
///
/// Encoder: space-to-depth to R/4, two 3×3 convolutions, then halving stages
/// (space-to-depth by 2 and a pointwise map) down to r, and a 3×3 convolution to c channels.
/// Decoder: the mirror image, ending in depth-to-space back to pixels.
pub struct Autoencoder {
    /// Sizes.
    pub cfg: AeConfig,
    enc: Vec<Conv3>,
    enc_down: Vec<Pointwise>,
    enc_out: Conv3,
    dec_in: Vec<Conv3>,
    dec_up: Vec<Pointwise>,
    dec_out: Vec<Conv3>,
}

/// The first (and last) pixel shuffle factor.
const PATCH: usize = 4;

impl Autoencoder {
    /// Builds (or loads through the VarBuilder) the layers.
    pub fn new(cfg: AeConfig, vb: VarBuilder) -> Result<Autoencoder> {
        let w = cfg.width;
        let halvings = cfg.stages().saturating_sub(2);
        let enc = vec![Conv3::new(3 * PATCH * PATCH, w, vb.pp("enc0"))?, Conv3::new(w, w, vb.pp("enc1"))?];
        let enc_down = (0..halvings).map(|i| Pointwise::new(4 * w, w, vb.pp(format!("enc_down{i}")))).collect::<Result<Vec<_>>>()?;
        let enc_out = Conv3::new(w, cfg.channels, vb.pp("enc_out"))?;
        let dec_in = vec![Conv3::new(cfg.channels, w, vb.pp("dec0"))?, Conv3::new(w, w, vb.pp("dec1"))?];
        let dec_up = (0..halvings).map(|i| Pointwise::new(w, 4 * w, vb.pp(format!("dec_up{i}")))).collect::<Result<Vec<_>>>()?;
        let dec_out = vec![Conv3::new(w, w, vb.pp("dec_out0"))?, Conv3::new(w, 3 * PATCH * PATCH, vb.pp("dec_out1"))?];
        Ok(Autoencoder { cfg, enc, enc_down, enc_out, dec_in, dec_up, dec_out })
    }

    /// Frames `[B, R, R, 3]` in [−1, 1] → latents `[B, r, r, c]`.
    pub fn encode(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = space_to_depth(x, PATCH)?;
        for c in &self.enc {
            h = c.forward(&h)?.silu()?;
        }
        for d in &self.enc_down {
            h = d.forward(&space_to_depth(&h, 2)?)?.silu()?;
        }
        self.enc_out.forward(&h)
    }

    /// Latents `[B, r, r, c]` → frames `[B, R, R, 3]` (unclamped; ≈ [−1, 1]).
    pub fn decode(&self, z: &Tensor) -> Result<Tensor> {
        let mut h = z.clone();
        for c in &self.dec_in {
            h = c.forward(&h)?.silu()?;
        }
        for u in &self.dec_up {
            h = depth_to_space(&u.forward(&h)?, 2)?.silu()?;
        }
        h = self.dec_out[0].forward(&h)?.silu()?;
        depth_to_space(&self.dec_out[1].forward(&h)?, PATCH)
    }

    /// Mean squared reconstruction error of a batch.
    pub fn loss(&self, x: &Tensor) -> Result<Tensor> {
        (self.decode(&self.encode(x)?)? - x)?.sqr()?.mean_all()
    }

    /// Σ w·err² / Σ w of a batch, with per-pixel weights `w` `[B, R, R, 1]` (see
    /// [`detail_weights`]); all-ones weights give [`Autoencoder::loss`].
    pub fn weighted_loss(&self, x: &Tensor, w: &Tensor) -> Result<Tensor> {
        let err = (self.decode(&self.encode(x)?)? - x)?.sqr()?;
        let c = x.dim(3)? as f64;
        err.broadcast_mul(w)?.sum_all()? / (w.sum_all()?.to_scalar::<f32>()? as f64 * c)
    }
}

/// Per-pixel loss weights that make small objects count: `1 + alpha · s / mean(s)`, where `s`
/// is a pixel's mean absolute difference (over RGB) from its 7×7 neighbourhood's mean. With a
/// plain MSE a 3-pixel cube is 0.1 % of a 64×64 frame's loss, so the autoencoder learns the
/// table and the resting arms and blurs the objects and moving hands a policy has to find;
/// the weights raise what differs from its surroundings (objects, edges, hands) above the flat
/// table. A flat frame, or `alpha` 0, gives all ones.
pub fn detail_weights(img: &Image, alpha: f32) -> Vec<f32> {
    let (w, h) = (img.width as usize, img.height as usize);
    if w == 0 || h == 0 || img.rgb.len() != w * h * 3 {
        // A malformed frame: `images_to_tensor` refuses it with a clear error.
        return vec![1.0; w * h];
    }
    const R: usize = 3;
    let mut s = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let (y0, y1, x0, x1) = (y.saturating_sub(R), (y + R).min(h - 1), x.saturating_sub(R), (x + R).min(w - 1));
            let n = ((y1 - y0 + 1) * (x1 - x0 + 1)) as f32;
            for ch in 0..3 {
                let mut sum = 0.0f32;
                for yy in y0..=y1 {
                    for xx in x0..=x1 {
                        sum += img.rgb[(yy * w + xx) * 3 + ch] as f32;
                    }
                }
                s[y * w + x] += (img.rgb[(y * w + x) * 3 + ch] as f32 - sum / n).abs() / (3.0 * 255.0);
            }
        }
    }
    let mean = s.iter().sum::<f32>() / s.len().max(1) as f32;
    if mean <= 1e-6 || alpha == 0.0 {
        return vec![1.0; w * h];
    }
    s.iter().map(|v| 1.0 + alpha * v / mean).collect()
}

/// RGB images (all `resolution`², else an error) → `[B, R, R, 3]` in [−1, 1].
pub fn images_to_tensor(images: &[&Image], resolution: usize, device: &Device) -> Result<Tensor> {
    let r = resolution;
    let mut data = Vec::with_capacity(images.len() * 3 * r * r);
    for img in images {
        if img.width as usize != r || img.height as usize != r || img.rgb.len() != r * r * 3 {
            candle_core::bail!("expected {r}×{r} frames, got {}×{}", img.width, img.height);
        }
        data.extend(img.rgb.iter().map(|v| *v as f32 / 127.5 - 1.0));
    }
    Tensor::from_vec(data, (images.len(), r, r, 3), device)
}

/// `[B, R, R, 3]` in [−1, 1] → RGB images (clamped).
pub fn tensor_to_images(x: &Tensor) -> Result<Vec<Image>> {
    let (b, h, w, _) = x.dims4()?;
    let v = x.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
    Ok(v.chunks(h * w * 3).take(b).map(|px| Image { width: w as u32, height: h as u32, rgb: px.iter().map(|x| ((x + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8).collect() }).collect())
}

/// A trained autoencoder with its weights and latent statistics.
pub struct TrainedAe {
    /// The layers.
    pub ae: Autoencoder,
    /// The weights.
    pub varmap: VarMap,
    /// Per-channel latent mean over the training frames (for normalising WAM tokens).
    pub latent_mean: Vec<f32>,
    /// Per-channel latent standard deviation.
    pub latent_std: Vec<f32>,
    /// The fingerprint of the saved checkpoint, once saved or loaded.
    pub fingerprint: Option<String>,
}

impl TrainedAe {
    /// Fresh weights drawn from `seed` (He-normal weights, zero biases).
    pub fn new(cfg: AeConfig, device: &Device, seed: u64) -> Result<TrainedAe> {
        let varmap = VarMap::new();
        let ae = Autoencoder::new(cfg, VarBuilder::from_varmap(&varmap, DType::F32, device))?;
        super::seeded_init(&varmap, seed, |name, dims| if name.ends_with("bias") { 0.0 } else { (2.0 / dims[0] as f64).sqrt() })?;
        Ok(TrainedAe { ae, varmap, latent_mean: vec![0.0; cfg.channels], latent_std: vec![1.0; cfg.channels], fingerprint: None })
    }

    /// Saves weights, configuration and latent statistics; returns the fingerprint.
    pub fn save(&mut self, path: &Path, extra: &BTreeMap<String, String>) -> std::result::Result<String, CheckpointError> {
        let mut t = checkpoint::varmap_tensors(&self.varmap)?;
        let dev = Device::Cpu;
        t.insert("latent_mean".into(), Tensor::new(self.latent_mean.as_slice(), &dev)?);
        t.insert("latent_std".into(), Tensor::new(self.latent_std.as_slice(), &dev)?);
        let cfg = serde_json::to_string(&self.ae.cfg).unwrap_or_default();
        let fp = checkpoint::save(path, KIND, &cfg, &t, extra)?;
        self.fingerprint = Some(fp.clone());
        Ok(fp)
    }

    /// The same weights as plain tensors (see [`super::stages::TrainedWam::frozen`]): encoding
    /// and decoding at test time record no graph.
    pub fn frozen(mut self, device: &Device) -> Result<TrainedAe> {
        let t: HashMap<String, Tensor> = checkpoint::varmap_tensors(&self.varmap).map_err(|e| candle_core::Error::Msg(e.to_string()))?.into_iter().map(|(k, v)| (k, v.detach())).collect();
        self.ae = Autoencoder::new(self.ae.cfg, VarBuilder::from_tensors(t, DType::F32, device))?;
        Ok(self)
    }

    /// Loads a checkpoint written by [`TrainedAe::save`].
    pub fn load(path: &Path, device: &Device) -> std::result::Result<TrainedAe, CheckpointError> {
        let (h, mut t) = checkpoint::load(path, KIND, device, DType::F32)?;
        let cfg: AeConfig = serde_json::from_str(&h.config).map_err(|e| CheckpointError::Corrupt(path.into(), format!("config: {e}")))?;
        cfg.validate().map_err(|e| CheckpointError::Mismatch(path.into(), e))?;
        let stat = |t: &mut HashMap<String, Tensor>, n: &str| -> std::result::Result<Vec<f32>, CheckpointError> {
            let v = t.remove(n).ok_or_else(|| CheckpointError::Mismatch(path.into(), format!("{n} missing")))?;
            Ok(v.to_vec1::<f32>()?)
        };
        let latent_mean = stat(&mut t, "latent_mean")?;
        let latent_std = stat(&mut t, "latent_std")?;
        let mut me = TrainedAe::new(cfg, device, 0)?;
        checkpoint::fill_varmap(path, &me.varmap, &t)?;
        me.latent_mean = latent_mean;
        me.latent_std = latent_std;
        me.fingerprint = Some(h.fingerprint);
        Ok(me)
    }
}
