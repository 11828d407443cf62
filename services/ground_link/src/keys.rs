//! Every Zenoh key of a vehicle, spelled once: `quadstack/<vehicle_id>/<suffix>`, the
//! suffixes as the module table of the crate lists them. The ground link declares and
//! answers them; `gcs` and the tests ask them.

/// The key of `suffix` for vehicle `id` (`*` for every vehicle).
pub fn key(id: &str, suffix: &str) -> String {
    format!("quadstack/{id}/{suffix}")
}

/// Telemetry, published at `telemetry_hz`: position, velocity, attitude, rates.
pub const STATE: &str = "telemetry/state";
/// Telemetry, at `telemetry_hz`: the reference at the state's time and the error.
pub const TRACKING: &str = "telemetry/tracking";
/// Telemetry, at 1 Hz: each process's health.
pub const HEALTH: &str = "telemetry/health";
/// Telemetry, on change and at 1 Hz: the active law, its gains, the version.
pub const CONTROL: &str = "telemetry/control";
/// Telemetry, at `telemetry_hz`: position_control's setpoint — thrust [N], its axis, yaw.
pub const THRUST_SETPOINT: &str = "telemetry/thrust_setpoint";
/// Telemetry, at `telemetry_hz`: attitude_control's setpoint — body rates, thrust.
pub const RATE_SETPOINT: &str = "telemetry/rate_setpoint";
/// Every telemetry key.
pub const TELEMETRY: &str = "telemetry/**";
/// The queryables: a law's gains (and their set, check), the law, the vehicle's commands,
/// the trajectory.
pub const GAINS_ALL: &str = "gains/**";
pub const CONTROL_ALL: &str = "control/**";
pub const SETPOINT_ALL: &str = "setpoint/**";
/// `{"law": "SM"}`.
pub const LAW: &str = "control/law";
/// `{"command": "arm"}` (disarm, offboard, land, hold): PX4, through the MAVLink bridge.
pub const VEHICLE: &str = "control/vehicle";
/// `{"kind": "circular", ...}`, `{"kind": "hold"}`, `{"kind": "land"}`.
pub const TRAJECTORY: &str = "setpoint/trajectory";

/// A law's gains and the version (queryable).
pub fn gains(law: &str) -> String {
    format!("gains/{law}")
}
/// A change of a law's gains: applied, or refused with the margin that failed.
pub fn gains_set(law: &str) -> String {
    format!("gains/{law}/set")
}
/// The same body as [`gains_set`], nothing applied: the margins, or the refusal.
pub fn gains_check(law: &str) -> String {
    format!("gains/{law}/check")
}
/// Published after each applied set: the law's gains after it.
pub fn gains_applied(law: &str) -> String {
    format!("gains/{law}/applied")
}
