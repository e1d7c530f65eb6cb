//! The WAM's training stages and its checkpoint: `pretrain` (robot data, video + action flow
//! matching, no TTT) and `meta-train` (paired data, algorithm 1). A checkpoint names the
//! autoencoder it was trained on (by fingerprint), the stage and the step reached.

use super::checkpoint::{self, CheckpointError};
use super::meta::{meta_loss, MetaConfig, VariantTeacher};
use super::optim::{Adam, AdamParams};
use super::samples::{draw_batch, variant_goal, variant_index, EncodedEpisode, EncodedPairs, HumanClips, SampleSpec};
use super::train::{clip_grad_norm, cosine_lr, TrainOptions};
use super::wam::{flow_loss, FlowBatch, Mode, Wam, WamConfig};
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

/// Checkpoint kind of a WAM.
pub const KIND: &str = "wam-model";

/// A WAM with its weights and provenance.
pub struct TrainedWam {
    /// The model.
    pub wam: Wam,
    /// Its weights.
    pub varmap: VarMap,
    /// Fingerprint of the autoencoder whose latents it works on.
    pub ae_fingerprint: String,
    /// The last stage trained (`init`, `pretrain`, `meta-train`).
    pub stage: String,
    /// Optimiser steps taken in that stage.
    pub step: usize,
    /// Fingerprint of the checkpoint, once saved or loaded.
    pub fingerprint: Option<String>,
    /// The inner loop it was meta-trained with (N, η, λ): what test-time adaptation uses
    /// unless told otherwise, so a memory is written the way the model learned to read it.
    pub inner: Option<MetaConfig>,
}

impl TrainedWam {
    /// The test-time inner loop by default: meta-training's steps N, step size η and KVM
    /// weight λ, so a memory is written the way the model learned to read it, with the
    /// paper's L_vg term (weight 1) in it; else the paper's test-time values
    /// ([`super::adapt::AdaptConfig::PAPER`]). Seed 0. L_vg stays for a model meta-trained
    /// with `--vg off`: dropping it at test time made the shipped `wam` steer less on
    /// validation (docs/results.md §18).
    pub fn adapt_config(&self) -> super::adapt::AdaptConfig {
        let paper = super::adapt::AdaptConfig::PAPER;
        self.inner.map(|m| super::adapt::AdaptConfig { steps: m.steps, eta: m.eta, lambda: m.lambda, seed: 0, vg_weight: 1.0 }).unwrap_or(paper)
    }

    /// Clips each human video writes into a test-time memory by default: as many as
    /// meta-training's inner loop wrote from each paired video when it spread its clips over
    /// the video (the same evenly spread cut, so the memory is written from what it was
    /// trained on; results §17: 4 for the shipped `wam`), else [`super::pipeline::DEMO_CLIPS`].
    pub fn clips_per_video(&self) -> usize {
        self.inner.map(|m| m.human_clips).filter(|&n| n > 0).unwrap_or(super::pipeline::DEMO_CLIPS)
    }

    /// Fresh weights from a seed.
    pub fn new(cfg: WamConfig, device: &Device, seed: u64, ae_fingerprint: &str) -> Result<TrainedWam> {
        let varmap = VarMap::new();
        let wam = Wam::new(cfg, VarBuilder::from_varmap(&varmap, DType::F32, device))?;
        super::seeded_init(&varmap, seed, Wam::init_std)?;
        Ok(TrainedWam { wam, varmap, ae_fingerprint: ae_fingerprint.into(), stage: "init".into(), step: 0, fingerprint: None, inner: None })
    }

    /// Saves the checkpoint atomically; returns its fingerprint.
    pub fn save(&mut self, path: &Path, extra: &BTreeMap<String, String>) -> std::result::Result<String, CheckpointError> {
        let t = checkpoint::varmap_tensors(&self.varmap)?;
        let mut extra = extra.clone();
        extra.insert("ae_fingerprint".into(), self.ae_fingerprint.clone());
        extra.insert("stage".into(), self.stage.clone());
        extra.insert("step".into(), self.step.to_string());
        if let Some(m) = &self.inner {
            extra.insert("inner".into(), serde_json::to_string(m).unwrap_or_default());
        }
        let cfg = serde_json::to_string(&self.wam.cfg).unwrap_or_default();
        let fp = checkpoint::save(path, KIND, &cfg, &t, &extra)?;
        self.fingerprint = Some(fp.clone());
        Ok(fp)
    }

