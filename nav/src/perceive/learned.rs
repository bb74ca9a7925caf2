//! The learned perception mode: the WayFASTER network through an inference backend (the
//! [`network`](super::network) traits; ONNX Runtime in the server), with every step between the
//! model files' runs in Rust.
//!
//! A map update runs the per-frame model on the newest frame only (its features are cached in
//! that frame's own ego frame) and then the fusion model over the last T cached frames with
//! their poses relative to the newest ego frame. See `models/CONTRACT.md`.

use super::PerceiveError;
use super::camera::{DepthImage, Intrinsics, Rigid3, rigid_to_rows};
use super::frames::{BodyPose, FrameHistory, ego_from_frames, select_spaced};
use super::network::{InferenceBackend, NetConfig, NetModel, Part};
use super::splat::{SplatScratch, splat};
use super::voxels::{VoxelGrid, occupancy_voxels};
use crate::map::{BevGrid, BevMap};

/// One RGB-D frame as a camera gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    pub stamp_ns: u64,
    /// RGB8, row-major, interleaved; `depth.width × depth.height × 3` bytes.
    pub rgb: Vec<u8>,
    pub depth: DepthImage,
    pub intrinsics: Intrinsics,
    pub base_from_camera: Rigid3,
}

/// What is cached per frame: its BEV features in its own ego frame.
#[derive(Debug, Clone)]
struct CachedFrame {
    features: Vec<f32>,
}

/// The per-frame model inputs, built from a frame in Rust.
#[derive(Debug, Clone, Default)]
pub struct FrameInputs {
    pub image: Vec<f32>,
    pub occupancy: Vec<f32>,
    pub intrinsics: [f32; 4],
    pub ego_from_camera: [f32; 16],
}

impl FrameInputs {
    /// Resizes the image to the model's input (box filter for integer factors, nearest
    /// otherwise), scales the intrinsics, levels the extrinsics and builds the occupancy voxels.
    pub fn build(
        config: &NetConfig,
        grid: &VoxelGrid,
        frame: &RgbdFrame,
        pose: &BodyPose,
        out: &mut Self,
    ) -> Result<(), PerceiveError> {
        frame.intrinsics.validate()?;
        let (w, h) = (frame.depth.width, frame.depth.height);
        if frame.rgb.len() != w * h * 3 {
            return Err(PerceiveError::ImageSize {
                what: "rgb",
                got: frame.rgb.len(),
                width: w,
                height: h,
                channels: 3,
            });
        }
        let (mw, mh) = (config.image_width_px, config.image_height_px);
        resize_rgb_planar(&frame.rgb, w, h, mw, mh, &mut out.image);
        let k = frame
            .intrinsics
            .scaled(mw as f64 / w as f64, mh as f64 / h as f64);
        out.intrinsics = [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32];
        let e = pose.ego_from_camera(&frame.base_from_camera);
        for (i, v) in rigid_to_rows(&e).iter().flatten().enumerate() {
            out.ego_from_camera[i] = *v as f32;
        }
        out.occupancy.resize(grid.cells(), 0.0);
        occupancy_voxels(
            &frame.depth,
            &frame.intrinsics,
            &e,
            grid,
            1,
            &mut out.occupancy,
        );
        Ok(())
    }
}

/// RGB8 interleaved → planar f32 in [0, 1] at `(dw, dh)`.
fn resize_rgb_planar(rgb: &[u8], w: usize, h: usize, dw: usize, dh: usize, out: &mut Vec<f32>) {
    out.clear();
    out.resize(3 * dw * dh, 0.0);
    let plane = dw * dh;
    if w.is_multiple_of(dw) && h.is_multiple_of(dh) {
        let (fx, fy) = (w / dw, h / dh);
        let norm = 1.0 / (255.0 * (fx * fy) as f32);
        for y in 0..dh {
            for x in 0..dw {
                let mut acc = [0u32; 3];
                for sy in y * fy..(y + 1) * fy {
                    let row = &rgb[(sy * w + x * fx) * 3..(sy * w + (x + 1) * fx) * 3];
                    for px in row.chunks_exact(3) {
                        for c in 0..3 {
                            acc[c] += u32::from(px[c]);
                        }
                    }
                }
                for c in 0..3 {
                    out[c * plane + y * dw + x] = acc[c] as f32 * norm;
                }
            }
        }
    } else {
        for y in 0..dh {
            let sy = ((y as f64 + 0.5) * h as f64 / dh as f64) as usize;
            for x in 0..dw {
                let sx = ((x as f64 + 0.5) * w as f64 / dw as f64) as usize;
                let i = (sy.min(h - 1) * w + sx.min(w - 1)) * 3;
                for c in 0..3 {
                    out[c * plane + y * dw + x] = f32::from(rgb[i + c]) / 255.0;
                }
            }
        }
    }
}

