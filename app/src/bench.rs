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
    /// Model speed: forward and forward+backward per batch, test-time adaptation of a 10-second
    /// video, a policy step (action chunk + imagined frames) and the control rate it allows, a
    /// 16-frame preview, and the GFLOP/s of the main matmul shape. Uses a fresh cpu-small model
    /// unless --model is given.
    ///
    /// Example: `wam bench model`
    Model {
        /// A WAM checkpoint (default: fresh cpu-small weights).
        #[arg(long)]
        model: Option<std::path::PathBuf>,
        /// Batch size.
        #[arg(long, default_value_t = 16)]
        batch: usize,
        /// Repetitions of each measurement.
        #[arg(long, default_value_t = 3)]
        reps: usize,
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
        BenchCommand::Model { model, batch, reps } => model_bench(model, batch, reps),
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
    let cfg = DatagenConfig { tasks, variants: vec![], settings: vec![Setting::Orig], episodes: per, seed: 1000, resolution: DEFAULT_RESOLUTION, workers };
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
        println!(
            "  datagen episodes/min    {:>10.0}   ({} robot + {} human episodes, rendered and encoded, {workers} workers)",
            2.0 * pairs_min,
            m.robot_episodes,
            m.human_episodes
        );
    }
    Ok(())
}

fn experts(first: u64, seeds: u64) -> Result<()> {
    use wam_core::sim::expert::{human_episode, robot_episode, RecordOptions};
    let o = RecordOptions { render: false, max_steps: 400 };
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

fn model_bench(path: Option<std::path::PathBuf>, batch: usize, reps: usize) -> Result<()> {
    use rand::SeedableRng;
    use wam_core::model::adapt::{adapt, AdaptConfig};
    use wam_core::model::candle_core::{Device, Tensor};
    use wam_core::model::stages::TrainedWam;
    use wam_core::model::wam::{flow_loss, randn, sample, FlowBatch, Mode, WamConfig};
    let dev = Device::Cpu;
    let m = match &path {
        Some(p) => TrainedWam::load(p, &dev)?,
        None => TrainedWam::new(WamConfig::cpu_small(), &dev, 0, "")?,
    };
    let w = &m.wam;
    let c = w.cfg.clone();
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let video = randn(&[batch, c.video_tokens(), c.token_dim()], &mut r, &dev)?;
    let state = randn(&[batch, c.state_dim], &mut r, &dev)?;
    let actions = randn(&[batch, c.chunk, c.action_dim], &mut r, &dev)?;
    let goal = Tensor::new(vec![0u32; batch].as_slice(), &dev)?;
    let fb = FlowBatch { video: &video, state: Some(&state), actions: Some(&actions), goal: &goal, context: None };
    let time = |f: &mut dyn FnMut() -> Result<()>| -> Result<f64> {
        f()?; // warm up
        let t0 = Instant::now();
        for _ in 0..reps.max(1) {
            f()?;
        }
        Ok(t0.elapsed().as_secs_f64() / reps.max(1) as f64)
    };
    let params: usize = m.varmap.all_vars().iter().map(|v| v.elem_count()).sum();
    println!("model: {} parameters, D {}, {} blocks, {} video + {} action tokens, TTT on blocks {:?}", params, c.dim, c.blocks, c.video_tokens(), c.chunk + 1, w.ttt_blocks());
    let fwd = time(&mut || {
        flow_loss(w, &fb, Mode::Policy, None, &mut r)?;
        Ok(())
    })?;
    let bwd = time(&mut || {
        let (a, b) = flow_loss(w, &fb, Mode::Policy, None, &mut r)?;
        let l = (a + b.ok_or_else(|| anyhow::anyhow!("no action loss"))?)?;
        l.backward()?;
        Ok(())
    })?;
    println!("  forward, batch {batch}:                {:>8.1} ms", fwd * 1e3);
    println!("  forward + backward, batch {batch}:     {:>8.1} ms", bwd * 1e3);
    // A 10-second human video at 10 fps, cut into clips as `wam adapt` does (stride 4).
    let clips = (100usize - 4 * c.future_frames - (c.context_frames - 1) * 4) / 4 + 1;
    let vids = randn(&[clips.min(16), c.video_tokens(), c.token_dim()], &mut r, &dev)?;
    let g = Tensor::new(vec![0u32; clips.min(16)].as_slice(), &dev)?;
    let ad = time(&mut || {
        adapt(w, &vids, &g, &AdaptConfig { steps: 1, eta: 0.01, lambda: 0.04, seed: 0 }, None, &mut |_| {}, &AtomicBool::new(false))?;
        Ok(())
    })?;
    println!("  adaptation, 10 s video ({} clips), N = 1: {:>8.1} ms", clips.min(16), ad * 1e3);
    let ctx = video.narrow(0, 0, 1)?.narrow(1, 0, c.context_frames * c.tokens_per_frame())?;
    let st1 = state.narrow(0, 0, 1)?;
    let g1 = Tensor::new(&[0u32], &dev)?;
    let fast = w.init_fast(1)?;
    let pol = time(&mut || {
        sample(w, &ctx, None, Some(&st1), &g1, Mode::Policy, Some(&fast), 8, &mut r)?;
        Ok(())
    })?;
    println!(
        "  policy step (8 Euler steps):          {:>8.1} ms → {:.1} chunks/s; executing 4 of {} actions a chunk allows {:.0} Hz control",
        pol * 1e3,
        1.0 / pol,
        c.chunk,
        4.0 / pol
    );
    // Cost as demonstrations accumulate (the paper's argument): a TTT memory stays the same
    // size and only adaptation grows; an in-context model's context, and every policy step,
    // grows with the videos.
    let per_video = if c.icl_clips > 0 { format!("{} clips each in context", c.icl_clips) } else { "16 clips each adapted on".into() };
    println!("  demos | adaptation ms | memory KiB | policy step ms   (10 s videos, {per_video})");
    for n in [1usize, 2, 4, 8] {
        if c.icl_clips > 0 {
            let human = randn(&[1, n * c.icl_clips * c.video_tokens(), c.token_dim()], &mut r, &dev)?;
            let p = time(&mut || {
                sample(w, &ctx, Some(&human), Some(&st1), &g1, Mode::Policy, None, 8, &mut r)?;
                Ok(())
            })?;
            let kib = c.context_bytes(n * c.icl_clips * c.video_tokens()) as f64 / 1024.0;
            println!("  {n:>5} | {:>13} | {kib:>10.0} | {:>14.1}", "-", p * 1e3);
        } else if !w.ttt_blocks().is_empty() {
            let vids = randn(&[16 * n, c.video_tokens(), c.token_dim()], &mut r, &dev)?;
            let g = Tensor::new(vec![0u32; 16 * n].as_slice(), &dev)?;
            let mut mem = Vec::new();
            let ad = time(&mut || {
                mem = adapt(w, &vids, &g, &AdaptConfig { steps: 1, eta: 0.01, lambda: 0.04, seed: 0 }, None, &mut |_| {}, &AtomicBool::new(false))?.0;
                Ok(())
            })?;
            let kib = mem.iter().map(|f| f.bytes()).sum::<usize>() as f64 / 1024.0;
            let p = time(&mut || {
                sample(w, &ctx, None, Some(&st1), &g1, Mode::Policy, Some(&mem), 8, &mut r)?;
                Ok(())
            })?;
            println!("  {n:>5} | {:>13.1} | {kib:>10.0} | {:>14.1}", ad * 1e3, p * 1e3);
        }
    }
    let calls = 16usize.div_ceil(c.future_frames);
    println!("  imagined preview, 16 frames:          {:>8.1} ms ({calls} policy calls)", pol * calls as f64 * 1e3);
    // The main matmul shape: all tokens of a batch through an MLP's first layer.
    let rows = batch * (c.video_tokens() + c.chunk + 1);
    let a = randn(&[rows, c.dim], &mut r, &dev)?;
    let b = randn(&[c.dim, c.mlp_ratio * c.dim], &mut r, &dev)?;
    let mm = time(&mut || {
        for _ in 0..10 {
            a.matmul(&b)?;
        }
        Ok(())
    })? / 10.0;
    let flops = 2.0 * rows as f64 * c.dim as f64 * (c.mlp_ratio * c.dim) as f64;
    println!("  matmul {rows}×{}×{}:              {:>8.3} ms = {:.1} GFLOP/s (this CPU: ~60–85 GFLOP/s peak for candle, NOTES-sim.md)", c.dim, c.mlp_ratio * c.dim, mm * 1e3, flops / mm / 1e9);
    Ok(())
}
