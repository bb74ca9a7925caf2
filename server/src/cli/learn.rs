//! `wayfaster learn DRIVES... --from MODEL --out NAME`: from a field day's recordings to a new
//! model in the store, with an evaluation card that says whether it is better than the current
//! one.
//!
//! The steps, each timed:
//! 1. **labelling**: every drive without a labels channel is labelled by the receding-horizon
//!    estimator ([`super::label::label_opened`]), several at once, into the working folder. A
//!    drive that cannot be labelled (no GNSS, no raw channels, not a recording) is named and
//!    skipped. Each drive is read once. A labelled copy that is already there from an earlier
//!    run is reused.
//! 2. **dataset, training, evaluation**: one command of the training package,
//!    `python -m wayfaster_train learn`, builds the dataset, holds out whole drives, fine-tunes
//!    from `--from` for `--budget-min`, evaluates the new model and the current one on the same
//!    held-out drives and writes the card (`card.md`, `card.json`, `curve.png`).
//! 3. **store**: the new model enters the store whole, with its card and its lineage (the
//!    model it came from, the drives, the recipe), or not at all.
//!
//! A crash at any step leaves the store as it was; the labelled copies stay in the working
//! folder for the rerun.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context as _, bail};

use super::label::{LABEL_TOPIC, label_opened};
use super::python::{models_dir, venv_python};
use crate::recording::Recording;
use crate::store::{Lineage, Store};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The drives: recordings (`.mcap`) or folders of them, labelled or not.
    #[arg(required = true)]
    drives: Vec<PathBuf>,
    /// The model to fine-tune: a name in the store or a whole-network `.onnx` file.
    #[arg(long)]
    from: PathBuf,
    /// The new model's name in the store.
    #[arg(long)]
    out: String,
    /// The training's wall-time budget, in minutes.
    #[arg(long, default_value_t = 30.0)]
    budget_min: f64,
    /// The model the card compares with (default: the store's current model).
    #[arg(long)]
    current: Option<PathBuf>,
    /// The network config to train; a `--from` model of another config is refused (default:
    /// the `--from` model's own).
    #[arg(long)]
    config: Option<String>,
    /// The share of drives held out for the evaluation (whole drives, never parts of one).
    #[arg(long, default_value_t = 0.2)]
    val_fraction: f64,
    /// The seed of the split and the training.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Evaluate this many held-out samples, evenly spaced (default: all of them).
    #[arg(long)]
    max_eval_samples: Option<usize>,
    /// Drives labelled at once (default: the number of cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// The working folder: labelled copies and the training run (default:
    /// `$XDG_CACHE_HOME/wayfaster/learn/<NAME>`, else `~/.cache/wayfaster/learn/<NAME>`).
    #[arg(long)]
    work: Option<PathBuf>,
    /// The model store (default: `WAYFASTER_MODEL_STORE`, else the user's data folder).
    #[arg(long)]
    store: Option<PathBuf>,
    /// Make the new model the current one when its card calls it better.
    #[arg(long)]
    use_if_better: bool,
    #[command(flatten)]
    estimator: super::rhe::EstimatorArgs,
}

/// Every `.mcap` under the arguments (a folder's own files, sorted), or the reason there is
/// none.
fn find_drives(args: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for a in args {
        if a.is_dir() {
            let mut inside: Vec<PathBuf> = std::fs::read_dir(a)
                .with_context(|| format!("reading {}", a.display()))?
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|e| e == "mcap") && p.is_file())
                .collect();
            inside.sort();
            if inside.is_empty() {
                eprintln!("warning: {}: no .mcap recording in it", a.display());
            }
            out.extend(inside);
        } else if a.is_file() {
            out.push(a.clone());
        } else {
            bail!("{}: no such recording or folder", a.display());
        }
    }
    if out.is_empty() {
        bail!("no drives to learn from: give recordings (.mcap) or folders of them");
    }
    Ok(out)
}

/// The default working folder for the model `name`.
fn default_work(name: &str) -> PathBuf {
    let cache = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    cache.join("wayfaster").join("learn").join(name)
}

/// Refuses a store that cannot take a new model, before any work is spent: the name taken, or
/// the folder not writable.
fn check_store(store: &Store, name: &str) -> anyhow::Result<()> {
    if store.model_path(name).is_ok() {
        bail!("a model {name:?} is already in the store; choose another --out");
    }
    let root = store.root();
    std::fs::create_dir_all(root)
        .with_context(|| format!("the model store {} cannot be created", root.display()))?;
    let probe = root.join(format!(".write-check-{}", std::process::id()));
    std::fs::write(&probe, b"")
        .with_context(|| format!("the model store {} is not writable", root.display()))?;
    let _ = std::fs::remove_file(probe);
    Ok(())
}

