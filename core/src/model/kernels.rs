//! Our own CPU kernels, where candle's composed ops cost more than the matmuls around them.
//!
//! GELU (tanh form) as one fused pass over the data, spread over the cores, with its first and
//! second derivative as fused ops too: `gelu`'s backward is `grad · gelu′(x)` and `gelu′`'s
//! backward is `grad · gelu″(x)`, so first- *and* second-order autodiff (the exact
//! meta-gradient, `CANDLE_GRAD_DO_NOT_DETACH=1`) stay exact. Candle's composed version
//! ([`gelu_composed`], kept as the reference the tests compare against) runs ten single-threaded
//! elementwise ops forward and about twenty backward.
//!
//! With u = c (x + a x³), t = tanh u, u′ = c (1 + 3 a x²), u″ = 6 a c x:
//!   gelu(x)  = ½ x (1 + t)
//!   gelu′(x) = ½ (1 + t) + ½ x (1 − t²) u′
//!   gelu″(x) = (1 − t²) (u′ + ½ x (u″ − 2 t u′²))

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// √(2/π), for the tanh form of GELU.
pub const GELU_C: f64 = 0.797_884_560_802_865_4;
/// The cubic coefficient of the tanh form.
pub const GELU_A: f64 = 0.044715;

/// Elements per parallel task: below this a thread hand-off costs more than it saves.
const GRAIN: usize = 1 << 14;

#[derive(Clone, Copy)]
enum Order {
    Value,
    First,
    Second,
}

/// e^x in f32 from arithmetic alone, with no call into libm, so the loops around it vectorise
/// (glibc's expf was 5 % of a meta-training step and kept GELU and the softmax scalar):
/// x = n ln 2 + r with |r| ≤ ln 2 / 2, e^r by its Taylor series to r⁷ (truncation under 6e-9
/// relative, below f32's rounding), 2ⁿ from the exponent bits. x is clamped to [−87, 88],
/// where e^x stays a normal f32 (GELU's tanh and the softmax have saturated well before).
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    // ln 2 in two parts: the first has 9 significant bits, so n · LN2_HI is exact for |n| ≤ 127.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding and taking away 1.5 · 2²³ rounds to the nearest integer in plain arithmetic
    // (`f32::round` is a libm call on x86-64's baseline).
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E + ROUND) - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    p * f32::from_bits(((n as i32 + 127) << 23) as u32)
}

/// The exponential of our kernels: [`exp_f32`] in f32, libm's in f64 (the tests' reference
/// precision).
trait ExpK: Copy {
    fn exp_k(self) -> Self;
}

impl ExpK for f32 {
    #[inline(always)]
    fn exp_k(self) -> f32 {
        exp_f32(self)
    }
}

impl ExpK for f64 {
    #[inline(always)]
    fn exp_k(self) -> f64 {
        self.exp()
    }
}

macro_rules! gelu_at {
    ($t:ty, $order:expr, $x:expr) => {{
        let x: $t = $x;
        let c = GELU_C as $t;
        let a = GELU_A as $t;
        let x2 = x * x;
        // tanh from one exp: glibc's tanhf (built on expm1f) was a quarter of the model's
        // time; this form is exact to ~1e-7 absolute and saturates correctly (e^{2u} → ∞ or 0).
        let t = 1.0 - 2.0 / ((2.0 * c * (x + a * x2 * x)).exp_k() + 1.0);
        match $order {
            Order::Value => 0.5 * x * (1.0 + t),
            Order::First => {
                let du = c * (1.0 + 3.0 * a * x2);
                0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * du
            }
            Order::Second => {
                let du = c * (1.0 + 3.0 * a * x2);
                let ddu = 6.0 * a * c * x;
                (1.0 - t * t) * (du + 0.5 * x * (ddu - 2.0 * t * du * du))
            }
        }
    }};
}

/// One chunk of f32 GELU (or a derivative), one loop per order so that it vectorises.
#[inline(always)]
fn gelu_chunk_f32(o: &mut [f32], x: &[f32], order: Order) {
    match order {
        Order::Value => o.iter_mut().zip(x).for_each(|(o, &x)| *o = gelu_at!(f32, Order::Value, x)),
        Order::First => o.iter_mut().zip(x).for_each(|(o, &x)| *o = gelu_at!(f32, Order::First, x)),
        Order::Second => o.iter_mut().zip(x).for_each(|(o, &x)| *o = gelu_at!(f32, Order::Second, x)),
    }
}

/// [`gelu_chunk_f32`] compiled for AVX2 and FMA (8 lanes instead of SSE's 4). Rust does not
/// contract `a * b + c` into an FMA by itself, so both versions do the same arithmetic.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn gelu_chunk_f32_avx2(o: &mut [f32], x: &[f32], order: Order) {
    gelu_chunk_f32(o, x, order)
}

/// Whether this CPU runs the AVX2 versions (checked once; the answer is cached by std).
fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn map_f32(xs: &[f32], order: Order) -> Vec<f32> {
    let mut out = vec![0f32; xs.len()];
    let wide = avx2();
    out.par_chunks_mut(GRAIN).zip(xs.par_chunks(GRAIN)).for_each(|(o, x)| {
        #[cfg(target_arch = "x86_64")]
        if wide {
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            return unsafe { gelu_chunk_f32_avx2(o, x, order) };
        }
        let _ = wide;
        gelu_chunk_f32(o, x, order)
    });
    out
}

fn map_f64(xs: &[f64], order: Order) -> Vec<f64> {
    let mut out = vec![0f64; xs.len()];
    out.par_chunks_mut(GRAIN).zip(xs.par_chunks(GRAIN)).for_each(|(o, x)| {
        for (o, &x) in o.iter_mut().zip(x) {
            *o = gelu_at!(f64, order, x);
        }
    });
    out
}

struct GeluOp(Order);

impl CustomOp1 for GeluOp {
    fn name(&self) -> &'static str {
        match self.0 {
            Order::Value => "wam-gelu",
            Order::First => "wam-gelu-grad",
            Order::Second => "wam-gelu-grad2",
        }
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let Some((start, end)) = layout.contiguous_offsets() else { candle_core::bail!("{}: the input must be contiguous", self.name()) };
        let out = match storage {
            CpuStorage::F32(v) => CpuStorage::F32(map_f32(&v[start..end], self.0)),
            CpuStorage::F64(v) => CpuStorage::F64(map_f64(&v[start..end], self.0)),
            _ => candle_core::bail!("{}: only f32 and f64 are supported", self.name()),
        };
        Ok((out, layout.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let next = match self.0 {
            Order::Value => Order::First,
            Order::First => Order::Second,
            // Nothing here differentiates three times.
            Order::Second => return Err(candle_core::Error::BackwardNotSupported { op: "wam-gelu-grad2" }),
        };
        Ok(Some((grad_res * arg.apply_op1(GeluOp(next))?)?))
    }
}

/// GELU (tanh form), fused; differentiable twice.
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(GeluOp(Order::Value))
}

