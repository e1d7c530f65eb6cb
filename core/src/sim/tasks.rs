//! The five tasks: each one's scene layout, the scripted plan for each variant, and the rubric
//! with the paper's weights (appendix C). Coordinates are table coordinates: x to the robot's
//! right, y away from it, z up from the table top; the arms stand at y = −0.26, x = ±0.25.

use super::math::{self, V3};
use super::rubric::{Ctx, Frame, Rule};
use super::scene::{Fixture, FixtureKind, Layout, Object, Shape};
use super::{Hand, Setting, Task};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::FRAC_PI_2;

/// Collects a task's objects and fixtures while applying what the setting shifts: in `new`,
/// object instances change colour and size; in both, objects jitter a little with the seed.
pub struct LayoutBuilder<'a> {
    table_h: f64,
    setting: Setting,
    rng: &'a mut ChaCha8Rng,
    objects: Vec<Object>,
    fixtures: Vec<Fixture>,
}

impl<'a> LayoutBuilder<'a> {
    /// A builder for a table at height `table_h`.
    pub fn new(table_h: f64, setting: Setting, rng: &'a mut ChaCha8Rng) -> Self {
        LayoutBuilder { table_h, setting, rng, objects: Vec::new(), fixtures: Vec::new() }
    }
    /// A size of the object instance: the same in `orig`, ±15 % in `new`.
    fn size(&mut self, s: f64) -> f64 {
        match self.setting {
            Setting::Orig => s,
            Setting::New => s * self.rng.gen_range(0.88..1.12),
        }
    }
    /// The colour of an object instance: as given in `orig`, shifted in `new`.
    fn color(&mut self, c: [f32; 4]) -> [f32; 4] {
        match self.setting {
            Setting::Orig => c,
            Setting::New => {
                let mut d = c;
                for v in d.iter_mut().take(3) {
                    *v = (*v + self.rng.gen_range(-0.25..0.25_f32)).clamp(0.05, 1.0);
                }
                d
            }
        }
    }
    fn jitter(&mut self, x: f64, y: f64, j: f64) -> (f64, f64) {
        (x + self.rng.gen_range(-j..j), y + self.rng.gen_range(-j..j))
    }
    /// Adds a movable object resting on the table at about (x, y).
    fn object(&mut self, name: &str, shape: Shape, rgba: [f32; 4], x: f64, y: f64, grasp: Vec<V3>) {
        let (x, y) = self.jitter(x, y, 0.012);
        let pos = [x, y, self.table_h + shape.rest_height()];
        let rgba = self.color(rgba);
        self.objects.push(Object { name: name.into(), shape, rgba, pos, grasp });
    }
    /// Adds a fixture at (x, y) (no jitter: fixtures are the landmarks variants refer to).
    #[allow(clippy::too_many_arguments)] // one call per fixture reads best as one line
    fn fixture(&mut self, name: &str, kind: FixtureKind, x: f64, y: f64, half: [f64; 2], height: f64, rgba: [f32; 4]) {
        let pos = [x, y, self.table_h];
        self.fixtures.push(Fixture { name: name.into(), kind, pos, half, height, rgba });
    }
    /// The objects and fixtures.
    pub fn finish(self) -> (Vec<Object>, Vec<Fixture>) {
        (self.objects, self.fixtures)
    }
}

