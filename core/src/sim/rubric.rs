//! The progress rubric (paper appendix C): each task is a list of milestones with weights summing
//! to 1; a trial's progress is the sum of the weights reached. Milestones are judged on
//! [`Frame`]s — end-effector positions, gripper closure and object poses — so the same rubric
//! scores a simulated robot, the human avatar, and hand-built pose sequences in tests.
//!
//! A milestone may require an earlier one (`after`): "right hand grasps the bottle" only counts
//! once the left hand has grasped it. Milestones that name a variant's target (which box, which
//! mark) are written against the *shown* variant, so performing another variant does not earn them.

use super::math::{self, V3};
use super::scene::Layout;
use super::{Hand, GRASP_RADIUS, REACH_RADIUS};
use serde::{Deserialize, Serialize};

/// Pose of an object: position and unit quaternion (w, x, y, z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Centre position (world).
    pub pos: V3,
    /// Orientation (w, x, y, z).
    pub quat: [f64; 4],
}

/// What the rubric sees at one control step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// End-effector (robot) or pinch-point (human) position of the left and right hand.
    pub ee: [V3; 2],
    /// Gripper closure of each hand, 0 open … 1 closed.
    pub grip: [f64; 2],
    /// Poses of the layout's objects, in layout order.
    pub objects: Vec<Pose>,
}

/// A milestone and whether (and when) it was reached.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Milestone {
    /// What it is, in the paper's words.
    pub name: String,
    /// Its weight.
    pub weight: f64,
    /// The step at which it was reached, if it was.
    pub reached_at: Option<usize>,
}

/// The rubric's verdict on a sequence of frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Score {
    /// Sum of the weights reached, in [0, 1].
    pub progress: f64,
    /// Every milestone of the task, in order.
    pub milestones: Vec<Milestone>,
}

/// The scene and the variant a frame is judged against.
pub struct Ctx<'a> {
    /// The scene (object shapes, grasp points, fixtures, initial positions).
    pub layout: &'a Layout,
    /// The shown variant.
    pub variant: usize,
}

/// World positions of an object's grasp points in a frame.
pub fn grasp_points(layout: &Layout, pose: &Pose, obj: usize) -> Vec<V3> {
    let r = math::quat_to_mat(pose.quat);
    layout.objects[obj].grasp.iter().map(|g| math::add(pose.pos, math::mat_vec(&r, *g))).collect()
}

/// Distance from a point to the nearest grasp point of an object.
pub fn grasp_distance(layout: &Layout, pose: &Pose, obj: usize, p: V3) -> f64 {
    grasp_points(layout, pose, obj).into_iter().map(|g| math::dist(g, p)).fold(f64::INFINITY, f64::min)
}

impl Ctx<'_> {
    /// Whether `hand` holds object `obj`: gripper closed within [`GRASP_RADIUS`] of a grasp point.
    pub fn holds(&self, f: &Frame, hand: Hand, obj: usize) -> bool {
        let h = hand.idx();
        f.grip[h] > 0.5 && grasp_distance(self.layout, &f.objects[obj], obj, f.ee[h]) < GRASP_RADIUS
    }
    /// Whether either hand holds the object.
    pub fn held(&self, f: &Frame, obj: usize) -> bool {
        self.holds(f, Hand::Left, obj) || self.holds(f, Hand::Right, obj)
    }
    /// Whether either hand holds the object and it is off its initial resting height.
    pub fn lifted(&self, f: &Frame, obj: usize) -> bool {
        self.held(f, obj) && f.objects[obj].pos[2] > self.layout.objects[obj].pos[2] + 0.02
    }
    /// Whether `hand` is within [`REACH_RADIUS`] of a grasp point of the object.
    pub fn reaches(&self, f: &Frame, hand: Hand, obj: usize) -> bool {
        grasp_distance(self.layout, &f.objects[obj], obj, f.ee[hand.idx()]) < REACH_RADIUS
    }
    /// Whether either hand reaches the object.
    pub fn reached(&self, f: &Frame, obj: usize) -> bool {
        self.reaches(f, Hand::Left, obj) || self.reaches(f, Hand::Right, obj)
    }
    /// Whether the object rests (not held) with its centre over fixture `fix` (grown by `margin`)
    /// and no higher than `max_dz` above its resting height on the fixture's top.
    pub fn rests_on(&self, f: &Frame, obj: usize, fix: usize, margin: f64, max_dz: f64) -> bool {
        let fx = &self.layout.fixtures[fix];
        let p = f.objects[obj].pos;
        !self.held(f, obj) && fx.contains_xy(p, margin) && p[2] < fx.top() + self.layout.objects[obj].shape.rest_height() + max_dz
    }
    /// Horizontal distance of an object from a point.
    pub fn xy_to(&self, f: &Frame, obj: usize, p: V3) -> f64 {
        math::dist_xy(f.objects[obj].pos, p)
    }
}

