//! The live MuJoCo world: model and data of one scene, end-effector control of the two arms
//! through differential IK, the human avatar's mocap hands, attach-on-grasp, and offscreen
//! rendering of the egocentric camera.
//!
//! Grasping is attach-on-grasp (MuJoCo finger contacts slip unless heavily tuned): when a
//! gripper closes within [`GRASP_RADIUS`] of an object's grasp point the object follows the end
//! effector rigidly until the gripper opens; then physics takes over (it falls, rests, stacks).
//! The arms and hands are visual only; objects, fixtures and the table collide.

use super::ik;
use super::math::{self, M3, V3};
use super::rubric::{self, Frame, Pose};
use super::scene::{self, Layout, SceneSpec};
use super::tasks::HOME;
use super::{Embodiment, Hand, SimError, GRASP_RADIUS, SUBSTEPS};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use std::sync::Arc;

/// Length of an action: per arm (left, then right) Δx, Δy, Δz (m), Δyaw (rad), gripper (0…1).
pub const ACTION_DIM: usize = 10;
/// Length of the proprioceptive state: per arm x, y, z, yaw, gripper.
pub const STATE_DIM: usize = 10;
/// Names of the action and state entries (LeRobot's `names`).
pub const AXIS_NAMES: [&str; 10] = ["l_x", "l_y", "l_z", "l_yaw", "l_grip", "r_x", "r_y", "r_z", "r_yaw", "r_grip"];
/// Largest end-effector translation of one control step (m).
pub const MAX_DPOS: f64 = 0.03;
/// Largest yaw change of one control step (rad).
pub const MAX_DYAW: f64 = 0.25;

/// An RGB image, row-major, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width · height · 3` bytes.
    pub rgb: Vec<u8>,
}

/// Indices of one robot arm in the compiled model.
struct Arm {
    qpos: [usize; 5],
    dofs: [usize; 5],
    range: [[f64; 2]; 5],
    act: [usize; 5],
    fingers: [usize; 2],
    site: usize,
}

/// Indices of one human hand.
struct HumanHand {
    mocap: usize,
    site: usize,
    fingers: [usize; 2],
}

/// The commanded end-effector pose of one hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Target position.
    pub pos: V3,
    /// Target yaw (robot) — ignored for the human hand.
    pub yaw: f64,
    /// Gripper command, 0 open … 1 closed.
    pub grip: f64,
}

/// An object held by a hand: its pose in the hand's frame.
#[derive(Debug, Clone, Copy)]
struct Held {
    obj: usize,
    rel_pos: V3,
    rel_rot: M3,
}

/// One scene, live.
pub struct World {
    spec: SceneSpec,
    layout: Layout,
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    ik_data: MjData<Arc<MjModel>>,
    arms: Vec<Arm>,
    hands: Vec<HumanHand>,
    obj_qpos: Vec<usize>,
    obj_dof: Vec<usize>,
    obj_body: Vec<usize>,
    camera: usize,
    renderer: Option<MjRenderer>,
    cmd: [Command; 2],
    q_target: [[f64; 5]; 2],
    held: [Option<Held>; 2],
    steps: usize,
}

