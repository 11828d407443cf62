//! A recorded flight read back: every channel's messages as JSON, the metadata and the
//! attachments. Strict: a file that is not MCAP, is cut short (no footer: a recorder killed
//! mid-flight, a copy interrupted) or holds no quadstack channels is refused with the
//! reason, naming the file.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::Value;

/// The MCAP magic that starts and ends every file.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Why a file could not be read as a recorded flight.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file (it does not start with the MCAP magic)")]
    NotMcap { path: String },
    #[error("{path}: truncated: the MCAP file ends before its footer ({detail}); a recording that was cut short")]
    Truncated { path: String, detail: String },
    #[error("{path}: a malformed MCAP file: {detail}")]
    Malformed { path: String, detail: String },
    #[error("{path}: an MCAP file but not a quadstack flight: no `/state` channel (profile `{profile}`, channels: {channels})")]
    Foreign {
        path: String,
        profile: String,
        channels: String,
    },
}

/// One channel of a recorded flight.
#[derive(Debug, Clone, Default)]
pub struct Channel {
    /// Its schema's name (the versioned type name, or a Foxglove schema).
    pub schema: String,
    /// (log time [ns], message).
    pub messages: Vec<(u64, Value)>,
}

/// A recorded flight.
#[derive(Debug, Clone, Default)]
pub struct Flight {
    pub profile: String,
    pub channels: BTreeMap<String, Channel>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// (name, media type, bytes).
    pub attachments: Vec<(String, String, Vec<u8>)>,
}

impl Flight {
    /// The messages of a channel (none if it is absent).
    pub fn messages(&self, channel: &str) -> &[(u64, Value)] {
        self.channels
            .get(channel)
            .map_or(&[][..], |c| c.messages.as_slice())
    }
}

/// Read a recorded flight.
pub fn read(path: &Path) -> Result<Flight, ReadError> {
    let p = path.display().to_string();
    let buf = std::fs::read(path).map_err(|source| ReadError::Io {
        path: p.clone(),
        source,
    })?;
    parse(&buf, &p)
}

/// [`read`] of bytes; `path` names them in errors.
pub fn parse(buf: &[u8], path: &str) -> Result<Flight, ReadError> {
    let path = path.to_string();
    if !buf.starts_with(MAGIC) {
        return Err(ReadError::NotMcap { path });
    }
    if !buf.ends_with(MAGIC) || buf.len() < 2 * MAGIC.len() {
        return Err(ReadError::Truncated {
            path,
            detail: format!("{} bytes, no closing magic", buf.len()),
        });
    }
    let malformed = |e: mcap::McapError| ReadError::Malformed {
        path: path.clone(),
        detail: e.to_string(),
    };
    let mut f = Flight::default();
    for m in mcap::MessageStream::new(buf).map_err(malformed)? {
        let m = m.map_err(malformed)?;
        let c = f
            .channels
            .entry(m.channel.topic.clone())
            .or_insert_with(|| Channel {
                schema: m
                    .channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                messages: Vec::new(),
            });
        let v: Value = serde_json::from_slice(&m.data).map_err(|e| ReadError::Malformed {
            path: path.clone(),
            detail: format!("a message on {} is not JSON: {e}", m.channel.topic),
        })?;
        c.messages.push((m.log_time, v));
    }
    if let Some(s) = mcap::Summary::read(buf).map_err(malformed)? {
        for i in &s.metadata_indexes {
            let md = mcap::read::metadata(buf, i).map_err(malformed)?;
            f.metadata.insert(md.name, md.metadata);
        }
        for i in &s.attachment_indexes {
            let a = mcap::read::attachment(buf, i).map_err(malformed)?;
            f.attachments
                .push((a.name, a.media_type, a.data.into_owned()));
        }
    }
    f.profile = header_profile(buf).unwrap_or_default();
    if !f.channels.contains_key("/state") {
        return Err(ReadError::Foreign {
            path,
            profile: f.profile,
            channels: if f.channels.is_empty() {
                "none".into()
            } else {
                f.channels.keys().cloned().collect::<Vec<_>>().join(", ")
            },
        });
    }
    Ok(f)
}

fn header_profile(buf: &[u8]) -> Option<String> {
    for r in mcap::read::LinearReader::new(buf).ok()? {
        if let Ok(mcap::records::Record::Header(h)) = r {
            return Some(h.profile);
        }
    }
    None
}
