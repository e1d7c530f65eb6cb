//! `wam train-ae`: train the frame autoencoder.

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;
use wam_core::model::ae::AeConfig;
use wam_core::model::candle_core::Device;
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
    let frames = train::dataset_frames(&a.data, a.stride).with_context(|| format!("reading frames from {}", a.data.display()))?;
    let res = frames.first().map(|f| f.width as usize).context("the dataset has no frames")?;
    let cfg = AeConfig { resolution: res, width: a.width, channels: a.channels, ..AeConfig::cpu_small() };
    cfg.validate().map_err(anyhow::Error::msg)?;
    println!("train-ae: {} frames of {res}×{res} → latents {}×{}×{}; {} steps of {}", frames.len(), cfg.latent, cfg.latent, cfg.channels, a.steps, a.batch);
    let opts = TrainOptions { steps: a.steps, batch: a.batch, lr: a.lr, min_lr: a.lr * 0.02, warmup: a.warmup, weight_decay: 1e-4, clip: a.clip, seed: a.seed };
    let bar = ProgressBar::new(a.steps as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} steps  {elapsed_precise} elapsed, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut log = JsonlLog::open(a.log.as_deref())?;
    let mut ema = None::<f64>;
    let dev = Device::Cpu;
    let mut model = train::train_ae(
        cfg,
        &frames,
        &opts,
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
    println!(
        "wrote {} (fingerprint {fp}): reconstruction MSE {mse:.5} ([−1,1] units, PSNR {:.1} dB) after {:.0} s",
        a.out.display(),
        10.0 * (4.0 / mse).log10(),
        t0.elapsed().as_secs_f64()
    );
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
