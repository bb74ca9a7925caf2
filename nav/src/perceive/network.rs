//! The network of the learned mode as data, and the traits an inference backend implements.
//!
//! Everything here is pure: the network's config, the contract every model file must follow
//! (`models/CONTRACT.md`), checked against what a backend reads of a loaded file (its custom
//! metadata and its declared inputs and outputs), and the checks of every input before a run.
//! The backend (ONNX Runtime, in the `wayfaster-onnx` crate) only loads a file's bytes,
//! describes what it loaded and runs it on plain `f32` tensors.

use std::collections::BTreeMap;

use super::PerceiveError;
use super::splat::FrustumSpec;
use super::voxels::VoxelGrid;
use crate::map::{BevGrid, GridSpec};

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

/// The custom metadata key of the network's config (JSON of [`NetConfig`]).
pub const CONFIG_KEY: &str = "wayfaster_config";
/// The custom metadata key that says where the weights came from.
pub const WEIGHTS_KEY: &str = "wayfaster_weights";
/// The custom metadata key that names the file's [`Part`].
pub const PART_KEY: &str = "wayfaster_part";
/// Every custom metadata key the contract reads; a backend reads these of each file.
pub const METADATA_KEYS: [&str; 3] = [CONFIG_KEY, WEIGHTS_KEY, PART_KEY];

/// An element type as a model file declares it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ElementType {
    Float32,
    /// Any other type, named as the backend names it (e.g. `Float64`).
    Other(String),
}

/// What a model file declares one of its inputs or outputs to be.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ValueInfo {
    /// A tensor; a dimension the file leaves open is negative.
    Tensor {
        element: ElementType,
        shape: Vec<i64>,
    },
    /// Anything else (a sequence, a map), described by the backend.
    Other(String),
}

/// One declared input or output of a model file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outlet {
    pub name: String,
    pub value: ValueInfo,
}

impl Outlet {
    /// A float32 tensor of a static shape, as the contract wants them.
    pub fn float32(name: &str, shape: &[i64]) -> Self {
        Self {
            name: name.to_string(),
            value: ValueInfo::Tensor {
                element: ElementType::Float32,
                shape: shape.to_vec(),
            },
        }
    }
}

/// What a backend read of a loaded model file: its custom metadata among [`METADATA_KEYS`]
/// (the keys the file has) and its inputs and outputs in the file's order.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ModelDescription {
    pub metadata: BTreeMap<String, String>,
    pub inputs: Vec<Outlet>,
    pub outputs: Vec<Outlet>,
}

/// One input of a run: its name, its shape and its values (row-major, as many as the shape
/// holds).
#[derive(Debug, Clone, Copy)]
pub struct TensorIn<'a> {
    pub name: &'a str,
    pub shape: &'a [i64],
    pub data: &'a [f32],
}

/// One model file loaded by an inference backend.
pub trait InferenceSession: Send + std::fmt::Debug {
    /// What the file declares: its custom metadata and its inputs and outputs.
    fn describe(&self) -> Result<ModelDescription, PerceiveError>;

    /// Runs the model on `inputs` (in contract order, each checked against its spec) and hands
    /// each output named in `outputs`, in that order, to `sink` as (index, values).
    fn run(
        &mut self,
        inputs: &[TensorIn<'_>],
        outputs: &[TensorSpec],
        sink: &mut dyn FnMut(usize, &[f32]),
    ) -> Result<(), PerceiveError>;
}

/// Something that loads model files: ONNX Runtime in the server, a fake in tests.
pub trait InferenceBackend {
    /// Loads a model file from its bytes; one run may use up to `threads` threads.
    fn load_model(
        &self,
        bytes: &[u8],
        threads: usize,
    ) -> Result<Box<dyn InferenceSession>, PerceiveError>;
}

/// One model file loaded through a backend and checked against the contract.
#[derive(Debug)]
pub struct NetModel {
    session: Box<dyn InferenceSession>,
    config: NetConfig,
    part: Part,
    inputs: Vec<TensorSpec>,
    outputs: Vec<TensorSpec>,
    weights: String,
}

impl NetModel {
    /// Loads a model from its bytes with `threads` threads per run, reads its config from the
    /// metadata and refuses it unless its inputs and outputs are the contract's.
    pub fn load(
        backend: &dyn InferenceBackend,
        bytes: &[u8],
        part: Part,
        threads: usize,
    ) -> Result<Self, PerceiveError> {
        Self::new(backend.load_model(bytes, threads)?, part)
    }

