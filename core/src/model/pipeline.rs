//! The test-time pipeline, from human videos to a memory (paper §3.3): each video's clips
//! (encoding only the frames they read), all the videos' clips written into one memory by the
//! inner loop. The workstation, `wam eval` and `wam bench model` adapt through here and
//! nowhere else, so the benchmark and the evaluation run what a user runs.

use super::adapt::{adapt, AdaptConfig, AdaptStep};
use super::policy::{Policy, PolicyError};
use super::samples::goal_of;
use super::ttt::FastWeights;
use crate::sim::world::Image;
use crate::sim::Task;
use candle_core::{Device, Tensor};
use std::sync::atomic::{AtomicBool, Ordering};

/// Clips taken from one video at most, evenly spread over it (a 10 s video at the shipped
/// stride holds about this many).
pub const DEMO_CLIPS: usize = 16;

/// What the pipeline reports while it runs.
pub enum PipelineEvent<'a> {
    /// Video `video` (of `videos`) is being encoded.
    Encoding {
        /// Which video.
        video: usize,
        /// How many.
        videos: usize,
    },
    /// An entry of the inner loop's trace ([`adapt`]).
    Step(&'a AdaptStep),
}

/// A memory written from videos.
pub struct Adapted {
    /// The fast weights W_N.
    pub fast: Vec<FastWeights>,
    /// The inner loop's losses, one entry more than steps.
    pub trace: Vec<AdaptStep>,
    /// The clips that wrote it `[M, Lv, token_dim]`.
    pub clips: Tensor,
    /// Their goal indices `[M]` (the task's).
    pub goal: Tensor,
}

/// The clips of each video `[M, Lv, token_dim]`, concatenated (at most `max_clips` per video),
/// at the model's own frame stride. `None` when cancelled. A video shorter than the model's
/// context is refused with its index.
pub fn videos_to_clips(policy: &Policy, videos: &[Vec<Image>], max_clips: usize, on_event: &mut dyn FnMut(PipelineEvent), cancel: &AtomicBool) -> Result<Option<Tensor>, PolicyError> {
    let cfg = &policy.wam.cfg;
    if videos.is_empty() {
        return Err(PolicyError::NoVideo);
    }
    let mut clips = Vec::with_capacity(videos.len());
    for (i, frames) in videos.iter().enumerate() {
        on_event(PipelineEvent::Encoding { video: i, videos: videos.len() });
        let need = cfg.context_frames.max(1);
        if frames.len() < need {
            return Err(PolicyError::TooShort { video: i, frames: frames.len(), need });
        }
        clips.push(policy.demo_clips(frames, cfg.frame_stride, max_clips)?);
        if cancel.load(Ordering::Relaxed) {
            return Ok(None);
        }
    }
    Ok(Some(Tensor::cat(&clips, 0)?))
}

/// Human videos of `task` → a memory: their clips ([`videos_to_clips`]) and the inner loop
/// ([`adapt`]) from W_init, or from `start` to continue a memory with more videos. `None` when
/// cancelled (nothing half-written is returned).
#[allow(clippy::too_many_arguments)]
pub fn memory_from_videos(
    policy: &Policy,
    videos: &[Vec<Image>],
    task: Task,
    cfg: &AdaptConfig,
    max_clips: usize,
    start: Option<&[FastWeights]>,
    on_event: &mut dyn FnMut(PipelineEvent),
    cancel: &AtomicBool,
) -> Result<Option<Adapted>, PolicyError> {
    let Some(clips) = videos_to_clips(policy, videos, max_clips, on_event, cancel)? else { return Ok(None) };
    let goal = Tensor::new(vec![goal_of(task.name()); clips.dim(0)?].as_slice(), &Device::Cpu)?;
    let (fast, trace) = adapt(policy.wam, &clips, &goal, cfg, start, &mut |s| on_event(PipelineEvent::Step(s)), cancel)?;
    if cancel.load(Ordering::Relaxed) {
        return Ok(None);
    }
    check_not_diverged(&fast, &trace, cfg)?;
    Ok(Some(Adapted { fast, trace, clips, goal }))
}

/// Refuses a memory whose weights no memory file may hold ([`crate::memory::MAX_FAST_WEIGHT`]),
/// so a diverged inner loop is reported where it ran, not later as a "corrupt" file.
fn check_not_diverged(fast: &[FastWeights], trace: &[AdaptStep], cfg: &AdaptConfig) -> Result<(), PolicyError> {
    let mut bad = None;
    for f in fast {
        for t in std::iter::once(&f.w1).chain(f.w2.as_ref()) {
            bad = bad.or(crate::memory::weight_out_of_bounds(&t.flatten_all()?.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>()?));
        }
    }
    let Some(value) = bad else { return Ok(()) };
    let kvm = |s: Option<&AdaptStep>| s.map_or(f64::NAN, |s| s.loss_kvm);
    Err(PolicyError::Diverged {
        steps: cfg.steps,
        value,
        limit: crate::memory::MAX_FAST_WEIGHT,
        kvm_first: kvm(trace.first()),
        kvm_last: kvm(trace.last()),
        run: format!("N = {}, η = {}, λ = {}", cfg.steps, cfg.eta, cfg.lambda),
    })
}

/// A short digest of a memory's weights (16 hex digits of SHA-256 over their f32 values): equal
/// exactly when two memories hold the same numbers, whatever their metadata.
pub fn weights_digest(fast: &[FastWeights]) -> Result<String, PolicyError> {
    let mut parts: Vec<Vec<u8>> = Vec::new();
    for f in fast {
        for t in std::iter::once(&f.w1).chain(f.w2.as_ref()) {
            let v = t.flatten_all()?.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>()?;
            parts.push(v.iter().flat_map(|x| x.to_le_bytes()).collect());
        }
    }
    Ok(crate::memory::bytes_hash(parts.iter().map(|p| p.as_slice())))
}
