//! The lift-splat in Rust: `softmax(depth) ⊗ context` sampled trilinearly at every voxel centre
//! projected into the camera, exactly as the network's 5-D `grid_sample` does it
//! (align_corners = False, zeros outside), but reading only the 4 image corners × 2 depth bins
//! each visible voxel touches, from channel-last context, and skipping voxels out of view.

use nalgebra::Vector3;

use super::camera::{Intrinsics, Rigid3};
use super::voxels::VoxelGrid;

/// The frustum volume's geometry: depth bins × feature rows × feature columns, over an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrustumSpec {
    pub image_width_px: usize,
    pub image_height_px: usize,
    pub feature_width_px: usize,
    pub feature_height_px: usize,
    pub depth_min_m: f64,
    pub depth_cell_m: f64,
    pub depth_bins: usize,
}

/// Buffers kept between calls.
#[derive(Debug, Clone, Default)]
pub struct SplatScratch {
    prob: Vec<f32>,
    context_hwc: Vec<f32>,
    acc: Vec<f32>,
}

/// Linear-interpolation corners of a continuous index on `0..n`: up to two (index, weight).
#[inline]
fn corners(i: f64, n: usize) -> [(usize, f32); 2] {
    let i0 = i.floor();
    let w1 = (i - i0) as f32;
    let i0 = i0 as isize;
    let at = |k: isize, w: f32| {
        if k >= 0 && (k as usize) < n {
            (k as usize, w)
        } else {
            (0, 0.0)
        }
    };
    [at(i0, 1.0 - w1), at(i0 + 1, w1)]
}

