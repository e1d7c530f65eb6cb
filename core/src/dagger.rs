//! DAgger (Ross et al. 2011): a trained policy acts in fresh scenes while the scripted expert
//! labels every state it reaches ([`RobotExpert::labeller`]). A policy trained on the expert's
//! own trajectories only has seen none of the states its errors lead to, so its errors
//! compound; these labels show it the way back from them.
//!
//! Two forms. *Labels* (`expert_steps` 0): the policy acts throughout and each step is labelled
//! with the one action the expert would take there. Measured (docs/results.md §26): training on
//! them made the oracle and `wam` worse. A chunk of such labels is not one plan of the
//! expert's, and the WAM denoises the future frames and the chunk together, so a training
//! example whose frames show the policy's motion beside the expert's actions teaches the
//! action stream to disagree with the video. *Interventions* (`expert_steps` > 0): the policy
//! acts for `policy_steps`, then the expert takes over for `expert_steps`, in turn. Only the
//! steps whose whole example (the action chunk and the future frames) lies inside an expert
//! stretch become training examples ([`DaggerEpisode::draw_steps`]): they start where the
//! policy's own steps led, and everything the model is asked to predict from there is the
//! expert's, as in its recorded episodes. Measured (§27): that removes the harm and, at 100
//! rollouts beside `data/train`, adds nothing beyond validation noise.
//!
//! Each labelled rollout is written with a human episode of the same scene and variant, as a
//! paired dataset that the WAM's training stages read beside `wam datagen`'s.

use crate::data::paired::PairedWriter;
use crate::data::DataError;
use crate::eval::{run_trial_observed, trial_scene, EvalConfig, EvalError, Loaded, Method, TrialKey};
use crate::model::policy::RolloutEvent;
use crate::model::samples::EncodedEpisode;
use crate::sim::expert::{episode_of, human_episode, EpisodeStep, RecordOptions, RobotExpert, SETTLE_STEPS};
use crate::sim::world::ACTION_DIM;
use crate::sim::{Embodiment, SceneSpec, Setting, Task, World};
use serde::{Deserialize, Serialize};
use std::cell::Cell;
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
    /// A `dagger.json` that does not describe its dataset.
    #[error("{0}: {1}")]
    Manifest(std::path::PathBuf, String),
    /// Interventions without the policy's turn.
    #[error("the expert takes over after the policy's own steps: give at least one policy step")]
    NoPolicySteps,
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
    /// Interventions: control steps the policy acts before the expert takes over (see the
    /// module doc; unused when `expert_steps` is 0).
    #[serde(default)]
    pub policy_steps: usize,
    /// Interventions: control steps the expert acts each time it takes over (0: the policy
    /// acts throughout and every step is labelled).
    #[serde(default)]
    pub expert_steps: usize,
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
    /// The policy's rubric progress over the recorded steps (with interventions: the
    /// policy's and the expert's together).
    pub progress: f64,
    /// With interventions: the steps a training example may start at, those whose action
    /// chunk and future frames all come after the expert's own actions (`None`: every step;
    /// the recorded action at each step is the expert's label).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub draw_steps: Option<Vec<usize>>,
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
    /// Rollouts with interventions left out because they ended before a whole stretch of
    /// the expert's (no step to train from).
    #[serde(default)]
    pub no_examples: usize,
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
    if cfg.expert_steps > 0 && cfg.policy_steps == 0 {
        return Err(DaggerError::NoPolicySteps);
    }
    let wcfg = &model.wam.wam.cfg;
    // What one training example spans: its action chunk and its future frames.
    let span = wcfg.chunk.max(wcfg.future_frames * wcfg.frame_stride);
    let res = model.ae.ae.cfg.resolution as u32;
    let mut writer = PairedWriter::create(out, res, false)?;
    let total = cfg.tasks.len() * cfg.settings.len() * cfg.episodes;
    let mut episodes = Vec::new();
    let mut skipped = 0;
    let mut no_examples = 0;
    for &task in &cfg.tasks {
        for &setting in &cfg.settings {
            for index in 0..cfg.episodes {
                if cancel.load(Ordering::Relaxed) {
                    return Err(DaggerError::Cancelled);
                }
                let (seed, shown) = trial_scene(&cfg.eval, task, index);
                let key = TrialKey { method: cfg.method, task, setting, index, demos: 1, swap: false };
                let Some((robot, by_expert)) = labelled_rollout(model, cfg, key, shown, cancel)? else { return Err(DaggerError::Cancelled) };
                // The human video of the trial's own scene (the one its memory was written from).
                let hspec = SceneSpec { task, setting, embodiment: Embodiment::Human, seed, resolution: res };
                let human = human_episode(hspec, shown, seed.wrapping_mul(31).wrapping_add(1000), RecordOptions::default())?;
                let draws = (cfg.expert_steps > 0).then(|| draw_steps(&by_expert, span));
                if human.score.progress < 1.0 {
                    skipped += 1;
                } else if draws.as_ref().is_some_and(|d| d.is_empty()) {
                    // Ended before the expert's first whole stretch: nothing to train on.
                    no_examples += 1;
                } else {
                    writer.add(&robot, &human)?;
                    episodes.push(DaggerEpisode {
                        task: task.name().into(),
                        setting: setting.name().into(),
                        seed,
                        variant: task.variants()[shown].into(),
                        steps: robot.steps.len(),
                        progress: robot.score.progress,
                        draw_steps: draws,
                    });
                }
                let done = episodes.len() + skipped + no_examples;
                on_progress(DaggerProgress { done, total, mean_progress: episodes.iter().map(|e| e.progress).sum::<f64>() / episodes.len().max(1) as f64 });
            }
        }
    }
    writer.finish()?;
    let manifest = DaggerManifest { config: cfg.clone(), checkpoint: model.wam.fingerprint.clone().unwrap_or_default(), episodes, skipped, no_examples, seconds: start.elapsed().as_secs_f64() };
    let mpath = out.join("dagger.json");
    std::fs::write(&mpath, serde_json::to_string_pretty(&manifest).unwrap_or_default()).map_err(|e| DataError::Io(mpath, e))?;
    Ok(manifest)
}

