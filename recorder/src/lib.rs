//! The flight recorder's library: the stack's topics written as one MCAP file, and read back.
//!
//! Written by the `recorder` process (every topic of a running stack, `quadstack up
//! --record`) and by the in-process flights (`quadstack sim --record`, `compare --record`):
//! both hand the same messages ([`shared_types`]) to [`Log`], so a file has the same channels
//! whichever wrote it.
//!
//! | channel | schema | what |
//! |---|---|---|
//! | `/<topic>` (`/state`, `/thrust_vector_sp`, ...) | the message's JSON schema, named by its versioned type name | each message as JSON: the fields of `shared_types`, names with units, plus `timestamp` `{sec, nsec}`; text fields as strings, gains as `{name, value}` |
//! | `/tracking` | `quadstack.Tracking.v1` | the reference at each state's time and the error (NED) |
//! | `/vehicle/pose` | `foxglove.PoseInFrame` | the estimate, frame `ned` |
//! | `/truth/pose` | `foxglove.PoseInFrame` | the plant's true pose (built-in plant), frame `ned` |
//! | `/reference/pose` | `foxglove.PoseInFrame` | the reference position, frame `ned` |
//! | `/tf` | `foxglove.FrameTransform` | `world` (z up, east-north-up) → `ned`, once per second; `ned` → `base_link` (FRD) with each state |
//!
//! Log and publish times are the messages' own timestamps (flight time, ns from the
//! flight's start). Chunks are zstd-compressed. Metadata `quadstack` (what flew), `recorder`
//! (per channel: messages written and samples missed) and the deployment or scenario as an
//! attachment. A reader that falls behind a newest-value topic never sees some of its
//! samples: the writer of the log says how many per channel ([`Log::set_missed`], from the
//! topic's write counter), and [`Log::finish`] writes them in the `recorder` metadata.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use serde::Serialize;
use serde_json::{json, Map, Value};
use shared_types::Topic;

pub mod read;
pub use read::{read, Flight, ReadError};

/// The MCAP profile of our files (free-form; Foxglove reads any).
pub const PROFILE: &str = "quadstack";
/// Target uncompressed chunk size [bytes]: a chunk is compressed and written when it is this
/// large, so the recorder holds at most about this much in memory.
pub const CHUNK_BYTES: u64 = 1 << 20;
/// The metadata record naming a recording of PX4 SITL flying the built-in plant (`px4_sim
/// --law --record`): `quadstack px4 identify` writes its loop to `[px4_sitl_rate_loop]`.
pub const SITL_ON_PLANT: &str = "px4_sitl_on_plant";
/// Every how many nanoseconds of log time the static `world → ned` transform is repeated,
/// so a viewer that seeks into the file finds it within a second.
const STATIC_TF_EVERY_NS: u64 = 1_000_000_000;

/// What went wrong writing a log.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("creating {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("writing the MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("encoding a message as JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// What a finished log holds, per channel.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    /// Messages written per channel.
    pub messages: BTreeMap<String, u64>,
    /// Per channel read from a newest-value topic: samples its producer wrote that the
    /// reader never saw ([`Log::set_missed`]).
    pub missed: BTreeMap<String, u64>,
    /// Samples the recorder read but could not write in time (its writer's queue was full),
    /// all channels together ([`Log::set_dropped`]).
    pub dropped: u64,
    pub bytes: u64,
    /// Log time of the last message [ns].
    pub end_ns: u64,
}

impl Summary {
    pub fn missed_total(&self) -> u64 {
        self.missed.values().sum::<u64>() + self.dropped
    }
}

/// The channel of a topic: `/<name>`.
pub fn channel_of(topic: Topic) -> String {
    format!("/{}", topic.name())
}

/// The MCAP writer with the stack's channels.
pub struct Log<W: Write + Seek> {
    w: mcap::Writer<W>,
    /// channel → (id, messages written).
    channels: BTreeMap<String, (u16, u64)>,
    schemas: BTreeMap<String, u16>,
    missed: BTreeMap<String, u64>,
    dropped: u64,
    sequence: u32,
    next_static_tf_ns: u64,
    end_ns: u64,
}

impl Log<BufWriter<File>> {
    /// A new log at `path` (created or truncated).
    pub fn create(path: &Path) -> Result<Self, LogError> {
        let f = File::create(path).map_err(|source| LogError::Create {
            path: path.display().to_string(),
            source,
        })?;
        Self::new(BufWriter::new(f))
    }
}

/// Foxglove's `foxglove.PoseInFrame` (https://docs.foxglove.dev/docs/visualization/message-schemas/pose-in-frame).
const POSE_IN_FRAME: &str = include_str!("schemas/foxglove.PoseInFrame.json");
/// Foxglove's `foxglove.FrameTransform`.
const FRAME_TRANSFORM: &str = include_str!("schemas/foxglove.FrameTransform.json");

