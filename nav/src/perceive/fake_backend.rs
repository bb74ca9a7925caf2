//! A fake inference backend for the tests of the learned mode: a "model file" is its part's
//! name and the config's JSON, and a run is simple arithmetic that says which frames went in.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use super::PerceiveError;
use super::network::{
    CONFIG_KEY, InferenceBackend, InferenceSession, ModelDescription, NetConfig, Outlet, PART_KEY,
    Part, TensorIn, TensorSpec, WEIGHTS_KEY,
};

/// A small network: a 32 × 16 image, T = 3, a 10 × 10 map at 0.8 m over 3 height layers.
pub(crate) fn config() -> NetConfig {
    NetConfig {
        name: "fake".into(),
        image_width_px: 32,
        image_height_px: 16,
        frames: 3,
        x_min_m: -2.0,
        x_max_m: 6.0,
        y_min_m: -4.0,
        y_max_m: 4.0,
        xy_cell_m: 0.8,
        z_min_m: -1.0,
        z_max_m: 2.0,
        z_cell_m: 1.0,
        depth_min_m: 0.3,
        depth_cell_m: 0.5,
        depth_bins: 8,
        context_channels: 4,
        bev_channels: 2,
        map_cell_m: 0.8,
    }
}

/// The bytes of a fake model file of `part` for `config`.
pub(crate) fn file(part: Part, config: &NetConfig) -> Vec<u8> {
    let json = serde_json::to_string(config).unwrap_or_default();
    format!("{}\n{json}", part.name()).into_bytes()
}

/// What the fake sessions share with the test.
#[derive(Debug, Default)]
pub(crate) struct Shared {
    /// The inputs of every fusion run: stacked frame features and the poses.
    pub fusion_inputs: Vec<(Vec<f32>, Vec<f32>)>,
    /// Every μ the fusion model returns (ν is 1 − μ); NaN makes a broken network.
    pub mu: f32,
    /// Compression runs so far: each frame's features are this count (1 for the first frame).
    pub compressed: usize,
}

/// The fake backend; the sessions it loads share one [`Shared`].
#[derive(Debug, Clone)]
pub(crate) struct FakeBackend {
    pub shared: Arc<Mutex<Shared>>,
}

impl FakeBackend {
    pub fn new() -> Self {
        Self {
            shared: Arc::new(Mutex::new(Shared {
                mu: 0.25,
                ..Shared::default()
            })),
        }
    }

    /// The state the sessions share, for the test to read or change.
    pub fn shared(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A session as `load_model` makes it, whose description a test may then change.
    pub fn session(&self, part: Part, config: &NetConfig) -> FakeSession {
        let json = serde_json::to_string(config).unwrap_or_default();
        let mut metadata = BTreeMap::new();
        metadata.insert(CONFIG_KEY.to_string(), json);
        metadata.insert(PART_KEY.to_string(), part.name().to_string());
        metadata.insert(WEIGHTS_KEY.to_string(), "fake weights".to_string());
        let outlets = |specs: Vec<TensorSpec>| -> Vec<Outlet> {
            specs
                .iter()
                .map(|s| Outlet::float32(s.name, &s.shape))
                .collect()
        };
        let (inputs, outputs) = part
            .contract(config)
            .map_or_else(|_| (vec![], vec![]), |(i, o)| (outlets(i), outlets(o)));
        FakeSession {
            part,
            description: ModelDescription {
                metadata,
                inputs,
                outputs,
            },
            shared: Arc::clone(&self.shared),
        }
    }
}

impl InferenceBackend for FakeBackend {
    fn load_model(
        &self,
        bytes: &[u8],
        _threads: usize,
    ) -> Result<Box<dyn InferenceSession>, PerceiveError> {
        let broken = || PerceiveError::Onnx {
            reason: "loading the model: not a fake model file".into(),
        };
        let text = std::str::from_utf8(bytes).map_err(|_| broken())?;
        let (name, json) = text.split_once('\n').ok_or_else(broken)?;
        let part = [
            Part::Image,
            Part::Compress,
            Part::Frame,
            Part::Fusion,
            Part::Full,
        ]
        .into_iter()
        .find(|p| p.name() == name)
        .ok_or_else(broken)?;
        let config: NetConfig = serde_json::from_str(json).map_err(|_| broken())?;
        Ok(Box::new(self.session(part, &config)))
    }
}

/// One fake model file.
#[derive(Debug)]
pub(crate) struct FakeSession {
    part: Part,
    pub description: ModelDescription,
    shared: Arc<Mutex<Shared>>,
}

impl InferenceSession for FakeSession {
    fn describe(&self) -> Result<ModelDescription, PerceiveError> {
        Ok(self.description.clone())
    }

    fn run(
        &mut self,
        inputs: &[TensorIn<'_>],
        outputs: &[TensorSpec],
        sink: &mut dyn FnMut(usize, &[f32]),
    ) -> Result<(), PerceiveError> {
        let mut shared = self.shared.lock().unwrap_or_else(|e| e.into_inner());
        if self.part == Part::Compress {
            shared.compressed += 1;
        }
        if self.part == Part::Fusion {
            let [features, poses] = inputs else {
                return Err(PerceiveError::Onnx {
                    reason: "the fusion model takes two inputs".into(),
                });
            };
            shared
                .fusion_inputs
                .push((features.data.to_vec(), poses.data.to_vec()));
        }
        for (i, s) in outputs.iter().enumerate() {
            let n = s.shape.iter().product::<i64>() as usize;
            let data = match (self.part, s.name) {
                // Uniform depth and a context of the image's mean.
                (Part::Image, "depth_logits") => vec![0.0; n],
                (Part::Image, _) => {
                    let image = inputs.first().map_or(&[][..], |t| t.data);
                    let mean = image.iter().sum::<f32>() / image.len().max(1) as f32;
                    vec![mean; n]
                }
                (Part::Compress, _) => vec![shared.compressed as f32; n],
                (Part::Fusion, _) => {
                    let mut mu_nu = vec![shared.mu; n];
                    for v in &mut mu_nu[n / 2..] {
                        *v = 1.0 - *v;
                    }
                    mu_nu
                }
                _ => vec![0.0; n],
            };
            sink(i, &data);
        }
        Ok(())
    }
}
