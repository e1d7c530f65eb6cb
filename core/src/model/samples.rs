//! Training samples from datasets: episodes encoded once by the frozen autoencoder into
//! normalised latents, then cut into (context frames, future frames, action chunk, state, goal)
//! examples; for meta-training, each robot example gets the phase-synchronised clip of a paired
//! human episode (paper §3.2).

use super::ae::TrainedAe;
use super::wam::{patchify, WamConfig};
use crate::data::lerobot::{Dataset, IMAGE_KEY};
use crate::data::paired::PairedDataset;
use crate::data::{phase_sync, DataError};
use crate::sim::Task;
use candle_core::{Device, Tensor};
use rand::Rng;

/// How examples are cut.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SampleSpec {
    /// Control steps between consecutive video frames of an example.
    pub frame_stride: usize,
    /// Only examples at steps before this one (`None`: the whole episode). The start of an
    /// episode is where the variant is not yet visible in the robot's own frames.
    #[serde(default)]
    pub before: Option<usize>,
    /// Only examples at this step or later (`None`: from the start). Late in an episode is
    /// where the variants that are decided after the first grasp (which pad, which box, which
    /// mark) differ.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub after: Option<usize>,
    /// Fraction of examples drawn from an episode's first `early_steps` steps instead of
    /// uniformly (0: uniform). Where the variant decides the motion from the first action
    /// (which object, which hand), those steps are where variant information — a memory, a
    /// goal — pays, and they are a small share of uniform draws.
    #[serde(default)]
    pub early_frac: f64,
    /// The window of `early_frac`.
    #[serde(default)]
    pub early_steps: usize,
    /// Fraction of examples drawn from the `early_steps` steps from their episode's
    /// [`EncodedEpisode::decision_step`] on (0: none; `early_frac + decision_frac` ≤ 1). Three
    /// variants are chosen after the first grasp (which pad, which box, which mark), in windows
    /// that are a small share of uniform draws too.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub decision_frac: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl SampleSpec {
    /// Examples `frame_stride` apart, drawn uniformly over whole episodes.
    pub fn uniform(frame_stride: usize) -> SampleSpec {
        SampleSpec { frame_stride, before: None, after: None, early_frac: 0.0, early_steps: 0, decision_frac: 0.0 }
    }
}

/// An episode encoded for training.
#[derive(Debug, Clone)]
pub struct EncodedEpisode {
    /// Normalised latents `[T, g, g, c]`.
    pub latents: Tensor,
    /// Per step state.
    pub states: Vec<Vec<f32>>,
    /// Per step action (robot episodes).
    pub actions: Option<Vec<Vec<f32>>>,
    /// Goal index (the task's position in [`Task::ALL`]).
    pub goal: u32,
    /// Task name.
    pub task: String,
    /// Variant name.
    pub variant: String,
    /// Setting name (`orig`, `new`).
    pub setting: String,
    /// Height of the scene's table top (heights in the state are relative to it).
    pub table_h: f64,
    /// The scene's seed, if the dataset records it: a robot episode and its paired human one
    /// share it, and so do the variants' episodes of one scene.
    pub seed: Option<u64>,
    /// The step by which its variant's motion has parted from every other variant's of its
    /// task (0: from the first action), as [`mark_decision_steps`] finds it in the dataset.
    pub decision_step: usize,
    /// The only steps an example may be drawn at (`None`: any). A DAgger episode with
    /// interventions sets them to the steps whose chunk and future frames are the expert's
    /// ([`crate::dagger::apply_draw_steps`]).
    pub draw_steps: Option<Vec<usize>>,
}

impl EncodedEpisode {
    /// Steps.
    pub fn len(&self) -> usize {
        self.states.len()
    }
    /// Whether it has no steps.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }
}

/// The goal index of a task name.
pub fn goal_of(task: &str) -> u32 {
    Task::ALL.iter().position(|t| t.name() == task).unwrap_or(0) as u32
}

