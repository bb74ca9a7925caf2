//! Perception: from RGB-D frames to the BEV μ/ν map, in three modes.
//!
//! - [`geometric`]: the paper's LiDAR-style baseline from depth (pure Rust);
//! - [`learned`]: the WayFASTER network through an inference backend ([`network`]'s traits;
//!   the server's is ONNX Runtime, in the `wayfaster-onnx` crate);
//! - oracle: the simulator's truth, which lives with the simulator.
//!
//! [`camera`] holds the geometry every mode shares (one back-projection) and [`voxels`] the
//! network's voxel grid and occupancy voxels.

pub mod camera;
#[cfg(test)]
mod fake_backend;
pub mod frames;
pub mod geometric;
pub mod learned;
pub mod network;
pub mod splat;
pub mod voxels;

pub use camera::{DepthImage, Intrinsics, Rigid3};
pub use frames::BodyPose;
pub use geometric::{Geometric, GeometricConfig};
pub use voxels::VoxelGrid;

use crate::map::MapError;

/// Why perception refused its input or could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PerceiveError {
    #[error(
        "intrinsics fx {fx}, fy {fy}, cx {cx}, cy {cy} must be finite with positive focal lengths"
    )]
    BadIntrinsics { fx: f64, fy: f64, cx: f64, cy: f64 },
    #[error("transform refused: {reason}")]
    BadTransform { reason: String },
    #[error("{what} image has {got} values, want {width}×{height}×{channels}")]
    ImageSize {
        what: &'static str,
        got: usize,
        width: usize,
        height: usize,
        channels: usize,
    },
    #[error("frame {stamp_ns:?} ns has a non-finite pose: {what}")]
    NonFinitePose { stamp_ns: Option<u64>, what: String },
    #[error("frame at {stamp_ns} ns is not newer than the last frame at {last_ns} ns; refused")]
    OutOfOrder { stamp_ns: u64, last_ns: u64 },
    #[error("perception config refused: {reason}")]
    BadConfig { reason: String },
    #[error("no frames yet: push a frame before asking for a map")]
    NoFrames,
    /// The inference backend could not start (ONNX Runtime's library is missing).
    #[error("ONNX Runtime unavailable: {reason}")]
    Runtime { reason: String },
    #[error("model refused (see models/CONTRACT.md): {reason}")]
    Contract { reason: String },
    /// The inference backend failed to load or run a model, or the network returned garbage.
    #[error("ONNX Runtime: {reason}")]
    Onnx { reason: String },
    #[error(transparent)]
    Map(MapError),
}
