//! Using a trained WAM: the closed-loop policy with action chunking, and imagined previews.
//! Frames go through the frozen autoencoder into normalised latents; context frames are the
//! last ones `stride` control steps apart; each call samples an action chunk and the imagined
//! future frames jointly (the paper's eq. 9 with the memory W_N fixed).

use super::ae::{images_to_tensor, tensor_to_images, TrainedAe};
use super::samples::{clip_frames, clips_from_used, denormalize_action};
use super::ttt::FastWeights;
use super::wam::{patchify, sample, unpatchify, Guidance, Mode, Wam};
use crate::sim::rubric::{Score, Tracker};
use crate::sim::world::{Image, ACTION_DIM};
use crate::sim::{SceneSpec, World};
use candle_core::{Device, Result, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::{AtomicBool, Ordering};

/// How a policy call's K sampled action chunks become the one it executes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Combine {
    /// Their mean: an estimate of the conditional mean chunk, with less of the sampler's noise
    /// than one draw, but a blend of draws that disagree on *when* to act (results §24).
    #[default]
    Mean,
    /// The draw nearest their mean (squared distance over the whole normalised chunk): one
    /// real draw, its timing its own, with the outlying draws passed over.
    Medoid,
}

impl Combine {
    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Combine::Mean => "mean",
            Combine::Medoid => "medoid",
        }
    }
}

impl std::str::FromStr for Combine {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "mean" => Ok(Combine::Mean),
            "medoid" => Ok(Combine::Medoid),
            _ => Err(format!("unknown way to combine draws {s:?}: mean or medoid")),
        }
    }
}

/// Index of the chunk nearest the mean of `chunks` `[K, chunk, action_dim]` (the first on ties).
pub fn medoid_index(chunks: &Tensor) -> Result<usize> {
    let d = chunks.broadcast_sub(&chunks.mean_keepdim(0)?)?.sqr()?.flatten_from(1)?.sum(1)?.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>()?;
    Ok(d.iter().enumerate().fold((0, f32::INFINITY), |best, (i, &v)| if v < best.1 { (i, v) } else { best }).0)
}

/// Why a rollout or a preview stopped.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The simulator failed (building the scene, stepping, rendering).
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// The model failed (a shape, an allocation).
    #[error("model computation failed: {0}")]
    Model(#[from] candle_core::Error),
    /// Adaptation was asked for with no video.
    #[error("no human video to adapt from")]
    NoVideo,
    /// A video is shorter than the model's context.
    #[error("video {} has {frames} frames, fewer than the {need} the model's context needs", video + 1)]
    TooShort {
        /// Which video (from 0).
        video: usize,
        /// Its frames.
        frames: usize,
        /// The context's frames.
        need: usize,
    },
    /// The inner loop wrote weights no memory file may hold ([`crate::memory::MAX_FAST_WEIGHT`]):
    /// it diverged, e.g. run for more steps than the model was meta-trained with.
    #[error("the inner loop diverged: after {steps} step(s) a fast weight is {value:e} (a memory holds values below {limit:e}) and Σ L_KVM went {kvm_first:.4} → {kvm_last:.4}; use fewer steps or a smaller η (this run: {run}; the model's own inner loop is the default)")]
    Diverged {
        /// Inner steps run.
        steps: usize,
        /// A weight out of bounds (the first found).
        value: f32,
        /// The bound.
        limit: f32,
        /// Σ L_KVM before the first step.
        kvm_first: f64,
        /// Σ L_KVM after the last.
        kvm_last: f64,
        /// The inner loop's settings, in words.
        run: String,
    },
}

/// A WAM, its autoencoder and (optionally) a memory, ready to act.
pub struct Policy<'a> {
    /// The model.
    pub wam: &'a Wam,
    /// The frozen autoencoder.
    pub ae: &'a TrainedAe,
    /// The memory (fast weights) to read, if any.
    pub fast: Option<Vec<FastWeights>>,
    /// Human clips in context `[1, M·Lv, token_dim]` (`icl` models only).
    pub context: Option<Tensor>,
    /// Control steps between context frames.
    pub stride: usize,
    /// Euler steps of the sampler.
    pub ode_steps: usize,
    /// Goal index of the task.
    pub goal: u32,
    /// Action chunks sampled per call (one batched pass), made one by `combine` (1: one draw).
    pub samples: usize,
    /// How the `samples` draws become the chunk executed.
    pub combine: Combine,
    /// Scale of the sampler's starting noise (1: a draw from the learned distribution).
    pub temperature: f64,
    /// Memory guidance weight ([`Guidance`], against the unwritten memory W_init; 1: the plain
    /// sampler). Only a policy with a memory is guided.
    pub guidance: f64,
}

