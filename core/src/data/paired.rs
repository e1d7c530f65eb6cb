//! The paired robot/human dataset that meta-training reads (paper §3.2, algorithm 1): two
//! LeRobot datasets side by side — `robot/` (with actions) and `human/` (without) — and
//! `pairs.json`, which links every robot episode to the human episodes of the same task and
//! variant (the one recorded in the same scene first). `wam datagen` writes it with the
//! scripted experts; `manifest.json` records how.

use super::lerobot::{Dataset, DatasetSpec, DatasetWriter, EpisodeInfo, EpisodeRecord};
use super::DataError;
use crate::sim::expert::{self, Episode, RecordOptions};
use crate::sim::world::{ACTION_DIM, AXIS_NAMES, STATE_DIM};
use crate::sim::{Embodiment, SceneSpec, Setting, Task, CONTROL_HZ};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};

/// A robot episode and its human counterparts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pair {
    /// Robot episode index in `robot/`.
    pub robot: usize,
    /// Human episode indices in `human/` of the same task and variant; the first is the one
    /// recorded in the same scene.
    pub human: Vec<usize>,
    /// Task name.
    pub task: String,
    /// Variant name.
    pub variant: String,
    /// Setting name.
    pub setting: String,
}

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatagenConfig {
    /// Tasks.
    pub tasks: Vec<Task>,
    /// Variant names to keep (each must belong to at least one task); empty: all variants.
    pub variants: Vec<String>,
    /// Settings.
    pub settings: Vec<Setting>,
    /// Successful robot episodes (each with its human episode) per task × variant × setting.
    pub episodes: usize,
    /// First scene seed; episode k of a combination uses scene seed `seed + k` (skipping seeds
    /// where an expert fails), so different variants share scenes.
    pub seed: u64,
    /// Camera resolution.
    pub resolution: u32,
    /// Noise on the robot expert's executed motion (see [`RecordOptions::action_noise`]).
    #[serde(default)]
    pub action_noise: f64,
    /// Store the frames losslessly ([`DatasetSpec::lossless`]).
    #[serde(default)]
    pub lossless: bool,
    /// Worker threads.
    pub workers: usize,
}

/// What was generated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The configuration.
    pub config: DatagenConfig,
    /// Robot episodes written.
    pub robot_episodes: usize,
    /// Human episodes written.
    pub human_episodes: usize,
    /// Scene seeds skipped because an expert did not reach progress 1.0.
    pub skipped_seeds: usize,
    /// Wall time in seconds.
    pub seconds: f64,
}

/// A paired dataset opened for reading.
#[derive(Debug, Clone)]
pub struct PairedDataset {
    /// Its folder.
    pub root: PathBuf,
    /// The robot episodes.
    pub robot: Dataset,
    /// The human episodes.
    pub human: Dataset,
    /// The pairing index.
    pub pairs: Vec<Pair>,
}

impl PairedDataset {
    /// Opens `root/robot`, `root/human` and `root/pairs.json`, and checks the pairing.
    pub fn open(root: &Path) -> Result<PairedDataset, DataError> {
        let robot = Dataset::open(&root.join("robot"))?;
        let human = Dataset::open(&root.join("human"))?;
        if !robot.info.has_action() {
            return Err(DataError::Invalid(root.join("robot"), "the robot dataset has no action feature".into()));
        }
        if human.info.has_action() {
            return Err(DataError::Invalid(root.join("human"), "human episodes must not carry actions".into()));
        }
        let ppath = root.join("pairs.json");
        let text = std::fs::read_to_string(&ppath).map_err(|e| DataError::Missing(ppath.clone(), e.to_string()))?;
        let pairs: Vec<Pair> = serde_json::from_str(&text).map_err(|e| DataError::Invalid(ppath.clone(), e.to_string()))?;
        for p in &pairs {
            if p.robot >= robot.episodes.len() || p.human.iter().any(|h| *h >= human.episodes.len()) {
                return Err(DataError::Invalid(ppath.clone(), format!("pair of robot episode {} names an episode that does not exist", p.robot)));
            }
        }
        Ok(PairedDataset { root: root.into(), robot, human, pairs })
    }
}

