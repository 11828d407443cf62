//! Helpers shared by the MAVLink peer tests (`mavlink_bridge`'s `px4_peer`, `px4_sim`'s `hil_peer`
//! and `laws_peer`).

use std::path::Path;
use std::time::{Duration, Instant};

/// Wait (with a deadline) until the log file at `path` contains `what`; the log then.
pub fn wait_log(path: &Path, who: &str, what: &str, within: Duration) -> String {
    let end = Instant::now() + within;
    loop {
        let log = std::fs::read_to_string(path).unwrap_or_default();
        if log.contains(what) {
            return log;
        }
        assert!(
            Instant::now() < end,
            "`{what}` not in {who}'s log within {within:?}:\n{log}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The venv's interpreter (`QUADSTACK_PYTHON`, set by `.ci/run`); without it `test` did not
/// run, and that is said on the process's stderr itself (libtest captures `eprintln!`, not a
/// write to the handle), so it shows in every run and `.ci/run` fails on it.
#[allow(dead_code)]
pub fn python(test: &str, what: &str) -> Option<std::path::PathBuf> {
    let p = std::env::var_os("QUADSTACK_PYTHON").map(std::path::PathBuf::from);
    if p.is_none() {
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr().lock(),
            "NOT RUN: {test}: QUADSTACK_PYTHON is not set, {what} did not run (.ci/run sets it)"
        );
    }
    p
}

/// A free TCP port on the loopback (bound and released; the server binds it next).
#[allow(dead_code)]
pub fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free TCP port on the loopback")
}

/// SIGTERM to each child (as the supervisor stops a process), then each waited for up to 5 s
/// in all and killed if it is still there: every child reaped.
#[allow(dead_code)]
pub fn stop_and_reap(children: &mut [std::process::Child]) {
    for c in children.iter() {
        // SAFETY: signals our own child.
        unsafe {
            libc::kill(c.id() as i32, libc::SIGTERM);
        }
    }
    let end = Instant::now() + Duration::from_secs(5);
    for c in children.iter_mut() {
        while Instant::now() < end {
            if let Ok(Some(_)) = c.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
}
