//! The LeRobot dataset format, v3.0: a folder with
//!
//! ```text
//! meta/info.json                               format version, fps, features, path templates
//! meta/tasks.parquet                           task string ↔ task_index
//! meta/stats.json                              per-feature mean/std/min/max
//! meta/episodes/chunk-000/file-000.parquet     one row per episode: length, where its rows and
//!                                              video frames are, and our scene metadata (wam/*)
//! data/chunk-000/file-000.parquet              one row per frame
//! videos/<camera key>/chunk-000/file-000.mp4   the frames of many episodes, back to back
//! ```
//!
//! Episodes are concatenated into data and video files as LeRobot v3.0 does; an episode finds its
//! rows by `dataset_from_index..dataset_to_index` and its frames by `from_timestamp`.
//! A human episode is an episode of a dataset without an `action` feature. v2.1 datasets
//! (`codebase_version` "v2.1") are recognised and refused with a message saying so.

use super::DataError;
use crate::sim::world::Image;
use crate::video::{self, DecodeOptions, VideoWriter};
use arrow_array::{Array, ArrayRef, FixedSizeListArray, Float32Array, Float64Array, Int64Array, ListArray, RecordBatch, StringArray};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The format version this module writes.
pub const CODEBASE_VERSION: &str = "v3.0";
/// Path template of data files.
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// Path template of video files.
pub const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
/// Path template of lossless video files (FFV1 in Matroska, see [`DatasetSpec::lossless`]).
pub const VIDEO_PATH_LOSSLESS: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mkv";
/// Path of the episodes table (one file: chunk 0, file 0).
pub const EPISODES_PATH: &str = "meta/episodes/chunk-000/file-000.parquet";
/// The camera key of the egocentric camera.
pub const IMAGE_KEY: &str = "observation.images.ego";

fn fill(template: &str, video_key: &str, chunk: usize, file: usize) -> String {
    template.replace("{video_key}", video_key).replace("{chunk_index:03d}", &format!("{chunk:03}")).replace("{file_index:03d}", &format!("{file:03}"))
}

/// What a dataset holds.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    /// Frames per second.
    pub fps: u32,
    /// `robot_type` in info.json.
    pub robot_type: String,
    /// Length of `observation.state`.
    pub state_dim: usize,
    /// Names of the state entries.
    pub state_names: Vec<String>,
    /// Length of `action`, or `None` for a dataset without actions (human video).
    pub action_dim: Option<usize>,
    /// Camera frame size (width, height).
    pub image_size: (u32, u32),
    /// Store the frames losslessly (FFV1, .mkv) instead of as H.264 (.mp4, LeRobot's usual): at
    /// 64×64 H.264 changes pixels by 3.6 of 255 on average (up to ~120 at edges and small
    /// objects' colours), so a policy trained on it sees other frames than the simulator renders.
    pub lossless: bool,
}

impl DatasetSpec {
    /// The path template its videos are written to.
    pub fn video_path(&self) -> &'static str {
        if self.lossless {
            VIDEO_PATH_LOSSLESS
        } else {
            VIDEO_PATH
        }
    }
}

/// Our scene metadata of an episode (extra `wam/*` columns of the episodes table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeInfo {
    /// Task name (`transfer-bottle`).
    pub task_name: String,
    /// Variant name.
    pub variant: String,
    /// Setting name.
    pub setting: String,
    /// Embodiment name.
    pub embodiment: String,
    /// Scene seed.
    pub seed: u64,
    /// Rubric progress of the recorded episode.
    pub progress: f64,
    /// The scene layout as JSON (for the viewer and to rebuild the scene).
    pub layout_json: String,
}

/// One episode to write.
#[derive(Debug, Clone)]
pub struct EpisodeRecord {
    /// The instruction string (the LeRobot task).
    pub task: String,
    /// Per frame state.
    pub states: Vec<Vec<f32>>,
    /// Per frame action (`None` for a dataset without actions).
    pub actions: Option<Vec<Vec<f32>>>,
    /// Per frame camera image.
    pub images: Vec<Image>,
    /// Scene metadata.
    pub info: EpisodeInfo,
}