/// Goals of a model whose goal names the variant too: one per task × variant.
pub fn variant_goal_count() -> usize {
    Task::ALL.iter().map(|t| t.variants().len()).sum()
}

/// The task index of each task × variant goal, in goal order.
pub fn task_of_variant_goals() -> Vec<u32> {
    Task::ALL.iter().enumerate().flat_map(|(i, t)| std::iter::repeat_n(i as u32, t.variants().len())).collect()
}

/// The goal index a model of `cfg` is given for `task` performed as `variant` (the variant
/// only counts for models with [`WamConfig::variant_goals`]).
pub fn goal_index(cfg: &WamConfig, task: &str, variant: usize) -> u32 {
    if !cfg.variant_goals {
        return goal_of(task);
    }
    variant_goal(task, variant)
}

/// The task × variant goal of `task` performed as `variant` (see [`variant_goal_count`]).
pub fn variant_goal(task: &str, variant: usize) -> u32 {
    let t = goal_of(task) as usize;
    (Task::ALL[..t].iter().map(|t| t.variants().len()).sum::<usize>() + variant) as u32
}

/// The index of a variant name within its task (0 when unknown).
pub fn variant_index(task: &str, variant: &str) -> usize {
    task.parse::<Task>().ok().and_then(|t| t.variants().iter().position(|v| *v == variant)).unwrap_or(0)
}

/// Where the latents of `ds` under a saved autoencoder are cached: a file in the dataset's
/// `.wam-cache/` folder named by the autoencoder's fingerprint and a hash of the episode table
/// and the video files' sizes and modification times, so a retrained autoencoder or a rewritten
/// dataset never reads stale latents. `None` for an autoencoder that was never saved.
fn latent_cache_path(ds: &Dataset, ae: &TrainedAe) -> Option<std::path::PathBuf> {
    use sha2::{Digest, Sha256};
    let fp = ae.fingerprint.as_ref()?;
    let mut h = Sha256::new();
    let mut files = std::collections::BTreeSet::new();
    for e in &ds.episodes {
        h.update(format!("{}:{}:{}:{}|", e.index, e.length, e.from_timestamp, e.from_index).as_bytes());
        files.insert(ds.video_file(e, IMAGE_KEY));
    }
    for f in files {
        let m = std::fs::metadata(&f).ok()?;
        let mtime = m.modified().ok()?.duration_since(std::time::UNIX_EPOCH).ok()?.as_nanos();
        h.update(format!("{}:{}:{mtime}|", f.display(), m.len()).as_bytes());
    }
    let key: String = h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect();
    Some(ds.root.join(".wam-cache").join(format!("latents-{fp}-{key}.safetensors")))
}

