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
