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

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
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

macro_rules! gelu_at {
    ($t:ty, $order:expr, $x:expr) => {{
        let x: $t = $x;
        let c = GELU_C as $t;
        let a = GELU_A as $t;
        let x2 = x * x;
        let t = (c * (x + a * x2 * x)).tanh();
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

fn map_f32(xs: &[f32], order: Order) -> Vec<f32> {
    let mut out = vec![0f32; xs.len()];
    out.par_chunks_mut(GRAIN).zip(xs.par_chunks(GRAIN)).for_each(|(o, x)| {
        for (o, &x) in o.iter_mut().zip(x) {
            *o = gelu_at!(f32, order, x);
        }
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
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("{}: the input must be contiguous", self.name())
        };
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
