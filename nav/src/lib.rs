//! WayFASTER navigation core: pure computation from sensor data to commands.
//!
//! No async, no sockets, no wall clock: time is passed in as `u64` nanoseconds.
//! Modules in pipeline order: [`geo`] (WGS84 ↔ ENU), [`model`] (the kinodynamic model),
//! [`map`] (BEV grids, bilinear sampling, clearance), [`control`] (MPPI) and [`mission`]
//! (GNSS waypoints and progress).

pub mod control;
pub mod geo;
pub mod map;
pub mod mission;
pub mod model;
