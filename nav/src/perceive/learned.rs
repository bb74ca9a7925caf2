//! The learned perception mode: the WayFASTER network through ONNX Runtime (`ort`, loaded at
//! run time from `libonnxruntime.so`).
//!
//! A map update runs the per-frame model on the newest frame only (its features are cached in
//! that frame's own ego frame) and then the fusion model over the last T cached frames with
//! their poses relative to the newest ego frame. See `models/CONTRACT.md`.

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{TensorRef, ValueType};

use super::PerceiveError;
use super::camera::{DepthImage, Intrinsics, Rigid3, rigid_to_rows};
use super::frames::{BodyPose, FrameHistory, ego_from_frames, select_spaced};
use super::splat::{FrustumSpec, SplatScratch, splat};
use super::voxels::{VoxelGrid, occupancy_voxels};
use crate::map::{BevGrid, BevMap, GridSpec};

/// The fix for a missing ONNX Runtime library, quoted in every such error.
pub const ORT_FIX: &str = "run `source scripts/setup.sh` (it installs onnxruntime==1.32.0 into the venv and exports ORT_DYLIB_PATH), or set ORT_DYLIB_PATH to a libonnxruntime.so ≥ 1.31";

/// The network's configuration, read from the `wayfaster_config` metadata of every model file.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NetConfig {
    pub name: String,
    pub image_width_px: usize,
    pub image_height_px: usize,
    pub frames: usize,
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
    pub xy_cell_m: f64,
    pub z_min_m: f64,
    pub z_max_m: f64,
    pub z_cell_m: f64,
    pub depth_min_m: f64,
    pub depth_cell_m: f64,
    pub depth_bins: usize,
    pub context_channels: usize,
    pub bev_channels: usize,
    pub map_cell_m: f64,
}

impl NetConfig {
    /// The voxel grid, checked.
    pub fn voxel_grid(&self) -> Result<VoxelGrid, PerceiveError> {
        let axis = |min, max, cell| {
            GridSpec::new(min, max, cell).map_err(|e| PerceiveError::Contract {
                reason: format!("config {}: {e}", self.name),
            })
        };
        Ok(VoxelGrid {
            x: axis(self.x_min_m, self.x_max_m, self.xy_cell_m)?,
            y: axis(self.y_min_m, self.y_max_m, self.xy_cell_m)?,
            z: axis(self.z_min_m, self.z_max_m, self.z_cell_m)?,
        })
    }

    /// The output map's grid: the voxel grid's x/y extent at `map_cell_m`.
    pub fn map_grid(&self) -> Result<BevGrid, PerceiveError> {
        let axis = |min, max| {
            GridSpec::new(min, max, self.map_cell_m).map_err(|e| PerceiveError::Contract {
                reason: format!("config {} map grid: {e}", self.name),
            })
        };
        Ok(BevGrid {
            x: axis(self.x_min_m, self.x_max_m)?,
            y: axis(self.y_min_m, self.y_max_m)?,
        })
    }

    /// The frustum the image part produces.
    pub fn frustum(&self) -> FrustumSpec {
        let (wf, hf) = self.feature_size_px();
        FrustumSpec {
            image_width_px: self.image_width_px,
            image_height_px: self.image_height_px,
            feature_width_px: wf,
            feature_height_px: hf,
            depth_min_m: self.depth_min_m,
            depth_cell_m: self.depth_cell_m,
            depth_bins: self.depth_bins,
        }
    }

    /// Feature-map size at stride 8 (what the ResNet trunk gives): `ceil(ceil(ceil(n/2)/2)/2)`.
    pub fn feature_size_px(&self) -> (usize, usize) {
        let s8 = |n: usize| n.div_ceil(2).div_ceil(2).div_ceil(2);
        (s8(self.image_width_px), s8(self.image_height_px))
    }
}

/// `ORT_DYLIB_PATH`, or an error that says how to set it.
pub fn dylib_path_from_env() -> Result<PathBuf, PerceiveError> {
    match std::env::var_os("ORT_DYLIB_PATH") {
        Some(p) if !p.is_empty() => Ok(PathBuf::from(p)),
        _ => Err(PerceiveError::Runtime {
            reason: format!("ORT_DYLIB_PATH is not set; {ORT_FIX}"),
        }),
    }
}

