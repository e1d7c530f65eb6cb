//! Scripted experts. The robot expert drives the arms in end-effector space at the fixed control
//! rate and logs actions and proprioception; the human expert moves the avatar's hands along the
//! same plan with human-like variation (speed ±30 %, pauses, curved paths) and logs no actions.
//! Both react to where objects actually are (targets resolve when a keyframe starts).

use super::math::{self, V3};
use super::rubric::{self, Frame, Score, Tracker};
use super::scene::Layout;
use super::tasks::{self, Keyframe, Target};
use super::world::{Image, World, ACTION_DIM, MAX_DPOS, MAX_DYAW, STATE_DIM};
use super::{Embodiment, SceneSpec, SimError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One recorded control step: the observation, then the action taken from it (robot only).
#[derive(Debug, Clone)]
pub struct EpisodeStep {
    /// Proprioception before the action.
    pub state: [f32; STATE_DIM],
    /// The action (robot episodes only).
    pub action: Option<[f32; ACTION_DIM]>,
    /// What the rubric saw before the action.
    pub frame: Frame,
    /// The camera frame before the action, if rendering was asked for.
    pub image: Option<Image>,
}

/// A recorded episode of an expert.
#[derive(Debug, Clone)]
pub struct Episode {
    /// The scene.
    pub spec: SceneSpec,
    /// Its layout.
    pub layout: Layout,
    /// The variant performed.
    pub variant: usize,
    /// The steps.
    pub steps: Vec<EpisodeStep>,
    /// The rubric's score against the performed variant (over all frames, the last included).
    pub score: Score,
}

/// How to record an episode.
#[derive(Debug, Clone, Copy)]
pub struct RecordOptions {
    /// Render a camera frame at every step.
    pub render: bool,
    /// Give up after this many control steps.
    pub max_steps: usize,
    /// Robot expert only: Gaussian noise added to the *executed* motion, σ as a fraction of
    /// the step limits (3 cm, 0.25 rad; the gripper is left alone), while the recorded action
    /// stays the expert's own. The expert corrects from wherever the noise leaves the arm, so
    /// the data shows how to recover from the small errors a learned policy makes (DART,
    /// Laskey et al. 2017). 0: the expert's clean trajectory.
    pub action_noise: f64,
}

impl Default for RecordOptions {
    fn default() -> Self {
        RecordOptions { render: true, max_steps: 400, action_noise: 0.0 }
    }
}

/// Steps taken after the plan ends so that released objects land before scoring.
const SETTLE_STEPS: usize = 4;

/// Resolves a keyframe's target now.
fn resolve(world: &World, t: Target) -> V3 {
    match t {
        Target::At(p) => p,
        Target::Grasp { obj, point, dz } => {
            let g = rubric::grasp_points(world.layout(), &world.object_pose(obj), obj)[point];
            math::add(g, [0.0, 0.0, dz])
        }
    }
}

fn record(world: &mut World, image: bool, action: Option<[f32; ACTION_DIM]>) -> Result<EpisodeStep, SimError> {
    Ok(EpisodeStep { state: world.proprio(), action, frame: world.frame(), image: if image { Some(world.render()?) } else { None } })
}

fn finish(world: &mut World, variant: usize, steps: Vec<EpisodeStep>) -> Episode {
    let mut tracker = Tracker::new(world.layout(), variant);
    for s in &steps {
        tracker.update(&s.frame);
    }
    tracker.update(&world.frame());
    Episode { spec: *world.spec(), layout: world.layout().clone(), variant, steps, score: tracker.score() }
}

/// Runs the robot expert on a fresh scene of `spec` performing `variant`.
pub fn robot_episode(spec: SceneSpec, variant: usize, opts: RecordOptions) -> Result<Episode, SimError> {
    if spec.embodiment != Embodiment::Robot {
        return Err(SimError::Unknown("the robot expert needs a robot scene".into()));
    }
    let mut world = World::new(spec)?;
    let plan = tasks::plan(world.layout(), variant);
    let mut steps = Vec::new();
    let speed = 0.8 * MAX_DPOS;
    // The noise is drawn from the scene seed: an episode is reproducible.
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0xDA27);
    let noise = rand_distr::StandardNormal;
    let mut kf_i = 0;
    let mut target: Option<V3> = None;
    let mut waited = 0u32;
    let mut in_kf = 0usize;
    let mut settle = 0;
    while steps.len() < opts.max_steps {
        let mut a = [0.0f64; ACTION_DIM];
        for hand in [0, 1] {
            a[5 * hand + 4] = world.command([super::Hand::Left, super::Hand::Right][hand]).grip;
        }
        if kf_i < plan.len() {
            let kf: Keyframe = plan[kf_i];
            let tgt = *target.get_or_insert_with(|| resolve(&world, kf.target));
            let c = world.command(kf.hand);
            let o = 5 * kf.hand.idx();
            let d = math::sub(tgt, c.pos);
            let n = math::norm(d);
            let mv = if n > speed { math::scale(d, speed / n) } else { d };
            a[o..o + 3].copy_from_slice(&mv);
            a[o + 3] = math::wrap_angle(kf.yaw - c.yaw).clamp(-0.8 * MAX_DYAW, 0.8 * MAX_DYAW);
            let arrived = n <= speed && math::wrap_angle(kf.yaw - c.yaw).abs() < 0.8 * MAX_DYAW;
            let close = math::dist(world.ee(kf.hand).0, tgt) < 0.012 || in_kf > 40;
            if arrived {
                a[o + 4] = if kf.grip { 1.0 } else { 0.0 };
                if close {
                    waited += 1;
                }
            }
            in_kf += 1;
            if arrived && close && waited > kf.wait {
                kf_i += 1;
                target = None;
                waited = 0;
                in_kf = 0;
            }
        } else {
            settle += 1;
            if settle > SETTLE_STEPS {
                break;
            }
        }
        let af = a.map(|v| v as f32);
        steps.push(record(&mut world, opts.render, Some(af))?);
        if opts.action_noise > 0.0 {
            for o in [0, 5] {
                for k in 0..4 {
                    let limit = if k < 3 { MAX_DPOS } else { MAX_DYAW };
                    let n: f64 = rand_distr::Distribution::sample(&noise, &mut rng);
                    a[o + k] += opts.action_noise * limit * n;
                }
            }
        }
        world.step_robot(&a);
    }
    Ok(finish(&mut world, variant, steps))
}