/// Writes a task's objects and fixtures.
pub fn build_layout(task: Task, b: &mut LayoutBuilder) {
    match task {
        Task::TransferBottle => {
            let (r, len) = (b.size(0.022), b.size(0.12));
            let g = len * 0.33;
            b.object("bottle", Shape::Bottle { r, len }, [0.2, 0.6, 0.3, 1.0], -0.14, 0.04, vec![[-g, 0.0, 0.0], [g, 0.0, 0.0]]);
            b.fixture("near_box", FixtureKind::Bin, 0.17, -0.07, [0.12, 0.055], 0.05, [0.55, 0.35, 0.2, 1.0]);
            b.fixture("far_box", FixtureKind::Bin, 0.17, 0.14, [0.12, 0.055], 0.05, [0.3, 0.3, 0.6, 1.0]);
        }
        Task::TableBussing => {
            let (cr, ch) = (b.size(0.026), b.size(0.07));
            b.object("cup", Shape::Cylinder { r: cr, h: ch }, [0.9, 0.9, 0.95, 1.0], -0.17, -0.03, vec![[0.0, 0.0, 0.01]]);
            let (br, bh) = (b.size(0.042), b.size(0.035));
            b.object("bowl", Shape::Cylinder { r: br, h: bh }, [0.85, 0.3, 0.25, 1.0], 0.17, -0.03, vec![[0.0, 0.0, 0.0]]);
            let ph = b.size(0.045);
            b.object("plate", Shape::Box { half: [ph, ph, 0.008] }, [0.95, 0.85, 0.3, 1.0], 0.02, -0.12, vec![[0.0, 0.0, 0.0]]);
            b.fixture("bin", FixtureKind::Bin, 0.0, 0.15, [0.11, 0.07], 0.06, [0.25, 0.25, 0.28, 1.0]);
        }
        Task::DeliverDrink => {
            let (r, h) = (b.size(0.024), b.size(0.09));
            b.object("drink", Shape::Cylinder { r, h }, [0.8, 0.2, 0.6, 1.0], 0.0, -0.07, vec![[0.0, 0.0, 0.0]]);
            b.fixture("left", FixtureKind::Pad, -0.19, 0.13, [0.04, 0.04], 0.004, [0.2, 0.7, 0.3, 1.0]);
            b.fixture("center", FixtureKind::Pad, 0.0, 0.15, [0.04, 0.04], 0.004, [0.2, 0.4, 0.85, 1.0]);
            b.fixture("right", FixtureKind::Pad, 0.19, 0.13, [0.04, 0.04], 0.004, [0.9, 0.6, 0.1, 1.0]);
        }
        Task::SwapPlace => {
            let s = b.size(0.022);
            b.object("red", Shape::Box { half: [s, s, s] }, [0.85, 0.15, 0.15, 1.0], -0.1, 0.0, vec![[0.0, 0.0, 0.0]]);
            b.object("blue", Shape::Box { half: [s, s, s] }, [0.15, 0.3, 0.85, 1.0], 0.1, 0.0, vec![[0.0, 0.0, 0.0]]);
            b.fixture("buffer", FixtureKind::Pad, 0.0, 0.16, [0.045, 0.045], 0.004, [0.55, 0.55, 0.55, 1.0]);
        }
        Task::StampPaper => {
            let r = b.size(0.02);
            b.object("stamp", Shape::Stamp { r, h: 0.03 }, [0.2, 0.2, 0.25, 1.0], 0.13, -0.1, vec![[0.0, 0.0, 0.05]]);
            b.fixture("ink", FixtureKind::Pad, -0.03, 0.08, [0.04, 0.03], 0.012, [0.1, 0.1, 0.45, 1.0]);
            b.fixture("paper", FixtureKind::Pad, 0.15, 0.09, [0.11, 0.06], 0.002, [0.97, 0.97, 0.95, 1.0]);
            b.fixture("left_mark", FixtureKind::Mark, 0.09, 0.09, [0.016, 0.016], 0.003, [0.9, 0.1, 0.1, 1.0]);
            b.fixture("right_mark", FixtureKind::Mark, 0.21, 0.09, [0.016, 0.016], 0.003, [0.9, 0.1, 0.1, 1.0]);
        }
    }
}

/// Where a keyframe sends a hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// A fixed world position.
    At(V3),
    /// `dz` above grasp point `point` of object `obj`, wherever the object is when the keyframe
    /// starts: experts react to where things actually are.
    Grasp {
        /// Object index.
        obj: usize,
        /// Grasp point index.
        point: usize,
        /// Height above the grasp point.
        dz: f64,
    },
}

/// One step of a scripted plan: move one hand to a target, then set its gripper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keyframe {
    /// The hand that moves (the other holds still).
    pub hand: Hand,
    /// Where it goes.
    pub target: Target,
    /// Gripper yaw at the target (robot only).
    pub yaw: f64,
    /// Gripper closed at the end of the keyframe.
    pub grip: bool,
    /// Control steps to wait at the target (fingers closing, ink soaking).
    pub wait: u32,
}

