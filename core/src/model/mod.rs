//! The world-action model with test-time-training memory (DESIGN §5, paper §3 and appendix A).
//!
//! What is here so far is the paper's contribution itself, [`ttt`]: the fast-weight TTT layer of
//! eqs. 1–3, its key–value memory loss, the inner SGD step with the KVM gradient written
//! analytically (so the outer gradient through the step needs first-order autodiff only), and
//! the linear witness of appendix A. The MM-DiT around it, the autoencoder and the training
//! commands build on this module.

pub mod adapt;
pub mod ae;
pub mod kernels;
pub mod checkpoint;
pub mod meta;
pub mod openloop;
pub mod optim;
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
