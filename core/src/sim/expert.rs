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

/// An episode whose steps were recorded elsewhere (a rollout the expert labelled), scored
/// against `variant` over its frames.
pub fn episode_of(spec: SceneSpec, layout: Layout, variant: usize, steps: Vec<EpisodeStep>) -> Episode {
    let mut tracker = Tracker::new(&layout, variant);
    for s in &steps {
        tracker.update(&s.frame);
    }
    let score = tracker.score();
    Episode { spec, layout, variant, steps, score }
}

/// The robot expert's plan in progress: the keyframe it is on and how far into it. It acts
/// from the world's state at every step (end-effector commands, object poses), so it can also
/// label the states another controller reaches ([`RobotExpert::labeller`]).
#[derive(Debug, Clone)]
pub struct RobotExpert {
    plan: Vec<Keyframe>,
    kf: usize,
    target: Option<V3>,
    waited: u32,
    in_kf: usize,
    /// Labeller only: what the plan has in hand when each keyframe starts.
    labels: Option<Vec<Expected>>,
}

/// What the plan has in hand when a keyframe starts.
#[derive(Debug, Clone)]
struct Expected {
    /// Each hand's gripper command.
    grip: [f64; 2],
    /// The objects held: (object, hand, the keyframe where its pick began).
    holds: Vec<(usize, usize, usize)>,
}

/// How near (horizontally, m) an object set down early must be to where the plan sets it down
/// for the labeller to count it as placed.
const PLACED_RADIUS: f64 = 0.03;

impl RobotExpert {
    /// The expert that records demonstrations: it follows its plan in order.
    pub fn new(world: &World, variant: usize) -> RobotExpert {
        RobotExpert { plan: tasks::plan(world.layout(), variant), kf: 0, target: None, waited: 0, in_kf: 0, labels: None }
    }

    /// The expert as a labeller of states it did not reach itself (DAgger, Ross et al. 2011).
    /// It keeps its plan in step with the world instead of with itself: along a stretch of
    /// keyframes that moves a hand without changing its grip it aims at the waypoint the arm
    /// has got nearest to (so a policy that is ahead is not pulled back); an object its plan
    /// holds that is in no hand counts as placed when it lies where the plan puts it down, and
    /// otherwise sends the plan back to that object's pick; a free object's grasp target
    /// follows the object; and its gripper command is its plan's, not whatever the arm was told.
    pub fn labeller(world: &World, variant: usize) -> RobotExpert {
        let mut e = RobotExpert::new(world, variant);
        let mut grip = [0.0f64; 2];
        let mut in_hand: [Option<(usize, usize, usize)>; 2] = [None, None];
        let mut labels = Vec::with_capacity(e.plan.len());
        for (k, kf) in e.plan.iter().enumerate() {
            labels.push(Expected { grip, holds: in_hand.iter().flatten().copied().collect() });
            let h = kf.hand.idx();
            grip[h] = if kf.grip { 1.0 } else { 0.0 };
            match (kf.grip, kf.target) {
                (true, Target::Grasp { obj, .. }) if in_hand[h].is_none() => {
                    // The pick began at the first of this hand's run of keyframes on the object.
                    let same = |q: &Keyframe| q.hand == kf.hand && matches!(q.target, Target::Grasp { obj: o, .. } if o == obj);
                    let start = (0..k).rev().take_while(|&i| same(&e.plan[i])).last().unwrap_or(k);
                    in_hand[h] = Some((obj, h, start));
                }
                (false, _) => in_hand[h] = None,
                _ => {}
            }
        }
        e.labels = Some(labels);
        e
    }

    /// Whether the plan is done.
    pub fn done(&self) -> bool {
        self.kf >= self.plan.len()
    }

    fn start_keyframe(&mut self, k: usize) {
        self.kf = k;
        self.target = None;
        self.waited = 0;
        self.in_kf = 0;
    }

    /// Whether keyframe `k` moves its hand without changing its grip (so the next keyframe of
    /// the same hand continues the same stretch).
    fn keeps_grip(&self, labels: &[Expected], k: usize) -> bool {
        let kf = &self.plan[k];
        labels[k].grip[kf.hand.idx()] == if kf.grip { 1.0 } else { 0.0 }
    }