    /// A model of another configuration started from a checkpoint: every tensor the two share
    /// (same name and shape) is copied, the rest keep their seeded initialisation (e.g. the
    /// `lora` adapters or the `icl` context marker on top of the pretrained WAM). Returns the
    /// names that were not copied.
    pub fn adopt(path: &Path, cfg: WamConfig, device: &Device, seed: u64) -> std::result::Result<(TrainedWam, Vec<String>), CheckpointError> {
        let src = TrainedWam::load(path, device)?;
        let me = TrainedWam::new(cfg, device, seed, &src.ae_fingerprint)?;
        let from = src.varmap.data().lock().map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
        let mut fresh = Vec::new();
        {
            let to = me.varmap.data().lock().map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
            for (name, var) in to.iter() {
                match from.get(name) {
                    Some(v) if v.dims() == var.dims() => var.set(v.as_tensor())?,
                    _ => fresh.push(name.clone()),
                }
            }
        }
        fresh.sort();
        Ok((me, fresh))
    }

    /// The same weights as plain tensors, for test time (adaptation, sampling, rollouts):
    /// nothing records a gradient for them, so a backward pass only reaches the fast weights
    /// and a forward pass keeps no graph. The variable map stays as it was (for saving and
    /// counting), but training the frozen model does nothing.
    pub fn frozen(mut self) -> Result<TrainedWam> {
        let t: std::collections::HashMap<String, candle_core::Tensor> =
            checkpoint::varmap_tensors(&self.varmap).map_err(|e| candle_core::Error::Msg(e.to_string()))?.into_iter().map(|(k, v)| (k, v.detach())).collect();
        let dev = self.wam.video_pos_device();
        self.wam = Wam::new(self.wam.cfg.clone(), VarBuilder::from_tensors(t, DType::F32, &dev))?;
        Ok(self)
    }

    /// Sets each task × variant goal embedding of this (variant-goal) model to its task's goal
    /// embedding in `base` (a task-goal model).
    pub fn seed_variant_goals(&self, base: &TrainedWam) -> Result<()> {
        let src = base.varmap.data().lock().map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
        let dst = self.varmap.data().lock().map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
        let (Some(from), Some(to)) = (src.get("goal_emb"), dst.get("goal_emb")) else { candle_core::bail!("no goal embedding") };
        let rows = super::samples::task_of_variant_goals();
        if rows.len() != to.dim(0)? {
            candle_core::bail!("the goal table has {} rows, not one per task × variant ({})", to.dim(0)?, rows.len());
        }
        let ids = candle_core::Tensor::new(rows.as_slice(), from.device())?;
        to.set(&from.as_tensor().index_select(&ids, 0)?)
    }

    /// Loads a checkpoint written by [`TrainedWam::save`].
    pub fn load(path: &Path, device: &Device) -> std::result::Result<TrainedWam, CheckpointError> {
        let (h, t) = checkpoint::load(path, KIND, device, DType::F32)?;
        let cfg: WamConfig = serde_json::from_str(&h.config).map_err(|e| CheckpointError::Corrupt(path.into(), format!("config: {e}")))?;
        if !(1..=64).contains(&cfg.frame_stride) {
            return Err(CheckpointError::Corrupt(path.into(), format!("config: frame_stride {} is not 1…64", cfg.frame_stride)));
        }
        let mut me = TrainedWam::new(cfg, device, 0, h.extra.get("ae_fingerprint").map(|s| s.as_str()).unwrap_or(""))?;
        checkpoint::fill_varmap(path, &me.varmap, &t)?;
        me.stage = h.extra.get("stage").cloned().unwrap_or_default();
        me.step = h.extra.get("step").and_then(|s| s.parse().ok()).unwrap_or(0);
        me.inner = h.extra.get("inner").and_then(|s| serde_json::from_str(s).ok());
        me.fingerprint = Some(h.fingerprint);
        Ok(me)
    }
}

