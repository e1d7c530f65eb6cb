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

/// The variable candle (and rayon) read for the number of compute threads.
pub const THREADS_VAR: &str = "RAYON_NUM_THREADS";

/// Which of [`CANDLE_SPIN_VAR`] and [`THREADS_VAR`] [`tune_candle_env`] set (the user had not).
static SET_HERE: std::sync::Mutex<Vec<&'static str>> = std::sync::Mutex::new(Vec::new());

/// Sets two environment variables candle reads, unless the user set them; call it first thing
/// in `main`, before any thread starts.
///
/// - [`CANDLE_SPIN_VAR`] = 100: candle runs its binary maps on a pool of its own beside rayon's,
///   whose threads spin 25 000 times after every job; with a map every few hundred microseconds
///   they never sleep, and on two cores that spinning took 30 % of a training run's CPU samples
///   (`perf`) from the compute pool's second thread. With 100 spins the same 100 pretraining
///   steps took 14 s instead of 17–18 s, with the same losses to the last digit.
/// - [`THREADS_VAR`] = the number candle computes by default (physical cores). Unset, candle
///   computes it again at *every* matmul: on a machine whose cores all have the same capacity
///   that means opening and parsing `/proc/cpuinfo` (`num_cpus::get_physical`), 6 % of a
///   rollout's CPU samples in the kernel formatting that file. Set, it is one variable lookup;
///   candle's GEMMs get the same thread count as before, and rayon's pool (which would size
///   itself by logical CPUs) the same number, which differs only with SMT.
pub fn tune_candle_env() {
    let mut set = SET_HERE.lock().unwrap_or_else(|e| e.into_inner());
    if std::env::var_os(CANDLE_SPIN_VAR).is_none() {
        std::env::set_var(CANDLE_SPIN_VAR, "100");
        set.push(CANDLE_SPIN_VAR);
    }
    if std::env::var_os(THREADS_VAR).is_none() {
        std::env::set_var(THREADS_VAR, candle_core::utils::get_num_threads().to_string());
        set.push(THREADS_VAR);
    }
}

/// The variables this process set itself in [`tune_candle_env`] (another build run as a child
/// for a comparison should not inherit them).
pub fn candle_env_set_here() -> Vec<&'static str> {
    SET_HERE.lock().unwrap_or_else(|e| e.into_inner()).clone()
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
