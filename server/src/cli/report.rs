//! `wayfaster report`: a recording's mission report as one self-contained HTML page (or JSON),
//! or two recordings side by side.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context as _;

use crate::review::{Story, report};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording; with a second one, the report compares them (B against A).
    #[arg(required = true, num_args = 1..=2)]
    pub recordings: Vec<PathBuf>,
    /// Where the HTML goes (default: the recording's name with `.html`; `-` for standard
    /// output).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print JSON to standard output instead (of one recording, or `[A, B]` for two).
    #[arg(long)]
    pub json: bool,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let stories = args
        .recordings
        .iter()
        .map(|p| Story::read(p).with_context(|| format!("reading {}", p.display())))
        .collect::<anyhow::Result<Vec<_>>>()?;
    for s in &stories {
        for m in &s.missing {
            eprintln!("{}: {m}", s.name);
        }
    }
    if args.json {
        let v = match stories.as_slice() {
            [a] => report::json(a),
            [a, b] => serde_json::json!([report::json(a), report::json(b)]),
            _ => anyhow::bail!("give one or two recordings"),
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let html = match stories.as_slice() {
        [a] => report::html(a),
        [a, b] => report::compare_html(a, b),
        _ => anyhow::bail!("give one or two recordings"),
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.recordings[0].with_extension("html"));
    if out.as_os_str() == "-" {
        std::io::stdout().write_all(html.as_bytes())?;
        return Ok(());
    }
    // Written beside the target and renamed, so a reader never sees half a page.
    let tmp = out.with_extension("html.part");
    std::fs::write(&tmp, &html).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &out).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {} ({} kB)", out.display(), html.len() / 1024);
    Ok(())
}