fn spec_for(emb: Embodiment, res: u32, lossless: bool) -> DatasetSpec {
    DatasetSpec {
        fps: CONTROL_HZ,
        robot_type: match emb {
            Embodiment::Robot => "wam_bimanual_5dof".into(),
            Embodiment::Human => "human_hands".into(),
        },
        state_dim: STATE_DIM,
        state_names: AXIS_NAMES.iter().map(|s| s.to_string()).collect(),
        action_dim: match emb {
            Embodiment::Robot => Some(ACTION_DIM),
            Embodiment::Human => None,
        },
        image_size: (res, res),
        lossless,
    }
}

/// Writes robot episodes, each with its human counterpart, as a paired dataset: `robot/`,
/// `human/` and `pairs.json`, which pairs every robot episode with the human episodes of its
/// task and variant, the one added with it first.
pub struct PairedWriter {
    root: PathBuf,
    robot: DatasetWriter,
    human: DatasetWriter,
    added: Vec<(usize, usize, Task, usize, Setting)>,
}

impl PairedWriter {
    /// Starts a dataset in `out`, which must not exist or be empty.
    pub fn create(out: &Path, resolution: u32, lossless: bool) -> Result<PairedWriter, DataError> {
        if out.exists() && std::fs::read_dir(out).map_err(|e| DataError::Io(out.into(), e))?.next().is_some() {
            return Err(DataError::Exists(out.into()));
        }
        let robot = DatasetWriter::create(&out.join("robot"), spec_for(Embodiment::Robot, resolution, lossless))?;
        let human = DatasetWriter::create(&out.join("human"), spec_for(Embodiment::Human, resolution, lossless))?;
        Ok(PairedWriter { root: out.into(), robot, human, added: Vec::new() })
    }

    /// Adds a robot episode and the human episode of the same task and variant.
    pub fn add(&mut self, robot: &Episode, human: &Episode) -> Result<(), DataError> {
        if (robot.spec.task, robot.variant) != (human.spec.task, human.variant) {
            return Err(DataError::Invalid(self.root.clone(), "a robot episode is paired with a human episode of another task or variant".into()));
        }
        let ri = self.robot.add(&record_of(robot)?)?;
        let hi = self.human.add(&record_of(human)?)?;
        self.added.push((ri, hi, robot.spec.task, robot.variant, robot.spec.setting));
        Ok(())
    }

    /// Pairs written so far.
    pub fn len(&self) -> usize {
        self.added.len()
    }

    /// Whether nothing was written.
    pub fn is_empty(&self) -> bool {
        self.added.is_empty()
    }

    /// Finishes both datasets and writes `pairs.json`.
    pub fn finish(self) -> Result<Vec<Pair>, DataError> {
        self.robot.finish()?;
        self.human.finish()?;
        let mut by_tv: HashMap<(Task, usize), Vec<usize>> = HashMap::new();
        for (_, hi, task, variant, _) in &self.added {
            by_tv.entry((*task, *variant)).or_default().push(*hi);
        }
        let pairs: Vec<Pair> = self
            .added
            .iter()
            .map(|(ri, hi, task, variant, setting)| {
                let mut human = vec![*hi];
                human.extend(by_tv[&(*task, *variant)].iter().copied().filter(|h| h != hi));
                Pair { robot: *ri, human, task: task.name().into(), variant: task.variants()[*variant].into(), setting: setting.name().into() }
            })
            .collect();
        let ppath = self.root.join("pairs.json");
        std::fs::write(&ppath, serde_json::to_string_pretty(&pairs).unwrap_or_default()).map_err(|e| DataError::Io(ppath, e))?;
        Ok(pairs)
    }
}

