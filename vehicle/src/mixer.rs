//! Quad-X control allocation: thesis eq. (3) for rotors at ±45°, in PX4's rotor order.
//!
//! Rotor positions in FRD (d = ℓ/√2): 1 front-right (+d, +d), 2 rear-left (−d, −d),
//! 3 front-left (+d, −d), 4 rear-right (−d, +d). Rotors 1 and 2 spin counter-clockwise seen
//! from above, so their reaction torque on the body is +k_m T_n about FRD z (down); 3 and 4
//! give −k_m T_n. A thrust T_n along −z_B at r_n gives torque r_n × (−T_n e3) = (−y_n T_n,
//! x_n T_n, 0), so
//!
//! ```text
//! [T ]   [  1   1   1   1 ] [T1]
//! [τx] = [ −d   d   d  −d ] [T2]
//! [τy]   [  d  −d   d  −d ] [T3]
//! [τz]   [  k   k  −k  −k ] [T4]
//! ```

use nalgebra::Vector3;

use crate::Vehicle;

/// Thrust of each rotor [N], PX4 order.
pub type RotorThrusts = [f64; 4];

/// Allocation between (T, τ) and rotor thrusts for one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mixer {
    /// Lever arm along body x and y, ℓ/√2 [m].
    pub d: f64,
    /// k_m [m].
    pub k: f64,
    /// Maximum thrust of one rotor [N].
    pub rotor_thrust_max: f64,
}

/// Rotor x, y positions in FRD in units of `d`, and the spin sign (+1 = CCW).
const GEOMETRY: [(f64, f64, f64); 4] = [
    (1.0, 1.0, 1.0),
    (-1.0, -1.0, 1.0),
    (1.0, -1.0, -1.0),
    (-1.0, 1.0, -1.0),
];

impl Mixer {
    pub fn new(v: &Vehicle) -> Self {
        Self {
            d: v.arm_m / std::f64::consts::SQRT_2,
            k: v.moment_constant_m,
            rotor_thrust_max: v.max_rotor_thrust_n(),
        }
    }

    /// Collective thrust and body torque from rotor thrusts (eq. 3, forward).
    #[inline]
    pub fn forward(&self, t: &RotorThrusts) -> (f64, Vector3<f64>) {
        let mut total = 0.0;
        let mut tau = Vector3::zeros();
        for (ti, (x, y, spin)) in t.iter().zip(GEOMETRY.iter()) {
            total += ti;
            tau.x -= y * self.d * ti;
            tau.y += x * self.d * ti;
            tau.z += spin * self.k * ti;
        }
        (total, tau)
    }

    /// Rotor thrusts for a wanted (T, τ) (eq. 3 inverted), each clipped to [0, T_max].
    /// Clipping is the thrust saturation of the rotor speed limit; what is clipped is lost.
    #[inline]
    pub fn inverse(&self, thrust: f64, tau: &Vector3<f64>) -> RotorThrusts {
        let a = thrust / 4.0;
        let bx = tau.x / (4.0 * self.d);
        let by = tau.y / (4.0 * self.d);
        let bz = tau.z / (4.0 * self.k);
        let mut out = [0.0; 4];
        for (o, (x, y, spin)) in out.iter_mut().zip(GEOMETRY.iter()) {
            let t = a - y * bx + x * by + spin * bz;
            *o = t.clamp(0.0, self.rotor_thrust_max);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn iris() -> Vehicle {
        Vehicle::from_toml_str(include_str!("../../configs/vehicles/iris.toml")).unwrap()
    }

    #[test]
    fn inverse_then_forward_is_identity_inside_limits() {
        let m = Mixer::new(&iris());
        let tau = Vector3::new(0.1, -0.2, 0.05);
        let t = m.inverse(15.0, &tau);
        let (total, back) = m.forward(&t);
        assert!((total - 15.0).abs() < 1e-12);
        assert!((back - tau).norm() < 1e-12);
    }

    #[test]
    fn front_right_rotor_rolls_left_and_pitches_up() {
        let m = Mixer::new(&iris());
        let (_, tau) = m.forward(&[1.0, 0.0, 0.0, 0.0]);
        assert!(
            tau.x < 0.0,
            "right rotor lifting rolls left (negative roll)"
        );
        assert!(
            tau.y > 0.0,
            "front rotor lifting pitches nose up (positive pitch in FRD)"
        );
        assert!(
            tau.z > 0.0,
            "CCW rotor pushes the body clockwise seen from above (+z FRD)"
        );
    }

    #[test]
    fn saturates() {
        let m = Mixer::new(&iris());
        let t = m.inverse(1000.0, &Vector3::zeros());
        assert!(t.iter().all(|x| (*x - m.rotor_thrust_max).abs() < 1e-12));
    }
}
