//! `wayfaster recover FILE`: repairs a recording left unfinished by a crash, keeping every
//! complete chunk.

use std::path::PathBuf;

use anyhow::Context as _;

use crate::recording;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording to repair.
    pub file: PathBuf,
    /// Where to write the repaired file (default: replace FILE, by rename).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let report = recording::recover_file(&args.file, args.out.as_deref())
        .with_context(|| format!("recovering {}", args.file.display()))?;
    println!("{report}");
    Ok(())
}