/// Restricts the episodes of a DAgger dataset with interventions to their
/// [`DaggerEpisode::draw_steps`]: `robot` are the robot episodes of the paired dataset at
/// `root`, encoded in order. A dataset without `dagger.json` (`wam datagen`'s) is left as is.
pub fn apply_draw_steps(root: &Path, robot: &mut [EncodedEpisode]) -> Result<(), DaggerError> {
    let path = root.join("dagger.json");
    if !path.exists() {
        return Ok(());
    }
    let text = std::fs::read_to_string(&path).map_err(|e| DataError::Io(path.clone(), e))?;
    let m: DaggerManifest = serde_json::from_str(&text).map_err(|e| DaggerError::Manifest(path.clone(), e.to_string()))?;
    if m.episodes.len() != robot.len() {
        return Err(DaggerError::Manifest(path, format!("it lists {} episodes, the dataset holds {}", m.episodes.len(), robot.len())));
    }
    for (i, (e, r)) in m.episodes.into_iter().zip(robot.iter_mut()).enumerate() {
        if let Some(d) = &e.draw_steps {
            if e.steps != r.len() || d.iter().any(|&t| t >= r.len()) {
                return Err(DaggerError::Manifest(path, format!("episode {i} has {} steps, and its draw steps do not fit them", r.len())));
            }
        }
        r.draw_steps = e.draw_steps;
    }
    Ok(())
}

/// The steps whose next `span` steps (or all up to the end) were the expert's actions.
pub fn draw_steps(by_expert: &[bool], span: usize) -> Vec<usize> {
    (0..by_expert.len()).filter(|&t| by_expert[t..(t + span).min(by_expert.len())].iter().all(|&e| e)).collect()
}

/// One trial of the policy with the expert labelling, or with interventions acting, at every
/// step; with each step, whether the expert's action was the one executed (`None`: cancelled).
fn labelled_rollout(model: &Loaded, cfg: &DaggerConfig, key: TrialKey, shown: usize, cancel: &AtomicBool) -> Result<Option<(crate::sim::Episode, Vec<bool>)>, DaggerError> {
    // The expert acts in `takeover`, which the rollout asks before each step's event; the
    // event records what ran.
    let mut expert: Option<RobotExpert> = None;
    let label = Cell::new(None::<[f64; ACTION_DIM]>);
    let done = Cell::new(false);
    let period = cfg.policy_steps + cfg.expert_steps;
    let expert_turn = |step: usize| cfg.expert_steps > 0 && step % period >= cfg.policy_steps;
    let mut takeover = |world: &World| {
        let e = expert.get_or_insert_with(|| RobotExpert::labeller(world, shown));
        // Whether the plan was done before this step's action, as an expert episode ends.
        done.set(e.done());
        let a = e.act(world);
        label.set(Some(a));
        expert_turn(world.steps()).then_some(a)
    };
    let mut scene = None;
    let mut steps = Vec::new();
    let mut by_expert = Vec::new();
    let mut settle = 0;
    let stop = AtomicBool::new(false);
    let mut on_event = |ev: RolloutEvent| {
        let RolloutEvent::Step { world, frame, action, .. } = ev else { return };
        if cancel.load(Ordering::Relaxed) || stop.load(Ordering::Relaxed) {
            stop.store(true, Ordering::Relaxed);
            return;
        }
        scene.get_or_insert_with(|| (*world.spec(), world.layout().clone()));
        // The recording ends as an expert episode does: its plan done and the scene settled.
        if done.get() {
            settle += 1;
            if settle > SETTLE_STEPS {
                stop.store(true, Ordering::Relaxed);
                return;
            }
        }
        let Some(l) = label.take() else { return };
        // With interventions the episode records what ran; without, the expert's label.
        let recorded = if cfg.expert_steps > 0 { *action } else { l };
        by_expert.push(expert_turn(world.steps()));
        steps.push(EpisodeStep { state: world.proprio(), action: Some(recorded.map(|v| v as f32)), frame: world.frame(), image: Some(frame.clone()) });
    };
    run_trial_observed(model, &cfg.eval, key, &mut on_event, &mut takeover, &stop)?;
    if cancel.load(Ordering::Relaxed) {
        return Ok(None);
    }
    let Some((spec, layout)) = scene else { return Ok(None) };
    Ok(Some((episode_of(spec, layout, shown, steps), by_expert)))
}