/// Where an episode lives, as the episodes table says.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// Episode index.
    pub index: usize,
    /// Task strings.
    pub tasks: Vec<String>,
    /// Frames.
    pub length: usize,
    /// First global row.
    pub from_index: usize,
    /// One past the last global row.
    pub to_index: usize,
    /// Data file (chunk, file).
    pub data_file: (usize, usize),
    /// Video file (chunk, file).
    pub video_file: (usize, usize),
    /// Start of the episode in its video file (s).
    pub from_timestamp: f64,
    /// End of the episode in its video file (s).
    pub to_timestamp: f64,
    /// Scene metadata, when the dataset was written by this project.
    pub info: Option<EpisodeInfo>,
}

/// One episode read back.
#[derive(Debug, Clone)]
pub struct EpisodeData {
    /// Where it lives.
    pub meta: EpisodeMeta,
    /// Per frame state.
    pub states: Vec<Vec<f32>>,
    /// Per frame action, when the dataset has actions.
    pub actions: Option<Vec<Vec<f32>>>,
    /// Per frame timestamp within the episode.
    pub timestamps: Vec<f32>,
    /// Per frame index within the episode.
    pub frame_index: Vec<i64>,
}

fn io(p: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |e| DataError::Io(p.to_path_buf(), e)
}
fn pq(p: &Path) -> impl FnOnce(parquet::errors::ParquetError) -> DataError + '_ {
    move |e| DataError::Parquet(p.to_path_buf(), e.to_string())
}
fn ar(p: &Path) -> impl FnOnce(arrow_schema::ArrowError) -> DataError + '_ {
    move |e| DataError::Parquet(p.to_path_buf(), e.to_string())
}

fn vec_field(name: &str, dim: usize) -> Field {
    Field::new(name, DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, false)), dim as i32), false)
}

fn vec_array(rows: &[Vec<f32>], dim: usize, path: &Path) -> Result<ArrayRef, DataError> {
    let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    let values = Arc::new(Float32Array::from(flat));
    let a = FixedSizeListArray::try_new(Arc::new(Field::new("item", DataType::Float32, false)), dim as i32, values, None).map_err(ar(path))?;
    Ok(Arc::new(a))
}

fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<(), DataError> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(io(d))?;
    }
    let f = File::create(path).map_err(io(path))?;
    let mut w = ArrowWriter::try_new(f, batch.schema(), None).map_err(pq(path))?;
    w.write(batch).map_err(pq(path))?;
    w.close().map_err(pq(path))?;
    Ok(())
}

fn read_parquet(path: &Path) -> Result<Vec<RecordBatch>, DataError> {
    let f = File::open(path).map_err(|e| DataError::Missing(path.into(), e.to_string()))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(f).map_err(pq(path))?.build().map_err(pq(path))?;
    reader.collect::<Result<Vec<_>, _>>().map_err(ar(path))
}

/// Writes a LeRobot v3.0 dataset episode by episode; [`DatasetWriter::finish`] writes the tables
/// and metadata. All episodes go into one data file and one video file per camera.
pub struct DatasetWriter {
    root: PathBuf,
    spec: DatasetSpec,
    video: VideoWriter,
    tasks: Vec<String>,
    episodes: Vec<EpisodeMeta>,
    states: Vec<Vec<f32>>,
    actions: Vec<Vec<f32>>,
    timestamps: Vec<f32>,
    frame_index: Vec<i64>,
    episode_index: Vec<i64>,
    task_index: Vec<i64>,
}

impl DatasetWriter {
    /// Creates the dataset folder (which must not exist or be empty).
    pub fn create(root: &Path, spec: DatasetSpec) -> Result<DatasetWriter, DataError> {
        if root.exists() && std::fs::read_dir(root).map_err(io(root))?.next().is_some() {
            return Err(DataError::Exists(root.into()));
        }
        let vpath = root.join(fill(spec.video_path(), IMAGE_KEY, 0, 0));
        let vdir = vpath.parent().unwrap_or(root);
        std::fs::create_dir_all(vdir).map_err(io(vdir))?;
        let video = VideoWriter::create(&vpath, spec.image_size.0, spec.image_size.1, spec.fps as f64)?;
        Ok(DatasetWriter {
            root: root.into(),
            spec,
            video,
            tasks: Vec::new(),
            episodes: Vec::new(),
            states: Vec::new(),
            actions: Vec::new(),
            timestamps: Vec::new(),
            frame_index: Vec::new(),
            episode_index: Vec::new(),
            task_index: Vec::new(),
        })
    }