/// The model files of the learned mode, as bytes (the server reads them from disk).
#[derive(Debug, Clone, Copy)]
pub struct LearnedModels<'a> {
    /// `<config>.image.onnx`
    pub image: &'a [u8],
    /// `<config>.compress.onnx`
    pub compress: &'a [u8],
    /// `<config>.fusion.onnx`
    pub fusion: &'a [u8],
}

/// The learned mode: the image and compression models with the splat in Rust between them
/// (once per frame, cached), the fusion model per update, and scratch buffers.
#[derive(Debug)]
pub struct Learned {
    image: NetModel,
    compress: NetModel,
    fusion: NetModel,
    grid: VoxelGrid,
    map_grid: BevGrid,
    history: FrameHistory<CachedFrame>,
    /// The time between the frames the fusion model takes (0: consecutive frames).
    spacing_ns: u64,
    inputs: FrameInputs,
    depth_logits: Vec<f32>,
    context: Vec<f32>,
    voxels: Vec<f32>,
    splat_scratch: SplatScratch,
    stacked: Vec<f32>,
    /// The vision-only ablation (the WayFAST baseline): no occupancy, and the newest frame
    /// repeated at zero motion instead of the history.
    single_frame: bool,
}

impl Learned {
    /// Loads the three parts through `backend` (`threads` threads per run) and refuses them
    /// unless they follow the contract and share one config.
    pub fn new(
        backend: &dyn InferenceBackend,
        models: LearnedModels<'_>,
        threads: usize,
    ) -> Result<Self, PerceiveError> {
        let image = NetModel::load(backend, models.image, Part::Image, threads)?;
        let compress = NetModel::load(backend, models.compress, Part::Compress, threads)?;
        let fusion = NetModel::load(backend, models.fusion, Part::Fusion, threads)?;
        for other in [&compress, &fusion] {
            if image.config() != other.config() {
                return Err(PerceiveError::Contract {
                    reason: format!(
                        "the image model is config {:?} and the {} model {:?}; export them together",
                        image.config().name,
                        other.part().name(),
                        other.config().name
                    ),
                });
            }
        }
        let grid = image.config().voxel_grid()?;
        let map_grid = image.config().map_grid()?;
        let t = image.config().frames;
        Ok(Self {
            image,
            compress,
            fusion,
            grid,
            map_grid,
            history: FrameHistory::new(t),
            spacing_ns: 0,
            inputs: FrameInputs::default(),
            depth_logits: Vec::new(),
            context: Vec::new(),
            voxels: Vec::new(),
            splat_scratch: SplatScratch::default(),
            stacked: Vec::new(),
            single_frame: false,
        })
    }

    /// Runs as the vision-only ablation (the paper's WayFAST baseline): each map from the
    /// newest frame alone, repeated at zero motion, without the occupancy input.
    pub fn set_single_frame(&mut self, on: bool) {
        self.single_frame = on;
    }

    pub fn config(&self) -> &NetConfig {
        self.image.config()
    }

    pub fn weights(&self) -> &str {
        self.image.weights()
    }

    /// The map's grid.
    pub fn bev_grid(&self) -> BevGrid {
        self.map_grid
    }