/// A model argument as a file: the path when there is one, else the store's model of that
/// name.
fn model_file(store: &Store, model: &Path, flag: &str) -> anyhow::Result<PathBuf> {
    if model.is_file() {
        return Ok(model.to_path_buf());
    }
    let name = model.to_string_lossy();
    store
        .model_path(&name)
        .with_context(|| format!("{flag} {name}: neither a file nor a model in the store"))
}

/// The labelling step: the labelled drives, in the order given, and the drives skipped with
/// their reasons. Each drive is read once: a drive with labels is used as it is, one without
/// is labelled from the same bytes into `into`, and a labelled copy already there from an
/// earlier run (copies are renamed into place when complete) is reused unread.
fn label_all(
    drives: &[PathBuf],
    into: &Path,
    args: &Args,
) -> anyhow::Result<(Vec<PathBuf>, Vec<String>)> {
    std::fs::create_dir_all(into).with_context(|| format!("creating {}", into.display()))?;
    let config = args.estimator.config();
    let bar = indicatif::ProgressBar::new(drives.len() as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "labelling [{bar:40}] {pos}/{len} drives ({elapsed}, {eta} left) {msg}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    let one = |input: &Path| -> Result<PathBuf, String> {
        let out = into.join(input.file_name().unwrap_or_default());
        if out.is_file() {
            return Ok(out);
        }
        let rec = Recording::open(input)
            .map_err(|e| format!("{}: not a recording: {e}", input.display()))?;
        if rec.channels().contains_key(LABEL_TOPIC) {
            return Ok(input.to_path_buf());
        }
        label_opened(&rec, &out, &config, false)
            .map(|_| out)
            .map_err(|e| format!("{e:#}"))
    };
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, drives.len().max(1));
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(input) = drives.get(k) else {
                        break;
                    };
                    let r = one(input);
                    bar.inc(1);
                    if let Ok(mut v) = results.lock() {
                        v.push((k, r));
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    let mut done = results.into_inner().unwrap_or_default();
    done.sort_by_key(|(k, _)| *k);
    let mut labelled = Vec::new();
    let mut skipped = Vec::new();
    for (_, r) in done {
        match r {
            Ok(p) => labelled.push(p),
            Err(why) => skipped.push(why),
        }
    }
    Ok((labelled, skipped))
}