/// The normalised latents of every episode, `[T, g, g, c]` each: from the cache when it holds
/// them (decoding the videos and running the encoder is most of a training run's start-up),
/// else encoded and then cached (a cache that cannot be written is only a warning).
fn dataset_latents(ds: &Dataset, ae: &TrainedAe, device: &Device) -> Result<Vec<Tensor>, DataError> {
    let err = |e: candle_core::Error| DataError::Invalid(ds.root.clone(), format!("encoding frames: {e}"));
    let cache = latent_cache_path(ds, ae);
    if let Some(path) = &cache {
        if let Ok(mut t) = candle_core::safetensors::load(path, device) {
            let eps: Option<Vec<Tensor>> = (0..ds.episodes.len()).map(|i| t.remove(&format!("ep{i}"))).collect();
            if let Some(eps) = eps.filter(|eps| eps.iter().zip(&ds.episodes).all(|(z, e)| z.dims().first() == Some(&e.length))) {
                return Ok(eps);
            }
        }
    }
    let frames = ds.all_frames(IMAGE_KEY)?;
    let mean = Tensor::new(ae.latent_mean.as_slice(), device).map_err(err)?;
    let std = Tensor::new(ae.latent_std.as_slice(), device).map_err(err)?;
    let mut out = Vec::with_capacity(frames.len());
    for fr in &frames {
        let mut parts = Vec::new();
        for chunk in fr.chunks(64) {
            let refs: Vec<_> = chunk.iter().collect();
            let x = super::ae::images_to_tensor(&refs, ae.ae.cfg.resolution, device).map_err(err)?;
            let z = ae.ae.encode(&x).map_err(err)?;
            parts.push(z.broadcast_sub(&mean).and_then(|z| z.broadcast_div(&std)).map_err(err)?);
        }
        out.push(Tensor::cat(&parts, 0).map_err(err)?.detach());
    }
    if let Some(path) = &cache {
        let named: std::collections::HashMap<String, Tensor> = out.iter().enumerate().map(|(i, t)| (format!("ep{i}"), t.clone())).collect();
        let tmp = path.with_extension("tmp");
        let written = std::fs::create_dir_all(path.parent().unwrap_or(&ds.root))
            .map_err(|e| e.to_string())
            .and_then(|_| candle_core::safetensors::save(&named, &tmp).map_err(|e| e.to_string()))
            .and_then(|_| std::fs::rename(&tmp, path).map_err(|e| e.to_string()));
        if let Err(e) = written {
            eprintln!("warning: could not cache the latents of {} ({e}); they will be encoded again next time", ds.root.display());
        }
    }
    Ok(out)
}

/// Encodes every episode of a dataset with the autoencoder (normalised by its latent stats).
pub fn encode_dataset(ds: &Dataset, ae: &TrainedAe, device: &Device) -> Result<Vec<EncodedEpisode>, DataError> {
    let latents = dataset_latents(ds, ae, device)?;
    let mut out = Vec::new();
    for (i, latents) in latents.into_iter().enumerate() {
        let ep = ds.episode(i)?;
        let info = ep.meta.info.clone();
        out.push(EncodedEpisode {
            latents,
            states: ep.states,
            actions: ep.actions,
            goal: info.as_ref().map(|i| goal_of(&i.task_name)).unwrap_or(0),
            task: info.as_ref().map(|i| i.task_name.clone()).unwrap_or_default(),
            setting: info.as_ref().map(|i| i.setting.clone()).unwrap_or_default(),
            table_h: info.as_ref().and_then(|i| table_height(&i.layout_json)).unwrap_or(0.75),
            seed: info.as_ref().map(|i| i.seed),
            variant: info.map(|i| i.variant).unwrap_or_default(),
            decision_step: 0,
            draw_steps: None,
        });
    }
    mark_decision_steps(&mut out);
    Ok(out)
}

/// How far apart two variants' mean actions must be, in the task's action standard deviations
/// on some dimension, to count as parted. In `data/train` (48 episodes a variant) the two
/// halves of one variant's episodes differ by at most 0.09–0.45 at any step, and the variants of
/// a task by up to 3–3.7 where their plans differ.
const PARTED_STDS: f32 = 0.5;

