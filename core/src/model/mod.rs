//! The world-action model with its test-time-training memory (paper §3 and appendix A), on
//! candle, CPU:
//!
//! - [`wam`]: the MM-DiT (video and action experts, joint attention, AdaLN), flow matching and
//!   the Euler sampler; [`ttt`]: the fast-weight TTT layer of eqs. 1–5, its key–value memory
//!   loss with the analytic inner gradient, and the linear witness; [`kernels`]: fused CPU ops.
//! - Training: [`samples`] (episodes encoded once into latents, batches), [`train`] (schedule,
//!   clipping, logs), [`optim`] (AdamW with saved state), [`stages`] (pretrain, meta-train, the
//!   baselines, and the checkpoint they write), [`meta`] (the inner loop of meta-training),
//!   [`checkpoint`] (files and fingerprints), [`ae`] (the frozen frame autoencoder).
//! - Use: [`adapt`] (test-time adaptation and the memory diagnostics), [`pipeline`] (human
//!   videos → memory, the one path every front end adapts through), [`policy`] (the
//!   closed-loop policy and imagined previews), [`openloop`] (open-loop accuracy).

pub mod adapt;
pub mod ae;
pub mod checkpoint;
pub mod kernels;
pub mod meta;
pub mod openloop;
pub mod optim;
pub mod pipeline;
pub mod policy;
pub mod samples;
pub mod stages;
pub mod train;
pub mod ttt;
pub mod wam;

pub use candle_core;
pub use candle_nn;

use candle_core::{Result, Tensor};
use candle_nn::VarMap;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// Overwrites every variable of a VarMap with normal draws from a seeded RNG, in name order, with
/// the standard deviation `std(name, dims)` (0 gives zeros). Candle's own initialisers draw
/// from an unseeded RNG; this keeps "same seed, same model" true.
pub fn seeded_init(varmap: &VarMap, seed: u64, std: impl Fn(&str, &[usize]) -> f64) -> Result<()> {
    let data = varmap.data().lock().map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let s = std(name, &dims);
        let n: usize = dims.iter().product();
        let vals: Vec<f32> = if s > 0.0 {
            let d = Normal::new(0.0, s).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            (0..n).map(|_| d.sample(&mut rng) as f32).collect()
        } else {
            vec![0.0; n]
        };
        var.set(&Tensor::from_vec(vals, dims.as_slice(), var.device())?.to_dtype(var.dtype())?)?;
    }
    Ok(())
}
