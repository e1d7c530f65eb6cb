//! A skill memory on disk: the adapted fast weights {W_N^(ℓ)} of every TTT block in one
//! safetensors file, with the fingerprint of the model they belong to and the adaptation's
//! settings and losses in the header. (The memory library of DESIGN §6 builds on this file.)

use super::checkpoint::{self, CheckpointError};
use super::ttt::FastWeights;
use candle_core::{DType, Device, Tensor};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Checkpoint kind of a memory.
pub const KIND: &str = "wam-memory";

/// Writes a memory; `model_fingerprint` names the WAM it was adapted in.
pub fn save(path: &Path, fast: &[FastWeights], model_fingerprint: &str, meta: &BTreeMap<String, String>) -> Result<String, CheckpointError> {
    let mut t = HashMap::new();
    for (i, f) in fast.iter().enumerate() {
        t.insert(format!("ttt{i}.w1"), f.w1.clone());
        if let Some(w2) = &f.w2 {
            t.insert(format!("ttt{i}.w2"), w2.clone());
        }
    }
    let mut extra = meta.clone();
    extra.insert("model_fingerprint".into(), model_fingerprint.into());
    extra.insert("layers".into(), fast.len().to_string());
    checkpoint::save(path, KIND, "{}", &t, &extra)
}

/// Reads a memory made for the model with `model_fingerprint`; a memory of another model is
/// refused with a message naming both.
pub fn load(path: &Path, model_fingerprint: &str, device: &Device) -> Result<(Vec<FastWeights>, BTreeMap<String, String>), CheckpointError> {
    let (h, mut t) = checkpoint::load(path, KIND, device, DType::F32)?;
    let theirs = h.extra.get("model_fingerprint").cloned().unwrap_or_default();
    if theirs != model_fingerprint {
        return Err(CheckpointError::Mismatch(
            path.into(),
            format!("this memory was adapted in model {theirs}, but the loaded model is {model_fingerprint}; adapt it again with this model"),
        ));
    }
    let n: usize = h.extra.get("layers").and_then(|s| s.parse().ok()).unwrap_or(0);
    let mut fast = Vec::with_capacity(n);
    for i in 0..n {
        let w1: Tensor = t.remove(&format!("ttt{i}.w1")).ok_or_else(|| CheckpointError::Mismatch(path.into(), format!("ttt{i}.w1 missing")))?;
        fast.push(FastWeights { w1, w2: t.remove(&format!("ttt{i}.w2")) });
    }
    Ok((fast, h.extra))
}
