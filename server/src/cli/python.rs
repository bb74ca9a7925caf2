//! The training package's Python: the commands that hand work to `models/wayfaster_train`
//! (`bench perceive`'s PyTorch half, `learn`) find the interpreter and the package here.

use std::path::{Path, PathBuf};

/// The venv's Python (from `WAYFASTER_VENV`, else the default cache path), if it exists.
pub fn venv_python() -> Option<PathBuf> {
    let venv = std::env::var_os("WAYFASTER_VENV")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/wayfaster/venv"))
        })?;
    let py = venv.join("bin/python");
    py.is_file().then_some(py)
}

/// The folder that holds the `wayfaster_train` package, to put on `PYTHONPATH`: `models`
/// made absolute, so that the shared venv's editable install (which may point at another
/// clone) does not matter.
pub fn package_dir(models: &Path) -> PathBuf {
    std::path::absolute(models).unwrap_or_else(|_| models.to_path_buf())
}

/// This clone's `models/` folder: the one under the working directory when it holds the
/// package, else the one beside the server's sources.
pub fn models_dir() -> PathBuf {
    let local = PathBuf::from("models");
    if local.join("wayfaster_train").is_dir() {
        return package_dir(&local);
    }
    package_dir(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join("models"),
    )
}
