//! Skill memories: the adapted fast weights {W_N^(ℓ)} of every TTT block plus what a
//! person needs to trust and find them again, in one safetensors file — weights as tensors, the
//! metadata as JSON in the header, the thumbnail as a tensor. [`library`] keeps them by name.

pub mod library;

pub use library::Library;

use crate::model::adapt::AdaptConfig;
use crate::model::checkpoint::{self, CheckpointError, Overwrite};
use crate::model::ttt::FastWeights;
use crate::sim::world::Image;
use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Checkpoint kind of a memory.
pub const KIND: &str = "wam-memory";

/// File extension of memories.
pub const EXT: &str = "safetensors";

/// Errors of memories and the library. Each names the file or memory and says what to do.
#[derive(Debug, thiserror::Error)]
pub enum MemoryError {
    /// The file could not be read or written.
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// Truncated, garbage, or its contents do not match its fingerprint.
    #[error("{0}: corrupt memory file ({1}); it was not loaded — delete it or import a good copy")]
    Corrupt(PathBuf, String),
    /// Adapted in another model.
    #[error("{path}: this memory was adapted in model {theirs}, but the loaded model is {ours}; adapt it again with this model (or load model {theirs})")]
    OtherModel {
        /// The memory file.
        path: PathBuf,
        /// The memory's model fingerprint.
        theirs: String,
        /// The loaded model's fingerprint.
        ours: String,
    },
    /// A name that cannot be a memory's.
    #[error("{0:?} is not a valid memory name: {1}")]
    BadName(String, String),
    /// Saving would replace another memory.
    #[error("a memory named {0:?} already exists; choose another name, or replace it")]
    Exists(String),
    /// Writing a memory file would replace a file that is already there.
    #[error("{0}: a file is already there; choose another path, or replace it")]
    FileExists(PathBuf),
    /// No memory of that name.
    #[error("no memory named {0:?} in {1} (see `wam memory list`)")]
    NotFound(String, PathBuf),
    /// Two memories that cannot be combined.
    #[error("{0}")]
    Incompatible(String),
    /// Tensor library.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

impl MemoryError {
    fn from_checkpoint(path: &Path, e: CheckpointError) -> MemoryError {
        match e {
            CheckpointError::Io(p, e) => MemoryError::Io(p, e),
            CheckpointError::Corrupt(p, m) | CheckpointError::Mismatch(p, m) => MemoryError::Corrupt(p, m),
            CheckpointError::WrongKind(p, found, _) => MemoryError::Corrupt(p, format!("a {found:?} file, not a memory")),
            CheckpointError::Candle(e) => MemoryError::Corrupt(path.into(), e.to_string()),
        }
    }
}

/// A source video of a memory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceVideo {
    /// Where it was loaded from (a file, a folder, or `camera N` + the saved recording).
    pub path: String,
    /// SHA-256 (first 16 hex digits) of the file's bytes; empty for folders.
    pub sha256: String,
    /// Frame range used, `[start, end)`, in frames at `fps`.
    pub frames: (usize, usize),
    /// Frame rate the frames were taken at.
    pub fps: f64,
}

/// Everything a memory records besides its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemoryMeta {
    /// Its name in the library (the file's stem; set on load).
    pub name: String,
    /// The task shown (`deliver-drink`, …).
    pub task: String,
    /// The task's instruction.
    pub instruction: String,
    /// The variant shown, if known.
    pub variant: Option<String>,
    /// Fingerprint of the WAM it was adapted in.
    pub model_fingerprint: String,
    /// TTT settings (N, η, λ, seed).
    pub ttt: AdaptConfig,
    /// L_TTT before adaptation (none for a blend).
    pub loss_before: Option<f64>,
    /// L_TTT after.
    pub loss_after: Option<f64>,
    /// The videos it was adapted from.
    pub sources: Vec<SourceVideo>,
    /// Creation time, seconds since the Unix epoch.
    pub created: u64,
    /// Free text.
    #[serde(default)]
    pub notes: String,
    /// Tags.
    #[serde(default)]
    pub tags: Vec<String>,
    /// How it came to be, when not by one adaptation from W_init ("continued from X",
    /// "blend 0.7·A + 0.3·B").
    #[serde(default)]
    pub lineage: Vec<String>,
}

/// A memory: fast weights, metadata, thumbnail.
#[derive(Debug, Clone)]
pub struct Memory {
    /// W_N of every TTT block, in block order.
    pub fast: Vec<FastWeights>,
    /// Its metadata.
    pub meta: MemoryMeta,
    /// A frame of the first source video.
    pub thumbnail: Option<Image>,
}