impl Policy<'_> {
    fn stats(&self, dev: &Device) -> Result<(Tensor, Tensor)> {
        Ok((Tensor::new(self.ae.latent_mean.as_slice(), dev)?, Tensor::new(self.ae.latent_std.as_slice(), dev)?))
    }

    /// A camera frame → normalised latent `[g, g, c]`.
    pub fn encode(&self, img: &Image) -> Result<Tensor> {
        let dev = Device::Cpu;
        let (m, s) = self.stats(&dev)?;
        let z = self.ae.ae.encode(&images_to_tensor(&[img], self.ae.ae.cfg.resolution, &dev)?)?;
        z.broadcast_sub(&m)?.broadcast_div(&s)?.squeeze(0)
    }

    /// Frames → normalised latents `[F, g, g, c]`, in batches.
    pub fn encode_all(&self, imgs: &[Image]) -> Result<Tensor> {
        if imgs.is_empty() {
            candle_core::bail!("no frames to encode");
        }
        let dev = Device::Cpu;
        let (m, s) = self.stats(&dev)?;
        let mut out = Vec::new();
        for chunk in imgs.chunks(32) {
            let refs: Vec<&Image> = chunk.iter().collect();
            let z = self.ae.ae.encode(&images_to_tensor(&refs, self.ae.ae.cfg.resolution, &dev)?)?;
            out.push(z.broadcast_sub(&m)?.broadcast_div(&s)?);
        }
        Tensor::cat(&out, 0)
    }

    /// A demo's clips for adaptation `[M, Lv, token_dim]` ([`super::samples::video_clips`]),
    /// encoding only the frames they read.
    pub fn demo_clips(&self, frames: &[Image], stride: usize, max_clips: usize) -> Result<Tensor> {
        let cfg = &self.wam.cfg;
        let used: Vec<Image> = clip_frames(frames.len(), cfg, stride, max_clips).into_iter().map(|i| frames[i].clone()).collect();
        clips_from_used(&self.encode_all(&used)?, frames.len(), cfg, stride, max_clips)
    }

    /// Normalised latents `[F, g, g, c]` → frames.
    pub fn decode(&self, lat: &Tensor) -> Result<Vec<Image>> {
        let (m, s) = self.stats(lat.device())?;
        tensor_to_images(&self.ae.ae.decode(&lat.broadcast_mul(&s)?.broadcast_add(&m)?)?)
    }

    /// Context tokens `[1, Lc, token_dim]` from the latest latents (`history` oldest first; a
    /// [`super::wam::WamConfig::first_frame`] model's oldest context frame is `history[0]`).
    fn context(&self, history: &[Tensor]) -> Result<Tensor> {
        let c = self.wam.cfg.context_frames;
        let last = history.len().saturating_sub(1);
        let first = self.wam.cfg.first_frame;
        let frames: Vec<Tensor> = (0..c).map(|k| if first && k == 0 { history[0].clone() } else { history[last.saturating_sub((c - 1 - k) * self.stride)].clone() }).collect();
        patchify(&Tensor::stack(&frames, 0)?.unsqueeze(0)?, self.wam.cfg.patch)
    }

    /// One policy call: the action chunk (robot units) and the imagined future frames, from
    /// the frame history (one latent per control step since the episode began, oldest first:
    /// its length is a [`super::wam::WamConfig::clock`] model's clock), the proprioception
    /// (`states`, oldest first, the current one last: a
    /// [`super::wam::WamConfig::motion_history`] model reads the arms' path from it, any other
    /// only the last) and the table-top height it is measured against.
    pub fn act(&self, history: &[Tensor], states: &[Vec<f32>], table_h: f64, rng: &mut ChaCha8Rng) -> Result<(Vec<[f64; ACTION_DIM]>, Vec<Image>)> {
        if history.is_empty() || states.is_empty() {
            candle_core::bail!("the policy needs at least one frame and one state");
        }
        let cfg = &self.wam.cfg;
        let dev = Device::Cpu;
        let k = self.samples.max(1);
        // K copies along the batch axis; a memory of batch 1 is read by all of them.
        let rep = |t: &Tensor| -> Result<Tensor> {
            if k == 1 {
                Ok(t.clone())
            } else {
                Tensor::cat(&vec![t; k], 0)
            }
        };
        let ctx = rep(&self.context(history)?)?;
        // history holds one latent per control step since the episode started: the clock. (A
        // preview's history grows while its arms stand still, so the clock counts frames.)
        let input = cfg.state_input(states, states.len() - 1, history.len() - 1, table_h);
        let st = rep(&Tensor::from_vec(input, (1, cfg.state_input_dim()), &dev)?)?;
        let goal = Tensor::new(vec![self.goal; k].as_slice(), &dev)?;
        let human = self.context.as_ref().map(rep).transpose()?;
        let reference = match &self.fast {
            Some(_) if self.guidance != 1.0 => Some(self.wam.init_fast(1)?),
            _ => None,
        };
        let guidance = reference.as_deref().map(|r| Guidance { reference: r, weight: self.guidance });
        let (fut, acts) = sample(self.wam, &ctx, human.as_ref(), Some(&st), &goal, Mode::Policy, self.fast.as_deref(), guidance, self.ode_steps, self.temperature, rng)?;
        let acts = acts.ok_or_else(|| candle_core::Error::Msg("no actions sampled".into()))?;
        let (pick, a) = match self.combine {
            Combine::Mean => (0, acts.mean(0)?.to_vec2::<f32>()?),
            Combine::Medoid => {
                let i = medoid_index(&acts)?;
                (i, acts.get(i)?.to_vec2::<f32>()?)
            }
        };
        // The imagined frames are one draw's: the executed one's, or the first when the chunk
        // is a mean (an average of videos is a blur).
        let lat = unpatchify(&fut.narrow(0, pick, 1)?, cfg.future_frames, cfg.latent_grid, cfg.patch)?.squeeze(0)?;
        let imagined = self.decode(&lat)?;
        let chunk = a
            .iter()
            .map(|row| {
                let v = denormalize_action(row);
                let mut out = [0.0; ACTION_DIM];
                for (o, x) in out.iter_mut().zip(v) {
                    *o = x;
                }
                out
            })
            .collect();
        Ok((chunk, imagined))
    }
}

