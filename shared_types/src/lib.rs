//! `shared_types`: the messages exchanged between quadstack processes and every service name,
//! defined once. No logic and no zenoh here.
//!
//! Every message is plain old data: `#[repr(C)]`, `Copy`, fixed size, no pointers and no
//! nalgebra types in the layout, with `#[derive(ZeroCopySend)]` and an explicit versioned
//! `type_name` (so two processes built from different crates still connect, and a layout change
//! is a new version), and serde derives for the network side. Every field names its unit and
//! frame: NED inertial, FRD body, SI units, quaternions `[w, x, y, z]` body to NED. Every message
//! carries `timestamp_ns` (the simulation or monotonic time of the state it was computed from)
//! and `seq` (the plant step it belongs to).

use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

/// Sensor data from the plant (or from PX4): IMU at the plant rate, position/velocity fix at a
/// lower rate.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("quadstack.Sensors.v1")]
#[repr(C)]
pub struct Sensors {
    /// Time of the sample [ns].
    pub timestamp_ns: u64,
    /// Plant step.
    pub seq: u64,
    /// Accelerometer specific force, FRD [m/s²].
    pub accel_frd_m_s2: [f64; 3],
    /// Gyroscope body rates, FRD [rad/s].
    pub gyro_frd_rad_s: [f64; 3],
    /// Attitude, body to NED, `[w, x, y, z]` (an AHRS output or the simulator's truth).
    pub q_wxyz: [f64; 4],
    /// Position fix, NED [m]; valid when `fix_valid != 0`.
    pub fix_position_ned_m: [f64; 3],
    /// Velocity fix, NED [m/s].
    pub fix_velocity_ned_m_s: [f64; 3],
    /// Time the fix was measured (it arrives delayed) [ns].
    pub fix_timestamp_ns: u64,
    /// 1 when this sample carries a new fix.
    pub fix_valid: u8,
    pub _pad: [u8; 7],
}

/// The vehicle state the controllers use.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("quadstack.VehicleState.v1")]
#[repr(C)]
pub struct VehicleState {
    /// Time of the state [ns].
    pub timestamp_ns: u64,
    /// Plant step.
    pub seq: u64,
    /// Position, NED [m].
    pub p_ned_m: [f64; 3],
    /// Velocity, NED [m/s].
    pub v_ned_m_s: [f64; 3],
    /// Acceleration, NED [m/s²].
    pub a_ned_m_s2: [f64; 3],
    /// Attitude, body (FRD) to NED, `[w, x, y, z]`.
    pub q_wxyz: [f64; 4],
    /// Body rates, FRD [rad/s].
    pub w_frd_rad_s: [f64; 3],
}

/// Output of the position law: the thrust-vector setpoint (thesis eqs. 44, 53, 54, 59).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("quadstack.ThrustVectorSetpoint.v1")]
#[repr(C)]
pub struct ThrustVectorSetpoint {
    /// Time of the state it was computed from [ns].
    pub timestamp_ns: u64,
    pub seq: u64,
    /// Desired thrust magnitude T_d [N].
    pub td_n: f64,
    /// Desired thrust axis r3d (body z), NED, unit [-].
    pub r3d_ned: [f64; 3],
    /// ṙ3d, NED [1/s].
    pub r3d_dot_ned: [f64; 3],
    /// Cross term (T_d/m) z2 of eq. (62), NED [m²/s³].
    pub coupling_ned: [f64; 3],
    /// Virtual control u = (T_d/m) r3d, NED [m/s²].
    pub u_ned_m_s2: [f64; 3],
    /// Yaw reference [rad] and its rate [rad/s].
    pub yaw_rad: f64,
    pub yaw_rate_rad_s: f64,
    /// The controller's mass estimate [kg] (changes only for the adaptive law).
    pub mass_estimate_kg: f64,
    /// Which law: index in PD, PID, BS, IBS, SM, ABS, ISM, STSM, CASCADE.
    pub law: u32,
    pub _pad: u32,
}

/// Body rates and thrust: what a PX4 rate loop takes (SET_ATTITUDE_TARGET).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("quadstack.RateThrustSetpoint.v1")]
#[repr(C)]
pub struct RateThrustSetpoint {
    pub timestamp_ns: u64,
    pub seq: u64,
    /// Body-rate reference ω_d, FRD [rad/s].
    pub rates_frd_rad_s: [f64; 3],
    /// Collective thrust [N].
    pub thrust_n: f64,
    /// Thrust / maximum thrust [-].
    pub thrust_normalised: f64,
}

/// What the built-in plant's rotors receive.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("quadstack.ActuatorCommand.v1")]
#[repr(C)]
pub struct ActuatorCommand {
    pub timestamp_ns: u64,
    pub seq: u64,
    /// Collective thrust T [N].
    pub thrust_n: f64,
    /// Body torque τ, FRD [N m].
    pub torque_frd_nm: [f64; 3],
}

/// A trajectory selection (from the ground link), applied by position_control at a loop
/// boundary.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("quadstack.Trajectory.v1")]
#[repr(C)]
pub struct Trajectory {
    pub timestamp_ns: u64,
    pub seq: u64,
    /// 0 hover, 1 ascending, 2 circular, 3 circular-ascending.
    pub kind: u32,
    pub _pad: u32,
    /// Parameters in the order of the scenario file's fields for that kind, SI units:
    /// hover [altitude_m]; ascending [start_altitude_m, climb_rate_m_s, final_altitude_m,
    /// blend_s]; circular [radius_m, omega_rad_s, altitude_m]; circular-ascending [radius_m,
    /// omega_rad_s, start_altitude_m, climb_rate_m_s]; unused slots 0.
    pub params: [f64; 6],
}