    /// Appends an episode; returns its index.
    pub fn add(&mut self, ep: &EpisodeRecord) -> Result<usize, DataError> {
        let n = ep.states.len();
        let bad = |m: String| DataError::Invalid(self.root.clone(), m);
        if n == 0 {
            return Err(bad("an episode needs at least one frame".into()));
        }
        if ep.images.len() != n {
            return Err(bad(format!("{} states but {} images", n, ep.images.len())));
        }
        if ep.states.iter().any(|s| s.len() != self.spec.state_dim) {
            return Err(bad(format!("every state must have {} entries", self.spec.state_dim)));
        }
        match (&ep.actions, self.spec.action_dim) {
            (Some(a), Some(d)) if a.len() == n && a.iter().all(|x| x.len() == d) => {}
            (None, None) => {}
            (Some(_), None) => return Err(bad("this dataset has no action feature (human video)".into())),
            _ => return Err(bad("actions missing or of the wrong shape".into())),
        }
        let idx = self.episodes.len();
        let ti = match self.tasks.iter().position(|t| *t == ep.task) {
            Some(i) => i,
            None => {
                self.tasks.push(ep.task.clone());
                self.tasks.len() - 1
            }
        };
        let from = self.states.len();
        let fps = self.spec.fps as f64;
        let from_ts = self.video.frames() as f64 / fps;
        for img in &ep.images {
            self.video.write(img)?;
        }
        for (i, s) in ep.states.iter().enumerate() {
            self.states.push(s.clone());
            self.timestamps.push((i as f64 / fps) as f32);
            self.frame_index.push(i as i64);
            self.episode_index.push(idx as i64);
            self.task_index.push(ti as i64);
        }
        if let Some(a) = &ep.actions {
            self.actions.extend(a.iter().cloned());
        }
        self.episodes.push(EpisodeMeta {
            index: idx,
            tasks: vec![ep.task.clone()],
            length: n,
            from_index: from,
            to_index: from + n,
            data_file: (0, 0),
            video_file: (0, 0),
            from_timestamp: from_ts,
            to_timestamp: from_ts + n as f64 / fps,
            info: Some(ep.info.clone()),
        });
        Ok(idx)
    }

    /// Episodes written so far.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// Whether no episode was written.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Writes the data file, the tables and `meta/info.json`, and closes the video.
    pub fn finish(self) -> Result<PathBuf, DataError> {
        let root = self.root.clone();
        self.video.finish()?;
        let n = self.states.len();
        // Data rows.
        let dpath = root.join(fill(DATA_PATH, "", 0, 0));
        let mut fields = vec![vec_field("observation.state", self.spec.state_dim)];
        let mut cols: Vec<ArrayRef> = vec![vec_array(&self.states, self.spec.state_dim, &dpath)?];
        if let Some(d) = self.spec.action_dim {
            fields.push(vec_field("action", d));
            cols.push(vec_array(&self.actions, d, &dpath)?);
        }
        fields.push(Field::new("timestamp", DataType::Float32, false));
        cols.push(Arc::new(Float32Array::from(self.timestamps.clone())));
        for (name, v) in [("frame_index", &self.frame_index), ("episode_index", &self.episode_index), ("index", &(0..n as i64).collect::<Vec<_>>()), ("task_index", &self.task_index)] {
            fields.push(Field::new(name, DataType::Int64, false));
            cols.push(Arc::new(Int64Array::from(v.clone())));
        }
        let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).map_err(ar(&dpath))?;
        write_parquet(&dpath, &batch)?;

        // Tasks.
        let tpath = root.join("meta/tasks.parquet");
        let tb = RecordBatch::try_from_iter(vec![
            ("task", Arc::new(StringArray::from(self.tasks.clone())) as ArrayRef),
            ("task_index", Arc::new(Int64Array::from((0..self.tasks.len() as i64).collect::<Vec<_>>())) as ArrayRef),
        ])
        .map_err(ar(&tpath))?;
        write_parquet(&tpath, &tb)?;

        // Episodes.
        let epath = root.join(EPISODES_PATH);
        write_parquet(&epath, &episodes_batch(&self.episodes, &epath)?)?;

