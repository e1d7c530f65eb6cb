//! `wam bench`: speed on this machine (benchmarks measure; tests never assert a time).

use anyhow::{Context, Result};
use clap::Subcommand;
use std::sync::atomic::AtomicBool;
use std::time::Instant;
use wam_core::data::paired::{self, DatagenConfig};
use wam_core::sim::world::ACTION_DIM;
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task, World, DEFAULT_RESOLUTION, SUBSTEPS};

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Simulator steps/s, rendered frames/s at the default resolution, datagen episodes/minute.
    ///
    /// Example: `wam bench sim --json`
    Sim {
        /// Control steps to time (each is 50 physics steps plus IK).
        #[arg(long, default_value_t = 300)]
        steps: usize,
        /// Frames to render.
        #[arg(long, default_value_t = 500)]
        frames: usize,
        /// Robot+human episode pairs to generate for the datagen figure.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Model speed, measured on the paths that run: the training step (forward + backward) and
    /// the meta-training step (first-order and exact second order) at a batch, and at test time
    /// (the frozen model, as the workstation loads it) adaptation of a 10-second video (16
    /// clips, N = 1), a policy step with its imagined frames decoded, and the 16-frame preview.
    /// Each with the FLOPs of its matmuls and the GFLOP/s reached. Uses a fresh cpu-small model
    /// unless --model is given.
    ///
    /// Example: `wam bench model --model assets/wam.safetensors --json`, or
    /// `wam bench model --compare /path/to/older/wam` for the speed-up over another build.
    Model {
        /// A WAM checkpoint (default: fresh cpu-small weights).
        #[arg(long)]
        model: Option<std::path::PathBuf>,
        /// The autoencoder for the policy step and the preview.
        #[arg(long, default_value = "assets/ae.safetensors")]
        ae: std::path::PathBuf,
        /// Batch size of the training figures.
        #[arg(long, default_value_t = 16)]
        batch: usize,
        /// Repetitions of each measurement (the best is reported).
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Print JSON (keys `policy_step_ms`, `adapt_10s_ms`, `preview_16_ms`,
        /// `train_step_b16_ms`, `meta_step_exact_b16_ms`, `train_step_b16_gflops`, …).
        #[arg(long)]
        json: bool,
        /// Another `wam` binary: run its bench and ours in alternation and print the ratios.
        #[arg(long)]
        compare: Option<std::path::PathBuf>,
        /// With --compare: how many times to alternate the two builds (each figure is the best
        /// over the rounds; more rounds on a machine whose load drifts).
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..))]
        rounds: u32,
        /// (internal) Only the exact meta-training step.
        #[arg(long, hide = true)]
        only_exact: bool,
    },
    /// Success rate of the scripted experts (rubric progress 1.0) over many scene seeds, per
    /// task × setting × embodiment, every variant.
    ///
    /// Example: `wam bench experts --seeds 20`
    Experts {
        /// Scene seeds per task × variant × setting.
        #[arg(long, default_value_t = 20)]
        seeds: u64,
        /// First seed.
        #[arg(long, default_value_t = 100)]
        first: u64,
    },
}

pub fn run(c: BenchCommand) -> Result<()> {
    match c {
        BenchCommand::Sim { steps, frames, episodes, json } => sim(steps, frames, episodes, json),
        BenchCommand::Experts { seeds, first } => experts(first, seeds),
        BenchCommand::Model { model, ae, batch, reps, json, compare, rounds, only_exact } => {
            wam_core::model::on_compute_pool(|| crate::bench_model::run(crate::bench_model::ModelBench { model, ae, batch, reps, json, compare, rounds: rounds as usize, only_exact }))
        }
    }
}