/// An expert episode as a dataset record.
pub fn record_of(ep: &Episode) -> Result<EpisodeRecord, DataError> {
    let images = ep.steps.iter().map(|s| s.image.clone()).collect::<Option<Vec<_>>>().ok_or_else(|| DataError::Invalid(PathBuf::new(), "the episode was recorded without images".into()))?;
    let actions = match ep.spec.embodiment {
        Embodiment::Robot => Some(ep.steps.iter().map(|s| s.action.map(|a| a.to_vec()).unwrap_or_else(|| vec![0.0; ACTION_DIM])).collect()),
        Embodiment::Human => None,
    };
    Ok(EpisodeRecord {
        task: ep.spec.task.instruction().to_string(),
        states: ep.steps.iter().map(|s| s.state.to_vec()).collect(),
        actions,
        images,
        info: EpisodeInfo {
            task_name: ep.spec.task.name().into(),
            variant: ep.spec.task.variants()[ep.variant].into(),
            setting: ep.spec.setting.name().into(),
            embodiment: ep.spec.embodiment.name().into(),
            seed: ep.spec.seed,
            progress: ep.score.progress,
            layout_json: serde_json::to_string(&ep.layout).unwrap_or_default(),
        },
    })
}

/// One combination to fill: task × variant × setting.
#[derive(Debug, Clone, Copy)]
struct Job {
    task: Task,
    variant: usize,
    setting: Setting,
    slot: usize,
}

/// Resolves the variant filter into (task, variant index) pairs.
fn combos(cfg: &DatagenConfig) -> Result<Vec<(Task, usize)>, DataError> {
    let mut out = Vec::new();
    let mut used = vec![false; cfg.variants.len()];
    for &t in &cfg.tasks {
        for (vi, name) in t.variants().iter().enumerate() {
            if cfg.variants.is_empty() {
                out.push((t, vi));
            } else if let Some(k) = cfg.variants.iter().position(|v| v == name) {
                used[k] = true;
                out.push((t, vi));
            }
        }
    }
    if let Some(k) = used.iter().position(|u| !u) {
        return Err(DataError::Invalid(PathBuf::from("variants"), format!("variant {:?} belongs to none of the chosen tasks (`wam tasks` lists them)", cfg.variants[k])));
    }
    Ok(out)
}

/// Progress of a generation run, for a progress bar.
#[derive(Debug, Clone, Copy)]
pub struct DatagenProgress {
    /// Robot+human pairs written.
    pub done: usize,
    /// Pairs to write.
    pub total: usize,
}

/// Runs the experts and writes a paired dataset to `out` (which must not exist or be empty).
/// `on_progress` is called after every pair; `cancel` stops the run (nothing is left half written
/// except the output folder, which the caller may remove).
pub fn generate(cfg: &DatagenConfig, out: &Path, on_progress: &mut dyn FnMut(DatagenProgress), cancel: &AtomicBool) -> Result<Manifest, DataError> {
    let start = std::time::Instant::now();
    if cfg.episodes == 0 || cfg.tasks.is_empty() || cfg.settings.is_empty() {
        return Err(DataError::Invalid(out.into(), "nothing to generate: give at least one task, setting and episode".into()));
    }
    if cfg.resolution < 16 || cfg.resolution > 512 {
        return Err(DataError::Invalid(out.into(), "the resolution must be between 16 and 512".into()));
    }
    let mut jobs = Vec::new();
    for (task, variant) in combos(cfg)? {
        for &setting in &cfg.settings {
            for slot in 0..cfg.episodes {
                jobs.push(Job { task, variant, setting, slot });
            }
        }
    }
    let total = jobs.len();
    let mut writer = PairedWriter::create(out, cfg.resolution, cfg.lossless)?;

    // Workers fill jobs in any order; the writer writes them in job order, so the dataset is the
    // same whatever the number of workers.
    let jobs = Arc::new(jobs);
    let next = Arc::new(AtomicUsize::new(0));
    let (tx, rx) = mpsc::channel::<(usize, Result<(Episode, Episode, usize), DataError>)>();
    let workers = cfg.workers.clamp(1, 64);
    let cfg_seed = cfg.seed;
    let res = cfg.resolution;
    let noise = cfg.action_noise;
    let stop = Arc::new(AtomicBool::new(false));
    let mut handles = Vec::new();
    for _ in 0..workers {
        let (jobs, next, tx, stop) = (jobs.clone(), next.clone(), tx.clone(), stop.clone());
        handles.push(std::thread::spawn(move || loop {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(job) = jobs.get(i).copied() else { break };
            let r = run_job(job, cfg_seed, res, jobs.len(), noise);
            if tx.send((i, r)).is_err() {
                break;
            }
        }));
    }
    drop(tx);
    let mut pending: BTreeMap<usize, (Episode, Episode, usize)> = BTreeMap::new();
    let mut written = 0;
    let mut skipped = 0;
    let mut result = Ok(());
    for (i, r) in rx {
        if cancel.load(Ordering::Relaxed) {
            result = Err(DataError::Invalid(out.into(), "cancelled".into()));
            break;
        }
        match r {
            Ok(v) => {
                pending.insert(i, v);
            }
            Err(e) => {
                result = Err(e);
                break;
            }
        }
        while let Some((robot, human, skips)) = pending.remove(&written) {
            writer.add(&robot, &human)?;
            skipped += skips;
            written += 1;
            on_progress(DatagenProgress { done: written, total });
        }
    }
    stop.store(true, Ordering::Relaxed);
    for h in handles {
        let _ = h.join();
    }
    result?;
    writer.finish()?;
    let manifest = Manifest { config: cfg.clone(), robot_episodes: written, human_episodes: written, skipped_seeds: skipped, seconds: start.elapsed().as_secs_f64() };
    let mpath = out.join("manifest.json");
    std::fs::write(&mpath, serde_json::to_string_pretty(&manifest).unwrap_or_default()).map_err(|e| DataError::Io(mpath, e))?;
    Ok(manifest)
}

