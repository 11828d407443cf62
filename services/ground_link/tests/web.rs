//! The browser ground station in a real browser: a lockstep stack with the ground link's
//! access control on (a user/password dictionary made at run time), `gcs web` in front of it
//! on a free port, and Debian's Chromium, headless, driven by selenium (PyPI) through
//! chromedriver: `web/tests/browser.py` says what it checks. `.ci/run` installs Chromium,
//! chromedriver and selenium (in the peers' venv, QUADSTACK_PYTHON); without them this test
//! says `NOT RUN` on the process's stderr (which `.ci/run` fails on). Screenshots of each
//! state: target/web-screenshots/.

mod common;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// `gcs web`, killed and reaped on drop.
struct Web(Child);

impl Drop for Web {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `gcs GLOBAL... web --listen 127.0.0.1:<free port> WEB...`, once it listens; its port.
fn start_web(global: &[&str], web: &[&str]) -> (Web, u16) {
    let port = ipc::free_loopback_ports(1).unwrap()[0];
    let w = Web(Command::new(env!("CARGO_BIN_EXE_gcs"))
        .args(global)
        .args(["web", "--listen", &format!("127.0.0.1:{port}")])
        .args(web)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap());
    let end = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < end, "gcs web did not listen within 30 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    (w, port)
}

fn not_run(why: &str) {
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr().lock(),
        "NOT RUN: the_browser_ground_station_flies_a_vehicle_in_chromium: {why}"
    );
}

#[test]
fn the_browser_ground_station_flies_a_vehicle_in_chromium() {
    let Some(python) = std::env::var_os("QUADSTACK_PYTHON") else {
        return not_run("QUADSTACK_PYTHON is not set (.ci/run sets it)");
    };
    for tool in ["/usr/bin/chromium", "/usr/bin/chromedriver"] {
        if !std::path::Path::new(tool).exists() {
            return not_run(&format!(
                "{tool} is missing (Debian's chromium and chromium-driver)"
            ));
        }
    }
    let has_selenium = Command::new(&python)
        .args(["-c", "import selenium"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_selenium {
        return not_run("selenium is not installed in QUADSTACK_PYTHON's environment");
    }

    let dir = std::env::temp_dir().join(format!("quadstack-web-{}", std::process::id()));
    // Lockstep, long enough for every check (the land ends it).
    let (stack, port) = common::start_gl(
        "web",
        "lockstep",
        &common::acl_lines(&dir),
        "law = \"PID\"\nduration_s = 86400.0\ntrajectory = { kind = \"circular\" }",
        None,
    );
    let (_web, http) = start_web(&["--connect", &format!("tcp/127.0.0.1:{port}")], &[]);
    let shots = concat!(env!("CARGO_MANIFEST_DIR"), "/../../target/web-screenshots");
    let o = Command::new(&python)
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/web/tests/browser.py"))
        .arg("--url")
        .arg(format!("http://127.0.0.1:{http}/"))
        .args(["--vehicle", "t1", "--gcs", "gcs:s3cret-ground"])
        .args(["--viewer", "viewer:view-only", "--shots", shots])
        .args(["--instance", stack.instance()])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("{out}");
    assert!(
        o.status.success(),
        "browser.py failed:\n{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(out.contains("all checks passed"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `gcs web --tls-certificate --tls-private-key` serves HTTPS, and reaches a ground link on
/// TLS with `--ca`: checked by `web/tests/https.py` with Python's own TLS client. And a
/// certificate file that is missing is refused naming it, before anything listens.
#[test]
fn the_page_is_served_over_https_to_a_ground_link_on_tls() {
    let Some(python) = std::env::var_os("QUADSTACK_PYTHON") else {
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr().lock(),
            "NOT RUN: the_page_is_served_over_https_to_a_ground_link_on_tls: QUADSTACK_PYTHON is not set (.ci/run sets it)"
        );
        return;
    };
    let dir = std::env::temp_dir().join(format!("quadstack-webtls-{}", std::process::id()));
    let (ca, cert, key) = common::localhost_pki(&dir);

    let missing = dir.join("no-such-cert.pem");
    let o = Command::new(env!("CARGO_BIN_EXE_gcs"))
        .args(["web", "--listen", "127.0.0.1:0", "--tls-certificate"])
        .arg(&missing)
        .arg("--tls-private-key")
        .arg(&key)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success(),
        "gcs web served with a missing certificate"
    );
    assert!(
        err.contains("--tls-certificate") && err.contains("no-such-cert.pem"),
        "{err}"
    );
    assert!(!err.contains("serving"), "{err}");

    let port = ipc::free_loopback_ports(1).unwrap()[0];
    let _stack = common::start_listen(
        "webtls",
        "realtime",
        &format!("tls/localhost:{port}"),
        &format!(
            "{}\ntls_certificate = \"{}\"\ntls_private_key = \"{}\"",
            common::acl_lines(&dir),
            cert.display(),
            key.display()
        ),
        "law = \"PID\"\nduration_s = 600.0\ntrajectory = { kind = \"hover\" }",
        None,
    );
    let (ca_s, cert_s, key_s) = (
        ca.display().to_string(),
        cert.display().to_string(),
        key.display().to_string(),
    );
    let (_web, https) = start_web(
        &["--connect", &format!("tls/localhost:{port}"), "--ca", &ca_s],
        &[
            "--tls-certificate",
            &cert_s,
            "--tls-private-key",
            &key_s,
            "--max-pages",
            "2",
        ],
    );
    // The stack may still be starting: https.py retries its login for up to 60 s.
    let o = Command::new(&python)
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/web/tests/https.py"))
        .args([
            "--port",
            &https.to_string(),
            "--gcs",
            "gcs:s3cret-ground",
            "--ca",
        ])
        .arg(&ca)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("{out}");
    assert!(
        o.status.success() && out.contains("all checks passed"),
        "https.py failed:\n{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
