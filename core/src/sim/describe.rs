//! A serialisable description of a scene — bodies and their geoms (type, size, local pose,
//! colour) — and per-step body poses: what the browser viewer and Rerun draw from, without
//! knowing MuJoCo.

use super::rubric::Pose;
use super::world::World;
use mujoco_rs::prelude::*;
use serde::{Deserialize, Serialize};

/// Geometry types (MuJoCo's primitives; meshes are not used by our scenes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GeomKind {
    /// Infinite plane (drawn as a square of `size[0..2]` half extents).
    Plane,
    /// Sphere of radius `size[0]`.
    Sphere,
    /// Capsule of radius `size[0]` and half length `size[1]` along local z.
    Capsule,
    /// Ellipsoid of radii `size`.
    Ellipsoid,
    /// Cylinder of radius `size[0]` and half height `size[1]` along local z.
    Cylinder,
    /// Box of half sizes `size`.
    Box,
    /// Anything else (height fields, meshes): drawn as its bounding box.
    Other,
}

/// One geom of a body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeomDesc {
    /// Its body (index into [`SceneDescription::bodies`]).
    pub body: usize,
    /// Type.
    pub kind: GeomKind,
    /// MuJoCo size parameters.
    pub size: [f64; 3],
    /// Position in the body frame.
    pub pos: [f64; 3],
    /// Orientation in the body frame (w, x, y, z).
    pub quat: [f64; 4],
    /// Colour.
    pub rgba: [f32; 4],
}

/// One body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BodyDesc {
    /// Name (`world` for body 0; `obj_*` objects, `fix_*` fixtures, `l_*`/`r_*` arms or hands).
    pub name: String,
    /// Parent body index.
    pub parent: usize,
}

/// The egocentric camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraDesc {
    /// Position.
    pub pos: [f64; 3],
    /// Orientation as a row-major rotation (camera looks along its −z).
    pub mat: [f64; 9],
    /// Vertical field of view (degrees).
    pub fovy: f64,
}

/// Everything a viewer needs to build the scene once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneDescription {
    /// Model name (`wam-<task>-<setting>-<embodiment>`).
    pub name: String,
    /// Bodies by MuJoCo id.
    pub bodies: Vec<BodyDesc>,
    /// Geoms.
    pub geoms: Vec<GeomDesc>,
    /// The camera.
    pub camera: CameraDesc,
}

/// Body poses at one control step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseFrame {
    /// Control step.
    pub step: usize,
    /// Pose of every body, by MuJoCo id.
    pub poses: Vec<Pose>,
}

fn kind_of(t: i32) -> GeomKind {
    match t {
        0 => GeomKind::Plane,
        2 => GeomKind::Sphere,
        3 => GeomKind::Capsule,
        4 => GeomKind::Ellipsoid,
        5 => GeomKind::Cylinder,
        6 => GeomKind::Box,
        _ => GeomKind::Other,
    }
}

/// Describes a world's scene.
pub fn describe(world: &World) -> SceneDescription {
    let m = world.model();
    let nbody = m.ffi().nbody as usize;
    let bodies = (0..nbody).map(|b| BodyDesc { name: m.id_to_name(MjtObjBase::mjOBJ_BODY, b).unwrap_or("").to_string(), parent: m.body_parentid()[b].max(0) as usize }).collect();
    let ngeom = m.ffi().ngeom as usize;
    let table_rgb = world.layout().look.table_rgb[0];
    let geoms = (0..ngeom)
        .map(|g| {
            let mat = m.geom_matid()[g];
            // The only material is the table's checker texture: show its first colour.
            let rgba = if mat >= 0 { [table_rgb[0], table_rgb[1], table_rgb[2], 1.0] } else { m.geom_rgba()[g] };
            GeomDesc { body: m.geom_bodyid()[g].max(0) as usize, kind: kind_of(m.geom_type()[g] as i32), size: m.geom_size()[g], pos: m.geom_pos()[g], quat: m.geom_quat()[g], rgba }
        })
        .collect();
    let d = world.data();
    let cam = m.name_to_id(MjtObjBase::mjOBJ_CAMERA, "ego").unwrap_or(0);
    let camera = CameraDesc { pos: d.cam_xpos()[cam], mat: d.cam_xmat()[cam], fovy: m.cam_fovy()[cam] };
    let name = m.id_to_name(MjtObjBase::mjOBJ_BODY, 0).map(|_| format!("wam-{}-{}-{}", world.spec().task, world.spec().setting, world.spec().embodiment)).unwrap_or_default();
    SceneDescription { name, bodies, geoms, camera }
}

/// The current poses of a world's bodies.
pub fn poses(world: &World) -> PoseFrame {
    PoseFrame { step: world.steps(), poses: world.body_poses() }
}

/// Projects a world point into the camera's image of `width × height` pixels: returns
/// (column, row) with (0, 0) the top-left corner, or `None` behind the camera.
/// MuJoCo cameras look along their −z axis with +y up.
pub fn project(camera: &CameraDesc, p: [f64; 3], width: u32, height: u32) -> Option<(f64, f64)> {
    use super::math;
    let c = math::mat_t_vec(&camera.mat, math::sub(p, camera.pos));
    if c[2] >= -1e-9 {
        return None;
    }
    let f = (height as f64 / 2.0) / (camera.fovy.to_radians() / 2.0).tan();
    let u = width as f64 / 2.0 + f * c[0] / -c[2];
    let v = height as f64 / 2.0 - f * c[1] / -c[2];
    Some((u, v))
}
