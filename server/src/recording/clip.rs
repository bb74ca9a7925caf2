//! A part of a recording as a recording of its own: every schema, channel and metadata record
//! (so the clip keeps the session, the parameters and the channels' schemas), and the messages
//! and attachments whose log time lies in the range. Streamed in and out: memory holds one
//! chunk of the input and one of the output.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use mcap::records::Record;

use super::RecordingError;
use super::reader::stream_records;

/// What a clip holds.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ClipStats {
    pub messages: u64,
    pub bytes: u64,
}

/// Writes the part of `input` with log times in `[from_ns, to_ns]` to `output` (created; it
/// must not exist).
pub fn clip(
    input: &Path,
    output: &Path,
    from_ns: u64,
    to_ns: u64,
) -> Result<ClipStats, RecordingError> {
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(output)
        .map_err(|e| RecordingError::io(output, e))?;
    let mcap_err = |e: mcap::McapError| RecordingError::mcap(output, e);
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("wayfaster")
        .create(BufWriter::new(file))
        .map_err(mcap_err)?;
    let mut schemas: BTreeMap<u16, u16> = BTreeMap::new();
    let mut channels: BTreeMap<u16, u16> = BTreeMap::new();
    let mut messages = 0_u64;
    let mut failed: Option<mcap::McapError> = None;
    stream_records(input, &mut |_| {}, &mut |record| {
        if failed.is_some() {
            return;
        }
        let step = match record {
            Record::Schema { header, data } => w
                .add_schema(&header.name, &header.encoding, &data)
                .map(|id| {
                    schemas.insert(header.id, id);
                }),
            Record::Channel(c) => {
                let schema = if c.schema_id == 0 {
                    Some(0)
                } else {
                    schemas.get(&c.schema_id).copied()
                };
                match schema {
                    Some(s) => w
                        .add_channel(s, &c.topic, &c.message_encoding, &c.metadata)
                        .map(|id| {
                            channels.insert(c.id, id);
                        }),
                    None => Ok(()),
                }
            }
            Record::Message { header, data } if (from_ns..=to_ns).contains(&header.log_time) => {
                match channels.get(&header.channel_id) {
                    Some(&id) => {
                        messages += 1;
                        w.write_to_known_channel(
                            &mcap::records::MessageHeader {
                                channel_id: id,
                                ..header
                            },
                            &data,
                        )
                    }
                    None => Ok(()),
                }
            }
            Record::Metadata(m) => w.write_metadata(&m),
            Record::Attachment { header, data, .. }
                if (from_ns..=to_ns).contains(&header.log_time) =>
            {
                w.attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })
            }
            _ => Ok(()),
        };
        if let Err(e) = step {
            failed = Some(e);
        }
    })
    .map_err(|e| RecordingError::io(input, e))?;
    if let Some(e) = failed {
        return Err(mcap_err(e));
    }
    w.finish().map_err(mcap_err)?;
    drop(w);
    let bytes = std::fs::metadata(output)
        .map_err(|e| RecordingError::io(output, e))?
        .len();
    Ok(ClipStats { messages, bytes })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::{ChannelSpec, Recorder, RecorderConfig, Recording, SessionInfo};

    #[test]
    fn a_clip_keeps_the_range_and_every_channel_and_record() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("r.mcap");
        let config = RecorderConfig {
            max_chunk_bytes: 2048,
            sync_on_flush: false,
            ..RecorderConfig::default()
        };
        let session = SessionInfo {
            scenario: "belltower".into(),
            ..SessionInfo::default()
        };
        let mut rec = Recorder::create(&path, &session, config).expect("create");
        let a = rec
            .add_channel(&ChannelSpec::json("/robot/state", "s", "{}"))
            .expect("a");
        let t0 = std::time::Instant::now();
        for i in 0..100_u64 {
            rec.write(a, i * 100_000_000, b"{}", t0).expect("write");
        }
        rec.finish().expect("finish");
        let out = dir.path().join("clip.mcap");
        let st = clip(&path, &out, 2_000_000_000, 4_000_000_000).expect("clip");
        assert_eq!(st.messages, 21);
        let c = Recording::open(&out).expect("open");
        assert!(c.is_complete());
        let times: Vec<u64> = c.messages().map(|m| m.log_time).collect();
        assert_eq!(times.first(), Some(&2_000_000_000));
        assert_eq!(times.last(), Some(&4_000_000_000));
        assert_eq!(c.info().scenario, "belltower", "the session record is kept");
        // An existing output is not overwritten.
        assert!(clip(&path, &out, 0, 1).is_err());
    }
}
