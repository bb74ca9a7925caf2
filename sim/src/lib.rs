//! WayFASTER simulator: worlds, true robot dynamics, sensors and RGB-D rendering.
//!
//! A world where geometry and traversability disagree: tall grass looks like an obstacle to a
//! depth sensor yet is traversable, mud looks flat yet is slow, trunks and walls stop the
//! robot. The crate knows nothing of the server; it depends on `nav` for the shared types.
//!
//! # Public API
//! - [`Scenario`]: a world as data (TOML). [`Scenario::builtin`] (`belltower`, `forest-loop`,
//!   `open-field`, compiled in) or [`Scenario::from_path`]; it exposes [`Scenario::datum`],
//!   [`Scenario::waypoints`] (the mission, geodetic), [`Scenario::waypoints_enu`] and
//!   [`Scenario::start_pose`].
//! - [`RobotProfile`]: [`RobotProfile::TERRASENTIA`] and [`RobotProfile::GO1`]
//!   ([`RobotProfile::from_name`]) with cruise speed, goal radius, ν scale and limits.
//! - [`Sim`]: [`Sim::new`]`(&scenario, profile, seed, SimOptions)`, [`Sim::set_command`],
//!   [`Sim::step`]`(dt_ns)` → the [`SensorEvent`]s that fell due, in time order,
//!   [`Sim::time_ns`], [`Sim::truth_map`] (the true μ/ν BEV map in the ego frame),
//!   [`Sim::world`].
//! - [`World`]: the generated world; [`World::surface_at`], [`World::height_at`],
//!   [`World::disc_hits_obstacle`]; [`picture::top_down`] draws it.
//! - [`Renderer`]: offscreen wgpu RGB-D rendering, built once and reused
//!   ([`Renderer::new`], [`Renderer::load_world`], [`Renderer::render`],
//!   [`Renderer::adapter_name`]).
//!
//! # Determinism
//! The world depends only on the scenario (and its `seed`). The noise depends only on the
//! `seed` given to [`Sim::new`], with one random stream per sensor, so switching rendering on
//! or off does not change the other sensors' samples. Physics runs on a fixed clock
//! (`physics_rate_hz`); a sensor sample is taken at the first physics tick at or after it falls
//! due and is stamped with that tick's time.

pub mod camera;
mod capture;
pub mod picture;
pub mod render;
pub mod robot;
pub mod scenario;
pub mod sensors;
mod sim;
pub mod surface;
pub mod world;

pub use camera::{CameraIntrinsics, CameraRig};
pub use capture::RENDER_THREAD_NICE;
pub use render::{Lighting, RawFrame, RenderError, Renderer};
pub use robot::RobotProfile;
pub use scenario::Scenario;
pub use sensors::{
    AppliedCommand, CameraFrame, GnssFix, GnssNoise, ImuSample, SensorEvent, SimOptions,
    TruthSample,
};
pub use sim::{Sim, truth_map_at};
pub use surface::SurfaceClass;
pub use world::World;

/// Why the simulator refused or failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("scenario {file}: cannot read it: {message}")]
    Io { file: String, message: String },
    #[error("scenario {file}: line {line}, column {column}: {message}")]
    Parse {
        file: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("scenario {file}: {field}: {message}")]
    Field {
        file: String,
        field: String,
        message: String,
    },
    #[error("unknown scenario {name:?}; the built-in ones are {known} (or give a path to a .toml)")]
    UnknownScenario { name: String, known: String },
    #[error("unknown robot profile {name:?}; known: {known}")]
    UnknownRobot { name: String, known: String },
    #[error("sim option {what} = {value} is out of range")]
    BadOption { what: &'static str, value: f64 },
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("geodesy: {0}")]
    Geo(#[from] nav::geo::GeoError),
}
