//! What the sensors report, as the estimator consumes it (the plant's sensor model makes it).

use nalgebra::{UnitQuaternion, Vector3};

/// A pose fix (motion capture, or GNSS + heading), measured at `t_meas_s`, delivered later.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fix {
    /// When it was measured [s] (it arrives `delay` later).
    pub t_meas_s: f64,
    /// Position, NED [m].
    pub p: Vector3<f64>,
    /// Attitude, body to NED.
    pub q: UnitQuaternion<f64>,
}

/// One IMU sample, with a fix when one arrives at this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSample {
    /// Time of the IMU sample [s].
    pub t_s: f64,
    /// Accelerometer specific force, FRD [m/s²].
    pub accel: Vector3<f64>,
    /// Gyroscope rates, FRD [rad/s].
    pub gyro: Vector3<f64>,
    pub fix: Option<Fix>,
}
