//! AdamW whose state can be saved and restored, so that `--resume` continues a run with the
//! moments it had (candle's `AdamW` keeps them private), and with a learning-rate factor per
//! parameter (the TTT branch's slow weights can learn faster than the pretrained WAM they sit in).
//!
//! The update is decoupled AdamW with bias correction: m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g²,
//! θ ← θ(1 − lr·wd) − lr · m̂ / (√v̂ + ε), m̂ = m / (1−β₁ᵗ), v̂ = v / (1−β₂ᵗ).

use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Tensor, Var};
use rayon::prelude::*;
use std::collections::HashMap;

/// Hyperparameters (candle's defaults: β₁ 0.9, β₂ 0.999, ε 1e-8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// β₁.
    pub beta1: f64,
    /// β₂.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        AdamParams { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.01 }
    }
}

struct Slot {
    name: String,
    var: Var,
    m: Tensor,
    v: Tensor,
    lr_scale: f64,
}

/// AdamW over named variables.
pub struct Adam {
    slots: Vec<Slot>,
    /// Steps taken (the bias correction's t).
    pub t: usize,
    /// Hyperparameters; `lr` may be changed between steps (schedules).
    pub params: AdamParams,
}

impl Adam {
    /// An optimiser over `vars` (float variables only), `lr_scale(name)` multiplying the
    /// learning rate of each.
    pub fn new(vars: Vec<(String, Var)>, params: AdamParams, lr_scale: impl Fn(&str) -> f64) -> Result<Adam> {
        let slots = vars
            .into_iter()
            .filter(|(_, v)| v.dtype().is_float())
            .map(|(name, var)| {
                let m = var.as_tensor().zeros_like()?;
                let v = var.as_tensor().zeros_like()?;
                Ok(Slot { lr_scale: lr_scale(&name), name, var, m, v })
            })
            .collect::<Result<_>>()?;
        Ok(Adam { slots, t: 0, params })
    }

    /// Counts a step: the hyperparameters and the bias corrections 1 − β₁ᵗ, 1 − β₂ᵗ.
    fn next_step(&mut self) -> (AdamParams, f64, f64) {
        self.t += 1;
        let p = self.params;
        (p, 1.0 - p.beta1.powi(self.t as i32), 1.0 - p.beta2.powi(self.t as i32))
    }

