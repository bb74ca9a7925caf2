//! The 3-D voxel grid of the network (the BEV grid plus height layers) and the binary occupancy
//! voxels built from a depth image with the shared back-projection.

use super::camera::{DepthImage, Intrinsics, Rigid3, back_project};
use crate::map::{BevGrid, GridSpec};

/// A voxel grid in the ego frame: x forward, y left, z up, with cell centres on every axis.
///
/// Layout: `(z, y, x)` row-major with x fastest, so one z layer is a BEV map in nav's layout.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VoxelGrid {
    pub x: GridSpec,
    pub y: GridSpec,
    pub z: GridSpec,
}

impl VoxelGrid {
    /// The paper's grid: the BEV extent of [`BevGrid::PAPER`] and z ∈ [−1, 2] m at 0.2 m (15).
    pub const PAPER: Self = Self {
        x: BevGrid::PAPER.x,
        y: BevGrid::PAPER.y,
        z: GridSpec {
            min_m: -1.0,
            max_m: 2.0,
            cell_m: 0.2,
        },
    };

    pub fn bev(&self) -> BevGrid {
        BevGrid {
            x: self.x,
            y: self.y,
        }
    }

    pub fn nx(&self) -> usize {
        self.x.len()
    }

    pub fn ny(&self) -> usize {
        self.y.len()
    }

    pub fn nz(&self) -> usize {
        self.z.len()
    }

    pub fn cells(&self) -> usize {
        self.nx() * self.ny() * self.nz()
    }

    /// The flat index of the voxel holding a point, or `None` outside the grid.
    #[inline]
    pub fn index_of(&self, p: [f64; 3]) -> Option<usize> {
        let ix = self.x.index_of(p[0])?;
        let iy = self.y.index_of(p[1])?;
        let iz = self.z.index_of(p[2])?;
        Some((iz * self.ny() + iy) * self.nx() + ix)
    }
}

/// Marks with 1.0 every voxel of `out` (length `grid.cells()`, cleared first) that holds a
/// back-projected depth point; the rest are 0.0.
pub fn occupancy_voxels(
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    ego_from_camera: &Rigid3,
    grid: &VoxelGrid,
    pixel_stride: usize,
    out: &mut [f32],
) {
    out.fill(0.0);
    back_project(depth, intrinsics, ego_from_camera, pixel_stride, |p| {
        if let Some(i) = grid.index_of(p.into()) {
            out[i] = 1.0;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perceive::camera::{forward_camera, project};
    use nalgebra::Point3;

    #[test]
    fn a_point_lands_in_its_voxel() {
        let g = VoxelGrid::PAPER;
        assert_eq!((g.nx(), g.ny(), g.nz()), (100, 100, 15));
        let k = Intrinsics {
            fx: 160.0,
            fy: 160.0,
            cx: 159.5,
            cy: 89.5,
        };
        let body_from_camera = forward_camera([0.0, 0.0, 0.5]);
        // A point at the centre of voxel (ix 40, iy 55, iz 5) = (2.05, 0.55, 0.1) m.
        let p_ego = Point3::new(g.x.centre_m(40), g.y.centre_m(55), g.z.centre_m(5));
        let p_cam = body_from_camera.inverse() * p_ego;
        let (u, v, z) = project(&k, &p_cam).unwrap();
        let (u, v) = (u.round() as usize, v.round() as usize);
        let mut depth = vec![0.0_f32; 320 * 180];
        depth[v * 320 + u] = z as f32;
        let img = DepthImage::new(320, 180, depth).unwrap();
        let mut out = vec![0.0; g.cells()];
        occupancy_voxels(&img, &k, &body_from_camera, &g, 1, &mut out);
        let hits: Vec<usize> = (0..out.len()).filter(|&i| out[i] > 0.0).collect();
        assert_eq!(hits, vec![(5 * 100 + 55) * 100 + 40]);
    }
}
