//! The vehicle state as the controllers consume it.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Vehicle state. Frames: NED inertial, FRD body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Position p in NED [m] (eq. 4).
    pub p: Vector3<f64>,
    /// Velocity ṗ in NED [m/s].
    pub v: Vector3<f64>,
    /// Acceleration p̈ in NED [m/s²] (from the IMU: R f + g e3; from the plant: its derivative).
    pub a: Vector3<f64>,
    /// Attitude, body (FRD) to NED; R = q.to_rotation_matrix() (eq. 7).
    pub q: UnitQuaternion<f64>,
    /// Body rates ω in FRD [rad/s] (eq. 5).
    pub w: Vector3<f64>,
}

impl State {
    /// At rest, level, at `p` (NED).
    pub fn at_rest(p: Vector3<f64>) -> Self {
        Self {
            p,
            v: Vector3::zeros(),
            a: Vector3::zeros(),
            q: UnitQuaternion::identity(),
            w: Vector3::zeros(),
        }
    }

    /// Rotation matrix R (body to NED).
    #[inline]
    pub fn r(&self) -> Matrix3<f64> {
        self.q.to_rotation_matrix().into_inner()
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.p.iter().all(|x| x.is_finite())
            && self.v.iter().all(|x| x.is_finite())
            && self.a.iter().all(|x| x.is_finite())
            && self.q.coords.iter().all(|x| x.is_finite())
            && self.w.iter().all(|x| x.is_finite())
    }
}
