//! Headless core of the WAM-TTT workstation: the simulated world, data and video I/O.
//! No UI crate is a dependency: the views drive this crate's APIs and read its events.
#![deny(missing_docs)]
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod dagger;
pub mod data;
pub mod eval;
pub mod memory;
pub mod model;
pub mod sim;
pub mod video;
pub mod workstation;