    /// Feeds the fusion model frames `spacing_ns` apart (the training data's spacing) from a
    /// camera that runs faster: every frame is still encoded once and cached (up to 4·T of
    /// them), and each update picks T of them (see [`select_spaced`]). 0 takes the last T
    /// frames. Clears the cache.
    pub fn set_frame_spacing_ns(&mut self, spacing_ns: u64) {
        let t = self.config().frames;
        self.spacing_ns = spacing_ns;
        self.history = FrameHistory::new(if spacing_ns == 0 { t } else { 4 * t });
    }

    /// Forgets every cached frame (after a teleport or a reset).
    pub fn reset(&mut self) {
        self.history.clear();
    }

    /// The newest cached frame's stamp and pose: the map's ego frame.
    pub fn newest(&self) -> Option<(u64, BodyPose)> {
        self.history.iter().last().map(|(t, p, _)| (t, *p))
    }

    /// Frames cached so far (at most T, or 4·T with a frame spacing).
    pub fn cached_frames(&self) -> usize {
        self.history.len()
    }

    /// Encodes a frame once and caches its features; a frame out of order or with a
    /// non-finite pose is refused and nothing changes.
    pub fn push(&mut self, frame: &RgbdFrame, pose: &BodyPose) -> Result<(), PerceiveError> {
        self.history.admit(frame.stamp_ns, pose)?;
        let cfg = self.image.config().clone();
        FrameInputs::build(&cfg, &self.grid, frame, pose, &mut self.inputs)?;
        if self.single_frame {
            self.inputs.occupancy.fill(0.0);
        }
        let (depth, context) = (&mut self.depth_logits, &mut self.context);
        self.image.run_into(&[&self.inputs.image], |i, data| {
            let dst = if i == 0 { &mut *depth } else { &mut *context };
            dst.clear();
            dst.extend_from_slice(data);
        })?;
        let [fx, fy, cx, cy] = self.inputs.intrinsics.map(f64::from);
        let e = pose.ego_from_camera(&frame.base_from_camera);
        splat(
            &cfg.frustum(),
            &self.grid,
            &self.depth_logits,
            &self.context,
            &Intrinsics { fx, fy, cx, cy },
            &e,
            &mut self.splat_scratch,
            &mut self.voxels,
        );
        let mut features = Vec::new();
        self.compress
            .run_into(&[&self.voxels, &self.inputs.occupancy], |_, data| {
                features = data.to_vec();
            })?;
        self.history
            .push(frame.stamp_ns, *pose, CachedFrame { features })?;
        if self.spacing_ns > 0 {
            let span = self.config().frames as u64 * self.spacing_ns;
            self.history
                .drop_before(frame.stamp_ns.saturating_sub(span));
        }
        Ok(())
    }

    /// The μ/ν map in the newest frame's ego frame from the cached frames. With fewer than T
    /// frames so far, the oldest is repeated in front (a robot that stood still).
    pub fn map(&mut self) -> Result<BevMap, PerceiveError> {
        let t = self.config().frames;
        if self.history.is_empty() {
            return Err(PerceiveError::NoFrames);
        }
        let stamps: Vec<u64> = self.history.iter().map(|(s, _, _)| s).collect();
        let picked = if self.single_frame {
            vec![stamps.len() - 1; t]
        } else {
            select_spaced(&stamps, t, self.spacing_ns)
        };
        let frames: Vec<(&BodyPose, &CachedFrame)> =
            self.history.iter().map(|(_, p, f)| (p, f)).collect();
        let poses: Vec<_> = picked
            .iter()
            .map(|&i| frames[i].0.world_from_body)
            .collect();
        let rel = ego_from_frames(&poses);
        let per = frames[0].1.features.len();
        self.stacked.clear();
        self.stacked.reserve(t * per);
        let mut ego_from_frame = Vec::with_capacity(t * 3);
        for (&i, r) in picked.iter().zip(&rel) {
            self.stacked.extend_from_slice(&frames[i].1.features);
            ego_from_frame.extend([r.x_m as f32, r.y_m as f32, r.yaw_rad as f32]);
        }
        let cells = self.map_grid.cells();
        let (mut mu, mut nu) = (Vec::new(), Vec::new());
        self.fusion
            .run_into(&[&self.stacked, &ego_from_frame], |_, data| {
                mu = data[..cells].to_vec();
                nu = data[cells..2 * cells].to_vec();
            })?;
        if let Some(bad) = mu.iter().chain(&nu).find(|v| !v.is_finite()) {
            return Err(PerceiveError::Onnx {
                reason: format!("the network returned a non-finite value ({bad})"),
            });
        }
        BevMap::from_channels(self.map_grid, mu, nu).map_err(PerceiveError::Map)
    }