/// One logged step of a WAM stage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WamStep {
    /// Step index (counting from the start of the stage, resumes included).
    pub step: usize,
    /// Loss optimised.
    pub loss: f64,
    /// Video flow-matching loss (robot).
    pub video: f64,
    /// Action flow-matching loss.
    pub action: f64,
    /// Inner L_vg at W_0 (meta-training).
    pub inner_vg: f64,
    /// Inner Σ L_KVM at W_0 (meta-training).
    pub inner_kvm: f64,
    /// Inner Σ L_KVM at W_N (meta-training): below `inner_kvm` when the step writes the memory.
    #[serde(default)]
    pub inner_kvm_after: f64,
    /// The variant teacher's term (meta-training with [`MetaConfig::teacher_weight`]; 0 without).
    #[serde(default)]
    pub teacher: f64,
    /// Learning rate.
    pub lr: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
}

/// What a stage trains on.
#[derive(Clone, Copy)]
pub enum StageData<'a> {
    /// Robot episodes (pretraining).
    Robot(&'a [EncodedEpisode]),
    /// Paired episodes (meta-training), the inner loop's settings, and the variant teacher's
    /// vectors when [`MetaConfig::teacher_weight`] is above 0 ([`super::meta::VariantTeacher`]).
    Paired(&'a EncodedPairs, MetaConfig, Option<&'a [Tensor]>),
    /// Paired episodes for the `cotrain` baseline: the robot loss plus the video-generation loss
    /// on the human clips, no TTT branch in use.
    Cotrain(&'a EncodedPairs),
    /// Paired episodes for the `icl` baseline: the robot loss with this many clips of a paired
    /// human episode in context.
    InContext(&'a EncodedPairs, usize),
}

impl StageData<'_> {
    /// The robot episodes the stage draws its examples from.
    pub fn robot(&self) -> &[EncodedEpisode] {
        match self {
            StageData::Robot(eps) => eps,
            StageData::Paired(p, _, _) | StageData::Cotrain(p) | StageData::InContext(p, _) => &p.robot,
        }
    }
}

/// The optimiser of a model's training stage: AdamW over every variable, the TTT branch's
/// slow weights (`…ttt.*`) at `ttt_lr_scale` × the learning rate.
pub fn optimizer(model: &TrainedWam, opts: &TrainOptions, ttt_lr_scale: f64) -> Result<Adam> {
    let data = model.varmap.data().lock().map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
    let mut vars: Vec<(String, candle_core::Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let params = AdamParams { lr: opts.lr, weight_decay: opts.weight_decay, ..Default::default() };
    Adam::new(vars, params, |name| if name.contains(".ttt.") { ttt_lr_scale } else { 1.0 })
}

/// Runs a stage from `model.step` up to `stop_at` (at most `opts.steps`, which the learning-rate
/// schedule spans) with the optimiser `opt` (from [`optimizer`], kept by the caller across
/// calls and checkpoints), so a resumed run continues where it stopped. A model from another
/// stage starts this one at step 0. `on_step` sees every step; `cancel` stops early.
#[allow(clippy::too_many_arguments)]
pub fn train_stage(
    model: &mut TrainedWam,
    stage: &str,
    data: StageData,
    opts: &TrainOptions,
    spec: &SampleSpec,
    opt: &mut Adam,
    stop_at: usize,
    on_step: &mut dyn FnMut(&WamStep),
    cancel: &AtomicBool,
) -> Result<()> {
    if model.stage != stage {
        model.stage = stage.into();
        model.step = 0;
    }
    let vars = model.varmap.all_vars();
    let cfg = model.wam.cfg.clone();
    while model.step < opts.steps.min(stop_at) {
        if cancel.load(Ordering::Relaxed) {
            break;
        }
        let step = model.step;
        // Batches and noise depend on (seed, step) only: a resumed run draws what it would have.
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let lr = cosine_lr(step, opts.steps, opts.warmup, opts.lr, opts.min_lr);
        opt.params.lr = lr;
        let scalar = |t: &candle_core::Tensor| -> Result<f64> { Ok(t.to_scalar::<f32>()? as f64) };
        let mut teacher_term = 0.0;
        let (loss, log) = match &data {
            StageData::Robot(eps) => {
                let b = draw_batch(eps, None, &cfg, spec, opts.batch, &mut rng)?;
                let fb = b.robot(None);
                let (lv, la) = robot_loss(&model.wam, &fb, &mut rng)?;
                let (v, a) = (scalar(&lv)?, scalar(&la)?);
                ((lv + (la * opts.action_weight)?)?, (v, a, 0.0, 0.0, 0.0))
            }
            StageData::Paired(p, meta, vectors) => {
                let which = if meta.human_clips == 0 { HumanClips::Synced } else { HumanClips::Spread(meta.human_clips) };
                let b = draw_batch(&p.robot, Some((&p.human, &p.pairs, which)), &cfg, spec, opts.batch, &mut rng)?;
                let fb = b.robot(None);
                let human = b.human.as_ref().ok_or_else(|| candle_core::Error::Msg("no human clips".into()))?;
                let goal;
                let teacher = match vectors.filter(|_| meta.teacher_weight > 0.0) {
                    Some(vectors) => {
                        let g: Vec<u32> = b.episodes.iter().map(|&e| variant_goal(&p.robot[e].task, variant_index(&p.robot[e].task, &p.robot[e].variant))).collect();
                        goal = Tensor::new(g.as_slice(), b.goal.device())?;
                        Some(VariantTeacher { vectors, goal: &goal })
                    }
                    None => None,
                };
                let m = meta_loss(&model.wam, human, &fb, meta, teacher.as_ref(), &mut rng)?;
                let loss = (m.with_teacher(meta.teacher_weight)? + (&m.action_loss * (opts.action_weight - 1.0))?)?;
                if let Some(t) = &m.teacher {
                    teacher_term = scalar(t)?;
                }
                (loss, (m.video, m.action, m.inner_vg, m.inner_kvm, m.inner_kvm_after))
            }
            StageData::Cotrain(p) => {
                let b = draw_batch(&p.robot, Some((&p.human, &p.pairs, HumanClips::Synced)), &cfg, spec, opts.batch, &mut rng)?;
                let fb = b.robot(None);
                let (lv, la) = robot_loss(&model.wam, &fb, &mut rng)?;
                let human = b.human.as_ref().ok_or_else(|| candle_core::Error::Msg("no human clips".into()))?;
                let hb = FlowBatch { video: human, state: None, actions: None, goal: &b.goal, context: None };
                let (lh, _) = flow_loss(&model.wam, &hb, Mode::VideoGen, None, &mut rng)?;
                let (v, a, h) = (scalar(&lv)?, scalar(&la)?, scalar(&lh)?);
                // The human video loss is logged where meta-training logs its inner L_vg.
                ((lv + (la * opts.action_weight)? + lh)?, (v, a, h, 0.0, 0.0))
            }
            StageData::InContext(p, clips) => {
                let b = draw_batch(&p.robot, Some((&p.human, &p.pairs, HumanClips::Spread(*clips))), &cfg, spec, opts.batch, &mut rng)?;
                let fb = b.robot(b.human.as_ref());
                let (lv, la) = robot_loss(&model.wam, &fb, &mut rng)?;
                let (v, a) = (scalar(&lv)?, scalar(&la)?);
                ((lv + (la * opts.action_weight)?)?, (v, a, 0.0, 0.0, 0.0))
            }
        };
        let mut grads = loss.backward()?;
        let grad_norm = clip_grad_norm(&mut grads, &vars, opts.clip)?;
        opt.step(&grads)?;
        model.step += 1;
        on_step(&WamStep { step, loss: log.0 + log.1, video: log.0, action: log.1, inner_vg: log.2, inner_kvm: log.3, inner_kvm_after: log.4, teacher: teacher_term, lr, grad_norm });
    }
    Ok(())
}

/// The robot flow-matching losses (video, action) of a batch, no fast weights.
fn robot_loss(wam: &Wam, fb: &FlowBatch, rng: &mut impl rand::Rng) -> Result<(candle_core::Tensor, candle_core::Tensor)> {
    let (lv, la) = flow_loss(wam, fb, Mode::Policy, None, rng)?;
    Ok((lv, la.ok_or_else(|| candle_core::Error::Msg("no action loss".into()))?))
}