/// d gelu / dx, fused; differentiable once more.
pub fn gelu_grad(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(GeluOp(Order::First))
}

/// GELU from primitive tensor ops: the reference for [`gelu`] in the tests.
pub fn gelu_composed(x: &Tensor) -> Result<Tensor> {
    let inner = ((x + ((x * x)? * x)?.affine(GELU_A, 0.0)?)? * GELU_C)?;
    x * ((inner.tanh()? + 1.0)? * 0.5)?
}

// ----- LayerNorm with AdaLN modulation -----
//
// y = LN(x) · (1 + scale) + shift over the last dimension, x `[B, L, D]`, scale and shift
// `[B, 1, D]` (per example). Composed from primitive ops it is nine single-threaded passes
// forward and some twenty-five backward; fused, one pass each way. The fused backward is not
// itself differentiable, so when this process computes second-order gradients
// (`CANDLE_GRAD_DO_NOT_DETACH=1`, the exact meta-gradient) the LayerNorm runs composed and the
// modulation fused ([`scale_shift`], whose backward is differentiable).
//
// With x̂ = (x − μ) r, r = 1 / √(var + ε), g = dy · (1 + scale):
//   dx = r (g − mean(g) − x̂ · mean(g x̂)),  dscale = Σ_L dy x̂,  dshift = Σ_L dy.

/// The ε of every LayerNorm in the model.
pub const LN_EPS: f64 = 1e-6;

macro_rules! ln_rows {
    ($t:ty, $x:expr, $d:expr, $f:expr) => {{
        let x: &[$t] = $x;
        let d: usize = $d;
        let mut out = vec![0 as $t; x.len()];
        out.par_chunks_mut(d * 64).zip(x.par_chunks(d * 64)).enumerate().for_each(|(ci, (o, xs))| {
            for (ri, (o, xr)) in o.chunks_mut(d).zip(xs.chunks(d)).enumerate() {
                let n = d as $t;
                let mu = xr.iter().sum::<$t>() / n;
                let var = xr.iter().map(|v| (v - mu) * (v - mu)).sum::<$t>() / n;
                let r = 1.0 / (var + LN_EPS as $t).sqrt();
                $f(ci * 64 + ri, o, xr, mu, r);
            }
        });
        out
    }};
}

/// The row's batch index for `[B, L, D]` rows.
fn batch_of(row: usize, l: usize) -> usize {
    row / l.max(1)
}

fn ln_fwd_f32(x: &[f32], sc: &[f32], sh: &[f32], l: usize, d: usize) -> Vec<f32> {
    ln_rows!(f32, x, d, |row: usize, o: &mut [f32], xr: &[f32], mu: f32, r: f32| {
        let b = batch_of(row, l) * d;
        for j in 0..d {
            o[j] = (xr[j] - mu) * r * (1.0 + sc[b + j]) + sh[b + j];
        }
    })
}

fn ln_fwd_f64(x: &[f64], sc: &[f64], sh: &[f64], l: usize, d: usize) -> Vec<f64> {
    ln_rows!(f64, x, d, |row: usize, o: &mut [f64], xr: &[f64], mu: f64, r: f64| {
        let b = batch_of(row, l) * d;
        for j in 0..d {
            o[j] = (xr[j] - mu) * r * (1.0 + sc[b + j]) + sh[b + j];
        }
    })
}

macro_rules! ln_dx {
    ($t:ty, $x:expr, $sc:expr, $dy:expr, $l:expr, $d:expr) => {{
        let (sc, dy, l, d): (&[$t], &[$t], usize, usize) = ($sc, $dy, $l, $d);
        ln_rows!($t, $x, d, |row: usize, o: &mut [$t], xr: &[$t], mu: $t, r: $t| {
            let b = batch_of(row, l) * d;
            let g = &dy[row * d..(row + 1) * d];
            let n = d as $t;
            let (mut mg, mut mgx) = (0 as $t, 0 as $t);
            for j in 0..d {
                let gj = g[j] * (1.0 + sc[b + j]);
                mg += gj;
                mgx += gj * (xr[j] - mu) * r;
            }
            let (mg, mgx) = (mg / n, mgx / n);
            for j in 0..d {
                let gj = g[j] * (1.0 + sc[b + j]);
                o[j] = r * (gj - mg - (xr[j] - mu) * r * mgx);
            }
        })
    }};
}

fn slices<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<CpuSlice<'a>> {
    let Some((a, b)) = l.contiguous_offsets() else { candle_core::bail!("{what}: the input must be contiguous") };
    Ok(match cpu_values(s, what)? {
        CpuSlice::F32(v) => CpuSlice::F32(&v[a..b]),
        CpuSlice::F64(v) => CpuSlice::F64(&v[a..b]),
    })
}

/// The whole f32 or f64 storage (a strided kernel reads it through its layout).
fn cpu_values<'a>(s: &'a CpuStorage, what: &str) -> Result<CpuSlice<'a>> {
    match s {
        CpuStorage::F32(v) => Ok(CpuSlice::F32(v)),
        CpuStorage::F64(v) => Ok(CpuSlice::F64(v)),
        _ => candle_core::bail!("{what}: only f32 and f64 are supported"),
    }
}

/// A kernel of three operands of one dtype, f32 or f64, each contiguous: its f32 or f64 version
/// on their values.
fn map3(
    what: &str,
    (s1, l1): (&CpuStorage, &Layout),
    (s2, l2): (&CpuStorage, &Layout),
    (s3, l3): (&CpuStorage, &Layout),
    f32: impl Fn(&[f32], &[f32], &[f32]) -> Vec<f32>,
    f64: impl Fn(&[f64], &[f64], &[f64]) -> Vec<f64>,
) -> Result<CpuStorage> {
    Ok(match (slices(s1, l1, what)?, slices(s2, l2, what)?, slices(s3, l3, what)?) {
        (CpuSlice::F32(a), CpuSlice::F32(b), CpuSlice::F32(c)) => CpuStorage::F32(f32(a, b, c)),
        (CpuSlice::F64(a), CpuSlice::F64(b), CpuSlice::F64(c)) => CpuStorage::F64(f64(a, b, c)),
        _ => candle_core::bail!("{what}: mixed dtypes"),
    })
}