fn sim(steps: usize, frames: usize, episodes: usize, json: bool) -> Result<()> {
    let spec = SceneSpec::new(Task::TransferBottle, Setting::New, Embodiment::Robot, 0);
    let mut w = World::new(spec)?;
    // A slow sway keeps IK and contacts busy, like a rollout does.
    let t0 = Instant::now();
    for i in 0..steps {
        let mut a = [0.0; ACTION_DIM];
        let s = if (i / 20) % 2 == 0 { 0.01 } else { -0.01 };
        a[0] = s;
        a[6] = s;
        w.step_robot(&a);
    }
    let ctrl_s = t0.elapsed().as_secs_f64();
    w.render()?; // the first frame creates the GL context; not timed
    let t1 = Instant::now();
    for _ in 0..frames {
        w.render()?;
    }
    let render_s = t1.elapsed().as_secs_f64();

    let dir = std::env::temp_dir().join(format!("wam-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let workers = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let tasks: Vec<Task> = Task::ALL.iter().copied().cycle().take(episodes.max(1)).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    let per = episodes.max(1).div_ceil(tasks.iter().map(|t| t.variants().len()).sum::<usize>());
    let cfg = DatagenConfig { tasks, variants: vec![], settings: vec![Setting::Orig], episodes: per, seed: 1000, resolution: DEFAULT_RESOLUTION, action_noise: 0.0, lossless: false, workers };
    let m = paired::generate(&cfg, &dir, &mut |_| {}, &AtomicBool::new(false)).context("datagen benchmark")?;
    let _ = std::fs::remove_dir_all(&dir);

    let physics = (steps * SUBSTEPS) as f64 / ctrl_s;
    let control = steps as f64 / ctrl_s;
    let fps = frames as f64 / render_s;
    let pairs_min = m.robot_episodes as f64 / m.seconds * 60.0;
    if json {
        println!(
            "{}",
            serde_json::json!({"physics_steps_per_s": physics, "control_steps_per_s": control,
                "render_fps": fps, "resolution": DEFAULT_RESOLUTION, "datagen_pairs_per_min": pairs_min,
                "datagen_episodes_per_min": 2.0 * pairs_min, "workers": workers, "pairs": m.robot_episodes})
        );
    } else {
        println!("scene: transfer-bottle / new / robot");
        println!("  physics steps/s         {physics:>10.0}   (dt 2 ms)");
        println!("  control steps/s         {control:>10.1}   ({SUBSTEPS} physics steps + IK each)");
        println!("  rendered frames/s       {fps:>10.0}   ({DEFAULT_RESOLUTION}×{DEFAULT_RESOLUTION}, EGL)");
        println!("  datagen episodes/min    {:>10.0}   ({} robot + {} human episodes, rendered and encoded, {workers} workers)", 2.0 * pairs_min, m.robot_episodes, m.human_episodes);
    }
    Ok(())
}

fn experts(first: u64, seeds: u64) -> Result<()> {
    use wam_core::sim::expert::{human_episode, robot_episode, RecordOptions};
    let o = RecordOptions { render: false, max_steps: 400, action_noise: 0.0 };
    let t0 = Instant::now();
    println!("{:<16} {:<7} {:>14} {:>14}", "task", "setting", "robot", "human");
    let (mut all, mut n) = (0usize, 0usize);
    for task in Task::ALL {
        for setting in Setting::ALL {
            let (mut r, mut h, mut k) = (0, 0, 0);
            for seed in first..first + seeds {
                for v in 0..task.variants().len() {
                    let spec = SceneSpec::new(task, setting, Embodiment::Robot, seed);
                    r += (robot_episode(spec, v, o)?.score.progress >= 1.0) as usize;
                    let hs = SceneSpec { embodiment: Embodiment::Human, ..spec };
                    h += (human_episode(hs, v, seed, o)?.score.progress >= 1.0) as usize;
                    k += 1;
                }
            }
            all += r + h;
            n += 2 * k;
            let pct = |x: usize| format!("{x}/{k} ({:.0} %)", 100.0 * x as f64 / k as f64);
            println!("{:<16} {:<7} {:>14} {:>14}", task.name(), setting.name(), pct(r), pct(h));
        }
    }
    println!("all: {all}/{n} episodes reached progress 1.0 ({:.1} s)", t0.elapsed().as_secs_f64());
    Ok(())
}