/// Records the robot and human episode of one job: scene seeds are tried from the job's own
/// range until both experts succeed (at most 20 tries).
fn run_job(job: Job, base: u64, res: u32, stride: usize, action_noise: f64) -> Result<(Episode, Episode, usize), DataError> {
    let opts = RecordOptions { render: true, max_steps: 400, action_noise: 0.0 };
    let robot_opts = RecordOptions { action_noise, ..opts };
    for attempt in 0..20u64 {
        // Slot k tries seeds base + k, base + k + stride, … so that slots never share a seed.
        let seed = base + job.slot as u64 + attempt * stride as u64;
        let r = expert::robot_episode(SceneSpec { task: job.task, setting: job.setting, embodiment: Embodiment::Robot, seed, resolution: res }, job.variant, robot_opts)?;
        if r.score.progress < 1.0 {
            continue;
        }
        let h = expert::human_episode(SceneSpec { task: job.task, setting: job.setting, embodiment: Embodiment::Human, seed, resolution: res }, job.variant, seed, opts)?;
        if h.score.progress < 1.0 {
            continue;
        }
        return Ok((r, h, attempt as usize));
    }
    Err(DataError::Invalid(PathBuf::new(), format!("the experts failed 20 scenes in a row on {} {} {}", job.task, job.task.variants()[job.variant], job.setting)))
}

/// One row of a dataset summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SummaryRow {
    /// Task name.
    pub task: String,
    /// Variant name.
    pub variant: String,
    /// Setting name.
    pub setting: String,
    /// Embodiment name.
    pub embodiment: String,
    /// Episodes.
    pub episodes: usize,
    /// Frames.
    pub frames: usize,
}

/// Episodes and frames per task × variant × setting × embodiment of a dataset written by this
/// project (episodes without scene metadata count under "?").
pub fn summarize(ds: &Dataset) -> Vec<SummaryRow> {
    let mut m: BTreeMap<(String, String, String, String), (usize, usize)> = BTreeMap::new();
    for e in &ds.episodes {
        let k = match &e.info {
            Some(i) => (i.task_name.clone(), i.variant.clone(), i.setting.clone(), i.embodiment.clone()),
            None => ("?".into(), "?".into(), "?".into(), if ds.info.has_action() { "robot" } else { "human" }.into()),
        };
        let v = m.entry(k).or_default();
        v.0 += 1;
        v.1 += e.length;
    }
    m.into_iter().map(|((task, variant, setting, embodiment), (episodes, frames))| SummaryRow { task, variant, setting, embodiment, episodes, frames }).collect()
}