enum CpuSlice<'a> {
    F32(&'a [f32]),
    F64(&'a [f64]),
}

/// The fused forward: (x, scale, shift) → y.
struct Modulate;

/// The fused input gradient: (x, scale, dy) → dx (not differentiable).
struct ModulateDx;

fn dims_bld(l: &Layout) -> Result<(usize, usize, usize)> {
    l.shape().dims3()
}

impl CustomOp3 for Modulate {
    fn name(&self) -> &'static str {
        "wam-ln-modulate"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (_, l, d) = dims_bld(l1)?;
        let out = map3(self.name(), (s1, l1), (s2, l2), (s3, l3), |x, sc, sh| ln_fwd_f32(x, sc, sh, l, d), |x, sc, sh| ln_fwd_f64(x, sc, sh, l, d))?;
        Ok((out, l1.shape().clone()))
    }
    fn bwd(&self, x: &Tensor, scale: &Tensor, _shift: &Tensor, _res: &Tensor, dy: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let dy = dy.contiguous()?;
        let dx = x.apply_op3_no_bwd(scale, &dy, &ModulateDx)?;
        let zeros = scale.zeros_like()?;
        let xhat = x.apply_op3_no_bwd(&zeros, &zeros, &Modulate)?;
        let dscale = sum_mid_keepdim(&dy, Some(&xhat))?;
        let dshift = sum_mid_keepdim(&dy, None)?;
        Ok((Some(dx), Some(dscale), Some(dshift)))
    }
}

impl CustomOp3 for ModulateDx {
    fn name(&self) -> &'static str {
        "wam-ln-modulate-dx"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (_, l, d) = dims_bld(l1)?;
        let out = map3(self.name(), (s1, l1), (s2, l2), (s3, l3), |x, sc, dy| ln_dx!(f32, x, sc, dy, l, d), |x, sc, dy| ln_dx!(f64, x, sc, dy, l, d))?;
        Ok((out, l1.shape().clone()))
    }
}

/// LN(x) · (1 + scale) + shift for x `[B, L, D]`, scale and shift `[B, 1, D]`: fused, or, when
/// this process takes second-order gradients, the LayerNorm from primitive ops followed by the
/// fused (and differentiable) modulation [`scale_shift`].
pub fn ln_modulate(x: &Tensor, shift: &Tensor, scale: &Tensor) -> Result<Tensor> {
    let (b, _, d) = x.dims3()?;
    if scale.dims() != [b, 1, d] || shift.dims() != [b, 1, d] {
        return ln_modulate_composed(x, shift, scale);
    }
    if super::meta::second_order_enabled() {
        return scale_shift(&layer_norm_composed(x)?, &(scale + 1.0)?, shift);
    }
    x.contiguous()?.apply_op3(&scale.contiguous()?, &shift.contiguous()?, Modulate)
}

/// LayerNorm without affine parameters over the last dimension, from primitive ops.
pub fn layer_norm_composed(x: &Tensor) -> Result<Tensor> {
    let mean = x.mean_keepdim(candle_core::D::Minus1)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(candle_core::D::Minus1)?;
    xc.broadcast_div(&(var + LN_EPS)?.sqrt()?)
}

/// [`ln_modulate`] from primitive ops: the reference, and the second-order path.
pub fn ln_modulate_composed(x: &Tensor, shift: &Tensor, scale: &Tensor) -> Result<Tensor> {
    layer_norm_composed(x)?.broadcast_mul(&(scale + 1.0)?)?.broadcast_add(shift)
}

// ----- Softmax over the last dimension, with a scale -----
//
// y = softmax(s · x) row by row (the attention weights, s = 1/√d folded in). Composed, candle
// runs five single-threaded passes forward (max, sub, exp, sum, div) and about ten backward;
// fused, one parallel pass each way. As for the LayerNorm, the fused backward is not itself
// differentiable: second-order processes run the composed form.
//
//   dx = s · y ⊙ (dy − Σ_j dy_j y_j)

/// One row of logits → softmax(s · row), in place.
macro_rules! softmax_row {
    ($t:ty, $row:expr, $s:expr) => {{
        let (r, s): (&mut [$t], $t) = ($row, $s);
        let m = r.iter().fold(<$t>::NEG_INFINITY, |a, &b| a.max(b));
        // The exponentials in a loop of their own, which vectorises; the sum in order after it.
        r.iter_mut().for_each(|v| *v = (s * (*v - m)).exp_k());
        let z: $t = r.iter().sum();
        let inv = 1.0 / z;
        r.iter_mut().for_each(|v| *v *= inv);
    }};
}

/// One row of the output's gradient dy → the logits' gradient s · y ⊙ (dy − Σ_j dy_j y_j), in place.
macro_rules! softmax_dx_row {
    ($t:ty, $dy:expr, $y:expr, $s:expr) => {{
        let (g, y, s): (&mut [$t], &[$t], $t) = ($dy, $y, $s);
        let dot: $t = y.iter().zip(g.iter()).map(|(a, b)| a * b).sum();
        g.iter_mut().zip(y).for_each(|(g, &y)| *g = s * y * (*g - dot));
    }};
}

macro_rules! softmax_rows {
    ($t:ty, $x:expr, $n:expr, $s:expr) => {{
        let (x, n, s): (&[$t], usize, $t) = ($x, $n, $s);
        let mut out = vec![0 as $t; x.len()];
        // Whole rows per task, at least GRAIN elements: a batch-1 policy step's attention
        // (a few hundred short rows) stays on one thread.
        let rows = n * (GRAIN / n).max(1);
        out.par_chunks_mut(rows).zip(x.par_chunks(rows)).for_each(|(o, xs)| {
            o.copy_from_slice(xs);
            for r in o.chunks_mut(n) {
                softmax_row!($t, r, s);
            }
        });
        out
    }};
}

macro_rules! softmax_dx_rows {
    ($t:ty, $y:expr, $dy:expr, $n:expr, $s:expr) => {{
        let (y, dy, n, s): (&[$t], &[$t], usize, $t) = ($y, $dy, $n, $s);
        let mut out = vec![0 as $t; y.len()];
        let rows = n * (GRAIN / n).max(1);
        out.par_chunks_mut(rows).zip(y.par_chunks(rows).zip(dy.par_chunks(rows))).for_each(|(o, (ys, gs))| {
            o.copy_from_slice(gs);
            for (o, yr) in o.chunks_mut(n).zip(ys.chunks(n)) {
                softmax_dx_row!($t, o, yr, s);
            }
        });
        out
    }};
}

/// The fused forward: x → softmax(s · x).
struct Softmax(f64);

/// The fused input gradient: (y, dy) → dx (not differentiable).
struct SoftmaxDx(f64);

