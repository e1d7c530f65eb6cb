//! The browser viewer of the workstation (axum + websocket, a viser-like protocol, three.js).
//! The server is a view of one shared [`Workstation`]: it turns the workstation's events into
//! scene-graph and stream messages for every page, keeps what a late-joining page needs to
//! catch up, and turns the page's commands into workstation commands. The page and three.js are
//! embedded in the binary (three.js from npm at build time); nothing is fetched at run time.

pub mod protocol;
mod server;

pub use server::{serve, ServeOptions, Viewer, WebError, COMMANDS_PER_SECOND, MAX_PAGES};
