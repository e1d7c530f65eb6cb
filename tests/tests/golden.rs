//! Golden outputs of the shipped model: a policy step (8 Euler steps: the action chunk and the
//! imagined future tokens) and one test-time adaptation step (the loss trace and the adapted
//! fast weights) on fixed, seeded inputs, pinned to 1e-5. Speed work must not move them.
//!
//! The file `tests/golden/shipped.json` is regenerated only when the shipped model is retrained
//! (and the commit says why): `WAM_GOLDEN_BLESS=1 cargo test --release -p wam-tests --test golden`.
use rand::SeedableRng;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use wam_core::model::adapt::{adapt, AdaptConfig};
use wam_core::model::candle_core::{Device, Tensor};
use wam_core::model::stages::TrainedWam;
use wam_core::model::wam::{randn, sample, Mode};

const TOL: f64 = 1e-5;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn flat(t: &Tensor) -> Vec<f64> {
    t.flatten_all().unwrap().to_dtype(wam_core::model::candle_core::DType::F64).unwrap().to_vec1::<f64>().unwrap()
}

/// Every pinned number, by name.
fn outputs() -> serde_json::Value {
    let dev = Device::Cpu;
    let m = TrainedWam::load(&root().join("assets/wam.safetensors"), &dev).expect("assets/wam.safetensors");
    let w = &m.wam;
    let c = &w.cfg;
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let ctx = randn(&[1, c.context_frames * c.tokens_per_frame(), c.token_dim()], &mut r, &dev).unwrap();
    // The policy's whole proprioception input (the state, and the clock or the arms' path where the model reads them).
    let state = randn(&[1, c.state_input_dim()], &mut r, &dev).unwrap();
    let goal = Tensor::new(&[2u32], &dev).unwrap();
    let clips = randn(&[4, c.video_tokens(), c.token_dim()], &mut r, &dev).unwrap();
    let g4 = Tensor::new(&[2u32; 4], &dev).unwrap();
    let cfg = AdaptConfig { steps: 1, eta: 0.01, lambda: 0.04, seed: 3, vg_weight: 1.0 };
    let (mem, trace) = adapt(w, &clips, &g4, &cfg, None, &mut |_| {}, &AtomicBool::new(false)).unwrap();
    let (video, actions) = sample(w, &ctx, None, Some(&state), &goal, Mode::Policy, Some(&mem), None, 8, 1.0, &mut rand_chacha::ChaCha8Rng::seed_from_u64(7)).unwrap();
    // The adapted memory's change from W_init: what one step wrote (W itself is mostly W_init).
    let init = w.init_fast(1).unwrap();
    let delta: Vec<f64> = mem.iter().zip(&init).flat_map(|(a, b)| a.tensors().into_iter().zip(b.tensors()).flat_map(|(x, y)| flat(&(x - y).unwrap()))).collect();
    serde_json::json!({
        "fingerprint": m.fingerprint,
        "actions": flat(&actions.unwrap()),
        "imagined": flat(&video).into_iter().step_by(7).collect::<Vec<_>>(),
        "adapt_trace": trace.iter().flat_map(|s| [s.loss_vg, s.loss_kvm]).collect::<Vec<_>>(),
        "memory_delta": delta.iter().step_by(97).map(|v| v * 1e3).collect::<Vec<_>>(),
    })
}

#[test]
fn shipped_model_outputs_match_the_golden_file() {
    let path = root().join("tests/golden/shipped.json");
    let now = outputs();
    if std::env::var("WAM_GOLDEN_BLESS").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, serde_json::to_string_pretty(&now).unwrap()).unwrap();
        eprintln!("wrote {}", path.display());
        return;
    }
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e} (WAM_GOLDEN_BLESS=1 writes it)", path.display()));
    let want: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(want["fingerprint"], now["fingerprint"], "the shipped model changed: regenerate the golden file (WAM_GOLDEN_BLESS=1) and say why in the commit");
    for key in ["actions", "imagined", "adapt_trace", "memory_delta"] {
        let (a, b) = (want[key].as_array().unwrap(), now[key].as_array().unwrap());
        assert_eq!(a.len(), b.len(), "{key}: length");
        assert!(!a.is_empty(), "{key}: empty");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= TOL * (1.0 + x.abs()), "{key}[{i}]: golden {x}, now {y}");
        }
    }
}

/// Training, `wam eval` and the workstation's jobs run the model on a thread of the compute
/// pool (`model::on_compute_pool`), the tests and `wam open-loop` on their own thread: the
/// numbers must be the same to the last bit.
#[test]
fn the_compute_pool_changes_no_number() {
    let caller = std::thread::current().id();
    let (on_pool, thread) = wam_core::model::on_compute_pool(|| (outputs(), std::thread::current().id()));
    assert_ne!(thread, caller, "on_compute_pool ran its closure on the calling thread");
    assert_eq!(on_pool, outputs());
}
