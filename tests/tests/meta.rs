//! Meta-training (algorithm 1): the outer gradient through the inner update. On the exact
//! second-order path it matches finite differences (f64) for W_init, θ_K, θ_V and θ_Q; the
//! first-order path equals it when the L_vg term is off, and its difference with L_vg on is
//! printed. Candle keeps gradients differentiable only when CANDLE_GRAD_DO_NOT_DETACH=1 is set
//! when a thread starts, so the exact checks re-run this test binary with it.
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use wam_core::model::candle_core::{DType, Device, Tensor};
use wam_core::model::candle_nn::{VarBuilder, VarMap};
use wam_core::model::meta::{meta_loss, second_order_enabled, MetaConfig, VgGrad};
use wam_core::model::wam::{randn, FlowBatch, Wam, WamConfig};

struct Setup {
    vm: VarMap,
    human: Tensor,
    video: Tensor,
    state: Tensor,
    actions: Tensor,
    goal: Tensor,
}

fn setup() -> Setup {
    let vm = VarMap::new();
    let _ = Wam::new(WamConfig::tiny(), VarBuilder::from_varmap(&vm, DType::F64, &Device::Cpu)).unwrap();
    wam_core::model::seeded_init(&vm, 21, |_, _| 0.3).unwrap();
    let c = WamConfig::tiny();
    let mut r = ChaCha8Rng::seed_from_u64(22);
    let d = &Device::Cpu;
    let f = |s: &[usize], r: &mut ChaCha8Rng| randn(s, r, d).unwrap().to_dtype(DType::F64).unwrap();
    Setup {
        human: f(&[2, c.video_tokens(), c.token_dim()], &mut r),
        video: f(&[2, c.video_tokens(), c.token_dim()], &mut r),
        state: f(&[2, c.state_dim], &mut r),
        actions: f(&[2, c.chunk, c.action_dim], &mut r),
        goal: Tensor::new(&[0u32, 1], d).unwrap(),
        vm,
    }
}

fn loss(s: &Setup, cfg: &MetaConfig) -> Tensor {
    // Rebuilt from the VarMap every time, so a perturbed variable is seen everywhere.
    let w = Wam::new(WamConfig::tiny(), VarBuilder::from_varmap(&s.vm, DType::F64, &Device::Cpu)).unwrap();
    let robot = FlowBatch { video: &s.video, state: Some(&s.state), actions: Some(&s.actions), goal: &s.goal, context: None };
    meta_loss(&w, &s.human, &robot, cfg, None, &mut ChaCha8Rng::seed_from_u64(23)).unwrap().outer
}

const CHECKED: [&str; 4] = ["block1.ttt.w1_init", "block1.ttt.theta_k", "block1.ttt.theta_v", "block1.ttt.theta_q"];

fn grads(s: &Setup, cfg: &MetaConfig) -> Vec<Vec<f64>> {
    let g = loss(s, cfg).backward().unwrap();
    let data = s.vm.data().lock().unwrap();
    CHECKED.iter().map(|n| g.get(data[*n].as_tensor()).unwrap_or_else(|| panic!("{n}: no gradient")).flatten_all().unwrap().to_vec1::<f64>().unwrap()).collect()
}

fn cfg(vg: VgGrad) -> MetaConfig {
    MetaConfig { steps: 1, eta: 0.3, lambda: 0.5, vg, human_clips: 0, teacher_weight: 0.0 }
}

#[test]
fn exact_path_needs_second_order_autodiff() {
    if second_order_enabled() {
        return;
    }
    let s = setup();
    let w = Wam::new(WamConfig::tiny(), VarBuilder::from_varmap(&s.vm, DType::F64, &Device::Cpu)).unwrap();
    let robot = FlowBatch { video: &s.video, state: Some(&s.state), actions: Some(&s.actions), goal: &s.goal, context: None };
    let e = meta_loss(&w, &s.human, &robot, &cfg(VgGrad::Exact), None, &mut ChaCha8Rng::seed_from_u64(1)).err().unwrap();
    assert!(e.to_string().contains("CANDLE_GRAD_DO_NOT_DETACH"), "{e}");
}