/// Splats one frame into `out` = (C·Z, Y, X) with channel index `c·Z + z`.
///
/// `depth_logits` is (D, Hf, Wf) and `context` (C, Hf, Wf); `intrinsics` are in model-input
/// pixels; `ego_from_camera` places the camera in the voxel grid's frame.
#[allow(clippy::too_many_arguments)] // The splat's inputs are all distinct tensors and frames.
pub fn splat(
    spec: &FrustumSpec,
    grid: &VoxelGrid,
    depth_logits: &[f32],
    context: &[f32],
    intrinsics: &Intrinsics,
    ego_from_camera: &Rigid3,
    scratch: &mut SplatScratch,
    out: &mut Vec<f32>,
) {
    let (wf, hf, nd) = (
        spec.feature_width_px,
        spec.feature_height_px,
        spec.depth_bins,
    );
    let hw = wf * hf;
    let channels = context.len() / hw.max(1);
    // Softmax over depth bins, per feature pixel.
    let prob = &mut scratch.prob;
    prob.clear();
    prob.extend_from_slice(&depth_logits[..nd * hw]);
    for p in 0..hw {
        let max = (0..nd)
            .map(|d| prob[d * hw + p])
            .fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0;
        for d in 0..nd {
            let e = (prob[d * hw + p] - max).exp();
            prob[d * hw + p] = e;
            sum += e;
        }
        for d in 0..nd {
            prob[d * hw + p] /= sum;
        }
    }
    // Context, channel-last, so a corner's channels are contiguous.
    let ctx = &mut scratch.context_hwc;
    ctx.resize(hw * channels, 0.0);
    for c in 0..channels {
        for p in 0..hw {
            ctx[p * channels + c] = context[c * hw + p];
        }
    }
    let (nx, ny, nz) = (grid.nx(), grid.ny(), grid.nz());
    let plane = nx * ny;
    out.clear();
    out.resize(channels * nz * plane, 0.0);
    let acc = &mut scratch.acc;
    acc.resize(channels, 0.0);
    // The inverse as a rotation matrix and a translation once, so each voxel costs nine
    // products rather than a quaternion rotation.
    let camera_from_ego = ego_from_camera.inverse();
    let r = camera_from_ego.rotation.to_rotation_matrix().into_inner();
    let t = camera_from_ego.translation.vector;
    let (su, sv) = (
        wf as f64 / spec.image_width_px as f64,
        hf as f64 / spec.image_height_px as f64,
    );
    for iz in 0..nz {
        let z_m = grid.z.centre_m(iz);
        for iy in 0..ny {
            let y_m = grid.y.centre_m(iy);
            for ix in 0..nx {
                let pc = r * Vector3::new(grid.x.centre_m(ix), y_m, z_m) + t;
                if pc[2] <= 1e-3 {
                    continue;
                }
                let u = intrinsics.fx * pc[0] / pc[2] + intrinsics.cx;
                let v = intrinsics.fy * pc[1] / pc[2] + intrinsics.cy;
                let fu = (u + 0.5) * su - 0.5;
                let fv = (v + 0.5) * sv - 0.5;
                let fd = (pc[2] - spec.depth_min_m) / spec.depth_cell_m;
                let in_view = fu > -1.0
                    && fu < wf as f64
                    && fv > -1.0
                    && fv < hf as f64
                    && fd > -1.0
                    && fd < nd as f64;
                if !in_view {
                    continue;
                }
                let cu = corners(fu, wf);
                let cv = corners(fv, hf);
                let cd = corners(fd, nd);
                acc.fill(0.0);
                let mut any = false;
                for &(r, wr) in &cv {
                    for &(col, wc) in &cu {
                        let w = wr * wc;
                        if w == 0.0 {
                            continue;
                        }
                        let p = r * wf + col;
                        let a = w
                            * (cd[0].1 * prob[cd[0].0 * hw + p] + cd[1].1 * prob[cd[1].0 * hw + p]);
                        if a == 0.0 {
                            continue;
                        }
                        any = true;
                        for (s, &x) in acc.iter_mut().zip(&ctx[p * channels..(p + 1) * channels]) {
                            *s += a * x;
                        }
                    }
                }
                if any {
                    let cell = iy * nx + ix;
                    for (c, &s) in acc.iter().enumerate() {
                        out[(c * nz + iz) * plane + cell] = s;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perceive::camera::forward_camera;

    /// Places a camera so that voxel `(ix, iy, iz)` projects exactly onto the centre of frustum
    /// cell `(jd, jv, ju)`, lights that one cell, splats, and returns the voxels that lit up.
    fn check(
        ix: usize,
        iy: usize,
        iz: usize,
        ju: usize,
        jv: usize,
        jd: usize,
    ) -> Vec<(usize, usize, usize)> {
        let grid = VoxelGrid::PAPER;
        let spec = FrustumSpec {
            image_width_px: 320,
            image_height_px: 180,
            feature_width_px: 40,
            feature_height_px: 23,
            depth_min_m: 0.3,
            depth_cell_m: 0.2,
            depth_bins: 38,
        };
        let p = [
            grid.x.centre_m(ix),
            grid.y.centre_m(iy),
            grid.z.centre_m(iz),
        ];
        let depth_m = spec.depth_min_m + jd as f64 * spec.depth_cell_m;
        let body_from_camera = forward_camera([p[0] - depth_m, p[1] - 0.3, p[2] - 0.2]);
        let pc = body_from_camera.inverse() * nalgebra::Point3::from(p);
        let f = 160.0;
        let (sx, sy) = (320.0 / 40.0, 180.0 / 23.0);
        let k = Intrinsics {
            fx: f,
            fy: f,
            cx: (ju as f64 + 0.5) * sx - 0.5 - f * pc[0] / pc[2],
            cy: (jv as f64 + 0.5) * sy - 0.5 - f * pc[1] / pc[2],
        };
        let hw = 40 * 23;
        let pixel = jv * 40 + ju;
        let mut logits = vec![0.0_f32; 38 * hw];
        for d in 0..38 {
            logits[d * hw + pixel] = if d == jd { 0.0 } else { -1e4 };
        }
        let mut context = vec![0.0_f32; 2 * hw];
        context[pixel] = 1.0;
        let mut out = vec![];
        splat(
            &spec,
            &grid,
            &logits,
            &context,
            &k,
            &body_from_camera,
            &mut SplatScratch::default(),
            &mut out,
        );
        let (nx, ny, nz) = (grid.nx(), grid.ny(), grid.nz());
        assert_eq!(out.len(), 2 * nz * ny * nx);
        assert!(
            out[nz * ny * nx..].iter().all(|&v| v == 0.0),
            "channel 1 is dark"
        );
        let max = out.iter().copied().fold(0.0_f32, f32::max);
        assert!((max - 1.0).abs() < 1e-5, "max {max}");
        (0..nz * ny * nx)
            .filter(|&i| out[i] > 1.0 - 1e-5)
            .map(|i| (i % nx, (i / nx) % ny, i / (nx * ny)))
            .collect()
    }

    #[test]
    fn a_bright_frustum_cell_lands_in_its_voxel_and_bev_cell() {
        assert_eq!(check(40, 55, 6, 20, 11, 10), vec![(40, 55, 6)]);
        assert_eq!(check(70, 20, 3, 5, 15, 30), vec![(70, 20, 3)]);
    }
}
