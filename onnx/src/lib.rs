//! The ONNX Runtime backend of nav's learned perception mode: it loads `libonnxruntime.so` at run
//! time (from `ORT_DYLIB_PATH`) and loads, describes and runs the model files through `ort`.
//!
//! [`OrtRuntime`] implements [`InferenceBackend`], so `nav::perceive::learned::Learned::new` and
//! `nav::perceive::network::NetModel::load` take it as they are; every check of a model file
//! against `models/CONTRACT.md` is nav's, on what [`OrtSession::describe`] reads of the file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nav::perceive::PerceiveError;
use nav::perceive::network::{
    ElementType, InferenceBackend, InferenceSession, METADATA_KEYS, ModelDescription, Outlet,
    TensorIn, TensorSpec, ValueInfo,
};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{TensorElementType, TensorRef, ValueType};

/// The fix for a missing ONNX Runtime library, quoted in every such error.
pub const ORT_FIX: &str = "run `source scripts/setup.sh` (it installs onnxruntime==1.32.0 into the venv and exports ORT_DYLIB_PATH), or set ORT_DYLIB_PATH to a libonnxruntime.so ≥ 1.31";

/// `ORT_DYLIB_PATH`, or an error that says how to set it.
pub fn dylib_path_from_env() -> Result<PathBuf, PerceiveError> {
    dylib_path(std::env::var_os("ORT_DYLIB_PATH"))
}

/// The library's path from the value of `ORT_DYLIB_PATH`, refused when unset or empty.
fn dylib_path(var: Option<std::ffi::OsString>) -> Result<PathBuf, PerceiveError> {
    match var {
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

    /// Loads a model from its bytes with `threads` intra-op threads.
    pub fn session(&self, bytes: &[u8], threads: usize) -> Result<OrtSession, PerceiveError> {
        let mut builder = Session::builder(&self.env).map_err(ort_err("session builder"))?;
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
        Ok(OrtSession { session })
    }
}

impl InferenceBackend for OrtRuntime {
    fn load_model(
        &self,
        bytes: &[u8],
        threads: usize,
    ) -> Result<Box<dyn InferenceSession>, PerceiveError> {
        Ok(Box::new(self.session(bytes, threads)?))
    }
}

fn ort_err<E: std::fmt::Display>(what: &'static str) -> impl Fn(E) -> PerceiveError {
    move |e| PerceiveError::Onnx {
        reason: format!("{what}: {e}"),
    }
}

/// One model file in an ONNX Runtime session.
#[derive(Debug)]
pub struct OrtSession {
    session: Session,
}

/// An `ort` input or output as nav's contract check reads it.
fn outlet(o: &ort::value::Outlet) -> Outlet {
    let value = match o.dtype() {
        ValueType::Tensor { ty, shape, .. } => ValueInfo::Tensor {
            element: if *ty == TensorElementType::Float32 {
                ElementType::Float32
            } else {
                ElementType::Other(format!("{ty:?}"))
            },
            shape: shape.to_vec(),
        },
        other => ValueInfo::Other(format!("{other:?}")),
    };
    Outlet {
        name: o.name().to_string(),
        value,
    }
}

impl InferenceSession for OrtSession {
    fn describe(&self) -> Result<ModelDescription, PerceiveError> {
        let meta = self.session.metadata().map_err(ort_err("metadata"))?;
        let metadata: BTreeMap<String, String> = METADATA_KEYS
            .iter()
            .filter_map(|&k| meta.custom(k).map(|v| (k.to_string(), v)))
            .collect();
        Ok(ModelDescription {
            metadata,
            inputs: self.session.inputs().iter().map(outlet).collect(),
            outputs: self.session.outputs().iter().map(outlet).collect(),
        })
    }

    fn run(
        &mut self,
        inputs: &[TensorIn<'_>],
        outputs: &[TensorSpec],
        sink: &mut dyn FnMut(usize, &[f32]),
    ) -> Result<(), PerceiveError> {
        let mut feeds = Vec::with_capacity(inputs.len());
        for t in inputs {
            let tensor =
                TensorRef::from_array_view((t.shape, t.data)).map_err(ort_err("input tensor"))?;
            feeds.push((t.name, tensor));
        }
        let outs = self.session.run(feeds).map_err(ort_err("inference"))?;
        for (i, s) in outputs.iter().enumerate() {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_dylib_path_says_how_to_fix_it() {
        for var in [None, Some("".into())] {
            let e = dylib_path(var).unwrap_err();
            assert!(matches!(e, PerceiveError::Runtime { .. }), "{e}");
            assert!(e.to_string().contains("source scripts/setup.sh"), "{e}");
        }
        assert_eq!(
            dylib_path(Some("/x/libonnxruntime.so".into())).unwrap(),
            Path::new("/x/libonnxruntime.so")
        );
        let e = OrtRuntime::load(Path::new("/nonexistent/libonnxruntime.so")).unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
        assert!(e.to_string().contains("scripts/setup.sh"), "{e}");
    }
}
