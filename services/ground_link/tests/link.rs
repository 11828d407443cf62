//! The ground link in a running stack, driven by the `gcs` ground station over Zenoh on
//! loopback: gains read and set (the reply after position_control applied them), bad
//! requests refused with a reason and nothing changed, a law switch, telemetry.

mod common;

use std::process::Output;

use common::gcs;

fn json(o: &Output) -> serde_json::Value {
    let s = String::from_utf8_lossy(&o.stdout);
    serde_json::from_str(s.lines().next().unwrap_or("null")).unwrap_or(serde_json::Value::Null)
}

#[test]
fn a_ground_station_reads_and_changes_a_flying_stack() {
    let (_stack, port) = common::start("gl");
    // Up when the ground link answers.
    let first = common::ready(port);
    assert_eq!(first["gains"]["kp"], 5.0);
    assert_eq!(first["version"], 0);

    let o = gcs(port, &["gains", "set", "PID", "kp=6"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = json(&o);
    assert_eq!(v["ok"], true);
    assert_eq!(v["applied"]["kp"], 6.0);
    assert_eq!(
        v["version"], 1,
        "answered after position_control applied it"
    );

    // Refused with the reason, nothing changed.
    for (args, why) in [
        (&["gains", "set", "PID", "kp=-1"][..], "kp"),
        (&["gains", "set", "PID", "ki=61"], "unstable"),
        (&["gains", "set", "PID", "kq=1"], "kq"),
        (&["gains", "set", "LQR", "kp=1"], "unknown law"),
        (&["law", "set", "LQR"], "unknown law"),
        (&["trajectory", "circular", "radius_m=-2"], "radius_m"),
    ] {
        let o = gcs(port, args);
        assert!(!o.status.success(), "{args:?} was accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(why), "{args:?}: {err}");
    }
    let v = json(&gcs(port, &["gains", "get", "PID"]));
    assert_eq!(v["gains"]["kp"], 6.0);
    assert_eq!(v["version"], 1);

    let o = gcs(port, &["law", "set", "SM"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(json(&o)["law"], "SM");
    assert_eq!(json(&o)["version"], 2);

    // Telemetry: the state (JSON, as the deployment asks) and the control summary.
    let o = gcs(port, &["watch", "--raw", "--count", "40"]);
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("quadstack/t1/telemetry/state"), "{out}");
    assert!(out.contains("position_ned_m"), "{out}");
}