/// The test of one milestone on one frame.
pub type Test = Box<dyn Fn(&Ctx, &Frame) -> bool + Send + Sync>;

/// One milestone of a task's rubric.
pub struct Rule {
    /// What it is, in the paper's words.
    pub name: &'static str,
    /// Its weight (the paper's).
    pub weight: f64,
    /// The milestone that must have been reached first, if any.
    pub after: Option<usize>,
    /// Whether the frame shows it.
    pub test: Test,
}

impl Rule {
    /// A rule with no prerequisite.
    pub fn new(name: &'static str, weight: f64, test: impl Fn(&Ctx, &Frame) -> bool + Send + Sync + 'static) -> Rule {
        Rule { name, weight, after: None, test: Box::new(test) }
    }
    /// The same rule, counted only after milestone `i`.
    pub fn after(mut self, i: usize) -> Rule {
        self.after = Some(i);
        self
    }
}

/// Follows a rollout step by step and says which milestones each new frame reaches: the live
/// checklist of the views and the final [`Score`] come from the same tracker.
pub struct Tracker {
    layout: Layout,
    variant: usize,
    rules: Vec<Rule>,
    reached: Vec<Option<usize>>,
    step: usize,
}

impl Tracker {
    /// A tracker for a task's rubric on a scene, judged against the shown variant.
    pub fn new(layout: &Layout, variant: usize) -> Tracker {
        let rules = super::tasks::rubric(layout.task, variant);
        let n = rules.len();
        Tracker { layout: layout.clone(), variant, rules, reached: vec![None; n], step: 0 }
    }

    /// Judges the next frame; returns the indices of milestones it reached for the first time.
    pub fn update(&mut self, f: &Frame) -> Vec<usize> {
        let ctx = Ctx { layout: &self.layout, variant: self.variant };
        let mut new = Vec::new();
        for (i, rule) in self.rules.iter().enumerate() {
            if self.reached[i].is_some() {
                continue;
            }
            // A prerequisite must be met at an earlier step; "the same step" would let one frame
            // earn a whole chain (grasp and release at once).
            let ready = rule.after.is_none_or(|j| self.reached[j].is_some_and(|t| t < self.step));
            if ready && (rule.test)(&ctx, f) {
                self.reached[i] = Some(self.step);
                new.push(i);
            }
        }
        self.step += 1;
        new
    }

    /// The score so far.
    pub fn score(&self) -> Score {
        let milestones: Vec<Milestone> = self.rules.iter().zip(&self.reached).map(|(r, t)| Milestone { name: r.name.to_string(), weight: r.weight, reached_at: *t }).collect();
        // `+ 0.0` turns the empty sum's −0.0 into 0.0.
        let progress = milestones.iter().filter(|m| m.reached_at.is_some()).map(|m| m.weight).sum::<f64>() + 0.0;
        // Weights are decimals: round so that a complete trial is exactly 1.
        Score { progress: (progress * 1e9).round() / 1e9, milestones }
    }
}

/// Scores a whole sequence of frames against the shown variant.
pub fn score(layout: &Layout, variant: usize, frames: &[Frame]) -> Score {
    let mut t = Tracker::new(layout, variant);
    for f in frames {
        t.update(f);
    }
    t.score()
}
