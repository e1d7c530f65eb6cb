//! Replaying a recorded robot episode: the same scene (task, setting and seed from the
//! episode's `wam/*` columns), driven by the recorded actions, gives the body poses of every
//! step for a viewer. The simulator is deterministic, so the replayed proprioception matches the
//! recorded `observation.state`; the largest difference is reported as a check.

use super::lerobot::{Dataset, IMAGE_KEY};
use super::DataError;
use crate::sim::describe::{describe, poses, PoseFrame, SceneDescription};
use crate::sim::rubric::{Score, Tracker};
use crate::sim::world::{Image, ACTION_DIM};
use crate::sim::{Embodiment, SceneSpec, Setting, Task, World};

/// A replayed episode.
pub struct Replayed {
    /// Its scene.
    pub spec: SceneSpec,
    /// The variant performed.
    pub variant: usize,
    /// Bodies, geoms and camera.
    pub description: SceneDescription,
    /// Body poses per step.
    pub poses: Vec<PoseFrame>,
    /// The recorded camera frames.
    pub frames: Vec<Image>,
    /// Largest |replayed − recorded| over every state component and step.
    pub max_state_error: f64,
    /// The rubric's score of the replay.
    pub score: Score,
}

/// Replays robot episode `i` of a dataset written by `wam datagen`.
pub fn replay_episode(ds: &Dataset, i: usize) -> Result<Replayed, DataError> {
    let ep = ds.episode(i)?;
    let bad = |m: String| DataError::Invalid(ds.root.clone(), m);
    let info = ep.meta.info.clone().ok_or_else(|| bad(format!("episode {i} has no wam/* scene columns: only datasets written by `wam datagen` can be replayed in the simulator")))?;
    let task: Task = info.task_name.parse()?;
    let setting: Setting = info.setting.parse()?;
    let embodiment: Embodiment = info.embodiment.parse()?;
    let actions = match (embodiment, &ep.actions) {
        (Embodiment::Robot, Some(a)) => a,
        _ => return Err(bad(format!("episode {i} is a {} episode without actions: only robot episodes can be replayed", info.embodiment))),
    };
    let variant = task.variant(&info.variant)?;
    let w = ds.info.features.get(IMAGE_KEY).and_then(|f| f["shape"][1].as_u64()).unwrap_or(64) as u32;
    let spec = SceneSpec { task, setting, embodiment, seed: info.seed, resolution: w };
    let mut world = World::new(spec)?;
    let description = describe(&world);
    let mut tracker = Tracker::new(world.layout(), variant);
    let mut out = Vec::with_capacity(actions.len() + 1);
    let mut err: f64 = 0.0;
    for (t, a) in actions.iter().enumerate() {
        if let Some(s) = ep.states.get(t) {
            err = world.proprio().iter().zip(s).map(|(x, y)| (*x as f64 - *y as f64).abs()).fold(err, f64::max);
        }
        tracker.update(&world.frame());
        out.push(poses(&world));
        let mut act = [0.0; ACTION_DIM];
        for (o, v) in act.iter_mut().zip(a) {
            *o = *v as f64;
        }
        world.step_robot(&act);
    }
    tracker.update(&world.frame());
    out.push(poses(&world));
    let frames = ds.frames(i, IMAGE_KEY)?;
    Ok(Replayed { spec, variant, description, poses: out, frames, max_state_error: err, score: tracker.score() })
}
