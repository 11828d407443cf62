//! The thrust-vector setpoint: what the outer loop (position law) hands the inner loop.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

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

    /// The attitude whose body z axis is r3d, heading ψ_d: what an autopilot's attitude loop
    /// flies for this thrust vector (PX4's `ControlMath::bodyzToAttitude`): x_b = y_c × r3d
    /// with y_c = (−sin ψ_d, cos ψ_d, 0), normalised (so x_b's horizontal part points along
    /// ψ_d), then y_b = r3d × x_b. A horizontal thrust axis along y_c (a vehicle on its side)
    /// takes x_b = e_z, as PX4 does; PX4's flip of x_b for an inverted vehicle is left out
    /// (the laws' tilt limit keeps r3d below the horizon).
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        let z = self.r3d.try_normalize(1e-9).unwrap_or_else(Vector3::z);
        let yc = Vector3::new(-self.yaw.sin(), self.yaw.cos(), 0.0);
        let x = yc.cross(&z).try_normalize(1e-6).unwrap_or_else(Vector3::z);
        let y = z.cross(&x);
        let r = Matrix3::from_columns(&[x, y, z]);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_attitude_points_body_z_along_the_thrust_axis_with_the_heading() {
        let level = ThrustVectorSp::level(10.0);
        assert!(level.attitude().angle() < 1e-12);
        let mut sp = level;
        sp.r3d = Vector3::new(0.1, -0.2, 1.0).normalize();
        sp.yaw = 0.7;
        let q = sp.attitude();
        // Body z is r3d.
        assert!((q * Vector3::z() - sp.r3d).norm() < 1e-12);
        // Body x lies in the vertical plane of the heading.
        let xb = q * Vector3::x();
        assert!((xb.y.atan2(xb.x) - 0.7).abs() < 1e-12, "{xb}");
        // A pure yaw: the rotation about z by ψ_d.
        let mut yawed = level;
        yawed.yaw = -1.2;
        let (r, p, y) = yawed.attitude().euler_angles();
        assert!(r.abs() < 1e-12 && p.abs() < 1e-12 && (y + 1.2).abs() < 1e-12);
    }
}