/// Sets each recorded episode's [`EncodedEpisode::decision_step`]: per task, the mean action
/// trajectory of each variant over its episodes; a variant's decision step is the latest, over
/// the task's other variants, of the first step at which the two means part. Deliver-drink's
/// `center` parts from `left` at the first action (another hand) and from `right` 27 steps in
/// (another pad), so its decision step is the pad's. Episodes without actions keep 0.
pub fn mark_decision_steps(eps: &mut [EncodedEpisode]) {
    use std::collections::BTreeMap;
    let mut tasks: BTreeMap<String, BTreeMap<String, Vec<usize>>> = BTreeMap::new();
    for (i, e) in eps.iter().enumerate() {
        if e.actions.as_ref().is_some_and(|a| !a.is_empty()) {
            tasks.entry(e.task.clone()).or_default().entry(e.variant.clone()).or_default().push(i);
        }
    }
    for variants in tasks.values() {
        let all: Vec<Vec<f32>> = variants.values().flatten().flat_map(|&i| eps[i].actions.iter().flatten().cloned()).collect();
        let dim = all.first().map_or(0, |a| a.len());
        // The per-dimension statistics proprioception is standardised with, of the task's actions.
        let std = super::wam::StateNorm::of(&all, dim).std;
        // Per variant, the mean action at each step over the episodes that reach it.
        let means: BTreeMap<&String, Vec<Vec<f32>>> = variants
            .iter()
            .map(|(v, idx)| {
                let len = idx.iter().map(|&i| eps[i].len()).max().unwrap_or(0);
                let m = (0..len)
                    .map(|t| {
                        let at: Vec<&Vec<f32>> = idx.iter().filter_map(|&i| eps[i].actions.as_ref().and_then(|a| a.get(t))).collect();
                        (0..dim).map(|k| at.iter().map(|a| a[k]).sum::<f32>() / at.len() as f32).collect()
                    })
                    .collect();
                (v, m)
            })
            .collect();
        for (v, idx) in variants {
            let parts = means.iter().filter(|(u, _)| *u != &v).map(|(_, mu)| {
                let mv = &means[v];
                (0..mv.len().min(mu.len())).find(|&t| (0..dim).any(|k| (mv[t][k] - mu[t][k]).abs() / std[k] > PARTED_STDS)).unwrap_or(0)
            });
            let step = parts.max().unwrap_or(0);
            for &i in idx {
                eps[i].decision_step = step;
            }
        }
    }
}

/// The table-top height recorded in an episode's scene layout.
fn table_height(layout_json: &str) -> Option<f64> {
    serde_json::from_str::<serde_json::Value>(layout_json).ok()?.get("table_h")?.as_f64()
}

/// Frame indices of an example at step `t`: context frames ending at t, future frames after it,
/// `stride` steps apart, clamped to the episode; for a [`WamConfig::first_frame`] model the
/// oldest context frame is the episode's first.
pub fn frame_indices(t: usize, len: usize, cfg: &WamConfig, stride: usize) -> Vec<usize> {
    let c = cfg.context_frames as i64;
    let f = cfg.future_frames as i64;
    (-(c - 1)..=f).map(|k| if cfg.first_frame && k == -(c - 1) { 0 } else { (t as i64 + k * stride as i64).clamp(0, len as i64 - 1) as usize }).collect()
}

/// Video tokens `[1, Lv, token_dim]` of an episode around step `t`.
pub fn video_tokens(ep: &EncodedEpisode, t: usize, cfg: &WamConfig, stride: usize) -> candle_core::Result<Tensor> {
    let idx: Vec<u32> = frame_indices(t, ep.len(), cfg, stride).into_iter().map(|i| i as u32).collect();
    let ids = Tensor::new(idx.as_slice(), ep.latents.device())?;
    let lat = ep.latents.index_select(&ids, 0)?.unsqueeze(0)?;
    patchify(&lat, cfg.patch)
}

/// Actions to the model's units: per arm Δx, Δy, Δz over the step limit (3 cm), Δyaw over its
/// limit (0.25 rad), gripper 0…1 to −1…1. A fixed map from the robot's limits, so that a model
/// and a memory never depend on dataset statistics.
pub fn normalize_action(a: &[f32]) -> Vec<f32> {
    use crate::sim::world::{MAX_DPOS, MAX_DYAW};
    a.iter()
        .enumerate()
        .map(|(i, v)| match i % 5 {
            0..=2 => v / MAX_DPOS as f32,
            3 => v / MAX_DYAW as f32,
            _ => 2.0 * v - 1.0,
        })
        .collect()
}

/// The inverse of [`normalize_action`] (clamped to the robot's limits).
pub fn denormalize_action(a: &[f32]) -> Vec<f64> {
    use crate::sim::world::{MAX_DPOS, MAX_DYAW};
    a.iter()
        .enumerate()
        .map(|(i, v)| {
            let v = v.clamp(-1.0, 1.0) as f64;
            match i % 5 {
                0..=2 => v * MAX_DPOS,
                3 => v * MAX_DYAW,
                _ => (v + 1.0) / 2.0,
            }
        })
        .collect()
}

