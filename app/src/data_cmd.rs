//! `wam datagen` and `wam data inspect`: make and look at datasets.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use wam_core::data::lerobot::Dataset;
use wam_core::data::paired::{self, DatagenConfig, PairedDataset};
use wam_core::sim::{Setting, Task};

/// Generate a paired robot + human dataset in the LeRobot v3.0 layout.
///
/// Writes OUT/robot and OUT/human (LeRobot v3.0 datasets; human episodes have no `action`),
/// OUT/pairs.json (robot episode → human episodes of the same task and variant) and
/// OUT/manifest.json.
///
/// Example: `wam datagen --tasks all --settings orig,new --episodes 4 --out data/paired`
#[derive(Args, Debug)]
pub struct DatagenArgs {
    /// Tasks, comma-separated, or `all`.
    #[arg(long, default_value = "all")]
    tasks: String,
    /// Variant names to keep, comma-separated, or `all`.
    #[arg(long, default_value = "all")]
    variants: String,
    /// Settings, comma-separated: orig, new.
    #[arg(long, default_value = "orig,new")]
    settings: String,
    /// Episode pairs per task × variant × setting.
    #[arg(long, default_value_t = 4)]
    episodes: usize,
    /// First scene seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Camera resolution (square).
    #[arg(long, default_value_t = wam_core::sim::DEFAULT_RESOLUTION)]
    resolution: u32,
    /// Noise on the robot expert's executed motion, σ as a fraction of the step limits
    /// (3 cm, 0.25 rad), while the recorded actions stay the expert's: the episodes then show
    /// how the expert recovers from small errors (DART). Only episodes the expert still
    /// completes are kept. 0: clean demonstrations.
    #[arg(long, default_value_t = 0.0)]
    action_noise: f64,
    /// Store the frames losslessly (FFV1 in .mkv, about 13× larger) instead of as H.264 .mp4,
    /// so that training sees the frames the simulator renders at rollout.
    #[arg(long)]
    lossless: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    workers: Option<usize>,
    /// Output folder (must not exist or be empty).
    #[arg(long)]
    out: PathBuf,
}

/// Parses a comma-separated list, `all` giving every value.
pub fn parse_list<T>(s: &str, all: &[T]) -> Result<Vec<T>>
where
    T: std::str::FromStr + Clone,
    T::Err: std::error::Error + Send + Sync + 'static,
{
    if s == "all" {
        return Ok(all.to_vec());
    }
    s.split(',').map(|x| x.trim()).filter(|x| !x.is_empty()).map(|x| Ok(x.parse::<T>()?)).collect()
}

pub fn datagen(a: DatagenArgs) -> Result<()> {
    if !(a.action_noise.is_finite() && (0.0..=2.0).contains(&a.action_noise)) {
        anyhow::bail!("--action-noise wants a σ between 0 and 2 (a fraction of the step limits), got {}", a.action_noise);
    }
    let cfg = DatagenConfig {
        tasks: parse_list(&a.tasks, &Task::ALL)?,
        variants: if a.variants == "all" { Vec::new() } else { a.variants.split(',').map(|s| s.trim().to_string()).collect() },
        settings: parse_list(&a.settings, &Setting::ALL)?,
        episodes: a.episodes,
        seed: a.seed,
        resolution: a.resolution,
        action_noise: a.action_noise,
        lossless: a.lossless,
        workers: a.workers.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)),
    };
    let bar = ProgressBar::new(0);
    bar.set_style(ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} pairs  {elapsed_precise} elapsed, ETA {eta}").unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> "));
    bar.set_message("datagen");
    let cancel = AtomicBool::new(false);
    let m = paired::generate(
        &cfg,
        &a.out,
        &mut |p| {
            bar.set_length(p.total as u64);
            bar.set_position(p.done as u64);
        },
        &cancel,
    )
    .with_context(|| format!("generating {}", a.out.display()))?;
    bar.finish_and_clear();
    println!(
        "wrote {}: {} robot and {} human episodes in {:.1} s ({:.1} pairs/min; {} scene seeds skipped where an expert failed)",
        a.out.display(),
        m.robot_episodes,
        m.human_episodes,
        m.seconds,
        m.robot_episodes as f64 / m.seconds * 60.0,
        m.skipped_seeds
    );
    Ok(())
}

#[derive(Subcommand)]
pub enum DataCommand {
    /// Summarise a dataset: episodes per task/variant/setting/embodiment, frames, fps.
    ///
    /// DIR is a paired dataset (from `wam datagen`) or a single LeRobot v3.0 dataset.
    Inspect {
        /// The dataset folder.
        dir: PathBuf,
        /// Print the summary as JSON.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(c: DataCommand) -> Result<()> {
    match c {
        DataCommand::Inspect { dir, json } => inspect(&dir, json),
    }
}

fn inspect(dir: &Path, json: bool) -> Result<()> {
    let sets: Vec<(String, Dataset, Option<usize>)> = if dir.join("pairs.json").exists() {
        let p = PairedDataset::open(dir)?;
        let n = p.pairs.len();
        vec![("robot".into(), p.robot, Some(n)), ("human".into(), p.human, None)]
    } else {
        vec![(dir.display().to_string(), Dataset::open(dir)?, None)]
    };
    if json {
        let v: Vec<_> = sets
            .iter()
            .map(|(name, ds, _)| {
                serde_json::json!({"name": name, "fps": ds.info.fps, "episodes": ds.info.total_episodes,
                 "frames": ds.info.total_frames, "has_action": ds.info.has_action(), "rows": paired::summarize(ds)})
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    for (name, ds, pairs) in &sets {
        println!(
            "{name}: LeRobot {} · {} episodes · {} frames · {} fps · {} · features: {}",
            ds.info.codebase_version,
            ds.info.total_episodes,
            ds.info.total_frames,
            ds.info.fps,
            if ds.info.has_action() { "with actions" } else { "no actions (human video)" },
            ds.info.features.keys().cloned().collect::<Vec<_>>().join(", ")
        );
        if let Some(n) = pairs {
            println!("  pairs: {n} robot episodes linked to human episodes of the same task and variant");
        }
        println!("  {:<16} {:<11} {:<7} {:<10} {:>8} {:>8} {:>10}", "task", "variant", "setting", "embodiment", "episodes", "frames", "mean len");
        for r in paired::summarize(ds) {
            println!("  {:<16} {:<11} {:<7} {:<10} {:>8} {:>8} {:>10.1}", r.task, r.variant, r.setting, r.embodiment, r.episodes, r.frames, r.frames as f64 / r.episodes.max(1) as f64);
        }
    }
    Ok(())
}
