//! The MM-DiT world-action model: shapes in both modes, gradients reach every parameter, the
//! TTT residual touches the video stream only, a tiny model overfits, and seeds reproduce.
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use wam_core::model::candle_core::{DType, Device, Tensor};
use wam_core::model::candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use wam_core::model::ttt::FastWeights;
use wam_core::model::wam::{flow_loss, patchify, randn, unpatchify, FlowBatch, Mode, Wam, WamConfig, WamInput};

fn model(seed: u64, all_random: bool) -> (VarMap, Wam) {
    let vm = VarMap::new();
    let w = Wam::new(WamConfig::tiny(), VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    if all_random {
        wam_core::model::seeded_init(&vm, seed, |_, _| 0.2).unwrap();
    } else {
        wam_core::model::seeded_init(&vm, seed, Wam::init_std).unwrap();
    }
    (vm, w)
}

struct Data {
    video: Tensor,
    state: Tensor,
    actions: Tensor,
    goal: Tensor,
}

fn data(seed: u64) -> Data {
    data_for(&WamConfig::tiny(), seed)
}

fn data_for(c: &WamConfig, seed: u64) -> Data {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let d = &Device::Cpu;
    Data {
        video: randn(&[2, c.video_tokens(), c.token_dim()], &mut r, d).unwrap(),
        state: randn(&[2, c.state_dim], &mut r, d).unwrap(),
        actions: randn(&[2, c.chunk, c.action_dim], &mut r, d).unwrap(),
        goal: Tensor::new(&[0u32, (c.goals - 1) as u32], d).unwrap(),
    }
}

fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn input<'a>(d: &'a Data, t: &'a Tensor, mode: Mode) -> WamInput<'a> {
    WamInput { video: &d.video, state: Some(&d.state), actions: Some(&d.actions), t, goal: &d.goal, mode, context: None }
}

/// A randomly initialised tiny model, a batch of inputs, and its context frames' tokens.
fn sampler_inputs() -> (Wam, Data, Tensor) {
    let (_, w) = model(3, true);
    let d = data(4);
    let ctx = d.video.narrow(1, 0, w.cfg.context_frames * w.cfg.tokens_per_frame()).unwrap();
    (w, d, ctx)
}

#[test]
fn the_sampler_temperature_scales_its_starting_noise() {
    use wam_core::model::wam::sample;
    let (w, d, ctx) = sampler_inputs();
    let run = |temperature: f64, seed: u64| {
        let (v, a) = sample(&w, &ctx, None, Some(&d.state), &d.goal, Mode::Policy, None, None, 3, temperature, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
        (flat(&v), flat(&a.unwrap()))
    };
    // At 0 the flow starts at the noise's centre: one chunk whatever the seed; at 1 seeds differ.
    assert_eq!(run(0.0, 1), run(0.0, 2));
    assert_ne!(run(1.0, 1), run(1.0, 2));
    // Between them a smaller temperature lands nearer the deterministic chunk.
    let dist = |x: &(Vec<f32>, Vec<f32>), y: &(Vec<f32>, Vec<f32>)| x.1.iter().zip(&y.1).map(|(a, b)| (a - b).powi(2)).sum::<f32>();
    let centre = run(0.0, 1);
    assert!(dist(&run(0.3, 1), &centre) < dist(&run(1.0, 1), &centre));
}

#[test]
fn memory_guidance_extrapolates_from_the_unwritten_memory() {
    use wam_core::model::wam::{sample, Guidance};
    let (w, d, ctx) = sampler_inputs();
    let init = w.init_fast(1).unwrap();
    // A written memory: W_init moved by a fixed pattern (any change the read-out sees).
    let written: Vec<FastWeights> = init.iter().map(|f| f.sgd(&FastWeights { w1: f.w1.ones_like().unwrap(), w2: f.w2.as_ref().map(|t| t.ones_like().unwrap()) }, 0.3).unwrap()).collect();
    let run = |mem: &[FastWeights], weight: Option<f64>, steps: usize| {
        let g = weight.map(|weight| Guidance { reference: &init, weight });
        let (v, a) = sample(&w, &ctx, None, Some(&d.state), &d.goal, Mode::Policy, Some(mem), g, steps, 1.0, &mut ChaCha8Rng::seed_from_u64(9)).unwrap();
        (flat(&v), flat(&a.unwrap()))
    };
    // Weight 1 is the plain sampler, to the bit; weight 0 samples the reference's flow.
    let plain = sample(&w, &ctx, None, Some(&d.state), &d.goal, Mode::Policy, Some(&written), None, 3, 1.0, &mut ChaCha8Rng::seed_from_u64(9)).unwrap();
    assert_eq!(run(&written, Some(1.0), 3), (flat(&plain.0), flat(&plain.1.unwrap())));
    let close = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(a, b)| (a - b).abs() < 1e-5);
    let (r0, r) = (run(&written, Some(0.0), 3), run(&init, None, 3));
    assert!(close(&r0.0, &r.0) && close(&r0.1, &r.1));
    // One Euler step lands at x₀ + v_ref + w (v_mem − v_ref): affine in w, so w = 2 is as far
    // beyond w = 1 as w = 1 is beyond w = 0 — and the memory does move the imagined frames (the
    // tiny model's one TTT block is its last, so its chunk reads no memory).
    let one = |weight| {
        let (v, a) = run(&written, Some(weight), 1);
        v.into_iter().chain(a).collect::<Vec<f32>>()
    };
    let (a0, a1, a2) = (one(0.0), one(1.0), one(2.0));
    assert!(a0.iter().zip(&a1).any(|(x, y)| (x - y).abs() > 1e-3), "the written memory should change the sample");
    for ((x0, x1), x2) in a0.iter().zip(&a1).zip(&a2) {
        assert!((x2 - x1 - (x1 - x0)).abs() < 1e-4, "{x0} {x1} {x2}");
    }
}

#[test]
fn shapes_in_both_modes_and_patchify_round_trip() {
    let (_, w) = model(0, false);
    let c = w.cfg.clone();
    let d = data(1);
    let t = Tensor::new(&[0.3f32, 0.8], &Device::Cpu).unwrap();
    let out = w.forward(&input(&d, &t, Mode::Policy), None).unwrap();
    // Only the future tokens are predicted.
    assert_eq!(out.video.dims(), &[2, c.future_frames * c.tokens_per_frame(), c.token_dim()]);
    assert_eq!(out.actions.unwrap().dims(), &[2, c.chunk, c.action_dim]);
    let vg = w.forward(&WamInput { state: None, actions: None, ..input(&d, &t, Mode::VideoGen) }, None).unwrap();
    assert!(vg.actions.is_none() && vg.action_inputs.is_empty());
    assert!(w.forward(&WamInput { state: None, ..input(&d, &t, Mode::Policy) }, None).is_err(), "policy mode needs a state");
    let lat = randn(&[2, 3, 4, 4, 2], &mut ChaCha8Rng::seed_from_u64(2), &Device::Cpu).unwrap();
    let tok = patchify(&lat, 2).unwrap();
    assert_eq!(tok.dims(), &[2, 12, 8]);
    assert_eq!(flat(&unpatchify(&tok, 3, 4, 2).unwrap()), flat(&lat));
}

#[test]
fn every_parameter_of_every_preset_gets_a_finite_nonzero_gradient() {
    for cfg in [WamConfig::tiny(), WamConfig::cpu_small()] {
        let vm = VarMap::new();
        let w = Wam::new(cfg.clone(), VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        // All parameters non-zero (AdaLN-Zero would otherwise hide every gate's inputs).
        wam_core::model::seeded_init(&vm, 3, |_, dims| (0.5 / dims[0] as f64).sqrt()).unwrap();
        let d = data_for(&cfg, 4);
        let mut r = ChaCha8Rng::seed_from_u64(5);
        // Fast weights adapted on context tokens, so θ_K, θ_V and W_init are on the path too.
        let kv = wam_core::model::adapt::context_keys_values(&w, &d.video, &d.goal).unwrap();
        let fast: Vec<FastWeights> = kv.iter().zip(w.init_fast(2).unwrap()).map(|((layer, k, v), w0)| wam_core::model::ttt::adapt_kvm(layer, &w0, k, v, 1, 0.1, 1.0).unwrap()).collect();
        let batch = FlowBatch { video: &d.video, state: Some(&d.state), actions: Some(&d.actions), goal: &d.goal, context: None };
        let (lv, la) = flow_loss(&w, &batch, Mode::Policy, Some(&fast), &mut r).unwrap();
        let grads = (lv + la.unwrap()).unwrap().backward().unwrap();
        let data = vm.data().lock().unwrap();
        for (name, var) in data.iter() {
            let g = flat(grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name}: no gradient")));
            assert!(g.iter().all(|x| x.is_finite()), "{name}: non-finite gradient");
            assert!(g.iter().any(|x| *x != 0.0), "{name}: zero gradient");
        }
    }
}

#[test]
fn the_ttt_residual_touches_the_video_stream_only() {
    let (_, w) = model(6, true);
    let d = data(7);
    let t = Tensor::new(&[0.5f32, 0.5], &Device::Cpu).unwrap();
    let inp = input(&d, &t, Mode::Policy);
    let w0 = w.init_fast(2).unwrap();
    let w1: Vec<FastWeights> = w0.iter().map(|f| FastWeights { w1: (&f.w1 + 0.5).unwrap(), w2: f.w2.as_ref().map(|x| (x * 3.0).unwrap()) }).collect();
    let (a, b) = (w.forward(&inp, Some(&w0)).unwrap(), w.forward(&inp, Some(&w1)).unwrap());
    // The tiny model's TTT branch sits on the last block: the video output changes, the action
    // stream does not (no later block carries the change to it through joint attention).
    assert_ne!(flat(&a.video), flat(&b.video));
    assert_eq!(flat(a.actions.as_ref().unwrap()), flat(b.actions.as_ref().unwrap()));
    // With the branch on the first block, the action stream is untouched by block 0 itself and
    // changes only through the joint attention of block 1.
    let mut cfg = WamConfig::tiny();
    if let Some((_, blocks)) = cfg.ttt.as_mut() {
        *blocks = vec![0];
    }
    let vm = VarMap::new();
    let w = Wam::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    wam_core::model::seeded_init(&vm, 8, |_, _| 0.2).unwrap();
    let (a, b) = (w.forward(&inp, Some(&w0)).unwrap(), w.forward(&inp, Some(&w1)).unwrap());
    assert_eq!(flat(&a.block_inputs[0]), flat(&b.block_inputs[0]));
    assert_ne!(flat(&a.block_inputs[1]), flat(&b.block_inputs[1]), "block 0's video output moved");
    assert_eq!(flat(&a.action_inputs[1]), flat(&b.action_inputs[1]), "block 0's action output did not");
    assert_ne!(flat(a.actions.as_ref().unwrap()), flat(b.actions.as_ref().unwrap()), "block 1 mixes it in");
    // Without fast weights the branch is off: same as θ_O = 0 at initialisation.
    let (_, fresh) = model(9, false);
    let off = fresh.forward(&inp, None).unwrap();
    let on = fresh.forward(&inp, Some(&fresh.init_fast(2).unwrap())).unwrap();
    assert_eq!(flat(&off.video), flat(&on.video));
}

#[test]
fn a_tiny_wam_overfits_one_batch_and_seeds_reproduce() {
    let run = |seed: u64| -> Vec<f64> {
        let (vm, w) = model(seed, false);
        let d = data(10);
        let mut opt = AdamW::new(vm.all_vars(), ParamsAdamW { lr: 3e-3, ..Default::default() }).unwrap();
        let mut r = ChaCha8Rng::seed_from_u64(11);
        let batch = FlowBatch { video: &d.video, state: Some(&d.state), actions: Some(&d.actions), goal: &d.goal, context: None };
        (0..300)
            .map(|_| {
                let (lv, la) = flow_loss(&w, &batch, Mode::Policy, None, &mut r).unwrap();
                let loss = (lv + la.unwrap()).unwrap();
                opt.backward_step(&loss).unwrap();
                loss.to_scalar::<f32>().unwrap() as f64
            })
            .collect()
    };
    let a = run(12);
    let first = a[..20].iter().sum::<f64>() / 20.0;
    let last = a[a.len() - 20..].iter().sum::<f64>() / 20.0;
    assert!(last < first / 3.0, "flow-matching loss should fall: {first:.3} → {last:.3}");
    assert_eq!(a, run(12), "same seed, same run");
}

#[test]
fn one_test_time_step_lowers_the_objective_and_changes_only_fast_weights() {
    use std::sync::atomic::AtomicBool;
    use wam_core::model::adapt::{adapt, adapt_losses, AdaptConfig};
    let (vm, w) = model(13, true);
    let d = data(14);
    let snapshot = |vm: &VarMap| -> Vec<(String, Vec<f32>)> {
        let mut v: Vec<_> = vm.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), flat(v.as_tensor()))).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    };
    let before = snapshot(&vm);
    let cfg = AdaptConfig { steps: 1, eta: 0.01, lambda: 0.04, seed: 15, vg_weight: 1.0 };
    let mut seen = Vec::new();
    let (mem, trace) = adapt(&w, &d.video, &d.goal, &cfg, None, &mut |s| seen.push(*s), &AtomicBool::new(false)).unwrap();
    assert_eq!(trace.len(), 2);
    assert_eq!(seen, trace, "every step is reported as it happens");
    assert!(trace[0].loss_kvm > 0.0 && trace[0].loss_vg > 0.0);
    // The same objective (same noise) before and after the step.
    let w0 = w.init_fast(1).unwrap();
    let lam = |f: &[FastWeights]| {
        let (a, b) = adapt_losses(&w, &d.video, &d.goal, f, cfg.seed).unwrap();
        a.to_scalar::<f32>().unwrap() as f64 + cfg.lambda * b.to_scalar::<f32>().unwrap() as f64
    };
    let (l0, l1) = (lam(&w0), lam(&mem));
    assert!((l0 - trace[0].total).abs() < 1e-5, "{l0} vs {}", trace[0].total);
    assert!(l1 < l0, "one step lowers L_adapt: {l0} → {l1}");
    assert_ne!(flat(&mem[0].w1), flat(&w0[0].w1), "the fast weights moved");
    assert_eq!(before, snapshot(&vm), "no slow parameter changed");
    // Cancelling before the first update returns W_init.
    let (m2, t2) = adapt(&w, &d.video, &d.goal, &AdaptConfig { steps: 5, ..cfg }, None, &mut |_| {}, &AtomicBool::new(true)).unwrap();
    assert_eq!(t2.len(), 1);
    assert_eq!(flat(&m2[0].w1), flat(&w0[0].w1));
}

