//! The paper's LiDAR-style baseline from a depth image: a BEV cell is an obstacle (μ = ν = 0)
//! where depth points lie within a height band above the ground, and free (1) elsewhere.
//!
//! The public ROS node of the original also dilates obstacles with a 5×5 kernel and sets
//! ν = 0.4·μ; both are options here ([`GeometricConfig::PUBLIC_NODE`]). No ONNX is needed.

use super::PerceiveError;
use super::camera::{DepthImage, Intrinsics, Rigid3, back_project, level_from_body};
use crate::map::{BevGrid, BevMap, Clearance};

/// Settings of the geometric baseline.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeometricConfig {
    pub grid: BevGrid,
    /// The ground's height in the ego frame (whose origin is the robot's base origin).
    pub ground_z_m: f64,
    /// Points at least this high above the ground are obstacles …
    pub min_height_m: f64,
    /// … and points above this height (overhangs) are ignored.
    pub max_height_m: f64,
    /// Obstacle dilation: an odd min-filter size in cells (1 = none).
    pub dilate_cells: usize,
    /// When set, ν = factor · μ; otherwise ν = μ.
    pub nu_from_mu: Option<f32>,
    /// Use every n-th pixel in each direction (1 = all).
    pub pixel_stride: usize,
}

impl GeometricConfig {
    /// The paper's baseline: obstacle cells 0, everything else 1, no dilation.
    pub const PAPER: Self = Self {
        grid: BevGrid::PAPER,
        ground_z_m: 0.0,
        min_height_m: 0.15,
        max_height_m: 1.5,
        dilate_cells: 1,
        nu_from_mu: None,
        pixel_stride: 1,
    };

    /// The original's public node: 5×5 dilation and ν = 0.4·μ.
    pub const PUBLIC_NODE: Self = Self {
        dilate_cells: 5,
        nu_from_mu: Some(0.4),
        ..Self::PAPER
    };

    fn validate(&self) -> Result<(), PerceiveError> {
        let band_ok = self.ground_z_m.is_finite()
            && self.min_height_m.is_finite()
            && self.max_height_m.is_finite()
            && self.min_height_m < self.max_height_m;
        if !band_ok {
            return Err(PerceiveError::BadConfig {
                reason: format!(
                    "height band [{}, {}] m above ground {} m is not a finite, non-empty range",
                    self.min_height_m, self.max_height_m, self.ground_z_m
                ),
            });
        }
        if let Some(f) = self.nu_from_mu
            && !(0.0..=1.0).contains(&f)
        {
            return Err(PerceiveError::BadConfig {
                reason: format!("nu_from_mu {f} is outside [0, 1]"),
            });
        }
        Clearance::validate(self.dilate_cells, &self.grid).map_err(PerceiveError::Map)
    }
}

/// The geometric baseline, with its buffers kept between calls.
#[derive(Debug)]
pub struct Geometric {
    config: GeometricConfig,
    clearance: Clearance,
    raw: BevMap,
}

impl Geometric {
    pub fn new(config: GeometricConfig) -> Result<Self, PerceiveError> {
        config.validate()?;
        Ok(Self {
            config,
            clearance: Clearance::default(),
            raw: BevMap::filled(config.grid, 1.0, 1.0),
        })
    }

    pub fn config(&self) -> &GeometricConfig {
        &self.config
    }

