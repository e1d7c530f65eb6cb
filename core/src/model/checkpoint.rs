//! Checkpoints: tensors in one safetensors file, with the kind of model, its configuration
//! (JSON) and a fingerprint in the header. The fingerprint is a hash of the configuration and
//! every tensor's bytes, so a memory or a later stage can name exactly the model it belongs to.
//! Writes are atomic (temporary file, fsync, rename): a crash never leaves half a checkpoint.

use candle_core::{DType, Device, Tensor};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Errors reading or writing checkpoints.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file is missing or unreadable.
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    /// Not a safetensors file, or truncated.
    #[error("{0}: not a readable checkpoint ({1})")]
    Corrupt(PathBuf, String),
    /// A checkpoint of another kind (e.g. a memory where a model was expected).
    #[error("{0}: this is a {found:?} checkpoint, expected {expected:?}", found = .1, expected = .2)]
    WrongKind(PathBuf, String, String),
    /// A tensor the model needs is missing or has another shape.
    #[error("{0}: {1}")]
    Mismatch(PathBuf, String),
    /// Tensor library.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// What a checkpoint's header says.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    /// The kind of model (`wam-autoencoder`, …).
    pub kind: String,
    /// The configuration, as JSON.
    pub config: String,
    /// The fingerprint (16 hex digits).
    pub fingerprint: String,
    /// Any other metadata.
    pub extra: BTreeMap<String, String>,
}

/// Fingerprint of a configuration and named tensors (sorted by name).
pub fn fingerprint(config: &str, tensors: &HashMap<String, Tensor>) -> Result<String, CheckpointError> {
    let mut h = Sha256::new();
    h.update(config.as_bytes());
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    for n in names {
        let t = tensors[n].to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
        h.update(n.as_bytes());
        for v in t {
            h.update(v.to_le_bytes());
        }
    }
    Ok(h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect())
}

/// Writes a checkpoint atomically (replacing any file there); returns its fingerprint.
pub fn save(path: &Path, kind: &str, config: &str, tensors: &HashMap<String, Tensor>, extra: &BTreeMap<String, String>) -> Result<String, CheckpointError> {
    let (bytes, fp) = encode(path, kind, config, tensors, extra)?;
    atomic_write(path, &bytes, Overwrite::Yes)?;
    Ok(fp)
}

/// The bytes of a checkpoint and its fingerprint (`path` only names it in errors).
pub fn encode(path: &Path, kind: &str, config: &str, tensors: &HashMap<String, Tensor>, extra: &BTreeMap<String, String>) -> Result<(Vec<u8>, String), CheckpointError> {
    let fp = fingerprint(config, tensors)?;
    let mut meta: HashMap<String, String> = extra.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    meta.insert("kind".into(), kind.into());
    meta.insert("config".into(), config.into());
    meta.insert("fingerprint".into(), fp.clone());
    let mut owned: Vec<(String, Vec<u8>, Vec<usize>)> = Vec::new();
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    for n in names {
        let t = tensors[n].to_dtype(DType::F32)?.contiguous()?;
        let v = t.flatten_all()?.to_vec1::<f32>()?;
        owned.push((n.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect(), t.dims().to_vec()));
    }
    let views: Vec<(String, safetensors::tensor::TensorView)> = owned
        .iter()
        .map(|(n, b, s)| safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b).map(|v| (n.clone(), v)).map_err(|e| CheckpointError::Corrupt(path.into(), e.to_string())))
        .collect::<Result<_, _>>()?;
    let bytes = safetensors::serialize(views, Some(meta)).map_err(|e| CheckpointError::Corrupt(path.into(), e.to_string()))?;
    Ok((bytes, fp))
}

/// Whether [`atomic_write`] may replace an existing file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overwrite {
    /// Replace it (atomically).
    Yes,
    /// Fail with `AlreadyExists` if the path exists, also against a concurrent writer.
    No,
}

/// Prefix of the temporary files [`atomic_write`] leaves behind when killed mid-write.
pub const TEMP_MARK: &str = ".tmp-";