impl CustomOp1 for Softmax {
    fn name(&self) -> &'static str {
        "wam-softmax"
    }
    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let n = layout.shape().dims().last().copied().unwrap_or(1).max(1);
        let out = match slices(storage, layout, self.name())? {
            CpuSlice::F32(x) => CpuStorage::F32(softmax_rows!(f32, x, n, self.0 as f32)),
            CpuSlice::F64(x) => CpuStorage::F64(softmax_rows!(f64, x, n, self.0)),
        };
        Ok((out, layout.shape().clone()))
    }
    fn bwd(&self, _x: &Tensor, y: &Tensor, dy: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(y.apply_op2_no_bwd(&dy.contiguous()?, &SoftmaxDx(self.0))?))
    }
}

impl candle_core::CustomOp2 for SoftmaxDx {
    fn name(&self) -> &'static str {
        "wam-softmax-dx"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let n = l1.shape().dims().last().copied().unwrap_or(1).max(1);
        if l1.shape() != l2.shape() {
            candle_core::bail!("{}: y and dy differ in shape", self.name());
        }
        let out = match (slices(s1, l1, self.name())?, slices(s2, l2, self.name())?) {
            (CpuSlice::F32(y), CpuSlice::F32(g)) => CpuStorage::F32(softmax_dx_rows!(f32, y, g, n, self.0 as f32)),
            (CpuSlice::F64(y), CpuSlice::F64(g)) => CpuStorage::F64(softmax_dx_rows!(f64, y, g, n, self.0)),
            _ => candle_core::bail!("{}: mixed dtypes", self.name()),
        };
        Ok((out, l1.shape().clone()))
    }
}

/// softmax(s · x) over the last dimension: fused, or composed from primitive ops when this
/// process takes second-order gradients.
pub fn softmax_scaled(x: &Tensor, s: f64) -> Result<Tensor> {
    if super::meta::second_order_enabled() {
        return softmax_scaled_composed(x, s);
    }
    x.contiguous()?.apply_op1(Softmax(s))
}

/// [`softmax_scaled`] from primitive ops: the reference, and the second-order path.
pub fn softmax_scaled_composed(x: &Tensor, s: f64) -> Result<Tensor> {
    candle_nn::ops::softmax(&(x * s)?, candle_core::D::Minus1)
}

// ----- Bias adds and gated residuals, and the sums their gradients need -----
//
// Every linear layer adds a bias `[O]` to `[N, O]` rows, and every block adds its attention and
// MLP outputs through an AdaLN gate `[B, 1, D]` to `[B, L, D]` tokens. Candle's backward of those
// broadcasts sums the gradient over the broadcast axis with its generic reduction, which divides
// to find every element's destination and runs on one thread: it was 8–11 % of a training step
// (`perf` on a real pretraining run). Here the sums over an axis of `[B, L, D]` run in fixed
// chunks of rows, in parallel, and are added in chunk order, so results do not depend on how the
// threads split the work. The forward passes compute `x + b` and `z + (y · gate)` element by
// element exactly as candle's composed ops do (bit-identical values). Their backward passes are
// made of these sums and of `g · gate`, which are differentiable ops themselves, so processes
// that take second-order gradients (the exact meta-gradient differentiates the backward pass of
// the human clips' L_vg) run the fused forms too: on that path candle's reduction was a fifth
// of a meta-training step (`perf`, session 30).
//
//   out = x + b:                  dx = g,  db = Σ_N g
//   out = z + y · gate:           dz = g,  dy = g · gate,  dgate = Σ_L g · y
//   out = Σ_L a · c:              da = out′ · c,  dc = out′ · a   (out′ spread over L)
//   out = y · gate:               dy = g · gate,  dgate = Σ_L g · y
//   out = x · (1 + scale) + shift: dx = g · (1 + scale),  dscale = Σ_L g · x,  dshift = Σ_L g

trait Elem: Copy + Send + Sync + Default + std::ops::Add<Output = Self> + std::ops::Mul<Output = Self> {}
impl Elem for f32 {}
impl Elem for f64 {}

/// Σ over the middle axis of `[B, L, D]` (`b`, if given, multiplies `a` element by element
/// first): `[B, D]`.
fn sum_mid<T: Elem>(a: &[T], b: Option<&[T]>, l: usize, d: usize) -> Vec<T> {
    let bs = a.len() / (l * d).max(1);
    let rows = (GRAIN / d.max(1)).max(1);
    let chunks = l.div_ceil(rows);
    let partial: Vec<Vec<T>> = (0..bs * chunks)
        .into_par_iter()
        .map(|task| {
            let (bi, ci) = (task / chunks, task % chunks);
            let mut acc = vec![T::default(); d];
            for row in ci * rows..((ci + 1) * rows).min(l) {
                let at = (bi * l + row) * d;
                match b {
                    Some(b) => acc.iter_mut().zip(&a[at..at + d]).zip(&b[at..at + d]).for_each(|((s, &x), &y)| *s = *s + x * y),
                    None => acc.iter_mut().zip(&a[at..at + d]).for_each(|(s, &x)| *s = *s + x),
                }
            }
            acc
        })
        .collect();
    let mut out = vec![T::default(); bs * d];
    for (task, p) in partial.iter().enumerate() {
        out[(task / chunks) * d..][..d].iter_mut().zip(p).for_each(|(s, &x)| *s = *s + x);
    }
    out
}

/// `z + y · gate` (`z` absent: `y · gate`) for `[B, L, D]` with `gate` `[B, D]`.
fn gated<T: Elem>(z: Option<&[T]>, y: &[T], gate: &[T], l: usize, d: usize) -> Vec<T> {
    let mut out = vec![T::default(); y.len()];
    let rows = (GRAIN / d.max(1)).max(1);
    out.par_chunks_mut(rows * d).enumerate().for_each(|(ci, o)| {
        for (ri, o) in o.chunks_mut(d).enumerate() {
            let row = ci * rows + ri;
            let (at, g) = (row * d, &gate[batch_of(row, l) * d..][..d]);
            match z {
                Some(z) => o.iter_mut().zip(&z[at..at + d]).zip(&y[at..at + d]).zip(g).for_each(|(((o, &z), &y), &g)| *o = z + y * g),
                None => o.iter_mut().zip(&y[at..at + d]).zip(g).for_each(|((o, &y), &g)| *o = y * g),
            }
        }
    });
    out
}

/// Σ over the middle axis of `[B, L, D]`, times the second operand when there is one: `[B, 1, D]`.
struct SumMid {
    product: bool,
}

