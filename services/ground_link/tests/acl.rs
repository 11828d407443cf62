//! Access control (`configs/zenoh/ground-link-acl.json5` + a user/password dictionary made at
//! run time): a client without credentials, or with a wrong password, cannot connect; the
//! `viewer` user reads telemetry but its gain change gets no answer and changes nothing; the
//! `gcs` user's change applies.

mod common;

use std::process::{Command, Output};
use std::time::Duration;

fn gcs_as(port: u16, user: Option<(&str, &str)>, args: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gcs"));
    c.arg("--connect")
        .arg(format!("tcp/127.0.0.1:{port}"))
        .args(["--vehicle", "t1", "--timeout", "2"]);
    if let Some((u, pw)) = user {
        c.arg("--user").arg(u).env("QUADSTACK_GCS_PASSWORD", pw);
    }
    c.args(args).output().unwrap()
}

#[test]
fn only_the_authenticated_ground_station_changes_gains() {
    let dir = std::env::temp_dir().join(format!("quadstack-acl-{}", std::process::id()));
    let (_stack, port) = common::start_gl(
        "acl",
        "realtime",
        &format!("encoding = \"json\"\n{}", common::acl_lines(&dir)),
        "law = \"PID\"\nduration_s = 120.0\ntrajectory = { kind = \"hover\" }",
        None,
    );
    let gcs = Some(("gcs", "s3cret-ground"));
    let viewer = Some(("viewer", "view-only"));
    let mut first = serde_json::Value::Null;
    common::wait_until(
        "the ground link answering the gcs user",
        Duration::from_secs(30),
        || {
            let o = gcs_as(port, gcs, &["gains", "get", "PID"]);
            first = serde_json::from_slice(&o.stdout).unwrap_or_default();
            o.status.success()
        },
    );
    assert_eq!(first["version"], 0);

    // No credentials, a wrong password: no session at all.
    for user in [None, Some(("gcs", "guess"))] {
        let o = gcs_as(port, user, &["gains", "get", "PID"]);
        assert!(!o.status.success());
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("connecting"),
            "{o:?}"
        );
    }
    // The viewer: telemetry yes, a gain change gets no answer (denied), nothing changes.
    let o = gcs_as(port, viewer, &["watch", "--raw", "--count", "4"]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("telemetry/state"));
    let o = gcs_as(port, viewer, &["gains", "set", "PID", "kp=6"]);
    assert!(!o.status.success(), "the viewer changed a gain");
    let o = gcs_as(port, viewer, &["law", "set", "SM"]);
    assert!(!o.status.success(), "the viewer switched the law");
    let v: serde_json::Value =
        serde_json::from_slice(&gcs_as(port, gcs, &["gains", "get", "PID"]).stdout).unwrap();
    assert_eq!(v["gains"]["kp"], 5.0);
    assert_eq!(v["version"], 0, "nothing was applied");

    // The ground station's change applies.
    let o = gcs_as(port, gcs, &["gains", "set", "PID", "kp=6"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["applied"]["kp"], 6.0);
    assert_eq!(v["version"], 1);
    let _ = std::fs::remove_dir_all(&dir);
}
