//! The viewer protocol, version [`VERSION`] (documented in `web/PROTOCOL.md`). Control
//! messages are JSON text frames tagged by `type`; bulk data (body poses, images) are binary
//! frames whose first byte says what they hold. The server owns a scene graph of named nodes and
//! declares the GUI controls; the page only renders them and sends commands back.

use serde::{Deserialize, Serialize};
use wam_core::sim::describe::{GeomKind, PoseFrame, SceneDescription};
use wam_core::sim::rubric::Milestone;
use wam_core::sim::world::Image;

/// Where a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// It started.
    Started,
    /// It finished.
    Done,
    /// It was cancelled.
    Cancelled,
    /// It failed (`error` says why).
    Failed,
}

/// Protocol version, sent in `hello`; a page of another version refuses to run.
pub const VERSION: u32 = 1;

/// Largest message a client may send, in bytes.
pub const MAX_CLIENT_MESSAGE: usize = 16 * 1024;

/// Binary frame kinds (first byte).
pub mod binary {
    /// Body poses: `u32 step, f32 progress, u32 n, n × (x y z qw qx qy qz) f32`, little endian.
    pub const POSES: u8 = 1;
    /// An image: `u8 stream, u32 index, u16 width, u16 height, RGB bytes`.
    pub const IMAGE: u8 = 2;
}

/// Image streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Stream {
    /// The robot's camera during a rollout.
    Camera = 0,
    /// The human demo.
    Demo = 1,
    /// The imagined preview.
    Preview = 2,
}

/// A node of the scene graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Node {
    /// Unique name (`body/3`, `body/3/geom/7`).
    pub name: String,
    /// Parent node (`""`: the world).
    pub parent: String,
    /// `frame`, `box`, `sphere`, `cylinder`, `capsule`, `ellipsoid`, `plane`, `label`.
    pub kind: String,
    /// Position in the parent's frame.
    pub pos: [f64; 3],
    /// Orientation in the parent's frame (w, x, y, z).
    pub quat: [f64; 4],
    /// MuJoCo size parameters (half extents, radius, half length…).
    pub size: [f64; 3],
    /// RGBA.
    pub color: [f32; 4],
    /// Label text (labels only).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub text: String,
}

/// A GUI control the page renders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Control {
    /// Id used in commands and updates.
    pub id: String,
    /// `button`, `dropdown`, `number`, `progress`, `plot`, `checklist`.
    pub kind: String,
    /// Shown label.
    pub label: String,
    /// Choices (dropdowns).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub options: Vec<String>,
    /// Current value.
    #[serde(default)]
    pub value: serde_json::Value,
}

/// Server → page (JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMsg {
    /// First message on every connection.
    Hello {
        /// Protocol version.
        version: u32,
        /// Model fingerprint.
        model: String,
        /// The controls to render.
        controls: Vec<Control>,
    },
    /// Drop every node (a new scene follows).
    SceneReset {
        /// Scene name.
        name: String,
        /// Camera pose of the robot's camera, for a "robot view" button.
        camera_pos: [f64; 3],
    },
    /// Add (or replace) a node.
    SceneAdd {
        /// The node.
        node: Node,
    },
    /// Remove a node and its children.
    SceneRemove {
        /// Its name.
        name: String,
    },
    /// A control's value changed (dropdown options, progress, …).
    ControlUpdate {
        /// Control id.
        id: String,
        /// New value.
        value: serde_json::Value,
        /// New options, when they change.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        options: Option<Vec<String>>,
    },
    /// A workstation job's state.
    Job {
        /// Which job (`adapt`, `preview`, `rollout`, `record`, `load`, `replay`, `scene`, `save_video`).
        job: wam_core::workstation::Job,
        /// Its state.
        state: JobState,
        /// Why it failed.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        error: Option<String>,
    },
    /// One inner adaptation step.
    AdaptProgress {
        /// Step.
        step: usize,
        /// Steps N.
        steps: usize,
        /// L_vg.
        loss_vg: f64,
        /// Σ L_KVM.
        loss_kvm: f64,
        /// Total.
        total: f64,
    },
    /// The rubric checklist of the rollout (reached steps filled in as they happen).
    Checklist {
        /// Milestones.
        milestones: Vec<Milestone>,
    },
    /// A milestone reached.
    Milestone {
        /// Control step.
        step: usize,
        /// Name.
        name: String,
        /// Progress with it.
        progress: f64,
    },
    /// A rollout's final score.
    Score {
        /// Progress in [0, 1].
        progress: f64,
        /// Steps run.
        steps: usize,
    },
    /// The number of frames a stream will hold (demo and preview are replaced as a whole).
    StreamReset {
        /// 0 camera, 1 demo, 2 preview.
        stream: u8,
    },
    /// The current memory.
    Memory {
        /// Its name (`unsaved`), or none.
        name: Option<String>,
    },
    /// Something went wrong with a page's command or message.
    Error {
        /// What, and what to do.
        message: String,
    },
}