        // Stats and info.
        let mut stats = serde_json::Map::new();
        stats.insert("observation.state".into(), vec_stats(&self.states));
        if self.spec.action_dim.is_some() {
            stats.insert("action".into(), vec_stats(&self.actions));
        }
        let spath = root.join("meta/stats.json");
        std::fs::write(&spath, serde_json::to_string_pretty(&Value::Object(stats)).unwrap_or_default()).map_err(io(&spath))?;
        let info = info_json(&self.spec, self.episodes.len(), n, self.tasks.len());
        let ipath = root.join("meta/info.json");
        std::fs::write(&ipath, serde_json::to_string_pretty(&info).unwrap_or_default()).map_err(io(&ipath))?;
        Ok(root)
    }
}

fn vec_stats(rows: &[Vec<f32>]) -> Value {
    let d = rows.first().map(|r| r.len()).unwrap_or(0);
    let n = rows.len().max(1) as f64;
    let mut mean = vec![0.0f64; d];
    let mut min = vec![f64::INFINITY; d];
    let mut max = vec![f64::NEG_INFINITY; d];
    for r in rows {
        for i in 0..d {
            let v = r[i] as f64;
            mean[i] += v / n;
            min[i] = min[i].min(v);
            max[i] = max[i].max(v);
        }
    }
    let mut var = vec![0.0f64; d];
    for r in rows {
        for i in 0..d {
            var[i] += (r[i] as f64 - mean[i]).powi(2) / n;
        }
    }
    json!({"mean": mean, "std": var.iter().map(|v| v.sqrt()).collect::<Vec<_>>(), "min": min, "max": max, "count": [rows.len()]})
}

fn info_json(spec: &DatasetSpec, episodes: usize, frames: usize, tasks: usize) -> Value {
    let scalar = |dtype: &str| json!({"dtype": dtype, "shape": [1], "names": null});
    let mut features = serde_json::Map::new();
    let (w, h) = spec.image_size;
    features.insert(
        IMAGE_KEY.into(),
        json!({"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
               "info": {"video.height": h, "video.width": w, "video.codec": if spec.lossless { "ffv1" } else { "h264" }, "video.pix_fmt": if spec.lossless { "bgr0" } else { "yuv420p" },
                        "video.is_depth_map": false, "video.fps": spec.fps, "video.channels": 3, "has_audio": false}}),
    );
    features.insert("observation.state".into(), json!({"dtype": "float32", "shape": [spec.state_dim], "names": spec.state_names}));
    if let Some(d) = spec.action_dim {
        features.insert("action".into(), json!({"dtype": "float32", "shape": [d], "names": spec.state_names}));
    }
    features.insert("timestamp".into(), scalar("float32"));
    for k in ["frame_index", "episode_index", "index", "task_index"] {
        features.insert(k.into(), scalar("int64"));
    }
    json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": spec.robot_type,
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": tasks,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 500,
        "fps": spec.fps,
        "splits": {"train": format!("0:{episodes}")},
        "data_path": DATA_PATH,
        "video_path": spec.video_path(),
        "features": Value::Object(features),
    })
}