/// A rollout's outcome.
pub struct Rollout {
    /// The rubric's score against the requested variant.
    pub score: Score,
    /// Camera frames, one per control step (when recorded).
    pub frames: Vec<Image>,
    /// Control steps run.
    pub steps: usize,
    /// Whether it was stopped before `max_steps`.
    pub cancelled: bool,
    /// What the rubric saw at every step (and after the last), for judging it again.
    pub rubric_frames: Vec<crate::sim::rubric::Frame>,
}

/// What a rollout reports while it runs.
pub enum RolloutEvent<'a> {
    /// Control step `step` was rendered and its action chosen (not yet executed).
    Step {
        /// Control step.
        step: usize,
        /// The world at that step.
        world: &'a World,
        /// Its camera frame.
        frame: &'a Image,
        /// Rubric progress so far.
        progress: f64,
        /// The action about to be executed.
        action: &'a [f64; ACTION_DIM],
    },
    /// A milestone was reached at `step`.
    Milestone {
        /// Control step.
        step: usize,
        /// The milestone.
        name: &'a str,
        /// Rubric progress with it.
        progress: f64,
    },
}

/// Runs the policy closed-loop in a fresh scene: every `execute` steps a new chunk is sampled
/// and its first `execute` actions run. Scored against `variant`; `on_event` hears every step
/// and milestone as they happen; `cancel` stops it at the next step. Where `takeover` gives an
/// action for the world as it is, that action runs instead of the policy's (the scripted
/// expert acting for a while: `wam eval --expert-prefix`, DAgger's interventions), and the
/// policy samples a fresh chunk when it acts again; it sees those steps as its history.
/// `&mut |_| None` is a plain rollout.
#[allow(clippy::too_many_arguments)]
pub fn rollout(
    policy: &Policy,
    spec: SceneSpec,
    variant: usize,
    max_steps: usize,
    execute: usize,
    takeover: &mut dyn FnMut(&World) -> Option<[f64; ACTION_DIM]>,
    seed: u64,
    record: bool,
    on_event: &mut dyn FnMut(RolloutEvent),
    cancel: &AtomicBool,
) -> std::result::Result<Rollout, PolicyError> {
    let mut world = World::new(spec)?;
    let mut tracker = Tracker::new(world.layout(), variant);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut history = Vec::new();
    let mut states: Vec<Vec<f32>> = Vec::new();
    let mut frames = Vec::new();
    let mut plan: Vec<[f64; ACTION_DIM]> = Vec::new();
    let mut steps = 0;
    let mut cancelled = false;
    let mut rubric_frames = Vec::new();
    let p0 = world.proprio();
    let mut grip = [p0[4] as f64, p0[9] as f64];
    while steps < max_steps {
        if cancel.load(Ordering::Relaxed) {
            cancelled = true;
            break;
        }
        let img = world.render()?;
        history.push(policy.encode(&img)?);
        states.push(world.proprio().to_vec());
        rubric_frames.push(world.frame());
        for i in tracker.update(&world.frame()) {
            let s = tracker.score();
            on_event(RolloutEvent::Milestone { step: steps, name: &s.milestones[i].name, progress: s.progress });
        }
        let mut a = if let Some(a) = takeover(&world) {
            plan.clear();
            a
        } else {
            if plan.is_empty() {
                let (chunk, _) = policy.act(&history, &states, world.layout().table_h, &mut rng)?;
                plan = chunk.into_iter().take(execute.max(1)).rev().collect();
            }
            plan.pop().unwrap_or([0.0; ACTION_DIM])
        };
        // Gripper hysteresis: a sampled command only opens below 0.3 or closes above 0.7, so
        // one noisy sample near 0.5 does not drop what the hand holds.
        for (h, g) in grip.iter_mut().enumerate() {
            let c = a[5 * h + 4];
            *g = if c > 0.7 {
                1.0
            } else if c < 0.3 {
                0.0
            } else {
                *g
            };
            a[5 * h + 4] = *g;
        }
        on_event(RolloutEvent::Step { step: steps, world: &world, frame: &img, progress: tracker.score().progress, action: &a });
        if record {
            frames.push(img);
        }
        world.step_robot(&a);
        steps += 1;
    }
    rubric_frames.push(world.frame());
    for i in tracker.update(&world.frame()) {
        let s = tracker.score();
        on_event(RolloutEvent::Milestone { step: steps, name: &s.milestones[i].name, progress: s.progress });
    }
    Ok(Rollout { score: tracker.score(), frames, steps, cancelled, rubric_frames })
}

