//! WayFASTER navigation core: pure computation from sensor data to commands.
//!
//! No async, no sockets, no wall clock: time is passed in as `u64` nanoseconds.
//! Modules in pipeline order: [`geo`] (WGS84 ↔ ENU), [`model`] (the kinodynamic model),
//! [`map`] (BEV grids, bilinear sampling, clearance), [`estimate`] (the RHE and the labeller).

pub mod estimate;
pub mod geo;
pub mod map;
pub mod model;