/// The action chunk `[k, action_dim]` from step `t` in model units, padded past the end with
/// zero motion and the last gripper command.
pub fn action_chunk(ep: &EncodedEpisode, t: usize, cfg: &WamConfig) -> Vec<f32> {
    let acts = ep.actions.as_deref().unwrap_or(&[]);
    let mut out = Vec::with_capacity(cfg.chunk * cfg.action_dim);
    for k in 0..cfg.chunk {
        let raw = match acts.get(t + k) {
            Some(a) => a.clone(),
            None => {
                let last = acts.last().cloned().unwrap_or_else(|| vec![0.0; cfg.action_dim]);
                // Grippers (every 5th entry of our actions) keep their command; motion stops.
                last.iter().enumerate().map(|(i, v)| if i % 5 == 4 { *v } else { 0.0 }).collect()
            }
        };
        out.extend(normalize_action(&raw).into_iter().take(cfg.action_dim));
    }
    out
}

/// Where the clips of a video of `len` frames start: every `stride`-th step a (context + future)
/// window fits, at most `max_clips` of them, evenly spread.
fn clip_starts(len: usize, cfg: &WamConfig, stride: usize, max_clips: usize) -> Vec<usize> {
    let first = (cfg.context_frames - 1) * stride;
    let last = len.saturating_sub(1 + cfg.future_frames * stride).max(first);
    let starts: Vec<usize> = (first..=last).step_by(stride.max(1)).collect();
    let pick = max_clips.max(1).min(starts.len());
    (0..pick).map(|i| starts[i * starts.len() / pick]).collect()
}

/// The frames the clips of a video of `len` frames read ([`video_clips`]), sorted and without
/// repeats: a long video need only be encoded there (16 clips of 4 frames read at most 64 of
/// a 5-minute video's 3 000).
pub fn clip_frames(len: usize, cfg: &WamConfig, stride: usize, max_clips: usize) -> Vec<usize> {
    if len == 0 {
        return Vec::new();
    }
    let mut used: Vec<usize> = clip_starts(len, cfg, stride, max_clips).into_iter().flat_map(|t| frame_indices(t, len, cfg, stride)).collect();
    used.sort_unstable();
    used.dedup();
    used
}

/// Clips of a video of `len` frames for adaptation, as tokens `[M, Lv, token_dim]`, from the
/// latents `[U, g, g, c]` of the frames [`clip_frames`] names, in its order.
pub fn clips_from_used(used_latents: &Tensor, len: usize, cfg: &WamConfig, stride: usize, max_clips: usize) -> candle_core::Result<Tensor> {
    let used = clip_frames(len, cfg, stride, max_clips);
    if used.is_empty() || used_latents.dim(0)? != used.len() {
        candle_core::bail!("clips of a {len}-frame video read {} frames, got latents of {}", used.len(), used_latents.dim(0)?);
    }
    let clips = clip_starts(len, cfg, stride, max_clips)
        .into_iter()
        .map(|t| {
            // Positions in `used` (sorted) of this clip's frames.
            let idx: Vec<u32> = frame_indices(t, len, cfg, stride).into_iter().map(|i| used.partition_point(|&u| u < i) as u32).collect();
            let lat = used_latents.index_select(&Tensor::new(idx.as_slice(), used_latents.device())?, 0)?.unsqueeze(0)?;
            patchify(&lat, cfg.patch)
        })
        .collect::<candle_core::Result<Vec<_>>>()?;
    Tensor::cat(&clips, 0)
}

