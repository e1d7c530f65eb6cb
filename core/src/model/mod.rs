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

/// The variable candle reads, once, for how many times its elementwise worker threads spin
/// (`pause`) after each job before they sleep.
pub const CANDLE_SPIN_VAR: &str = "CANDLE_BARRIER_POOL_SPIN_LIMIT";

/// Whether [`limit_candle_spin`] set [`CANDLE_SPIN_VAR`] (the user had not).
static CANDLE_SPIN_SET_HERE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Makes candle's elementwise worker threads sleep soon after each job. Candle runs its binary
/// maps on a pool of its own beside rayon's, whose threads spin 25 000 times after every job:
/// with a map every few hundred microseconds they never sleep, and on two cores that spinning
/// took 30 % of a training run's CPU samples (`perf`) from the compute pool's second thread.
/// With 100 spins the same 100 pretraining steps took 14 s instead of 17–18 s, with the same
/// losses to the last digit. Call it first thing in `main`, before any thread starts (it sets an
/// environment variable); a value the user set is kept.
pub fn limit_candle_spin() {
    if std::env::var_os(CANDLE_SPIN_VAR).is_none() {
        std::env::set_var(CANDLE_SPIN_VAR, "100");
        CANDLE_SPIN_SET_HERE.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

/// Whether this process set [`CANDLE_SPIN_VAR`] itself (so another build run as a child for a
/// comparison should not inherit it).
pub fn candle_spin_set_here() -> bool {
    CANDLE_SPIN_SET_HERE.load(std::sync::atomic::Ordering::Relaxed)
}

/// Stack of the compute pool's threads: candle's backward pass walks the graph recursively, and
/// a second-order meta-training graph is deep (the main thread's 8 MiB; rayon's default is 2).
const COMPUTE_STACK: usize = 64 << 20;

/// Runs `f` on a thread of rayon's global pool, the one candle's GEMMs and our kernels split
/// their work over. Called from outside the pool, every parallel op hands its work to the pool
/// and sleeps, and between ops the workers spin, waiting for more, while the caller runs the
/// single-threaded ops (candle's elementwise maps): three busy threads on two cores. Run on a
/// worker, the caller is one of the pool's threads and takes its share of each parallel op.
/// Training, `wam bench model`, each `wam eval` worker and each workstation job run here; at
/// most as many callers as the pool has threads run at once (the others wait for a thread), so
/// nothing run here may wait for another caller.
pub fn on_compute_pool<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    // Fails only when the pool already exists (built by an earlier call or a first parallel
    // op); that pool is then used as it is.
    let _ = rayon::ThreadPoolBuilder::new().stack_size(COMPUTE_STACK).thread_name(|i| format!("wam-compute-{i}")).build_global();
    let mut out = None;
    rayon::scope(|_| out = Some(f()));
    out.expect("rayon::scope runs its closure before it returns")
}