/// Links (or copies) the drives into one folder, the training package's `--data`.
fn gather(labelled: &[PathBuf], into: &Path) -> anyhow::Result<()> {
    let _ = std::fs::remove_dir_all(into);
    std::fs::create_dir_all(into).with_context(|| format!("creating {}", into.display()))?;
    for p in labelled {
        let name = p.file_name().context("a drive without a file name")?;
        let dest = into.join(name);
        if dest.exists() {
            bail!(
                "two drives are named {}: rename one, the held-out split goes by name",
                name.to_string_lossy()
            );
        }
        let abs = std::path::absolute(p).unwrap_or_else(|_| p.clone());
        if std::os::unix::fs::symlink(&abs, &dest).is_err() {
            std::fs::copy(&abs, &dest).with_context(|| format!("copying {}", p.display()))?;
        }
    }
    Ok(())
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let started = Instant::now();
    anyhow::ensure!(
        args.budget_min.is_finite() && args.budget_min > 0.0,
        "--budget-min {}: must be a positive number of minutes",
        args.budget_min
    );
    anyhow::ensure!(
        args.val_fraction > 0.0 && args.val_fraction < 1.0,
        "--val-fraction {}: must be between 0 and 1",
        args.val_fraction
    );
    crate::store::check_name(&args.out)?;
    let drives = find_drives(&args.drives)?;
    let store = Store::at(args.store.clone().unwrap_or_else(Store::default_root));
    check_store(&store, &args.out)?;
    if let Some(path) = store.install_shipped(&crate::perception::default_model())? {
        eprintln!(
            "installed the shipped model into the store: {}",
            path.display()
        );
    }
    let from = model_file(&store, &args.from, "--from")?;
    let current = match &args.current {
        Some(c) => model_file(&store, c, "--current")?,
        None => match store.current() {
            Some(name) => store.model_path(&name)?,
            None => from.clone(),
        },
    };
    let py = venv_python().context(
        "no Python venv with the training package: run `source scripts/setup.sh` (or set \
         WAYFASTER_VENV)",
    )?;
    let work = args.work.clone().unwrap_or_else(|| default_work(&args.out));

    // 1. Labelling.
    let t = Instant::now();
    eprintln!(
        "[learn] 1/3 labelling: {} drive(s), those without labels into {}",
        drives.len(),
        work.join("labelled").display()
    );
    let (labelled, skipped) = label_all(&drives, &work.join("labelled"), args)?;
    for why in &skipped {
        eprintln!("[learn] skipped: {why}");
    }
    let labelling_s = t.elapsed().as_secs_f64();
    if labelled.len() < 2 {
        bail!(
            "{} labelled drive(s) ({} skipped): at least two are needed, one to train on and one \
             held out",
            labelled.len(),
            skipped.len()
        );
    }
    let data = work.join("data");
    gather(&labelled, &data)?;

    // 2. Dataset, training and evaluation, in the training package.
    let model_dir = work.join("model");
    eprintln!(
        "[learn] 2/3 dataset, training ({} min) and evaluation: python -m wayfaster_train learn",
        args.budget_min
    );
    let mut cmd = Command::new(&py);
    cmd.env("PYTHONPATH", models_dir())
        .args(["-m", "wayfaster_train", "learn", "--data"])
        .arg(&data)
        .arg("--from")
        .arg(&from)
        .arg("--current")
        .arg(&current)
        .arg("--out")
        .arg(&model_dir)
        .args(["--name", &args.out])
        .args(["--budget-min", &args.budget_min.to_string()])
        .args(["--val-fraction", &args.val_fraction.to_string()])
        .args(["--seed", &args.seed.to_string()])
        .args(["--software-version", &crate::recording::library()])
        .args(["--exit-with-parent", &std::process::id().to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    if let Some(c) = &args.config {
        cmd.args(["--config", c]);
    }
    if let Some(n) = args.max_eval_samples {
        cmd.args(["--max-eval-samples", &n.to_string()]);
    }
    let out = cmd
        .output()
        .with_context(|| format!("running {}", py.display()))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        bail!(
            "the training package failed ({}); the store is unchanged{}",
            out.status,
            if stdout.trim().is_empty() {
                String::new()
            } else {
                format!(": {}", stdout.trim())
            }
        );
    }
    let last = stdout
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_default();
    let summary: serde_json::Value = serde_json::from_str(last)
        .with_context(|| format!("the training package printed {last:?}, not its summary"))?;
    let card: serde_json::Value = std::fs::read(model_dir.join(crate::store::CARD_JSON))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .context("the training package wrote no card.json")?;

    // 3. The store.
    let t = Instant::now();
    let onnx = model_dir.join(format!("{}.onnx", args.out));
    let mut recipe = std::collections::BTreeMap::new();
    if let Some(obj) = card["recipe"].as_object() {
        for (k, v) in obj {
            recipe.insert(k.clone(), v.to_string().trim_matches('"').to_owned());
        }
    }
    recipe.insert("budget_min".into(), args.budget_min.to_string());
    recipe.insert("seed".into(), args.seed.to_string());
    recipe.insert("val_fraction".into(), args.val_fraction.to_string());
    let lineage = Lineage {
        source: format!("wayfaster learn ({})", crate::recording::library()),
        from: Some(args.from.display().to_string()),
        data: labelled.iter().map(|p| p.display().to_string()).collect(),
        recipe,
        stored_utc: humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string(),
    };
    let path = store.import(&onnx, &args.out, &lineage)?;
    let store_s = t.elapsed().as_secs_f64();
    let verdict = card["verdict"].as_str().unwrap_or("not shown").to_owned();
    if args.use_if_better && verdict == "better" {
        store.set_current(&args.out)?;
    }
    let timings = &card["timings_s"];
    let secs = |k: &str| timings[k].as_f64().unwrap_or(f64::NAN);
    let d = &card["difference"];
    println!("stored {}: {}", args.out, path.display());
    println!(
        "verdict: {verdict} (held-out MAE new − current {:+.4}, 95 % interval {:+.4} to {:+.4})",
        d["diff"].as_f64().unwrap_or(f64::NAN),
        d["lo"].as_f64().unwrap_or(f64::NAN),
        d["hi"].as_f64().unwrap_or(f64::NAN)
    );
    println!(
        "wall time: labelling {labelling_s:.1} s, dataset {:.1} s, training {:.1} s, evaluation \
         {:.1} s, store {store_s:.1} s; {:.1} s in all",
        secs("dataset"),
        secs("training"),
        secs("evaluation"),
        started.elapsed().as_secs_f64()
    );
    if store.current().as_deref() == Some(args.out.as_str()) {
        println!("{} is now the current model", args.out);
    } else {
        println!(
            "switch to it with `wayfaster models use {}` or the console's Models panel",
            args.out
        );
    }
    let _ = std::fs::remove_dir_all(&model_dir);
    super::bench::print_summary(&serde_json::json!({
        "learn": args.out,
        "verdict": verdict,
        "stored": path,
        "drives": labelled.len(),
        "skipped": skipped,
        "timings_s": {
            "labelling": labelling_s,
            "dataset": timings["dataset"],
            "training": timings["training"],
            "evaluation": timings["evaluation"],
            "store": store_s,
            "total": started.elapsed().as_secs_f64(),
        },
        "package": summary,
    }));
    Ok(())
}