impl<W: Write + Seek> Log<W> {
    pub fn new(w: W) -> Result<Self, LogError> {
        let w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_BYTES))
            .profile(PROFILE)
            .library(concat!("quadstack ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        Ok(Self {
            w,
            channels: BTreeMap::new(),
            schemas: BTreeMap::new(),
            missed: BTreeMap::new(),
            dropped: 0,
            sequence: 0,
            next_static_tf_ns: 0,
            end_ns: 0,
        })
    }

    fn channel(
        &mut self,
        channel: &str,
        schema_name: &str,
        schema: &dyn Fn() -> Value,
    ) -> Result<u16, LogError> {
        if let Some((id, _)) = self.channels.get(channel) {
            return Ok(*id);
        }
        let sid = match self.schemas.get(schema_name) {
            Some(s) => *s,
            None => {
                let text = serde_json::to_vec(&schema())?;
                let s = self.w.add_schema(schema_name, "jsonschema", &text)?;
                self.schemas.insert(schema_name.to_string(), s);
                s
            }
        };
        let id = self.w.add_channel(sid, channel, "json", &BTreeMap::new())?;
        self.channels.insert(channel.to_string(), (id, 0));
        Ok(id)
    }

    fn write_value(
        &mut self,
        channel: &str,
        schema_name: &str,
        v: &Value,
        schema: &dyn Fn() -> Value,
        t_ns: u64,
    ) -> Result<(), LogError> {
        let id = self.channel(channel, schema_name, schema)?;
        let bytes = serde_json::to_vec(v)?;
        self.sequence = self.sequence.wrapping_add(1);
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: self.sequence,
                log_time: t_ns,
                publish_time: t_ns,
            },
            &bytes,
        )?;
        if let Some(c) = self.channels.get_mut(channel) {
            c.1 += 1;
        }
        self.end_ns = self.end_ns.max(t_ns);
        Ok(())
    }

    /// One message of `topic`, on `/<topic>`.
    pub fn message<M: ipc::Message>(&mut self, topic: Topic, m: &M) -> Result<(), LogError> {
        let v = message_json(m)?;
        let channel = channel_of(topic);
        let schema = || schema_of(M::wire_name(), &v);
        self.write_value(&channel, M::wire_name(), &v, &schema, m.timestamp_ns())
    }

    /// A state as a pose (`/vehicle/pose` for the estimate, `/truth/pose` for the plant's
    /// truth) and, for the estimate, the `ned → base_link` transform.
    pub fn pose(
        &mut self,
        channel: &str,
        s: &shared_types::VehicleState,
        transform: bool,
    ) -> Result<(), LogError> {
        let t = s.timestamp_ns;
        let [w, x, y, z] = s.q_wxyz;
        let [px, py, pz] = s.p_ned_m;
        let v = json!({
            "timestamp": stamp(t),
            "frame_id": "ned",
            "pose": {
                "position": {"x": px, "y": py, "z": pz},
                "orientation": {"x": x, "y": y, "z": z, "w": w},
            },
        });
        let schema = || foxglove(POSE_IN_FRAME);
        self.write_value(channel, "foxglove.PoseInFrame", &v, &schema, t)?;
        if transform {
            self.static_tf(t)?;
            let v = json!({
                "timestamp": stamp(t),
                "parent_frame_id": "ned",
                "child_frame_id": "base_link",
                "translation": {"x": px, "y": py, "z": pz},
                "rotation": {"x": x, "y": y, "z": z, "w": w},
            });
            let schema = || foxglove(FRAME_TRANSFORM);
            self.write_value("/tf", "foxglove.FrameTransform", &v, &schema, t)?;
        }
        Ok(())
    }

    /// The reference position as a pose (`/reference/pose`, level) and the tracking error
    /// (`/tracking`).
    pub fn tracking(&mut self, tr: &shared_types::Tracking) -> Result<(), LogError> {
        let t = tr.timestamp_ns;
        let [x, y, z] = tr.reference_ned_m;
        let v = json!({
            "timestamp": stamp(t),
            "frame_id": "ned",
            "pose": {
                "position": {"x": x, "y": y, "z": z},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
        });
        let schema = || foxglove(POSE_IN_FRAME);
        self.write_value("/reference/pose", "foxglove.PoseInFrame", &v, &schema, t)?;
        let v = message_json(tr)?;
        let schema = || schema_of("quadstack.Tracking.v1", &v);
        self.write_value("/tracking", "quadstack.Tracking.v1", &v, &schema, t)
    }

    /// `world` (z up: east, north, up) → `ned`: a half turn about (1, 1, 0)/√2 maps north
    /// to y, east to x and down to −z, so Foxglove's 3-D panel (z up) shows the vehicle the
    /// right way up.
    fn static_tf(&mut self, t: u64) -> Result<(), LogError> {
        if t < self.next_static_tf_ns {
            return Ok(());
        }
        self.next_static_tf_ns = t - t % STATIC_TF_EVERY_NS + STATIC_TF_EVERY_NS;
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let v = json!({
            "timestamp": stamp(t),
            "parent_frame_id": "world",
            "child_frame_id": "ned",
            "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
            "rotation": {"x": h, "y": h, "z": 0.0, "w": 0.0},
        });
        let schema = || foxglove(FRAME_TRANSFORM);
        self.write_value("/tf", "foxglove.FrameTransform", &v, &schema, t)
    }

    /// A metadata record (`quadstack`: what flew).
    pub fn metadata(
        &mut self,
        name: &str,
        values: BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        self.w.write_metadata(&mcap::records::Metadata {
            name: name.to_string(),
            metadata: values,
        })?;
        Ok(())
    }

    /// A file of the flight (its deployment or scenario) as an attachment.
    pub fn attach(&mut self, name: &str, media_type: &str, data: &[u8]) -> Result<(), LogError> {
        self.w.attach(&mcap::Attachment {
            log_time: 0,
            create_time: 0,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: std::borrow::Cow::Borrowed(data),
        })?;
        Ok(())
    }

    /// How many samples of `topic` its reader never saw (the write counter of a newest-value
    /// topic, `ipc::Inbox::skipped`): kept in the `recorder` metadata.
    pub fn set_missed(&mut self, topic: Topic, n: u64) {
        self.missed.insert(channel_of(topic), n);
    }

    /// How many samples were read but dropped before the writer (its queue full): kept in
    /// the `recorder` metadata as `dropped (writer queue full)`.
    pub fn set_dropped(&mut self, n: u64) {
        self.dropped = n;
    }

    /// What has been written so far.
    pub fn summary(&self) -> Summary {
        Summary {
            messages: self
                .channels
                .iter()
                .map(|(k, (_, n))| (k.clone(), *n))
                .collect(),
            missed: self.missed.clone(),
            dropped: self.dropped,
            bytes: 0,
            end_ns: self.end_ns,
        }
    }

    /// The `recorder` metadata (messages and missed samples per channel), the summary
    /// section and the footer; the file is complete after this.
    pub fn finish(mut self) -> Result<Summary, LogError> {
        let s = self.summary();
        let mut m = BTreeMap::new();
        for (k, n) in &s.messages {
            m.insert(format!("messages {k}"), n.to_string());
        }
        for (k, n) in &s.missed {
            m.insert(format!("missed {k}"), n.to_string());
        }
        m.insert("dropped (writer queue full)".into(), s.dropped.to_string());
        self.metadata("recorder", m)?;
        self.w.finish()?;
        Ok(s)
    }
}

