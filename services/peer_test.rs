//! Helpers shared by the MAVLink peer tests (`mavlink_bridge`'s `px4_peer`, `px4_sim`'s `hil_peer`).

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