/// A loaded ONNX Runtime: the library and one environment for every session.
#[derive(Debug)]
pub struct OrtRuntime {
    env: ort::environment::Environment,
    version: String,
}

impl OrtRuntime {
    /// Loads ONNX Runtime from a `libonnxruntime.so` (checked first: `ort` would panic).
    pub fn load(dylib: &Path) -> Result<Self, PerceiveError> {
        if !dylib.is_file() {
            return Err(PerceiveError::Runtime {
                reason: format!(
                    "ONNX Runtime library {} does not exist; {ORT_FIX}",
                    dylib.display()
                ),
            });
        }
        let builder = ort::init_from(dylib).map_err(|e| PerceiveError::Runtime {
            reason: format!("loading {}: {e}; {ORT_FIX}", dylib.display()),
        })?;
        let env = builder
            .with_name("wayfaster")
            .build()
            .map_err(ort_err("environment"))?;
        // The wheel's library is named libonnxruntime.so.<version>; the build string may not say.
        let file = dylib
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        let version = file
            .strip_prefix("libonnxruntime.so.")
            .filter(|v| v.starts_with(|c: char| c.is_ascii_digit()))
            .map_or_else(|| ort::info().to_string(), str::to_string);
        Ok(Self { env, version })
    }

    /// Loads ONNX Runtime from `ORT_DYLIB_PATH`.
    pub fn from_env() -> Result<Self, PerceiveError> {
        Self::load(&dylib_path_from_env()?)
    }

    /// The ONNX Runtime version (e.g. `1.32.0`).
    pub fn version(&self) -> &str {
        &self.version
    }
}

fn ort_err<E: std::fmt::Display>(what: &'static str) -> impl Fn(E) -> PerceiveError {
    move |e| PerceiveError::Onnx {
        reason: format!("{what}: {e}"),
    }
}

/// One tensor of the contract: a name and a static shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    pub name: &'static str,
    pub shape: Vec<i64>,
}

fn spec(name: &'static str, shape: &[usize]) -> TensorSpec {
    TensorSpec {
        name,
        shape: shape.iter().map(|&d| d as i64).collect(),
    }
}

/// Which model file a session holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// image → depth logits and context.
    Image,
    /// context voxels ⊕ occupancy → frame features.
    Compress,
    /// image, occupancy, camera → frame features (image + splat + compress in one graph).
    Frame,
    /// T frames' features and poses → μ/ν.
    Fusion,
    /// The whole network over a sequence.
    Full,
}

impl Part {
    pub fn name(self) -> &'static str {
        match self {
            Part::Image => "image",
            Part::Compress => "compress",
            Part::Frame => "frame",
            Part::Fusion => "fusion",
            Part::Full => "full",
        }
    }

    /// The contract's inputs and outputs of this part for a config.
    pub fn contract(
        self,
        c: &NetConfig,
    ) -> Result<(Vec<TensorSpec>, Vec<TensorSpec>), PerceiveError> {
        let g = c.voxel_grid()?;
        let (nx, ny, nz) = (g.nx(), g.ny(), g.nz());
        let (w, h) = (c.image_width_px, c.image_height_px);
        let (wf, hf) = c.feature_size_px();
        let (t, cb, d) = (c.frames, c.bev_channels, c.depth_bins);
        let m = c.map_grid()?;
        let (mx, my) = (m.nx(), m.ny());
        Ok(match self {
            Part::Image => (
                vec![spec("image", &[1, 3, h, w])],
                vec![
                    spec("depth_logits", &[1, d, hf, wf]),
                    spec("context", &[1, c.context_channels, hf, wf]),
                ],
            ),
            Part::Compress => (
                vec![
                    spec("voxels", &[1, c.context_channels * nz, ny, nx]),
                    spec("occupancy", &[1, nz, ny, nx]),
                ],
                vec![spec("frame_features", &[1, cb, ny, nx])],
            ),
            Part::Frame => (
                vec![
                    spec("image", &[1, 3, h, w]),
                    spec("occupancy", &[1, nz, ny, nx]),
                    spec("intrinsics", &[1, 4]),
                    spec("ego_from_camera", &[1, 4, 4]),
                ],
                vec![
                    spec("frame_features", &[1, cb, ny, nx]),
                    spec("depth_logits", &[1, d, hf, wf]),
                ],
            ),
            Part::Fusion => (
                vec![
                    spec("frame_features", &[1, t, cb, ny, nx]),
                    spec("ego_from_frame", &[1, t, 3]),
                ],
                vec![spec("mu_nu", &[1, 2, my, mx])],
            ),
            Part::Full => (
                vec![
                    spec("images", &[1, t, 3, h, w]),
                    spec("occupancy", &[1, t, nz, ny, nx]),
                    spec("intrinsics", &[1, t, 4]),
                    spec("ego_from_camera", &[1, t, 4, 4]),
                    spec("ego_from_frame", &[1, t, 3]),
                ],
                vec![
                    spec("mu_nu", &[1, 2, my, mx]),
                    spec("depth_logits", &[1, t, d, hf, wf]),
                ],
            ),
        })
    }
}