/// Human-like variation of one human episode.
#[derive(Debug, Clone, Copy)]
struct Style {
    speed: f64,
    pause_p: f64,
}

fn min_jerk(t: f64) -> f64 {
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

/// Runs the human expert on a fresh scene of `spec` performing `variant`; `seed` draws the
/// person's style (speed, pauses, paths).
pub fn human_episode(spec: SceneSpec, variant: usize, seed: u64, opts: RecordOptions) -> Result<Episode, SimError> {
    if spec.embodiment != Embodiment::Human {
        return Err(SimError::Unknown("the human expert needs a human scene".into()));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x4855_4d41_4e00_0000);
    let style = Style { speed: rng.gen_range(0.7..1.3), pause_p: rng.gen_range(0.1..0.35) };
    let mut world = World::new(spec)?;
    let plan = tasks::plan(world.layout(), variant);
    let mut steps = Vec::new();
    let mut pos = [world.command(super::Hand::Left).pos, world.command(super::Hand::Right).pos];
    let mut grip = [0.0f64; 2];
    let base_speed = 0.3 / super::CONTROL_HZ as f64; // metres per control step
    'plan: for kf in &plan {
        let h = kf.hand.idx();
        if rng.gen_bool(style.pause_p) {
            for _ in 0..rng.gen_range(1..=5) {
                if steps.len() >= opts.max_steps {
                    break 'plan;
                }
                steps.push(record(&mut world, opts.render, None)?);
                world.step_human(pos, grip);
            }
        }
        let start = pos[h];
        let end = resolve(&world, kf.target);
        let len = math::dist(start, end);
        // Longer moves bow sideways and upward, as a hand does; short ones go straight.
        let mut via = math::lerp(start, end, 0.5);
        if len > 0.08 {
            via = math::add(via, [rng.gen_range(-0.3..0.3) * len, rng.gen_range(-0.2..0.2) * len, rng.gen_range(0.0..0.25) * len]);
        }
        let path_len = math::dist(start, via) + math::dist(via, end);
        let n = ((path_len / (base_speed * style.speed)).ceil() as usize).max(2);
        for i in 1..=n {
            let t = min_jerk(i as f64 / n as f64);
            // A quadratic Bézier through the via point.
            let a = math::lerp(start, via, t);
            let b = math::lerp(via, end, t);
            pos[h] = math::lerp(a, b, t);
            if steps.len() >= opts.max_steps {
                break 'plan;
            }
            steps.push(record(&mut world, opts.render, None)?);
            world.step_human(pos, grip);
        }
        grip[h] = if kf.grip { 1.0 } else { 0.0 };
        let wait = kf.wait as usize + rng.gen_range(0..=1);
        for _ in 0..wait.max(1) {
            if steps.len() >= opts.max_steps {
                break 'plan;
            }
            steps.push(record(&mut world, opts.render, None)?);
            world.step_human(pos, grip);
        }
    }
    for _ in 0..SETTLE_STEPS {
        if steps.len() >= opts.max_steps {
            break;
        }
        steps.push(record(&mut world, opts.render, None)?);
        world.step_human(pos, grip);
    }
    Ok(finish(&mut world, variant, steps))
}