impl CustomOp2 for SumMid {
    fn name(&self) -> &'static str {
        "wam-sum-mid"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, l, d) = dims_bld(l1)?;
        if self.product && l1.shape() != l2.shape() {
            candle_core::bail!("{}: the operands differ in shape", self.name());
        }
        let out = match (slices(s1, l1, self.name())?, slices(s2, l2, self.name())?) {
            (CpuSlice::F32(a), CpuSlice::F32(c)) => CpuStorage::F32(sum_mid(a, self.product.then_some(c), l, d)),
            (CpuSlice::F64(a), CpuSlice::F64(c)) => CpuStorage::F64(sum_mid(a, self.product.then_some(c), l, d)),
            _ => candle_core::bail!("{}: mixed dtypes", self.name()),
        };
        Ok((out, Shape::from((b, 1, d))))
    }
    fn bwd(&self, a: &Tensor, c: &Tensor, _res: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        if !self.product {
            // `c` is `a` again (a placeholder operand): one gradient.
            return Ok((Some(g.broadcast_as(a.shape())?.contiguous()?), None));
        }
        Ok((Some(gate_mul(&in_backward(c), g)?), Some(gate_mul(&in_backward(a), g)?)))
    }
}

/// Σ over axis 1 of `[B, L, D]` (times `b` element by element, if given), keeping the axis:
/// fused, parallel and differentiable.
pub fn sum_mid_keepdim(a: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let a = a.contiguous()?;
    match b {
        Some(b) => a.apply_op2(&b.contiguous()?, SumMid { product: true }),
        None => a.apply_op2(&a, SumMid { product: false }),
    }
}

/// A forward operand as it enters a backward kernel: kept in the graph when this process takes
/// second-order gradients, cut from it otherwise, so a first-order backward pass records no
/// graph of its own.
fn in_backward(t: &Tensor) -> Tensor {
    if super::meta::second_order_enabled() {
        t.clone()
    } else {
        t.detach()
    }
}

/// `x + b` over rows `[N, O]`, `b` `[O]`; the bias gradient is [`sum_mid_keepdim`] over the rows.
struct BiasAdd;

impl CustomOp2 for BiasAdd {
    fn name(&self) -> &'static str {
        "wam-bias-add"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let o = l2.shape().elem_count();
        if l1.shape().dims().last() != Some(&o) || l2.shape().rank() != 1 {
            candle_core::bail!("{}: a bias of {:?} does not fit rows of {:?}", self.name(), l2.shape(), l1.shape());
        }
        let out = match (slices(s1, l1, self.name())?, slices(s2, l2, self.name())?) {
            (CpuSlice::F32(x), CpuSlice::F32(b)) => CpuStorage::F32(bias_rows(x, b)),
            (CpuSlice::F64(x), CpuSlice::F64(b)) => CpuStorage::F64(bias_rows(x, b)),
            _ => candle_core::bail!("{}: mixed dtypes", self.name()),
        };
        Ok((out, l1.shape().clone()))
    }
    fn bwd(&self, x: &Tensor, b: &Tensor, _res: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let o = b.elem_count();
        let rows = x.elem_count() / o.max(1);
        let db = sum_mid_keepdim(&g.reshape((1, rows, o))?, None)?.reshape(o)?;
        Ok((Some(g.clone()), Some(db)))
    }
}

fn bias_rows<T: Elem>(x: &[T], b: &[T]) -> Vec<T> {
    let o = b.len().max(1);
    let mut out = vec![T::default(); x.len()];
    let rows = (GRAIN / o).max(1);
    out.par_chunks_mut(rows * o).zip(x.par_chunks(rows * o)).for_each(|(o_, x)| {
        for (o_, x) in o_.chunks_mut(o).zip(x.chunks(o)) {
            o_.iter_mut().zip(x).zip(b).for_each(|((o_, &x), &b)| *o_ = x + b);
        }
    });
    out
}

/// `x + b` for `x` `[…, O]` and a bias `b` `[O]`: fused, or candle's broadcast add for small or
/// odd shapes.
pub fn bias_add(x: &Tensor, b: &Tensor) -> Result<Tensor> {
    if x.elem_count() < GRAIN || b.rank() != 1 || x.dims().last() != Some(&b.elem_count()) {
        return x.broadcast_add(b);
    }
    x.contiguous()?.apply_op2(&b.contiguous()?, BiasAdd)
}

/// `z + y · gate` for `[B, L, D]` tokens and a gate `[B, 1, D]`.
struct GatedAdd;

/// `y · gate` for `[B, L, D]` and a gate `[B, 1, D]`: the gradient of [`GatedAdd`] with
/// respect to `y`, and of [`SumMid`].
struct GateMul;

impl CustomOp3 for GatedAdd {
    fn name(&self) -> &'static str {
        "wam-gated-add"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (_, l, d) = dims_bld(l1)?;
        let out = map3(self.name(), (s1, l1), (s2, l2), (s3, l3), |z, y, g| gated(Some(z), y, g, l, d), |z, y, g| gated(Some(z), y, g, l, d))?;
        Ok((out, l1.shape().clone()))
    }
    fn bwd(&self, _z: &Tensor, y: &Tensor, gate: &Tensor, _res: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let dy = gate_mul(&g, &in_backward(gate))?;
        let dgate = sum_mid_keepdim(&g, Some(&in_backward(y)))?;
        Ok((Some(g), Some(dy), Some(dgate)))
    }
}

impl CustomOp2 for GateMul {
    fn name(&self) -> &'static str {
        "wam-gate-mul"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (_, l, d) = dims_bld(l1)?;
        let out = match (slices(s1, l1, self.name())?, slices(s2, l2, self.name())?) {
            (CpuSlice::F32(y), CpuSlice::F32(g)) => CpuStorage::F32(gated(None, y, g, l, d)),
            (CpuSlice::F64(y), CpuSlice::F64(g)) => CpuStorage::F64(gated(None, y, g, l, d)),
            _ => candle_core::bail!("{}: mixed dtypes", self.name()),
        };
        Ok((out, l1.shape().clone()))
    }
    fn bwd(&self, y: &Tensor, gate: &Tensor, _res: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        Ok((Some(gate_mul(&g, &in_backward(gate))?), Some(sum_mid_keepdim(&g, Some(&in_backward(y)))?)))
    }
}

/// `y · gate` for `y` `[B, L, D]` and a gate `[B, 1, D]`, fused and differentiable.
pub fn gate_mul(y: &Tensor, gate: &Tensor) -> Result<Tensor> {
    let (b, _, d) = y.dims3()?;
    if gate.dims() != [b, 1, d] {
        candle_core::bail!("gate_mul: a gate of {:?} does not fit tokens of {:?}", gate.dims(), y.dims());
    }
    y.contiguous()?.apply_op2(&gate.contiguous()?, GateMul)
}

/// `x · gate + shift` for `[B, L, D]` with `gate` and `shift` `[B, 1, D]`.
struct ScaleShift;

