//! `quadstack export --ulog OUT.ulg FLIGHT.mcap`: a recorded flight as a PX4 ULog file, so
//! PX4's Flight Review and pyulog open it.
//!
//! ULog (docs.px4.io, "ULog File Format", version 1): a 16-byte header (magic, version, start
//! time in µs), the definitions (a flag-bits message `B`, info `I`, one format `F` per topic)
//! and the data (`A` subscribes a topic to a message id, `D` carries one sample packed as its
//! format says, little-endian, no padding). The topics are PX4's uORB names and fields, in
//! PX4's frames (NED, FRD, quaternion w-first), so Flight Review's plots find them:
//!
//! | ULog topic | from | fields |
//! |---|---|---|
//! | `vehicle_local_position` | `/state` | x, y, z, vx, vy, vz, ax, ay, az |
//! | `vehicle_attitude` | `/state` | q[4] |
//! | `vehicle_angular_velocity` | `/state` | xyz[3] |
//! | `vehicle_local_position_setpoint` | `/tracking` | x, y, z, vx, vy, vz |
//! | `vehicle_rates_setpoint` | `/rate_thrust_sp` | roll, pitch, yaw, thrust_body[3] (normalised, −z up) |
//!
//! Times: the log's flight time in µs (ULog's timestamps count from boot).

use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde_json::Value;

const MAGIC: [u8; 7] = [0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35];

/// One ULog topic: its name, its fields (type, name), and how a channel's message fills them.
struct Topic {
    name: &'static str,
    channel: &'static str,
    fields: &'static [&'static str],
    fill: fn(&Value) -> Option<Vec<f32>>,
}

fn f3(v: &Value, k: &str) -> Option<[f32; 3]> {
    let a = v.get(k)?.as_array()?;
    Some([
        a.first()?.as_f64()? as f32,
        a.get(1)?.as_f64()? as f32,
        a.get(2)?.as_f64()? as f32,
    ])
}

const TOPICS: [Topic; 5] = [
    Topic {
        name: "vehicle_local_position",
        channel: "/state",
        fields: &["x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az"],
        fill: |v| {
            let (p, w, a) = (f3(v, "p_ned_m")?, f3(v, "v_ned_m_s")?, f3(v, "a_ned_m_s2")?);
            Some([p, w, a].concat())
        },
    },
    Topic {
        name: "vehicle_attitude",
        channel: "/state",
        fields: &["q[0]", "q[1]", "q[2]", "q[3]"],
        fill: |v| {
            let q = v.get("q_wxyz")?.as_array()?;
            q.iter().map(|x| x.as_f64().map(|x| x as f32)).collect()
        },
    },
    Topic {
        name: "vehicle_angular_velocity",
        channel: "/state",
        fields: &["xyz[0]", "xyz[1]", "xyz[2]"],
        fill: |v| f3(v, "w_frd_rad_s").map(|w| w.to_vec()),
    },
    Topic {
        name: "vehicle_local_position_setpoint",
        channel: "/tracking",
        fields: &["x", "y", "z", "vx", "vy", "vz"],
        fill: |v| {
            let (p, w) = (
                f3(v, "reference_ned_m")?,
                f3(v, "reference_velocity_ned_m_s")?,
            );
            Some([p, w].concat())
        },
    },
    Topic {
        name: "vehicle_rates_setpoint",
        channel: "/rate_thrust_sp",
        fields: &[
            "roll",
            "pitch",
            "yaw",
            "thrust_body[0]",
            "thrust_body[1]",
            "thrust_body[2]",
        ],
        fill: |v| {
            let r = f3(v, "rates_frd_rad_s")?;
            let t = v.get("thrust_normalised")?.as_f64()? as f32;
            Some(vec![r[0], r[1], r[2], 0.0, 0.0, -t])
        },
    },
];

/// The format string of a topic: `name:uint64_t timestamp;float x;...` (array fields
/// declared once as `float[n] name`).
fn format_of(t: &Topic) -> String {
    let mut s = format!("{}:uint64_t timestamp;", t.name);
    let mut i = 0;
    while i < t.fields.len() {
        let f = t.fields[i];
        match f.split_once('[') {
            Some((base, _)) => {
                let n = t.fields[i..]
                    .iter()
                    .take_while(|g| g.split_once('[').map(|x| x.0) == Some(base))
                    .count();
                s.push_str(&format!("float[{n}] {base};"));
                i += n;
            }
            None => {
                s.push_str(&format!("float {f};"));
                i += 1;
            }
        }
    }
    s
}

fn message(out: &mut Vec<u8>, kind: u8, payload: &[u8]) -> Result<()> {
    let n = u16::try_from(payload.len()).context("a ULog message longer than 65535 bytes")?;
    out.extend_from_slice(&n.to_le_bytes());
    out.push(kind);
    out.extend_from_slice(payload);
    Ok(())
}

/// Write `flight` (a recorded flight) as ULog to `out`; returns the samples written.
pub fn export(flight: &Path, out: &Path) -> Result<u64> {
    let f = recorder::read(flight)?;
    let mut b = Vec::new();
    b.extend_from_slice(&MAGIC);
    b.push(1);
    b.extend_from_slice(&0u64.to_le_bytes());
    // Flag bits: no compatible or incompatible flags, no appended data.
    message(&mut b, b'B', &[0u8; 40])?;
    let meta = f.metadata.get("quadstack").cloned().unwrap_or_default();
    for (key, value) in [
        ("sys_name", "quadstack".to_string()),
        ("ver_sw", env!("CARGO_PKG_VERSION").to_string()),
        (
            "sys_uuid",
            meta.get("scenario").cloned().unwrap_or_default(),
        ),
    ] {
        let k = format!("char[{}] {key}", value.len());
        let mut p = vec![k.len() as u8];
        p.extend_from_slice(k.as_bytes());
        p.extend_from_slice(value.as_bytes());
        message(&mut b, b'I', &p)?;
    }
    for t in &TOPICS {
        message(&mut b, b'F', format_of(t).as_bytes())?;
    }
    let mut written = 0u64;
    for (id, t) in TOPICS.iter().enumerate() {
        let id = id as u16;
        let mut p = vec![0u8];
        p.extend_from_slice(&id.to_le_bytes());
        p.extend_from_slice(t.name.as_bytes());
        message(&mut b, b'A', &p)?;
        for (t_ns, m) in f.messages(t.channel) {
            let Some(values) = (t.fill)(m) else {
                bail!(
                    "{}: a {} message lacks the fields of {}",
                    flight.display(),
                    t.channel,
                    t.name
                );
            };
            let mut p = id.to_le_bytes().to_vec();
            p.extend_from_slice(&(t_ns / 1000).to_le_bytes());
            for v in values {
                p.extend_from_slice(&v.to_le_bytes());
            }
            message(&mut b, b'D', &p)?;
            written += 1;
        }
    }
    let mut file =
        std::fs::File::create(out).with_context(|| format!("{}: cannot create", out.display()))?;
    file.write_all(&b)
        .with_context(|| format!("{}: cannot write", out.display()))?;
    Ok(written)
}
