//! What the workstation tells its observers, and the jobs it runs.

use crate::sim::describe::{PoseFrame, SceneDescription};
use crate::sim::rubric::{Milestone, Score};
use crate::sim::world::Image;
use crate::sim::{Setting, Task};
use std::sync::Arc;
use std::time::Duration;

/// A long command, run on the worker thread. (Serialised in snake case, as the viewer
/// protocol names it.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Job {
    /// Test-time adaptation over the selected demos.
    Adapt,
    /// An imagined robot video.
    Preview,
    /// A closed-loop rollout in the simulator.
    Rollout,
    /// Recording a demo from a camera.
    Record,
    /// Decoding a video file or image folder into a demo.
    Load,
    /// Playing a recorded robot episode, replayed in its scene.
    Replay,
    /// Building a scene to show it (nothing runs in it).
    Scene,
    /// Encoding the last rollout's camera frames to a video file.
    SaveVideo,
}

impl std::fmt::Display for Job {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Job::Adapt => "adaptation",
            Job::Preview => "a preview",
            Job::Rollout => "a rollout",
            Job::Record => "a recording",
            Job::Load => "loading a video",
            Job::Replay => "a replay",
            Job::Scene => "showing a scene",
            Job::SaveVideo => "saving a video",
        })
    }
}

/// How a job ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// It finished.
    Done,
    /// It was cancelled; the session is as it was before the job (a rollout keeps what it ran).
    Cancelled,
    /// It failed: why, in words a person can act on.
    Failed(String),
}

/// One thing that happened, sent to every subscriber in order.
#[derive(Debug, Clone)]
pub enum Event {
    /// A job started.
    Started {
        /// Which.
        job: Job,
        /// Its number in this session.
        id: u64,
    },
    /// A job ended (the workstation is idle again when this arrives).
    Finished {
        /// Which.
        job: Job,
        /// Its number.
        id: u64,
        /// How.
        outcome: Outcome,
    },
    /// A video is being decoded: `read` of its `total` source frames (`total` 0: the container
    /// does not say).
    Decoding {
        /// Source frames read.
        read: usize,
        /// Source frames in the file.
        total: usize,
    },
    /// Adaptation is encoding demo `demo` of `demos` into latents.
    AdaptEncoding {
        /// Index of the demo (0-based).
        demo: usize,
        /// How many.
        demos: usize,
    },
    /// One inner step's losses (step `steps` is the objective at the final W_N).
    AdaptProgress {
        /// Step index.
        step: usize,
        /// Steps N.
        steps: usize,
        /// L_vg.
        loss_vg: f64,
        /// Σ L_KVM.
        loss_kvm: f64,
        /// L_vg + λ Σ L_KVM.
        total: f64,
        /// Since the job started.
        elapsed: Duration,
    },
    /// Adaptation finished: the current memory is the new one (unsaved).
    AdaptDone {
        /// L_TTT before.
        loss_before: f64,
        /// L_TTT after.
        loss_after: f64,
        /// How much the memory matters: its change from W_init and its residual's share of
        /// each TTT block's output on the demos.
        stats: crate::model::adapt::MemoryStats,
    },
    /// A frame of the imagined preview.
    PreviewFrame {
        /// Its index.
        index: usize,
        /// The frame.
        frame: Arc<Image>,
    },
    /// The scene of a rollout or replay, sent once before its first state, or a scene shown
    /// on its own.
    Scene {
        /// Task.
        task: Task,
        /// The variant the rubric expects (none for a scene shown on its own).
        variant: Option<usize>,
        /// Setting.
        setting: Setting,
        /// Scene seed.
        seed: u64,
        /// Bodies, geoms and camera.
        description: Arc<SceneDescription>,
        /// The rubric's milestones (none reached yet), for a checklist.
        checklist: Vec<Milestone>,
    },
    /// The simulated state at a control step.
    SimState {
        /// Body poses.
        poses: Arc<PoseFrame>,
        /// Rubric progress so far.
        progress: f64,
        /// Proprioception (`observation.state`), empty when not known.
        state: Vec<f32>,
        /// The action executed from this step (`action`), empty when not known.
        action: Vec<f64>,
    },
    /// A camera frame: the robot's during a rollout, the person's while recording.
    CameraFrame {
        /// Control step (rollout) or frame index (recording).
        step: usize,
        /// The frame.
        frame: Arc<Image>,
    },
    /// A rubric milestone was reached.
    Milestone {
        /// Control step.
        step: usize,
        /// The milestone.
        name: String,
        /// Progress with it.
        progress: f64,
    },
    /// A rollout's or replay's final score.
    RolloutScore {
        /// The rubric's verdict: against the variant shown, or, when the demos' variant is
        /// unknown, against the variant the robot performed (un-gated progress).
        score: Score,
        /// Control steps run.
        steps: usize,
        /// The variant the demos show, if known.
        shown: Option<usize>,
        /// The variant the robot performed (the one whose rubric it satisfies strictly best).
        performed: Option<usize>,
    },
    /// The demo list changed.
    DemosChanged,
    /// The current memory changed (adapted, applied, cleared, saved).
    MemoryChanged,
    /// The library's contents changed.
    LibraryChanged,
}
