//! Scene layouts and their MJCF. A [`Layout`] says where every object, fixture and distractor is
//! and how the room looks; it is sampled from (task, setting, seed) only, never from the variant:
//! the scene must not give away what the human video is there to show.
//!
//! The robot arm and the human hand are MJCF fragments under `assets/`; the room and the task's
//! objects are written here because the setting changes their numbers.

use super::math::{self, V3};
use super::{Embodiment, Hand, Setting, SimError, Task};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

const ROBOT_ARM_XML: &str = include_str!("../../../assets/robot_arm.xml");
const HUMAN_HAND_XML: &str = include_str!("../../../assets/human_hand.xml");

/// Where the two robot arms stand, in table coordinates (x, y); z is the table top.
pub const ARM_BASES: [[f64; 2]; 2] = [[-0.25, -0.26], [0.25, -0.26]];

/// What to build: a task's scene in a setting, for one embodiment, from a seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SceneSpec {
    /// The task.
    pub task: Task,
    /// The setting (orig cubicle or new household).
    pub setting: Setting,
    /// Who is on camera.
    pub embodiment: Embodiment,
    /// Seed of the layout (object positions, and everything `new` shifts).
    pub seed: u64,
    /// Camera frame width and height in pixels.
    pub resolution: u32,
}

/// Shape of a movable object. Sizes are in metres (half sizes for boxes, radius and full height
/// for cylinders).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "kebab-case")]
pub enum Shape {
    /// An upright cylinder (cup, bowl, drink).
    Cylinder {
        /// Radius.
        r: f64,
        /// Full height.
        h: f64,
    },
    /// A box (cube, plate).
    Box {
        /// Half sizes.
        half: V3,
    },
    /// A bottle lying on its side along x: a capsule with a neck.
    Bottle {
        /// Radius.
        r: f64,
        /// Length of the cylindrical part.
        len: f64,
    },
    /// A stamp: a short wide base with a handle on top.
    Stamp {
        /// Base radius.
        r: f64,
        /// Base full height.
        h: f64,
    },
}

impl Shape {
    /// Height of the object's centre above its resting surface.
    pub fn rest_height(&self) -> f64 {
        match *self {
            Shape::Cylinder { h, .. } => h / 2.0,
            Shape::Box { half } => half[2],
            Shape::Bottle { r, .. } => r,
            Shape::Stamp { h, .. } => h / 2.0,
        }
    }
}

/// A movable (free) object of the task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Object {
    /// Name (the MuJoCo body is `obj_<name>`).
    pub name: String,
    /// Geometry.
    pub shape: Shape,
    /// Colour.
    pub rgba: [f32; 4],
    /// Initial centre position in world coordinates.
    pub pos: V3,
    /// Grasp points in the object's frame; the rubric and attach-on-grasp use them.
    pub grasp: Vec<V3>,
}

/// What a fixture is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FixtureKind {
    /// An open box or bin with walls: objects are placed *into* it.
    Bin,
    /// A flat pad (coaster, buffer mat, ink pad, paper).
    Pad,
    /// A flat mark on a pad.
    Mark,
}

/// A static part of the task (box, bin, coaster, pad, mark).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fixture {
    /// Name (the MuJoCo body is `fix_<name>`).
    pub name: String,
    /// Kind.
    pub kind: FixtureKind,
    /// Centre of its footprint on the table top (z = table top).
    pub pos: V3,
    /// Half extent of the footprint (inner, for bins).
    pub half: [f64; 2],
    /// Height (walls for bins, thickness for pads).
    pub height: f64,
    /// Colour.
    pub rgba: [f32; 4],
}

impl Fixture {
    /// The top surface height of a pad or mark (the floor for a bin).
    pub fn top(&self) -> f64 {
        match self.kind {
            FixtureKind::Bin => self.pos[2] + 0.005,
            _ => self.pos[2] + self.height,
        }
    }
    /// Whether a point's (x, y) lies in the footprint grown by `margin`.
    pub fn contains_xy(&self, p: V3, margin: f64) -> bool {
        (p[0] - self.pos[0]).abs() <= self.half[0] + margin && (p[1] - self.pos[1]).abs() <= self.half[1] + margin
    }
}

