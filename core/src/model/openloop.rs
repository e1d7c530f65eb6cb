//! Open-loop accuracy of the policy on recorded robot episodes: the action chunk the WAM
//! samples from an example's observation (frames, proprioception, goal) against the chunk the
//! expert executed, as a normalised mean squared error per action dimension —
//! nMSE = Σ (predicted − recorded)² / Σ (recorded − mean)², so 1 is no better than always
//! predicting the mean action and 0 is exact. Also how often the gripper command's sign is
//! wrong. This is the first rung of the ladder: a policy with nMSE near 1 cannot act.

use super::samples::{draw_batch, EncodedEpisode, SampleSpec};
use super::ttt::FastWeights;
use super::wam::{sample, Mode, Wam};
use candle_core::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Names of the action dimensions of one arm.
pub const DIMS: [&str; 5] = ["dx", "dy", "dz", "dyaw", "grip"];

/// The open-loop errors over a set of examples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OpenLoop {
    /// Examples evaluated.
    pub examples: usize,
    /// nMSE per dimension of one arm (both arms pooled), over the whole chunk, in [`DIMS`] order.
    pub chunk: [f64; 5],
    /// nMSE per dimension of the first action of the chunk (the one executed first).
    pub first: [f64; 5],
    /// Fraction of gripper entries whose sign (open / closed) is wrong.
    pub grip_sign_error: f64,
}

/// Samples `examples` (episode, step) examples from `eps` (seeded), runs the policy with
/// `ode_steps` Euler steps from noise scaled by `temperature`, each example reading the memory
/// `memory(episode)` (none, or e.g. adapted on a human video of the same variant or of another
/// one: whether the memory decides the variant), and scores its chunks. With `average` > 1
/// each chunk is the mean of that many samples (an estimate of the conditional mean): the gap
/// to one sample is the error the sampler's randomness adds.
#[allow(clippy::too_many_arguments)]
pub fn open_loop_with(
    wam: &Wam,
    eps: &[EncodedEpisode],
    spec: &SampleSpec,
    examples: usize,
    ode_steps: usize,
    temperature: f64,
    average: usize,
    memory: &dyn Fn(usize) -> Option<Vec<FastWeights>>,
    seed: u64,
) -> Result<OpenLoop> {
    let (pred, truth) = predict(wam, eps, spec, examples, ode_steps, temperature, average, &[memory], seed)?;
    Ok(score(wam, examples, &pred[0], &truth))
}

/// Two memories per robot episode on the *same* examples and sampler noise, so that every
/// difference between their chunks is the memories' doing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemoryContrast {
    /// The scores with the first memory (e.g. adapted on the paired human video).
    pub a: OpenLoop,
    /// The scores with the second (e.g. a video of another variant).
    pub b: OpenLoop,
    /// Σ (chunk_a − chunk_b)² / Σ (recorded − mean)² per dimension over the whole chunk: how far
    /// the memory moves the actions, on the nMSE scale (0: not at all; what `a` gains over `b`
    /// says whether the move goes towards what the expert did).
    pub moved: [f64; 5],
}

/// [`open_loop_with`] for two memories at once (see [`MemoryContrast`]).
#[allow(clippy::too_many_arguments)]
pub fn open_loop_contrast(
    wam: &Wam,
    eps: &[EncodedEpisode],
    spec: &SampleSpec,
    examples: usize,
    ode_steps: usize,
    temperature: f64,
    a: &dyn Fn(usize) -> Option<Vec<FastWeights>>,
    b: &dyn Fn(usize) -> Option<Vec<FastWeights>>,
    seed: u64,
) -> Result<MemoryContrast> {
    let (pred, truth) = predict(wam, eps, spec, examples, ode_steps, temperature, 1, &[a, b], seed)?;
    let moved = per_dim(wam, &truth, |i| (pred[0][i] as f64 - pred[1][i] as f64).powi(2), false);
    Ok(MemoryContrast { a: score(wam, examples, &pred[0], &truth), b: score(wam, examples, &pred[1], &truth), moved })
}

