//! An independent client: the PyPI `eclipse-zenoh` package (1.10, the crate's minor) watches a
//! flying stack's telemetry and sets a gain (`python/ground_station.py`). `.ci/run` makes a
//! venv with it and sets QUADSTACK_PYTHON to its interpreter; without it this test does
//! nothing and says so on the process's stderr (`NOT RUN: <test>: ...`, which `.ci/run` fails
//! on; install: `python3 -m venv V && V/bin/pip install 'eclipse-zenoh==1.10.*'`).

mod common;

use std::process::Command;

#[test]
fn the_python_zenoh_client_watches_and_sets_a_gain() {
    let Some(python) = std::env::var_os("QUADSTACK_PYTHON") else {
        // On the process's stderr itself: libtest captures `eprintln!`, not a write to the
        // handle, so the skip shows in every run.
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr().lock(),
            "NOT RUN: the_python_zenoh_client_watches_and_sets_a_gain: QUADSTACK_PYTHON is not set, the Python peer did not run (.ci/run sets it)"
        );
        return;
    };
    let (_stack, port) = common::start("py");
    common::ready(port);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/ground_station.py");
    let o = Command::new(python)
        .arg(script)
        .arg("--connect")
        .arg(format!("tcp/127.0.0.1:{port}"))
        .arg("--vehicle")
        .arg("t1")
        .arg("--set")
        .arg("kd=9")
        .arg("--timeout")
        .arg("30")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "ground_station.py failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("'kd': 9.0") && out.contains("'ok': True"),
        "{out}"
    );
}
