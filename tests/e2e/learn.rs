//! `wayfaster learn` end to end on drives made here: short sim drives on `wet-meadow` (a
//! scenario the shipped model never trained on), one of them copied without its GNSS by the
//! official `mcap` Python package. The real binary labels them, the training package fine-tunes
//! the shipped model for a few seconds and writes the card, and the model enters a store in a
//! temporary folder. A run killed half-way leaves no model behind and a rerun completes; bad
//! input (no drives, one drive, a `--from` of another config, a read-only store) is refused
//! with its reason and the store unchanged.

use std::io::{BufRead as _, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use e2e::{binary, python};
use serde_json::Value;

fn scratch(name: &str) -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("wayfaster-learn-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

/// `wayfaster ARGS` to its end: (success, stdout, stderr).
fn wayfaster(args: &[&str], dir: &Path) -> anyhow::Result<(bool, String, String)> {
    let out = Command::new(binary()?)
        .args(args)
        .current_dir(dir)
        .env("XDG_RUNTIME_DIR", "/tmp")
        .env("WAYFASTER_MODEL_STORE", dir.join("unused-store"))
        .output()
        .context("running wayfaster")?;
    Ok((
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    ))
}

/// Records a short drive on wet-meadow.
fn drive(dir: &Path, seed: u32) -> anyhow::Result<PathBuf> {
    let out = dir.join(format!("wet-meadow-{seed}.mcap"));
    let seed = seed.to_string();
    let args = [
        "sim",
        "record",
        "--scenario",
        "wet-meadow",
        "--perception",
        "oracle",
        "--explore",
        "--duration-s",
        "30",
        "--seed",
        &seed,
        "--out",
    ];
    let mut all: Vec<&str> = args.to_vec();
    let shown = out.to_string_lossy().into_owned();
    all.push(&shown);
    let (ok, stdout, stderr) = wayfaster(&all, dir)?;
    anyhow::ensure!(ok, "sim record failed: {stdout}{stderr}");
    Ok(out)
}

/// A copy of `input` without its `/raw/gnss` channel, written by the official `mcap` reader
/// and writer.
fn without_gnss(input: &Path, out: &Path) -> anyhow::Result<()> {
    let script = r#"
import sys
from mcap.reader import make_reader
from mcap.writer import Writer
with open(sys.argv[1], "rb") as f, open(sys.argv[2], "wb") as g:
    r = make_reader(f)
    w = Writer(g)
    w.start()
    schemas, channels = {}, {}
    for schema, channel, msg in r.iter_messages():
        if channel.topic == "/raw/gnss":
            continue
        if channel.id not in channels:
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                      schemas[schema.id], dict(channel.metadata))
        w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time)
    w.finish()
"#;
    let status = Command::new(python())
        .args(["-c", script])
        .arg(input)
        .arg(out)
        .status()
        .context("running the mcap package (set WAYFASTER_VENV)")?;
    anyhow::ensure!(status.success(), "copying without GNSS failed");
    Ok(())
}

/// The store's models, by `wayfaster models list --json`.
fn listed(store: &Path, dir: &Path) -> anyhow::Result<Vec<Value>> {
    let store = store.to_string_lossy().into_owned();
    let (ok, stdout, stderr) = wayfaster(&["models", "--store", &store, "list", "--json"], dir)?;
    anyhow::ensure!(ok, "models list failed: {stderr}");
    let v: Value = serde_json::from_str(&stdout).context("models list --json")?;
    Ok(v.as_array().cloned().unwrap_or_default())
}