fn episodes_batch(eps: &[EpisodeMeta], path: &Path) -> Result<RecordBatch, DataError> {
    let i64col = |f: &dyn Fn(&EpisodeMeta) -> i64| Arc::new(Int64Array::from(eps.iter().map(f).collect::<Vec<_>>())) as ArrayRef;
    let f64col = |f: &dyn Fn(&EpisodeMeta) -> f64| Arc::new(Float64Array::from(eps.iter().map(f).collect::<Vec<_>>())) as ArrayRef;
    let strcol = |f: &dyn Fn(&EpisodeMeta) -> String| Arc::new(StringArray::from(eps.iter().map(f).collect::<Vec<_>>())) as ArrayRef;
    let flat: Vec<&str> = eps.iter().flat_map(|e| e.tasks.iter().map(|s| s.as_str())).collect();
    let offsets = OffsetBuffer::from_lengths(eps.iter().map(|e| e.tasks.len()));
    let tasks = ListArray::try_new(Arc::new(Field::new("item", DataType::Utf8, true)), offsets, Arc::new(StringArray::from(flat)), None).map_err(ar(path))?;
    let v = format!("videos/{IMAGE_KEY}");
    let info = |e: &EpisodeMeta| e.info.clone();
    RecordBatch::try_from_iter(vec![
        ("episode_index", i64col(&|e| e.index as i64)),
        ("tasks", Arc::new(tasks) as ArrayRef),
        ("length", i64col(&|e| e.length as i64)),
        ("data/chunk_index", i64col(&|e| e.data_file.0 as i64)),
        ("data/file_index", i64col(&|e| e.data_file.1 as i64)),
        ("dataset_from_index", i64col(&|e| e.from_index as i64)),
        ("dataset_to_index", i64col(&|e| e.to_index as i64)),
        (&*format!("{v}/chunk_index"), i64col(&|e| e.video_file.0 as i64)),
        (&*format!("{v}/file_index"), i64col(&|e| e.video_file.1 as i64)),
        (&*format!("{v}/from_timestamp"), f64col(&|e| e.from_timestamp)),
        (&*format!("{v}/to_timestamp"), f64col(&|e| e.to_timestamp)),
        ("meta/episodes/chunk_index", i64col(&|_| 0)),
        ("meta/episodes/file_index", i64col(&|_| 0)),
        ("wam/task", strcol(&|e| info(e).map(|i| i.task_name).unwrap_or_default())),
        ("wam/variant", strcol(&|e| info(e).map(|i| i.variant).unwrap_or_default())),
        ("wam/setting", strcol(&|e| info(e).map(|i| i.setting).unwrap_or_default())),
        ("wam/embodiment", strcol(&|e| info(e).map(|i| i.embodiment).unwrap_or_default())),
        ("wam/seed", i64col(&|e| info(e).map(|i| i.seed as i64).unwrap_or(0))),
        ("wam/progress", f64col(&|e| info(e).map(|i| i.progress).unwrap_or(f64::NAN))),
        ("wam/layout", strcol(&|e| info(e).map(|i| i.layout_json).unwrap_or_default())),
    ])
    .map_err(ar(path))
}

/// The parts of `meta/info.json` a reader needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Info {
    /// Format version.
    pub codebase_version: String,
    /// Frames per second.
    pub fps: u32,
    /// Robot type.
    pub robot_type: String,
    /// Episode count.
    pub total_episodes: usize,
    /// Frame count.
    pub total_frames: usize,
    /// Data path template.
    pub data_path: String,
    /// Video path template.
    pub video_path: String,
    /// Feature names with their JSON descriptions.
    pub features: BTreeMap<String, Value>,
}

impl Info {
    /// Whether the dataset has actions (a robot dataset).
    pub fn has_action(&self) -> bool {
        self.features.contains_key("action")
    }
    /// Camera keys (features of dtype video).
    pub fn video_keys(&self) -> Vec<String> {
        self.features.iter().filter(|(_, v)| v["dtype"] == "video").map(|(k, _)| k.clone()).collect()
    }
}

/// A LeRobot v3.0 dataset opened for reading.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Its folder.
    pub root: PathBuf,
    /// `meta/info.json`.
    pub info: Info,
    /// Task strings by task index.
    pub tasks: Vec<String>,
    /// The episodes table.
    pub episodes: Vec<EpisodeMeta>,
}

