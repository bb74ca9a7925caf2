//! The model store: trained perception models as folders under one directory, each with its
//! ONNX parts, its evaluation card, a sha256 manifest and its lineage, and a `current` pointer
//! that names the model a run uses when none is given.
//!
//! ```text
//! <root>/current                  the current model's name (one line)
//! <root>/<name>/<name>.onnx       the whole network
//! <root>/<name>/<name>.<part>.onnx  its parts (image, compress, fusion; frame if present)
//! <root>/<name>/card.md           the evaluation card, when there is one
//! <root>/<name>/card.json         its figures, and curve.png its training curve (`learn`)
//! <root>/<name>/lineage.json      where it came from: the source, `--from`, the data, the recipe
//! <root>/<name>/manifest.sha256   `sha256sum` lines of every other file
//! ```
//!
//! A model enters the store whole or not at all: it is assembled in a hidden temporary folder
//! beside the others and renamed into place, so a crash leaves no half model (only a hidden
//! folder that the next import removes). The default root is
//! `$XDG_DATA_HOME/wayfaster/models` (else `~/.local/share/wayfaster/models`);
//! `WAYFASTER_MODEL_STORE` or `--store` overrides it.

use std::collections::BTreeMap;
use std::io::Read as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The parts a model needs beside its whole-network file, by the suffix before `.onnx`.
pub const REQUIRED_PARTS: [&str; 3] = ["image", "compress", "fusion"];
/// Parts a model may have.
pub const OPTIONAL_PARTS: [&str; 1] = ["frame"];
/// The manifest's file name.
const MANIFEST: &str = "manifest.sha256";
/// The lineage's file name.
const LINEAGE: &str = "lineage.json";
/// The card's file name.
const CARD: &str = "card.md";
/// The card's figures, as `wayfaster learn` writes them (JSON; see models/README.md).
pub const CARD_JSON: &str = "card.json";
/// The training curve the card shows.
pub const CURVE: &str = "curve.png";
/// The current pointer's file name.
const CURRENT: &str = "current";

/// The file of `part` of the model whose whole-network file is `model` (`a/lite.onnx`, `image`
/// → `a/lite.image.onnx`).
pub fn part_path(model: &Path, part: &str) -> PathBuf {
    let s = model.to_string_lossy();
    let base = s.strip_suffix(".onnx").unwrap_or(&s);
    PathBuf::from(format!("{base}.{part}.onnx"))
}

/// Why the store refused.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{0}: {1}")]
    Io(String, std::io::Error),
    #[error(
        "model name {0:?} is not allowed: use 1–64 letters, digits, `-`, `_` or `.`, not starting \
         with `.`"
    )]
    BadName(String),
    #[error("no model {0:?} in the store {1} (`wayfaster models list` shows what there is)")]
    NoModel(String, String),
    #[error("a model {0:?} is already in the store; choose another --name")]
    Exists(String),
    #[error("{0} is not a model: {1}")]
    NotAModel(String, String),
    #[error("model {0:?} is damaged: {1}")]
    Damaged(String, String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |e| StoreError::Io(path.display().to_string(), e)
}

/// Where a model came from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Lineage {
    /// The file it was imported from.
    pub source: String,
    /// The model it was fine-tuned from (`--from`), if any.
    #[serde(default)]
    pub from: Option<String>,
    /// The recordings it was trained on.
    #[serde(default)]
    pub data: Vec<String>,
    /// The training recipe (config, budget, seed), as the trainer wrote it.
    #[serde(default)]
    pub recipe: BTreeMap<String, String>,
    /// When it entered the store (RFC 3339, UTC).
    pub stored_utc: String,
}

/// One model of the store, as listed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelEntry {
    pub name: String,
    /// The whole-network file.
    pub path: PathBuf,
    pub size_bytes: u64,
    pub lineage: Lineage,
    pub has_card: bool,
    pub current: bool,
}