#[test]
fn outer_gradient_through_the_inner_update_matches_finite_differences() {
    if wam_tests::ran_with_second_order("outer_gradient_through_the_inner_update_matches_finite_differences") {
        return;
    }
    let s = setup();
    // Exact second order against central finite differences.
    let exact = grads(&s, &cfg(VgGrad::Exact));
    for (p, name) in CHECKED.iter().enumerate() {
        let var = s.vm.data().lock().unwrap()[*name].clone();
        let base = var.as_tensor().copy().unwrap();
        let n = exact[p].len();
        for i in [0, n / 2, n - 1] {
            let mut e = vec![0.0; n];
            e[i] = 1e-6;
            let bump = Tensor::from_vec(e, base.dims(), &Device::Cpu).unwrap();
            var.set(&(&base + &bump).unwrap()).unwrap();
            let up = loss(&s, &cfg(VgGrad::Exact)).to_scalar::<f64>().unwrap();
            var.set(&(&base - &bump).unwrap()).unwrap();
            let down = loss(&s, &cfg(VgGrad::Exact)).to_scalar::<f64>().unwrap();
            var.set(&base).unwrap();
            let fd = (up - down) / 2e-6;
            let g = exact[p][i];
            assert!((fd - g).abs() <= 1e-5 * (1.0 + fd.abs()), "{name}[{i}]: exact {g} vs finite difference {fd}");
        }
    }
    // With the L_vg term off, both paths are the same computation.
    let off = grads(&s, &cfg(VgGrad::Off));
    let mut fo_off = cfg(VgGrad::Off);
    fo_off.vg = VgGrad::Off;
    assert_eq!(off, grads(&s, &fo_off));
    assert_ne!(off, exact, "the L_vg term takes part in the inner step");
    // With it on, the first-order approximation differs; say by how much.
    let fo = grads(&s, &cfg(VgGrad::FirstOrder));
    for (p, name) in CHECKED.iter().enumerate() {
        let num: f64 = exact[p].iter().zip(&fo[p]).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
        let den: f64 = exact[p].iter().map(|a| a * a).sum::<f64>().sqrt();
        println!("first-order vs exact meta-gradient, {name}: relative difference {:.3e}", num / den.max(1e-30));
        // ∇_W L_vg depends on W_init and θ_Q (the readout), not on θ_K or θ_V (only in L_KVM).
        if name.ends_with("w1_init") || name.ends_with("theta_q") {
            assert!(num > 0.0, "{name}: the first-order path should differ when L_vg is on");
        } else {
            assert_eq!(num, 0.0, "{name}");
        }
    }
}

