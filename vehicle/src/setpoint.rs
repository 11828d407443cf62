//! The thrust-vector setpoint: what the outer loop (position law) hands the inner loop.

use nalgebra::Vector3;

/// Output of a position law: the thrust-vector setpoint. Frames: NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustVectorSp {
    /// Desired thrust magnitude T_d = m̂ ‖u‖ [N] (eq. 53).
    pub td: f64,
    /// Desired thrust axis r3d = u/‖u‖ (body z, NED) (eq. 54).
    pub r3d: Vector3<f64>,
    /// ṙ3d = (I − r3d r3dᵀ) u̇ / ‖u‖ [1/s] (eq. 59).
    pub r3d_dot: Vector3<f64>,
    /// The cross term (T_d/m) z2 of eq. (62) (z2 of BS, s of SM) [m²/s³]; zero for the laws
    /// whose inner loop is eq. (81) (PD, PID, CASCADE).
    pub coupling: Vector3<f64>,
    /// Virtual control u = (T_d/m) r3d [m/s²] (eq. 44).
    pub u: Vector3<f64>,
    /// Yaw reference ψ_d [rad] and its rate [rad/s].
    pub yaw: f64,
    pub yaw_rate: f64,
}

impl ThrustVectorSp {
    /// Level, hover-thrust setpoint (used before the first law output).
    pub fn level(td: f64) -> Self {
        Self {
            td,
            r3d: Vector3::z(),
            r3d_dot: Vector3::zeros(),
            coupling: Vector3::zeros(),
            u: Vector3::new(0.0, 0.0, crate::G),
            yaw: 0.0,
            yaw_rate: 0.0,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.td.is_finite()
            && self.r3d.iter().all(|x| x.is_finite())
            && self.r3d_dot.iter().all(|x| x.is_finite())
            && self.coupling.iter().all(|x| x.is_finite())
            && self.yaw.is_finite()
            && self.yaw_rate.is_finite()
    }
}