/// Robot home pose of each end effector (table coordinates, z above the top).
pub const HOME: [[f64; 3]; 2] = [[-0.22, -0.1, 0.22], [0.22, -0.1, 0.22]];

struct Plan<'a> {
    layout: &'a Layout,
    kfs: Vec<Keyframe>,
}

impl Plan<'_> {
    fn kf(&mut self, hand: Hand, target: Target, yaw: f64, grip: bool, wait: u32) {
        self.kfs.push(Keyframe { hand, target, yaw, grip, wait });
    }
    /// Approach from above, close on the grasp point, lift.
    fn pick(&mut self, hand: Hand, obj: usize, point: usize, yaw: f64) {
        let g = |dz| Target::Grasp { obj, point, dz };
        self.kf(hand, g(0.1), yaw, false, 0);
        self.kf(hand, g(0.0), yaw, false, 1);
        self.kf(hand, g(0.0), yaw, true, 3);
        self.kf(hand, g(0.12), yaw, true, 0);
    }
    /// Carry over `at`, lower the end effector to `at`, open, rise.
    fn place(&mut self, hand: Hand, at: V3, yaw: f64) {
        self.kf(hand, Target::At(math::add(at, [0.0, 0.0, 0.1])), yaw, true, 0);
        self.kf(hand, Target::At(at), yaw, true, 1);
        self.kf(hand, Target::At(at), yaw, false, 3);
        self.kf(hand, Target::At(math::add(at, [0.0, 0.0, 0.1])), yaw, false, 0);
    }
    fn home(&mut self, hand: Hand) {
        let h = HOME[hand.idx()];
        self.kf(hand, Target::At(self.layout.at(h[0], h[1], h[2])), 0.0, false, 0);
    }
    /// End-effector height at which an object held at grasp point `point` sits `clearance` above
    /// the surface at height `surface`.
    fn hold_height(&self, obj: usize, point: usize, surface: f64, clearance: f64) -> f64 {
        let o = &self.layout.objects[obj];
        surface + o.shape.rest_height() + o.grasp[point][2] + clearance
    }
}