/// Page → server (JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMsg {
    /// Start a rollout.
    Rollout {
        /// Task name.
        task: String,
        /// Variant name, or `as-shown`.
        variant: String,
        /// `orig` or `new`.
        setting: String,
        /// Scene seed.
        seed: u64,
        /// Control steps.
        #[serde(default = "default_steps")]
        max_steps: usize,
    },
    /// Imagine the robot video.
    Preview {
        /// Task name.
        task: String,
        /// `orig` or `new`.
        setting: String,
        /// Scene seed.
        seed: u64,
    },
    /// Adapt a memory on the loaded demos.
    Adapt {
        /// Task name.
        task: String,
    },
    /// Cancel the running job. (A struct variant, not a unit one: serde checks
    /// `deny_unknown_fields` only on struct variants of an internally tagged enum, and the
    /// protocol refuses unknown fields on every message.)
    Stop {},
    /// Make a library memory current.
    ApplyMemory {
        /// Its name.
        name: String,
    },
    /// Show the scene of a task/setting/seed without running anything.
    ShowScene {
        /// Task name.
        task: String,
        /// `orig` or `new`.
        setting: String,
        /// Scene seed.
        seed: u64,
    },
}

fn default_steps() -> usize {
    200
}

fn kind(k: GeomKind) -> &'static str {
    match k {
        GeomKind::Plane => "plane",
        GeomKind::Sphere => "sphere",
        GeomKind::Capsule => "capsule",
        GeomKind::Ellipsoid => "ellipsoid",
        GeomKind::Cylinder => "cylinder",
        GeomKind::Box => "box",
        GeomKind::Other => "frame",
    }
}

/// The scene graph of a MuJoCo scene: one frame node per body (world poses arrive per step),
/// its geoms as children.
pub fn scene_nodes(d: &SceneDescription) -> Vec<Node> {
    let mut out: Vec<Node> = d
        .bodies
        .iter()
        .enumerate()
        .map(|(i, b)| Node { name: format!("body/{i}"), parent: String::new(), kind: "frame".into(), pos: [0.0; 3], quat: [1.0, 0.0, 0.0, 0.0], size: [0.0; 3], color: [1.0; 4], text: b.name.clone() })
        .collect();
    for (g, geom) in d.geoms.iter().enumerate() {
        // Invisible geoms (alpha 0) are collision or helper shapes.
        if geom.rgba[3] <= 0.0 {
            continue;
        }
        out.push(Node {
            name: format!("body/{}/geom/{g}", geom.body),
            parent: format!("body/{}", geom.body),
            kind: kind(geom.kind).into(),
            pos: geom.pos,
            quat: geom.quat,
            size: geom.size,
            color: geom.rgba,
            text: String::new(),
        });
    }
    out
}

/// The binary frame of a pose step.
pub fn poses_frame(p: &PoseFrame, progress: f64) -> Vec<u8> {
    let mut b = Vec::with_capacity(13 + p.poses.len() * 28);
    b.push(binary::POSES);
    b.extend((p.step as u32).to_le_bytes());
    b.extend((progress as f32).to_le_bytes());
    b.extend((p.poses.len() as u32).to_le_bytes());
    for q in &p.poses {
        for v in q.pos.iter().chain(q.quat.iter()) {
            b.extend((*v as f32).to_le_bytes());
        }
    }
    b
}

/// The binary frame of an image.
pub fn image_frame(stream: Stream, index: usize, img: &Image) -> Vec<u8> {
    let mut b = Vec::with_capacity(10 + img.rgb.len());
    b.push(binary::IMAGE);
    b.push(stream as u8);
    b.extend((index as u32).to_le_bytes());
    b.extend((img.width as u16).to_le_bytes());
    b.extend((img.height as u16).to_le_bytes());
    b.extend(&img.rgb);
    b
}