/// A distractor: a static object unrelated to the task (only in `new`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Distractor {
    /// Geometry.
    pub shape: Shape,
    /// Colour.
    pub rgba: [f32; 4],
    /// Centre position.
    pub pos: V3,
}

/// How the room looks: what `new` shifts together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Look {
    /// Diffuse colour of the main light.
    pub light_rgb: [f32; 3],
    /// Direction of the main light.
    pub light_dir: V3,
    /// Ambient light.
    pub ambient: [f32; 3],
    /// Table top colours (two colours make a checker texture; equal colours a plain top).
    pub table_rgb: [[f32; 3]; 2],
    /// Floor colour.
    pub floor_rgb: [f32; 3],
    /// Back wall colour.
    pub wall_rgb: [f32; 3],
}

/// Everything about a scene that is not the embodiment: sampled from (task, setting, seed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    /// The task.
    pub task: Task,
    /// The setting.
    pub setting: Setting,
    /// The seed it was sampled from.
    pub seed: u64,
    /// Height of the table top above the floor.
    pub table_h: f64,
    /// Movable objects.
    pub objects: Vec<Object>,
    /// Static task fixtures.
    pub fixtures: Vec<Fixture>,
    /// Static distractors.
    pub distractors: Vec<Distractor>,
    /// Lighting and colours.
    pub look: Look,
}

impl Layout {
    /// Samples the layout of a task in a setting.
    pub fn sample(task: Task, setting: Setting, seed: u64) -> Layout {
        // One stream for the room and one for the task keep `orig` and `new` scenes of the same
        // seed comparable: the objects move the same way, only the household shift differs.
        let mut room = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_0000_0000_0001);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (table_h, look) = match setting {
            Setting::Orig => (
                0.75,
                Look {
                    light_rgb: [0.75, 0.75, 0.75],
                    light_dir: [0.0, 0.3, -1.0],
                    ambient: [0.35, 0.35, 0.35],
                    table_rgb: [[0.78, 0.74, 0.66]; 2],
                    floor_rgb: [0.45, 0.45, 0.48],
                    wall_rgb: [0.85, 0.85, 0.85],
                },
            ),
            Setting::New => {
                let warm = room.gen_bool(0.5);
                let tint: [f32; 3] = if warm { [1.0, 0.82, 0.6] } else { [0.65, 0.8, 1.0] };
                let k = room.gen_range(0.6..0.95_f32);
                let t1 = [room.gen_range(0.3..0.7_f32), room.gen_range(0.2..0.5), room.gen_range(0.1..0.4)];
                let t2 = t1.map(|c| (c * room.gen_range(0.6..0.85)).min(1.0));
                (
                    room.gen_range(0.70..0.80),
                    Look {
                        light_rgb: tint.map(|c| c * k),
                        light_dir: [room.gen_range(-0.7..0.7), room.gen_range(-0.3..0.8), -1.0],
                        ambient: tint.map(|c| c * room.gen_range(0.2..0.35)),
                        table_rgb: [t1, t2],
                        floor_rgb: [room.gen_range(0.2..0.6), room.gen_range(0.2..0.5), room.gen_range(0.15..0.4)],
                        wall_rgb: [room.gen_range(0.5..0.95), room.gen_range(0.5..0.95), room.gen_range(0.4..0.9)],
                    },
                )
            }
        };
        let mut b = super::tasks::LayoutBuilder::new(table_h, setting, &mut rng);
        super::tasks::build_layout(task, &mut b);
        let (objects, fixtures) = b.finish();
        let distractors = match setting {
            Setting::Orig => Vec::new(),
            Setting::New => sample_distractors(&mut room, table_h, &objects, &fixtures),
        };
        Layout { task, setting, seed, table_h, objects, fixtures, distractors, look }
    }

    /// Index of the object named `name`.
    pub fn object(&self, name: &str) -> usize {
        self.objects.iter().position(|o| o.name == name).unwrap_or(usize::MAX)
    }

    /// Index of the fixture named `name`.
    pub fn fixture(&self, name: &str) -> usize {
        self.fixtures.iter().position(|f| f.name == name).unwrap_or(usize::MAX)
    }

    /// The world position of a table-coordinate point `(x, y)` at height `dz` above the top.
    pub fn at(&self, x: f64, y: f64, dz: f64) -> V3 {
        [x, y, self.table_h + dz]
    }
}