/// Clips of a video for adaptation from the latents of all its frames `[T, g, g, c]`: every
/// `stride`-th step a (context + future) window of frames `stride` apart, as tokens
/// `[M, Lv, token_dim]` (at most `max_clips`, evenly spread).
pub fn video_clips(latents: &Tensor, cfg: &WamConfig, stride: usize, max_clips: usize) -> candle_core::Result<Tensor> {
    let t = latents.dim(0)?;
    let used: Vec<u32> = clip_frames(t, cfg, stride, max_clips).into_iter().map(|i| i as u32).collect();
    let used = latents.index_select(&Tensor::new(used.as_slice(), latents.device())?, 0)?;
    clips_from_used(&used, t, cfg, stride, max_clips)
}

/// A batch of examples.
pub struct Batch {
    /// Robot video tokens `[B, Lv, token_dim]`.
    pub video: Tensor,
    /// Proprioception inputs `[B, state_input_dim]` ([`WamConfig::state_input`]).
    pub state: Tensor,
    /// Action chunks `[B, k, action_dim]`.
    pub actions: Tensor,
    /// Goals `[B]`.
    pub goal: Tensor,
    /// Human clips `[B, Lv, token_dim]`, or `[B, n·Lv, token_dim]` spread (see [`HumanClips`]).
    pub human: Option<Tensor>,
    /// The robot episode each example was cut from.
    pub episodes: Vec<usize>,
}

impl Batch {
    /// The robot examples as a flow-matching batch, with `context` clips for `icl` models.
    pub fn robot<'a>(&'a self, context: Option<&'a Tensor>) -> super::wam::FlowBatch<'a> {
        super::wam::FlowBatch { video: &self.video, state: Some(&self.state), actions: Some(&self.actions), goal: &self.goal, context }
    }
}

/// Which clips of a paired human episode a robot example gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HumanClips {
    /// The phase-synchronised clip `[Lv]` (meta-training, co-training).
    Synced,
    /// `n` clips spread evenly over the whole episode, concatenated `[n·Lv]` (the `icl`
    /// baseline's context, as [`video_clips`] cuts a demo at test time).
    Spread(usize),
}

/// The human side of a paired batch: the human episodes, the pairs (pairs[i] lists the human
/// episodes of robot episode i) and which clips of them an example reads.
pub type HumanSide<'a> = (&'a [EncodedEpisode], &'a [Vec<usize>], HumanClips);