fn scale_shift_rows<T: Elem>(x: &[T], gate: &[T], shift: &[T], l: usize, d: usize) -> Vec<T> {
    let mut out = vec![T::default(); x.len()];
    let rows = (GRAIN / d.max(1)).max(1);
    out.par_chunks_mut(rows * d).enumerate().for_each(|(ci, o)| {
        for (ri, o) in o.chunks_mut(d).enumerate() {
            let row = ci * rows + ri;
            let (at, b) = (row * d, batch_of(row, l) * d);
            o.iter_mut().zip(&x[at..at + d]).zip(&gate[b..b + d]).zip(&shift[b..b + d]).for_each(|(((o, &x), &g), &s)| *o = x * g + s);
        }
    });
    out
}

impl CustomOp3 for ScaleShift {
    fn name(&self) -> &'static str {
        "wam-scale-shift"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let (_, l, d) = dims_bld(l1)?;
        let out = map3(self.name(), (s1, l1), (s2, l2), (s3, l3), |x, g, sh| scale_shift_rows(x, g, sh, l, d), |x, g, sh| scale_shift_rows(x, g, sh, l, d))?;
        Ok((out, l1.shape().clone()))
    }
    fn bwd(&self, x: &Tensor, gate: &Tensor, _shift: &Tensor, _res: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let dx = gate_mul(&g, &in_backward(gate))?;
        Ok((Some(dx), Some(sum_mid_keepdim(&g, Some(&in_backward(x)))?), Some(sum_mid_keepdim(&g, None)?)))
    }
}

/// `x · gate + shift` for tokens `x` `[B, L, D]` with `gate` and `shift` `[B, 1, D]` (the AdaLN
/// modulation after a LayerNorm, with gate = 1 + scale): fused and differentiable, the same
/// values as candle's broadcast ops.
pub fn scale_shift(x: &Tensor, gate: &Tensor, shift: &Tensor) -> Result<Tensor> {
    let (b, _, d) = x.dims3()?;
    if gate.dims() != [b, 1, d] || shift.dims() != [b, 1, d] {
        candle_core::bail!("scale_shift: a gate of {:?} and a shift of {:?} do not fit tokens of {:?}", gate.dims(), shift.dims(), x.dims());
    }
    x.contiguous()?.apply_op3(&gate.contiguous()?, &shift.contiguous()?, ScaleShift)
}

/// `z + y · gate` for tokens `z`, `y` `[B, L, D]` and a gate `[B, 1, D]` (a gated residual):
/// fused, or composed from candle's broadcast ops for small or odd shapes.
pub fn gated_add(z: &Tensor, y: &Tensor, gate: &Tensor) -> Result<Tensor> {
    let (b, _, d) = z.dims3()?;
    if z.elem_count() < GRAIN || gate.dims() != [b, 1, d] || y.dims() != z.dims() {
        return z + y.broadcast_mul(gate)?;
    }
    z.contiguous()?.apply_op3(&y.contiguous()?, &gate.contiguous()?, GatedAdd)
}

// ----- Joint multi-head attention -----
//
// softmax(s · Q Kᵀ) V for every (batch, head), read straight from the packed projections
// `[B, L, 3D]` (q, k, v side by side, each H heads of dh) and written as `[B, L, D]` with the
// heads side by side. Composed, candle splits, transposes and copies q, k and v into
// `[B, H, L, dh]` (single-threaded copies), runs each of the B·H small products one after the
// other on one core, and copies the result back (and as much again backward). Here each
// (batch row, head) is one parallel task that runs its products as single-threaded GEMMs on
// strided views. The backward pass recomputes the weights P (an L × L product per head, cheaper than
// keeping them) and, with dO the output's gradient:
//
//   dV = Pᵀ dO,  dP = dO Vᵀ,  dS = s · P ⊙ (dP − Σ_j dP_j P_j),  dQ = dS K,  dK = dSᵀ Q
//
// It is not itself differentiable: second-order processes run the composed form.

/// `dst = lhs · rhs`, `m × k` by `k × n`, each matrix given as (pointer, row stride, column
/// stride); one thread (the caller is already a parallel task).
///
/// # Safety
/// Every element the strides address must lie inside its slice.
unsafe fn mm<T: 'static + Copy>(m: usize, n: usize, k: usize, dst: (*mut T, usize, usize), lhs: (*const T, usize, usize), rhs: (*const T, usize, usize), one: T) {
    // gemm computes dst = α·dst + β·lhs·rhs, reading dst only when asked to (here never).
    gemm::gemm(
        m,
        n,
        k,
        dst.0,
        dst.2 as isize,
        dst.1 as isize,
        false,
        lhs.0,
        lhs.2 as isize,
        lhs.1 as isize,
        rhs.0,
        rhs.2 as isize,
        rhs.1 as isize,
        one,
        one,
        false,
        false,
        false,
        gemm::Parallelism::None,
    )
}

