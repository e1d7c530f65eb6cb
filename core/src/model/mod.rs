//! The world-action model with test-time-training memory (DESIGN §5, paper §3 and appendix A).
//!
//! What is here so far is the paper's contribution itself, [`ttt`]: the fast-weight TTT layer of
//! eqs. 1–3, its key–value memory loss, the inner SGD step with the KVM gradient written
//! analytically (so the outer gradient through the step needs first-order autodiff only), and
//! the linear witness of appendix A. The MM-DiT around it, the autoencoder and the training
//! commands build on this module.

pub mod ttt;

pub use candle_core;
pub use candle_nn;