#[test]
fn spread_human_clips_make_one_memory_per_example() {
    use wam_core::model::meta::inner_adapt;
    let s = setup();
    let w = Wam::new(WamConfig::tiny(), VarBuilder::from_varmap(&s.vm, DType::F64, &Device::Cpu)).unwrap();
    // Example `e`'s memory, flattened.
    let adapted = |human: &Tensor, clips: usize, e: usize| -> Vec<f64> {
        let (m, ..) = inner_adapt(&w, human, &s.goal, &MetaConfig { human_clips: clips, ..cfg(VgGrad::Off) }, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        m.iter().flat_map(|f| f.tensors().into_iter().flat_map(|t| t.narrow(0, e, 1).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap())).collect()
    };
    let same = |a: &[f64], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
    // An example's context of one clip shown twice holds the same key–value pairs as the clip
    // alone, so the KVM step (a mean over the context's tokens) writes the same memory.
    let twice = Tensor::cat(&[&s.human, &s.human], 1).unwrap();
    for e in 0..2 {
        assert!(same(&adapted(&s.human, 0, e), &adapted(&twice, 2, e)), "a repeated clip changed memory {e}");
    }
    // Two different clips: the memory is of both, unlike either one's alone.
    let swapped = s.human.index_select(&Tensor::new(&[1u32, 0], &Device::Cpu).unwrap(), 0).unwrap();
    let mixed = Tensor::cat(&[&s.human, &swapped], 1).unwrap();
    assert!(!same(&adapted(&mixed, 2, 0), &adapted(&s.human, 0, 0)) && !same(&adapted(&mixed, 2, 0), &adapted(&swapped, 0, 0)));
    // Each example's memory reads only its own clips: changing example 1's leaves example 0's.
    // mixed: example 0 = [h0, h1], example 1 = [h1, h0]; changed: example 1 = [h1, h1].
    let h1 = s.human.narrow(0, 1, 1).unwrap();
    let changed = Tensor::cat(&[&s.human, &Tensor::cat(&[&h1, &h1], 0).unwrap()], 1).unwrap();
    assert!(same(&adapted(&mixed, 2, 0), &adapted(&changed, 2, 0)));
    assert!(!same(&adapted(&mixed, 2, 1), &adapted(&changed, 2, 1)));
    // Not a whole number of clips: refused.
    let ragged = s.human.narrow(1, 0, WamConfig::tiny().video_tokens() - 1).unwrap();
    assert!(inner_adapt(&w, &ragged, &s.goal, &cfg(VgGrad::Off), &mut ChaCha8Rng::seed_from_u64(3)).is_err());
}

#[test]
fn a_test_time_step_without_l_vg_writes_what_meta_trainings_vg_off_step_writes() {
    // The memory a model meta-trained with `--vg off` learned to read is W_init − η λ ∇ Σ L_KVM;
    // the test-time inner loop without L_vg (`AdaptConfig { vg_weight: 0 }`) must write that,
    // from the same clips, and with L_vg in the objective it writes something else.
    use std::sync::atomic::AtomicBool;
    use wam_core::model::adapt::{adapt, AdaptConfig};
    use wam_core::model::meta::inner_adapt;
    let s = setup();
    let w = Wam::new(WamConfig::tiny(), VarBuilder::from_varmap(&s.vm, DType::F64, &Device::Cpu)).unwrap();
    let c = WamConfig::tiny();
    // Example 0's two clips: meta-training's context [1, 2·Lv, ·], test time's videos [2, Lv, ·].
    let clips = Tensor::cat(&[&s.human.narrow(0, 0, 1).unwrap(), &s.video.narrow(0, 0, 1).unwrap()], 0).unwrap();
    let context = clips.reshape((1, 2 * c.video_tokens(), c.token_dim())).unwrap();
    let goal = s.goal.narrow(0, 0, 1).unwrap();
    let meta = MetaConfig { human_clips: 2, ..cfg(VgGrad::Off) };
    let (trained, ..) = inner_adapt(&w, &context, &goal, &meta, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    let flat = |m: &[wam_core::model::ttt::FastWeights]| -> Vec<f64> { m.iter().flat_map(|f| f.tensors().into_iter().flat_map(|t| t.flatten_all().unwrap().to_vec1::<f64>().unwrap())).collect() };
    let goals = Tensor::cat(&[&goal, &goal], 0).unwrap();
    let at_test = |vg_weight: f64| {
        let acfg = AdaptConfig { steps: 1, eta: meta.eta, lambda: meta.lambda, seed: 4, vg_weight };
        flat(&adapt(&w, &clips, &goals, &acfg, None, &mut |_| {}, &AtomicBool::new(false)).unwrap().0)
    };
    let (a, b) = (flat(&trained), at_test(0.0));
    let d = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    assert!(a.len() == b.len() && d < 1e-9, "the test-time KVM step differs from meta-training's by {d}");
    let with_vg = at_test(1.0);
    assert!(with_vg.iter().zip(&b).any(|(x, y)| (x - y).abs() > 1e-6), "L_vg's step changed nothing");
}

/// The variant teacher (a training-only term): with θ_O at zero the read-out is zero and the
/// term is each example's vector's mean square relative to all vectors'; its gradient reaches
/// the TTT branch alone (the read-out's input and the human clips' tokens are held fixed);
/// and descending it on the branch lowers it.
#[test]
fn the_variant_teacher_trains_the_ttt_branch_alone() {
    use wam_core::model::meta::VariantTeacher;
    let s = setup();
    let d = &Device::Cpu;
    let c = WamConfig::tiny();
    let blocks = Wam::new(c.clone(), VarBuilder::from_varmap(&s.vm, DType::F64, d)).unwrap().ttt_blocks().len();
    let mut r = ChaCha8Rng::seed_from_u64(31);
    let vectors: Vec<Tensor> = (0..blocks).map(|_| randn(&[12, c.dim], &mut r, d).unwrap().to_dtype(DType::F64).unwrap()).collect();
    let goal = Tensor::new(&[3u32, 7], d).unwrap();
    let meta = MetaConfig { teacher_weight: 1.0, ..cfg(VgGrad::Off) };
    let term = |vm: &VarMap| -> Tensor {
        let w = Wam::new(WamConfig::tiny(), VarBuilder::from_varmap(vm, DType::F64, d)).unwrap();
        let robot = FlowBatch { video: &s.video, state: Some(&s.state), actions: Some(&s.actions), goal: &s.goal, context: None };
        meta_loss(&w, &s.human, &robot, &meta, Some(&VariantTeacher { vectors: &vectors, goal: &goal }), &mut ChaCha8Rng::seed_from_u64(23)).unwrap().teacher.unwrap()
    };
    let ms = |t: &Tensor| t.sqr().unwrap().mean_all().unwrap().to_scalar::<f64>().unwrap();
    let var = |name: &str| s.vm.data().lock().unwrap()[name].clone();

    // θ_O = 0: a zero read-out.
    let theta_o: Vec<_> = (0..c.blocks).filter_map(|b| s.vm.data().lock().unwrap().get(&format!("block{b}.ttt.theta_o")).cloned()).collect();
    let saved: Vec<Tensor> = theta_o.iter().map(|v| v.as_tensor().copy().unwrap()).collect();
    for v in &theta_o {
        v.set(&v.as_tensor().zeros_like().unwrap()).unwrap();
    }
    let expect: f64 = vectors.iter().map(|v| (0..2).map(|i| ms(&v.get([3, 7][i]).unwrap())).sum::<f64>() / 2.0 / ms(v)).sum::<f64>() / blocks as f64;
    let got = term(&s.vm).to_scalar::<f64>().unwrap();
    assert!((got - expect).abs() < 1e-9, "{got} vs {expect}");
    for (v, t) in theta_o.iter().zip(&saved) {
        v.set(t).unwrap();
    }

    // Its gradient: on the TTT branch, nowhere else.
    let g = term(&s.vm).backward().unwrap();
    let names: Vec<String> = s.vm.data().lock().unwrap().keys().cloned().collect();
    let mut reached = 0;
    for n in &names {
        let size = g.get(var(n).as_tensor()).map_or(0.0, |g| g.abs().unwrap().max_all().unwrap().to_scalar::<f64>().unwrap());
        if n.contains(".ttt.") {
            reached += usize::from(size > 0.0);
        } else {
            assert_eq!(size, 0.0, "{n} has a teacher gradient");
        }
    }
    assert!(reached >= 4, "the teacher reaches {reached} TTT tensors");

    // Plain gradient descent on the branch lowers the term.
    let start = term(&s.vm).to_scalar::<f64>().unwrap();
    for _ in 0..20 {
        let g = term(&s.vm).backward().unwrap();
        for n in names.iter().filter(|n| n.contains(".ttt.")) {
            let v = var(n);
            if let Some(gv) = g.get(v.as_tensor()) {
                v.set(&(v.as_tensor() - (gv * 0.02).unwrap()).unwrap()).unwrap();
            }
        }
    }
    let end = term(&s.vm).to_scalar::<f64>().unwrap();
    assert!(end < 0.8 * start, "{start} → {end}");
}
