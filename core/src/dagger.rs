//! DAgger (Ross et al. 2011): a trained policy acts in fresh scenes while the scripted expert
//! labels every state it reaches ([`RobotExpert::labeller`]). A policy trained on the expert's
//! own trajectories only has seen none of the states its errors lead to, so its errors
//! compound; these labels show it the way back from them. Measured (docs/results.md §26): as
//! built, one label per step along the policy's own path, training on them made the oracle and
//! `wam` worse, most likely because a chunk of such labels is not one plan of the expert's.
//! Each labelled rollout
//! is written with a human episode of the same scene and variant, as a paired dataset that
//! the WAM's training stages read beside `wam datagen`'s.

use crate::data::paired::PairedWriter;
use crate::data::DataError;
use crate::eval::{run_trial_observed, trial_scene, EvalConfig, EvalError, Loaded, Method, TrialKey};
use crate::model::policy::RolloutEvent;
use crate::sim::expert::{episode_of, human_episode, EpisodeStep, RecordOptions, RobotExpert, SETTLE_STEPS};
use crate::sim::{Embodiment, SceneSpec, Setting, Task};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

/// Errors of a DAgger collection.
#[derive(Debug, thiserror::Error)]
pub enum DaggerError {
    /// The policy's trial.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// Writing the dataset.
    #[error(transparent)]
    Data(#[from] DataError),
    /// Recording the human episode.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// Stopped by the caller; nothing is finished.
    #[error("cancelled")]
    Cancelled,
    /// Nothing to collect.
    #[error("nothing to collect: give at least one task, setting and episode")]
    Empty,
}

/// What to collect.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DaggerConfig {
    /// The policy that acts (a method of `wam eval`, with its memory or goal as in a trial).
    pub method: Method,
    /// Tasks.
    pub tasks: Vec<Task>,
    /// Settings.
    pub settings: Vec<Setting>,
    /// Labelled rollouts per task × setting; rollout i is `wam eval`'s trial i from
    /// `eval.seed` (its scene and shown variant).
    pub episodes: usize,
    /// How the policy runs (the sampler, the memory's inner loop; `seed` is the first scene).
    pub eval: EvalConfig,
}

/// One labelled rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaggerEpisode {
    /// Task name.
    pub task: String,
    /// Setting name.
    pub setting: String,
    /// Scene seed.
    pub seed: u64,
    /// The variant shown (and labelled).
    pub variant: String,
    /// Control steps recorded: until the expert's plan, run from the states the policy
    /// reached, was done (and the scene settled), or the task's horizon.
    pub steps: usize,
    /// The policy's rubric progress over the recorded steps.
    pub progress: f64,
}

/// What was collected (`dagger.json` in the dataset).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DaggerManifest {
    /// The configuration.
    pub config: DaggerConfig,
    /// The acting checkpoint's fingerprint.
    pub checkpoint: String,
    /// Every rollout written, in order.
    pub episodes: Vec<DaggerEpisode>,
    /// Scenes left out because the human expert failed there (no human episode to pair).
    pub skipped: usize,
    /// Wall time in seconds.
    pub seconds: f64,
}

/// Progress of a collection.
#[derive(Debug, Clone, Copy)]
pub struct DaggerProgress {
    /// Rollouts done.
    pub done: usize,
    /// Rollouts in all.
    pub total: usize,
    /// The mean progress of the policy so far.
    pub mean_progress: f64,
}