/// Writes bytes to `path` through a temporary file in the same folder, fsync, then rename (or,
/// without overwrite, a hard link, which fails if the path exists: no check-then-write race).
/// A crash at any moment leaves either the old file or the new one, never a mix.
pub fn atomic_write(path: &Path, bytes: &[u8], overwrite: Overwrite) -> Result<(), CheckpointError> {
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let io = |e| CheckpointError::Io(path.into(), e);
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(io)?;
    // Unique per process and call: concurrent writers (threads or processes) never share one.
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("ckpt");
    // What an earlier writer of this file left when it was killed mid-write.
    sweep_temporaries(dir, Some(name));
    let tmp = dir.join(format!(".{name}{TEMP_MARK}{}-{n}", std::process::id()));
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        match overwrite {
            Overwrite::Yes => std::fs::rename(&tmp, path),
            Overwrite::No => std::fs::hard_link(&tmp, path).and_then(|_| std::fs::remove_file(&tmp)),
        }
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written.map_err(io)?;
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Removes the temporary files of [`atomic_write`] in `dir` whose writer process is gone (all
/// of them, or only those for the file named `target`); a live writer's are kept.
pub fn sweep_temporaries(dir: &Path, target: Option<&str>) {
    let Ok(rd) = std::fs::read_dir(dir) else { return };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some((stem, rest)) = name.split_once(TEMP_MARK) else { continue };
        if !stem.starts_with('.') || target.is_some_and(|t| stem[1..] != *t) {
            continue;
        }
        let pid = rest.split('-').next().unwrap_or("");
        let alive = pid.parse::<u32>().map(|p| p == std::process::id() || Path::new(&format!("/proc/{p}")).exists()).unwrap_or(true);
        if !alive {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// The header of a checkpoint, read without its tensors (nor checking them).
pub fn read_header(path: &Path) -> Result<Header, CheckpointError> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| CheckpointError::Io(path.into(), e))?;
    let corrupt = |e: String| CheckpointError::Corrupt(path.into(), e);
    let mut len = [0u8; 8];
    f.read_exact(&mut len).map_err(|e| corrupt(e.to_string()))?;
    let n = u64::from_le_bytes(len);
    if n > 100 << 20 {
        return Err(corrupt(format!("header of {n} bytes")));
    }
    let mut head = vec![0u8; n as usize];
    f.read_exact(&mut head).map_err(|e| corrupt(e.to_string()))?;
    let v: serde_json::Value = serde_json::from_slice(&head).map_err(|e| corrupt(e.to_string()))?;
    let m: BTreeMap<String, String> =
        v.get("__metadata__").and_then(|m| m.as_object()).map(|o| o.iter().filter_map(|(k, v)| v.as_str().map(|s| (k.clone(), s.to_string()))).collect()).unwrap_or_default();
    Ok(header_of(m))
}

fn header_of(mut m: BTreeMap<String, String>) -> Header {
    Header { kind: m.remove("kind").unwrap_or_default(), config: m.remove("config").unwrap_or_default(), fingerprint: m.remove("fingerprint").unwrap_or_default(), extra: m }
}

/// Reads a checkpoint of `kind`: its header and tensors (on `device`, as `dtype`).
pub fn load(path: &Path, kind: &str, device: &Device, dtype: DType) -> Result<(Header, HashMap<String, Tensor>), CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| CheckpointError::Io(path.into(), e))?;
    let corrupt = |e: String| CheckpointError::Corrupt(path.into(), e);
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| corrupt(e.to_string()))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| corrupt(e.to_string()))?;
    let m = meta.metadata().clone().unwrap_or_default();
    let found = m.get("kind").cloned().unwrap_or_default();
    if found != kind {
        return Err(CheckpointError::WrongKind(path.into(), found, kind.into()));
    }
    let mut tensors = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(corrupt(format!("tensor {name} is {:?}, expected F32", view.dtype())));
        }
        let data: Vec<f32> = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        tensors.insert(name.clone(), Tensor::from_vec(data, view.shape(), device)?.to_dtype(dtype)?);
    }
    let header = header_of(m.into_iter().collect());
    let fp = fingerprint(&header.config, &tensors)?;
    if fp != header.fingerprint {
        return Err(corrupt(format!("fingerprint {} does not match the contents ({fp})", header.fingerprint)));
    }
    Ok((header, tensors))
}

/// The tensors of a VarMap by name (what a checkpoint stores).
pub fn varmap_tensors(varmap: &candle_nn::VarMap) -> Result<HashMap<String, Tensor>, CheckpointError> {
    let data = varmap.data().lock().map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
    Ok(data.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect())
}

/// Sets every variable of a VarMap from loaded tensors: each must be there, with its shape.
pub fn fill_varmap(path: &Path, varmap: &candle_nn::VarMap, tensors: &HashMap<String, Tensor>) -> Result<(), CheckpointError> {
    let data = varmap.data().lock().map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
    for (name, var) in data.iter() {
        let src = tensors.get(name).ok_or_else(|| CheckpointError::Mismatch(path.into(), format!("tensor {name} missing")))?;
        if src.dims() != var.dims() {
            return Err(CheckpointError::Mismatch(path.into(), format!("tensor {name} has shape {:?}, expected {:?}", src.dims(), var.dims())));
        }
        var.set(src)?;
    }
    Ok(())
}