/// One model file loaded and checked against the contract.
#[derive(Debug)]
pub struct OnnxModel {
    session: Session,
    config: NetConfig,
    part: Part,
    inputs: Vec<TensorSpec>,
    outputs: Vec<TensorSpec>,
    weights: String,
}

impl OnnxModel {
    /// Loads a model from its bytes with `threads` intra-op threads, reads its config from the
    /// metadata and refuses it unless its inputs and outputs are the contract's.
    pub fn load(
        rt: &OrtRuntime,
        bytes: &[u8],
        part: Part,
        threads: usize,
    ) -> Result<Self, PerceiveError> {
        let mut builder = Session::builder(&rt.env).map_err(ort_err("session builder"))?;
        builder = builder
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(ort_err("optimization level"))?
            .with_intra_threads(threads.max(1))
            .map_err(ort_err("intra threads"))?
            .with_inter_threads(1)
            .map_err(ort_err("inter threads"))?
            // Spinning workers starve each other on a busy 2-core machine (measured: 2 threads
            // were 3.8× slower than 1 at load 10 with spinning on).
            .with_intra_op_spinning(false)
            .map_err(ort_err("intra-op spinning"))?;
        let session = builder
            .commit_from_memory(bytes)
            .map_err(ort_err("loading the model"))?;
        let meta = session.metadata().map_err(ort_err("metadata"))?;
        let json = meta.custom("wayfaster_config").ok_or_else(|| PerceiveError::Contract {
            reason: "the model has no `wayfaster_config` metadata; export it with `python -m wayfaster_train.export`".into(),
        })?;
        let weights = meta
            .custom("wayfaster_weights")
            .unwrap_or_else(|| "unknown".into());
        let file_part = meta.custom("wayfaster_part").unwrap_or_default();
        drop(meta);
        if file_part != part.name() {
            return Err(PerceiveError::Contract {
                reason: format!(
                    "expected the {} model, the file says it is {file_part:?}",
                    part.name()
                ),
            });
        }
        let config: NetConfig =
            serde_json::from_str(&json).map_err(|e| PerceiveError::Contract {
                reason: format!("`wayfaster_config` metadata: {e}"),
            })?;
        let (inputs, outputs) = part.contract(&config)?;
        check_outlets("input", session.inputs(), &inputs)?;
        check_outlets("output", session.outputs(), &outputs)?;
        Ok(Self {
            session,
            config,
            part,
            inputs,
            outputs,
            weights,
        })
    }

    pub fn config(&self) -> &NetConfig {
        &self.config
    }

    pub fn part(&self) -> Part {
        self.part
    }

    /// Where the weights came from (the export's `wayfaster_weights` metadata).
    pub fn weights(&self) -> &str {
        &self.weights
    }

    pub fn inputs(&self) -> &[TensorSpec] {
        &self.inputs
    }

    pub fn outputs(&self) -> &[TensorSpec] {
        &self.outputs
    }

    /// Runs the model on inputs in contract order and returns the outputs in contract order.
    pub fn run(&mut self, inputs: &[&[f32]]) -> Result<Vec<Vec<f32>>, PerceiveError> {
        let mut outs = Vec::with_capacity(self.outputs.len());
        self.run_into(inputs, |_, data| outs.push(data.to_vec()))?;
        Ok(outs)
    }

