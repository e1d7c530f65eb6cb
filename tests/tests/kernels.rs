//! Our fused kernels against candle's composed ops. GELU: value, first derivative (its
//! backward) and second derivative (the backward of its derivative, which the exact
//! meta-gradient uses), the last against central finite differences. LayerNorm + modulation and
//! the scaled softmax: value and gradients. The bias add, the gated residual and the AdaLN
//! modulation also on the second-order path: their Hessian-vector products equal candle's.
use wam_core::model::candle_core::{DType, Device, Tensor, Var};
use wam_core::model::kernels::{gelu, gelu_composed, gelu_grad};

fn xs(dtype: DType) -> Tensor {
    // Past both tails and through zero, in a shape whose size spans several parallel chunks.
    let v: Vec<f64> = (0..40_000).map(|i| -6.0 + 12.0 * (i as f64 * 0.618_034).fract()).collect();
    Tensor::from_vec(v, (200, 200), &Device::Cpu).unwrap().to_dtype(dtype).unwrap()
}

fn flat(t: &Tensor) -> Vec<f64> {
    t.flatten_all().unwrap().to_dtype(DType::F64).unwrap().to_vec1().unwrap()
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn fused_gelu_matches_the_composed_ops_in_value_and_gradient() {
    for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 2e-6)] {
        let x = Var::from_tensor(&xs(dtype)).unwrap();
        let fused = gelu(x.as_tensor()).unwrap();
        let composed = gelu_composed(x.as_tensor()).unwrap();
        assert!(max_diff(&flat(&fused), &flat(&composed)) < tol, "{dtype:?} value");
        let gf = fused.sum_all().unwrap().backward().unwrap().get(x.as_tensor()).cloned().unwrap();
        let gc = composed.sum_all().unwrap().backward().unwrap().get(x.as_tensor()).cloned().unwrap();
        assert!(max_diff(&flat(&gf), &flat(&gc)) < 10.0 * tol, "{dtype:?} first derivative");
        assert!(max_diff(&flat(&gf), &flat(&gelu_grad(x.as_tensor()).unwrap())) < tol);
    }
}

#[test]
fn the_derivative_of_the_fused_derivative_matches_finite_differences() {
    let x = Var::from_tensor(&xs(DType::F64)).unwrap();
    let g2 = gelu_grad(x.as_tensor()).unwrap().sum_all().unwrap().backward().unwrap().get(x.as_tensor()).cloned().unwrap();
    let h = 1e-5;
    let up = flat(&gelu_grad(&(x.as_tensor() + h).unwrap()).unwrap());
    let down = flat(&gelu_grad(&(x.as_tensor() - h).unwrap()).unwrap());
    let fd: Vec<f64> = up.iter().zip(&down).map(|(u, d)| (u - d) / (2.0 * h)).collect();
    assert!(max_diff(&flat(&g2), &fd) < 1e-7, "second derivative");
}

