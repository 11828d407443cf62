//! A ground station's request bodies (Zenoh payloads) at the boundary, fuzzed (proptest,
//! 3,000 cases per property: bounded, for CI): any bytes, and valid bodies with characters
//! replaced, inserted or cut, are turned into a change or refused with a reason — never a
//! panic; a trajectory that passes is inside the geofence.

use flight::changes::ChangeWhat;
use flight::rules::LoopModel;
use ground_link::requests::{gains_set, law_set, trajectory_set, vehicle_command, FENCE_HORIZON_S};
use position_control::gains::GainSet;
use position_control::{LawKind, TrajectoryChange};
use proptest::prelude::*;
use runtime::deployment::Geofence;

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

/// Rounding allowed past a fence limit [m, m/s, m/s²]: a circle's radius, speed and
/// acceleration come out of sin/cos products a few ulps either side of the exact value.
const SLACK: f64 = 1e-6;

/// The accepted trajectory `t` inside `fence`, checked independently of `check_fence`: sampled
/// half-way between its grid points (every 50 ms from 0: here 25 ms, 75 ms, ...) over
/// [`FENCE_HORIZON_S`], each sample's horizontal distance from home, altitude, speed and
/// acceleration against the fence's fields.
fn assert_inside(t: &position_control::Trajectory, fence: &Geofence) {
    let steps = (FENCE_HORIZON_S / 0.05) as u32;
    for k in 0..steps {
        let time = 0.025 + 0.05 * f64::from(k);
        let r = t.sample(time);
        let horizontal = r.p.x.hypot(r.p.y);
        let alt = -r.p.z;
        assert!(
            horizontal <= fence.radius_m + SLACK,
            "{t:?} passed but is {horizontal} m from home at t = {time} s (fence {} m)",
            fence.radius_m
        );
        assert!(
            alt <= fence.max_altitude_m + SLACK && alt >= fence.min_altitude_m - SLACK,
            "{t:?} passed but is at altitude {alt} m at t = {time} s (fence {}..{} m)",
            fence.min_altitude_m,
            fence.max_altitude_m
        );
        assert!(
            r.v.norm() <= fence.max_speed_m_s + SLACK,
            "{t:?} passed but flies {} m/s at t = {time} s (limit {} m/s)",
            r.v.norm(),
            fence.max_speed_m_s
        );
        assert!(
            r.a.norm() <= fence.max_accel_m_s2 + SLACK,
            "{t:?} passed but accelerates {} m/s² at t = {time} s (limit {} m/s²)",
            r.a.norm(),
            fence.max_accel_m_s2
        );
    }
}

/// The rule book gains and law requests are checked by (`flight::rules`): the shipped Iris
/// hover's loop, built once.
fn rules() -> &'static LoopModel {
    static RULES: std::sync::OnceLock<LoopModel> = std::sync::OnceLock::new();
    RULES.get_or_init(|| {
        let sc = flight::scenario::Scenario::from_toml_str(
            "law = \"PID\"\ntrajectory = { kind = \"hover\" }\n",
            std::path::Path::new("t.toml"),
        )
        .unwrap();
        LoopModel::of(&sc)
    })
}

fn every_request(body: &[u8]) {
    let g = GainSet::defaults();
    let fence = Geofence::default();
    for law in LawKind::ALL {
        let _ = gains_set(law, &g, rules(), body);
    }
    let _ = law_set(&g, rules(), body);
    let _ = vehicle_command(body);
    if let Ok(ChangeWhat::Trajectory(TrajectoryChange::Fly(t))) = trajectory_set(body, &fence) {
        assert_inside(&t, &fence);
    }
}

/// The valid hover and circle bodies the mutations start from are accepted as the trajectory
/// they name and are inside the fence by the independent check: the fence property below is
/// not vacuous.
#[test]
fn valid_hover_and_circle_bodies_are_accepted_inside_the_fence() {
    let fence = Geofence::default();
    for (body, kind) in [(VALID[3], "hover"), (VALID[2], "circular")] {
        let r = trajectory_set(body, &fence);
        let Ok(ChangeWhat::Trajectory(TrajectoryChange::Fly(t))) = &r else {
            panic!(
                "{}: not accepted as a trajectory: {r:?}",
                String::from_utf8_lossy(body)
            );
        };
        assert_eq!(t.name(), kind, "{}: {t:?}", String::from_utf8_lossy(body));
        assert_inside(t, &fence);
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
