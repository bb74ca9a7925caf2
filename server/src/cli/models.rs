//! `wayfaster models list|show|use|import|export`: the model store ([`crate::store`]). The
//! first call puts the shipped model into an empty store.

use std::path::PathBuf;

use anyhow::Context;
use clap::Subcommand;

use crate::store::{Lineage, Store};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The store's folder (default: `WAYFASTER_MODEL_STORE`, else
    /// `$XDG_DATA_HOME/wayfaster/models`, else `~/.local/share/wayfaster/models`).
    #[arg(long, global = true)]
    store: Option<PathBuf>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// The models in the store, the current one marked `*`.
    List {
        /// JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// One model: its files checked against its manifest, its lineage and its card.
    Show { name: String },
    /// Make a model the current one.
    Use { name: String },
    /// Put a model (its whole-network `.onnx`, with its parts and `<stem>.eval.md` card beside
    /// it) into the store.
    Import {
        model: PathBuf,
        /// The name in the store (default: the file's stem).
        #[arg(long)]
        name: Option<String>,
        /// The model it was fine-tuned from, for its lineage.
        #[arg(long)]
        from: Option<String>,
    },
    /// Copy a model out of the store (verified first), ready for another machine's import.
    Export {
        name: String,
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn main(args: &Args) -> anyhow::Result<()> {
    let store = Store::at(args.store.clone().unwrap_or_else(Store::default_root));
    if let Some(path) = store.install_shipped(&crate::perception::default_model())? {
        eprintln!(
            "installed the shipped model into the store: {}",
            path.display()
        );
    }
    match &args.cmd {
        Cmd::List { json } => {
            let list = store.list()?;
            if *json {
                println!("{}", serde_json::to_string_pretty(&list)?);
                return Ok(());
            }
            println!("store: {}", store.root().display());
            if list.is_empty() {
                println!("(no model)");
            }
            for m in list {
                println!(
                    "{} {:<24} {:>6.1} MB  {}  from {}{}",
                    if m.current { "*" } else { " " },
                    m.name,
                    m.size_bytes as f64 / 1e6,
                    m.lineage.stored_utc,
                    m.lineage.from.as_deref().unwrap_or("-"),
                    if m.has_card { "" } else { "  (no card)" }
                );
            }
        }
        Cmd::Show { name } => {
            store.verify(name)?;
            let m = store
                .list()?
                .into_iter()
                .find(|m| &m.name == name)
                .context("the model went away")?;
            println!(
                "{} ({}): every file matches its sha256",
                m.name,
                m.path.display()
            );
            println!("{}", serde_json::to_string_pretty(&m.lineage)?);
            match store.card(name)? {
                Some(card) => println!("\n{card}"),
                None => println!("\n(no evaluation card)"),
            }
        }
        Cmd::Use { name } => {
            store.set_current(name)?;
            println!("current model: {name}");
        }
        Cmd::Import { model, name, from } => {
            let name = match name {
                Some(n) => n.clone(),
                None => model
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .context("the model file has no name")?,
            };
            let lineage = Lineage {
                source: model.display().to_string(),
                from: from.clone(),
                stored_utc: humantime::format_rfc3339_seconds(std::time::SystemTime::now())
                    .to_string(),
                ..Lineage::default()
            };
            let path = store.import(model, &name, &lineage)?;
            println!("stored {name}: {}", path.display());
        }
        Cmd::Export { name, out } => {
            let path = store.export(name, out)?;
            println!("exported {name}: {}", path.display());
        }
    }
    Ok(())
}