macro_rules! attention_impl {
    ($fwd:ident, $bwd:ident, $t:ty) => {
        /// The weights P `[L, L]` of head `h` of one batch row `x` `[L, 3D]`.
        fn weights(x: &[$t], l: usize, d: usize, dh: usize, h: usize, s: $t, p: &mut [$t]) {
            let (q, k) = (h * dh, d + h * dh);
            // S = Q Kᵀ: Kᵀ's element (c, j) is k[j, c], so its rows step 1 and its columns 3D.
            unsafe { mm(l, l, dh, (p.as_mut_ptr(), l, 1), (x[q..].as_ptr(), 3 * d, 1), (x[k..].as_ptr(), 1, 3 * d), 1 as $t) };
            for r in p.chunks_mut(l) {
                softmax_row!($t, r, s);
            }
        }

        pub(super) fn $fwd(x: &[$t], l: usize, d: usize, heads: usize, s: $t) -> Vec<$t> {
            let dh = d / heads;
            let tasks = x.len() / (l * 3 * d) * heads;
            // One task per (batch row, head), so a batch-1 call still spreads over the cores;
            // each returns its head's O_h = P V `[L, dh]`, placed in O's columns below.
            let parts: Vec<Vec<$t>> = (0..tasks)
                .into_par_iter()
                .map(|t| {
                    let (x, h) = (&x[t / heads * l * 3 * d..][..l * 3 * d], t % heads);
                    let mut p = vec![0 as $t; l * l];
                    weights(x, l, d, dh, h, s, &mut p);
                    let mut o = vec![0 as $t; l * dh];
                    unsafe { mm(l, dh, l, (o.as_mut_ptr(), dh, 1), (p.as_ptr(), l, 1), (x[2 * d + h * dh..].as_ptr(), 3 * d, 1), 1 as $t) };
                    o
                })
                .collect();
            let mut out = vec![0 as $t; x.len() / 3];
            for (t, o) in parts.iter().enumerate() {
                let (row, h) = (t / heads, t % heads);
                for (i, r) in o.chunks(dh).enumerate() {
                    out[(row * l + i) * d + h * dh..][..dh].copy_from_slice(r);
                }
            }
            out
        }

        pub(super) fn $bwd(x: &[$t], g: &[$t], l: usize, d: usize, heads: usize, s: $t) -> Vec<$t> {
            let dh = d / heads;
            let tasks = x.len() / (l * 3 * d) * heads;
            // Per (batch row, head): dQ_h, dK_h, dV_h side by side `[L, 3·dh]`.
            let parts: Vec<Vec<$t>> = (0..tasks)
                .into_par_iter()
                .map(|t| {
                    let (row, h) = (t / heads, t % heads);
                    let (x, g) = (&x[row * l * 3 * d..][..l * 3 * d], &g[row * l * d..][..l * d]);
                    let (q, k, v) = (h * dh, d + h * dh, 2 * d + h * dh);
                    let mut p = vec![0 as $t; l * l];
                    let mut dp = vec![0 as $t; l * l];
                    let mut dx = vec![0 as $t; l * 3 * dh];
                    weights(x, l, d, dh, h, s, &mut p);
                    unsafe {
                        // dV = Pᵀ dO (Pᵀ: rows step 1, columns L).
                        mm(l, dh, l, (dx[2 * dh..].as_mut_ptr(), 3 * dh, 1), (p.as_ptr(), 1, l), (g[h * dh..].as_ptr(), d, 1), 1 as $t);
                        // dP = dO Vᵀ.
                        mm(l, l, dh, (dp.as_mut_ptr(), l, 1), (g[h * dh..].as_ptr(), d, 1), (x[v..].as_ptr(), 1, 3 * d), 1 as $t);
                    }
                    for (dr, pr) in dp.chunks_mut(l).zip(p.chunks(l)) {
                        softmax_dx_row!($t, dr, pr, s);
                    }
                    unsafe {
                        // dQ = dS K, dK = dSᵀ Q.
                        mm(l, dh, l, (dx.as_mut_ptr(), 3 * dh, 1), (dp.as_ptr(), l, 1), (x[k..].as_ptr(), 3 * d, 1), 1 as $t);
                        mm(l, dh, l, (dx[dh..].as_mut_ptr(), 3 * dh, 1), (dp.as_ptr(), 1, l), (x[q..].as_ptr(), 3 * d, 1), 1 as $t);
                    }
                    dx
                })
                .collect();
            let mut out = vec![0 as $t; x.len()];
            for (t, dx) in parts.iter().enumerate() {
                let (row, h) = (t / heads, t % heads);
                for (i, r) in dx.chunks(3 * dh).enumerate() {
                    for (part, r) in r.chunks(dh).enumerate() {
                        out[(row * l + i) * 3 * d + part * d + h * dh..][..dh].copy_from_slice(r);
                    }
                }
            }
            out
        }
    };
}

mod attention_f32 {
    use super::*;
    attention_impl!(fwd, bwd, f32);
}
mod attention_f64 {
    use super::*;
    attention_impl!(fwd, bwd, f64);
}

/// The fused forward: qkv `[B, L, 3D]` → `[B, L, D]` (heads, scale).
struct Attention(usize, f64);

/// The fused input gradient: (qkv, dO) → dqkv (not differentiable).
struct AttentionDx(usize, f64);

fn dims_attention(l: &Layout, heads: usize, what: &str) -> Result<(usize, usize, usize)> {
    let (b, n, d3) = l.shape().dims3()?;
    if d3 % 3 != 0 || (d3 / 3) % heads != 0 {
        candle_core::bail!("{what}: the last dimension {d3} is not 3 × a multiple of {heads} heads");
    }
    Ok((b, n, d3 / 3))
}

impl CustomOp1 for Attention {
    fn name(&self) -> &'static str {
        "wam-attention"
    }
    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, l, d) = dims_attention(layout, self.0, self.name())?;
        let out = match slices(storage, layout, self.name())? {
            CpuSlice::F32(x) => CpuStorage::F32(attention_f32::fwd(x, l, d, self.0, self.1 as f32)),
            CpuSlice::F64(x) => CpuStorage::F64(attention_f64::fwd(x, l, d, self.0, self.1)),
        };
        Ok((out, Shape::from((b, l, d))))
    }
    fn bwd(&self, x: &Tensor, _res: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(x.apply_op2_no_bwd(&g.contiguous()?, &AttentionDx(self.0, self.1))?))
    }
}

impl CustomOp2 for AttentionDx {
    fn name(&self) -> &'static str {
        "wam-attention-dx"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, l, d) = dims_attention(l1, self.0, self.name())?;
        if l2.shape().dims() != [b, l, d] {
            candle_core::bail!("{}: the output gradient is {:?}, not [{b}, {l}, {d}]", self.name(), l2.shape().dims());
        }
        let out = match (slices(s1, l1, self.name())?, slices(s2, l2, self.name())?) {
            (CpuSlice::F32(x), CpuSlice::F32(g)) => CpuStorage::F32(attention_f32::bwd(x, g, l, d, self.0, self.1 as f32)),
            (CpuSlice::F64(x), CpuSlice::F64(g)) => CpuStorage::F64(attention_f64::bwd(x, g, l, d, self.0, self.1)),
            _ => candle_core::bail!("{}: mixed dtypes", self.name()),
        };
        Ok((out, l1.shape().clone()))
    }
}

/// Multi-head attention softmax(Q Kᵀ / √dh) V over every token of `qkv` `[B, L, 3D]` (each
/// token's q, k and v side by side, each `heads` heads of dh = D / heads) → `[B, L, D]`: fused,
/// or composed from primitive ops when this process takes second-order gradients.
pub fn attention(qkv: &Tensor, heads: usize) -> Result<Tensor> {
    let (_, _, d3) = qkv.dims3()?;
    let s = 1.0 / ((d3 / 3 / heads.max(1)) as f64).sqrt();
    if super::meta::second_order_enabled() {
        return attention_composed(qkv, heads);
    }
    qkv.contiguous()?.apply_op1(Attention(heads, s))
}