/// Draws a batch of robot examples; with a human side, also clips of a paired human episode
/// for each.
pub fn draw_batch(robot: &[EncodedEpisode], human: Option<HumanSide>, cfg: &WamConfig, spec: &SampleSpec, b: usize, rng: &mut impl Rng) -> candle_core::Result<Batch> {
    if robot.is_empty() || robot.iter().any(|e| e.is_empty()) {
        candle_core::bail!("no robot episodes to draw examples from (or an empty episode)");
    }
    let dev = robot[0].latents.device().clone();
    let mut vids: Vec<Tensor> = Vec::new();
    let mut hum: Vec<Tensor> = Vec::new();
    let mut states: Vec<f32> = Vec::new();
    let mut acts: Vec<f32> = Vec::new();
    let mut goals: Vec<u32> = Vec::new();
    let mut episodes = Vec::with_capacity(b);
    for _ in 0..b {
        let ei = rng.gen_range(0..robot.len());
        episodes.push(ei);
        let ep = &robot[ei];
        let end = spec.before.map_or(ep.len(), |b| b.clamp(1, ep.len()));
        // Without a decision fraction no randomness goes to the decision window, so runs
        // without it draw what they drew before it existed.
        let (from, end) = if spec.early_frac > 0.0 && rng.gen_bool(spec.early_frac.min(1.0)) {
            (0, end.min(spec.early_steps.max(1)))
        } else if spec.decision_frac > 0.0 && rng.gen_bool((spec.decision_frac / (1.0 - spec.early_frac)).min(1.0)) {
            let from = ep.decision_step.min(end - 1);
            (from, (from + spec.early_steps.max(1)).min(end))
        } else {
            (0, end)
        };
        let lo = spec.after.map_or(from, |a| a.clamp(from, end - 1));
        let t = match &ep.draw_steps {
            None => rng.gen_range(lo..end),
            // Among the allowed steps inside the window drawn, or among all of them when the
            // window holds none (an episode that starts with the policy has none early on).
            Some(allowed) => {
                let inside: Vec<usize> = allowed.iter().copied().filter(|t| (lo..end).contains(t)).collect();
                let pool = if inside.is_empty() { allowed.as_slice() } else { inside.as_slice() };
                match pool {
                    [] => candle_core::bail!("robot episode {ei} allows no step to draw an example at"),
                    p => p[rng.gen_range(0..p.len())],
                }
            }
        };
        vids.push(video_tokens(ep, t, cfg, spec.frame_stride)?);
        states.extend(cfg.state_input(&ep.states, t, t, ep.table_h));
        acts.extend(action_chunk(ep, t, cfg));
        goals.push(if cfg.variant_goals { goal_index(cfg, &ep.task, variant_index(&ep.task, &ep.variant)) } else { ep.goal });
        if let Some((hs, pairs, which)) = human {
            let list = pairs.get(ei).filter(|l| !l.is_empty()).ok_or_else(|| candle_core::Error::Msg(format!("robot episode {ei} has no paired human episode")))?;
            let h = &hs[list[rng.gen_range(0..list.len())]];
            match which {
                HumanClips::Synced => {
                    let th = phase_sync(t, ep.len(), h.len());
                    // Human videos are slower or faster: stride scaled by the length ratio.
                    let hs_stride = ((spec.frame_stride as f64) * h.len() as f64 / ep.len() as f64).round().max(1.0) as usize;
                    hum.push(video_tokens(h, th, cfg, hs_stride)?);
                }
                // The stride a demo is cut with at test time (its speed is unknown there).
                HumanClips::Spread(n) => {
                    let c = video_clips(&h.latents, cfg, spec.frame_stride, n)?;
                    let (m, lv, td) = c.dims3()?;
                    if m != n {
                        candle_core::bail!("a human episode of {} steps gives {m} clips, fewer than the {n} asked for", h.len());
                    }
                    hum.push(c.reshape((1, m * lv, td))?);
                }
            }
        }
    }
    Ok(Batch {
        video: Tensor::cat(&vids, 0)?,
        state: Tensor::from_vec(states, (b, cfg.state_input_dim()), &dev)?,
        actions: Tensor::from_vec(acts, (b, cfg.chunk, cfg.action_dim), &dev)?,
        goal: Tensor::from_vec(goals, b, &dev)?,
        human: if hum.is_empty() { None } else { Some(Tensor::cat(&hum, 0)?) },
        episodes,
    })
}

/// A paired dataset encoded for meta-training: robot episodes, human episodes, and for each
/// robot episode the human episodes it pairs with.
pub struct EncodedPairs {
    /// Robot episodes.
    pub robot: Vec<EncodedEpisode>,
    /// Human episodes.
    pub human: Vec<EncodedEpisode>,
    /// Human episode indices per robot episode.
    pub pairs: Vec<Vec<usize>>,
}

impl EncodedPairs {
    /// Appends another dataset's episodes (its pairs stay within it).
    pub fn extend(&mut self, other: EncodedPairs) {
        let off = self.human.len();
        self.robot.extend(other.robot);
        self.human.extend(other.human);
        self.pairs.extend(other.pairs.into_iter().map(|h| h.into_iter().map(|i| i + off).collect()));
    }
}

/// Encodes a paired dataset.
pub fn encode_pairs(p: &PairedDataset, ae: &TrainedAe, device: &Device) -> Result<EncodedPairs, DataError> {
    let robot = encode_dataset(&p.robot, ae, device)?;
    let human = encode_dataset(&p.human, ae, device)?;
    let mut pairs = vec![Vec::new(); robot.len()];
    for pr in &p.pairs {
        if let Some(slot) = pairs.get_mut(pr.robot) {
            *slot = pr.human.clone();
        }
    }
    Ok(EncodedPairs { robot, human, pairs })
}
