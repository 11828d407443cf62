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
    std::fs::create_dir_all(&dir).unwrap();
    // A CA and a certificate for localhost, signed by it.
    let ca_key = rcgen::KeyPair::generate().unwrap();
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let key = rcgen::KeyPair::generate().unwrap();
    let cert = rcgen::CertificateParams::new(vec!["localhost".to_string()])
        .unwrap()
        .signed_by(&key, &ca, &ca_key)
        .unwrap();
    let (ca_pem, cert_pem, key_pem) = (
        dir.join("ca.pem"),
        dir.join("cert.pem"),
        dir.join("key.pem"),
    );
    std::fs::write(&ca_pem, ca.pem()).unwrap();
    std::fs::write(&cert_pem, cert.pem()).unwrap();
    std::fs::write(&key_pem, key.serialize_pem()).unwrap();
    let dict = dir.join("users.txt");
    std::fs::write(&dict, "viewer:view-only\ngcs:s3cret-ground\n").unwrap();
    let acl = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/zenoh/ground-link-acl.json5"
    );
    let port = ipc::free_loopback_ports(1).unwrap()[0];
    let _stack = common::start_listen(
        "tls",
        "realtime",
        &format!("tls/localhost:{port}"),
        &format!(
            "vehicle_id = \"t1\"\nencoding = \"json\"\nzenoh_config = \"{acl}\"\nusrpwd_dictionary = \"{}\"\n\
             tls_certificate = \"{}\"\ntls_private_key = \"{}\"",
            dict.display(),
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
