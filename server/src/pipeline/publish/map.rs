//! The map out: `/bev/grid` (float32 μ and ν placed in the world), `/bev/image` (a PNG of the
//! channel the console chose) and, from the sim, `/truth/bev`.

use bytes::Bytes;
use nav::map::{BevGrid, BevMap};
use nav::model::Pose2;

use crate::pipeline::Pipeline;
use crate::schemas::{self, images};

impl Pipeline {
    /// Publishes a map after the clearance kernel, taken at `pose`.
    pub(in crate::pipeline) fn publish_map(&mut self, now: u64, pose: Pose2, cleared: &BevMap) {
        // The float32 grid is 80 kB a message: it goes out at every other map update (2.5 Hz),
        // which keeps a console under 3 Mbit/s; the PNG view below goes at the map rate.
        self.map_count += 1;
        if self.map_count % 2 == 1 {
            self.emit_grid(
                self.ch.bev_grid,
                now,
                placed_grid(now, pose, cleared),
                protocol::map_detail::LOW_CELL_FACTOR,
            );
        }
        let grid = *cleared.grid();
        let chan = if self.params.bev_channel == "nu" {
            cleared.nu()
        } else {
            cleared.mu()
        };
        // Image rows go top = far (x max) to bottom = near, columns left = +y to right = −y,
        // as the robot sees the map from behind.
        let (nx, ny) = (grid.nx(), grid.ny());
        let mut rgb = Vec::with_capacity(nx * ny * 3);
        for row in 0..nx {
            let ix = nx - 1 - row;
            for col in 0..ny {
                let iy = ny - 1 - col;
                rgb.extend_from_slice(&images::ramp(chan[iy * nx + ix]));
            }
        }
        let png = images::png_rgb(&rgb, ny as u32, nx as u32);
        self.emit(
            self.ch.bev_image,
            now,
            images::compressed(now, "ego", "png", png),
        );
        self.publish_truth_map(now, &grid);
    }

    fn publish_truth_map(&mut self, now: u64, grid: &BevGrid) {
        if let Some(truth) = self.truth_pose
            && let Some(tm) = self.source.truth_map(truth, grid)
        {
            self.emit(self.ch.truth_bev, now, placed_grid(now, truth, &tm));
        }
    }
}

/// A `foxglove.Grid` payload of a map in the ego frame at `world_from_ego`, placed in `world`
/// by its lower corner.
fn placed_grid(t_ns: u64, world_from_ego: Pose2, map: &BevMap) -> Bytes {
    let grid = *map.grid();
    let corner = world_from_ego.compose(&Pose2::new(grid.x.min_m, grid.y.min_m, 0.0));
    let g = schemas::float_grid(
        t_ns,
        "world",
        schemas::pose(corner.x_m, corner.y_m, corner.yaw_rad),
        &grid,
        &[("mu", map.mu()), ("nu", map.nu())],
    );
    schemas::encode_proto(&g)
}