/// [`attention`] from primitive ops: the reference, and the second-order path.
pub fn attention_composed(qkv: &Tensor, heads: usize) -> Result<Tensor> {
    let (b, l, d3) = qkv.dims3()?;
    let d = d3 / 3;
    let split = |i: usize| -> Result<Tensor> { qkv.narrow(2, i * d, d)?.reshape((b, l, heads, d / heads))?.transpose(1, 2)?.contiguous() };
    let (q, k, v) = (split(0)?, split(1)?, split(2)?);
    let att = softmax_scaled(&bmm(&q, &k.t()?)?, 1.0 / ((d / heads) as f64).sqrt())?;
    bmm(&att, &v)?.transpose(1, 2)?.contiguous()?.reshape((b, l, d))
}

// ----- Batched matrix products -----
//
// The memory is one small matrix per (example, head): meta-training's inner step and read-out
// multiply `[B, H, L, d]` by `[B, H, d, f]` (B·H = 64 products of 256 × 32 × 64 at batch 16 with
// four clips), and the composed attention of the second-order path does the same per (example,
// head). Candle runs a batched matmul as one GEMM after another, each below gemm's threading
// threshold, so all of them run on one core, and copies every transposed operand first. Here each
// matrix of the batch is a parallel task (a single-threaded GEMM) that reads its operands through
// their strides, so a transposed view costs no copy and a broadcast operand (stride 0) none
// either. The backward pass is two more of these products, dA = G Bᵀ and dB = Aᵀ G, so first-
// and second-order autodiff stay exact.

/// `[…, m, k] · […, k, n]` with equal leading dimensions.
struct BatchMatmul;

/// The leading dimensions and m, k, n of a batched product, checked.
fn bmm_dims(l1: &Layout, l2: &Layout) -> Result<(usize, usize, usize, usize)> {
    let (a, b) = (l1.shape().dims(), l2.shape().dims());
    let r = a.len();
    if r < 3 || b.len() != r || a[..r - 2] != b[..r - 2] || a[r - 1] != b[r - 2] {
        candle_core::bail!("wam-batch-matmul: shapes {a:?} and {b:?} are not […, m, k] and […, k, n] with equal leading dimensions");
    }
    Ok((a[..r - 2].iter().product(), a[r - 2], a[r - 1], b[r - 1]))
}

/// The storage offset of each matrix of a batched operand (its leading dimensions may have any
/// strides, 0 for a broadcast one).
fn matrix_offsets(l: &Layout) -> Vec<usize> {
    let (dims, strides) = (l.shape().dims(), l.stride());
    let lead = dims.len() - 2;
    let mut offsets = vec![l.start_offset()];
    for j in 0..lead {
        let prev = std::mem::take(&mut offsets);
        offsets = prev.iter().flat_map(|&o| (0..dims[j]).map(move |i| o + i * strides[j])).collect();
    }
    offsets
}

fn bmm_impl<T: 'static + Copy + Send + Sync + Default>(a: &[T], la: &Layout, b: &[T], lb: &Layout, one: T) -> Result<Vec<T>> {
    let (_, m, k, n) = bmm_dims(la, lb)?;
    let (oa, ob) = (matrix_offsets(la), matrix_offsets(lb));
    let r = la.stride().len();
    let ((ars, acs), (brs, bcs)) = ((la.stride()[r - 2], la.stride()[r - 1]), (lb.stride()[r - 2], lb.stride()[r - 1]));
    let mut out = vec![T::default(); oa.len() * m * n];
    if m * n == 0 || k == 0 {
        return Ok(out);
    }
    // The last element each matrix addresses must lie inside its storage (`mm`'s contract).
    let last = |o: usize, rows: usize, cols: usize, rs: usize, cs: usize| o + (rows - 1) * rs + (cols - 1) * cs;
    if oa.iter().any(|&o| last(o, m, k, ars, acs) >= a.len()) || ob.iter().any(|&o| last(o, k, n, brs, bcs) >= b.len()) {
        candle_core::bail!("wam-batch-matmul: a layout addresses past its storage");
    }
    out.par_chunks_mut(m * n).zip(oa.par_iter().zip(&ob)).for_each(|(o, (&pa, &pb))| {
        // SAFETY: the bounds of every matrix were checked above; each task owns its output.
        unsafe { mm(m, n, k, (o.as_mut_ptr(), n, 1), (a.as_ptr().add(pa), ars, acs), (b.as_ptr().add(pb), brs, bcs), one) }
    });
    Ok(out)
}

impl CustomOp2 for BatchMatmul {
    fn name(&self) -> &'static str {
        "wam-batch-matmul"
    }
    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        bmm_dims(l1, l2)?;
        let out = match (cpu_values(s1, self.name())?, cpu_values(s2, self.name())?) {
            (CpuSlice::F32(a), CpuSlice::F32(b)) => CpuStorage::F32(bmm_impl(a, l1, b, l2, 1f32)?),
            (CpuSlice::F64(a), CpuSlice::F64(b)) => CpuStorage::F64(bmm_impl(a, l1, b, l2, 1f64)?),
            _ => candle_core::bail!("{}: mixed dtypes", self.name()),
        };
        let mut dims = l1.shape().dims().to_vec();
        let r = dims.len();
        dims[r - 1] = l2.shape().dims()[r - 1];
        Ok((out, Shape::from(dims)))
    }
    fn bwd(&self, a: &Tensor, b: &Tensor, _res: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        Ok((Some(bmm(g, &b.t()?)?), Some(bmm(&a.t()?, g)?)))
    }
}

/// A batched matrix product `[…, m, k] · […, k, n]`, leading dimensions broadcast as
/// `broadcast_matmul` does: each matrix of the batch is one parallel task. Candle's matmul
/// where the batch is one or two large products (gemm splits those over the cores itself), or
/// off the CPU.
pub fn bmm(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let (ra, rb) = (a.rank(), b.rank());
    let cpu_float = a.device().is_cpu() && a.dtype() == b.dtype() && matches!(a.dtype(), candle_core::DType::F32 | candle_core::DType::F64);
    if !cpu_float || ra < 3 || ra != rb {
        return a.broadcast_matmul(b);
    }
    let (da, db) = (a.dims(), b.dims());
    let lead: Vec<usize> = da[..ra - 2].iter().zip(&db[..ra - 2]).map(|(&x, &y)| x.max(y)).collect();
    let count: usize = lead.iter().product();
    let (m, k, n) = (da[ra - 2], da[ra - 1], db[ra - 1]);
    if count < 2 * rayon::current_num_threads() && m * k * n >= gemm::get_threading_threshold() {
        return a.broadcast_matmul(b);
    }
    let widen = |t: &Tensor, d: &[usize]| -> Result<Tensor> {
        if d[..ra - 2] == lead[..] {
            return Ok(t.clone());
        }
        let mut to = lead.clone();
        to.extend_from_slice(&d[ra - 2..]);
        t.broadcast_as(to)
    };
    widen(a, da)?.apply_op2(&widen(b, db)?, BatchMatmul)
}
