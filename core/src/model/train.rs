//! Training machinery shared by every stage: the cosine learning-rate schedule with warmup,
//! global-norm gradient clipping, JSONL loss logs, and the autoencoder's training loop.

use super::ae::{self, AeConfig, TrainedAe};
use crate::data::lerobot::IMAGE_KEY;
use crate::data::paired::PairedDataset;
use crate::data::DataError;
use crate::sim::world::Image;
use candle_core::backprop::GradStore;
use candle_core::{Device, Result, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

/// Learning rate at `step` of `total`: linear warmup to `peak`, then cosine decay to `min`.
pub fn cosine_lr(step: usize, total: usize, warmup: usize, peak: f64, min: f64) -> f64 {
    if step < warmup {
        return peak * (step + 1) as f64 / warmup as f64;
    }
    let t = (step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64;
    min + 0.5 * (peak - min) * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
}

/// Scales the gradients of `vars` so that their global L2 norm is at most `max_norm`; returns
/// the norm before clipping.
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64> {
    let mut sq = 0.0;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += g.sqr()?.sum_all()?.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?;
        }
    }
    let norm = sq.sqrt();
    if norm > max_norm && norm.is_finite() {
        let s = max_norm / norm;
        for v in vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                let scaled = (g * s)?;
                grads.insert(v.as_tensor(), scaled);
            }
        }
    }
    Ok(norm)
}

/// Appends JSON lines to a log file.
pub struct JsonlLog(Option<std::fs::File>);

impl JsonlLog {
    /// Opens (appending) `path`, or logs nowhere for `None`.
    pub fn open(path: Option<&Path>) -> std::io::Result<JsonlLog> {
        Ok(JsonlLog(match path {
            Some(p) => {
                if let Some(d) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(d)?;
                }
                Some(std::fs::OpenOptions::new().create(true).append(true).open(p)?)
            }
            None => None,
        }))
    }
    /// Writes one record.
    pub fn write(&mut self, v: &serde_json::Value) {
        if let Some(f) = &mut self.0 {
            let _ = writeln!(f, "{v}");
        }
    }
}

/// Options of a training run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Optimiser steps.
    pub steps: usize,
    /// Batch size.
    pub batch: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// Final learning rate.
    pub min_lr: f64,
    /// Warmup steps.
    pub warmup: usize,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Gradient clipping (global L2 norm).
    pub clip: f64,
    /// Seed of batch sampling.
    pub seed: u64,
    /// Weight of the action flow-matching loss against the video loss (WAM stages).
    #[serde(default = "one")]
    pub action_weight: f64,
}

fn one() -> f64 {
    1.0
}

/// One logged training step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepLog {
    /// Step index.
    pub step: usize,
    /// Loss of the batch.
    pub loss: f64,
    /// Learning rate used.
    pub lr: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
}

/// Collects camera frames of a paired dataset (robot and human, every setting), every
/// `stride`-th frame of every episode.
pub fn dataset_frames(root: &Path, stride: usize) -> std::result::Result<Vec<Image>, DataError> {
    let p = PairedDataset::open(root)?;
    let mut out = Vec::new();
    for ds in [&p.robot, &p.human] {
        for ep in ds.all_frames(IMAGE_KEY)? {
            out.extend(ep.into_iter().step_by(stride.max(1)));
        }
    }
    Ok(out)
}

