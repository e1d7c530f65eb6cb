//! The browser viewer of the WAM-TTT workstation (axum + websocket, three.js), still to come
//! (issue 7). It will draw from `wam_core::sim::describe`: the scene description and the
//! per-step body poses the simulator already produces.