#[test]
fn a_wam_checkpoint_round_trips_with_identical_outputs() {
    use wam_core::model::stages::TrainedWam;
    let dir = tempfile::tempdir().unwrap();
    let mut m = TrainedWam::new(WamConfig::tiny(), &Device::Cpu, 16, "abc").unwrap();
    wam_core::model::seeded_init(&m.varmap, 17, |_, _| 0.2).unwrap();
    let p = dir.path().join("wam.safetensors");
    let fp = m.save(&p, &Default::default()).unwrap();
    let back = TrainedWam::load(&p, &Device::Cpu).unwrap();
    assert_eq!((back.fingerprint.as_deref(), back.ae_fingerprint.as_str()), (Some(fp.as_str()), "abc"));
    let d = data(18);
    let t = Tensor::new(&[0.4f32, 0.9], &Device::Cpu).unwrap();
    let fast = m.wam.init_fast(2).unwrap();
    let (a, b) = (m.wam.forward(&input(&d, &t, Mode::Policy), Some(&fast)).unwrap(), back.wam.forward(&input(&d, &t, Mode::Policy), Some(&back.wam.init_fast(2).unwrap())).unwrap());
    assert_eq!(flat(&a.video), flat(&b.video));
    assert_eq!(flat(a.actions.as_ref().unwrap()), flat(b.actions.as_ref().unwrap()));
    // An autoencoder checkpoint is not a WAM.
    assert!(wam_core::model::ae::TrainedAe::load(&p, &Device::Cpu).is_err());
    // The frame stride it was trained with travels in the checkpoint; configurations from
    // before it was recorded (no key: 4, which is also not written) read as 4.
    assert_eq!(back.wam.cfg.frame_stride, 4);
    assert!(!serde_json::to_string(&WamConfig::tiny()).unwrap().contains("frame_stride"));
    let mut two = TrainedWam::new(WamConfig { frame_stride: 2, ..WamConfig::tiny() }, &Device::Cpu, 16, "abc").unwrap();
    let p2 = dir.path().join("two.safetensors");
    two.save(&p2, &Default::default()).unwrap();
    assert_eq!(TrainedWam::load(&p2, &Device::Cpu).unwrap().wam.cfg.frame_stride, 2);
    let mut zero = TrainedWam::new(WamConfig { frame_stride: 0, ..WamConfig::tiny() }, &Device::Cpu, 16, "abc").unwrap();
    let p0 = dir.path().join("zero.safetensors");
    zero.save(&p0, &Default::default()).unwrap();
    let e = TrainedWam::load(&p0, &Device::Cpu).err().expect("a stride of 0 is refused").to_string();
    assert!(e.contains("frame_stride 0") && e.contains("zero.safetensors"), "{e}");
}