/// The memories of a batch's examples stacked along the memories' batch axis, or `None` when
/// some example has none.
fn stack(mems: Vec<Option<Vec<FastWeights>>>) -> Result<Option<Vec<FastWeights>>> {
    if !mems.iter().all(|m| m.is_some()) {
        return Ok(None);
    }
    let mems: Vec<Vec<FastWeights>> = mems.into_iter().flatten().collect();
    let layers = mems.first().map(|m| m.len()).unwrap_or(0);
    let stacked = (0..layers)
        .map(|l| {
            let w1 = candle_core::Tensor::cat(&mems.iter().map(|m| m[l].w1.clone()).collect::<Vec<_>>(), 0)?;
            let w2 = match mems[0][l].w2 {
                Some(_) => Some(candle_core::Tensor::cat(&mems.iter().map(|m| m[l].w2.clone().ok_or_else(|| candle_core::Error::Msg("mixed memories".into()))).collect::<Result<Vec<_>>>()?, 0)?),
                None => None,
            };
            Ok(FastWeights { w1, w2 })
        })
        .collect::<Result<_>>()?;
    Ok(Some(stacked))
}

/// The sampled chunks of every memory on the same examples and noise (flattened, one vector per
/// memory), and the recorded chunks.
#[allow(clippy::too_many_arguments)]
fn predict(
    wam: &Wam,
    eps: &[EncodedEpisode],
    spec: &SampleSpec,
    examples: usize,
    ode_steps: usize,
    temperature: f64,
    average: usize,
    memories: &[&dyn Fn(usize) -> Option<Vec<FastWeights>>],
    seed: u64,
) -> Result<(Vec<Vec<f32>>, Vec<f32>)> {
    let cfg = &wam.cfg;
    let ctx = cfg.context_frames * cfg.tokens_per_frame();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut pred, mut truth) = (vec![Vec::new(); memories.len()], Vec::new());
    let mut left = examples.max(1);
    while left > 0 {
        let b = left.min(32);
        let batch = draw_batch(eps, None, cfg, spec, b, &mut rng)?;
        let context = batch.video.narrow(1, 0, ctx)?;
        // Every memory's chunks from the same noise: a copy of the generator each.
        let noise = rng.clone();
        for (m, memory) in memories.iter().enumerate() {
            // Each example reads its episode's memory.
            let fast = stack(batch.episodes.iter().map(|e| memory(*e)).collect())?;
            let mut r = noise.clone();
            let mut acts: Option<candle_core::Tensor> = None;
            for _ in 0..average.max(1) {
                let (_, a) = sample(wam, &context, None, Some(&batch.state), &batch.goal, Mode::Policy, fast.as_deref(), None, ode_steps, temperature, &mut r)?;
                let a = a.ok_or_else(|| candle_core::Error::Msg("no actions sampled".into()))?;
                acts = Some(match acts {
                    Some(s) => (s + a)?,
                    None => a,
                });
            }
            let acts = (acts.ok_or_else(|| candle_core::Error::Msg("no samples".into()))? / average.max(1) as f64)?;
            pred[m].extend(acts.flatten_all()?.to_vec1::<f32>()?);
            rng = r;
        }
        truth.extend(batch.actions.flatten_all()?.to_vec1::<f32>()?);
        left -= b;
    }
    Ok((pred, truth))
}

/// Σ_i err(i) / Σ_i (recorded − mean)² per action dimension of one arm (both arms pooled), over
/// the whole chunk or its first action.
fn per_dim(wam: &Wam, truth: &[f32], err: impl Fn(usize) -> f64, first_only: bool) -> [f64; 5] {
    let (k, ad) = (wam.cfg.chunk, wam.cfg.action_dim);
    let mut out = [0.0; 5];
    for (d, o) in out.iter_mut().enumerate() {
        let idx: Vec<usize> = (0..truth.len())
            .filter(|&i| {
                let (pos, dim) = ((i / ad) % k, i % ad);
                dim % 5 == d && (!first_only || pos == 0)
            })
            .collect();
        let mean = idx.iter().map(|&i| truth[i] as f64).sum::<f64>() / idx.len().max(1) as f64;
        let e: f64 = idx.iter().map(|&i| err(i)).sum();
        let var: f64 = idx.iter().map(|&i| (truth[i] as f64 - mean).powi(2)).sum();
        *o = if var > 0.0 { e / var } else { f64::NAN };
    }
    out
}

/// The open-loop scores of predicted chunks against the recorded ones.
fn score(wam: &Wam, examples: usize, pred: &[f32], truth: &[f32]) -> OpenLoop {
    let ad = wam.cfg.action_dim;
    let sq = |i: usize| (pred[i] as f64 - truth[i] as f64).powi(2);
    let grips: Vec<usize> = (0..pred.len()).filter(|i| i % ad % 5 == 4).collect();
    let wrong = grips.iter().filter(|&&i| (pred[i] > 0.0) != (truth[i] > 0.0)).count();
    OpenLoop { examples, chunk: per_dim(wam, truth, sq, false), first: per_dim(wam, truth, sq, true), grip_sign_error: wrong as f64 / grips.len().max(1) as f64 }
}