    /// Labeller only: brings the plan in step with the world (see [`RobotExpert::labeller`]).
    fn resync(&mut self, world: &World) {
        let Some(labels) = self.labels.take() else { return };
        // Objects the plan holds that no hand holds.
        let held = |obj: usize| [super::Hand::Left, super::Hand::Right].iter().any(|&h| world.held_object(h) == Some(obj));
        if let Some(&(obj, hand, start)) = labels.get(self.kf).and_then(|e| e.holds.iter().filter(|(o, _, _)| !held(*o)).max_by_key(|(_, _, s)| *s)) {
            // Where the plan lets go of it next: if it lies there, it was placed early.
            let release = (self.kf..self.plan.len()).find(|&k| self.plan[k].hand.idx() == hand && !self.plan[k].grip);
            let placed = release.is_some_and(|k| {
                let at = resolve(world, self.plan[k].target);
                let p = world.object_pose(obj).pos;
                ((p[0] - at[0]).powi(2) + (p[1] - at[1]).powi(2)).sqrt() < PLACED_RADIUS
            });
            match release {
                Some(k) if placed => self.start_keyframe(k + 1),
                _ => self.start_keyframe(start),
            }
        }
        // A grasp or a handover the arm made before the plan got there: on to the first
        // keyframe that starts with the hands holding what they hold (a keyframe already
        // waiting at its target finishes first).
        let now: Vec<(usize, usize)> = (0..2).filter_map(|h| world.held_object([super::Hand::Left, super::Hand::Right][h]).map(|o| (o, h))).collect();
        let same = |e: &Expected| e.holds.len() == now.len() && e.holds.iter().all(|(o, h, _)| now.contains(&(*o, *h)));
        if self.waited == 0 && labels.get(self.kf).is_some_and(|e| !same(e)) {
            if let Some(k) = (self.kf + 1..self.plan.len()).find(|&k| same(&labels[k])) {
                self.start_keyframe(k);
            }
        }
        // Along a stretch that keeps the grip, aim at the waypoint the arm has got to; a
        // waypoint the plan waits at (pressing the ink, setting down) is never skipped.
        while self.kf + 1 < self.plan.len() && self.plan[self.kf].wait == 0 && self.keeps_grip(&labels, self.kf) && self.plan[self.kf + 1].hand == self.plan[self.kf].hand {
            let hand = self.plan[self.kf].hand;
            // The current waypoint as it was resolved (a lift's target does not rise with the hand).
            let here = self.target.unwrap_or_else(|| resolve(world, self.plan[self.kf].target));
            let next = resolve(world, self.plan[self.kf + 1].target);
            if math::dist(world.ee(hand).0, next) < math::dist(here, next) {
                self.start_keyframe(self.kf + 1);
            } else {
                break;
            }
        }
        self.labels = Some(labels);
    }

    /// The action from the world's state now (the grippers held, nothing moving, once the
    /// plan is done); advances the plan.
    pub fn act(&mut self, world: &World) -> [f64; ACTION_DIM] {
        self.resync(world);
        let speed = 0.8 * MAX_DPOS;
        let mut a = [0.0f64; ACTION_DIM];
        let planned = self.labels.as_ref().and_then(|l| l.get(self.kf)).map(|e| e.grip);
        for hand in [0, 1] {
            a[5 * hand + 4] = planned.map_or_else(|| world.command([super::Hand::Left, super::Hand::Right][hand]).grip, |g| g[hand]);
        }
        if self.done() {
            return a;
        }
        let kf: Keyframe = self.plan[self.kf];
        if self.labels.is_some() {
            if let Target::Grasp { obj, .. } = kf.target {
                if world.held_object(kf.hand) != Some(obj) {
                    self.target = None;
                }
            }
        }
        let tgt = *self.target.get_or_insert_with(|| resolve(world, kf.target));
        let c = world.command(kf.hand);
        let o = 5 * kf.hand.idx();
        let d = math::sub(tgt, c.pos);
        let n = math::norm(d);
        let mv = if n > speed { math::scale(d, speed / n) } else { d };
        a[o..o + 3].copy_from_slice(&mv);
        a[o + 3] = math::wrap_angle(kf.yaw - c.yaw).clamp(-0.8 * MAX_DYAW, 0.8 * MAX_DYAW);
        let arrived = n <= speed && math::wrap_angle(kf.yaw - c.yaw).abs() < 0.8 * MAX_DYAW;
        let close = math::dist(world.ee(kf.hand).0, tgt) < 0.012 || self.in_kf > 40;
        if arrived {
            a[o + 4] = if kf.grip { 1.0 } else { 0.0 };
            if close {
                self.waited += 1;
            }
        }
        self.in_kf += 1;
        if arrived && close && self.waited > kf.wait {
            self.start_keyframe(self.kf + 1);
        }
        a
    }
}

/// Control steps recorded after the expert's plan ends, so that released objects land before
/// scoring.
pub const SETTLE_STEPS: usize = 4;

/// Runs the robot expert on a fresh scene of `spec` performing `variant`.
pub fn robot_episode(spec: SceneSpec, variant: usize, opts: RecordOptions) -> Result<Episode, SimError> {
    if spec.embodiment != Embodiment::Robot {
        return Err(SimError::Unknown("the robot expert needs a robot scene".into()));
    }
    let mut world = World::new(spec)?;
    let mut expert = RobotExpert::new(&world, variant);
    let mut steps = Vec::new();
    // The noise is drawn from the scene seed: an episode is reproducible.
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0xDA27);
    let noise = rand_distr::StandardNormal;
    let mut settle = 0;
    while steps.len() < opts.max_steps {
        if expert.done() {
            settle += 1;
            if settle > SETTLE_STEPS {
                break;
            }
        }
        let mut a = expert.act(&world);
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