fn id(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize, SimError> {
    model.name_to_id(kind, name).ok_or_else(|| SimError::Missing(name.to_string()))
}

impl World {
    /// Builds the scene of `spec`, puts the arms (or hands) at rest and lets objects settle.
    pub fn new(spec: SceneSpec) -> Result<World, SimError> {
        let layout = spec.layout();
        Self::with_layout(spec, layout)
    }

    /// Builds a scene from an explicit layout (e.g. one read back from a dataset).
    pub fn with_layout(spec: SceneSpec, layout: Layout) -> Result<World, SimError> {
        let xml = scene::mjcf(&layout, &spec);
        let model = Arc::new(scene::compile(&xml)?);
        let data = MjData::new(model.clone());
        let ik_data = MjData::new(model.clone());
        let m: &MjModel = &model;
        let jnt = |n: &str| id(m, MjtObjBase::mjOBJ_JOINT, n);
        let act = |n: &str| id(m, MjtObjBase::mjOBJ_ACTUATOR, n);
        let mut arms = Vec::new();
        let mut hands = Vec::new();
        for p in ["l_", "r_"] {
            match spec.embodiment {
                Embodiment::Robot => {
                    let mut a = Arm { qpos: [0; 5], dofs: [0; 5], range: [[0.0; 2]; 5], act: [0; 5], fingers: [0; 2], site: 0 };
                    for k in 0..5 {
                        let j = jnt(&format!("{p}j{k}"))?;
                        a.qpos[k] = m.jnt_qposadr()[j] as usize;
                        a.dofs[k] = m.jnt_dofadr()[j] as usize;
                        a.range[k] = m.jnt_range()[j];
                        a.act[k] = act(&format!("{p}a{k}"))?;
                    }
                    a.fingers = [act(&format!("{p}afa"))?, act(&format!("{p}afb"))?];
                    a.site = id(m, MjtObjBase::mjOBJ_SITE, &format!("{p}ee"))?;
                    arms.push(a);
                }
                Embodiment::Human => {
                    let body = id(m, MjtObjBase::mjOBJ_BODY, &format!("{p}hand"))?;
                    let mocap = m.body_mocapid()[body];
                    if mocap < 0 {
                        return Err(SimError::Missing(format!("mocap body {p}hand")));
                    }
                    hands.push(HumanHand { mocap: mocap as usize, site: id(m, MjtObjBase::mjOBJ_SITE, &format!("{p}pinch"))?, fingers: [act(&format!("{p}ath"))?, act(&format!("{p}aix"))?] });
                }
            }
        }
        let mut obj_qpos = Vec::new();
        let mut obj_dof = Vec::new();
        let mut obj_body = Vec::new();
        for o in &layout.objects {
            let j = jnt(&format!("obj_{}", o.name))?;
            obj_qpos.push(m.jnt_qposadr()[j] as usize);
            obj_dof.push(m.jnt_dofadr()[j] as usize);
            obj_body.push(id(m, MjtObjBase::mjOBJ_BODY, &format!("obj_{}", o.name))?);
        }
        let camera = id(m, MjtObjBase::mjOBJ_CAMERA, "ego")?;
        let h = layout.table_h;
        let cmd = match spec.embodiment {
            Embodiment::Robot => [0, 1].map(|i| Command { pos: [HOME[i][0], HOME[i][1], h + HOME[i][2]], yaw: 0.0, grip: 0.0 }),
            Embodiment::Human => [Hand::Left, Hand::Right].map(|hd| Command { pos: scene::human_rest(hd, h), yaw: 0.0, grip: 0.0 }),
        };
        let mut w = World {
            spec,
            layout,
            model,
            data,
            ik_data,
            arms,
            hands,
            obj_qpos,
            obj_dof,
            obj_body,
            camera,
            renderer: None,
            cmd,
            q_target: [[0.0, 0.9, -1.9, 1.0, 0.0]; 2],
            held: [None, None],
            steps: 0,
        };
        w.reset_pose();
        Ok(w)
    }

    /// Puts the arms at home by solving IK kinematically, then lets the objects settle.
    fn reset_pose(&mut self) {
        for a in 0..self.arms.len() {
            for _ in 0..60 {
                self.solve_ik(a);
            }
            let arm = &self.arms[a];
            for k in 0..5 {
                self.data.qpos_mut()[arm.qpos[k]] = self.q_target[a][k];
            }
        }
        for (i, hand) in self.hands.iter().enumerate() {
            self.data.mocap_pos_mut()[hand.mocap] = self.cmd[i].pos;
        }
        self.apply_controls();
        self.data.forward();
        for _ in 0..100 {
            self.data.step();
        }
        self.data.forward();
    }

    /// The scene spec.
    pub fn spec(&self) -> &SceneSpec {
        &self.spec
    }
    /// The layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }
    /// The compiled MuJoCo model.
    pub fn model(&self) -> &MjModel {
        &self.model
    }
    /// The MuJoCo data (read-only).
    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }
    /// Control steps taken since the scene was built.
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// The current command of a hand.
    pub fn command(&self, hand: Hand) -> Command {
        self.cmd[hand.idx()]
    }

    /// The object a hand holds (attached by its grasp), if any.
    pub fn held_object(&self, hand: Hand) -> Option<usize> {
        self.held[hand.idx()].map(|h| h.obj)
    }

    /// Actual end-effector (or pinch point) position and yaw of a hand.
    pub fn ee(&self, hand: Hand) -> (V3, f64) {
        let site = match self.spec.embodiment {
            Embodiment::Robot => self.arms[hand.idx()].site,
            Embodiment::Human => self.hands[hand.idx()].site,
        };
        let r = self.data.site_xmat()[site];
        (self.data.site_xpos()[site], math::yaw_of(&r))
    }

    fn ee_frame(&self, hand: usize) -> (V3, M3) {
        let site = match self.spec.embodiment {
            Embodiment::Robot => self.arms[hand].site,
            Embodiment::Human => self.hands[hand].site,
        };
        (self.data.site_xpos()[site], self.data.site_xmat()[site])
    }

    /// Pose of object `i`.
    pub fn object_pose(&self, i: usize) -> Pose {
        let b = self.obj_body[i];
        Pose { pos: self.data.xpos()[b], quat: self.data.xquat()[b] }
    }

    /// What the rubric sees now.
    pub fn frame(&self) -> Frame {
        Frame { ee: [self.ee(Hand::Left).0, self.ee(Hand::Right).0], grip: [self.cmd[0].grip, self.cmd[1].grip], objects: (0..self.obj_body.len()).map(|i| self.object_pose(i)).collect() }
    }

    /// Proprioception: per hand, end-effector x, y, z, yaw, gripper command.
    pub fn proprio(&self) -> [f32; STATE_DIM] {
        let mut s = [0.0; STATE_DIM];
        for hand in [Hand::Left, Hand::Right] {
            let (p, yaw) = self.ee(hand);
            let o = 5 * hand.idx();
            s[o..o + 3].copy_from_slice(&p.map(|v| v as f32));
            s[o + 3] = yaw as f32;
            s[o + 4] = self.cmd[hand.idx()].grip as f32;
        }
        s
    }

    /// One control step of the robot: integrate the end-effector deltas into the command
    /// (clipped to the step limits and the workspace), solve IK, grasp/release, simulate.
    /// Non-finite entries are treated as zero.
    pub fn step_robot(&mut self, action: &[f64; ACTION_DIM]) {
        let a: Vec<f64> = action.iter().map(|v| if v.is_finite() { *v } else { 0.0 }).collect();
        let h = self.layout.table_h;
        for i in 0..2 {
            let o = 5 * i;
            let c = &mut self.cmd[i];
            for k in 0..3 {
                c.pos[k] += a[o + k].clamp(-MAX_DPOS, MAX_DPOS);
            }
            c.pos[0] = c.pos[0].clamp(-0.5, 0.5);
            c.pos[1] = c.pos[1].clamp(-0.35, 0.4);
            c.pos[2] = c.pos[2].clamp(h + 0.005, h + 0.5);
            c.yaw = math::wrap_angle(c.yaw + a[o + 3].clamp(-MAX_DYAW, MAX_DYAW));
            c.grip = a[o + 4].clamp(0.0, 1.0);
        }
        if !self.arms.is_empty() {
            for arm in 0..2 {
                for _ in 0..3 {
                    self.solve_ik(arm);
                }
            }
        }
        self.advance();
    }

    /// One control step of the human avatar: pinch-point targets and finger closure per hand.
    pub fn step_human(&mut self, pinch: [V3; 2], grip: [f64; 2]) {
        for i in 0..2 {
            if pinch[i].iter().all(|v| v.is_finite()) {
                self.cmd[i].pos = pinch[i];
            }
            self.cmd[i].grip = if grip[i].is_finite() { grip[i].clamp(0.0, 1.0) } else { 0.0 };
        }
        self.advance();
    }

    /// Improves the arm's joint targets toward its command by one damped-least-squares step.
    fn solve_ik(&mut self, arm: usize) {
        let a = &self.arms[arm];
        for k in 0..5 {
            self.ik_data.qpos_mut()[a.qpos[k]] = self.q_target[arm][k];
        }
        self.ik_data.kinematics();
        self.ik_data.com_pos();
        let pos = self.ik_data.site_xpos()[a.site];
        let rot = self.ik_data.site_xmat()[a.site];
        let c = self.cmd[arm];
        let err = ik::pose_error(pos, &rot, c.pos, &math::rot_z(c.yaw));
        let (jacp, jacr) = self.ik_data.jac_site(true, true, a.site);
        let nv = self.model.ffi().nv as usize;
        let dq = ik::dls_step(&jacp, &jacr, nv, &a.dofs, &err, 0.3);
        for ((q, step), [lo, hi]) in self.q_target[arm].iter_mut().zip(&dq).zip(a.range) {
            *q = (*q + step).clamp(lo, hi);
        }
    }

    fn apply_controls(&mut self) {
        for (i, a) in self.arms.iter().enumerate() {
            for k in 0..5 {
                self.data.ctrl_mut()[a.act[k]] = self.q_target[i][k];
            }
            for f in a.fingers {
                self.data.ctrl_mut()[f] = 0.03 * self.cmd[i].grip;
            }
        }
        for (i, hd) in self.hands.iter().enumerate() {
            for f in hd.fingers {
                self.data.ctrl_mut()[f] = 0.02 * self.cmd[i].grip;
            }
        }
    }

    /// Grasps and releases by the gripper commands (see the module doc).
    fn update_grasps(&mut self) {
        for hand in 0..2 {
            if self.cmd[hand].grip < 0.5 {
                self.held[hand] = None;
                continue;
            }
            if self.held[hand].is_some() {
                continue;
            }
            let (p, r) = self.ee_frame(hand);
            let best = (0..self.obj_body.len()).map(|i| (i, rubric::grasp_distance(&self.layout, &self.object_pose(i), i, p))).filter(|(_, d)| *d < GRASP_RADIUS).min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((obj, _)) = best {
                let op = self.object_pose(obj);
                let rel_pos = math::mat_t_vec(&r, math::sub(op.pos, p));
                let rel_rot = math::mat_mul(&math::mat_t(&r), &math::quat_to_mat(op.quat));
                self.held[hand] = Some(Held { obj, rel_pos, rel_rot });
                // The newest grasp carries the object: a handover moves it to the other hand.
                let other = 1 - hand;
                if self.held[other].map(|h| h.obj) == Some(obj) {
                    self.held[other] = None;
                }
            }
        }
    }

    /// Moves held objects rigidly with their hands.
    fn enforce_holds(&mut self) {
        for hand in 0..2 {
            let Some(h) = self.held[hand] else { continue };
            let (p, r) = self.ee_frame(hand);
            let pos = math::add(p, math::mat_vec(&r, h.rel_pos));
            let quat = math::mat_to_quat(&math::mat_mul(&r, &h.rel_rot));
            let q = self.obj_qpos[h.obj];
            let d = self.obj_dof[h.obj];
            let qpos = self.data.qpos_mut();
            qpos[q..q + 3].copy_from_slice(&pos);
            qpos[q + 3..q + 7].copy_from_slice(&quat);
            self.data.qvel_mut()[d..d + 6].fill(0.0);
        }
    }

    /// Simulates one control period.
    fn advance(&mut self) {
        self.apply_controls();
        self.update_grasps();
        let start: Vec<V3> = self.hands.iter().map(|h| self.data.mocap_pos()[h.mocap]).collect();
        for s in 0..SUBSTEPS {
            let t = (s + 1) as f64 / SUBSTEPS as f64;
            for (i, hd) in self.hands.iter().enumerate() {
                self.data.mocap_pos_mut()[hd.mocap] = math::lerp(start[i], self.cmd[i].pos, t);
            }
            self.enforce_holds();
            self.data.step();
        }
        self.data.forward();
        self.enforce_holds();
        self.data.forward();
        self.steps += 1;
    }

    /// Renders the egocentric camera.
    pub fn render(&mut self) -> Result<Image, SimError> {
        let res = self.spec.resolution;
        if self.renderer.is_none() {
            let r = MjRenderer::builder().width(res).height(res).rgb(true).depth(false).camera(MjvCamera::new_fixed(self.camera)).build(&self.model).map_err(|e| SimError::Render(e.to_string()))?;
            self.renderer = Some(r);
        }
        let Some(r) = self.renderer.as_mut() else { return Err(SimError::Render("no renderer".into())) };
        r.sync_data(&mut self.data).map_err(|e| SimError::Render(e.to_string()))?;
        r.render().map_err(|e| SimError::Render(e.to_string()))?;
        let rgb = r.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?.to_vec();
        Ok(Image { width: res, height: res, rgb })
    }

    /// Positions and orientations of every body (index = MuJoCo body id), for the viewers.
    pub fn body_poses(&self) -> Vec<Pose> {
        let n = self.model.ffi().nbody as usize;
        (0..n).map(|b| Pose { pos: self.data.xpos()[b], quat: self.data.xquat()[b] }).collect()
    }
}

// libEGL (Mesa's, through libglvnd), which mujoco-rs's renderer already loads.
#[link(name = "EGL")]
unsafe extern "C" {
    fn eglReleaseThread() -> u32;
}

/// A dropped renderer's EGL context is current on this thread, so EGL only marks it for
/// deletion; it is destroyed when the thread makes another context current or releases its
/// state. The workstation runs each job (rollout, preview, replay) on a thread that then ends
/// with the context still current, and on Mesa's llvmpipe ~8 MB stayed per job (issue 15
/// item 6: the server grew by ~9 MB a rollout, never given back). Releasing the thread's state
/// right after the drop destroys it there.
impl Drop for World {
    fn drop(&mut self) {
        if let Some(r) = self.renderer.take() {
            drop(r);
            // SAFETY: takes no arguments and only releases this thread's EGL state; another
            // World's renderer on this thread makes its context current again before each use
            // (MjRenderer::render does).
            unsafe {
                eglReleaseThread();
            }
        }
    }
}
