//! A ground station's request bodies (Zenoh payloads) at the boundary, fuzzed (proptest,
//! 3,000 cases per property: bounded, for CI): any bytes, and valid bodies with characters
//! replaced, inserted or cut, are turned into a change or refused with a reason — never a
//! panic; a trajectory that passes is inside the geofence.

use flight::deployment::Geofence;
use ground_link::requests::{check_fence, gains_set, law_set, trajectory_set, vehicle_command};
use position_control::gains::GainSet;
use position_control::LawKind;
use proptest::prelude::*;

const VALID: &[&[u8]] = &[
    br#"{"kp": 6.0, "kd": 10.0}"#,
    br#"{"law": "SM"}"#,
    br#"{"kind": "circular", "radius_m": 2.0, "omega_rad_s": 0.5, "altitude_m": 2.0}"#,
    br#"{"kind": "hover", "altitude_m": 3.0}"#,
    br#"{"kind": "hold"}"#,
    br#"{"command": "arm"}"#,
];

const ALPHABET: &[u8] = b"{}[]\":,. -+eE0123456789naNIfktrulsx\\";

fn mutate(body: &[u8], edits: &[(usize, u8, u8)]) -> Vec<u8> {
    flight::fuzz::mutate(body, edits, ALPHABET)
}

fn every_request(body: &[u8]) {
    let g = GainSet::defaults();
    let fence = Geofence::default();
    for law in LawKind::ALL {
        let _ = gains_set(law, &g, body);
    }
    let _ = law_set(body);
    let _ = vehicle_command(body);
    if let Ok(flight::changes::ChangeWhat::Trajectory(position_control::TrajectoryChange::Fly(t))) =
        trajectory_set(body, &fence)
    {
        assert!(
            check_fence(&t, &fence).is_ok(),
            "{t:?} passed but leaves the fence"
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, ..ProptestConfig::default() })]

    #[test]
    fn any_bytes_are_a_change_or_refused(body in proptest::collection::vec(any::<u8>(), 0..300)) {
        every_request(&body);
    }

    #[test]
    fn mutated_bodies_are_a_change_or_refused(
        which in any::<usize>(),
        edits in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..6),
    ) {
        every_request(&mutate(VALID[which % VALID.len()], &edits));
    }
}