    /// Checks a loaded session against the contract of `part`.
    pub fn new(session: Box<dyn InferenceSession>, part: Part) -> Result<Self, PerceiveError> {
        let description = session.describe()?;
        let meta = &description.metadata;
        let json = meta.get(CONFIG_KEY).ok_or_else(|| PerceiveError::Contract {
            reason: "the model has no `wayfaster_config` metadata; export it with `python -m wayfaster_train.export`".into(),
        })?;
        let weights = meta
            .get(WEIGHTS_KEY)
            .map_or_else(|| "unknown".to_string(), Clone::clone);
        let file_part = meta.get(PART_KEY).map_or("", String::as_str);
        if file_part != part.name() {
            return Err(PerceiveError::Contract {
                reason: format!(
                    "expected the {} model, the file says it is {file_part:?}",
                    part.name()
                ),
            });
        }
        let config: NetConfig =
            serde_json::from_str(json).map_err(|e| PerceiveError::Contract {
                reason: format!("`wayfaster_config` metadata: {e}"),
            })?;
        let (inputs, outputs) = part.contract(&config)?;
        check_outlets("input", &description.inputs, &inputs)?;
        check_outlets("output", &description.outputs, &outputs)?;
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
            feeds.push(TensorIn {
                name: s.name,
                shape: &s.shape,
                data,
            });
        }
        self.session.run(&feeds, &self.outputs, &mut sink)
    }
}

