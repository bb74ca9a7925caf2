//! The learned perception mode: the WayFASTER network through an inference backend (the
//! [`network`](super::network) traits; ONNX Runtime in the server), with every step between the
//! model files' runs in Rust.
//!
//! A map update runs the per-frame model on the newest frame only (its features are cached in
//! that frame's own ego frame) and then the fusion model over the last T cached frames with
//! their poses relative to the newest ego frame. See `models/CONTRACT.md`.

use super::PerceiveError;
use super::camera::{DepthImage, Intrinsics, Rigid3};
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
        for (i, v) in e.to_matrix4().iter().flatten().enumerate() {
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
        })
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
        let picked = select_spaced(&stamps, t, self.spacing_ns);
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