    /// One update from `grads` (variables without a gradient are left alone): per variable one
    /// parallel pass over its elements ([`update`]), the same arithmetic as
    /// [`Adam::step_composed`]'s candle ops, bit for bit. Composed, the update was fourteen
    /// single-threaded tensor ops a variable, 4.7 % of a pretraining step (`perf`, session 30).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        let (p, c1, c2) = self.next_step();
        for s in &mut self.slots {
            let Some(g) = grads.get(s.var.as_tensor()) else { continue };
            let k = Consts::new(&p, p.lr * s.lr_scale, c1, c2);
            let shape = s.var.shape().clone();
            let dev = s.var.device().clone();
            let flat = |t: &Tensor| t.flatten_all()?.to_dtype(s.var.dtype());
            let (g, m, v, theta) = (flat(g)?, flat(&s.m)?, flat(&s.v)?, flat(s.var.as_tensor())?);
            let (theta, m, v) = match s.var.dtype() {
                DType::F32 => {
                    let (mut th, mut m, mut v) = (theta.to_vec1::<f32>()?, m.to_vec1::<f32>()?, v.to_vec1::<f32>()?);
                    update(&mut th, &mut m, &mut v, &g.to_vec1::<f32>()?, &k.cast(|x| x as f32));
                    (Tensor::from_vec(th, &shape, &dev)?, Tensor::from_vec(m, &shape, &dev)?, Tensor::from_vec(v, &shape, &dev)?)
                }
                DType::F64 => {
                    let (mut th, mut m, mut v) = (theta.to_vec1::<f64>()?, m.to_vec1::<f64>()?, v.to_vec1::<f64>()?);
                    update(&mut th, &mut m, &mut v, &g.to_vec1::<f64>()?, &k);
                    (Tensor::from_vec(th, &shape, &dev)?, Tensor::from_vec(m, &shape, &dev)?, Tensor::from_vec(v, &shape, &dev)?)
                }
                d => candle_core::bail!("AdamW: {} is {d:?}; only f32 and f64 variables are trained", s.name),
            };
            s.m = m;
            s.v = v;
            s.var.set(&theta)?;
        }
        Ok(())
    }

    /// [`Adam::step`] from candle's tensor ops: the reference its test compares against.
    pub fn step_composed(&mut self, grads: &GradStore) -> Result<()> {
        let (p, c1, c2) = self.next_step();
        for s in &mut self.slots {
            let Some(g) = grads.get(s.var.as_tensor()) else { continue };
            let lr = p.lr * s.lr_scale;
            // Detached: a moment that kept its op graph would chain every step's gradients
            // (and through them each step's forward pass) into memory.
            s.m = ((&s.m * p.beta1)? + (g * (1.0 - p.beta1))?)?.detach();
            s.v = ((&s.v * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?.detach();
            let m_hat = (&s.m / c1)?;
            let v_hat = (&s.v / c2)?;
            let update = (m_hat / (v_hat.sqrt()? + p.eps)?)?;
            let decayed = (s.var.as_tensor() * (1.0 - lr * p.weight_decay))?;
            s.var.set(&(decayed - (update * lr)?)?)?;
        }
        Ok(())
    }

    /// The moments and step count as named tensors (`m.NAME`, `v.NAME`, `t`), for saving.
    pub fn state(&self) -> Result<HashMap<String, Tensor>> {
        let mut out = HashMap::new();
        for s in &self.slots {
            out.insert(format!("m.{}", s.name), s.m.clone());
            out.insert(format!("v.{}", s.name), s.v.clone());
        }
        let dev = self.slots.first().map(|s| s.m.device().clone()).unwrap_or(candle_core::Device::Cpu);
        out.insert("t".into(), Tensor::new(&[self.t as u32], &dev)?);
        Ok(out)
    }

    /// Restores [`Adam::state`]. Every variable must have both moments of its own shape;
    /// on any mismatch nothing is changed and the error says which variable.
    pub fn load_state(&mut self, state: &HashMap<String, Tensor>) -> Result<()> {
        let t = state.get("t").ok_or_else(|| candle_core::Error::Msg("no step count `t`".into()))?.to_vec1::<u32>()?;
        let t = *t.first().ok_or_else(|| candle_core::Error::Msg("empty step count `t`".into()))? as usize;
        let mut moments = Vec::with_capacity(self.slots.len());
        for s in &self.slots {
            let get = |k: &str| -> Result<Tensor> {
                let x = state.get(&format!("{k}.{}", s.name)).ok_or_else(|| candle_core::Error::Msg(format!("no {k} moment for {}", s.name)))?;
                if x.dims() != s.var.dims() {
                    candle_core::bail!("{k} moment of {} has shape {:?}, the variable {:?}", s.name, x.dims(), s.var.dims());
                }
                x.to_dtype(s.var.dtype())
            };
            moments.push((get("m")?, get("v")?));
        }
        for (s, (m, v)) in self.slots.iter_mut().zip(moments) {
            s.m = m;
            s.v = v;
        }
        self.t = t;
        Ok(())
    }
}

/// The constants of one variable's update, each rounded to the element type once, as candle
/// rounds the scalar of an affine op (`x * mul + add`, both converted from f64).
#[derive(Clone, Copy)]
struct Consts<T> {
    beta1: T,
    one_minus_beta1: T,
    beta2: T,
    one_minus_beta2: T,
    inv_c1: T,
    inv_c2: T,
    eps: T,
    decay: T,
    lr: T,
}

impl Consts<f64> {
    fn new(p: &AdamParams, lr: f64, c1: f64, c2: f64) -> Self {
        Consts { beta1: p.beta1, one_minus_beta1: 1.0 - p.beta1, beta2: p.beta2, one_minus_beta2: 1.0 - p.beta2, inv_c1: 1.0 / c1, inv_c2: 1.0 / c2, eps: p.eps, decay: 1.0 - lr * p.weight_decay, lr }
    }
    fn cast<T>(&self, f: impl Fn(f64) -> T) -> Consts<T> {
        Consts {
            beta1: f(self.beta1),
            one_minus_beta1: f(self.one_minus_beta1),
            beta2: f(self.beta2),
            one_minus_beta2: f(self.one_minus_beta2),
            inv_c1: f(self.inv_c1),
            inv_c2: f(self.inv_c2),
            eps: f(self.eps),
            decay: f(self.decay),
            lr: f(self.lr),
        }
    }
}

trait Real: Copy + Send + Sync + std::ops::Add<Output = Self> + std::ops::Sub<Output = Self> + std::ops::Mul<Output = Self> + std::ops::Div<Output = Self> {
    const ONE: Self;
    const ZERO: Self;
    fn sqrt(self) -> Self;
}

impl Real for f32 {
    const ONE: Self = 1.0;
    const ZERO: Self = 0.0;
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
}

impl Real for f64 {
    const ONE: Self = 1.0;
    const ZERO: Self = 0.0;
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// AdamW on one variable's elements in place, in parallel chunks. Each line is one of the
/// composed update's ops with its rounding: an affine op is `x * mul + add` (its `+ 0` turns a
/// −0 into +0, as candle's does).
fn update<T: Real>(theta: &mut [T], m: &mut [T], v: &mut [T], g: &[T], k: &Consts<T>) {
    const CHUNK: usize = 1 << 14;
    let z = T::ZERO;
    theta.par_chunks_mut(CHUNK).zip(m.par_chunks_mut(CHUNK)).zip(v.par_chunks_mut(CHUNK)).zip(g.par_chunks(CHUNK)).for_each(|(((th, m), v), g)| {
        for i in 0..th.len() {
            let gi = g[i];
            m[i] = (m[i] * k.beta1 + z) + (gi * k.one_minus_beta1 + z);
            v[i] = (v[i] * k.beta2 + z) + ((gi * gi) * k.one_minus_beta2 + z);
            let m_hat = m[i] * k.inv_c1 + z;
            let v_hat = v[i] * k.inv_c2 + z;
            let update = m_hat / (v_hat.sqrt() * T::ONE + k.eps);
            th[i] = (th[i] * k.decay + z) - (update * k.lr + z);
        }
    });
}