/// An imagined preview: from the scene's first frame, `chunks` policy calls whose imagined
/// future frames become the next context (nothing is executed in the sim). `on_frame` sees
/// each frame as it is made; `cancel` stops after the current chunk.
pub fn imagine(policy: &Policy, spec: SceneSpec, chunks: usize, seed: u64, on_frame: &mut dyn FnMut(usize, &Image), cancel: &AtomicBool) -> std::result::Result<Vec<Image>, PolicyError> {
    let mut world = World::new(spec)?;
    let first = world.render()?;
    // Nothing moves in the sim: the arms stand where they started.
    let state = vec![world.proprio().to_vec()];
    let table_h = world.layout().table_h;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut history = vec![policy.encode(&first)?];
    on_frame(0, &first);
    let mut out = vec![first];
    for _ in 0..chunks {
        if cancel.load(Ordering::Relaxed) {
            break;
        }
        let (_, imagined) = policy.act(&history, &state, table_h, &mut rng)?;
        for f in imagined {
            // Imagined frames are `stride` steps apart: repeat each to keep real time (the
            // history holds one latent per control step).
            let z = policy.encode(&f)?;
            for _ in 0..policy.stride {
                history.push(z.clone());
                on_frame(out.len(), &f);
                out.push(f.clone());
            }
        }
    }
    Ok(out)
}