/// A store at a root directory.
#[derive(Debug, Clone)]
pub struct Store {
    root: PathBuf,
}

/// Refuses a name that is not allowed for a model (see [`StoreError::BadName`]).
pub fn check_name(name: &str) -> Result<(), StoreError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(())
    } else {
        Err(StoreError::BadName(name.to_owned()))
    }
}

/// The sha256 of a file, in hex.
fn sha256_file(path: &Path) -> Result<String, StoreError> {
    let mut f = std::fs::File::open(path).map_err(io(path))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(io(path))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Writes `text` to `path` durably (a file synced before it is renamed over the old one).
fn write_durably(path: &Path, text: &str) -> Result<(), StoreError> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        use std::io::Write as _;
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(io(path))?;
    if let Some(dir) = path.parent()
        && let Ok(d) = std::fs::File::open(dir)
    {
        let _ = d.sync_all();
    }
    Ok(())
}

impl Store {
    /// The store at `root` (made when first written).
    pub fn at(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The default root: `WAYFASTER_MODEL_STORE`, else `$XDG_DATA_HOME/wayfaster/models`,
    /// else `~/.local/share/wayfaster/models`.
    pub fn default_root() -> PathBuf {
        if let Some(p) = std::env::var_os("WAYFASTER_MODEL_STORE") {
            return PathBuf::from(p);
        }
        let data = std::env::var_os("XDG_DATA_HOME")
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
            .unwrap_or_else(|| PathBuf::from("."));
        data.join("wayfaster/models")
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    fn dir(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// The whole-network file of model `name`.
    pub fn model_path(&self, name: &str) -> Result<PathBuf, StoreError> {
        check_name(name)?;
        let p = self.dir(name).join(format!("{name}.onnx"));
        if p.is_file() {
            Ok(p)
        } else {
            Err(StoreError::NoModel(
                name.to_owned(),
                self.root.display().to_string(),
            ))
        }
    }

    /// Puts the model whose whole-network file is `model` (its parts beside it, its card
    /// `<stem>.eval.md` if there is one) into the store as `name`.
    pub fn import(
        &self,
        model: &Path,
        name: &str,
        lineage: &Lineage,
    ) -> Result<PathBuf, StoreError> {
        check_name(name)?;
        let shown = model.display().to_string();
        if model.extension().is_none_or(|e| e != "onnx") || !model.is_file() {
            return Err(StoreError::NotAModel(
                shown,
                "give the whole network's `.onnx` file, with its parts beside it".into(),
            ));
        }
        let missing: Vec<String> = REQUIRED_PARTS
            .iter()
            .map(|p| part_path(model, p))
            .filter(|p| !p.is_file())
            .map(|p| p.display().to_string())
            .collect();
        if !missing.is_empty() {
            return Err(StoreError::NotAModel(
                shown,
                format!("its parts are missing: {}", missing.join(", ")),
            ));
        }
        if self.dir(name).exists() {
            return Err(StoreError::Exists(name.to_owned()));
        }
        std::fs::create_dir_all(&self.root).map_err(io(&self.root))?;
        self.remove_leftovers();
        let tmp = self
            .root
            .join(format!(".incoming-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        std::fs::create_dir(&tmp).map_err(io(&tmp))?;
        let built = self
            .assemble(model, name, lineage, &tmp)
            .and_then(|()| std::fs::rename(&tmp, self.dir(name)).map_err(io(&self.dir(name))));
        if let Err(e) = built {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
        if let Ok(d) = std::fs::File::open(&self.root) {
            let _ = d.sync_all();
        }
        if self.current().is_none() {
            self.set_current(name)?;
        }
        self.model_path(name)
    }

    /// Copies the files into `tmp` and writes the lineage and the manifest.
    fn assemble(
        &self,
        model: &Path,
        name: &str,
        lineage: &Lineage,
        tmp: &Path,
    ) -> Result<(), StoreError> {
        let mut files: Vec<(PathBuf, String)> = vec![(model.to_path_buf(), format!("{name}.onnx"))];
        for part in REQUIRED_PARTS.iter().chain(&OPTIONAL_PARTS) {
            let p = part_path(model, part);
            if p.is_file() {
                files.push((p, format!("{name}.{part}.onnx")));
            }
        }
        let card = PathBuf::from(format!(
            "{}.eval.md",
            model.to_string_lossy().trim_end_matches(".onnx")
        ));
        let beside = model.parent().unwrap_or(Path::new("."));
        if card.is_file() {
            files.push((card, CARD.into()));
        } else if beside.join(CARD).is_file() {
            files.push((beside.join(CARD), CARD.into()));
        }
        // `wayfaster learn`'s card comes with its figures and its training curve.
        for extra in [CARD_JSON, CURVE] {
            if beside.join(extra).is_file() {
                files.push((beside.join(extra), extra.into()));
            }
        }
        for (from, to) in &files {
            let dest = tmp.join(to);
            std::fs::copy(from, &dest).map_err(io(from))?;
            std::fs::File::open(&dest)
                .and_then(|f| f.sync_all())
                .map_err(io(&dest))?;
        }
        let text = serde_json::to_string_pretty(lineage).unwrap_or_default();
        write_durably(&tmp.join(LINEAGE), &text)?;
        let mut manifest = String::new();
        let mut names: Vec<String> = files.into_iter().map(|(_, to)| to).collect();
        names.push(LINEAGE.into());
        names.sort();
        for n in names {
            manifest.push_str(&format!("{}  {n}\n", sha256_file(&tmp.join(&n))?));
        }
        write_durably(&tmp.join(MANIFEST), &manifest)
    }

    /// Removes the hidden folders an interrupted import left.
    fn remove_leftovers(&self) {
        let Ok(entries) = std::fs::read_dir(&self.root) else {
            return;
        };
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if n.starts_with(".incoming-") {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }

    /// Checks model `name`'s files against its manifest: the files it lists, each with its
    /// hash, and no required part missing.
    pub fn verify(&self, name: &str) -> Result<(), StoreError> {
        let model = self.model_path(name)?;
        let dir = self.dir(name);
        let manifest = dir.join(MANIFEST);
        let text = std::fs::read_to_string(&manifest).map_err(io(&manifest))?;
        let damaged = |why: String| StoreError::Damaged(name.to_owned(), why);
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            let (hash, file) = line
                .split_once("  ")
                .ok_or_else(|| damaged(format!("manifest line {line:?}")))?;
            if file.contains('/') || file.starts_with('.') {
                return Err(damaged(format!("manifest names {file:?}")));
            }
            let path = dir.join(file);
            if !path.is_file() {
                return Err(damaged(format!("{file} is missing")));
            }
            if sha256_file(&path)? != hash {
                return Err(damaged(format!("{file} does not match its sha256")));
            }
        }
        for part in REQUIRED_PARTS {
            if !part_path(&model, part).is_file() {
                return Err(damaged(format!("part {part} is missing")));
            }
        }
        Ok(())
    }

    /// Every model, by name.
    pub fn list(&self) -> Result<Vec<ModelEntry>, StoreError> {
        let entries = match std::fs::read_dir(&self.root) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(StoreError::Io(self.root.display().to_string(), e)),
        };
        let current = self.current();
        let mut out = Vec::new();
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if check_name(&name).is_err() || !e.path().is_dir() {
                continue;
            }
            let Ok(path) = self.model_path(&name) else {
                continue;
            };
            let dir = self.dir(&name);
            let size_bytes = std::fs::read_dir(&dir)
                .map(|d| {
                    d.flatten()
                        .filter_map(|f| f.metadata().ok())
                        .map(|m| m.len())
                        .sum()
                })
                .unwrap_or(0);
            let lineage = std::fs::read_to_string(dir.join(LINEAGE))
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
                .unwrap_or_default();
            out.push(ModelEntry {
                current: current.as_deref() == Some(name.as_str()),
                has_card: dir.join(CARD).is_file(),
                name,
                path,
                size_bytes,
                lineage,
            });
        }
        out.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(out)
    }

    /// The card of model `name`, if it has one.
    pub fn card(&self, name: &str) -> Result<Option<String>, StoreError> {
        self.model_path(name)?;
        let p = self.dir(name).join(CARD);
        match std::fs::read_to_string(&p) {
            Ok(t) => Ok(Some(t)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(StoreError::Io(p.display().to_string(), e)),
        }
    }

    /// The current model's name, if one is set and still in the store.
    pub fn current(&self) -> Option<String> {
        let name = std::fs::read_to_string(self.root.join(CURRENT)).ok()?;
        let name = name.trim().to_owned();
        self.model_path(&name).ok().map(|_| name)
    }

    /// Makes `name` the current model.
    pub fn set_current(&self, name: &str) -> Result<(), StoreError> {
        self.model_path(name)?;
        write_durably(&self.root.join(CURRENT), &format!("{name}\n"))
    }

    /// Copies model `name` (verified first) to `out` as `out/<name>.onnx` with its parts and
    /// card, ready for another machine's `models import`.
    pub fn export(&self, name: &str, out: &Path) -> Result<PathBuf, StoreError> {
        self.verify(name)?;
        std::fs::create_dir_all(out).map_err(io(out))?;
        let dir = self.dir(name);
        for e in std::fs::read_dir(&dir).map_err(io(&dir))?.flatten() {
            let file = e.file_name().to_string_lossy().into_owned();
            let to = if file == CARD {
                format!("{name}.eval.md")
            } else if file.ends_with(".onnx") {
                file
            } else {
                continue;
            };
            std::fs::copy(e.path(), out.join(&to)).map_err(io(&e.path()))?;
        }
        Ok(out.join(format!("{name}.onnx")))
    }

    /// Puts the shipped model (`shipped`, the repository's `models/lite.onnx`) into the store
    /// under its file stem when the store has no model of that name: the first run's set-up.
    pub fn install_shipped(&self, shipped: &Path) -> Result<Option<PathBuf>, StoreError> {
        let Some(name) = shipped
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
        else {
            return Ok(None);
        };
        if self.dir(&name).exists() || !shipped.is_file() {
            return Ok(None);
        }
        let lineage = Lineage {
            source: shipped.display().to_string(),
            recipe: BTreeMap::from([("shipped".into(), "the repository's default".into())]),
            stored_utc: humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string(),
            ..Lineage::default()
        };
        self.import(shipped, &name, &lineage).map(Some)
    }
}

impl Store {
    /// Reads the file `file` (one of this module's fixed names) of model `name`, if it is there.
    fn read_extra(&self, name: &str, file: &str) -> Result<Option<Vec<u8>>, StoreError> {
        self.model_path(name)?;
        let p = self.dir(name).join(file);
        match std::fs::read(&p) {
            Ok(b) => Ok(Some(b)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(StoreError::Io(p.display().to_string(), e)),
        }
    }

    /// The machine-readable card (`card.json`) of model `name`, if it has one; a card that is
    /// not JSON is damaged.
    pub fn card_json(&self, name: &str) -> Result<Option<serde_json::Value>, StoreError> {
        let Some(bytes) = self.read_extra(name, CARD_JSON)? else {
            return Ok(None);
        };
        serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|e| StoreError::Damaged(name.to_owned(), format!("{CARD_JSON}: {e}")))
    }

    /// The training curve's picture (`curve.png`) of model `name`, if it has one.
    pub fn curve_png(&self, name: &str) -> Result<Option<Vec<u8>>, StoreError> {
        self.read_extra(name, CURVE)
    }
}

#[cfg(test)]
mod tests;