fn col<'a, T: 'static>(b: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T, DataError> {
    b.column_by_name(name).and_then(|c| c.as_any().downcast_ref::<T>()).ok_or_else(|| DataError::Invalid(path.into(), format!("column {name:?} is missing or has the wrong type")))
}

fn fsl_rows(b: &RecordBatch, name: &str, path: &Path) -> Result<Vec<Vec<f32>>, DataError> {
    let a: &FixedSizeListArray = col(b, name, path)?;
    let d = a.value_length() as usize;
    let vals = a.values().as_any().downcast_ref::<Float32Array>().ok_or_else(|| DataError::Invalid(path.into(), format!("{name} is not float32")))?;
    let off = a.offset();
    Ok((0..a.len()).map(|i| (0..d).map(|k| vals.value((off + i) * d + k)).collect()).collect())
}

impl Dataset {
    /// Opens a dataset: reads and checks `meta/info.json`, the tasks and the episodes table, and
    /// checks that every data and video file the episodes name exists.
    pub fn open(root: &Path) -> Result<Dataset, DataError> {
        let ipath = root.join("meta/info.json");
        let text = std::fs::read_to_string(&ipath).map_err(|e| DataError::Missing(ipath.clone(), format!("{e}; is {} a LeRobot dataset?", root.display())))?;
        let v: Value = serde_json::from_str(&text).map_err(|e| DataError::Invalid(ipath.clone(), format!("not valid JSON: {e}")))?;
        let bad = |m: &str| DataError::Invalid(ipath.clone(), m.to_string());
        let version = v["codebase_version"].as_str().ok_or_else(|| bad("no codebase_version"))?.to_string();
        if version != CODEBASE_VERSION {
            return Err(bad(&format!("codebase_version is {version}; this reader reads {CODEBASE_VERSION} (convert older datasets with LeRobot's converter)")));
        }
        let num = |k: &str| v[k].as_u64().ok_or_else(|| bad(&format!("{k} missing or not a number")));
        let features: BTreeMap<String, Value> = v["features"].as_object().ok_or_else(|| bad("features missing or not an object"))?.iter().map(|(k, x)| (k.clone(), x.clone())).collect();
        if !features.contains_key("observation.state") {
            return Err(bad("features has no observation.state"));
        }
        let info = Info {
            codebase_version: version,
            fps: num("fps")? as u32,
            robot_type: v["robot_type"].as_str().unwrap_or("").to_string(),
            total_episodes: num("total_episodes")? as usize,
            total_frames: num("total_frames")? as usize,
            data_path: v["data_path"].as_str().ok_or_else(|| bad("data_path missing"))?.to_string(),
            video_path: v["video_path"].as_str().unwrap_or(VIDEO_PATH).to_string(),
            features,
        };
        if info.fps == 0 {
            return Err(bad("fps must be positive"));
        }
        let tpath = root.join("meta/tasks.parquet");
        let mut tasks = Vec::new();
        for b in read_parquet(&tpath)? {
            let t: &StringArray = col(&b, "task", &tpath)?;
            let i: &Int64Array = col(&b, "task_index", &tpath)?;
            for k in 0..b.num_rows() {
                let ti = i.value(k) as usize;
                if tasks.len() <= ti {
                    tasks.resize(ti + 1, String::new());
                }
                tasks[ti] = t.value(k).to_string();
            }
        }
        let epath = root.join(EPISODES_PATH);
        let mut episodes = Vec::new();
        let vk = format!("videos/{IMAGE_KEY}");
        for b in read_parquet(&epath)? {
            let g = |n: &str| col::<Int64Array>(&b, n, &epath);
            let (ei, len, from, to) = (g("episode_index")?, g("length")?, g("dataset_from_index")?, g("dataset_to_index")?);
            let (dc, df) = (g("data/chunk_index")?, g("data/file_index")?);
            let (vc, vf) = (g(&format!("{vk}/chunk_index"))?, g(&format!("{vk}/file_index"))?);
            let vfrom: &Float64Array = col(&b, &format!("{vk}/from_timestamp"), &epath)?;
            let vto: &Float64Array = col(&b, &format!("{vk}/to_timestamp"), &epath)?;
            let tl: &ListArray = col(&b, "tasks", &epath)?;
            let wam = b.column_by_name("wam/layout").is_some();
            for k in 0..b.num_rows() {
                let tv = tl.value(k);
                let ts = tv.as_any().downcast_ref::<StringArray>().map(|s| (0..s.len()).map(|j| s.value(j).to_string()).collect()).unwrap_or_default();
                let info = if wam {
                    let s = |n: &str| col::<StringArray>(&b, n, &epath).map(|c| c.value(k).to_string());
                    Some(EpisodeInfo {
                        task_name: s("wam/task")?,
                        variant: s("wam/variant")?,
                        setting: s("wam/setting")?,
                        embodiment: s("wam/embodiment")?,
                        seed: g("wam/seed")?.value(k) as u64,
                        progress: col::<Float64Array>(&b, "wam/progress", &epath)?.value(k),
                        layout_json: s("wam/layout")?,
                    })
                } else {
                    None
                };
                episodes.push(EpisodeMeta {
                    index: ei.value(k) as usize,
                    tasks: ts,
                    length: len.value(k) as usize,
                    from_index: from.value(k) as usize,
                    to_index: to.value(k) as usize,
                    data_file: (dc.value(k) as usize, df.value(k) as usize),
                    video_file: (vc.value(k) as usize, vf.value(k) as usize),
                    from_timestamp: vfrom.value(k),
                    to_timestamp: vto.value(k),
                    info,
                });
            }
        }
        if episodes.len() != info.total_episodes {
            return Err(bad(&format!("total_episodes is {} but the episodes table has {}", info.total_episodes, episodes.len())));
        }
        let ds = Dataset { root: root.into(), info, tasks, episodes };
        for e in &ds.episodes {
            let d = ds.data_file(e);
            if !d.exists() {
                return Err(DataError::Missing(d, format!("data file of episode {}", e.index)));
            }
            for key in ds.info.video_keys() {
                let p = ds.video_file(e, &key);
                if !p.exists() {
                    return Err(DataError::Missing(p, format!("video {key} of episode {}", e.index)));
                }
            }
        }
        Ok(ds)
    }

    /// Path of an episode's data file.
    pub fn data_file(&self, e: &EpisodeMeta) -> PathBuf {
        self.root.join(fill(&self.info.data_path, "", e.data_file.0, e.data_file.1))
    }

    /// Path of an episode's video file for a camera.
    pub fn video_file(&self, e: &EpisodeMeta, key: &str) -> PathBuf {
        self.root.join(fill(&self.info.video_path, key, e.video_file.0, e.video_file.1))
    }

    /// Reads an episode's rows (states, actions, timestamps).
    pub fn episode(&self, i: usize) -> Result<EpisodeData, DataError> {
        let e = self.episodes.get(i).ok_or(DataError::NoEpisode(i, self.episodes.len()))?.clone();
        let path = self.data_file(&e);
        let mut states = Vec::new();
        let mut actions = if self.info.has_action() { Some(Vec::new()) } else { None };
        let mut timestamps = Vec::new();
        let mut frame_index = Vec::new();
        for b in read_parquet(&path)? {
            let ei: &Int64Array = col(&b, "episode_index", &path)?;
            let s = fsl_rows(&b, "observation.state", &path)?;
            let a = if actions.is_some() { Some(fsl_rows(&b, "action", &path)?) } else { None };
            let ts: &Float32Array = col(&b, "timestamp", &path)?;
            let fi: &Int64Array = col(&b, "frame_index", &path)?;
            for k in 0..b.num_rows() {
                if ei.value(k) as usize != e.index {
                    continue;
                }
                states.push(s[k].clone());
                if let (Some(acc), Some(a)) = (actions.as_mut(), a.as_ref()) {
                    acc.push(a[k].clone());
                }
                timestamps.push(ts.value(k));
                frame_index.push(fi.value(k));
            }
        }
        if states.len() != e.length {
            return Err(DataError::Invalid(path, format!("episode {} should have {} rows, found {}", e.index, e.length, states.len())));
        }
        Ok(EpisodeData { meta: e, states, actions, timestamps, frame_index })
    }

    /// Decodes the camera frames of every episode, each video file once (reading episodes one by
    /// one with [`Dataset::frames`] decodes each file from its start every time).
    pub fn all_frames(&self, key: &str) -> Result<Vec<Vec<Image>>, DataError> {
        let mut by_file: std::collections::BTreeMap<(usize, usize), Vec<usize>> = std::collections::BTreeMap::new();
        for (i, e) in self.episodes.iter().enumerate() {
            by_file.entry(e.video_file).or_default().push(i);
        }
        let mut out = vec![Vec::new(); self.episodes.len()];
        for eps in by_file.values() {
            let path = self.video_file(&self.episodes[eps[0]], key);
            let v = video::decode(&path, &DecodeOptions::default())?;
            for &i in eps {
                let e = &self.episodes[i];
                let start = (e.from_timestamp * self.info.fps as f64).round() as usize;
                let frames = v
                    .frames
                    .get(start..start + e.length)
                    .ok_or_else(|| DataError::Invalid(path.clone(), format!("episode {} needs frames {start}..{} of {}", e.index, start + e.length, v.frames.len())))?;
                out[i] = frames.to_vec();
            }
        }
        Ok(out)
    }

    /// Decodes an episode's camera frames.
    pub fn frames(&self, i: usize, key: &str) -> Result<Vec<Image>, DataError> {
        let e = self.episodes.get(i).ok_or(DataError::NoEpisode(i, self.episodes.len()))?;
        let path = self.video_file(e, key);
        let skip = (e.from_timestamp * self.info.fps as f64).round() as usize;
        let v = video::decode(&path, &DecodeOptions { skip, max_frames: Some(e.length), ..Default::default() })?;
        if v.frames.len() != e.length {
            return Err(DataError::Invalid(path, format!("episode {} should have {} frames, the video has {}", e.index, e.length, v.frames.len())));
        }
        Ok(v.frames)
    }
}
