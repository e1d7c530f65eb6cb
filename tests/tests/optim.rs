//! The saved-state AdamW: it takes candle's AdamW steps, and a run resumed from its saved
//! state is the run that was never interrupted.
use std::sync::atomic::AtomicBool;
use wam_core::model::candle_core::{Device, Tensor, Var};
use wam_core::model::candle_nn::{AdamW, Optimizer, ParamsAdamW};
use wam_core::model::optim::{Adam, AdamParams};
use wam_core::model::samples::{EncodedEpisode, SampleSpec};
use wam_core::model::stages::{optimizer, train_stage, StageData, TrainedWam};
use wam_core::model::train::TrainOptions;
use wam_core::model::wam::WamConfig;

fn quadratic(x: &Var) -> Tensor {
    let target = Tensor::new(&[1.0f32, -2.0, 0.5], &Device::Cpu).unwrap();
    // ‖x‖² − 2 x·t (minimum at t), written so that x's gradient is built from x itself, as
    // a real model's weight gradients are built from its activations (they carry ops).
    let x = x.as_tensor();
    (x.sqr().unwrap() - (x.broadcast_mul(&target).unwrap() * 2.0).unwrap()).unwrap().sum_all().unwrap()
}

#[test]
fn adam_takes_candles_adamw_steps() {
    let init = Tensor::new(&[0.3f32, 0.1, -0.7], &Device::Cpu).unwrap();
    let (a, b) = (Var::from_tensor(&init).unwrap(), Var::from_tensor(&init).unwrap());
    let p = AdamParams { lr: 0.05, weight_decay: 0.01, ..Default::default() };
    let mut ours = Adam::new(vec![("x".into(), a.clone())], p, |_| 1.0).unwrap();
    let mut theirs = AdamW::new(vec![b.clone()], ParamsAdamW { lr: 0.05, weight_decay: 0.01, ..Default::default() }).unwrap();
    for _ in 0..20 {
        ours.step(&quadratic(&a).backward().unwrap()).unwrap();
        theirs.step(&quadratic(&b).backward().unwrap()).unwrap();
    }
    // The moments hold values, not graphs: a moment that kept its ops would chain every
    // step's gradients (and forward pass) into memory.
    assert!(ours.state().unwrap().values().all(|t| !t.track_op()));
    let (x, y) = (a.as_tensor().to_vec1::<f32>().unwrap(), b.as_tensor().to_vec1::<f32>().unwrap());
    for (x, y) in x.iter().zip(&y) {
        assert!((x - y).abs() < 1e-6, "{x} vs {y}");
    }
    // A learning-rate factor of 0 freezes a variable.
    let c = Var::from_tensor(&init).unwrap();
    let mut frozen = Adam::new(vec![("x".into(), c.clone())], p, |_| 0.0).unwrap();
    frozen.step(&quadratic(&c).backward().unwrap()).unwrap();
    assert_eq!(c.as_tensor().to_vec1::<f32>().unwrap(), init.to_vec1::<f32>().unwrap());
}

#[test]
fn the_fused_update_is_the_composed_one_to_the_bit() {
    use wam_core::model::candle_core::DType;
    for dtype in [DType::F32, DType::F64] {
        // Larger than one parallel chunk, with exact zeros among the gradients.
        let init = (Tensor::randn(0f32, 1.0, (300, 170), &Device::Cpu).unwrap() * 0.1).unwrap().to_dtype(dtype).unwrap();
        let (a, b) = (Var::from_tensor(&init).unwrap(), Var::from_tensor(&init).unwrap());
        let p = AdamParams { lr: 3e-3, weight_decay: 0.01, ..Default::default() };
        let mut fused = Adam::new(vec![("w".into(), a.clone())], p, |_| 10.0).unwrap();
        let mut composed = Adam::new(vec![("w".into(), b.clone())], p, |_| 10.0).unwrap();
        let loss = |x: &Var| (x.as_tensor().relu().unwrap().sqr().unwrap().sum_all().unwrap() + x.as_tensor().sum_all().unwrap()).unwrap();
        for _ in 0..5 {
            fused.step(&loss(&a).backward().unwrap()).unwrap();
            composed.step_composed(&loss(&b).backward().unwrap()).unwrap();
        }
        let bits = |t: &Tensor| t.flatten_all().unwrap().to_dtype(DType::F64).unwrap().to_vec1::<f64>().unwrap().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(a.as_tensor()), bits(b.as_tensor()), "{dtype:?} weights");
        let (sa, sb) = (fused.state().unwrap(), composed.state().unwrap());
        for k in ["m.w", "v.w"] {
            assert_eq!(bits(&sa[k]), bits(&sb[k]), "{dtype:?} {k}");
        }
        assert_ne!(bits(a.as_tensor()), bits(&init), "the weights moved");
    }
}

