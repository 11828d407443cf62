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
    let (_stack, port) = common::start_gl(
        "web",
        "lockstep",
        &common::acl_lines(&dir),
        "law = \"PID\"\nduration_s = 86400.0\ntrajectory = { kind = \"circular\" }",
        None,
    );
    let http = ipc::free_loopback_ports(1).unwrap()[0];
    let _web = Web(Command::new(env!("CARGO_BIN_EXE_gcs"))
        .arg("--connect")
        .arg(format!("tcp/127.0.0.1:{port}"))
        .arg("web")
        .arg("--listen")
        .arg(format!("127.0.0.1:{http}"))
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap());
    let end = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", http)).is_err() {
        assert!(Instant::now() < end, "gcs web did not listen within 30 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    let shots = concat!(env!("CARGO_MANIFEST_DIR"), "/../../target/web-screenshots");
    let o = Command::new(&python)
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/web/tests/browser.py"))
        .arg("--url")
        .arg(format!("http://127.0.0.1:{http}/"))
        .args(["--vehicle", "t1", "--gcs", "gcs:s3cret-ground"])
        .args(["--viewer", "viewer:view-only", "--shots", shots])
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
