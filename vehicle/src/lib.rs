//! The multirotor as every part of quadstack sees it.
//!
//! - [`Vehicle`]: physical parameters loaded from `configs/vehicles/*.toml` (mass, inertia,
//!   arm, rotor constants, motor time constants, rotor drag), validated at load.
//! - [`State`]: the vehicle state the controllers consume (NED position, velocity and
//!   acceleration; body-to-NED attitude; FRD body rates).
//! - [`ThrustVectorSp`]: the outer loop's output and the inner loop's input (Td, r3d, ṙ3d).
//! - [`Mixer`]: the quad-X allocation of thesis eq. (3), PX4 rotor order.
//! - [`math`]: the skew matrix of eq. (6), Euler angles of eqs. (7)-(9), standard gravity.
//! - [`validate`]: the field-checking helpers every config type uses, so a bad value is
//!   refused with the name of the field that holds it.
//!
//! No IPC, no clock, no I/O beyond parsing a TOML string handed in.

pub mod lanes;
pub mod math;
pub mod mixer;
pub mod params;
pub mod sensors;
pub mod setpoint;
pub mod state;
pub mod stats;
pub mod validate;

pub use mixer::{Mixer, RotorThrusts};
pub use params::{Px4RateLoop, RateAxis, Vehicle};
pub use sensors::{Fix, SensorSample};
pub use setpoint::ThrustVectorSp;
pub use state::State;
pub use validate::FieldError;

/// Standard gravity [m/s²], as PX4 (`CONSTANTS_ONE_G`).
pub const G: f64 = 9.80665;