#[test]
fn fused_layer_norm_modulation_matches_the_composed_ops_in_value_and_gradients() {
    use wam_core::model::kernels::{ln_modulate, ln_modulate_composed};
    let dev = Device::Cpu;
    let mut r = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(5);
    for (dtype, tol) in [(DType::F64, 1e-10), (DType::F32, 1e-4)] {
        let t = |shape: &[usize], r: &mut rand_chacha::ChaCha8Rng| Var::from_tensor(&wam_core::model::wam::randn(shape, r, &dev).unwrap().affine(1.5, 0.3).unwrap().to_dtype(dtype).unwrap()).unwrap();
        // 3 examples × 70 tokens × 24 features: rows span several parallel chunks.
        let (x, sc, sh) = (t(&[3, 70, 24], &mut r), t(&[3, 1, 24], &mut r), t(&[3, 1, 24], &mut r));
        let w = wam_core::model::wam::randn(&[3, 70, 24], &mut r, &dev).unwrap().to_dtype(dtype).unwrap();
        let fused = ln_modulate(x.as_tensor(), sh.as_tensor(), sc.as_tensor()).unwrap();
        let composed = ln_modulate_composed(x.as_tensor(), sh.as_tensor(), sc.as_tensor()).unwrap();
        assert!(max_diff(&flat(&fused), &flat(&composed)) < tol, "{dtype:?} value");
        let gf = (&fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let gc = (&composed * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in [("x", &x), ("scale", &sc), ("shift", &sh)] {
            let (a, b) = (gf.get(v.as_tensor()).unwrap(), gc.get(v.as_tensor()).unwrap());
            assert!(max_diff(&flat(a), &flat(b)) < 10.0 * tol, "{dtype:?} d{name}");
        }
    }
}

#[test]
fn fused_scaled_softmax_matches_the_composed_ops_in_value_and_gradient() {
    use wam_core::model::kernels::{softmax_scaled, softmax_scaled_composed};
    let dev = Device::Cpu;
    let mut r = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(6);
    for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 1e-6)] {
        // Attention-shaped: 3 × 4 heads × 73 queries × 73 keys, rows over several parallel
        // chunks; large logits check the max subtraction (exp would overflow without it).
        let x = Var::from_tensor(&wam_core::model::wam::randn(&[3, 4, 73, 73], &mut r, &dev).unwrap().affine(30.0, 0.0).unwrap().to_dtype(dtype).unwrap()).unwrap();
        let w = wam_core::model::wam::randn(&[3, 4, 73, 73], &mut r, &dev).unwrap().to_dtype(dtype).unwrap();
        let s = 0.25;
        let fused = softmax_scaled(x.as_tensor(), s).unwrap();
        let composed = softmax_scaled_composed(x.as_tensor(), s).unwrap();
        assert!(max_diff(&flat(&fused), &flat(&composed)) < tol, "{dtype:?} value");
        let rows = flat(&fused.sum_keepdim(3).unwrap());
        assert!(rows.iter().all(|v| (v - 1.0).abs() < 10.0 * tol), "{dtype:?} rows sum to 1");
        let gf = (&fused * &w).unwrap().sum_all().unwrap().backward().unwrap().get(x.as_tensor()).cloned().unwrap();
        let gc = (&composed * &w).unwrap().sum_all().unwrap().backward().unwrap().get(x.as_tensor()).cloned().unwrap();
        assert!(max_diff(&flat(&gf), &flat(&gc)) < 10.0 * tol, "{dtype:?} gradient");
    }
}

#[test]
fn fused_attention_matches_the_composed_ops_in_value_and_gradient() {
    use wam_core::model::kernels::{attention, attention_composed};
    let dev = Device::Cpu;
    let mut r = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(9);
    for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 2e-5)] {
        // The policy's shapes: 3 examples × 73 tokens (64 video + 9 action), 4 heads of 8, and
        // one batch-1 call; logits large enough that the max subtraction matters.
        for (b, l, heads, dh) in [(3, 73, 4, 8), (1, 9, 2, 4)] {
            let qkv = Var::from_tensor(&wam_core::model::wam::randn(&[b, l, 3 * heads * dh], &mut r, &dev).unwrap().affine(3.0, 0.0).unwrap().to_dtype(dtype).unwrap()).unwrap();
            let w = wam_core::model::wam::randn(&[b, l, heads * dh], &mut r, &dev).unwrap().to_dtype(dtype).unwrap();
            let fused = attention(qkv.as_tensor(), heads).unwrap();
            let composed = attention_composed(qkv.as_tensor(), heads).unwrap();
            assert_eq!(fused.dims(), [b, l, heads * dh]);
            assert!(max_diff(&flat(&fused), &flat(&composed)) < tol, "{dtype:?} {b}×{l} value");
            let gf = (&fused * &w).unwrap().sum_all().unwrap().backward().unwrap().get(qkv.as_tensor()).cloned().unwrap();
            let gc = (&composed * &w).unwrap().sum_all().unwrap().backward().unwrap().get(qkv.as_tensor()).cloned().unwrap();
            assert_eq!(gf.dims(), qkv.dims());
            assert!(max_diff(&flat(&gf), &flat(&gc)) < 10.0 * tol, "{dtype:?} {b}×{l} gradient");
        }
        // A width that does not split into the heads is refused, not misread.
        let bad = Tensor::zeros((1, 4, 3 * 10), dtype, &dev).unwrap();
        assert!(attention(&bad, 4).is_err());
    }
}

