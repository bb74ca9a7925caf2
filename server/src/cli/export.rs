//! `wayfaster export rerun IN.mcap [--out OUT.rrd]`: a recording in Rerun's format, for the
//! deep review (camera with depth in 3-D, BEV maps in the world, rollouts, time series on one
//! timeline). It prints a progress bar on stderr and what it wrote.

use std::path::PathBuf;

use anyhow::Context as _;

use crate::export::rerun::{self, Summary};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    which: Which,
}

#[derive(Debug, clap::Subcommand)]
enum Which {
    /// A Rerun `.rrd` (open it with `rerun FILE.rrd` or the web viewer; rerun-sdk 0.36).
    Rerun(RerunArgs),
}

#[derive(Debug, clap::Args)]
pub struct RerunArgs {
    /// The recording (MCAP, as `wayfaster run`, `sim record`, `label` or `import` write it).
    pub recording: PathBuf,
    /// Where the `.rrd` goes (default: the recording's name with `.rrd`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// A progress bar over the recording's bytes on stderr (hidden when stderr is not a terminal).
pub fn progress_bar(total: u64) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total);
    bar.set_draw_target(indicatif::ProgressDrawTarget::stderr_with_hz(5));
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} exporting [{bar:40}] {bytes}/{total_bytes} ({bytes_per_sec}, {eta} left)",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// Exports `input` to `out` with a progress bar.
pub fn export_with_bar(input: &std::path::Path, out: &std::path::Path) -> anyhow::Result<Summary> {
    let total = std::fs::metadata(input)
        .with_context(|| format!("opening {}", input.display()))?
        .len();
    let bar = progress_bar(total);
    let summary = rerun::export_file(input, out, &mut |done| bar.set_position(done));
    bar.finish_and_clear();
    summary
}

/// The lines a person reads after an export.
pub fn describe(input: &std::path::Path, s: &Summary) -> String {
    let mut lines = Vec::new();
    if let Some(cut) = &s.cut {
        lines.push(format!(
            "warning: {} is cut short; exported up to its last complete chunk ({cut})",
            input.display()
        ));
    } else if !s.complete {
        lines.push(format!(
            "warning: {} has no footer (unfinished); exported every message it holds",
            input.display()
        ));
    }
    if s.frames == 0 {
        lines.push("note: no camera frames in this recording".into());
    }
    if !s
        .entities
        .keys()
        .any(|k| k.starts_with("labels") || k == "world/labels")
    {
        lines.push(
            "note: no labels (/labels/traction); `wayfaster label` adds them to a copy".into(),
        );
    }
    lines.push(format!(
        "wrote {} ({:.1} MB): {} messages, {} camera frames, {} entities ({} messages not shown)",
        s.out.display(),
        s.rrd_bytes as f64 / 1e6,
        s.messages,
        s.frames,
        s.entities.len(),
        s.skipped,
    ));
    lines.join("\n")
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    match &args.which {
        Which::Rerun(a) => {
            let out = a
                .out
                .clone()
                .unwrap_or_else(|| rerun::default_out(&a.recording));
            if out == a.recording {
                anyhow::bail!("--out {} is the recording itself", out.display());
            }
            let s = export_with_bar(&a.recording, &out)?;
            println!("{}", describe(&a.recording, &s));
            Ok(())
        }
    }
}