    /// Runs the model and hands each output (index, data) to `sink`, without copying.
    pub fn run_into(
        &mut self,
        inputs: &[&[f32]],
        mut sink: impl FnMut(usize, &[f32]),
    ) -> Result<(), PerceiveError> {
        if inputs.len() != self.inputs.len() {
            return Err(PerceiveError::Contract {
                reason: format!(
                    "{} model takes {} inputs, got {}",
                    self.part.name(),
                    self.inputs.len(),
                    inputs.len()
                ),
            });
        }
        let mut feeds = Vec::with_capacity(inputs.len());
        for (s, data) in self.inputs.iter().zip(inputs) {
            let want: i64 = s.shape.iter().product();
            if data.len() as i64 != want {
                return Err(PerceiveError::Contract {
                    reason: format!(
                        "input {} has {} values, its shape {:?} needs {want}",
                        s.name,
                        data.len(),
                        s.shape
                    ),
                });
            }
            let t = TensorRef::from_array_view((s.shape.clone(), *data))
                .map_err(ort_err("input tensor"))?;
            feeds.push((s.name, t));
        }
        let outs = self.session.run(feeds).map_err(ort_err("inference"))?;
        for (i, s) in self.outputs.iter().enumerate() {
            let v = outs.get(s.name).ok_or_else(|| PerceiveError::Onnx {
                reason: format!("output {} missing", s.name),
            })?;
            let (_, data) = v
                .try_extract_tensor::<f32>()
                .map_err(ort_err("output tensor"))?;
            sink(i, data);
        }
        Ok(())
    }
}

