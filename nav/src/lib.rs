//! WayFASTER navigation core: pure computation from sensor data to commands.
//!
//! No async, no sockets, no wall clock: time is passed in as `u64` nanoseconds.
//! Modules in pipeline order: [`geo`] (WGS84 ↔ ENU), [`model`] (the kinodynamic model),
//! [`map`] (BEV grids, bilinear sampling, clearance), [`perceive`] (RGB-D to BEV maps).

pub mod geo;
pub mod map;
pub mod model;
pub mod perceive;