/// Distractors go where no task object or fixture is, and out of the arms' paths.
fn sample_distractors(rng: &mut ChaCha8Rng, table_h: f64, objects: &[Object], fixtures: &[Fixture]) -> Vec<Distractor> {
    let spots = [[-0.36, 0.22], [0.36, 0.22], [-0.38, 0.02], [0.38, 0.02], [-0.1, 0.27], [0.1, 0.27], [-0.38, -0.14], [0.38, -0.14]];
    let n = rng.gen_range(2..=4);
    let mut out = Vec::new();
    for _ in 0..40 {
        if out.len() == n {
            break;
        }
        let s = spots[rng.gen_range(0..spots.len())];
        let p = [s[0] + rng.gen_range(-0.02..0.02), s[1] + rng.gen_range(-0.02..0.02), 0.0];
        let free = objects.iter().all(|o| math::dist_xy(o.pos, p) > 0.1) && fixtures.iter().all(|f| !f.contains_xy(p, 0.06)) && out.iter().all(|d: &Distractor| math::dist_xy(d.pos, p) > 0.08);
        if !free {
            continue;
        }
        let shape = match rng.gen_range(0..3) {
            0 => Shape::Box { half: [rng.gen_range(0.015..0.03), rng.gen_range(0.015..0.03), rng.gen_range(0.015..0.04)] },
            1 => Shape::Cylinder { r: rng.gen_range(0.015..0.03), h: rng.gen_range(0.03..0.1) },
            _ => Shape::Bottle { r: rng.gen_range(0.012..0.02), len: rng.gen_range(0.04..0.08) },
        };
        let rgba = [rng.gen_range(0.1..1.0), rng.gen_range(0.1..1.0), rng.gen_range(0.1..1.0), 1.0];
        out.push(Distractor { pos: [p[0], p[1], table_h + shape.rest_height()], shape, rgba });
    }
    out
}

/// Where the egocentric camera sits and looks, per embodiment: the human's head-mounted camera
/// sits a little higher and to the side of the robot's.
pub fn camera_pose(emb: Embodiment, table_h: f64) -> (V3, V3) {
    match emb {
        Embodiment::Robot => ([0.0, -0.62, table_h + 0.62], [0.0, 0.02, table_h]),
        Embodiment::Human => ([0.03, -0.58, table_h + 0.66], [0.01, 0.04, table_h]),
    }
}

/// Where each human hand rests when it has nothing to do (off the front of the table).
pub fn human_rest(hand: Hand, table_h: f64) -> V3 {
    match hand {
        Hand::Left => [-0.3, -0.3, table_h + 0.12],
        Hand::Right => [0.3, -0.3, table_h + 0.12],
    }
}

fn rgba(c: [f32; 4]) -> String {
    format!("{:.3} {:.3} {:.3} {:.3}", c[0], c[1], c[2], c[3])
}
fn rgb(c: [f32; 3]) -> String {
    format!("{:.3} {:.3} {:.3}", c[0], c[1], c[2])
}
fn v3(v: V3) -> String {
    format!("{:.4} {:.4} {:.4}", v[0], v[1], v[2])
}

