//! AdamW whose state can be saved and restored, so that `--resume` continues a run with the
//! moments it had (candle's `AdamW` keeps them private), and with a learning-rate factor per
//! parameter (the TTT branch's slow weights can learn faster than the pretrained WAM they sit in).
//!
//! The update is decoupled AdamW with bias correction: m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g²,
//! θ ← θ(1 − lr·wd) − lr · m̂ / (√v̂ + ε), m̂ = m / (1−β₁ᵗ), v̂ = v / (1−β₂ᵗ).

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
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

    /// One update from `grads` (variables without a gradient are left alone).
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let p = self.params;
        let c1 = 1.0 - p.beta1.powi(self.t as i32);
        let c2 = 1.0 - p.beta2.powi(self.t as i32);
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
