//! `wam render`, `wam demo`, `wam tasks`: look at the simulated world.

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use wam_core::sim::expert::{self, Episode, RecordOptions};
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task, World};
use wam_core::video;

/// Which scene: task, variant, setting, embodiment, seed, resolution.
#[derive(Args, Debug, Clone)]
pub struct SceneArgs {
    /// Task (see `wam tasks`).
    #[arg(long, default_value = "transfer-bottle")]
    pub task: Task,
    /// Variant, by name or index (see `wam tasks`).
    #[arg(long, default_value = "0")]
    pub variant: String,
    /// Setting: orig (cubicle) or new (household).
    #[arg(long, default_value = "orig")]
    pub setting: Setting,
    /// Embodiment on camera: robot or human.
    #[arg(long, default_value = "robot")]
    pub embodiment: Embodiment,
    /// Scene seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Camera resolution (square).
    #[arg(long, default_value_t = wam_core::sim::DEFAULT_RESOLUTION)]
    pub resolution: u32,
}

impl SceneArgs {
    fn spec(&self) -> SceneSpec {
        SceneSpec { task: self.task, setting: self.setting, embodiment: self.embodiment, seed: self.seed, resolution: self.resolution }
    }
    fn variant(&self) -> Result<usize> {
        Ok(self.task.variant(&self.variant)?)
    }
}

/// Render one camera frame of a scene to a PNG.
///
/// Example: `wam render --task stamp-paper --setting new --embodiment human --out frame.png`
#[derive(Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// Render after this many expert steps (0: the initial scene).
    #[arg(long, default_value_t = 0)]
    step: usize,
    /// Output PNG.
    #[arg(long, default_value = "frame.png")]
    out: PathBuf,
    /// Also print the frame in the terminal (half blocks, 24-bit colour).
    #[arg(long)]
    show: bool,
}

pub fn render(a: RenderArgs) -> Result<()> {
    let img = if a.step == 0 {
        World::new(a.scene.spec())?.render()?
    } else {
        let ep = run_expert(&a.scene, RecordOptions { render: true, max_steps: a.step + 1, action_noise: 0.0 })?;
        ep.steps.last().and_then(|s| s.image.clone()).context("the episode recorded no frame")?
    };
    video::write_png(&a.out, &img)?;
    if a.show {
        print!("{}", wam_ui::halfblocks(&img, 64));
    }
    println!("wrote {} ({}×{})", a.out.display(), img.width, img.height);
    Ok(())
}

fn run_expert(s: &SceneArgs, opts: RecordOptions) -> Result<Episode> {
    let v = s.variant()?;
    Ok(match s.embodiment {
        Embodiment::Robot => expert::robot_episode(s.spec(), v, opts)?,
        Embodiment::Human => expert::human_episode(s.spec(), v, s.seed, opts)?,
    })
}

/// Run a scripted expert (robot or human) and save its episode as a video.
///
/// Example: `wam demo --task deliver-drink --variant right --setting new --out rollout.mp4`
#[derive(Args, Debug)]
pub struct DemoArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// Output mp4.
    #[arg(long, default_value = "rollout.mp4")]
    out: PathBuf,
    /// Also print the rubric's milestones as JSON.
    #[arg(long)]
    json: bool,
    /// Also write a contact sheet: 8 evenly spaced frames in one PNG.
    #[arg(long)]
    sheet: Option<PathBuf>,
}

pub fn demo(a: DemoArgs) -> Result<()> {
    let ep = run_expert(&a.scene, RecordOptions::default())?;
    let frames: Vec<_> = ep.steps.iter().filter_map(|s| s.image.clone()).collect();
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    video::encode(&a.out, &frames, wam_core::sim::CONTROL_HZ as f64)?;
    println!(
        "{} {} / {} / {} / seed {}: {} steps, progress {:.2}",
        a.scene.embodiment,
        a.scene.task,
        a.scene.task.variants()[ep.variant],
        a.scene.setting,
        a.scene.seed,
        ep.steps.len(),
        ep.score.progress
    );
    for m in &ep.score.milestones {
        let at = m.reached_at.map(|t| format!("step {t}")).unwrap_or_else(|| "not reached".into());
        println!("  [{}] {:.2}  {:<60} {at}", if m.reached_at.is_some() { "x" } else { " " }, m.weight, m.name);
    }
    if let Some(sheet) = &a.sheet {
        let picks: Vec<_> = (0..8).map(|i| frames[i * (frames.len() - 1) / 7].clone()).collect();
        video::write_png(sheet, &video::montage(&picks, 4)?)?;
        println!("wrote {}", sheet.display());
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&ep.score)?);
    }
    println!("wrote {}", a.out.display());
    Ok(())
}

pub fn tasks() -> Result<()> {
    for t in Task::ALL {
        println!("{t}\n  instruction: {}\n  variants:    {}", t.instruction(), t.variants().join(", "));
    }
    Ok(())
}

/// Render a gallery: one row per task, columns robot/orig, robot/new, human/new, each frame taken
/// part-way through the scripted expert's episode.
///
/// Example: `wam gallery --out docs/scenes.png`
#[derive(Args, Debug)]
pub struct GalleryArgs {
    /// Output PNG.
    #[arg(long, default_value = "scenes.png")]
    out: PathBuf,
    /// Resolution of each frame.
    #[arg(long, default_value_t = 128)]
    resolution: u32,
    /// Scene seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where in the episode to take the frame (0 = start, 1 = end).
    #[arg(long, default_value_t = 0.4)]
    at: f64,
}

pub fn gallery(a: GalleryArgs) -> Result<()> {
    let mut frames = Vec::new();
    for task in Task::ALL {
        for (setting, embodiment) in [(Setting::Orig, Embodiment::Robot), (Setting::New, Embodiment::Robot), (Setting::New, Embodiment::Human)] {
            let s = SceneArgs { task, variant: "0".into(), setting, embodiment, seed: a.seed, resolution: a.resolution };
            let ep = run_expert(&s, RecordOptions::default())?;
            let k = ((ep.steps.len() - 1) as f64 * a.at.clamp(0.0, 1.0)).round() as usize;
            frames.push(ep.steps[k].image.clone().context("no frame")?);
        }
    }
    video::write_png(&a.out, &video::montage(&frames, 3)?)?;
    println!("wrote {}: rows {}, columns robot/orig, robot/new, human/new", a.out.display(), Task::ALL.map(|t| t.name()).join(", "));
    Ok(())
}
