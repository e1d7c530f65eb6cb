//! The terminal workstation (ratatui + crossterm): screens for demos, adaptation, preview,
//! rollout and the memory library, driven only through `wam_core::workstation`. [`app`] holds
//! the state and what each key does, [`keys`] the key bindings as data (footers and help are
//! generated from them), [`view`] draws it, [`term`] runs it in a real terminal, [`image`]
//! draws frames with half blocks in any terminal.

pub mod app;
pub mod image;
pub mod keys;
pub mod term;
pub mod view;

pub use app::App;
pub use image::halfblocks;
