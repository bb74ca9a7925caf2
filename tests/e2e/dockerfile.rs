//! The container's facts that can be checked without a Docker daemon (CI has none, so no test
//! builds the image): the base images carry a Node new enough for vite, the image carries the
//! ONNX Runtime library of the version the Python environment pins and points `ort` at it, the
//! recordings live on a volume, the server runs as an unprivileged user, stops on SIGTERM (which
//! `recording.rs` tests) and has a health check.

use std::path::Path;

use anyhow::{Context, ensure};

fn read(rel: &str) -> anyhow::Result<String> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel);
    std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))
}

/// The instructions of a Dockerfile, with continuation lines joined.
fn instructions(text: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut current = String::new();
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with('#') || t.is_empty() && current.is_empty() {
            continue;
        }
        match t.strip_suffix('\\') {
            Some(part) => {
                current.push_str(part);
                current.push(' ');
            }
            None => {
                current.push_str(t);
                let (op, rest) = current.split_once(' ').unwrap_or((&current, ""));
                out.push((op.to_uppercase(), rest.trim().to_owned()));
                current.clear();
            }
        }
    }
    out
}

#[test]
fn the_dockerfile_says_what_the_image_needs() -> anyhow::Result<()> {
    let ins = instructions(&read("Dockerfile")?);
    let all = |op: &str| -> Vec<&str> {
        ins.iter()
            .filter(|(o, _)| o == op)
            .map(|(_, v)| v.as_str())
            .collect()
    };
    // Debian trixie's nodejs is 20.19 (bookworm's is 18, older than vite 8 takes).
    let froms = all("FROM");
    ensure!(froms.len() == 2, "two stages: {froms:?}");
    ensure!(
        froms.iter().all(|f| f.contains("trixie")),
        "every stage on trixie: {froms:?}"
    );
    // The ONNX Runtime library: the version the Python environment pins, copied into the image,
    // and `ORT_DYLIB_PATH` naming it.
    let pin = read("models/requirements.txt")?
        .lines()
        .find_map(|l| l.trim().strip_prefix("onnxruntime==").map(str::to_owned))
        .context("models/requirements.txt pins no onnxruntime")?;
    let env = all("ENV").join(" ");
    let ort = env
        .split_whitespace()
        .find_map(|kv| kv.strip_prefix("ORT_DYLIB_PATH="))
        .context("no ORT_DYLIB_PATH in the image")?;
    ensure!(
        ort.ends_with(&format!("libonnxruntime.so.{pin}")),
        "{ort} is not the pinned {pin}"
    );
    let ort_dir = Path::new(ort).parent().map(|p| p.display().to_string());
    let runs = all("RUN").join(" ");
    ensure!(
        runs.contains(&format!("onnxruntime=={pin}")),
        "the build stage fetches another onnxruntime than {pin}"
    );
    ensure!(
        all("COPY")
            .iter()
            .any(|c| c.starts_with("--from=build")
                && ort_dir.as_deref().is_some_and(|d| c.ends_with(d))),
        "the library's folder {ort_dir:?} is not copied into the runtime stage"
    );
    // Recordings on a volume, an unprivileged user, SIGTERM, a health check.
    let volumes = all("VOLUME").join(" ");
    ensure!(volumes.contains("/data"), "no volume for /data: {volumes}");
    ensure!(
        env.contains("WAYFASTER_RECORDINGS=/data/"),
        "the recordings are not on the volume: {env}"
    );
    let users = all("USER");
    ensure!(
        users.last().is_some_and(|u| *u != "root" && *u != "0"),
        "the server runs as root: {users:?}"
    );
    ensure!(all("STOPSIGNAL") == ["SIGTERM"], "stop signal");
    ensure!(
        all("HEALTHCHECK").iter().any(|h| h.contains("/api/health")),
        "no health check on /api/health"
    );
    Ok(())
}