#[test]
fn an_icl_model_reads_human_clips_in_context_and_refuses_bad_ones() {
    let cfg = WamConfig { icl_clips: 2, ..WamConfig::tiny() };
    let vm = VarMap::new();
    let w = Wam::new(cfg.clone(), VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    wam_core::model::seeded_init(&vm, 3, |_, _| 0.2).unwrap();
    let d = data_for(&cfg, 4);
    let mut r = ChaCha8Rng::seed_from_u64(5);
    let human = randn(&[2, 2 * cfg.video_tokens(), cfg.token_dim()], &mut r, &Device::Cpu).unwrap();
    let other = randn(&[2, 2 * cfg.video_tokens(), cfg.token_dim()], &mut r, &Device::Cpu).unwrap();
    let t = Tensor::new(&[0.3f32, 0.8], &Device::Cpu).unwrap();
    let with = |h: Option<&Tensor>| w.forward(&WamInput { context: h, ..input(&d, &t, Mode::Policy) }, None);
    let (a, b, none) = (with(Some(&human)).unwrap(), with(Some(&other)).unwrap(), with(None).unwrap());
    // The context is read (other clips, other actions) but never predicted: outputs keep their shapes.
    assert_eq!(a.video.dims(), &[2, cfg.future_frames * cfg.tokens_per_frame(), cfg.token_dim()]);
    assert_eq!(a.block_inputs[0].dims(), none.block_inputs[0].dims());
    let diff = |x: &Tensor, y: &Tensor| flat(&(x - y).unwrap().abs().unwrap()).into_iter().fold(0f32, f32::max);
    assert!(diff(a.actions.as_ref().unwrap(), b.actions.as_ref().unwrap()) > 1e-4);
    assert!(diff(&a.video, &none.video) > 1e-4);
    // Every parameter, the context marker included, learns from a batch with context.
    let batch = FlowBatch { video: &d.video, state: Some(&d.state), actions: Some(&d.actions), goal: &d.goal, context: Some(&human) };
    let (lv, la) = flow_loss(&w, &batch, Mode::Policy, None, &mut ChaCha8Rng::seed_from_u64(6)).unwrap();
    let grads = (lv + la.unwrap()).unwrap().backward().unwrap();
    let vars = vm.data().lock().unwrap();
    let g = grads.get(vars["context_emb"].as_tensor()).expect("the context marker gets a gradient");
    assert!(flat(g).iter().any(|x| x.abs() > 0.0));
    drop(vars);
    // A context that is not whole clips, or a model that has no context, is refused.
    let cut = human.narrow(1, 0, cfg.video_tokens() + 1).unwrap();
    assert!(with(Some(&cut)).err().unwrap().to_string().contains("whole number"));
    let (_, plain) = model(0, false);
    let e = plain.forward(&WamInput { context: Some(&human), ..input(&d, &t, Mode::Policy) }, None).err().unwrap();
    assert!(e.to_string().contains("not an icl model"), "{e}");
}

#[test]
fn proprioception_is_standardised_relative_to_the_table_and_old_models_keep_theirs() {
    use wam_core::model::wam::{state_on_table, StateNorm};
    // Two arms' (x, y, z, yaw, grip) on a table 0.80 m high.
    let s = [0.1f32, 0.2, 0.95, 0.0, 1.0, -0.1, 0.3, 0.85, 0.0, 0.0];
    let on = state_on_table(&s, 0.80);
    assert!((on[2] - 0.15).abs() < 1e-6 && (on[7] - 0.05).abs() < 1e-6 && on[0] == 0.1);
    let states = vec![on.clone(), state_on_table(&[0.3, 0.0, 0.90, 0.0, 0.0, 0.1, 0.1, 0.80, 0.0, 1.0], 0.75)];
    let n = StateNorm::of(&states, 10);
    assert!((n.mean[0] - 0.2).abs() < 1e-6 && (n.std[0] - 0.1).abs() < 1e-6);
    assert_eq!(n.std[3], StateNorm::MIN_STD, "a constant dimension is not blown up");
    let cfg = WamConfig { state_norm: Some(n), ..WamConfig::cpu_small() };
    let x = cfg.normalize_state(&s, 0.80);
    assert!((x[0] + 1.0).abs() < 1e-5 && x[3] == 0.0, "{x:?}");
    // The same pose on a table 5 cm higher is the same input: heights are the robot's own.
    let up: Vec<f32> = s.iter().enumerate().map(|(i, v)| if i % 5 == 2 { v + 0.05 } else { *v }).collect();
    assert!(cfg.normalize_state(&up, 0.85).iter().zip(&x).all(|(a, b)| (a - b).abs() < 1e-5));
    // A checkpoint without statistics keeps the old input: heights less 0.75 m.
    let old = WamConfig::cpu_small().normalize_state(&s, 0.80);
    assert!((old[2] - 0.20).abs() < 1e-6 && old[0] == 0.1);
}

#[test]
fn an_oracle_goal_names_task_and_variant() {
    use wam_core::model::samples::{goal_index, variant_goal_count};
    use wam_core::sim::Task;
    let oracle = WamConfig { variant_goals: true, goals: variant_goal_count(), ..WamConfig::cpu_small() };
    let plain = WamConfig::cpu_small();
    let mut seen = std::collections::HashSet::new();
    for t in Task::ALL {
        for v in 0..t.variants().len() {
            assert!(seen.insert(goal_index(&oracle, t.name(), v)), "one goal per task × variant");
            assert_eq!(goal_index(&plain, t.name(), v), goal_index(&plain, t.name(), 0), "a plain goal ignores the variant");
        }
    }
    assert_eq!(seen.len(), variant_goal_count());
    assert!(seen.iter().all(|g| (*g as usize) < oracle.goals));
}

#[test]
fn a_variant_at_ttt_oracle_gets_its_variant_only_where_a_memory_read_enters() {
    use wam_core::model::samples::{goal_index, variant_goal_count};
    let mut cfg = WamConfig { variant_goals: true, goals: variant_goal_count(), variant_at_ttt: true, ..WamConfig::tiny() };
    // The TTT branch on the first block, so that what it adds can reach the actions through
    // the second block's joint attention.
    cfg.ttt.as_mut().unwrap().1 = vec![0];
    let vm = VarMap::new();
    let w = Wam::new(cfg.clone(), VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    wam_core::model::seeded_init(&vm, 3, |_, _| 0.2).unwrap();
    let d = data_for(&cfg, 4);
    let t = Tensor::new(&[0.3f32, 0.8], &Device::Cpu).unwrap();
    let run = |v: usize| {
        let g = goal_index(&cfg, "deliver-drink", v);
        let goal = Tensor::new(&[g, g], &Device::Cpu).unwrap();
        w.forward(&WamInput { goal: &goal, ..input(&d, &t, Mode::Policy) }, None).unwrap()
    };
    let (a, b) = (run(0), run(1));
    // The conditioning sees the task alone: the first block's outputs for the two variants
    // differ by one vector, the same at every token.
    let diff = (&a.block_outputs[0] - &b.block_outputs[0]).unwrap();
    let first = diff.narrow(1, 0, 1).unwrap();
    let spread = flat(&diff.broadcast_sub(&first).unwrap()).iter().fold(0f32, |m, x| m.max(x.abs()));
    let size = flat(&first).iter().fold(0f32, |m, x| m.max(x.abs()));
    assert!(size > 1e-3, "the two variants' vectors differ ({size})");
    assert!(spread < 1e-5 * size.max(1.0), "the variant enters as one added vector, not through the conditioning (spread {spread})");
    let moved = flat(&(a.actions.as_ref().unwrap() - b.actions.as_ref().unwrap()).unwrap()).iter().fold(0f32, |m, x| m.max(x.abs()));
    assert!(moved > 1e-4, "the variant reaches the actions ({moved})");
    // A model without the diagnostic keeps its configuration (and so its fingerprint) as before.
    assert!(!serde_json::to_string(&WamConfig::cpu_small()).unwrap().contains("variant_at_ttt"));
}

/// A recorded deliver-drink/left/orig episode of synthetic latents, states and actions.
fn recorded(latents: Tensor, states: Vec<Vec<f32>>, actions: Vec<Vec<f32>>) -> wam_core::model::samples::EncodedEpisode {
    wam_core::model::samples::EncodedEpisode {
        latents,
        states,
        actions: Some(actions),
        goal: 0,
        task: "deliver-drink".into(),
        variant: "left".into(),
        setting: "orig".into(),
        table_h: 0.75,
        seed: None,
        decision_step: 0,
        draw_steps: None,
    }
}

#[test]
fn open_loop_scores_an_untrained_policy_as_worse_than_the_mean_action() {
    use wam_core::model::openloop::open_loop_with;
    use wam_core::model::samples::{EncodedEpisode, SampleSpec};
    let cfg = WamConfig { latent_channels: 8, latent_grid: 8, patch: 4, action_dim: 10, state_dim: 10, goals: 5, ..WamConfig::tiny() };
    let vm = VarMap::new();
    let w = Wam::new(cfg.clone(), VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    wam_core::model::seeded_init(&vm, 1, Wam::init_std).unwrap();
    let mut r = ChaCha8Rng::seed_from_u64(2);
    let eps: Vec<EncodedEpisode> = (0..3)
        .map(|e| {
            let t = 30;
            let acts: Vec<Vec<f32>> = (0..t).map(|i| (0..10).map(|k| if k % 5 == 4 { (i > 15) as u8 as f32 } else { 0.02 * ((i + k + e) as f32 * 0.7).sin() }).collect()).collect();
            recorded(randn(&[t, 8, 8, 8], &mut r, &Device::Cpu).unwrap(), vec![vec![0.0; 10]; t], acts)
        })
        .collect();
    let o = open_loop_with(&w, &eps, &SampleSpec::uniform(2), 40, 4, 1.0, 1, &|_| None, 0).unwrap();
    assert_eq!(o.examples, 40);
    // Zero-initialised output heads predict no velocity: the "chunk" is the sampler's noise,
    // whose error is the noise plus the actions' own spread — worse than the mean everywhere.
    assert!(o.chunk.iter().chain(&o.first).all(|v| *v > 1.0), "{o:?}");
    assert!((0.0..=1.0).contains(&o.grip_sign_error));

    // Two memories on the same examples and noise: the same memory twice moves nothing and
    // scores as open_loop_with does; memories that differ move the actions (all weights random, so
    // the TTT branch and the action head are live).
    use wam_core::model::openloop::open_loop_contrast;
    wam_core::model::seeded_init(&vm, 1, |_, _| 0.2).unwrap();
    let w0 = w.init_fast(1).unwrap();
    let other: Vec<FastWeights> = w0.iter().map(|f| FastWeights { w1: (&f.w1 * 3.0).unwrap(), w2: f.w2.clone() }).collect();
    let same = open_loop_contrast(&w, &eps, &SampleSpec::uniform(2), 12, 2, 1.0, &|_| Some(w0.clone()), &|_| Some(w0.clone()), 5).unwrap();
    assert_eq!(same.moved, [0.0; 5]);
    assert_eq!(same.a, same.b);
    assert_eq!(same.a, open_loop_with(&w, &eps, &SampleSpec::uniform(2), 12, 2, 1.0, 1, &|_| Some(w0.clone()), 5).unwrap());
    let apart = open_loop_contrast(&w, &eps, &SampleSpec::uniform(2), 12, 2, 1.0, &|_| Some(w0.clone()), &|e| Some(if e == 0 { w0.clone() } else { other.clone() }), 5).unwrap();
    assert!(apart.moved.iter().all(|m| *m > 0.0), "{apart:?}");
    assert_eq!(apart.a, same.a);
}

/// Two 50-step episodes whose state's first entry is the step, so a batch's states say where its
/// examples were cut.
fn stepped_episodes(cfg: &WamConfig, seed: u64) -> Vec<wam_core::model::samples::EncodedEpisode> {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    (0..2)
        .map(|_| {
            let latents = randn(&[50, cfg.latent_grid, cfg.latent_grid, cfg.latent_channels], &mut r, &Device::Cpu).unwrap();
            recorded(latents, (0..50).map(|t| vec![t as f32, 0.0, 0.75]).collect(), vec![vec![0.0; cfg.action_dim]; 50])
        })
        .collect()
}

/// (episode, step) of each of 400 examples drawn from `eps` with draw seed `seed`.
fn drawn(eps: &[wam_core::model::samples::EncodedEpisode], cfg: &WamConfig, spec: wam_core::model::samples::SampleSpec, seed: u64) -> Vec<(usize, f32)> {
    let b = wam_core::model::samples::draw_batch(eps, None, cfg, &spec, 400, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
    b.episodes.iter().copied().zip(b.state.to_vec2::<f32>().unwrap().iter().map(|s| s[0])).collect()
}

#[test]
fn examples_can_be_drawn_from_the_start_of_episodes() {
    use wam_core::model::samples::SampleSpec;
    let cfg = WamConfig::tiny();
    let eps = stepped_episodes(&cfg, 3);
    let steps = |spec: SampleSpec| -> Vec<f32> { drawn(&eps, &cfg, spec, 4).into_iter().map(|(_, t)| t).collect() };
    let uniform = steps(SampleSpec::uniform(2));
    assert!(uniform.iter().filter(|t| **t < 8.0).count() < 120, "a uniform draw lands in the first 8 of 50 steps about 16 % of the time");
    assert!(steps(SampleSpec { before: Some(8), ..SampleSpec::uniform(2) }).iter().all(|t| *t < 8.0));
    let late = steps(SampleSpec { after: Some(30), ..SampleSpec::uniform(2) });
    assert!(late.iter().all(|t| *t >= 30.0) && late.iter().any(|t| *t < 35.0) && late.iter().any(|t| *t >= 45.0), "{late:?}");
    assert!(steps(SampleSpec { after: Some(20), before: Some(24), ..SampleSpec::uniform(2) }).iter().all(|t| (20.0..24.0).contains(t)));
    let early = steps(SampleSpec { early_frac: 0.5, early_steps: 8, ..SampleSpec::uniform(2) });
    let share = early.iter().filter(|t| **t < 8.0).count() as f64 / early.len() as f64;
    assert!((0.5..0.7).contains(&share), "half early, plus the uniform half's own 16 %: {share}");
    assert!(early.iter().any(|t| *t >= 8.0));
}

#[test]
fn an_episode_with_draw_steps_gives_examples_at_those_steps_only() {
    use wam_core::model::samples::{draw_batch, SampleSpec};
    let cfg = WamConfig::tiny();
    let mut eps = stepped_episodes(&cfg, 7);
    // The second episode, as a DAgger episode with interventions: the expert's stretches.
    eps[1].draw_steps = Some(vec![12, 13, 14, 40, 41]);
    let drawn = |spec: SampleSpec| drawn(&eps, &cfg, spec, 8);
    let all = drawn(SampleSpec::uniform(2));
    let restricted: Vec<f32> = all.iter().filter(|(e, _)| *e == 1).map(|(_, t)| *t).collect();
    assert!(restricted.len() > 150 && restricted.iter().all(|t| [12.0, 13.0, 14.0, 40.0, 41.0].contains(t)), "{restricted:?}");
    assert!([12.0, 41.0].iter().all(|t| restricted.contains(t)));
    assert!(all.iter().any(|(e, t)| *e == 0 && ![12.0, 13.0, 14.0, 40.0, 41.0].contains(t)), "the other episode draws anywhere");
    // A window keeps the allowed steps inside it; a window with none of them falls back to all.
    let early = drawn(SampleSpec { before: Some(20), ..SampleSpec::uniform(2) });
    assert!(early.iter().filter(|(e, _)| *e == 1).all(|(_, t)| (12.0..15.0).contains(t)));
    let first = drawn(SampleSpec { before: Some(8), ..SampleSpec::uniform(2) });
    assert!(first.iter().filter(|(e, _)| *e == 1).all(|(_, t)| [12.0, 13.0, 14.0, 40.0, 41.0].contains(t)));
    // Without draw steps the same episode draws anywhere.
    let mut plain = eps.clone();
    plain[1].draw_steps = None;
    let b = draw_batch(&plain, None, &cfg, &SampleSpec::uniform(2), 400, &mut ChaCha8Rng::seed_from_u64(8)).unwrap();
    assert!(b.state.to_vec2::<f32>().unwrap().iter().zip(&b.episodes).any(|(s, e)| *e == 1 && s[0] > 41.0));
}

#[test]
fn examples_can_be_drawn_where_the_variants_part() {
    use wam_core::model::samples::{mark_decision_steps, EncodedEpisode, SampleSpec};
    let cfg = WamConfig::tiny();
    let mut r = ChaCha8Rng::seed_from_u64(5);
    // deliver-drink: `left` moves on dx from the start; `center` and `right` move alike on dy
    // until step 20, where `right` turns to dx. Two noisy episodes each.
    let act = |v: usize, t: usize, e: usize| -> Vec<f32> {
        let mut a = vec![0.01 * ((t * 3 + e * 5) as f32).sin(); cfg.action_dim];
        match v {
            0 => a[0] += 1.0,
            1 => a[1] += 1.0,
            _ if t < 20 => a[1] += 1.0,
            _ => a[0] += 1.0,
        }
        a
    };
    let mut eps: Vec<EncodedEpisode> = (0..6)
        .map(|i| {
            let (v, e) = (i / 2, i % 2);
            let latents = randn(&[50, cfg.latent_grid, cfg.latent_grid, cfg.latent_channels], &mut r, &Device::Cpu).unwrap();
            let mut ep = recorded(latents, (0..50).map(|t| vec![t as f32, 0.0, 0.75]).collect(), (0..50).map(|t| act(v, t, e)).collect());
            ep.variant = ["left", "center", "right"][v].into();
            ep
        })
        .collect();
    mark_decision_steps(&mut eps);
    let steps: Vec<usize> = eps.iter().map(|e| e.decision_step).collect();
    assert_eq!(steps, [0, 0, 20, 20, 20, 20], "left parts at once; center and right part at 20, the latest of their partings");
    let drawn = |eps: &[EncodedEpisode], spec: SampleSpec| drawn(eps, &cfg, spec, 6);
    let all = drawn(&eps, SampleSpec { decision_frac: 1.0, early_steps: 8, ..SampleSpec::uniform(2) });
    assert!(
        all.iter().all(|(e, t)| {
            let d = steps[*e] as f32;
            (d..d + 8.0).contains(t)
        }),
        "every draw in its episode's window"
    );
    let half = drawn(&eps, SampleSpec { early_frac: 0.25, decision_frac: 0.5, early_steps: 8, ..SampleSpec::uniform(2) });
    let late = half.iter().filter(|(e, t)| steps[*e] == 20 && (20.0..28.0).contains(t)).count() as f64;
    let of = half.iter().filter(|(e, _)| steps[*e] == 20).count() as f64;
    assert!((0.5..0.65).contains(&(late / of)), "half the draws in the window, plus the uniform quarter's 4 %: {}", late / of);
    // Without a decision fraction, decision steps change no draw.
    let plain = SampleSpec { early_frac: 0.5, early_steps: 8, ..SampleSpec::uniform(2) };
    let marked = drawn(&eps, plain);
    eps.iter_mut().for_each(|e| e.decision_step = 0);
    assert_eq!(marked, drawn(&eps, plain));
}

#[test]
fn the_variant_probe_finds_what_memories_hold_and_nothing_in_copies_of_w_init() {
    use wam_core::model::adapt::{leave_one_out_nearest_centroid, variant_probe, ProbeDemo};
    // Two separated clusters are recovered; a label with a single member cannot be.
    let f = |x: f32| vec![x, x * 0.5];
    let feats = vec![f(0.0), f(0.1), f(-0.1), f(5.0), f(5.2), f(4.9), f(2.4)];
    assert_eq!(leave_one_out_nearest_centroid(&feats, &[0, 0, 0, 1, 1, 1, 2]), 6);

    // All weights random: θ_O (zero in the trained presets' init) reads the memory.
    let (_, w) = model(21, true);
    let d = data(22);
    let clip = d.video.narrow(0, 0, 1).unwrap();
    let goal = d.goal.narrow(0, 0, 1).unwrap();
    // Memories that are W_init: nothing written, nothing read, nothing recovered beyond a tie.
    let init = w.init_fast(1).unwrap();
    // Two scenes (groups) that differ by a constant: centred away.
    let demo = |variant: usize, group: usize, x: f32, memory: Vec<FastWeights>| ProbeDemo { variant, group, video: vec![x + 10.0 * group as f32, 1.0], memory };
    let same = [demo(0, 0, 0.0, init.clone()), demo(1, 0, 0.0, init.clone()), demo(0, 1, 0.0, init.clone()), demo(1, 1, 0.0, init.clone())];
    let p = variant_probe(&w, &clip, &goal, &same).unwrap();
    assert_eq!((p.memories, p.variants), (4, 2));
    assert_eq!((p.readout_share, p.demo_share, p.variant_share), (0.0, 0.0, 0.0));
    assert!(p.from_video <= 2 && p.from_weights <= 2 && p.from_readout <= 2, "{p:?}");
    // Memories that differ by variant along W₂.
    let shift = |s: f32| -> Vec<FastWeights> { init.iter().map(|f| FastWeights { w1: f.w1.clone(), w2: f.w2.as_ref().map(|t| (t + s as f64).unwrap()) }).collect() };
    let mems = [demo(0, 0, 1.0, shift(0.1)), demo(0, 1, 1.1, shift(0.11)), demo(1, 0, -1.0, shift(-0.1)), demo(1, 1, -1.1, shift(-0.11))];
    let p = variant_probe(&w, &clip, &goal, &mems).unwrap();
    assert_eq!((p.from_video, p.from_weights, p.from_readout), (4, 4, 4), "{p:?}");
    assert!(p.variant_share > 0.0 && p.variant_share <= p.demo_share * (1.0 + 1e-6) && p.demo_share <= p.readout_share * (1.0 + 1e-6), "{p:?}");
}

#[test]
fn a_demo_is_encoded_only_where_its_clips_read_it_and_the_clips_are_the_same() {
    use wam_core::model::ae::{AeConfig, TrainedAe};
    use wam_core::model::policy::{Combine, Policy};
    use wam_core::model::samples::{clip_frames, frame_indices, video_clips};
    use wam_core::model::stages::TrainedWam;
    use wam_core::sim::world::Image;
    let dev = Device::Cpu;
    let ae = TrainedAe::new(AeConfig { resolution: 16, latent: 4, channels: 2, width: 8 }, &dev, 5).unwrap().frozen(&dev).unwrap();
    let cfg = WamConfig { context_frames: 2, future_frames: 2, ..WamConfig::tiny() };
    let wam = TrainedWam::new(cfg.clone(), &dev, 6, "").unwrap();
    let frames: Vec<Image> = (0..300u32).map(|k| Image { width: 16, height: 16, rgb: (0..16 * 16 * 3).map(|i| ((i * 7 + k * 13) % 256) as u8).collect() }).collect();
    let (stride, clips) = (4, 16);
    let used = clip_frames(frames.len(), &cfg, stride, clips);
    // 16 clips of 4 frames read at most 64 of the 300 frames, sorted, each once.
    assert!(!used.is_empty() && used.len() <= clips * 4, "{} frames used", used.len());
    assert!(used.windows(2).all(|w| w[0] < w[1]));
    let pol = Policy { wam: &wam.wam, ae: &ae, fast: None, context: None, stride, ode_steps: 2, goal: 0, samples: 1, combine: Combine::Mean, temperature: 1.0, guidance: 1.0 };
    let all = pol.encode_all(&frames).unwrap();
    let want = video_clips(&all, &cfg, stride, clips).unwrap();
    let got = pol.demo_clips(&frames, stride, clips).unwrap();
    assert_eq!(got.dims(), want.dims());
    assert_eq!(got.dim(0).unwrap(), clips);
    let d = (&got - &want).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(d < 1e-5, "clips from the used frames differ from clips of every frame by {d}");
    // Each clip is the (context + future) window of its start, as defined by frame_indices: the
    // first clip starts where a full context fits.
    let first = frame_indices((cfg.context_frames - 1) * stride, frames.len(), &cfg, stride);
    let ids = Tensor::new(first.iter().map(|&i| i as u32).collect::<Vec<_>>().as_slice(), &dev).unwrap();
    let direct = patchify(&all.index_select(&ids, 0).unwrap().unsqueeze(0).unwrap(), cfg.patch).unwrap();
    let d0 = (&got.narrow(0, 0, 1).unwrap() - &direct).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(d0 < 1e-5, "first clip differs from its window by {d0}");
    // Too short a video for a single clip still gives its one clamped clip; an empty one an error.
    assert_eq!(pol.demo_clips(&frames[..3], stride, clips).unwrap().dim(0).unwrap(), 1);
    assert!(pol.demo_clips(&[], stride, clips).is_err());
}

#[test]
fn the_medoid_of_draws_is_the_draw_nearest_their_mean() {
    use wam_core::model::ae::{AeConfig, TrainedAe};
    use wam_core::model::policy::{medoid_index, Combine, Policy};
    use wam_core::model::stages::TrainedWam;
    use wam_core::sim::world::Image;
    let dev = Device::Cpu;
    // Three chunks whose mean (11/3 in each entry) is nearest the middle one; on a tie the first.
    let c = Tensor::new(&[[[0f32, 0.]], [[1., 1.]], [[10., 10.]]], &dev).unwrap();
    assert_eq!(medoid_index(&c).unwrap(), 1);
    assert_eq!(medoid_index(&Tensor::new(&[[[1f32]], [[-1.]]], &dev).unwrap()).unwrap(), 0);
    // In a policy call: one draw is its own medoid; of four distinct draws the medoid is not
    // their mean, and it does not depend on anything but the draws (same seed, same chunk).
    let ae = TrainedAe::new(AeConfig { resolution: 16, latent: 4, channels: 2, width: 8 }, &dev, 5).unwrap().frozen(&dev).unwrap();
    let cfg = WamConfig { context_frames: 2, future_frames: 2, ..WamConfig::tiny() };
    let wam = TrainedWam::new(cfg.clone(), &dev, 6, "").unwrap();
    let frame = Image { width: 16, height: 16, rgb: (0..16 * 16 * 3).map(|i| (i * 7 % 256) as u8).collect() };
    let act = |samples: usize, combine: Combine, seed: u64| {
        let pol = Policy { wam: &wam.wam, ae: &ae, fast: None, context: None, stride: 1, ode_steps: 2, goal: 0, samples, combine, temperature: 1.0, guidance: 1.0 };
        let hist = vec![pol.encode(&frame).unwrap(); 2];
        pol.act(&hist, &[vec![0.1; cfg.state_dim]], 0.75, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap().0
    };
    assert_eq!(act(1, Combine::Mean, 3), act(1, Combine::Medoid, 3));
    let (mean, medoid) = (act(4, Combine::Mean, 3), act(4, Combine::Medoid, 3));
    assert_ne!(mean, medoid);
    assert_eq!(medoid, act(4, Combine::Medoid, 3));
    assert_ne!(medoid, act(4, Combine::Medoid, 4));
}

#[test]
fn a_clock_model_reads_the_step_and_starts_from_the_model_it_was_given_to() {
    use wam_core::model::ae::{AeConfig, TrainedAe};
    use wam_core::model::policy::{Combine, Policy};
    use wam_core::model::samples::SampleSpec;
    use wam_core::model::stages::TrainedWam;
    use wam_core::model::wam::{clock_features, CLOCK_FEATURES};
    use wam_core::sim::world::Image;
    let dev = Device::Cpu;
    // The ramps start at −1, never fall, stay in [−1, 1], move until the longest saturates,
    // and stay at 1 after.
    assert_eq!(clock_features(0), [-1.0; CLOCK_FEATURES]);
    assert_eq!(clock_features(400), [1.0; CLOCK_FEATURES]);
    for t in 0..300 {
        let (a, b) = (clock_features(t), clock_features(t + 1));
        assert!(a.iter().zip(&b).all(|(x, y)| x <= y && (-1.0..=1.0).contains(y)), "step {t}: {a:?} {b:?}");
        assert_eq!(a != b, t < 256, "step {t}");
    }
    // A model without a clock is written as before.
    assert!(!serde_json::to_string(&WamConfig::cpu_small()).unwrap().contains("clock"));

    // A clock given to a trained model: only the clock's input is new, at zero, so the actions
    // are the model's at every step until it learns to read the clock.
    let dir = tempfile::tempdir().unwrap();
    let mut base = TrainedWam::new(WamConfig::tiny(), &dev, 16, "abc").unwrap();
    wam_core::model::seeded_init(&base.varmap, 17, |_, _| 0.2).unwrap();
    let p = dir.path().join("base.safetensors");
    base.save(&p, &Default::default()).unwrap();
    let (clocked, fresh) = TrainedWam::adopt(&p, WamConfig { clock: true, ..WamConfig::tiny() }, &dev, 0).unwrap();
    assert_eq!(fresh, ["clock_in.bias", "clock_in.weight"]);
    let d = data(18);
    let t = Tensor::new(&[0.4f32, 0.9], &dev).unwrap();
    let at = |step: usize| -> Tensor {
        let c: Vec<f32> = [clock_features(step), clock_features(step)].concat();
        Tensor::cat(&[&d.state, &Tensor::from_vec(c, (2, CLOCK_FEATURES), &dev).unwrap()], 1).unwrap()
    };
    let actions = |w: &Wam, state: &Tensor| flat(&w.forward(&WamInput { state: Some(state), ..input(&d, &t, Mode::Policy) }, None).unwrap().actions.unwrap());
    let plain = actions(&base.wam, &d.state);
    assert_eq!(actions(&clocked.wam, &at(0)), plain);
    assert_eq!(actions(&clocked.wam, &at(120)), plain);
    // Once its input is not zero, the clock reaches the actions.
    let w = clocked.varmap.data().lock().unwrap().get("clock_in.weight").unwrap().clone();
    w.set(&randn(&[CLOCK_FEATURES, WamConfig::tiny().dim], &mut ChaCha8Rng::seed_from_u64(5), &dev).unwrap()).unwrap();
    let (early, late) = (actions(&clocked.wam, &at(0)), actions(&clocked.wam, &at(120)));
    assert!(early.iter().zip(&late).any(|(a, b)| (a - b).abs() > 1e-4), "the clock moves the actions");
    // The plain proprioception is refused by a clock model, and the clock's by a plain one.
    let e = clocked.wam.forward(&input(&d, &t, Mode::Policy), None).err().expect("a state without the clock").to_string();
    assert!(e.contains("3 values") && e.contains("reads 9"), "{e}");
    assert!(base.wam.forward(&WamInput { state: Some(&at(0)), ..input(&d, &t, Mode::Policy) }, None).is_err());

    // Training examples carry the step they were cut at.
    let eps = stepped_episodes(&clocked.wam.cfg, 3);
    let b = wam_core::model::samples::draw_batch(&eps, None, &clocked.wam.cfg, &SampleSpec::uniform(2), 64, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    for s in b.state.to_vec2::<f32>().unwrap() {
        assert_eq!(s.len(), 3 + CLOCK_FEATURES);
        assert_eq!(s[3..], clock_features(s[0] as usize), "the clock of step {}", s[0]);
    }

    // A rollout's policy reads its clock from the length of the frame history: one latent per
    // control step since the start.
    let ae = TrainedAe::new(AeConfig { resolution: 16, latent: 4, channels: 2, width: 8 }, &dev, 5).unwrap().frozen(&dev).unwrap();
    let cfg = WamConfig { context_frames: 2, future_frames: 2, clock: true, ..WamConfig::tiny() };
    let wam = TrainedWam::new(cfg.clone(), &dev, 6, "").unwrap();
    wam_core::model::seeded_init(&wam.varmap, 7, |_, _| 0.2).unwrap();
    let frame = Image { width: 16, height: 16, rgb: (0..16 * 16 * 3).map(|i| (i * 7 % 256) as u8).collect() };
    let pol = Policy { wam: &wam.wam, ae: &ae, fast: None, context: None, stride: 1, ode_steps: 2, goal: 0, samples: 1, combine: Combine::Mean, temperature: 1.0, guidance: 1.0 };
    let act = |steps: usize| {
        let hist = vec![pol.encode(&frame).unwrap(); steps];
        pol.act(&hist, &[vec![0.1; cfg.state_dim]], 0.75, &mut ChaCha8Rng::seed_from_u64(3)).unwrap().0
    };
    assert_eq!(act(2), act(2));
    assert_ne!(act(2), act(100), "the same frames and state, 98 steps later");
}

#[test]
fn a_first_frame_model_keeps_the_episodes_first_frame_in_its_context() {
    use wam_core::model::ae::{AeConfig, TrainedAe};
    use wam_core::model::policy::{Combine, Policy};
    use wam_core::model::samples::frame_indices;
    use wam_core::model::stages::TrainedWam;
    use wam_core::sim::world::Image;
    let dev = Device::Cpu;
    let plain = WamConfig { context_frames: 3, future_frames: 2, ..WamConfig::tiny() };
    let first = WamConfig { first_frame: true, ..plain.clone() };
    assert_eq!(frame_indices(40, 100, &plain, 4), [32, 36, 40, 44, 48]);
    assert_eq!(frame_indices(40, 100, &first, 4), [0, 36, 40, 44, 48]);
    assert_eq!(frame_indices(2, 100, &first, 4), [0, 0, 2, 6, 10]);
    assert!(!serde_json::to_string(&plain).unwrap().contains("first_frame"));
    // In a rollout the first frame is the history's first: histories that differ there alone
    // move a first-frame model's actions and not a plain one's.
    let ae = TrainedAe::new(AeConfig { resolution: 16, latent: 4, channels: 2, width: 8 }, &dev, 5).unwrap().frozen(&dev).unwrap();
    let frame = |m: usize| Image { width: 16, height: 16, rgb: (0..16 * 16 * 3).map(|i| (i * m % 256) as u8).collect() };
    let act = |cfg: &WamConfig, start: &Image| {
        let cfg = WamConfig { context_frames: 2, future_frames: 2, ..cfg.clone() };
        let wam = TrainedWam::new(cfg.clone(), &dev, 6, "").unwrap();
        wam_core::model::seeded_init(&wam.varmap, 7, |_, _| 0.2).unwrap();
        let pol = Policy { wam: &wam.wam, ae: &ae, fast: None, context: None, stride: 1, ode_steps: 2, goal: 0, samples: 1, combine: Combine::Mean, temperature: 1.0, guidance: 1.0 };
        let mut hist = vec![pol.encode(start).unwrap()];
        hist.extend(vec![pol.encode(&frame(7)).unwrap(); 9]);
        pol.act(&hist, &[vec![0.1; cfg.state_dim]], 0.75, &mut ChaCha8Rng::seed_from_u64(3)).unwrap().0
    };
    let tiny = WamConfig::tiny();
    let tiny_first = WamConfig { first_frame: true, ..tiny.clone() };
    assert_eq!(act(&tiny, &frame(7)), act(&tiny, &frame(13)), "a plain model sees the last frames only");
    assert_ne!(act(&tiny_first, &frame(7)), act(&tiny_first, &frame(13)), "a first-frame model sees the start");
}

#[test]
fn a_motion_history_model_reads_where_the_arms_have_been() {
    use wam_core::model::ae::{AeConfig, TrainedAe};
    use wam_core::model::policy::{Combine, Policy};
    use wam_core::model::samples::SampleSpec;
    use wam_core::model::stages::TrainedWam;
    use wam_core::model::wam::{motion_features, MOTION_FEATURES, MOTION_LAGS};
    use wam_core::sim::world::Image;
    let dev = Device::Cpu;
    // A right hand that moves 1 cm in +x a step, gripper closed from step 10; the left stands.
    let path: Vec<Vec<f32>> = (0..60).map(|t| vec![-0.2, 0.0, 0.9, 0.0, 0.0, 0.01 * t as f32, 0.1, 0.95, 0.0, if t >= 10 { 1.0 } else { 0.0 }]).collect();
    let f = motion_features(&path, 40);
    assert_eq!(f.len(), MOTION_FEATURES);
    for (i, lag) in MOTION_LAGS.into_iter().enumerate() {
        let (left, right) = (&f[8 * i..8 * i + 4], &f[8 * i + 4..8 * i + 8]);
        assert_eq!(left, [0.0, 0.0, 0.0, -1.0], "lag {lag}: the left arm stood still, open");
        let back = lag.min(40) as f32;
        assert!((right[0] + 0.1 * back).abs() < 1e-5, "lag {lag}: {right:?}");
        assert_eq!(right[1..3], [0.0, 0.0]);
        assert_eq!(right[3], if 40 - lag.min(40) >= 10 { 1.0 } else { -1.0 }, "lag {lag}: gripper then");
    }
    // Before the start, the arm stood where it started.
    assert_eq!(motion_features(&path, 0), [0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0].repeat(MOTION_LAGS.len()));
    assert!(!serde_json::to_string(&WamConfig::cpu_small()).unwrap().contains("motion_history"));
    let two_arms = WamConfig { context_frames: 2, future_frames: 2, state_dim: 10, action_dim: 10, ..WamConfig::tiny() };
    let with = WamConfig { motion_history: true, ..two_arms.clone() };
    assert_eq!(with.state_input_dim(), 10 + MOTION_FEATURES);
    assert_eq!(with.state_input(&path, 40, 40, 0.75)[10..], f[..]);
    let e = TrainedWam::new(WamConfig { motion_history: true, ..WamConfig::tiny() }, &dev, 0, "").err().expect("one arm's state").to_string();
    assert!(e.contains("10 values"), "{e}");

    // In a rollout the path comes from the states given: the same last state after different
    // paths moves a motion-history model's actions and not a plain one's.
    let ae = TrainedAe::new(AeConfig { resolution: 16, latent: 4, channels: 2, width: 8 }, &dev, 5).unwrap().frozen(&dev).unwrap();
    let frame = Image { width: 16, height: 16, rgb: (0..16 * 16 * 3).map(|i| (i * 7 % 256) as u8).collect() };
    let still: Vec<Vec<f32>> = vec![path[40].clone(); 41];
    let act = |cfg: &WamConfig, states: &[Vec<f32>]| {
        let wam = TrainedWam::new(cfg.clone(), &dev, 6, "").unwrap();
        wam_core::model::seeded_init(&wam.varmap, 7, |_, _| 0.2).unwrap();
        let pol = Policy { wam: &wam.wam, ae: &ae, fast: None, context: None, stride: 1, ode_steps: 2, goal: 0, samples: 1, combine: Combine::Mean, temperature: 1.0, guidance: 1.0 };
        let hist = vec![pol.encode(&frame).unwrap(); states.len()];
        pol.act(&hist, states, 0.75, &mut ChaCha8Rng::seed_from_u64(3)).unwrap().0
    };
    assert_eq!(act(&two_arms, &path[..41]), act(&two_arms, &still), "a plain model reads the current state only");
    assert_ne!(act(&with, &path[..41]), act(&with, &still), "a motion-history model reads the path");

    // Training examples carry the path before the step they were cut at (the left hand's x
    // is the step).
    let mut r = ChaCha8Rng::seed_from_u64(3);
    let states: Vec<Vec<f32>> = (0..50).map(|t| [vec![t as f32, 0.0, 0.9, 0.0, 0.0], path[t][5..].to_vec()].concat()).collect();
    let latents = randn(&[50, with.latent_grid, with.latent_grid, with.latent_channels], &mut r, &dev).unwrap();
    let eps = vec![recorded(latents, states.clone(), vec![vec![0.0; 10]; 50])];
    let b = wam_core::model::samples::draw_batch(&eps, None, &with, &SampleSpec::uniform(2), 64, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
    for s in b.state.to_vec2::<f32>().unwrap() {
        assert_eq!(s[10..], motion_features(&states, s[0] as usize), "the path before step {}", s[0]);
    }
}