/// Seconds since the Unix epoch.
pub fn now() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0)
}

/// A Unix time as `YYYY-MM-DD HH:MM` (UTC).
pub fn utc(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let (h, mi) = ((secs % 86_400) / 3600, (secs % 3600) / 60);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    format!("{y:04}-{m:02}-{d:02} {h:02}:{mi:02}")
}

/// SHA-256 of bytes (first 16 hex digits), e.g. a generated video's pixels.
pub fn bytes_hash<'a>(parts: impl IntoIterator<Item = &'a [u8]>) -> String {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for p in parts {
        h.update(p);
    }
    h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 of a file (first 16 hex digits); empty when it is not a readable file.
pub fn file_hash(p: &Path) -> String {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let Ok(mut f) = std::fs::File::open(p) else { return String::new() };
    if !p.is_file() {
        return String::new();
    }
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        match f.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => h.update(&buf[..n]),
            Err(_) => return String::new(),
        }
    }
    h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect()
}

/// The plain header entries [`Memory::encode`] writes beside the configuration (copies of what
/// the fingerprinted configuration says, for tools that read safetensors metadata); reading
/// refuses any other entry and any copy that differs.
const PLAIN_ENTRIES: [&str; 3] = ["memory", "model_fingerprint", "layers"];

impl Memory {
    fn tensors(&self) -> Result<HashMap<String, Tensor>, MemoryError> {
        let mut t = HashMap::new();
        for (i, f) in self.fast.iter().enumerate() {
            t.insert(format!("ttt{i}.w1"), f.w1.clone());
            if let Some(w2) = &f.w2 {
                t.insert(format!("ttt{i}.w2"), w2.clone());
            }
        }
        if let Some(img) = &self.thumbnail {
            let px: Vec<f32> = img.rgb.iter().map(|&b| b as f32).collect();
            t.insert("thumbnail".into(), Tensor::from_vec(px, (img.height as usize, img.width as usize, 3), &Device::Cpu)?);
        }
        Ok(t)
    }

    /// The file's bytes. The metadata is the checkpoint's configuration, which its fingerprint
    /// covers with the tensors: a changed bit anywhere but in the fingerprint itself is refused
    /// on reading. (It is also written as plain header entries, for tools that read those.)
    pub fn encode(&self, path: &Path) -> Result<Vec<u8>, MemoryError> {
        let meta = serde_json::to_string(&self.meta).map_err(|e| MemoryError::Incompatible(e.to_string()))?;
        let mut extra = BTreeMap::new();
        extra.insert("memory".into(), meta.clone());
        extra.insert("model_fingerprint".into(), self.meta.model_fingerprint.clone());
        extra.insert("layers".into(), self.fast.len().to_string());
        let config = serde_json::json!({ "memory": meta, "layers": self.fast.len() }).to_string();
        let (bytes, _) = checkpoint::encode(path, KIND, &config, &self.tensors()?, &extra).map_err(|e| MemoryError::from_checkpoint(path, e))?;
        Ok(bytes)
    }

    /// Writes the memory to a file, atomically; without `overwrite` an existing file is an
    /// error ([`MemoryError::Exists`]) even against a concurrent writer.
    pub fn write(&self, path: &Path, overwrite: bool) -> Result<(), MemoryError> {
        let bytes = self.encode(path)?;
        let how = if overwrite { Overwrite::Yes } else { Overwrite::No };
        checkpoint::atomic_write(path, &bytes, how).map_err(|e| match e {
            CheckpointError::Io(_, e) if e.kind() == std::io::ErrorKind::AlreadyExists => MemoryError::Exists(self.meta.name.clone()),
            e => MemoryError::from_checkpoint(path, e),
        })
    }

