//! Helpers shared by the end-to-end tests in `tests/*.rs`.

use std::path::PathBuf;
use wam_core::sim::math::V3;
use wam_core::sim::rubric::{Frame, Pose};
use wam_core::sim::scene::Layout;

/// The `wam` binary of the same build as the running test (built by `cargo build -p wam`, which
/// the README's test command runs first).
pub fn wam_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> → target/<profile>/wam
    let dir = exe.parent().and_then(|d| d.parent()).expect("target profile folder");
    let bin = dir.join("wam");
    assert!(bin.exists(), "{} is missing: build it first with `cargo build --release -p wam`", bin.display());
    bin
}

/// Whether the calling test must stop here because it ran in a child process that takes
/// second-order gradients: candle keeps a backward pass differentiable only when
/// CANDLE_GRAD_DO_NOT_DETACH=1 is set when a thread starts, so a test of the exact path re-runs
/// itself (this test binary, only `test`) with it and asserts that the child passed. In the
/// child it returns false and the test goes on.
pub fn ran_with_second_order(test: &str) -> bool {
    if wam_core::model::meta::second_order_enabled() {
        return false;
    }
    let exe = std::env::current_exe().expect("test executable path");
    let out = std::process::Command::new(exe).args(["--exact", test, "--nocapture", "--test-threads", "1"]).env("CANDLE_GRAD_DO_NOT_DETACH", "1").output().expect("running the test binary again");
    let text = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    println!("{text}");
    assert!(out.status.success() && text.contains("1 passed"), "the second-order run of {test} failed:\n{text}");
    true
}

/// A hand-built rubric frame: both end effectors, grippers, and object positions (upright).
pub fn frame(ee: [V3; 2], grip: [f64; 2], objects: &[V3]) -> Frame {
    Frame { ee, grip, objects: objects.iter().map(|p| Pose { pos: *p, quat: [1.0, 0.0, 0.0, 0.0] }).collect() }
}

/// Far from everything, gripper open.
pub const AWAY: V3 = [0.0, -0.6, 2.0];

/// `p + (dx, dy, dz)`.
pub fn off(p: V3, dx: f64, dy: f64, dz: f64) -> V3 {
    [p[0] + dx, p[1] + dy, p[2] + dz]
}

/// The initial positions of a layout's objects.
pub fn initial(l: &Layout) -> Vec<V3> {
    l.objects.iter().map(|o| o.pos).collect()
}

/// Records the scripted human expert doing `variant` of `task` in the household setting and
/// writes it as an mp4 in `dir`: a real human demo for the workstation to adapt from.
pub fn human_video(dir: &std::path::Path, task: wam_core::sim::Task, variant: usize, seed: u64) -> PathBuf {
    use wam_core::sim::expert::{human_episode, RecordOptions};
    use wam_core::sim::{Embodiment, SceneSpec, Setting};
    let spec = SceneSpec { task, setting: Setting::New, embodiment: Embodiment::Human, seed, resolution: 64 };
    let ep = human_episode(spec, variant, seed, RecordOptions::default()).expect("human episode");
    let frames: Vec<_> = ep.steps.into_iter().filter_map(|s| s.image).collect();
    let path = dir.join(format!("human-{task}-{variant}-{seed}.mp4"));
    wam_core::video::encode(&path, &frames, wam_core::sim::CONTROL_HZ as f64).expect("encode the demo");
    path
}

/// A one-episode paired dataset (stamp-paper / left-mark, household, seed 11) written to
/// `out`: a real recording for the replay tests.
pub fn stamp_dataset(out: &std::path::Path) -> wam_core::data::paired::PairedDataset {
    use wam_core::data::paired::{generate, DatagenConfig, PairedDataset};
    use wam_core::sim::{Setting, Task};
    let cfg = DatagenConfig {
        tasks: vec![Task::StampPaper],
        variants: vec!["left-mark".into()],
        settings: vec![Setting::New],
        episodes: 1,
        seed: 11,
        resolution: 64,
        action_noise: 0.0,
        lossless: false,
        workers: 1,
    };
    generate(&cfg, out, &mut |_| {}, &std::sync::atomic::AtomicBool::new(false)).expect("datagen");
    PairedDataset::open(out).expect("the dataset just written")
}

/// The shipped model (`assets/`).
pub fn shipped_model() -> wam_core::workstation::Model {
    wam_core::workstation::Model::load_default().expect("the shipped model in assets/")
}

/// A memory with `n` floats of seeded fast weights, for model `fp`.
pub fn seeded_memory(fp: &str, task: &str, seed: u64, n: usize) -> wam_core::memory::Memory {
    use rand::{Rng, SeedableRng};
    use wam_core::memory::{Memory, MemoryMeta};
    use wam_core::model::adapt::AdaptConfig;
    use wam_core::model::candle_core::{Device, Tensor};
    use wam_core::model::ttt::FastWeights;
    use wam_core::sim::world::Image;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let v: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let w1 = Tensor::from_vec(v, (1, 1, n / 4, 4), &Device::Cpu).unwrap();
    let meta = MemoryMeta {
        name: String::new(),
        task: task.into(),
        instruction: format!("do {task}"),
        variant: Some("left".into()),
        model_fingerprint: fp.into(),
        ttt: AdaptConfig { steps: 1, eta: 0.01, lambda: 0.04, seed, vg_weight: 1.0 },
        loss_before: Some(1.0 + seed as f64),
        loss_after: Some(0.5 + seed as f64),
        sources: vec![],
        created: 1_000 + seed,
        notes: String::new(),
        tags: vec![],
        lineage: vec![],
    };
    let thumb = Image { width: 4, height: 2, rgb: (0..24).collect() };
    Memory { fast: vec![FastWeights { w1, w2: None }], meta, thumbnail: Some(thumb) }
}
