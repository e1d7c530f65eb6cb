//! The TTT layer's math: the analytic KVM gradient against autodiff and finite
//! differences, the outer gradient through the inner step against finite differences (f64), and
//! the linear witness of appendix A.
use wam_core::model::candle_core::{DType, Device, Tensor, Var};
use wam_core::model::candle_nn::{VarBuilder, VarMap};
use wam_core::model::ttt::{adapt_kvm, FastKind, FastWeights, TttConfig, TttLayer};

fn cfg(kind: FastKind) -> TttConfig {
    TttConfig { dim: 6, heads: 2, head_dim: 3, fast_hidden: if kind == FastKind::LowRank { 2 } else { 5 }, kind, qk_norm: false, read_delta: false, read_gain: 1.0 }
}

fn randn(shape: &[usize], seed: u64) -> Tensor {
    // A small LCG keeps the tests independent of candle's RNG.
    let n: usize = shape.iter().product();
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let v: Vec<f64> = (0..n)
        .map(|_| {
            let mut u = 0.0;
            for _ in 0..4 {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                u += (s >> 11) as f64 / (1u64 << 53) as f64;
            }
            (u - 2.0) * 1.7
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

fn layer(vm: &VarMap, c: TttConfig) -> TttLayer {
    TttLayer::new(c, VarBuilder::from_varmap(vm, DType::F64, &Device::Cpu)).unwrap()
}

/// A layer whose slow weights all come from a seeded generator (candle's initialisers draw from
/// an unseeded RNG, and a finite-difference check must not depend on the draw), each at the
/// scale of its initialiser; θ_O too, which starts at zero and would leave most paths without
/// gradient.
fn seeded_layer(vm: &VarMap, c: TttConfig, seed: u64) -> TttLayer {
    let l = layer(vm, c);
    wam_core::model::seeded_init(vm, seed, |_, dims| 1.0 / (dims[dims.len() - 2] as f64).sqrt()).unwrap();
    l
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol * (1.0 + a.abs().max(b.abs())), "{what}: {a} vs {b}");
}

fn flat(t: &Tensor) -> Vec<f64> {
    t.flatten_all().unwrap().to_vec1::<f64>().unwrap()
}

#[test]
fn analytic_kvm_gradient_matches_autodiff_and_finite_differences() {
    for kind in [FastKind::Linear, FastKind::Mlp, FastKind::MlpLn, FastKind::LowRank] {
        let vm = VarMap::new();
        let l = seeded_layer(&vm, cfg(kind), 1);
        let (b, h, len, d) = (2, 2, 7, 3);
        let k = randn(&[b, h, len, d], 1);
        let v = randn(&[b, h, len, d], 2);
        let w0 = l.init_fast(b).unwrap();
        // Move away from W_init so the check is generic.
        let w1 = Var::from_tensor(&(&w0.w1 + (randn(w0.w1.dims(), 3) * 0.3).unwrap()).unwrap()).unwrap();
        let w2 = w0.w2.as_ref().map(|t| Var::from_tensor(&(t + (randn(t.dims(), 4) * 0.3).unwrap()).unwrap()).unwrap());
        let fast = FastWeights { w1: w1.as_tensor().clone(), w2: w2.as_ref().map(|v| v.as_tensor().clone()) };
        let analytic = l.kvm_grad(&fast, &k, &v).unwrap();
        let loss = l.kvm_loss(&fast, &k, &v).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let mut pairs = vec![(&w1, &analytic.w1)];
        if let (Some(v2), Some(g2)) = (&w2, &analytic.w2) {
            pairs.push((v2, g2));
        }
        for (var, an) in pairs {
            let auto = flat(grads.get(var.as_tensor()).expect("autodiff gradient"));
            let an = flat(an);
            for (i, (a, b)) in auto.iter().zip(&an).enumerate() {
                close(*a, *b, 1e-10, &format!("{kind:?} autodiff vs analytic [{i}]"));
            }
            // Central finite differences on a few entries.
            let base = var.as_tensor().copy().unwrap();
            let n = an.len();
            for i in [0, n / 3, n / 2, n - 1] {
                let mut e = vec![0.0; n];
                e[i] = 1e-6;
                let bump = Tensor::from_vec(e, base.dims(), &Device::Cpu).unwrap();
                let eval = |t: &Tensor| {
                    var.set(t).unwrap();
                    let f = FastWeights { w1: w1.as_tensor().clone(), w2: w2.as_ref().map(|v| v.as_tensor().clone()) };
                    l.kvm_loss(&f, &k, &v).unwrap().sum_all().unwrap().to_scalar::<f64>().unwrap()
                };
                let fd = (eval(&(&base + &bump).unwrap()) - eval(&(&base - &bump).unwrap())) / 2e-6;
                var.set(&base).unwrap();
                close(fd, an[i], 1e-6, &format!("{kind:?} finite difference vs analytic [{i}]"));
            }
        }
    }
}

/// The outer loss of meta-training in miniature: adapt on (K, V) from context tokens by the
/// analytic KVM step, read out on query tokens, compare with a target.
fn outer_loss(l: &TttLayer, ctx: &Tensor, z: &Tensor, target: &Tensor, steps: usize) -> Tensor {
    let (k, v) = l.keys_values(ctx).unwrap();
    let w = adapt_kvm(l, &l.init_fast(ctx.dims()[0]).unwrap(), &k, &v, steps, 0.5, 1.0).unwrap();
    let y = l.readout(&w, z).unwrap();
    (y - target).unwrap().sqr().unwrap().mean_all().unwrap()
}

#[test]
fn outer_gradient_through_the_inner_step_matches_finite_differences() {
    for kind in [FastKind::Linear, FastKind::Mlp, FastKind::MlpLn, FastKind::LowRank] {
        for steps in [1, 2] {
            let vm = VarMap::new();
            let c = cfg(kind);
            let l = seeded_layer(&vm, c, 0);
            let vars = vm.data().lock().unwrap().clone();
            let ctx = randn(&[2, 5, c.dim], 5);
            let z = randn(&[2, 4, c.dim], 6);
            let target = randn(&[2, 4, c.dim], 7);
            let grads = outer_loss(&l, &ctx, &z, &target, steps).backward().unwrap();
            for name in ["w1_init", "theta_k", "theta_v", "theta_q", "theta_o"].into_iter().chain((kind != FastKind::Linear).then_some("w2_init")) {
                let var = &vars[name];
                let g = flat(grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name} got no gradient")));
                assert!(g.iter().any(|x| x.abs() > 1e-8), "{name}: zero gradient");
                let base = var.as_tensor().copy().unwrap();
                let n = g.len();
                for i in [0, n / 2, n - 1] {
                    let mut e = vec![0.0; n];
                    e[i] = 1e-6;
                    let bump = Tensor::from_vec(e, base.dims(), &Device::Cpu).unwrap();
                    let eval = |t: &Tensor| {
                        var.set(t).unwrap();
                        outer_loss(&layer(&vm, c), &ctx, &z, &target, steps).to_scalar::<f64>().unwrap()
                    };
                    let fd = (eval(&(&base + &bump).unwrap()) - eval(&(&base - &bump).unwrap())) / 2e-6;
                    var.set(&base).unwrap();
                    close(fd, g[i], 1e-5, &format!("{kind:?} N={steps} ∂/∂{name}[{i}]"));
                }
            }
        }
    }
}

/// Solves (KᵀK) A = KᵀV for a single head with faer: the least-squares fast weights.
fn least_squares(k: &[f64], v: &[f64], l: usize, d: usize) -> Vec<f64> {
    use faer::Mat;
    let km = Mat::<f64>::from_fn(l, d, |i, j| k[i * d + j]);
    let vm = Mat::<f64>::from_fn(l, d, |i, j| v[i * d + j]);
    let ktk = km.transpose() * &km;
    let ktv = km.transpose() * &vm;
    use faer::linalg::solvers::Solve;
    let a = ktk.partial_piv_lu().solve(&ktv);
    (0..d).flat_map(|i| (0..d).map(move |j| (i, j))).map(|(i, j)| a[(i, j)]).collect()
}

#[test]
fn linear_witness_converges_to_least_squares_and_reads_out_linear_attention() {
    let c = TttConfig { dim: 4, heads: 1, head_dim: 4, fast_hidden: 4, kind: FastKind::Linear, qk_norm: false, read_delta: false, read_gain: 1.0 };
    let vm = VarMap::new();
    let l = layer(&vm, c);
    let (len, d) = (12, 4);
    let k = randn(&[1, 1, len, d], 11);
    let v = randn(&[1, 1, len, d], 12);
    // Repeated inner steps on L_KVM alone: W → (KᵀK)⁻¹ KᵀV in our row convention, i.e. the
    // paper's W* = V_hᵀ K_h (K_hᵀ K_h)⁻¹ acting on column vectors (eq. A.2–A.4).
    let w = adapt_kvm(&l, &l.init_fast(1).unwrap(), &k, &v, 3000, 0.1, 1.0).unwrap();
    let want = least_squares(&flat(&k), &flat(&v), len, d);
    for (i, (a, b)) in flat(&w.w1).iter().zip(&want).enumerate() {
        close(*a, *b, 1e-8, &format!("W[{i}]"));
    }
    // A different W_init converges to the same memory: it is a property of (K, V) alone.
    let w_other = adapt_kvm(&l, &FastWeights { w1: randn(&[1, 1, d, d], 13), w2: None }, &k, &v, 3000, 0.1, 1.0).unwrap();
    for (a, b) in flat(&w_other.w1).iter().zip(&want) {
        close(*a, *b, 1e-8, "W from another start");
    }

    // Isotropic keys (orthonormal columns, KᵀK = I): the readout of a query q is Σᵢ (kᵢᵀq) vᵢ.
    let raw = faer::Mat::<f64>::from_fn(len, d, |i, j| flat(&k)[i * d + j]);
    let q_mat = raw.qr().compute_thin_Q();
    let kiso: Vec<f64> = (0..len).flat_map(|i| (0..d).map(move |j| (i, j))).map(|(i, j)| q_mat[(i, j)]).collect();
    let kt = Tensor::from_vec(kiso.clone(), (1, 1, len, d), &Device::Cpu).unwrap();
    let w = adapt_kvm(&l, &l.init_fast(1).unwrap(), &kt, &v, 3000, 2.0, 1.0).unwrap();
    let q = randn(&[1, 1, 3, d], 14);
    let out = flat(&l.apply(&w, &q).unwrap());
    let (qv, vv) = (flat(&q), flat(&v));
    for r in 0..3 {
        for j in 0..d {
            let attn: f64 = (0..len).map(|i| (0..d).map(|m| kiso[i * d + m] * qv[r * d + m]).sum::<f64>() * vv[i * d + j]).sum();
            close(out[r * d + j], attn, 1e-8, &format!("linear attention [{r},{j}]"));
        }
    }
}

#[test]
fn a_fresh_branch_adds_nothing_and_adaptation_changes_only_fast_weights() {
    let vm = VarMap::new();
    let c = cfg(FastKind::Mlp);
    let l = layer(&vm, c);
    let z = randn(&[1, 4, c.dim], 21);
    let y = l.readout(&l.init_fast(1).unwrap(), &z).unwrap();
    assert!(flat(&y).iter().all(|x| *x == 0.0), "θ_O = 0 at creation");
    let before: Vec<Vec<f64>> = l.slow_params().iter().map(|t| flat(t)).collect();
    let (k, v) = l.keys_values(&randn(&[1, 6, c.dim], 22)).unwrap();
    let w0 = l.init_fast(1).unwrap();
    let loss0 = l.kvm_loss(&w0, &k, &v).unwrap().sum_all().unwrap().to_scalar::<f64>().unwrap();
    let w1 = adapt_kvm(&l, &w0, &k, &v, 1, 0.1, 1.0).unwrap();
    let loss1 = l.kvm_loss(&w1, &k, &v).unwrap().sum_all().unwrap().to_scalar::<f64>().unwrap();
    assert!(loss1 < loss0, "one step lowers L_KVM: {loss0} → {loss1}");
    assert_ne!(flat(&w1.w1), flat(&w0.w1));
    let after: Vec<Vec<f64>> = l.slow_params().iter().map(|t| flat(t)).collect();
    assert_eq!(before, after, "slow parameters untouched");
}

#[test]
fn normalised_keys_make_the_inner_step_independent_of_the_key_scale() {
    // With qk_norm the keys and queries have unit RMS per head and token, so scaling θ_K and
    // θ_Q (as meta-training may) changes neither the keys, nor the KVM step, nor the read-out;
    // without it the same scaling changes the step (and can make it overshoot).
    for kind in [FastKind::Linear, FastKind::Mlp] {
        let run = |norm: bool, scale: f64| -> (Vec<f64>, Vec<f64>, Vec<f64>) {
            let vm = VarMap::new();
            let _ = layer(&vm, TttConfig { qk_norm: norm, ..cfg(kind) });
            wam_core::model::seeded_init(&vm, 4, |_, _| 0.5).unwrap();
            let l = layer(&vm, TttConfig { qk_norm: norm, ..cfg(kind) });
            let l = TttLayer { theta_k: (&l.theta_k * scale).unwrap(), theta_q: (&l.theta_q * scale).unwrap(), theta_o: randn(&[6, 6], 9), ..l };
            let (h, z) = (randn(&[2, 5, 6], 1), randn(&[2, 4, 6], 2));
            let (k, v) = l.keys_values(&h).unwrap();
            let w = adapt_kvm(&l, &l.init_fast(2).unwrap(), &k, &v, 1, 0.5, 1.0).unwrap();
            (flat(&k), flat(&w.w1), flat(&l.readout(&w, &z).unwrap()))
        };
        let (k, w, r) = run(true, 1.0);
        let d = 3.0;
        for row in k.chunks(3) {
            close(row.iter().map(|x| x * x).sum::<f64>() / d, 1.0, 1e-5, "unit RMS key");
        }
        let (k10, w10, r10) = run(true, 10.0);
        for (a, b, what) in [(&k, &k10, "keys"), (&w, &w10, "memory"), (&r, &r10, "read-out")] {
            a.iter().zip(b.iter()).for_each(|(x, y)| close(*x, *y, 1e-4, what));
        }
        let (_, w_raw, _) = run(false, 1.0);
        let (_, w_raw10, _) = run(false, 10.0);
        assert!(w_raw.iter().zip(&w_raw10).any(|(x, y)| (x - y).abs() > 1e-3), "{kind:?}: without qk_norm the step follows the key scale");
    }
}

#[test]
fn the_delta_read_out_adds_nothing_at_w_init_and_what_was_written_after_a_step() {
    let vm = VarMap::new();
    let _ = layer(&vm, TttConfig { read_delta: true, ..cfg(FastKind::Mlp) });
    wam_core::model::seeded_init(&vm, 5, |_, _| 0.5).unwrap();
    let l = layer(&vm, TttConfig { read_delta: true, ..cfg(FastKind::Mlp) });
    let l = TttLayer { theta_o: randn(&[6, 6], 9), ..l };
    let (h, z) = (randn(&[1, 5, 6], 1), randn(&[2, 4, 6], 2));
    let w0 = l.init_fast(1).unwrap();
    assert!(flat(&l.readout(&w0, &z).unwrap()).iter().all(|x| x.abs() < 1e-12), "the memory at W_init adds something");
    let (k, v) = l.keys_values(&h).unwrap();
    let w = adapt_kvm(&l, &w0, &k, &v, 1, 0.5, 1.0).unwrap();
    // What it adds is the paper's read-out at W minus the one at W_init.
    let paper = TttLayer { cfg: TttConfig { read_delta: false, ..l.cfg }, ..l.clone() };
    let want: Vec<f64> = flat(&paper.readout(&w, &z).unwrap()).iter().zip(flat(&paper.readout(&w0, &z).unwrap())).map(|(a, b)| a - b).collect();
    let got = flat(&l.readout(&w, &z).unwrap());
    assert!(got.iter().any(|x| x.abs() > 1e-6));
    got.iter().zip(&want).for_each(|(a, b)| close(*a, *b, 1e-9, "delta read-out"));
}

#[test]
fn the_read_gain_amplifies_what_the_memory_wrote_and_nothing_else() {
    let vm = VarMap::new();
    let c = TttConfig { read_gain: 7.0, ..cfg(FastKind::Mlp) };
    let _ = layer(&vm, c);
    wam_core::model::seeded_init(&vm, 6, |_, _| 0.5).unwrap();
    let l = layer(&vm, c);
    let l = TttLayer { theta_o: randn(&[6, 6], 10), ..l };
    let paper = TttLayer { cfg: TttConfig { read_gain: 1.0, ..l.cfg }, ..l.clone() };
    let (h, z) = (randn(&[1, 5, 6], 3), randn(&[2, 4, 6], 4));
    let w0 = l.init_fast(1).unwrap();
    // At W_init the gain changes nothing.
    flat(&l.readout(&w0, &z).unwrap()).iter().zip(flat(&paper.readout(&w0, &z).unwrap())).for_each(|(a, b)| close(*a, b, 1e-12, "read-out at W_init"));
    // After a step it reads W_init + 7 (W − W_init) with the paper's read-out.
    let (k, v) = l.keys_values(&h).unwrap();
    let w = adapt_kvm(&l, &w0, &k, &v, 1, 0.5, 1.0).unwrap();
    let amp = |a: &Tensor, b: &Tensor| (b + ((a - b).unwrap() * 7.0).unwrap()).unwrap();
    let wide = FastWeights { w1: amp(&w.w1, &w0.w1), w2: Some(amp(w.w2.as_ref().unwrap(), w0.w2.as_ref().unwrap())) };
    let got = flat(&l.readout(&w, &z).unwrap());
    let want = flat(&paper.readout(&wide, &z).unwrap());
    assert!(got.iter().zip(flat(&paper.readout(&w, &z).unwrap())).any(|(a, b)| (a - b).abs() > 1e-6), "the gain changed nothing");
    got.iter().zip(&want).for_each(|(a, b)| close(*a, *b, 1e-9, "gained read-out"));
    // The inner step itself is the paper's.
    let wp = adapt_kvm(&paper, &w0, &k, &v, 1, 0.5, 1.0).unwrap();
    flat(&w.w1).iter().zip(flat(&wp.w1)).for_each(|(a, b)| close(*a, b, 0.0, "the write"));
    // With one inner step (N = 1) the gain is the inner step size in disguise: W_init − α η ∇,
    // so reading at gain 7 after a step of η is the paper's read-out after a step of 7 η.
    let big = adapt_kvm(&paper, &w0, &k, &v, 1, 7.0 * 0.5, 1.0).unwrap();
    flat(&paper.readout(&big, &z).unwrap()).iter().zip(&got).for_each(|(a, b)| close(*a, *b, 1e-9, "gain α after η = paper after α η"));
}
