//! Shared by the integration tests that write deployment files.

/// A flight (scenario TOML) as a deployment's `[flight]` table: its sub-tables (`[rates]`,
/// `[disturbances]`) become `[flight.rates]`, ..., its arrays of tables (`[[changes]]`)
/// `[[flight.changes]]`.
pub fn nest(flight: &str) -> String {
    flight
        .lines()
        .map(|l| {
            if let Some(rest) = l.strip_prefix("[[") {
                format!("[[flight.{rest}")
            } else if let Some(rest) = l.strip_prefix('[') {
                format!("[flight.{rest}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The flights of one test binary run one at a time: each is several processes (or a
/// recorder beside its stack) on a 2-core machine, and a flight beside it would take its CPU.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}
