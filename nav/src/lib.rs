//! WayFASTER navigation core: pure computation from sensor data to commands.
//!
//! No async, no sockets, no wall clock: time is passed in as `u64` nanoseconds.
//! The modules, in pipeline order:
//! - [`geo`]: WGS84 geodetic ↔ local ENU;
//! - [`model`]: the kinodynamic model (eq. 1);
//! - [`estimate`]: the receding-horizon estimator (eq. 2) and the labeller;
//! - [`perceive`]: RGB-D frames to BEV maps;
//! - [`map`]: BEV grids, bilinear sampling, clearance;
//! - [`memory`]: the world-frame traversability memory the controller and planner read;
//! - [`distance`]: the distance to the nearest obstacle (the footprint check and route costs);
//! - [`control`]: MPPI and its critics;
//! - [`mission`]: GNSS waypoints and progress;
//! - [`route`]: the global route planner over a world-frame cost grid (D* Lite).

pub mod control;
pub mod distance;
pub mod estimate;
pub mod geo;
pub mod map;
pub mod memory;
pub mod mission;
pub mod model;
pub mod perceive;
pub mod route;