    /// The obstacle map in the ego frame of this frame (gravity-aligned, the robot's heading).
    ///
    /// `base_from_camera` places the optical frame on the robot; `roll_rad` and `pitch_rad` are
    /// the robot's attitude, which levels the points.
    pub fn map(
        &mut self,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
        base_from_camera: &Rigid3,
        roll_rad: f64,
        pitch_rad: f64,
    ) -> Result<BevMap, PerceiveError> {
        intrinsics.validate()?;
        if !(roll_rad.is_finite() && pitch_rad.is_finite()) {
            return Err(PerceiveError::NonFinitePose {
                stamp_ns: None,
                what: format!("attitude roll {roll_rad} rad, pitch {pitch_rad} rad"),
            });
        }
        let c = self.config;
        let ego_from_camera = level_from_body(roll_rad, pitch_rad) * base_from_camera;
        let (lo, hi) = (c.ground_z_m + c.min_height_m, c.ground_z_m + c.max_height_m);
        let grid = c.grid;
        let nx = grid.nx();
        let mut mu = vec![1.0_f32; grid.cells()];
        back_project(depth, intrinsics, &ego_from_camera, c.pixel_stride, |p| {
            if p[2] >= lo
                && p[2] <= hi
                && let (Some(ix), Some(iy)) = (grid.x.index_of(p[0]), grid.y.index_of(p[1]))
            {
                mu[iy * nx + ix] = 0.0;
            }
        });
        let nu = match c.nu_from_mu {
            Some(f) => mu.iter().map(|m| m * f).collect(),
            None => mu.clone(),
        };
        self.raw = BevMap::from_channels(grid, mu, nu).map_err(PerceiveError::Map)?;
        if c.dilate_cells == 1 {
            return Ok(self.raw.clone());
        }
        let mut out = self.raw.clone();
        self.clearance
            .apply(&self.raw, c.dilate_cells, &mut out)
            .map_err(PerceiveError::Map)?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perceive::camera::{forward_camera, project};
    use nalgebra::Point3;

    const K: Intrinsics = Intrinsics {
        fx: 160.0,
        fy: 160.0,
        cx: 159.5,
        cy: 89.5,
    };

    /// Renders the given ego points into a depth image seen from a level camera 0.5 m up, maps
    /// it, and returns the obstacle cells.
    fn check(config: GeometricConfig, points_ego: &[[f64; 3]]) -> (BevMap, Vec<(usize, usize)>) {
        let base_from_camera = forward_camera([0.0, 0.0, 0.5]);
        let mut depth = vec![0.0_f32; 320 * 180];
        for p in points_ego {
            let pc = base_from_camera.inverse() * Point3::from(*p);
            let (u, v, z) = project(&K, &pc).unwrap();
            depth[v.round() as usize * 320 + u.round() as usize] = z as f32;
        }
        let img = DepthImage::new(320, 180, depth).unwrap();
        let map = Geometric::new(config)
            .unwrap()
            .map(&img, &K, &base_from_camera, 0.0, 0.0)
            .unwrap();
        let g = *map.grid();
        let mut hits = vec![];
        for iy in 0..g.ny() {
            for ix in 0..g.nx() {
                if map.cell(ix, iy).0 < 1.0 {
                    hits.push((ix, iy));
                }
            }
        }
        (map, hits)
    }

    #[test]
    fn only_points_in_the_height_band_are_obstacles() {
        let g = BevGrid::PAPER;
        let at = |ix: usize, iy: usize, z: f64| [g.x.centre_m(ix), g.y.centre_m(iy), z];
        // Ground (z = 0.02), an obstacle (0.6 m) and an overhang (1.9 m).
        let pts = [at(50, 50, 0.02), at(60, 40, 0.6), at(70, 45, 1.9)];
        let (map, hits) = check(GeometricConfig::PAPER, &pts);
        assert_eq!(hits, vec![(60, 40)]);
        assert_eq!(map.cell(60, 40), (0.0, 0.0));
        assert_eq!(map.cell(50, 50), (1.0, 1.0));
    }

    #[test]
    fn the_public_node_dilates_and_scales_nu() {
        let g = BevGrid::PAPER;
        let (map, hits) = check(
            GeometricConfig::PUBLIC_NODE,
            &[[g.x.centre_m(60), g.y.centre_m(40), 0.6]],
        );
        assert_eq!(hits.len(), 25);
        assert!(hits.contains(&(58, 38)) && hits.contains(&(62, 42)));
        assert_eq!(map.cell(10, 10), (1.0, 0.4));
        assert_eq!(map.cell(60, 40), (0.0, 0.0));
    }

    #[test]
    fn a_pitched_robot_levels_its_points() {
        // Pitching the robot nose-down by 0.2 rad tilts the camera's rays; a point on the
        // ground straight ahead must still read as ground once levelled.
        let base_from_camera = forward_camera([0.0, 0.0, 0.5]);
        let level = level_from_body(0.0, 0.2);
        let ground = Point3::new(3.0, 0.0, 0.0);
        let pc = (level * base_from_camera).inverse() * ground;
        let (u, v, z) = project(&K, &pc).unwrap();
        let mut depth = vec![0.0_f32; 320 * 180];
        depth[v.round() as usize * 320 + u.round() as usize] = z as f32;
        let img = DepthImage::new(320, 180, depth).unwrap();
        let mut geo = Geometric::new(GeometricConfig::PAPER).unwrap();
        let flat = geo.map(&img, &K, &base_from_camera, 0.0, 0.2).unwrap();
        assert!(flat.mu().iter().all(|&m| m > 0.5));
        // Ignoring the pitch puts the same point ≈ 0.6 m up: an obstacle.
        let wrong = geo.map(&img, &K, &base_from_camera, 0.0, 0.0).unwrap();
        assert!(wrong.mu().iter().any(|&m| m < 0.5));
        assert!(geo.map(&img, &K, &base_from_camera, f64::NAN, 0.0).is_err());
    }
}