/// Rolls `model` out as `cfg.method` in `cfg.episodes` scenes of every task × setting, with
/// the expert labelling each state, and writes the labelled episodes to `out` (which must not
/// exist or be empty) as a paired dataset.
pub fn collect(model: &Loaded, cfg: &DaggerConfig, out: &Path, on_progress: &mut dyn FnMut(DaggerProgress), cancel: &AtomicBool) -> Result<DaggerManifest, DaggerError> {
    let start = std::time::Instant::now();
    if cfg.episodes == 0 || cfg.tasks.is_empty() || cfg.settings.is_empty() {
        return Err(DaggerError::Empty);
    }
    let res = model.ae.ae.cfg.resolution as u32;
    let mut writer = PairedWriter::create(out, res, false)?;
    let total = cfg.tasks.len() * cfg.settings.len() * cfg.episodes;
    let mut episodes = Vec::new();
    let mut skipped = 0;
    for &task in &cfg.tasks {
        for &setting in &cfg.settings {
            for index in 0..cfg.episodes {
                if cancel.load(Ordering::Relaxed) {
                    return Err(DaggerError::Cancelled);
                }
                let (seed, shown) = trial_scene(&cfg.eval, task, index);
                let key = TrialKey { method: cfg.method, task, setting, index, demos: 1, swap: false };
                let Some(robot) = labelled_rollout(model, cfg, key, shown, cancel)? else { return Err(DaggerError::Cancelled) };
                // The human video of the trial's own scene (the one its memory was written from).
                let hspec = SceneSpec { task, setting, embodiment: Embodiment::Human, seed, resolution: res };
                let human = human_episode(hspec, shown, seed.wrapping_mul(31).wrapping_add(1000), RecordOptions::default())?;
                if human.score.progress < 1.0 {
                    skipped += 1;
                } else {
                    writer.add(&robot, &human)?;
                    episodes.push(DaggerEpisode {
                        task: task.name().into(),
                        setting: setting.name().into(),
                        seed,
                        variant: task.variants()[shown].into(),
                        steps: robot.steps.len(),
                        progress: robot.score.progress,
                    });
                }
                let done = episodes.len() + skipped;
                on_progress(DaggerProgress { done, total, mean_progress: episodes.iter().map(|e| e.progress).sum::<f64>() / episodes.len().max(1) as f64 });
            }
        }
    }
    writer.finish()?;
    let manifest = DaggerManifest { config: cfg.clone(), checkpoint: model.wam.fingerprint.clone().unwrap_or_default(), episodes, skipped, seconds: start.elapsed().as_secs_f64() };
    let mpath = out.join("dagger.json");
    std::fs::write(&mpath, serde_json::to_string_pretty(&manifest).unwrap_or_default()).map_err(|e| DataError::Io(mpath, e))?;
    Ok(manifest)
}

/// One trial of the policy with the expert's label recorded at every step (`None`: cancelled).
fn labelled_rollout(model: &Loaded, cfg: &DaggerConfig, key: TrialKey, shown: usize, cancel: &AtomicBool) -> Result<Option<crate::sim::Episode>, DaggerError> {
    let mut expert: Option<RobotExpert> = None;
    let mut scene = None;
    let mut steps = Vec::new();
    let mut settle = 0;
    let stop = AtomicBool::new(false);
    let mut on_event = |ev: RolloutEvent| {
        let RolloutEvent::Step { world, frame, .. } = ev else { return };
        if cancel.load(Ordering::Relaxed) || stop.load(Ordering::Relaxed) {
            stop.store(true, Ordering::Relaxed);
            return;
        }
        let e = expert.get_or_insert_with(|| RobotExpert::labeller(world, shown));
        scene.get_or_insert_with(|| (*world.spec(), world.layout().clone()));
        // The recording ends as an expert episode does: its plan done and the scene settled.
        if e.done() {
            settle += 1;
            if settle > SETTLE_STEPS {
                stop.store(true, Ordering::Relaxed);
                return;
            }
        }
        let label = e.act(world);
        steps.push(EpisodeStep { state: world.proprio(), action: Some(label.map(|v| v as f32)), frame: world.frame(), image: Some(frame.clone()) });
    };
    run_trial_observed(model, &cfg.eval, key, &mut on_event, &stop)?;
    if cancel.load(Ordering::Relaxed) {
        return Ok(None);
    }
    let Some((spec, layout)) = scene else { return Ok(None) };
    Ok(Some(episode_of(spec, layout, shown, steps)))
}