    /// Reads a memory file, checking its integrity (never its model: see [`Memory::check_model`]).
    /// The name is the file's stem.
    pub fn read(path: &Path) -> Result<Memory, MemoryError> {
        let (h, mut t) = checkpoint::load(path, KIND, &Device::Cpu, DType::F32).map_err(|e| MemoryError::from_checkpoint(path, e))?;
        let corrupt = |m: String| MemoryError::Corrupt(path.into(), m);
        // Files written since the metadata moved into the fingerprinted configuration read it
        // from there; older ones (configuration "{}") from the plain header entries.
        let fingerprinted = h.config.trim() != "{}";
        let (meta_json, layers) = if !fingerprinted {
            (h.extra.get("memory").cloned(), h.extra.get("layers").cloned())
        } else {
            let c: serde_json::Value = serde_json::from_str(&h.config).map_err(|e| corrupt(format!("configuration: {e}")))?;
            let covered = (c.get("memory").and_then(|m| m.as_str()).map(String::from), c.get("layers").map(|l| l.to_string()));
            // The plain copies must say the same, and nothing else may sit beside them: no bit
            // of the header changes unnoticed.
            if (h.extra.get("memory"), h.extra.get("layers")) != (covered.0.as_ref(), covered.1.as_ref()) {
                return Err(corrupt("the header's metadata entries differ from its fingerprinted configuration".into()));
            }
            if let Some(k) = h.extra.keys().find(|k| !PLAIN_ENTRIES.contains(&k.as_str())) {
                return Err(corrupt(format!("unknown header entry {k:?}")));
            }
            covered
        };
        let mut meta: MemoryMeta = serde_json::from_str(&meta_json.ok_or_else(|| corrupt("no metadata".into()))?).map_err(|e| corrupt(format!("metadata: {e}")))?;
        meta.name = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_string();
        if fingerprinted && h.extra.get("model_fingerprint") != Some(&meta.model_fingerprint) {
            return Err(corrupt("the header's model_fingerprint entry differs from its fingerprinted metadata".into()));
        }
        let n: usize = layers.and_then(|s| s.parse().ok()).ok_or_else(|| corrupt("layer count missing".into()))?;
        // Bounded by what the file holds before anything is allocated for it.
        let stored = t.keys().filter(|k| k.starts_with("ttt") && k.ends_with(".w1")).count();
        if n == 0 || n != stored {
            return Err(corrupt(format!("the header says {n} TTT layers but the file holds {stored}")));
        }
        let mut fast = Vec::with_capacity(n);
        for i in 0..n {
            let w1 = t.remove(&format!("ttt{i}.w1")).ok_or_else(|| corrupt(format!("ttt{i}.w1 missing")))?;
            let w2 = t.remove(&format!("ttt{i}.w2"));
            check_fast(i, &w1, w2.as_ref()).map_err(corrupt)?;
            if let Some(first) = fast.first() {
                let f: &FastWeights = first;
                if f.w2.is_some() != w2.is_some() || f.w1.dims() != w1.dims() {
                    return Err(corrupt(format!("ttt{i} is not shaped like ttt0 (every TTT layer of a model has the same fast network)")));
                }
            }
            fast.push(FastWeights { w1, w2 });
        }
        let thumbnail = match t.remove("thumbnail") {
            Some(th) => {
                let (hh, ww, c) = th.dims3().map_err(|e| corrupt(format!("thumbnail: {e}")))?;
                if c != 3 {
                    return Err(corrupt("thumbnail is not RGB".into()));
                }
                if !(1..=4096).contains(&hh) || !(1..=4096).contains(&ww) {
                    return Err(corrupt(format!("thumbnail is {ww}×{hh} pixels")));
                }
                let px = th.flatten_all()?.to_vec1::<f32>()?;
                Some(Image { width: ww as u32, height: hh as u32, rgb: px.iter().map(|v| v.clamp(0.0, 255.0) as u8).collect() })
            }
            None => None,
        };
        Ok(Memory { fast, meta, thumbnail })
    }

    /// Refuses a memory adapted in another model, naming both fingerprints.
    pub fn check_model(&self, path: &Path, model_fingerprint: &str) -> Result<(), MemoryError> {
        if self.meta.model_fingerprint != model_fingerprint {
            return Err(MemoryError::OtherModel { path: path.into(), theirs: self.meta.model_fingerprint.clone(), ours: model_fingerprint.into() });
        }
        Ok(())
    }

    /// Reads a memory and refuses it unless it belongs to the model `model_fingerprint`.
    pub fn load(path: &Path, model_fingerprint: &str) -> Result<Memory, MemoryError> {
        let m = Memory::read(path)?;
        m.check_model(path, model_fingerprint)?;
        Ok(m)
    }
}

/// The largest fast-weight magnitude a memory may hold: a trained inner step writes values of a
/// few units (the shipped model: below 4), so anything near this is corruption or divergence.
pub const MAX_FAST_WEIGHT: f32 = 1e6;

