//! The wire codec at the process boundary, fuzzed (proptest, 20,000 cases per property:
//! bounded, so it runs in CI): any bytes, a right header with any payload, and any mutation
//! or truncation of a valid encoding decode to a value or to an error that names what is
//! wrong — never a panic; a valid encoding round-trips.

use proptest::prelude::*;
use shared_types::wire::{self, Wire};
use shared_types::*;

/// Decode `bytes` as every message type a process reads from outside (shared memory, UDP,
/// Zenoh, files): nothing may panic, and what decodes re-encodes.
fn decode_all(bytes: &[u8]) {
    fn one<T: Wire>(bytes: &[u8]) {
        if let Ok(v) = wire::decode::<T>(bytes) {
            wire::encode(&v).expect("a decoded value encodes");
        }
    }
    one::<VehicleState>(bytes);
    one::<RateThrustSetpoint>(bytes);
    one::<ThrustVectorSetpoint>(bytes);
    one::<GainsRequest>(bytes);
    one::<LawRequest>(bytes);
    one::<TrajectoryRequest>(bytes);
    one::<VehicleCommand>(bytes);
    one::<ChangeResult>(bytes);
    one::<ReferenceSegment>(bytes);
    one::<Health>(bytes);
    one::<LinkStatus>(bytes);
}

fn valid() -> Vec<Vec<u8>> {
    vec![
        wire::encode(&VehicleState {
            timestamp_ns: 7,
            seq: 3,
            ..Default::default()
        })
        .unwrap(),
        wire::encode(&VehicleCommand::default()).unwrap(),
        wire::encode(&ChangeResult {
            reason: put_text("refused: kp is not a number"),
            ..Default::default()
        })
        .unwrap(),
        wire::encode(&TrajectoryRequest::default()).unwrap(),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, ..ProptestConfig::default() })]

    #[test]
    fn any_bytes_decode_or_are_refused(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        decode_all(&bytes);
    }

    #[test]
    fn mutated_and_truncated_encodings_decode_or_are_refused(
        which in 0usize..4,
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8),
        cut in any::<usize>(),
    ) {
        let mut b = valid()[which].clone();
        for (i, x) in flips {
            let n = b.len();
            b[i % n] ^= x;
        }
        let keep = cut % (b.len() + 1);
        b.truncate(keep);
        decode_all(&b);
    }
}

/// The header of `T`'s encoding (magic, version, type name): what follows is the payload.
fn header<T: Wire + Default>() -> Vec<u8> {
    let b = wire::encode(&T::default()).unwrap();
    let name = T::wire_name().as_bytes();
    let at = b
        .windows(name.len())
        .position(|w| w == name)
        .expect("the type name is in the header");
    b[..at + name.len()].to_vec()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, ..ProptestConfig::default() })]

    /// A right header and any payload: the decoder itself is exercised, not the magic check.
    #[test]
    fn any_payload_behind_a_right_header_decodes_or_is_refused(
        which in 0usize..4,
        payload in proptest::collection::vec(any::<u8>(), 0..400),
    ) {
        let mut b = match which {
            0 => header::<VehicleState>(),
            1 => header::<VehicleCommand>(),
            2 => header::<ChangeResult>(),
            _ => header::<TrajectoryRequest>(),
        };
        b.extend_from_slice(&payload);
        decode_all(&b);
    }
}

#[test]
fn valid_encodings_round_trip_and_a_wrong_type_is_named() {
    let s = VehicleState {
        timestamp_ns: 42,
        seq: 9,
        ..Default::default()
    };
    let b = wire::encode(&s).unwrap();
    assert_eq!(wire::decode::<VehicleState>(&b).unwrap(), s);
    let e = wire::decode::<Health>(&b).unwrap_err().to_string();
    assert!(e.contains(VehicleState::wire_name()), "{e}");
}