#[test]
fn fused_bias_add_and_gated_residual_match_the_composed_ops_in_value_and_gradients() {
    use wam_core::model::kernels::{bias_add, gated_add, sum_mid_keepdim};
    let dev = Device::Cpu;
    let mut r = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(7);
    for dtype in [DType::F64, DType::F32] {
        let tol = if dtype == DType::F64 { 1e-12 } else { 2e-5 };
        let t = |shape: &[usize], r: &mut rand_chacha::ChaCha8Rng| Var::from_tensor(&wam_core::model::wam::randn(shape, r, &dev).unwrap().to_dtype(dtype).unwrap()).unwrap();
        // 3 examples × 700 tokens × 40 features: the sums run over several chunks of rows.
        let (z, y, gate) = (t(&[3, 700, 40], &mut r), t(&[3, 700, 40], &mut r), t(&[3, 1, 40], &mut r));
        let w = wam_core::model::wam::randn(&[3, 700, 40], &mut r, &dev).unwrap().to_dtype(dtype).unwrap();
        let fused = gated_add(z.as_tensor(), y.as_tensor(), gate.as_tensor()).unwrap();
        let composed = (z.as_tensor() + y.as_tensor().broadcast_mul(gate.as_tensor()).unwrap()).unwrap();
        // The same arithmetic element by element: equal, not just close.
        assert_eq!(flat(&fused), flat(&composed), "{dtype:?} gated value");
        let gf = (&fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let gc = (&composed * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in [("z", &z), ("y", &y), ("gate", &gate)] {
            let (a, b) = (gf.get(v.as_tensor()).unwrap(), gc.get(v.as_tensor()).unwrap());
            assert_eq!(a.dims(), b.dims(), "d{name} shape");
            assert!(max_diff(&flat(a), &flat(b)) < tol * 100.0, "{dtype:?} d{name}");
        }

        let (x, b) = (t(&[2100, 40], &mut r), t(&[40], &mut r));
        let w = wam_core::model::wam::randn(&[2100, 40], &mut r, &dev).unwrap().to_dtype(dtype).unwrap();
        let fused = bias_add(x.as_tensor(), b.as_tensor()).unwrap();
        let composed = x.as_tensor().broadcast_add(b.as_tensor()).unwrap();
        assert_eq!(flat(&fused), flat(&composed), "{dtype:?} bias value");
        let gf = (&fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let gc = (&composed * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for (name, v) in [("x", &x), ("b", &b)] {
            let (a, c) = (gf.get(v.as_tensor()).unwrap(), gc.get(v.as_tensor()).unwrap());
            assert_eq!(a.dims(), c.dims(), "d{name} shape");
            assert!(max_diff(&flat(a), &flat(c)) < tol * 100.0, "{dtype:?} d{name}");
        }

        // The sum itself, and its independence of how the threads split the work: the same
        // input gives the same bits every time.
        let s = sum_mid_keepdim(y.as_tensor(), Some(z.as_tensor())).unwrap();
        let reference = (y.as_tensor() * z.as_tensor()).unwrap().sum_keepdim(1).unwrap();
        assert_eq!(s.dims(), &[3, 1, 40]);
        assert!(max_diff(&flat(&s), &flat(&reference)) < tol * 100.0, "{dtype:?} sum");
        for _ in 0..5 {
            assert_eq!(flat(&sum_mid_keepdim(y.as_tensor(), Some(z.as_tensor())).unwrap()), flat(&s));
        }
        // A bias that does not fit is an error from the composed path, not a panic.
        assert!(bias_add(x.as_tensor(), &Tensor::zeros(7, dtype, &dev).unwrap()).is_err());
    }
}

#[test]
fn batched_products_match_candle_in_value_and_gradients_on_strided_and_broadcast_operands() {
    use wam_core::model::kernels::bmm;
    let dev = Device::Cpu;
    let mut r = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(9);
    for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 1e-5)] {
        let mut t = |shape: &[usize]| Var::from_tensor(&wam_core::model::wam::randn(shape, &mut r, &dev).unwrap().to_dtype(dtype).unwrap()).unwrap();
        // (lhs, rhs, the lhs read through its transpose): per-example memories [B, H, ·, ·]; a
        // transposed view (Kᵀ in the KVM gradient); one memory read by a batch (batch 1
        // broadcast); and plain 3-D.
        let cases = [(t(&[3, 4, 5, 6]), t(&[3, 4, 6, 7]), false), (t(&[3, 4, 6, 5]), t(&[3, 4, 6, 7]), true), (t(&[3, 4, 5, 6]), t(&[1, 4, 6, 7]), false), (t(&[5, 9, 4]), t(&[5, 4, 3]), false)];
        for (i, (a, b, transposed)) in cases.iter().enumerate() {
            let lhs = if *transposed { a.as_tensor().t().unwrap() } else { a.as_tensor().clone() };
            let ours = bmm(&lhs, b.as_tensor()).unwrap();
            let theirs = lhs.broadcast_matmul(b.as_tensor()).unwrap();
            assert_eq!(ours.dims(), theirs.dims(), "case {i}");
            assert!(max_diff(&flat(&ours), &flat(&theirs)) < tol, "{dtype:?} case {i} value");
            // A weighted sum, so every output element's gradient differs.
            let w = (theirs.ones_like().unwrap().cumsum(theirs.rank() - 1).unwrap() * 0.1).unwrap();
            let go = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
            let gt = (theirs * &w).unwrap().sum_all().unwrap().backward().unwrap();
            for (v, name) in [(a, "lhs"), (b, "rhs")] {
                let (x, y) = (go.get(v.as_tensor()).unwrap(), gt.get(v.as_tensor()).unwrap());
                assert_eq!(x.dims(), v.dims(), "case {i} {name}");
                assert!(max_diff(&flat(x), &flat(y)) < 10.0 * tol, "{dtype:?} case {i} {name} gradient");
            }
        }
    }
    let a = Tensor::zeros((2, 3, 4), DType::F32, &dev).unwrap();
    assert!(bmm(&a, &Tensor::zeros((2, 5, 4), DType::F32, &dev).unwrap()).is_err(), "inner dimensions differ");
    // An empty inner dimension gives zeros.
    let e = bmm(&Tensor::zeros((2, 3, 0), DType::F32, &dev).unwrap(), &Tensor::zeros((2, 0, 4), DType::F32, &dev).unwrap()).unwrap();
    assert_eq!((e.dims(), flat(&e).iter().all(|&v| v == 0.0)), (&[2, 3, 4][..], true));
}

#[test]
fn the_kernels_exponential_is_within_f32_rounding_of_libm_over_its_range() {
    use wam_core::model::kernels::exp_f32;
    // Every 997th f32 in [−87, 88] and the ends, against libm's f64 exp.
    let mut worst: f64 = 0.0;
    let (lo, hi) = ((-87.0f32).to_bits(), 88.0f32.to_bits());
    // Bit patterns from +0 up to 88 and from −0 down to −87.
    let xs = (0..=hi).step_by(997).chain((0x8000_0000..=lo).step_by(997)).map(f32::from_bits).chain([-87.0, 0.0, 88.0]);
    for x in xs {
        let (ours, truth) = (exp_f32(x) as f64, (x as f64).exp());
        worst = worst.max((ours - truth).abs() / truth);
    }
    assert!(worst < 4e-7, "worst relative error {worst:e}");
    // Clamped outside, so GELU's tanh and the softmax saturate instead of overflowing.
    assert!(exp_f32(1e4).is_finite() && exp_f32(-1e4) > 0.0 && exp_f32(-1e4) < 1e-37);
}

#[test]
fn fused_ops_of_the_second_order_path_match_the_composed_ops_in_hessian_vector_products() {
    use wam_core::model::kernels::{bias_add, gate_mul, gated_add, ln_modulate, ln_modulate_composed, sum_mid_keepdim};
    if wam_tests::ran_with_second_order("fused_ops_of_the_second_order_path_match_the_composed_ops_in_hessian_vector_products") {
        return;
    }
    let dev = Device::Cpu;
    let mut r = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(8);
    let mut t = |shape: &[usize]| Var::from_tensor(&(wam_core::model::wam::randn(shape, &mut r, &dev).unwrap() * 0.5).unwrap().to_dtype(DType::F64).unwrap()).unwrap();
    // Sizes above the fused kernels' grain, so the fused forms run.
    let (x, y, gate, shift) = (t(&[3, 700, 40]), t(&[3, 700, 40]), t(&[3, 1, 40]), t(&[3, 1, 40]));
    let (rows, bias) = (t(&[2100, 40]), t(&[40]));
    let (w, v) = (t(&[3, 700, 40]), t(&[3, 700, 40]));
    // L = Σ w · GELU(op(inputs)); the Hessian-vector product ∂/∂inputs Σ_i ⟨v_i, ∂L/∂input_i⟩,
    // with each v_i a slice of `v` in the input's shape, through the op's backward pass.
    let like = |t: &Var, dims: &[usize]| t.as_tensor().flatten_all().unwrap().narrow(0, 0, dims.iter().product()).unwrap().reshape(dims).unwrap();
    let hvp = |out: &Tensor, inputs: &[&Var]| -> Vec<Vec<f64>> {
        let l = (gelu(out).unwrap() * like(&w, out.dims())).unwrap().sum_all().unwrap();
        let g = l.backward().unwrap();
        let mut dot: Option<Tensor> = None;
        for x in inputs {
            let gi = g.get(x.as_tensor()).unwrap();
            let term = (gi * like(&v, gi.dims())).unwrap().sum_all().unwrap();
            dot = Some(match dot {
                Some(d) => (d + term).unwrap(),
                None => term,
            });
        }
        let h = dot.unwrap().backward().unwrap();
        inputs.iter().map(|x| flat(h.get(x.as_tensor()).expect("a second-order gradient"))).collect()
    };
    let check = |what: &str, fused: Vec<Vec<f64>>, composed: Vec<Vec<f64>>| {
        for (i, (a, b)) in fused.iter().zip(&composed).enumerate() {
            let scale = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            assert!(scale > 0.0, "{what}: input {i} has no second-order gradient");
            assert!(max_diff(a, b) < 1e-10 * (1.0 + scale), "{what}: input {i}, {} against {scale}", max_diff(a, b));
        }
    };
    let (xs, ys, gs, ss) = (x.as_tensor(), y.as_tensor(), gate.as_tensor(), shift.as_tensor());
    check("gated_add", hvp(&gated_add(xs, ys, gs).unwrap(), &[&x, &y, &gate]), hvp(&(xs + ys.broadcast_mul(gs).unwrap()).unwrap(), &[&x, &y, &gate]));
    check("bias_add", hvp(&bias_add(rows.as_tensor(), bias.as_tensor()).unwrap(), &[&rows, &bias]), hvp(&rows.as_tensor().broadcast_add(bias.as_tensor()).unwrap(), &[&rows, &bias]));
    check("ln_modulate", hvp(&ln_modulate(xs, ss, gs).unwrap(), &[&x, &gate, &shift]), hvp(&ln_modulate_composed(xs, ss, gs).unwrap(), &[&x, &gate, &shift]));
    check("gate_mul", hvp(&gate_mul(ys, gs).unwrap(), &[&y, &gate]), hvp(&ys.broadcast_mul(gs).unwrap(), &[&y, &gate]));
    check("sum_mid_keepdim", hvp(&sum_mid_keepdim(xs, Some(ys)).unwrap(), &[&x, &y]), hvp(&(xs * ys).unwrap().sum_keepdim(1).unwrap(), &[&x, &y]));
}