fn episodes(cfg: &WamConfig) -> Vec<EncodedEpisode> {
    (0..3)
        .map(|i| {
            let t = 12;
            let latents = Tensor::randn(0f32, 1.0, (t, cfg.latent_grid, cfg.latent_grid, cfg.latent_channels), &Device::Cpu).unwrap();
            let row = |k: usize, n: usize| (0..n).map(|j| ((i * 7 + k * 3 + j) as f32 * 0.37).sin()).collect::<Vec<f32>>();
            EncodedEpisode {
                latents,
                states: (0..t).map(|k| row(k, cfg.state_dim)).collect(),
                actions: Some((0..t).map(|k| row(k + 1, cfg.action_dim)).collect()),
                goal: 0,
                task: "transfer-bottle".into(),
                variant: "left".into(),
                setting: "orig".into(),
                table_h: 0.75,
                seed: None,
                decision_step: 0,
                draw_steps: None,
            }
        })
        .collect()
}

fn weights(m: &TrainedWam) -> Vec<f32> {
    let data = m.varmap.data().lock().unwrap();
    let mut names: Vec<_> = data.keys().cloned().collect();
    names.sort();
    names.iter().flat_map(|n| data[n].as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()).collect()
}

#[test]
fn a_run_resumed_from_its_saved_optimizer_state_is_the_uninterrupted_run() {
    let cfg = WamConfig::tiny();
    let eps = episodes(&cfg);
    let opts = TrainOptions { steps: 6, batch: 2, lr: 1e-2, min_lr: 1e-3, warmup: 1, weight_decay: 1e-4, clip: 1.0, seed: 5, action_weight: 1.0 };
    let spec = SampleSpec::uniform(2);
    let cancel = AtomicBool::new(false);
    let run = |m: &mut TrainedWam, opt: &mut Adam, stop_at: usize| {
        train_stage(m, "pretrain", StageData::Robot(&eps), &opts, &spec, opt, stop_at, &mut |_| {}, &cancel).unwrap();
    };
    let mut straight = TrainedWam::new(cfg.clone(), &Device::Cpu, 1, "").unwrap();
    let mut opt = optimizer(&straight, &opts, 1.0).unwrap();
    run(&mut straight, &mut opt, 6);

    let mut resumed = TrainedWam::new(cfg.clone(), &Device::Cpu, 1, "").unwrap();
    let mut opt = optimizer(&resumed, &opts, 1.0).unwrap();
    run(&mut resumed, &mut opt, 3);
    let state = opt.state().unwrap();
    let mut opt = optimizer(&resumed, &opts, 1.0).unwrap();
    opt.load_state(&state).unwrap();
    assert_eq!(opt.t, 3);
    run(&mut resumed, &mut opt, 6);
    assert_eq!(weights(&straight), weights(&resumed));

    // Restarting the moments instead gives another model: the test can tell them apart.
    let mut restarted = TrainedWam::new(cfg.clone(), &Device::Cpu, 1, "").unwrap();
    let mut opt = optimizer(&restarted, &opts, 1.0).unwrap();
    run(&mut restarted, &mut opt, 3);
    let mut opt = optimizer(&restarted, &opts, 1.0).unwrap();
    run(&mut restarted, &mut opt, 6);
    assert_ne!(weights(&straight), weights(&restarted));

    // A state of another model is refused and changes nothing.
    let other = TrainedWam::new(WamConfig { mlp_ratio: 3, ..cfg.clone() }, &Device::Cpu, 1, "").unwrap();
    let mut opt = optimizer(&other, &opts, 1.0).unwrap();
    let err = opt.load_state(&state).unwrap_err().to_string();
    assert!(err.contains("shape"), "{err}");
    assert_eq!(opt.t, 0);
}