/// Trains an autoencoder on frames: plain MSE, or with `detail` > 0 the MSE weighted by
/// [`ae::detail_weights`] (`alpha` = `detail`). `on_step` sees every step's log; `cancel` stops
/// early (the model trained so far is returned).
pub fn train_ae(cfg: AeConfig, frames: &[Image], opts: &TrainOptions, detail: f32, device: &Device, on_step: &mut dyn FnMut(&StepLog), cancel: &AtomicBool) -> Result<TrainedAe> {
    if let Err(e) = cfg.validate() {
        candle_core::bail!("{e}");
    }
    if frames.is_empty() {
        candle_core::bail!("no frames to train on");
    }
    let mut model = TrainedAe::new(cfg, device, opts.seed)?;
    let vars = model.varmap.all_vars();
    let mut opt = AdamW::new(vars.clone(), ParamsAdamW { lr: opts.lr, weight_decay: opts.weight_decay, ..Default::default() })?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    // Computed once: they depend on the frame only.
    let weights: Option<Vec<Vec<f32>>> = (detail > 0.0).then(|| frames.iter().map(|f| ae::detail_weights(f, detail)).collect());
    for step in 0..opts.steps {
        if cancel.load(Ordering::Relaxed) {
            break;
        }
        let lr = cosine_lr(step, opts.steps, opts.warmup, opts.lr, opts.min_lr);
        opt.set_learning_rate(lr);
        let picks: Vec<usize> = (0..opts.batch).map(|_| rng.gen_range(0..frames.len())).collect();
        let batch: Vec<&Image> = picks.iter().map(|&i| &frames[i]).collect();
        let x = ae::images_to_tensor(&batch, cfg.resolution, device)?;
        let loss = match &weights {
            Some(w) => {
                let r = cfg.resolution;
                let w = candle_core::Tensor::from_vec(picks.iter().flat_map(|&i| w[i].iter().copied()).collect::<Vec<f32>>(), (picks.len(), r, r, 1), device)?;
                model.ae.weighted_loss(&x, &w)?
            }
            None => model.ae.loss(&x)?,
        };
        let mut grads = loss.backward()?;
        let grad_norm = clip_grad_norm(&mut grads, &vars, opts.clip)?;
        opt.step(&grads)?;
        on_step(&StepLog { step, loss: loss.to_scalar::<f32>()? as f64, lr, grad_norm });
    }
    // Latent statistics over (up to) 512 frames, for normalising the WAM's tokens.
    let n = frames.len().min(512);
    let mut sum = vec![0.0f64; cfg.channels];
    let mut sq = vec![0.0f64; cfg.channels];
    let mut count = 0.0;
    for chunk in frames[..n].chunks(64) {
        let refs: Vec<&Image> = chunk.iter().collect();
        let z = model.ae.encode(&ae::images_to_tensor(&refs, cfg.resolution, device)?)?;
        let c = z.dims4()?.3;
        let v = z.flatten_all()?.to_vec1::<f32>()?;
        for px in v.chunks(c) {
            for (ch, x) in px.iter().enumerate() {
                sum[ch] += *x as f64;
                sq[ch] += (*x as f64).powi(2);
            }
        }
        count += (v.len() / c) as f64;
    }
    model.latent_mean = sum.iter().map(|s| (s / count) as f32).collect();
    model.latent_std = sq.iter().zip(&sum).map(|(q, s)| ((q / count - (s / count).powi(2)).max(1e-8).sqrt()) as f32).collect();
    Ok(model)
}

/// Mean squared error of the autoencoder on frames (in [−1, 1] units).
pub fn ae_error(model: &TrainedAe, frames: &[Image], device: &Device) -> Result<f64> {
    let mut total = 0.0;
    for chunk in frames.chunks(64) {
        let refs: Vec<&Image> = chunk.iter().collect();
        let x = ae::images_to_tensor(&refs, model.ae.cfg.resolution, device)?;
        total += model.ae.loss(&x)?.to_scalar::<f32>()? as f64 * chunk.len() as f64;
    }
    Ok(total / frames.len().max(1) as f64)
}

/// Reconstructions of frames, for looking at.
pub fn reconstruct(model: &TrainedAe, frames: &[Image], device: &Device) -> Result<Vec<Image>> {
    let refs: Vec<&Image> = frames.iter().collect();
    let x = ae::images_to_tensor(&refs, model.ae.cfg.resolution, device)?;
    ae::tensor_to_images(&model.ae.decode(&model.ae.encode(&x)?)?)
}