fn stamp(t_ns: u64) -> Value {
    json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000})
}

fn foxglove(text: &str) -> Value {
    // The schemas are ours, embedded, and tested to parse.
    serde_json::from_str(text).unwrap_or(Value::Null)
}

/// Fields whose bytes are NUL-padded UTF-8 text.
const TEXT_FIELDS: [&str; 3] = ["name", "reason", "last_refusal"];

/// A message as the JSON of a channel: its serde form with padding fields dropped, text
/// fields as strings, `gains` cut to its `count`, and `timestamp` `{sec, nsec}` added
/// (Foxglove's time convention) beside `timestamp_ns`.
pub fn message_json<M: Serialize>(m: &M) -> Result<Value, serde_json::Error> {
    let mut v = serde_json::to_value(m)?;
    clean(&mut v);
    if let Value::Object(o) = &mut v {
        if let Some(t) = o.get("timestamp_ns").and_then(Value::as_u64) {
            o.insert("timestamp".into(), stamp(t));
        }
        if let (Some(n), Some(Value::Array(g))) =
            (o.get("count").and_then(Value::as_u64), o.get_mut("gains"))
        {
            g.truncate(n as usize);
        }
    }
    Ok(v)
}

fn clean(v: &mut Value) {
    match v {
        Value::Object(o) => {
            o.retain(|k, _| !k.starts_with('_'));
            for (k, x) in o.iter_mut() {
                if TEXT_FIELDS.contains(&k.as_str()) {
                    if let Value::Array(a) = x {
                        let bytes: Vec<u8> = a
                            .iter()
                            .filter_map(|b| b.as_u64().map(|b| b as u8))
                            .collect();
                        *x = Value::String(shared_types::text(&bytes));
                        continue;
                    }
                }
                clean(x);
            }
        }
        Value::Array(a) => a.iter_mut().for_each(clean),
        _ => {}
    }
}

/// The JSON schema of a channel, from the shape of its JSON (every message of a type has the
/// same shape: fixed-size fields, fixed arrays); `title` is the versioned type name, so a
/// layout change is a new schema.
pub fn schema_of(title: &str, v: &Value) -> Value {
    let mut s = shape(v);
    if let Value::Object(o) = &mut s {
        o.insert("title".into(), Value::String(title.into()));
        o.insert(
            "$schema".into(),
            Value::String("https://json-schema.org/draft/2020-12/schema".into()),
        );
    }
    s
}

fn shape(v: &Value) -> Value {
    match v {
        Value::Object(o) => {
            let props: Map<String, Value> = o.iter().map(|(k, x)| (k.clone(), shape(x))).collect();
            json!({"type": "object", "properties": props})
        }
        Value::Array(a) => match a.first() {
            Some(first) => json!({"type": "array", "items": shape(first)}),
            None => json!({"type": "array"}),
        },
        Value::Number(n) if n.is_f64() => json!({"type": "number"}),
        Value::Number(_) => json!({"type": "integer"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::Null => json!({}),
    }
}