/// The scripted plan that performs `variant` of the layout's task.
pub fn plan(layout: &Layout, variant: usize) -> Vec<Keyframe> {
    let mut p = Plan { layout, kfs: Vec::new() };
    let h = layout.table_h;
    match layout.task {
        Task::TransferBottle => {
            let b = layout.object("bottle");
            let o = &layout.objects[b];
            let g = o.grasp[1][0];
            // Left picks the bottle by its left end and lifts it to the handover point.
            p.pick(Hand::Left, b, 0, FRAC_PI_2);
            let hand_over = [-0.02 - g, 0.04, h + 0.2];
            p.kf(Hand::Left, Target::At(hand_over), FRAC_PI_2, true, 0);
            // Right takes the right end; left lets go and goes home.
            p.kf(Hand::Right, Target::Grasp { obj: b, point: 1, dz: 0.08 }, FRAC_PI_2, false, 0);
            p.kf(Hand::Right, Target::Grasp { obj: b, point: 1, dz: 0.0 }, FRAC_PI_2, false, 1);
            p.kf(Hand::Right, Target::Grasp { obj: b, point: 1, dz: 0.0 }, FRAC_PI_2, true, 3);
            p.kf(Hand::Left, Target::At(hand_over), FRAC_PI_2, false, 2);
            p.kf(Hand::Left, Target::At(math::add(hand_over, [-0.05, -0.05, 0.05])), FRAC_PI_2, false, 0);
            p.home(Hand::Left);
            let bx = &layout.fixtures[variant];
            let z = p.hold_height(b, 1, h, 0.04);
            p.place(Hand::Right, [bx.pos[0] + g, bx.pos[1], z], FRAC_PI_2);
            p.home(Hand::Right);
        }
        Task::TableBussing => {
            let item = variant; // objects are cup, bowl, plate in variant order
            let o = &layout.objects[item];
            let hand = if o.pos[0] < -0.05 { Hand::Left } else { Hand::Right };
            p.pick(hand, item, 0, 0.0);
            let bin = &layout.fixtures[0];
            let dx = if hand == Hand::Left { -0.03 } else { 0.03 };
            let z = p.hold_height(item, 0, bin.top(), 0.05);
            p.place(hand, [bin.pos[0] + dx, bin.pos[1], z], 0.0);
            p.home(hand);
        }
        Task::DeliverDrink => {
            let d = layout.object("drink");
            let to = &layout.fixtures[variant];
            let hand = if variant == 0 { Hand::Left } else { Hand::Right };
            p.pick(hand, d, 0, 0.0);
            let z = p.hold_height(d, 0, to.top(), 0.008);
            p.place(hand, [to.pos[0], to.pos[1], z], 0.0);
            p.home(hand);
        }
        Task::SwapPlace => {
            let (a, b) = if variant == 0 { (layout.object("red"), layout.object("blue")) } else { (layout.object("blue"), layout.object("red")) };
            let (pa, pb) = (layout.objects[a].pos, layout.objects[b].pos);
            let buf = &layout.fixtures[0];
            let surf = |p: &Plan, o: usize, s: f64| p.hold_height(o, 0, s, 0.008);
            let ha = Hand::for_x(pa[0]);
            p.pick(ha, a, 0, 0.0);
            let z = surf(&p, a, buf.top());
            p.place(ha, [buf.pos[0], buf.pos[1], z], 0.0);
            p.home(ha);
            let hb = Hand::for_x(pb[0]);
            p.pick(hb, b, 0, 0.0);
            let z = surf(&p, b, h);
            p.place(hb, [pa[0], pa[1], z], 0.0);
            p.home(hb);
            p.pick(hb, a, 0, 0.0);
            let z = surf(&p, a, h);
            p.place(hb, [pb[0], pb[1], z], 0.0);
            p.home(hb);
        }
        Task::StampPaper => {
            let s = layout.object("stamp");
            let ink = &layout.fixtures[layout.fixture("ink")];
            let mark = &layout.fixtures[layout.fixture(if variant == 0 { "left_mark" } else { "right_mark" })];
            p.pick(Hand::Right, s, 0, 0.0);
            let zi = p.hold_height(s, 0, ink.top(), -0.002);
            p.kf(Hand::Right, Target::At([ink.pos[0], ink.pos[1], zi + 0.08]), 0.0, true, 0);
            p.kf(Hand::Right, Target::At([ink.pos[0], ink.pos[1], zi]), 0.0, true, 3);
            p.kf(Hand::Right, Target::At([ink.pos[0], ink.pos[1], zi + 0.08]), 0.0, true, 0);
            let zm = p.hold_height(s, 0, mark.top(), -0.002);
            p.kf(Hand::Right, Target::At([mark.pos[0], mark.pos[1], zm + 0.08]), 0.0, true, 0);
            p.kf(Hand::Right, Target::At([mark.pos[0], mark.pos[1], zm]), 0.0, true, 3);
            p.kf(Hand::Right, Target::At([mark.pos[0], mark.pos[1], zm + 0.08]), 0.0, true, 0);
            let back = layout.objects[s].pos;
            let zb = p.hold_height(s, 0, h, 0.005);
            p.place(Hand::Right, [back[0], back[1], zb], 0.0);
            p.home(Hand::Right);
        }
    }
    p.kfs
}

fn bottom(ctx: &Ctx, f: &Frame, obj: usize) -> f64 {
    f.objects[obj].pos[2] - ctx.layout.objects[obj].shape.rest_height()
}

