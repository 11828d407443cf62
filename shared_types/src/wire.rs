//! The wire codec: how a message travels wherever it leaves shared memory (UDP, Zenoh, files).
//! Shared memory carries the `#[repr(C)]` value itself; everything else carries
//!
//! ```text
//! offset  size  field
//! 0       2     magic "QS"
//! 2       1     codec version (1)
//! 3       1     n = length of the type name
//! 4       n     type name with its version, ASCII (`quadstack.VehicleState.v1`)
//! 4+n     ...   payload: serde + bincode 2, little-endian, fixed-width integers
//!               (u64 as 8 bytes, f64 as IEEE-754 8 bytes, arrays without a length,
//!               structs field by field in declaration order, Option as a 0/1 byte)
//! ```
//!
//! Decoding is strict: a wrong magic, codec version or type name (a layout change is a new
//! version) is refused, never misread, and so are a short payload and trailing bytes. The
//! golden-bytes tests (`tests/golden.rs`) fail on any layout change.

use serde::de::DeserializeOwned;
use serde::Serialize;

/// First bytes of every encoded message.
pub const MAGIC: [u8; 2] = *b"QS";
/// Version of this header and payload encoding.
pub const CODEC_VERSION: u8 = 1;

/// A type the codec carries, under its versioned name.
pub trait Wire: Serialize + DeserializeOwned {
    /// The versioned type name checked on receipt.
    fn wire_name() -> &'static str;
}

/// The POD messages carry the iceoryx2 `type_name` they were declared with: one name per
/// type, the same in shared memory and on the wire.
macro_rules! wire_pod {
    ($($t:ty),* $(,)?) => {$(
        impl Wire for $t {
            fn wire_name() -> &'static str {
                // SAFETY: reading the name the derive declared; no memory is reinterpreted.
                unsafe { <$t as iceoryx2::prelude::ZeroCopySend>::type_name() }
            }
        }
    )*};
}

wire_pod!(
    crate::Sensors,
    crate::VehicleState,
    crate::ThrustVectorSetpoint,
    crate::RateThrustSetpoint,
    crate::ActuatorCommand,
    crate::GainsRequest,
    crate::LawRequest,
    crate::TrajectoryRequest,
    crate::ChangeResult,
    crate::ReferenceSegment,
    crate::Health,
    crate::Tracking,
    crate::ControlSummary,
    crate::LinkStatus,
    crate::VehicleCommand,
);

