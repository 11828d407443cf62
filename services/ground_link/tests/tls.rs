//! TLS with a certificate made at run time (no key committed): the ground link listens on
//! `tls/localhost:PORT` with the access control on; the authenticated ground station that
//! trusts the run-time CA changes a gain over it; one that does not trust the CA cannot
//! connect, nor can a plain-TCP client.

mod common;

use std::process::{Command, Output};
use std::time::Duration;

fn gcs_tls(port: u16, ca: Option<&std::path::Path>, args: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gcs"));
    c.arg("--connect")
        .arg(format!("tls/localhost:{port}"))
        .args(["--vehicle", "t1", "--timeout", "2", "--user", "gcs"])
        .env("QUADSTACK_GCS_PASSWORD", "s3cret-ground");
    if let Some(ca) = ca {
        c.arg("--ca").arg(ca);
    }
    c.args(args).output().unwrap()
}

#[test]
fn the_ground_station_changes_a_gain_over_tls() {
    let dir = std::env::temp_dir().join(format!("quadstack-tls-{}", std::process::id()));
    // A CA and a certificate for localhost, signed by it.
    let (ca_pem, cert_pem, key_pem) = common::localhost_pki(&dir);
    let port = ipc::free_loopback_ports(1).unwrap()[0];
    let _stack = common::start_listen(
        "tls",
        "realtime",
        &format!("tls/localhost:{port}"),
        &format!(
            "encoding = \"json\"\n{}\ntls_certificate = \"{}\"\ntls_private_key = \"{}\"",
            common::acl_lines(&dir),
            cert_pem.display(),
            key_pem.display()
        ),
        "law = \"PID\"\nduration_s = 120.0\ntrajectory = { kind = \"hover\" }",
        None,
    );
    common::wait_until(
        "the ground link answering over TLS",
        Duration::from_secs(30),
        || {
            gcs_tls(port, Some(&ca_pem), &["gains", "get", "PID"])
                .status
                .success()
        },
    );
    // Without the CA the vehicle's certificate is not trusted: no session.
    let o = gcs_tls(port, None, &["gains", "get", "PID"]);
    assert!(!o.status.success(), "connected without trusting the CA");
    // Plain TCP to the TLS listener: no session either.
    let o = Command::new(env!("CARGO_BIN_EXE_gcs"))
        .arg("--connect")
        .arg(format!("tcp/127.0.0.1:{port}"))
        .args(["--vehicle", "t1", "--timeout", "2", "--user", "gcs"])
        .env("QUADSTACK_GCS_PASSWORD", "s3cret-ground")
        .args(["gains", "get", "PID"])
        .output()
        .unwrap();
    assert!(!o.status.success(), "plain TCP reached the TLS listener");
    let o = gcs_tls(port, Some(&ca_pem), &["gains", "set", "PID", "kp=6"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["applied"]["kp"], 6.0);
    let _ = std::fs::remove_dir_all(&dir);
}