/// A gain set for one law (from the ground link); validated by the consumer and applied
/// atomically at a loop boundary, or refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("quadstack.Gains.v1")]
#[repr(C)]
pub struct Gains {
    pub timestamp_ns: u64,
    pub seq: u64,
    /// Which law: index in PD, PID, BS, IBS, SM, ABS, ISM, STSM, CASCADE; 100 = the inner loop.
    pub law: u32,
    /// Incremented by the sender on every change.
    pub version: u32,
    /// How many of `values` are used.
    pub count: u32,
    pub _pad: u32,
    /// The gains in the order of the law's table in configs/gains/*.toml (units there).
    pub values: [f64; 16],
}

/// Per-process health, published a few times a second.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("quadstack.Health.v1")]
#[repr(C)]
pub struct Health {
    pub timestamp_ns: u64,
    pub seq: u64,
    /// Which process (see [`Process`]).
    pub process: u32,
    /// 0 lockstep, 1 real time.
    pub mode: u32,
    /// Loop period over the last window: median, 99th percentile and maximum [µs].
    pub period_p50_us: f64,
    pub period_p99_us: f64,
    pub period_max_us: f64,
    /// Loop iterations so far.
    pub iterations: u64,
    /// Iterations that missed their deadline.
    pub deadline_misses: u64,
    /// Inputs refused (non-finite fields, timestamps going backwards).
    pub rejected_inputs: u64,
    /// Age of each input at its last use [µs] (order per process; unused slots 0).
    pub input_age_us: [f64; 4],
    /// Resident memory [KiB].
    pub rss_kib: u64,
    /// Heap allocations counted in the steady-state loop (processes that count them).
    pub loop_allocations: u64,
}

/// The processes of a deployment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u32)]
pub enum Process {
    #[serde(rename = "hil_bridge")]
    HilBridge = 0,
    #[serde(rename = "estimator")]
    Estimator = 1,
    #[serde(rename = "position_control")]
    PositionControl = 2,
    #[serde(rename = "attitude_control")]
    AttitudeControl = 3,
}

impl Process {
    pub const ALL: [Process; 4] = [
        Process::HilBridge,
        Process::Estimator,
        Process::PositionControl,
        Process::AttitudeControl,
    ];
    /// The process's (and its binary's) name.
    pub fn name(self) -> &'static str {
        match self {
            Process::HilBridge => "hil_bridge",
            Process::Estimator => "estimator",
            Process::PositionControl => "position_control",
            Process::AttitudeControl => "attitude_control",
        }
    }
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == s)
    }
    pub fn from_index(i: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|p| *p as u32 == i)
    }
}

/// The topics of the on-board graph (design.md §2). Each is an iceoryx2 publish-subscribe
/// service and an event service of the same name (for wake-ups).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// The plant's true state (VehicleState), for the `truth` estimator and for monitoring.
    Truth,
    Sensors,
    State,
    /// The plant's true state at 50 Hz of flight time, for monitors (the supervisor's status
    /// line, later the ground link); never part of a control chain.
    Monitor,
    ThrustVectorSp,
    RateThrustSp,
    Actuator,
    Health,
    /// Benchmark round trips (`quadstack bench ipc`).
    BenchPing,
    BenchHop,
    BenchPong,
}

impl Topic {
    pub fn name(self) -> &'static str {
        match self {
            Topic::Truth => "truth",
            Topic::Sensors => "sensors",
            Topic::State => "state",
            Topic::Monitor => "monitor",
            Topic::ThrustVectorSp => "thrust_vector_sp",
            Topic::RateThrustSp => "rate_thrust_sp",
            Topic::Actuator => "actuator",
            Topic::Health => "health",
            Topic::BenchPing => "bench_ping",
            Topic::BenchHop => "bench_hop",
            Topic::BenchPong => "bench_pong",
        }
    }
}

/// Service name of a topic in a deployment: `quadstack/<deployment>/<topic>`. Together with the
/// iceoryx2 file prefix ([`iceoryx2_prefix`]) this keeps two deployments (or two tests) on one
/// machine apart.
pub fn service_name(deployment: &str, topic: Topic) -> String {
    format!("quadstack/{deployment}/{}", topic.name())
}

/// The iceoryx2 `global.prefix` for a deployment: every shared-memory and node file of the
/// deployment starts with it, so node lists and dead-node cleanup see only this deployment.
pub fn iceoryx2_prefix(deployment: &str) -> String {
    format!("qs_{deployment}_")
}

/// Root of every Zenoh key: `quadstack/<vehicle_id>/...` (design.md §5).
pub const ZENOH_ROOT: &str = "quadstack";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_fixed() {
        // A change here is a protocol change: bump the type_name version.
        assert_eq!(
            std::mem::size_of::<Sensors>(),
            8 * 2 + 8 * 3 * 2 + 8 * 4 + 8 * 3 * 2 + 8 + 8
        );
        assert_eq!(std::mem::size_of::<VehicleState>(), 8 * 2 + 8 * 16);
        assert_eq!(std::mem::size_of::<ActuatorCommand>(), 8 * 2 + 8 * 4);
        assert_eq!(std::mem::size_of::<RateThrustSetpoint>(), 8 * 2 + 8 * 5);
        assert_eq!(
            std::mem::size_of::<ThrustVectorSetpoint>(),
            8 * 2 + 8 * 16 + 8
        );
    }

    #[test]
    fn names_are_per_deployment() {
        assert_eq!(service_name("t1", Topic::State), "quadstack/t1/state");
        assert_ne!(
            service_name("a", Topic::State),
            service_name("b", Topic::State)
        );
        assert_eq!(Process::from_name("estimator"), Some(Process::Estimator));
        assert_eq!(Process::from_index(3), Some(Process::AttitudeControl));
    }
}