/// Why a buffer was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("truncated: {got} bytes, the header needs at least {need}")]
    Truncated { got: usize, need: usize },
    #[error("not a quadstack message (magic {got:02x?})")]
    Magic { got: [u8; 2] },
    #[error("codec version {got}, this build speaks {CODEC_VERSION}")]
    CodecVersion { got: u8 },
    #[error("type `{got}` where `{expected}` was expected")]
    Type { expected: &'static str, got: String },
    #[error("payload of `{name}`: {reason}")]
    Payload { name: &'static str, reason: String },
    #[error("{extra} trailing bytes after `{name}`")]
    Trailing { name: &'static str, extra: usize },
    #[error("buffer of {capacity} bytes too small for `{name}`")]
    BufferTooSmall { name: &'static str, capacity: usize },
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
}

fn header_len<T: Wire>() -> usize {
    4 + T::wire_name().len()
}

/// Encode into `buf` without allocating; returns the length.
pub fn encode_into<T: Wire>(msg: &T, buf: &mut [u8]) -> Result<usize, WireError> {
    let name = T::wire_name();
    let h = header_len::<T>();
    let capacity = buf.len();
    let small = || WireError::BufferTooSmall { name, capacity };
    if buf.len() < h || name.len() > u8::MAX as usize {
        return Err(small());
    }
    buf[..2].copy_from_slice(&MAGIC);
    buf[2] = CODEC_VERSION;
    buf[3] = name.len() as u8;
    buf[4..h].copy_from_slice(name.as_bytes());
    let n =
        bincode::serde::encode_into_slice(msg, &mut buf[h..], config()).map_err(|e| match e {
            bincode::error::EncodeError::UnexpectedEnd => small(),
            other => WireError::Payload {
                name,
                reason: other.to_string(),
            },
        })?;
    Ok(h + n)
}

/// Encode into a new vector (files, start-up paths).
pub fn encode<T: Wire>(msg: &T) -> Result<Vec<u8>, WireError> {
    let name = T::wire_name();
    let mut out = Vec::with_capacity(header_len::<T>() + 256);
    out.extend_from_slice(&MAGIC);
    out.push(CODEC_VERSION);
    out.push(name.len() as u8);
    out.extend_from_slice(name.as_bytes());
    let payload = bincode::serde::encode_to_vec(msg, config()).map_err(|e| WireError::Payload {
        name,
        reason: e.to_string(),
    })?;
    out.extend_from_slice(&payload);
    Ok(out)
}

/// Decode a whole buffer, checking the header first.
pub fn decode<T: Wire>(buf: &[u8]) -> Result<T, WireError> {
    let expected = T::wire_name();
    if buf.len() < 4 {
        return Err(WireError::Truncated {
            got: buf.len(),
            need: 4,
        });
    }
    if buf[..2] != MAGIC {
        return Err(WireError::Magic {
            got: [buf[0], buf[1]],
        });
    }
    if buf[2] != CODEC_VERSION {
        return Err(WireError::CodecVersion { got: buf[2] });
    }
    let h = 4 + buf[3] as usize;
    if buf.len() < h {
        return Err(WireError::Truncated {
            got: buf.len(),
            need: h,
        });
    }
    let name = &buf[4..h];
    if name != expected.as_bytes() {
        return Err(WireError::Type {
            expected,
            got: String::from_utf8_lossy(name).into_owned(),
        });
    }
    let (msg, n) = bincode::serde::decode_from_slice::<T, _>(&buf[h..], config()).map_err(|e| {
        WireError::Payload {
            name: expected,
            reason: e.to_string(),
        }
    })?;
    if h + n != buf.len() {
        return Err(WireError::Trailing {
            name: expected,
            extra: buf.len() - h - n,
        });
    }
    Ok(msg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::VehicleState;

    #[test]
    fn a_message_round_trips_and_a_mismatch_is_refused() {
        let m = VehicleState {
            timestamp_ns: 7,
            seq: 3,
            p_ned_m: [1.0, -2.0, 0.5],
            ..Default::default()
        };
        let mut buf = [0u8; 512];
        let n = encode_into(&m, &mut buf).unwrap();
        assert_eq!(&buf[..n], encode(&m).unwrap().as_slice());
        assert_eq!(decode::<VehicleState>(&buf[..n]).unwrap(), m);
        // Another type's decoder refuses it by name.
        let e = decode::<crate::ActuatorCommand>(&buf[..n]).unwrap_err();
        assert!(matches!(e, WireError::Type { .. }), "{e}");
        // Short, long, wrong magic, wrong codec version.
        assert!(matches!(
            decode::<VehicleState>(&buf[..n - 1]),
            Err(WireError::Payload { .. })
        ));
        assert!(matches!(
            decode::<VehicleState>(&buf[..n + 1]),
            Err(WireError::Trailing { extra: 1, .. })
        ));
        let mut bad = buf;
        bad[0] = b'X';
        assert!(matches!(
            decode::<VehicleState>(&bad[..n]),
            Err(WireError::Magic { .. })
        ));
        let mut bad = buf;
        bad[2] = 9;
        assert!(matches!(
            decode::<VehicleState>(&bad[..n]),
            Err(WireError::CodecVersion { got: 9 })
        ));
        assert!(matches!(
            encode_into(&m, &mut [0u8; 20]),
            Err(WireError::BufferTooSmall { .. })
        ));
    }
}
