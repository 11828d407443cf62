//! Frame math used by the plant and the laws (NED inertial, FRD body; quaternions are
//! Hamilton, scalar first, body to NED).

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// e3 = [0, 0, 1]: "down" in NED, the body z axis in FRD.
pub fn e3() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, 1.0)
}

/// The skew-symmetric matrix S(a) of thesis eq. (6): S(a) b = a × b.
#[inline]
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Roll, pitch, yaw (ZYX) of a body-to-NED attitude, eq. (7).
#[inline]
pub fn euler_zyx(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    q.euler_angles()
}

/// Yaw ψ of eq. (7): atan2(R21, R11).
#[inline]
pub fn yaw(r: &Matrix3<f64>) -> f64 {
    r[(1, 0)].atan2(r[(0, 0)])
}

/// Wrap an angle to (-π, π].
#[inline]
pub fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::PI;
    if a > -PI && a <= PI {
        return a;
    }
    let mut x = (a + PI).rem_euclid(2.0 * PI) - PI;
    if x <= -PI {
        x += 2.0 * PI;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skew_is_cross_product() {
        let a = Vector3::new(1.0, -2.0, 3.0);
        let b = Vector3::new(0.5, 4.0, -1.0);
        assert!((skew(&a) * b - a.cross(&b)).norm() < 1e-15);
    }

    #[test]
    fn yaw_matches_euler() {
        let q = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.5);
        let r = q.to_rotation_matrix().into_inner();
        assert!((yaw(&r) - 2.5).abs() < 1e-12);
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-15);
    }
}
