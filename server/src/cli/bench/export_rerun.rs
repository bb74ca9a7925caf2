//! `wayfaster bench export-rerun RECORDING`: `wayfaster export rerun` of a recording (a
//! ten-minute one for the figure the issue asks for) into a temporary folder: the seconds, the
//! CPU seconds, the peak resident memory, the `.rrd` size and the machine's load while it ran.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;

use super::import::{peak_rss_mb, process_cpu_s};
use crate::export::rerun;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording to export (for example a ten-minute `wayfaster sim record`).
    recording: PathBuf,
    /// The folder of the temporary output (default: the system's temporary folder).
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Keep the `.rrd` at this path instead of removing it.
    #[arg(long)]
    keep: Option<PathBuf>,
}

/// The 1-minute load average and the number of CPUs.
fn load() -> (f64, usize) {
    let l = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN);
    (
        l,
        std::thread::available_parallelism().map_or(0, |n| n.get()),
    )
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let info = crate::recording::reader::read_info_bounded(&args.recording)
        .with_context(|| format!("reading {}", args.recording.display()))?;
    let tmp = match &args.dir {
        Some(d) => tempfile::tempdir_in(d),
        None => tempfile::tempdir(),
    }
    .context("making the temporary folder")?;
    let out = args
        .keep
        .clone()
        .unwrap_or_else(|| tmp.path().join("bench.rrd"));
    let (load_before, cpus) = load();
    let cpu0 = process_cpu_s().unwrap_or(f64::NAN);
    let t0 = Instant::now();
    let s = rerun::export_file(&args.recording, &out, &mut |_| {})?;
    let seconds = t0.elapsed().as_secs_f64();
    let cpu_s = process_cpu_s().unwrap_or(f64::NAN) - cpu0;
    let peak_mb = peak_rss_mb().unwrap_or(f64::NAN);
    let (load_after, _) = load();
    let speedup = info.duration_s / seconds;
    println!(
        "exported {} ({:.0} s of drive, {:.0} MB, {} messages, {} camera frames) in {seconds:.1} s \
         ({speedup:.0}× the drive's duration; {cpu_s:.1} CPU-s in all threads); peak RSS \
         {peak_mb:.0} MB; .rrd {:.0} MB; load average {load_before:.2} before, {load_after:.2} \
         after, on {cpus} CPUs",
        args.recording.display(),
        info.duration_s,
        s.bytes_read as f64 / 1e6,
        s.messages,
        s.frames,
        s.rrd_bytes as f64 / 1e6,
    );
    super::print_summary(&serde_json::json!({
        "bench": "export-rerun",
        "recording_s": info.duration_s,
        "recording_mb": s.bytes_read as f64 / 1e6,
        "messages": s.messages,
        "frames": s.frames,
        "seconds": seconds,
        "x_real_time": speedup,
        "cpu_s": cpu_s,
        "peak_rss_mb": peak_mb,
        "rrd_mb": s.rrd_bytes as f64 / 1e6,
        "complete": s.complete,
        "load_before": load_before,
        "load_after": load_after,
        "cpus": cpus,
    }));
    Ok(())
}