/// Refuses declared inputs or outputs unless they start with the contract's, by name, as
/// float32 tensors of the contract's shapes.
fn check_outlets(kind: &str, got: &[Outlet], want: &[TensorSpec]) -> Result<(), PerceiveError> {
    let names: Vec<&str> = got.iter().map(|o| o.name.as_str()).collect();
    let want_names: Vec<&str> = want.iter().map(|s| s.name).collect();
    if names.len() < want.len() || names[..want.len()] != want_names[..] {
        return Err(PerceiveError::Contract {
            reason: format!("model {kind}s are {names:?}, the contract says {want_names:?}"),
        });
    }
    for (o, s) in got.iter().zip(want) {
        match &o.value {
            ValueInfo::Tensor { element, shape } => {
                if let ElementType::Other(ty) = element {
                    return Err(PerceiveError::Contract {
                        reason: format!("{kind} {} is {ty}, the contract says float32", s.name),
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
            ValueInfo::Other(what) => {
                return Err(PerceiveError::Contract {
                    reason: format!("{kind} {} is {what}, not a tensor", s.name),
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perceive::fake_backend::{FakeBackend, config, file};

    #[test]
    fn a_file_on_the_contract_loads_and_runs() {
        let backend = FakeBackend::new();
        let cfg = config();
        let mut image = NetModel::load(&backend, &file(Part::Image, &cfg), Part::Image, 1).unwrap();
        assert_eq!(image.config(), &cfg);
        assert_eq!(image.part(), Part::Image);
        assert_eq!(image.weights(), "fake weights");
        let names: Vec<&str> = image.outputs().iter().map(|s| s.name).collect();
        assert_eq!(names, ["depth_logits", "context"]);
        assert_eq!(image.inputs()[0].shape, [1, 3, 16, 32]);
        let out = image.run(&[&vec![0.5; 3 * 16 * 32]]).unwrap();
        // Depth logits (1, 8, 2, 4) and context (1, 4, 2, 4) at stride 8.
        assert_eq!((out[0].len(), out[1].len()), (8 * 2 * 4, 4 * 2 * 4));
        assert!(out[1].iter().all(|v| (v - 0.5).abs() < 1e-6));
        assert_eq!(cfg.feature_size_px(), (4, 2));
    }

    fn refused(backend: &FakeBackend, d: ModelDescription, part: Part) -> String {
        let mut s = backend.session(part, &config());
        s.description = d;
        let e = NetModel::new(Box::new(s), part).unwrap_err();
        assert!(matches!(e, PerceiveError::Contract { .. }), "{e}");
        assert!(e.to_string().contains("models/CONTRACT.md"), "{e}");
        e.to_string()
    }

    #[test]
    fn files_off_the_contract_are_refused_with_a_reason() {
        let backend = FakeBackend::new();
        let cfg = config();
        let good = backend.session(Part::Image, &cfg).description;

        let e = NetModel::load(&backend, &file(Part::Image, &cfg), Part::Fusion, 1).unwrap_err();
        assert!(
            e.to_string()
                .contains("expected the fusion model, the file says it is \"image\""),
            "{e}"
        );
        let mut d = good.clone();
        d.metadata.remove(CONFIG_KEY);
        let e = refused(&backend, d, Part::Image);
        assert!(e.contains("no `wayfaster_config` metadata"), "{e}");
        let mut d = good.clone();
        d.metadata.insert(CONFIG_KEY.into(), "{\"name\": 3}".into());
        let e = refused(&backend, d, Part::Image);
        assert!(e.contains("`wayfaster_config` metadata: "), "{e}");
        let mut d = good.clone();
        d.inputs[0].name = "rgb".into();
        let e = refused(&backend, d, Part::Image);
        assert!(
            e.contains(r#"model inputs are ["rgb"], the contract says ["image"]"#),
            "{e}"
        );
        let mut d = good.clone();
        d.outputs.pop();
        let e = refused(&backend, d, Part::Image);
        assert!(e.contains("model outputs are [\"depth_logits\"]"), "{e}");
        let mut d = good.clone();
        d.outputs[0] = Outlet::float32("depth_logits", &[1, 8, -1, 4]);
        let e = refused(&backend, d, Part::Image);
        assert!(
            e.contains(
                "output depth_logits has shape [1, 8, -1, 4], the contract says [1, 8, 2, 4]"
            ),
            "{e}"
        );
        let mut d = good.clone();
        d.inputs[0].value = ValueInfo::Tensor {
            element: ElementType::Other("Float64".into()),
            shape: vec![1, 3, 16, 32],
        };
        let e = refused(&backend, d, Part::Image);
        assert!(
            e.contains("input image is Float64, the contract says float32"),
            "{e}"
        );
        let mut d = good.clone();
        d.outputs[1].value = ValueInfo::Other("Sequence".into());
        let e = refused(&backend, d, Part::Image);
        assert!(
            e.contains("output context is Sequence, not a tensor"),
            "{e}"
        );
        // A config whose grid is not a whole number of cells.
        let mut bad = cfg.clone();
        bad.xy_cell_m = 0.75;
        let e = NetModel::load(&backend, &file(Part::Image, &bad), Part::Image, 1).unwrap_err();
        assert!(e.to_string().contains("config fake"), "{e}");

        // Without the weights' metadata the model still loads; it says so.
        let mut d = good;
        d.metadata.remove(WEIGHTS_KEY);
        let mut s = backend.session(Part::Image, &cfg);
        s.description = d;
        assert_eq!(
            NetModel::new(Box::new(s), Part::Image).unwrap().weights(),
            "unknown"
        );

        // The backend's own errors come through as they are.
        let e = NetModel::load(&backend, b"not a model", Part::Image, 1).unwrap_err();
        assert!(matches!(e, PerceiveError::Onnx { .. }), "{e}");
    }

    #[test]
    fn inputs_off_the_contract_are_refused_before_a_run() {
        let backend = FakeBackend::new();
        let cfg = config();
        let mut compress =
            NetModel::load(&backend, &file(Part::Compress, &cfg), Part::Compress, 1).unwrap();
        let e = compress.run(&[&[0.0; 4]]).unwrap_err();
        assert!(
            e.to_string()
                .contains("compress model takes 2 inputs, got 1"),
            "{e}"
        );
        let occupancy = vec![0.0; 3 * 10 * 10];
        let e = compress.run(&[&[0.0; 7], &occupancy]).unwrap_err();
        assert!(
            e.to_string()
                .contains("input voxels has 7 values, its shape [1, 12, 10, 10] needs 1200"),
            "{e}"
        );
        assert_eq!(backend.shared().compressed, 0, "no run reached the backend");
    }
}