/// The first weight no memory may hold (not finite, or above [`MAX_FAST_WEIGHT`]), if any.
pub fn weight_out_of_bounds(v: &[f32]) -> Option<f32> {
    v.iter().copied().find(|x| !x.is_finite() || x.abs() > MAX_FAST_WEIGHT)
}

/// Checks one layer's fast weights as a file holds them: W₁ `[1, H, d, f]` (one memory), W₂
/// (if any) `[1, H, f, d]` matching it, every size positive and every weight finite and of a
/// sane magnitude. The message names the tensor.
fn check_fast(i: usize, w1: &Tensor, w2: Option<&Tensor>) -> Result<(), String> {
    let dims4 = |name: &str, t: &Tensor| -> Result<[usize; 4], String> {
        match t.dims() {
            [b, h, r, c] if *b == 1 && *h > 0 && *r > 0 && *c > 0 => Ok([*b, *h, *r, *c]),
            d => Err(format!("ttt{i}.{name} has shape {d:?}; a memory's fast weights are [1, heads, rows, columns]")),
        }
    };
    let finite = |name: &str, t: &Tensor| -> Result<(), String> {
        let v = t.flatten_all().and_then(|f| f.to_vec1::<f32>()).map_err(|e| format!("ttt{i}.{name}: {e}"))?;
        match weight_out_of_bounds(&v) {
            Some(x) => Err(format!("ttt{i}.{name} holds the value {x}: weights must be finite and below {MAX_FAST_WEIGHT:e}")),
            None => Ok(()),
        }
    };
    let a = dims4("w1", w1)?;
    finite("w1", w1)?;
    if let Some(w2) = w2 {
        let b = dims4("w2", w2)?;
        if b[1] != a[1] || b[2] != a[3] || b[3] != a[2] {
            return Err(format!("ttt{i}.w2 has shape {:?}, which does not follow ttt{i}.w1's {:?}", w2.dims(), w1.dims()));
        }
        finite("w2", w2)?;
    }
    Ok(())
}

/// `w·a + (1−w)·b`, weight by weight: the two memories must come from the same model.
/// The metadata is `a`'s, with both sources and the blend in its lineage.
pub fn blend(a: &Memory, b: &Memory, w: f64, name: &str) -> Result<Memory, MemoryError> {
    if a.meta.model_fingerprint != b.meta.model_fingerprint {
        return Err(MemoryError::Incompatible(format!(
            "cannot blend {:?} (model {}) with {:?} (model {}): memories of different models",
            a.meta.name, a.meta.model_fingerprint, b.meta.name, b.meta.model_fingerprint
        )));
    }
    if !(0.0..=1.0).contains(&w) || !w.is_finite() {
        return Err(MemoryError::Incompatible(format!("blend weight {w} is outside [0, 1]")));
    }
    if a.fast.len() != b.fast.len() {
        return Err(MemoryError::Incompatible(format!("{:?} has {} TTT layers, {:?} has {}", a.meta.name, a.fast.len(), b.meta.name, b.fast.len())));
    }
    let mix = |x: &Tensor, y: &Tensor| -> Result<Tensor, MemoryError> {
        if x.dims() != y.dims() {
            return Err(MemoryError::Incompatible(format!("fast weights of shapes {:?} and {:?}", x.dims(), y.dims())));
        }
        Ok(((x * w)? + (y * (1.0 - w))?)?)
    };
    let mut fast = Vec::with_capacity(a.fast.len());
    for (fa, fb) in a.fast.iter().zip(&b.fast) {
        let w2 = match (&fa.w2, &fb.w2) {
            (Some(x), Some(y)) => Some(mix(x, y)?),
            (None, None) => None,
            _ => return Err(MemoryError::Incompatible("one memory has an MLP fast-weight layer, the other a linear one".into())),
        };
        fast.push(FastWeights { w1: mix(&fa.w1, &fb.w1)?, w2 });
    }
    let mut meta = a.meta.clone();
    meta.name = name.into();
    meta.created = now();
    if a.meta.task != b.meta.task {
        meta.task = format!("{}+{}", a.meta.task, b.meta.task);
    }
    if a.meta.variant != b.meta.variant {
        meta.variant = None;
    }
    meta.sources.extend(b.meta.sources.iter().cloned());
    meta.lineage.push(format!("blend {w:.2}·{} + {:.2}·{}", a.meta.name, 1.0 - w, b.meta.name));
    meta.loss_before = None;
    meta.loss_after = None;
    Ok(Memory { fast, meta, thumbnail: a.thumbnail.clone() })
}