/// The rubric of a task (appendix C, weights as in the paper), judged against `variant`.
pub fn rubric(task: Task, variant: usize) -> Vec<Rule> {
    use Hand::{Left, Right};
    match task {
        Task::TransferBottle => {
            // Objects: [bottle]; fixtures: [near_box, far_box]; the variant names the box.
            let bx = variant;
            vec![
                Rule::new("left hand reaches for the bottle", 0.05, |c, f| c.reaches(f, Left, 0)),
                Rule::new("left hand successfully grasps the bottle", 0.10, |c, f| c.holds(f, Left, 0) && c.lifted(f, 0)).after(0),
                Rule::new("right hand reaches to receive the bottle", 0.05, |c, f| c.holds(f, Left, 0) && c.reaches(f, Right, 0)).after(1),
                Rule::new("right hand successfully grasps the bottle", 0.15, |c, f| c.holds(f, Right, 0)).after(2),
                Rule::new("left hand releases the bottle", 0.10, |c, f| c.holds(f, Right, 0) && !c.holds(f, Left, 0)).after(3),
                Rule::new("right hand reaches to place the bottle", 0.05, move |c, f| c.holds(f, Right, 0) && c.layout.fixtures[bx].contains_xy(f.objects[0].pos, 0.05)).after(4),
                Rule::new("right hand successfully places the bottle into the box", 0.50, move |c, f| c.rests_on(f, 0, bx, 0.0, 0.03)).after(4),
            ]
        }
        Task::TableBussing => {
            // Objects: [cup, bowl, plate]; the variant names the item (N = 1); fixture 0 is the bin.
            let it = variant;
            vec![Rule::new("item grasped from the table", 0.5, move |c, f| c.lifted(f, it)), Rule::new("item released into the bin", 0.5, move |c, f| c.rests_on(f, it, 0, 0.0, 0.03)).after(0)]
        }
        Task::DeliverDrink => {
            // Objects: [drink]; fixtures: [left, center, right]; the variant names the recipient.
            let to = variant;
            vec![
                Rule::new("drink grasped", 0.30, |c, f| c.lifted(f, 0)),
                Rule::new("drink transported toward the recipient", 0.30, move |c, f| c.held(f, 0) && c.xy_to(f, 0, c.layout.fixtures[to].pos) < 0.1).after(0),
                Rule::new("drink placed or released at the recipient", 0.40, move |c, f| c.rests_on(f, 0, to, 0.01, 0.015)).after(1),
            ]
        }
        Task::SwapPlace => {
            // Objects: [red, blue]; A is the one moved first (the variant), B the other.
            let (a, b) = if variant == 0 { (0, 1) } else { (1, 0) };
            vec![
                Rule::new("object A picked up", 0.20, move |c, f| c.lifted(f, a)),
                Rule::new("object A staged in a buffer location", 0.30, move |c, f| c.rests_on(f, a, 0, 0.0, 0.015)).after(0),
                Rule::new("object B picked up and placed at A's original position", 0.30, move |c, f| {
                    !c.held(f, b) && c.xy_to(f, b, c.layout.objects[a].pos) < 0.035 && bottom(c, f, b) < c.layout.table_h + 0.015
                })
                .after(1),
                Rule::new("object A placed at B's original position", 0.20, move |c, f| !c.held(f, a) && c.xy_to(f, a, c.layout.objects[b].pos) < 0.035 && bottom(c, f, a) < c.layout.table_h + 0.015)
                    .after(2),
            ]
        }
        Task::StampPaper => {
            // Objects: [stamp]; fixtures: [ink, paper, left_mark, right_mark]; the variant names the mark.
            let mark = 2 + variant;
            vec![
                Rule::new("reach for the stamp", 0.05, |c, f| c.reached(f, 0)),
                Rule::new("stamp successfully grasped", 0.15, |c, f| c.lifted(f, 0)).after(0),
                Rule::new("reach to the ink paste", 0.05, |c, f| c.held(f, 0) && c.xy_to(f, 0, c.layout.fixtures[0].pos) < 0.07).after(1),
                Rule::new("ink paste successfully applied", 0.20, |c, f| {
                    let ink = &c.layout.fixtures[0];
                    c.held(f, 0) && ink.contains_xy(f.objects[0].pos, 0.0) && bottom(c, f, 0) < ink.top() + 0.01
                })
                .after(2),
                Rule::new("reach to stamp the paper", 0.05, move |c, f| c.held(f, 0) && c.xy_to(f, 0, c.layout.fixtures[mark].pos) < 0.07).after(3),
                Rule::new("stamping successful", 0.50, move |c, f| {
                    let m = &c.layout.fixtures[mark];
                    c.xy_to(f, 0, m.pos) < 0.02 && bottom(c, f, 0) < m.top() + 0.01
                })
                .after(4),
            ]
        }
    }
}