/// Files under `store` other than its models' own folders (a half model, a leftover).
fn store_names(store: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(store)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// The `learn` arguments for `drives` into `store`, for the model `name`.
fn learn_args(drives: &[PathBuf], store: &Path, work: &Path, name: &str) -> Vec<String> {
    let mut a: Vec<String> = vec!["learn".into()];
    a.extend(drives.iter().map(|d| d.to_string_lossy().into_owned()));
    for (k, v) in [
        ("--from", "lite"),
        ("--out", name),
        ("--budget-min", "0.1"),
        ("--max-eval-samples", "8"),
        ("--val-fraction", "0.34"),
    ] {
        a.push(k.into());
        a.push(v.into());
    }
    a.push("--store".into());
    a.push(store.to_string_lossy().into_owned());
    a.push("--work".into());
    a.push(work.to_string_lossy().into_owned());
    a
}

#[test]
fn learn_labels_fine_tunes_and_stores_a_model_with_its_card() -> anyhow::Result<()> {
    let dir = scratch("learn")?;
    let drives: Vec<PathBuf> = [1, 2, 3]
        .into_iter()
        .map(|s| drive(&dir, s))
        .collect::<anyhow::Result<_>>()?;
    let no_gnss = dir.join("no-gnss.mcap");
    without_gnss(&drives[0], &no_gnss)?;
    let store = dir.join("store");
    let work = dir.join("work");
    let mut all = drives.clone();
    all.push(no_gnss.clone());

    // A run killed during training leaves no model in the store.
    let args = learn_args(&all, &store, &work, "meadow-1");
    let mut child = Command::new(binary()?)
        .args(&args)
        .current_dir(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let err = child.stderr.take().context("stderr")?;
    let started = Instant::now();
    let mut training = false;
    for line in BufReader::new(err).lines() {
        let line = line?;
        if line.contains("[learn] 2/3") {
            training = true;
        }
        if training && (line.contains("[train]") || started.elapsed() > Duration::from_secs(240)) {
            break;
        }
    }
    anyhow::ensure!(training, "learn never reached its training step");
    child.kill()?;
    let _ = child.wait();
    // The training package sees its parent go and stops too.
    std::thread::sleep(Duration::from_secs(3));
    assert!(
        listed(&store, &dir)?
            .iter()
            .all(|m| m["name"] != "meadow-1"),
        "a killed run stored its model"
    );
    assert!(
        store_names(&store)
            .iter()
            .all(|n| !n.starts_with(".incoming")),
        "{:?}",
        store_names(&store)
    );

    // The rerun completes: the labelled copies are reused and the model is stored with its card.
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let (ok, stdout, stderr) = wayfaster(&refs, &dir)?;
    anyhow::ensure!(ok, "learn failed: {stdout}\n{stderr}");
    assert!(
        stderr.contains("no-gnss.mcap") && stderr.contains("GNSS"),
        "the drive without GNSS is named as skipped: {stderr}"
    );
    let summary: Value = serde_json::from_str(stdout.lines().last().unwrap_or_default())
        .with_context(|| format!("learn's summary line: {stdout}"))?;
    assert_eq!(summary["learn"], "meadow-1", "{summary}");
    assert_eq!(summary["drives"], 3, "{summary}");
    for step in ["labelling", "dataset", "training", "evaluation"] {
        assert!(summary["timings_s"][step].is_number(), "{step}: {summary}");
    }
    let models = listed(&store, &dir)?;
    let m = models
        .iter()
        .find(|m| m["name"] == "meadow-1")
        .with_context(|| format!("meadow-1 not listed: {models:?}"))?;
    assert_eq!(m["has_card"], true, "{m}");
    assert_eq!(m["lineage"]["from"], "lite", "{m}");
    assert_eq!(
        m["lineage"]["data"].as_array().map(Vec::len),
        Some(3),
        "{m}"
    );
    let folder = store.join("meadow-1");
    let card: Value = serde_json::from_slice(&std::fs::read(folder.join("card.json"))?)?;
    let verdict = card["verdict"].as_str().unwrap_or_default();
    assert!(
        ["better", "worse", "not shown"].contains(&verdict),
        "{card}"
    );
    let (lo, hi) = (
        card["difference"]["lo"].as_f64().unwrap_or(f64::NAN),
        card["difference"]["hi"].as_f64().unwrap_or(f64::NAN),
    );
    assert!(lo <= hi, "{card}");
    if lo < 0.0 && hi > 0.0 {
        assert_eq!(
            verdict, "not shown",
            "an interval across zero proves nothing"
        );
    }
    assert!(folder.join("curve.png").is_file());
    let md = std::fs::read_to_string(folder.join("card.md"))?;
    assert!(md.contains(verdict), "the card states its verdict: {md}");
    let store_s = store.to_string_lossy().into_owned();
    let (ok, shown, err) = wayfaster(&["models", "--store", &store_s, "show", "meadow-1"], &dir)?;
    assert!(
        ok && shown.contains("every file matches its sha256"),
        "{shown}{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[test]
fn learn_refuses_bad_input_and_leaves_the_store_unchanged() -> anyhow::Result<()> {
    let dir = scratch("bad")?;
    let store = dir.join("store");
    let work = dir.join("work");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty)?;
    // The first use of a store installs the shipped model; the checks start after it.
    listed(&store, &dir)?;
    let check = |args: Vec<String>, want: &str| -> anyhow::Result<()> {
        let before = store_names(&store);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let (ok, stdout, stderr) = wayfaster(&refs, &dir)?;
        if ok {
            bail!("{args:?} was accepted: {stdout}");
        }
        assert!(stderr.contains(want), "{args:?}: want {want:?} in {stderr}");
        assert_eq!(store_names(&store), before, "{args:?} changed the store");
        Ok(())
    };
    check(
        learn_args(std::slice::from_ref(&empty), &store, &work, "m"),
        "no drives",
    )?;
    let one = drive(&dir, 4)?;
    check(
        learn_args(std::slice::from_ref(&one), &store, &work, "m"),
        "at least two",
    )?;
    let two = drive(&dir, 5)?;
    let mut other = learn_args(&[one.clone(), two.clone()], &store, &work, "m");
    other.extend(["--config".into(), "paper".into()]);
    check(other, "config")?;
    check(
        learn_args(&[one.clone(), two.clone()], &store, &work, "bad/name"),
        "not allowed",
    )?;

    // A read-only disk: a tmpfs mounted read-only in a mount namespace of our own.
    let ro = dir.join("ro");
    std::fs::create_dir_all(&ro)?;
    let mut line = format!(
        "mount -t tmpfs -o ro tmpfs {} && exec {}",
        ro.display(),
        binary()?.display()
    );
    for a in learn_args(&[one, two], &ro.join("store"), &work, "m") {
        line.push_str(&format!(" '{a}'"));
    }
    let out = Command::new("unshare")
        .args(["-m", "sh", "-c", &line])
        .current_dir(&dir)
        .output();
    match out {
        Ok(o) if String::from_utf8_lossy(&o.stderr).contains("mount:") => {
            eprintln!(
                "skipped the read-only disk: no mount namespace here ({})",
                String::from_utf8_lossy(&o.stderr).trim()
            );
        }
        Ok(o) => {
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(!o.status.success(), "a read-only store was accepted");
            assert!(
                err.contains("cannot be created") || err.contains("not writable"),
                "{err}"
            );
            assert!(err.contains("Read-only file system"), "{err}");
        }
        Err(e) => eprintln!("skipped the read-only disk: no unshare ({e})"),
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