/// Geoms of an object shape, in the body frame; `class` is the MJCF default class.
fn shape_geoms(out: &mut String, shape: &Shape, color: &str, class: &str) {
    match *shape {
        Shape::Cylinder { r, h } => {
            let _ = writeln!(out, r#"<geom class="{class}" type="cylinder" size="{r:.4} {:.4}" rgba="{color}"/>"#, h / 2.0);
        }
        Shape::Box { half } => {
            let _ = writeln!(out, r#"<geom class="{class}" type="box" size="{}" rgba="{color}"/>"#, v3(half));
        }
        Shape::Bottle { r, len } => {
            let _ = writeln!(out, r#"<geom class="{class}" type="capsule" size="{r:.4} {:.4}" euler="0 90 0" rgba="{color}"/>"#, len / 2.0);
            let _ = writeln!(out, r#"<geom class="{class}" type="cylinder" size="{:.4} {:.4}" pos="{:.4} 0 0" euler="0 90 0" rgba="{color}"/>"#, r * 0.45, 0.02, len / 2.0 + r + 0.01);
        }
        Shape::Stamp { r, h } => {
            let _ = writeln!(out, r#"<geom class="{class}" type="cylinder" size="{r:.4} {:.4}" rgba="{color}"/>"#, h / 2.0);
            let _ = writeln!(out, r#"<geom class="{class}" type="cylinder" size="0.009 0.025" pos="0 0 {:.4}" rgba="0.35 0.2 0.1 1"/>"#, h / 2.0 + 0.025);
            let _ = writeln!(out, r#"<geom class="{class}" type="sphere" size="0.014" pos="0 0 {:.4}" rgba="0.35 0.2 0.1 1"/>"#, h / 2.0 + 0.052);
        }
    }
}

/// The MJCF of a scene: room, table, the task's objects and fixtures, distractors, and either the
/// robot's two arms or the human's two hands.
pub fn mjcf(layout: &Layout, spec: &SceneSpec) -> String {
    let h = layout.table_h;
    let lk = &layout.look;
    let mut s = String::with_capacity(16 * 1024);
    let off = spec.resolution.max(64);
    let _ = write!(
        s,
        r#"<mujoco model="wam-{task}-{setting}-{emb}">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <visual>
    <global offwidth="{off}" offheight="{off}"/>
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="1" numquads="1"/>
    <headlight ambient="{amb}" diffuse="0.25 0.25 0.25" specular="0 0 0"/>
  </visual>
  <default>
    <default class="robot"><geom contype="0" conaffinity="0" group="1"/></default>
    <default class="human"><geom contype="0" conaffinity="0" group="2" rgba="0.87 0.67 0.54 1"/></default>
    <default class="object"><geom contype="1" conaffinity="1" condim="4" friction="1 0.01 0.001" density="400"/></default>
    <default class="fixture"><geom contype="1" conaffinity="1" condim="3"/></default>
    <default class="visual"><geom contype="0" conaffinity="0"/></default>
  </default>
  <asset>
    <texture name="table_tex" type="2d" builtin="checker" rgb1="{t1}" rgb2="{t2}" width="64" height="64"/>
    <material name="table_mat" texture="table_tex" texrepeat="6 4"/>
  </asset>
  <worldbody>
    <light name="main" pos="0 0 {lz:.3}" dir="{ld}" diffuse="{lc}" directional="true" castshadow="false"/>
    <geom name="floor" class="fixture" type="plane" size="3 3 0.1" rgba="{floor} 1"/>
    <geom name="wall" class="visual" type="box" size="2 0.02 1.2" pos="0 0.9 1.2" rgba="{wall} 1"/>
    <geom name="table_top" class="fixture" type="box" size="0.5 0.35 0.02" pos="0 0 {tz:.4}" material="table_mat"/>
    <geom class="visual" type="box" size="0.02 0.02 {leg:.4}" pos="-0.45 0.3 {leg:.4}" rgba="0.3 0.25 0.2 1"/>
    <geom class="visual" type="box" size="0.02 0.02 {leg:.4}" pos="0.45 0.3 {leg:.4}" rgba="0.3 0.25 0.2 1"/>
"#,
        task = layout.task,
        setting = layout.setting,
        emb = spec.embodiment,
        amb = rgb(lk.ambient),
        t1 = rgb(lk.table_rgb[0]),
        t2 = rgb(lk.table_rgb[1]),
        lz = h + 1.5,
        ld = v3(lk.light_dir),
        lc = rgb(lk.light_rgb),
        floor = rgb(lk.floor_rgb),
        wall = rgb(lk.wall_rgb),
        tz = h - 0.02,
        leg = (h - 0.04) / 2.0,
    );
    let (cam, target) = camera_pose(spec.embodiment, h);
    let fwd = math::normalize(math::sub(target, cam));
    let x = math::normalize(math::cross(fwd, [0.0, 0.0, 1.0]));
    let y = math::cross(x, fwd);
    let _ = writeln!(s, r#"    <camera name="ego" pos="{}" xyaxes="{} {}" fovy="58"/>"#, v3(cam), v3(x), v3(y));

    for f in &layout.fixtures {
        let c = rgba(f.rgba);
        let _ = writeln!(s, r#"    <body name="fix_{}" pos="{}">"#, f.name, v3(f.pos));
        match f.kind {
            FixtureKind::Bin => {
                let (hx, hy, hh, t) = (f.half[0], f.half[1], f.height / 2.0, 0.006);
                let _ = writeln!(s, r#"      <geom class="fixture" type="box" size="{:.4} {:.4} 0.003" pos="0 0 0.003" rgba="{c}"/>"#, hx + t, hy + t);
                for (px, py, sx, sy) in [(hx + t, 0.0, t, hy + t), (-hx - t, 0.0, t, hy + t), (0.0, hy + t, hx + t, t), (0.0, -hy - t, hx + t, t)] {
                    let _ = writeln!(s, r#"      <geom class="fixture" type="box" size="{sx:.4} {sy:.4} {hh:.4}" pos="{px:.4} {py:.4} {hh:.4}" rgba="{c}"/>"#);
                }
            }
            FixtureKind::Pad | FixtureKind::Mark => {
                let _ = writeln!(s, r#"      <geom class="fixture" type="box" size="{:.4} {:.4} {:.4}" pos="0 0 {:.4}" rgba="{c}"/>"#, f.half[0], f.half[1], f.height / 2.0, f.height / 2.0);
            }
        }
        s.push_str("    </body>\n");
    }
    for o in &layout.objects {
        let _ = writeln!(s, r#"    <body name="obj_{}" pos="{}">"#, o.name, v3(o.pos));
        let _ = writeln!(s, r#"      <freejoint name="obj_{}"/>"#, o.name);
        shape_geoms(&mut s, &o.shape, &rgba(o.rgba), "object");
        s.push_str("    </body>\n");
    }
    for (i, d) in layout.distractors.iter().enumerate() {
        let _ = writeln!(s, r#"    <body name="dis_{i}" pos="{}">"#, v3(d.pos));
        shape_geoms(&mut s, &d.shape, &rgba(d.rgba), "fixture");
        s.push_str("    </body>\n");
    }
    let mut actuators = String::new();
    match spec.embodiment {
        Embodiment::Robot => {
            for (hand, p) in [(Hand::Left, "l_"), (Hand::Right, "r_")] {
                let b = ARM_BASES[hand.idx()];
                let frag = ROBOT_ARM_XML.replace("{P}", p).replace("{BASE}", &v3([b[0], b[1], h]));
                let (body, act) = split_fragment(&frag);
                s.push_str(body);
                actuators.push_str(act);
            }
        }
        Embodiment::Human => {
            for (hand, p, side, opp) in [(Hand::Left, "l_", "-", ""), (Hand::Right, "r_", "", "-")] {
                let frag = HUMAN_HAND_XML.replace("{P}", p).replace("{S}", side).replace("{N}", opp).replace("{BASE}", &v3(human_rest(hand, h)));
                let (body, act) = split_fragment(&frag);
                s.push_str(body);
                actuators.push_str(act);
            }
        }
    }
    s.push_str("  </worldbody>\n  <actuator>\n");
    s.push_str(&actuators);
    s.push_str("  </actuator>\n</mujoco>\n");
    s
}

/// A fragment under `assets/` holds `<worldbody>`-level bodies, then a line `<!-- actuators -->`,
/// then its actuators.
fn split_fragment(frag: &str) -> (&str, &str) {
    let body_start = frag.find("<body").unwrap_or(0);
    match frag.find("<!-- actuators -->") {
        Some(i) => (&frag[body_start..i], &frag[i + "<!-- actuators -->".len()..]),
        None => (&frag[body_start..], ""),
    }
}

impl SceneSpec {
    /// A spec with the default resolution.
    pub fn new(task: Task, setting: Setting, embodiment: Embodiment, seed: u64) -> SceneSpec {
        SceneSpec { task, setting, embodiment, seed, resolution: super::DEFAULT_RESOLUTION }
    }
    /// The layout this spec samples.
    pub fn layout(&self) -> Layout {
        Layout::sample(self.task, self.setting, self.seed)
    }
}

/// Checks that an MJCF compiles; used by tests and `wam render`.
pub fn compile(xml: &str) -> Result<mujoco_rs::prelude::MjModel, SimError> {
    mujoco_rs::prelude::MjModel::from_xml_string(xml).map_err(|e| SimError::Compile(e.to_string()))
}
