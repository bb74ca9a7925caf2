//! Surface classes: what the ground (or the obstacle) at a point is, with its true traction
//! and its appearance.

use nav::model::Traction;
use serde::Deserialize;

/// The class of a point of the world. The discriminant is the class id used in rasters and
/// in the renderer's class texture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum SurfaceClass {
    ShortGrass = 0,
    TallGrass = 1,
    Mud = 2,
    Gravel = 3,
    Concrete = 4,
    Trunk = 5,
    Wall = 6,
}

impl SurfaceClass {
    pub const ALL: [Self; 7] = [
        Self::ShortGrass,
        Self::TallGrass,
        Self::Mud,
        Self::Gravel,
        Self::Concrete,
        Self::Trunk,
        Self::Wall,
    ];

    /// The class with this id, if any.
    pub fn from_id(id: u8) -> Option<Self> {
        Self::ALL.get(usize::from(id)).copied()
    }

    pub fn id(self) -> u8 {
        self as u8
    }

    /// Whether the class is ground one can paint as a region (not a trunk or a wall).
    pub fn is_ground(self) -> bool {
        !matches!(self, Self::Trunk | Self::Wall)
    }

    /// The true traction for the wheeled reference robot. Trunks and walls are 0.
    pub fn traction(self) -> Traction {
        let (mu, nu) = match self {
            Self::ShortGrass => (0.95, 0.90),
            Self::TallGrass => (0.75, 0.65),
            Self::Mud => (0.30, 0.40),
            Self::Gravel => (0.85, 0.75),
            Self::Concrete => (1.0, 1.0),
            Self::Trunk | Self::Wall => (0.0, 0.0),
        };
        Traction { mu, nu }
    }

    /// The base colour in linear RGB, 0–1, before lighting and texture. The renderer's shader
    /// and the top-down picture use the same values; the classes differ in chromaticity.
    pub fn base_rgb(self) -> [f32; 3] {
        match self {
            Self::ShortGrass => [0.26, 0.52, 0.17],
            Self::TallGrass => [0.66, 0.68, 0.28],
            Self::Mud => [0.36, 0.24, 0.11],
            Self::Gravel => [0.52, 0.54, 0.60],
            Self::Concrete => [0.72, 0.70, 0.64],
            Self::Trunk => [0.33, 0.26, 0.22],
            Self::Wall => [0.68, 0.36, 0.28],
        }
    }

    /// The snake-case name used in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Self::ShortGrass => "short_grass",
            Self::TallGrass => "tall_grass",
            Self::Mud => "mud",
            Self::Gravel => "gravel",
            Self::Concrete => "concrete",
            Self::Trunk => "trunk",
            Self::Wall => "wall",
        }
    }
}
