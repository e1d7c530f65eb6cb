//! The simulated tabletop world: MuJoCo scenes with a bimanual robot or a human hand
//! avatar, the paper's tasks with their variants and settings, the progress rubric of appendix C,
//! and scripted experts for both embodiments.
//!
//! The pieces, in the order data flows through them:
//! - [`scene`]: a [`scene::Layout`] (where everything is, sampled from a seed) and its MJCF;
//! - [`tasks`]: per task, the layout, the expert's plan for a variant, and the rubric;
//! - [`world`]: the live MuJoCo model, end-effector control (through [`ik`]), grasping, rendering;
//! - [`rubric`]: milestone scoring of a pose sequence;
//! - [`expert`]: the robot and human scripted experts that produce episodes;
//! - [`describe`]: a serialisable scene description and per-step poses for the viewers.

pub mod describe;
pub mod expert;
pub mod ik;
pub mod math;
pub mod rubric;
pub mod scene;
pub mod tasks;
pub mod world;

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

pub use expert::{Episode, EpisodeStep};
pub use rubric::{Frame, Milestone, Score};
pub use scene::{Layout, SceneSpec};
pub use world::World;

/// Errors of the simulated world.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// MuJoCo refused the generated scene (a bug in the scene generator).
    #[error("MuJoCo could not compile the scene: {0}")]
    Compile(String),
    /// The offscreen renderer (EGL) could not start.
    #[error("offscreen rendering failed: {0} (is Mesa's EGL installed? run scripts/setup.sh)")]
    Render(String),
    /// A name on the command line does not name a task, variant, setting or embodiment.
    #[error("{0}")]
    Unknown(String),
    /// A named body, site or joint is missing from the compiled model.
    #[error("the scene has no {0}")]
    Missing(String),
}

/// The paper's tasks that this world implements (appendix C).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// Hand the bottle from the left arm to the right arm and place it into a receiving box.
    TransferBottle,
    /// Clear a tableware item from the table into the bin.
    TableBussing,
    /// Pick up the drink and hand it to a designated location.
    DeliverDrink,
    /// Swap two objects through a buffer location.
    SwapPlace,
    /// Ink the stamp and stamp the paper at the marked location.
    StampPaper,
}

impl Task {
    /// Every task, in the paper's order.
    pub const ALL: [Task; 5] = [Task::TransferBottle, Task::TableBussing, Task::DeliverDrink, Task::SwapPlace, Task::StampPaper];

    /// The command-line name (`transfer-bottle`).
    pub fn name(self) -> &'static str {
        match self {
            Task::TransferBottle => "transfer-bottle",
            Task::TableBussing => "table-bussing",
            Task::DeliverDrink => "deliver-drink",
            Task::SwapPlace => "swap-place",
            Task::StampPaper => "stamp-paper",
        }
    }

    /// The paper's instruction for the task (appendix C); the variant is *not* in it.
    pub fn instruction(self) -> &'static str {
        match self {
            Task::TransferBottle => "Hand the bottle from the left arm to the right arm and place it into the receiving box.",
            Task::TableBussing => "Clear the tableware items from the table into the bin.",
            Task::DeliverDrink => "Pick up the drink and hand it to a designated location.",
            Task::SwapPlace => "Pass the object from the left hand to the right hand, then place it at a designated location.",
            Task::StampPaper => "Stamp the paper at the marked location after applying the ink paste.",
        }
    }

    /// Control steps a rollout gets: about twice what the scripted expert needs (deliver-drink
    /// and table-bussing ≈ 70, stamp-paper ≈ 100, transfer-bottle ≈ 107, swap-place ≈ 199).
    pub fn horizon(self) -> usize {
        match self {
            Task::SwapPlace => 400,
            _ => 200,
        }
    }

    /// The variants: what a human video shows and the instruction does not say.
    pub fn variants(self) -> &'static [&'static str] {
        match self {
            Task::TransferBottle => &["near-box", "far-box"],
            Task::TableBussing => &["cup", "bowl", "plate"],
            Task::DeliverDrink => &["left", "center", "right"],
            Task::SwapPlace => &["red-first", "blue-first"],
            Task::StampPaper => &["left-mark", "right-mark"],
        }
    }

    /// The index of a variant given by name or number.
    pub fn variant(self, name: &str) -> Result<usize, SimError> {
        let vs = self.variants();
        if let Ok(i) = name.parse::<usize>() {
            if i < vs.len() {
                return Ok(i);
            }
        }
        vs.iter().position(|v| *v == name).ok_or_else(|| SimError::Unknown(format!("task {} has no variant {name:?}; its variants are {}", self.name(), vs.join(", "))))
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Task {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        Task::ALL.into_iter().find(|t| t.name() == s).ok_or_else(|| SimError::Unknown(format!("unknown task {s:?}; the tasks are {}", Task::ALL.map(|t| t.name()).join(", "))))
    }
}

/// Where an episode takes place (paper §4.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum Setting {
    /// The standardised cubicle: fixed lighting, table height and object instances.
    Orig,
    /// A household scene: lighting, table height, textures, instances and distractors all shift.
    New,
}

impl Setting {
    /// Both settings.
    pub const ALL: [Setting; 2] = [Setting::Orig, Setting::New];
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Setting::Orig => "orig",
            Setting::New => "new",
        }
    }
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Setting {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "orig" => Ok(Setting::Orig),
            "new" => Ok(Setting::New),
            _ => Err(SimError::Unknown(format!("unknown setting {s:?}; the settings are orig, new"))),
        }
    }
}

/// Who is on camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum Embodiment {
    /// The bimanual robot; episodes carry actions.
    Robot,
    /// A human hand/forearm avatar, the robot hidden; episodes carry no actions.
    Human,
}

impl Embodiment {
    /// Both embodiments.
    pub const ALL: [Embodiment; 2] = [Embodiment::Robot, Embodiment::Human];
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Embodiment::Robot => "robot",
            Embodiment::Human => "human",
        }
    }
}

impl fmt::Display for Embodiment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Embodiment {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "robot" => Ok(Embodiment::Robot),
            "human" => Ok(Embodiment::Human),
            _ => Err(SimError::Unknown(format!("unknown embodiment {s:?}; use robot or human"))),
        }
    }
}

/// One of the two hands (robot arm or human hand).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Hand {
    /// The left arm or hand (negative x).
    Left,
    /// The right arm or hand (positive x).
    Right,
}

impl Hand {
    /// Index into per-hand arrays (left 0, right 1).
    pub fn idx(self) -> usize {
        match self {
            Hand::Left => 0,
            Hand::Right => 1,
        }
    }
    /// The other hand.
    pub fn other(self) -> Hand {
        match self {
            Hand::Left => Hand::Right,
            Hand::Right => Hand::Left,
        }
    }
    /// The hand on the side of table coordinate `x`.
    pub fn for_x(x: f64) -> Hand {
        if x < 0.0 {
            Hand::Left
        } else {
            Hand::Right
        }
    }
}

/// Control rate of the robot and the camera: one action and one frame every 0.1 s.
pub const CONTROL_HZ: u32 = 10;
/// Physics substeps per control step (timestep 2 ms).
pub const SUBSTEPS: usize = 50;
/// Default camera resolution (square frames).
pub const DEFAULT_RESOLUTION: u32 = 64;
/// An end effector holds an object when its gripper is closed within this distance of one of the
/// object's grasp points. The simulator's attach-on-grasp and the rubric use the same rule.
pub const GRASP_RADIUS: f64 = 0.03;
/// "Reaches for" milestones: the end effector within this distance of a grasp point.
pub const REACH_RADIUS: f64 = 0.07;
