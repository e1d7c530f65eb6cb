//! The terminal workstation (ratatui + crossterm): screens for demos, adaptation, preview,
//! rollout and the memory library, driven only through `wam_core::workstation`. [`app`] holds
//! the shared state and routes keys and events, [`screens`] has one file per screen (its state,
//! keys and drawing), [`prompt`] the text prompt, [`keys`] the key bindings as data (footers and
//! help are generated from them), [`view`] draws the frame around the screens, [`term`] runs it
//! in a real terminal, [`image`] draws frames with half blocks in any terminal.

pub mod app;
pub mod image;
pub mod keys;
pub mod prompt;
pub mod screens;
pub mod term;
pub mod view;

pub use app::App;
pub use image::halfblocks;