    /// One map update: [`Self::push`] then [`Self::map`].
    pub fn update(&mut self, frame: &RgbdFrame, pose: &BodyPose) -> Result<BevMap, PerceiveError> {
        self.push(frame, pose)?;
        self.map()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Pose2;
    use crate::perceive::camera::forward_camera;
    use crate::perceive::fake_backend::{FakeBackend, config, file};

    fn learned(backend: &FakeBackend) -> Learned {
        let cfg = config();
        let (image, compress, fusion) = (
            file(Part::Image, &cfg),
            file(Part::Compress, &cfg),
            file(Part::Fusion, &cfg),
        );
        let models = LearnedModels {
            image: &image,
            compress: &compress,
            fusion: &fusion,
        };
        Learned::new(backend, models, 1).unwrap()
    }

    fn frame(stamp_ns: u64, w: usize, h: usize) -> RgbdFrame {
        // A wall 3 m ahead across the lower half of the image, floor-less above it.
        let depth: Vec<f32> = (0..w * h)
            .map(|i| if i / w > h / 2 { 3.0 } else { 0.0 })
            .collect();
        RgbdFrame {
            stamp_ns,
            rgb: (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect(),
            depth: DepthImage::new(w, h, depth).unwrap(),
            intrinsics: Intrinsics {
                fx: w as f64 / 2.0,
                fy: w as f64 / 2.0,
                cx: (w as f64 - 1.0) / 2.0,
                cy: (h as f64 - 1.0) / 2.0,
            },
            base_from_camera: forward_camera([0.1, 0.0, 0.5]),
        }
    }

    fn at(x_m: f64) -> BodyPose {
        BodyPose {
            world_from_body: Pose2::new(x_m, 0.0, 0.0),
            ..BodyPose::default()
        }
    }

    #[test]
    fn each_frame_is_encoded_once_and_the_last_t_are_fused() {
        let backend = FakeBackend::new();
        let mut l = learned(&backend);
        assert_eq!(l.map().unwrap_err(), PerceiveError::NoFrames);
        assert_eq!(l.weights(), "fake weights");
        let per = 2 * 10 * 10;
        // The fake's features of the k-th frame are all k; fewer than T frames repeat the
        // oldest in front.
        let want = [[1, 1, 1], [1, 1, 2], [1, 2, 3], [2, 3, 4], [3, 4, 5]];
        for (k, w) in want.iter().enumerate() {
            // The camera gives twice the model's resolution; the box filter halves it.
            let m = l
                .update(&frame(1_000 + k as u64, 64, 32), &at(k as f64))
                .unwrap();
            assert_eq!(m.grid(), &l.bev_grid());
            assert!(m.mu().iter().all(|v| (v - 0.25).abs() < 1e-6));
            assert!(m.nu().iter().all(|v| (v - 0.75).abs() < 1e-6));
            assert_eq!(l.cached_frames(), (k + 1).min(3));
            assert_eq!(l.newest().map(|(s, _)| s), Some(1_000 + k as u64));
            let shared = backend.shared();
            assert_eq!(shared.compressed, k + 1, "one compression per frame");
            let (features, poses) = shared.fusion_inputs.last().unwrap();
            assert_eq!(features.len(), 3 * per);
            let got: Vec<usize> = features.chunks(per).map(|c| c[0] as usize).collect();
            assert_eq!(got, w, "update {k}");
            assert!(
                features
                    .chunks(per)
                    .all(|c| c.iter().all(|v| (v - c[0]).abs() < 1e-6))
            );
            // Each frame's pose in the newest ego frame: 1 m apart on x, the newest at 0.
            let xs: Vec<f32> = poses.chunks(3).map(|p| p[0]).collect();
            let oldest = w[0] as f32 - w[2] as f32;
            assert_eq!(xs, [oldest, w[1] as f32 - w[2] as f32, 0.0]);
        }
        // A second map of the same frames encodes nothing again.
        l.map().unwrap();
        assert_eq!(backend.shared().compressed, 5);
        l.reset();
        assert_eq!(l.cached_frames(), 0);
        assert_eq!(l.map().unwrap_err(), PerceiveError::NoFrames);
    }

    #[test]
    fn bad_frames_are_refused_and_change_nothing() {
        let backend = FakeBackend::new();
        let mut l = learned(&backend);
        for k in 0..3 {
            l.update(&frame(1_000 + k, 64, 32), &at(k as f64)).unwrap();
        }
        let e = l.push(&frame(5, 64, 32), &BodyPose::default()).unwrap_err();
        assert!(matches!(e, PerceiveError::OutOfOrder { .. }), "{e}");
        let nan = BodyPose {
            pitch_rad: f64::NAN,
            ..BodyPose::default()
        };
        let e = l.push(&frame(9_999, 64, 32), &nan).unwrap_err();
        assert!(matches!(e, PerceiveError::NonFinitePose { .. }), "{e}");
        let mut bad = frame(10_000, 64, 32);
        bad.rgb.pop();
        assert!(matches!(
            l.push(&bad, &BodyPose::default()),
            Err(PerceiveError::ImageSize { .. })
        ));
        assert_eq!(l.cached_frames(), 3);
        assert_eq!(backend.shared().compressed, 3);
        assert_eq!(l.newest().map(|(s, _)| s), Some(1_002));
    }

    #[test]
    fn a_network_that_returns_nan_gives_no_map() {
        let backend = FakeBackend::new();
        let mut l = learned(&backend);
        backend.shared().mu = f32::NAN;
        let e = l.update(&frame(1, 64, 32), &at(0.0)).unwrap_err();
        assert!(matches!(e, PerceiveError::Onnx { .. }), "{e}");
        assert!(e.to_string().contains("non-finite value"), "{e}");
    }

    #[test]
    fn parts_of_different_configs_are_refused() {
        let backend = FakeBackend::new();
        let cfg = config();
        let mut other = cfg.clone();
        other.name = "other".into();
        let (image, compress, fusion) = (
            file(Part::Image, &cfg),
            file(Part::Compress, &cfg),
            file(Part::Fusion, &other),
        );
        let models = LearnedModels {
            image: &image,
            compress: &compress,
            fusion: &fusion,
        };
        let e = Learned::new(&backend, models, 1).unwrap_err();
        assert!(
            e.to_string()
                .contains("the image model is config \"fake\" and the fusion model \"other\""),
            "{e}"
        );
        // Files in the wrong slots: the contract check refuses them.
        let swapped = LearnedModels {
            image: &compress,
            compress: &image,
            fusion: &fusion,
        };
        let e = Learned::new(&backend, swapped, 1).unwrap_err();
        assert!(matches!(e, PerceiveError::Contract { .. }), "{e}");
    }

    #[test]
    fn spaced_frames_come_from_a_longer_cache() {
        let backend = FakeBackend::new();
        let mut l = learned(&backend);
        l.set_frame_spacing_ns(500);
        // Frames 200 ns apart: the cache holds the last T·500 ns of them.
        for k in 0..12 {
            let m = l
                .update(&frame(200 * k, 64, 32), &at(0.1 * k as f64))
                .unwrap();
            assert!(m.mu().iter().all(|v| (0.0..=1.0).contains(v)));
        }
        assert_eq!(l.cached_frames(), (3 * 500 / 200) + 1);
        // The last update (at 2200 ns) fused the frames at 1200, 1800 and 2200 ns: the 7th, 10th
        // and 12th, the newest at or before each step of 500 ns back plus a quarter of it.
        let shared = backend.shared();
        let (features, _) = shared.fusion_inputs.last().unwrap();
        let got: Vec<f32> = features.chunks(2 * 10 * 10).map(|c| c[0]).collect();
        assert_eq!(got, [7.0, 10.0, 12.0]);
    }
}
