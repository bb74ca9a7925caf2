//! Rerun (`.rrd`) export of a recording, and the live Rerun sink.
//!
//! [`export_file`] streams an MCAP recording message by message (the recording reader's
//! [`stream_records`], one chunk in memory) through a [`Converter`] onto a Rerun recording
//! stream that writes the `.rrd`; the SDK's batcher bounds what is in flight (100 MB), so
//! memory does not grow with the recording's length. A file cut short (a crash) is exported up
//! to its last complete chunk and the summary says where it stopped. [`live::RerunSink`] feeds
//! the same converter from a running pipeline.
//!
//! What goes where (entity paths, timelines, the opening layout) is [`layout`]'s; the camera
//! (pinhole, colour, depth, point cloud) is [`camera`]'s.

pub mod camera;
pub mod convert;
pub mod layout;
pub mod live;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use mcap::records::Record;

pub use convert::Converter;

use crate::recording::reader::stream_records;

/// The application id the viewer groups our recordings under.
pub const APPLICATION_ID: &str = "wayfaster";

/// What an export wrote.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// The `.rrd` written.
    pub out: PathBuf,
    /// Messages read from the recording.
    pub messages: u64,
    /// Of which nothing was shown (channels not converted, or undecodable payloads).
    pub skipped: u64,
    /// Rows logged per entity path.
    pub entities: BTreeMap<String, u64>,
    /// Camera frames (the `frame` timeline's last value).
    pub frames: i64,
    /// Whether the recording ended with its footer.
    pub complete: bool,
    /// Where and why reading stopped early, if it did (the export holds what came before).
    pub cut: Option<String>,
    /// Bytes of the recording read.
    pub bytes_read: u64,
    /// Size of the `.rrd`.
    pub rrd_bytes: u64,
}

/// The default output of `input`: the same name with `.rrd`.
pub fn default_out(input: &Path) -> PathBuf {
    input.with_extension("rrd")
}

/// Exports the recording at `input` to the `.rrd` at `out` (written beside it as `.part` and
/// renamed, so a reader never sees half a file); `progress` is told the bytes read so far.
pub fn export_file(
    input: &Path,
    out: &Path,
    progress: &mut dyn FnMut(u64),
) -> anyhow::Result<Summary> {
    // Opened first so that a missing or unreadable input fails before the output is made.
    std::fs::File::open(input).with_context(|| format!("opening {}", input.display()))?;
    let name = input
        .file_stem()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let part = out.with_extension("rrd.part");
    let rec = rerun::RecordingStreamBuilder::new(APPLICATION_ID)
        .recording_name(name)
        .with_blueprint(layout::blueprint())
        .save(&part)
        .with_context(|| format!("creating {}", part.display()))?;
    let mut conv = Converter::new(rec);
    let mut topics: HashMap<u16, String> = HashMap::new();
    let pass = stream_records(input, progress, &mut |record| match record {
        Record::Channel(c) => {
            conv.channel(&c.topic);
            topics.insert(c.id, c.topic.clone());
        }
        Record::Message { header, data } => {
            if let Some(topic) = topics.get(&header.channel_id) {
                conv.message(topic, header.log_time, &data);
            }
        }
        Record::Metadata(m) => conv.metadata(&m.name, &m.metadata),
        _ => {}
    });
    let pass = match pass {
        Ok(p) => p,
        Err(e) => {
            drop(conv);
            let _ = std::fs::remove_file(&part);
            return Err(e).with_context(|| format!("reading {}", input.display()));
        }
    };
    let summary = Summary {
        out: out.to_path_buf(),
        messages: pass.messages,
        skipped: conv.skipped,
        entities: conv.counts().clone(),
        frames: conv.frames(),
        complete: pass.complete,
        cut: pass.cut.clone(),
        bytes_read: pass.bytes,
        rrd_bytes: 0,
    };
    let flushed = conv.stream().flush_blocking();
    // Dropping the last handle closes the file sink, which writes the footer.
    drop(conv);
    if let Err(e) = flushed {
        let _ = std::fs::remove_file(&part);
        anyhow::bail!("writing {}: {e}", part.display());
    }
    std::fs::rename(&part, out).with_context(|| format!("writing {}", out.display()))?;
    let rrd_bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    Ok(Summary {
        rrd_bytes,
        ..summary
    })
}

#[cfg(test)]
mod tests;