fn check_outlets(
    kind: &str,
    got: &[ort::value::Outlet],
    want: &[TensorSpec],
) -> Result<(), PerceiveError> {
    let names: Vec<&str> = got.iter().map(|o| o.name()).collect();
    let want_names: Vec<&str> = want.iter().map(|s| s.name).collect();
    if names.len() < want.len() || names[..want.len()] != want_names[..] {
        return Err(PerceiveError::Contract {
            reason: format!("model {kind}s are {names:?}, the contract says {want_names:?}"),
        });
    }
    for (o, s) in got.iter().zip(want) {
        match o.dtype() {
            ValueType::Tensor { ty, shape, .. } => {
                if *ty != ort::value::TensorElementType::Float32 {
                    return Err(PerceiveError::Contract {
                        reason: format!("{kind} {} is {ty:?}, the contract says float32", s.name),
                    });
                }
                if shape[..] != s.shape[..] {
                    return Err(PerceiveError::Contract {
                        reason: format!(
                            "{kind} {} has shape {:?}, the contract says {:?}",
                            s.name,
                            &shape[..],
                            s.shape
                        ),
                    });
                }
            }
            other => {
                return Err(PerceiveError::Contract {
                    reason: format!("{kind} {} is {other:?}, not a tensor", s.name),
                });
            }
        }
    }
    Ok(())
}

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
    image: OnnxModel,
    compress: OnnxModel,
    fusion: OnnxModel,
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
    /// Loads the three parts and refuses them unless they follow the contract and share one
    /// config.
    pub fn new(
        rt: &OrtRuntime,
        models: LearnedModels<'_>,
        threads: usize,
    ) -> Result<Self, PerceiveError> {
        let image = OnnxModel::load(rt, models.image, Part::Image, threads)?;
        let compress = OnnxModel::load(rt, models.compress, Part::Compress, threads)?;
        let fusion = OnnxModel::load(rt, models.fusion, Part::Fusion, threads)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Pose2;
    use crate::perceive::camera::{forward_camera, rigid_from_rows};
    use std::sync::OnceLock;

    const FRAME: &[u8] = include_bytes!("../../../models/fixtures/tiny/tiny.frame.onnx");
    const IMAGE: &[u8] = include_bytes!("../../../models/fixtures/tiny/tiny.image.onnx");
    const COMPRESS: &[u8] = include_bytes!("../../../models/fixtures/tiny/tiny.compress.onnx");
    const MODELS: LearnedModels<'static> = LearnedModels {
        image: IMAGE,
        compress: COMPRESS,
        fusion: FUSION,
    };
    const FUSION: &[u8] = include_bytes!("../../../models/fixtures/tiny/tiny.fusion.onnx");
    const FULL: &[u8] = include_bytes!("../../../models/fixtures/tiny/tiny.onnx");
    const TOL: f32 = 1e-4;

    fn runtime() -> &'static OrtRuntime {
        static RT: OnceLock<OrtRuntime> = OnceLock::new();
        RT.get_or_init(|| match OrtRuntime::from_env() {
            Ok(rt) => rt,
            Err(e) => panic!("this test needs ONNX Runtime: {e}"),
        })
    }

    fn fixture(name: &str) -> Vec<f32> {
        let path = format!(
            "{}/../models/fixtures/tiny/{name}.bin",
            env!("CARGO_MANIFEST_DIR")
        );
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }

    /// The largest absolute difference, asserted within the parity tolerance.
    fn check(what: &str, got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        let err = got
            .iter()
            .zip(want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0_f32, f32::max);
        assert!(err <= TOL, "{what}: ort differs from PyTorch by {err:e}");
    }

    #[test]
    fn ort_matches_pytorch_on_the_fixture() {
        let rt = runtime();
        let mut full = OnnxModel::load(rt, FULL, Part::Full, 1).unwrap();
        let keys = [
            "images",
            "occupancy",
            "intrinsics",
            "ego_from_camera",
            "ego_from_frame",
        ];
        let inputs: Vec<Vec<f32>> = keys.iter().map(|k| fixture(k)).collect();
        let refs: Vec<&[f32]> = inputs.iter().map(Vec::as_slice).collect();
        let out = full.run(&refs).unwrap();
        check("full mu_nu", &out[0], &fixture("mu_nu"));
        check("full depth_logits", &out[1], &fixture("depth_logits"));

        // The two parts: each frame through the frame model, then the fusion model.
        let mut frame = OnnxModel::load(rt, FRAME, Part::Frame, 1).unwrap();
        let mut fusion = OnnxModel::load(rt, FUSION, Part::Fusion, 1).unwrap();
        let t = frame.config().frames;
        let mut feats = Vec::new();
        for i in 0..t {
            let per: Vec<&[f32]> = inputs[..4]
                .iter()
                .map(|x| {
                    let n = x.len() / t;
                    &x[i * n..(i + 1) * n]
                })
                .collect();
            feats.extend(frame.run(&per).unwrap().swap_remove(0));
        }
        check("frame_features", &feats, &fixture("frame_features"));

        // The image part, the Rust splat and the compression part, frame by frame.
        let mut image = OnnxModel::load(rt, IMAGE, Part::Image, 1).unwrap();
        let mut compress = OnnxModel::load(rt, COMPRESS, Part::Compress, 1).unwrap();
        let cfg = image.config().clone();
        let grid = cfg.voxel_grid().unwrap();
        let (want_ctx, want_vox) = (fixture("context"), fixture("voxels"));
        let mut scratch = SplatScratch::default();
        let (mut ctx_all, mut vox_all, mut feats2) = (vec![], vec![], vec![]);
        for i in 0..t {
            let slice = |x: &Vec<f32>| {
                let n = x.len() / t;
                x[i * n..(i + 1) * n].to_vec()
            };
            let (img, occ, k, e) = (
                slice(&inputs[0]),
                slice(&inputs[1]),
                slice(&inputs[2]),
                slice(&inputs[3]),
            );
            let out = image.run(&[&img]).unwrap();
            let k = Intrinsics {
                fx: k[0].into(),
                fy: k[1].into(),
                cx: k[2].into(),
                cy: k[3].into(),
            };
            let mut m = [[0.0; 4]; 4];
            for (j, v) in e.iter().enumerate() {
                m[j / 4][j % 4] = f64::from(*v);
            }
            let e = rigid_from_rows(&m).unwrap();
            let mut vox = vec![];
            splat(
                &cfg.frustum(),
                &grid,
                &out[0],
                &out[1],
                &k,
                &e,
                &mut scratch,
                &mut vox,
            );
            feats2.extend(compress.run(&[&vox, &occ]).unwrap().swap_remove(0));
            ctx_all.extend_from_slice(&out[1]);
            vox_all.extend(vox);
        }
        check("context", &ctx_all, &want_ctx);
        assert!(want_vox.iter().filter(|v| v.abs() > 1e-3).count() > want_vox.len() / 20);
        check("rust splat voxels", &vox_all, &want_vox);
        check(
            "frame_features via the rust splat",
            &feats2,
            &fixture("frame_features"),
        );
        let out = fusion.run(&[&feats, &inputs[4]]).unwrap();
        check("fusion mu_nu", &out[0], &fixture("mu_nu"));
    }

    #[test]
    fn mismatched_models_are_refused_with_a_reason() {
        let rt = runtime();
        let e = OnnxModel::load(rt, FRAME, Part::Fusion, 1).unwrap_err();
        assert!(e.to_string().contains("expected the fusion model"), "{e}");
        let swapped = LearnedModels {
            image: COMPRESS,
            compress: IMAGE,
            fusion: FUSION,
        };
        let e = Learned::new(rt, swapped, 1).unwrap_err();
        assert!(matches!(e, PerceiveError::Contract { .. }), "{e}");
        let e = OnnxModel::load(rt, b"not a model", Part::Frame, 1).unwrap_err();
        assert!(matches!(e, PerceiveError::Onnx { .. }), "{e}");
        let e = OrtRuntime::load(Path::new("/nonexistent/libonnxruntime.so")).unwrap_err();
        assert!(e.to_string().contains("scripts/setup.sh"), "{e}");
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

    #[test]
    fn learned_updates_cache_frames_and_refuse_bad_ones() {
        let mut l = Learned::new(runtime(), MODELS, 1).unwrap();
        assert_eq!(l.map().unwrap_err(), PerceiveError::NoFrames);
        let t = l.config().frames;
        for k in 0..t + 2 {
            let pose = BodyPose {
                world_from_body: Pose2::new(0.3 * k as f64, 0.0, 0.1 * k as f64),
                ..BodyPose::default()
            };
            // The camera gives twice the model's resolution; the box filter halves it.
            let m = l.update(&frame(1_000 + k as u64, 128, 72), &pose).unwrap();
            assert_eq!(m.grid(), &l.bev_grid());
            assert!(m.mu().iter().chain(m.nu()).all(|v| (0.0..=1.0).contains(v)));
            assert_eq!(l.cached_frames(), (k + 1).min(t));
        }
        let e = l
            .push(&frame(5, 128, 72), &BodyPose::default())
            .unwrap_err();
        assert!(matches!(e, PerceiveError::OutOfOrder { .. }), "{e}");
        let nan = BodyPose {
            pitch_rad: f64::NAN,
            ..BodyPose::default()
        };
        let e = l.push(&frame(9_999, 128, 72), &nan).unwrap_err();
        assert!(matches!(e, PerceiveError::NonFinitePose { .. }), "{e}");
        assert_eq!(l.cached_frames(), t);
        let mut bad = frame(10_000, 128, 72);
        bad.rgb.pop();
        assert!(matches!(
            l.push(&bad, &BodyPose::default()),
            Err(PerceiveError::ImageSize { .. })
        ));
    }

    #[test]
    fn spaced_frames_come_from_a_longer_cache() {
        let mut l = Learned::new(runtime(), MODELS, 1).unwrap();
        l.set_frame_spacing_ns(500);
        let t = l.config().frames;
        // Frames 200 ns apart: the cache holds the last T·500 ns of them.
        for k in 0..4 * t as u64 {
            let pose = BodyPose {
                world_from_body: Pose2::new(0.1 * k as f64, 0.0, 0.0),
                ..BodyPose::default()
            };
            let m = l.update(&frame(200 * k, 128, 72), &pose).unwrap();
            assert!(m.mu().iter().all(|v| (0.0..=1.0).contains(v)));
            assert_eq!(l.newest().map(|(s, _)| s), Some(200 * k));
        }
        assert_eq!(l.cached_frames(), (t * 500 / 200) + 1);
    }

    #[test]
    fn a_missing_dylib_path_says_how_to_fix_it() {
        let e = PerceiveError::Runtime {
            reason: format!("ORT_DYLIB_PATH is not set; {ORT_FIX}"),
        };
        assert!(e.to_string().contains("source scripts/setup.sh"), "{e}");
    }
}
